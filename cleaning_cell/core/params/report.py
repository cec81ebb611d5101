"""A campaign's outputs: the learned parameters as a process YAML (process.yaml's keys, so the
job and the trajectory generator take it as their ``process_file``), a Markdown table of the
experiments, and plots (GP mean and uncertainty along each learned parameter through the learned
point, with the experiments; C_p per experiment). Plots use matplotlib (Agg)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from cleaning_cell.core.params.campaign import Campaign
from cleaning_cell.files import atomic_write


def learned_yaml(campaign: Campaign, learned: dict) -> str:
    """The learned process file's text: a ``process`` section with every process.yaml key,
    and a ``learned`` section saying where it came from."""
    import yaml  # noqa: PLC0415

    proc = {k: (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v)
            for k, v in learned['process'].items()}
    meta = {'campaign': str(campaign.path) if campaign.path else '',
            'part': campaign.part, 'objective': campaign.settings.objective,
            'experiments': len(campaign.experiments),
            'from_experiment': int(learned['index']),
            'learned_parameters': list(campaign.space.names),
            'predicted_c_p': round(float(learned['predicted_c_p']), 4),
            'predicted_c_p_std': round(float(learned['predicted_c_p_std']), 4),
            'observed_c_p': round(float(learned['observed_c_p']), 4),
            'y_th': campaign.settings.y_th, 'p_th': campaign.settings.p_th}
    head = ('# Process parameters learned by learn_parameters (GP regression, §VIII). The same\n'
            '# keys as config/process.yaml: pass this file as process_file to the job, the\n'
            '# trajectory generator and cell_manager. ``campaign`` holds the experiments the\n'
            '# job\'s adjustment (§X) refits the GP on; ``adjustment`` its settings.\n')
    doc = {'part': {'force_limit': float(campaign.space.force_limit)}, 'process': proc,
           'learned': meta, 'adjustment': {'enabled': True, 'band_sigma': 2.0},
           'campaign': campaign_record(campaign)}
    return head + yaml.safe_dump(doc, sort_keys=False, width=120)


def campaign_record(campaign: Campaign) -> dict:
    """What the job needs to refit the campaign's GP (core/params/adjust.py): its settings,
    the space, and every experiment's learned values (in the space's order), C_p and rate."""
    from dataclasses import asdict  # noqa: PLC0415

    s = asdict(campaign.settings)
    exps = [{'x': [float(e['x'][n]) for n in campaign.space.names],
             'c_p': round(float(e['c_p']), 6), 'rate': float(e['rate']),
             'outcome': str(e.get('outcome', 'succeeded'))}
            for e in campaign.experiments]
    return {'settings': s, 'space': campaign.space.describe(),
            'force_limit': float(campaign.space.force_limit), 'experiments': exps}


def experiments_table(campaign: Campaign) -> str:
    """Markdown table: one row per experiment (phase, learned values, C_p, outcome, the GP's
    prediction and P(C_p >= Y_th) where it chose the point)."""
    names = campaign.space.names
    head = ['#', 'phase', *names, 'C_p', 'rate cm²/s', 'outcome', 'predicted', 'P(≥Y_th)']
    rows = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for e in campaign.experiments:
        p = e.get('prediction') or {}
        pred = f"{p['mean']:.3f} ± {p['std']:.3f}" if p else ''
        prob = f"{p['probability']:.2f}" if p else ''
        out = e['outcome'] + (f" ({e['reason'][:60]})" if e.get('reason') else '')
        rows.append('| ' + ' | '.join([str(e['index']), e['phase'],
                                       *[f"{e['x'][n]:.4g}" for n in names],
                                       f"{e['c_p']:.3f}", f"{e['rate'] * 1e4:.3f}", out, pred,
                                       prob]) + ' |')
    return '\n'.join(rows) + '\n'


def write_outputs(campaign: Campaign, out: str | os.PathLike) -> dict[str, str]:
    """learned_process.yaml, experiments.md, gp_slices.png, c_p.png in ``out``. Returns
    {name: path}."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    learned = campaign.learned()
    files = {'learned': out / 'learned_process.yaml', 'table': out / 'experiments.md',
             'slices': out / 'gp_slices.png', 'c_p': out / 'c_p.png'}
    text = learned_yaml(campaign, learned).encode()
    atomic_write(files['learned'], lambda f: f.write(text))
    table = experiments_table(campaign)
    best = (f"\nLearned (experiment {learned['index']}): "
            + ', '.join(f'{k} = {v:.4g}' for k, v in learned['x'].items())
            + f"; predicted C_p {learned['predicted_c_p']:.3f} ± "
              f"{learned['predicted_c_p_std']:.3f}, observed {learned['observed_c_p']:.3f}\n")
    atomic_write(files['table'], lambda f: f.write((table + best).encode()))
    plot_slices(campaign, learned, files['slices'])
    plot_history(campaign, files['c_p'])
    return {k: str(v) for k, v in files.items()}


def plot_slices(campaign: Campaign, learned: dict, path: str | os.PathLike) -> None:
    """GP mean +- 2 std of C_p along each learned parameter, the others at the learned point;
    the experiments at their value of that parameter (colour: phase)."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415

    sp = campaign.space
    gp, _ = campaign.fit()
    u0 = sp.to_unit(np.array([learned['x'][n] for n in sp.names]))
    fig, axes = plt.subplots(1, sp.dim, figsize=(3.2 * sp.dim, 3.0), squeeze=False)
    X = np.array([[e['x'][n] for n in sp.names] for e in campaign.experiments])
    y = np.array([e['c_p'] for e in campaign.experiments])
    phase = np.array([e['phase'] for e in campaign.experiments])
    t = np.linspace(0.0, 1.0, 101)
    for j, ax in enumerate(axes[0]):
        U = np.tile(u0, (len(t), 1))
        U[:, j] = t
        mu, sd = gp.predict(U)
        xs = sp.from_unit(U)[:, j]
        ax.fill_between(xs, mu - 2 * sd, mu + 2 * sd, alpha=0.25, label='±2σ')
        ax.plot(xs, mu, label='GP mean')
        for ph, c in (('explore', 'tab:gray'), ('exploit', 'tab:red'), ('job', 'tab:green')):
            m = phase == ph
            if m.any():
                ax.scatter(X[m, j], y[m], s=14, c=c, label=ph, zorder=3)
        ax.axhline(campaign.settings.y_th, ls='--', c='k', lw=0.8)
        ax.axvline(learned['x'][sp.names[j]], ls=':', c='tab:green', lw=0.8)
        if sp.specs[j].scale == 'log':
            ax.set_xscale('log')
        ax.set_xlabel(sp.names[j])
        ax.set_ylim(-0.1, 1.1)
        if j == 0:
            ax.set_ylabel('C_p')
            ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_history(campaign: Campaign, path: str | os.PathLike) -> None:
    """C_p per experiment, best so far, Y_th."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415

    y = np.array([e['c_p'] for e in campaign.experiments])
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.plot(np.arange(len(y)), y, 'o', label='C_p')
    ax.plot(np.arange(len(y)), np.maximum.accumulate(y), '-', label='best so far')
    ax.axhline(campaign.settings.y_th, ls='--', c='k', lw=0.8, label='Y_th')
    ax.axvline(campaign.settings.n_explore - 0.5, ls=':', c='gray', lw=0.8)
    ax.set_xlabel('experiment')
    ax.set_ylabel('C_p')
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
