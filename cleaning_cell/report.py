"""The job report: ``report.md``, ``summary.json`` and pictures, written from a job state (what
the sequencer recorded: observations, plans, passes, commands) plus the evaluation-only ground
truth recorded beside each observation. Used by the in-process job and the graph job alike."""
from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np


def removal(state: dict) -> tuple[float, float, float]:
    """(first, last, fraction removed) of the ground-truth area needing a pass (cm^2); NaN
    when the job recorded no evaluation."""
    ev = [o['evaluation'] for o in state['observations'] if o.get('evaluation')]
    if not ev:
        return float('nan'), float('nan'), float('nan')
    first, last = ev[0]['area_needing_a_pass_cm2'], ev[-1]['area_needing_a_pass_cm2']
    return first, last, (1.0 - last / first) if first > 0 else 1.0


def summarise(state: dict, part: str, wall_time: float, extra: dict | None = None) -> dict:
    """The summary dict (summary.json): removal, stops by reason, times, cleaning rate."""
    first, last, frac = removal(state)
    commands = [c for p in state['passes'] for c in p.get('commands', [])]
    commands += [c for c in state.get('commands', [])]
    from cleaning_cell.core.job.executor import stop_category  # noqa: PLC0415

    stops, refusals = Counter(), Counter()
    for c in commands:
        if c.get('outcome') == 'aborted':        # the driver stopped a motion
            stops[stop_category(str(c.get('reason', '')))] += 1
        elif c.get('outcome') not in ('succeeded', None):   # refused before any motion
            refusals[stop_category(str(c.get('reason', '')))] += 1
    contact = sum(p.get('contact_time', 0.0) for p in state['passes'])
    busy = sum(c.get('duration', 0.0) for c in commands)
    removed_cm2 = first - last if first == first else float('nan')
    return {
        'part': part, 'end_reason': state.get('end_reason', ''),
        'clean': bool(state.get('clean', False)), 'rounds': state.get('round', 0),
        'observations': len(state['observations']), 'passes': len(state['passes']),
        'true_stained_area_removed_fraction': frac,
        'true_area_needing_a_pass_cm2': {'first': first, 'last': last},
        'stops_by_reason': dict(stops), 'refusals_by_reason': dict(refusals),
        'motions': len(commands),
        'contact_time_s': contact, 'robot_time_s': busy,
        'free_planning_time_s': sum(c.get('planning_time', 0.0) for c in commands),
        'cleaning_rate_cm2_s': removed_cm2 / busy if busy > 0 else 0.0,
        'wall_time_s': wall_time, 'restarts': state.get('restarts', 0), **(extra or {})}


def _plots(out: Path, state: dict, images: list) -> list[str]:
    import matplotlib  # noqa: PLC0415

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415

    pics = []
    if images:
        sel = images[:1] + images[-1:] if len(images) > 1 else images
        fig, axes = plt.subplots(1, len(sel), figsize=(5 * len(sel), 3.9))
        for ax, (tag, rgb) in zip(np.atleast_1d(axes), sel, strict=True):
            ax.imshow(rgb)
            ax.set_title(tag)
            ax.axis('off')
        fig.tight_layout()
        fig.savefig(out / 'camera.png', dpi=90)
        plt.close(fig)
        pics.append('camera.png')
    obs = state['observations']
    if obs:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        x = list(range(len(obs)))
        ax.plot(x, [o['stained_area_m2'] * 1e4 for o in obs], 'o-', label='seen by perception')
        if all(o.get('evaluation') for o in obs):
            ax.plot(x, [o['evaluation']['area_needing_a_pass_cm2'] for o in obs], 's--',
                    label='ground truth (sim)')
        ax.set_xticks(x)                          # observations are whole numbers
        ax.set_xlabel('observation')
        ax.set_ylabel('stained area, cm$^2$')
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / 'stain_area.png', dpi=90)
        plt.close(fig)
        pics.append('stain_area.png')
    return pics


def _process_lines(settings: dict) -> list[str]:
    """The report's "Process parameters" section: what every contact path ran with."""
    proc = settings.get('process') or {}
    if not proc:
        return []
    return (['## Process parameters', '',
             f'From `{settings.get("process_file") or "process.yaml"}` (every contact path of '
             f'the job ran with these):', '',
             '| ' + ' | '.join(proc) + ' |', '|' + '---|' * len(proc),
             '| ' + ' | '.join(f'{v:g}' if isinstance(v, float) else str(v)
                               for v in proc.values()) + ' |', ''])


def _adjustment_lines(state: dict) -> list[str]:
    """The report's "Adjustment during the job" section (§X): on or off and why, every check
    of a pass against the GP's prediction, and each change of the parameters."""
    adj = state.get('adjustment')
    if not adj:
        return []
    md = ['## Adjustment during the job (§X)', '', f'Adjustment {adj.get("note", "")}.', '']
    st = adj.get('state') or {}
    checks, changes = st.get('checks', []), st.get('changes', [])
    if not adj.get('active'):
        return md
    md += [f'{len(checks)} passes checked, {len(changes)} changes of the parameters.', '']
    if checks:
        md += ['| pass | observed C_p | predicted mean ± σ | band | outcome |',
               '|---|---|---|---|---|']
        for c in checks:
            if c.get('changed'):
                what = 'outside: re-selected'
            elif 'note' in c:
                what = c['note']
            else:
                what = 'inside: kept' if c.get('inside') else 'outside (adjustment disabled)'

            md.append(f'| {c["pass"]} | {c["observed_c_p"]:.3f} | {c["predicted_mean"]:.3f} ± '
                      f'{c["predicted_std"]:.3f} | ± {c["band_sigma"]:g} σ | {what} |')
        md.append('')
    if changes:
        md += ['| pass | observed C_p | predicted mean ± σ | old -> new parameters | new '
               'prediction |', '|---|---|---|---|---|']
        for c in changes:
            old = ', '.join(f'{n} {v:.4g}' for n, v in c['old'].items())
            new = ', '.join(f'{n} {v:.4g}' for n, v in c['new'].items())
            md.append(f'| {c["pass"]} | {c["observed_c_p"]:.3f} | {c["predicted_mean"]:.3f} ± '
                      f'{c["predicted_std"]:.3f} | {old} -> {new} | '
                      f'{c["new_predicted_mean"]:.3f} ± {c["new_predicted_std"]:.3f} |')
        md.append('')
    return md


def write_report(out: str | Path, state: dict, part: str, wall_time: float,
                 images: list | None = None, lines: list[str] | None = None,
                 extra: dict | None = None) -> dict:
    """Write report.md, summary.json (and camera.png, stain_area.png) into ``out``; returns
    the summary."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(state, part, wall_time, extra)
    (out / 'summary.json').write_text(json.dumps(summary, indent=2, default=float))
    pics = _plots(out, state, images or [])
    first, last, frac = removal(state)
    s = summary
    md = [f'# Cleaning job report: {part}', '',
          f'**{state.get("end_reason", "")}**', '',
          f'Ground truth (evaluation only): stained area needing a pass {first:.1f} -> '
          f'{last:.1f} cm², **{frac:.1%} removed**. {s["passes"]} passes, {s["motions"]} '
          f'motions; motions stopped by the driver: {s["stops_by_reason"] or "none"}; refused '
          f'before moving (no IK or no clear path): {s["refusals_by_reason"] or "none"}. '
          f'Robot time '
          f'{s["robot_time_s"]:.1f} s (contact {s["contact_time_s"]:.1f} s), free-move planning '
          f'{s["free_planning_time_s"]:.2f} s, cleaning rate {s["cleaning_rate_cm2_s"]:.3f} '
          f'cm²/s (the paper\'s cell: 0.167), wall {wall_time:.0f} s'
          + (f', {s["restarts"]} restart(s) of the coordinator' if s['restarts'] else '') + '.',
          '', '"Truth" counts triangles with at least half a paint layer left (what one more '
          'pass is for); "seen" is what perception estimated from the camera alone.', '',
          *_process_lines(state.get('settings', {})),
          *_adjustment_lines(state),
          '## Observations', '',
          '| # | round | stained seen | area seen cm² | area truth cm² | paint left | C_p | '
          'pose error mm / deg |', '|' + '---|' * 8]
    for j, o in enumerate(state['observations']):
        ev = o.get('evaluation') or {}
        md.append(f'| {j} | {o["round"]} | {o["n_stained"]} | {o["stained_area_m2"] * 1e4:.2f}'
                  f' | {ev.get("area_needing_a_pass_cm2", float("nan")):.2f} | '
                  f'{ev.get("paint_volume_left", float("nan")):.1%} | {o["c_p"]:.4f} | '
                  f'{ev.get("pose_error_mm", float("nan")):.2f} / '
                  f'{ev.get("pose_error_deg", float("nan")):.2f} |')
    md += ['', '## Plans', '', '| round | setups | passes per setup | patches per setup | '
           'uncoverable | T s | planner | planning s |', '|' + '---|' * 8]
    for p in state['plans']:
        md.append(f'| {p["round"]} | {len(p["passes"])} | {p["passes"]} | {p["patches"]} | '
                  f'{p["uncoverable"]} | {p["cost_s"]:.1f} | {p["summary"]} | '
                  f'{p["planning_time"]:.1f} |')
    md += ['', '## Passes', '', '| round | setup | pass | patches | coverage (planned) | '
           'segments | outcome | contact s | peak N | free moves planned | reason |',
           '|' + '---|' * 11]
    for p in state['passes']:
        planned = sum(1 for c in p.get('commands', []) if c.get('method') not in ('', 'straight'))
        md.append(f'| {p["round"]} | {p["setup_index"] + 1} | {p["pass_number"]} | '
                  f'{p.get("n_targets", "")} | {p.get("coverage", float("nan")):.3f} | '
                  f'{p.get("segments", "")} | {p["outcome"]} | {p.get("contact_time", 0):.1f} | '
                  f'{p.get("peak_force", 0):.1f} | {planned} | {p.get("reason", "")} |')
    if state.get('events'):
        md += ['', '## Events', ''] + [f'- {e["elapsed_s"]:.1f} s: {e["text"]}'
                                       for e in state['events']]
    md += [''] + [f'![{p}]({p})' for p in pics]
    if lines:
        md += ['', '## Log', '', '```'] + lines + ['```']
    (out / 'report.md').write_text('\n'.join(md) + '\n')
    from cleaning_cell.report_html import write_html  # noqa: PLC0415

    try:                                        # index.html (3D from out/job.mcap if there)
        write_html(out, state, summary, part)
    except Exception as exc:  # noqa: BLE001 - report.md and summary.json stand without it
        print(f'report: index.html not written: {type(exc).__name__}: {exc}', flush=True)
    return summary
