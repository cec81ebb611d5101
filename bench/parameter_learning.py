"""Parameter learning (§VIII) benchmark: the GP method against random search and against a
coarse grid with the same number of experiments, over seeds, on the test coupon.

Experiments run on the in-process sim cell (``--experiments cell``: repaint, perception,
one stroke through the sim's controller and abrasion, perception; exactly what learn_parameters
does over DDS) or, faster, on the sim's abrasion model with its run-to-run noise (``model``).
Evaluation only: the *true* C_p of a parameter set is the sim's abrasion model evaluated
directly (no noise, no camera) on the coupon's stain layout and the experiment's stroke region
(a triangle is clean when less than half a paint layer is left), and the true optimum is that
function maximised over the learning space (random sampling then Nelder-Mead); nothing of this
reaches the learner.

Per method and seed: experiments until the observed C_p first reaches Y_th, the best true C_p
among the parameter sets tried, the learned set's true C_p (GP: the learned set; random / grid:
the best observed), regret = true optimum - that, whether the learned set is in the damage
region. Medians over the seeds; the paper's set and process.yaml's defaults for reference.

    python bench/parameter_learning.py [--seeds 5] [--budget 20] [--experiments cell|model]
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.report import machine, markdown_table, write_section  # noqa: E402
from cleaning_cell.config import load_config  # noqa: E402
from cleaning_cell.core.params.campaign import Campaign  # noqa: E402
from cleaning_cell.core.params.experiment import ExperimentResult, region_mask  # noqa: E402
from cleaning_cell.core.paths.oscillation import ProcessParameters  # noqa: E402
from cleaning_cell.settings.params import learning_from_config  # noqa: E402
from cleaning_cell.settings.paths import process_from_config  # noqa: E402
from cleaning_cell.settings.sim import abrasion_constants  # noqa: E402


class TrueModel:
    """Evaluation only: the sim's abrasion model on the coupon (module docstring)."""

    def __init__(self, lc):
        from cleaning_cell.configured import build_part  # noqa: PLC0415
        from cleaning_cell.sim.abrasion import AbrasionModel  # noqa: PLC0415

        sim = load_config('sim.yaml')
        cell = load_config('cell.yaml')
        r = 0.5 * cell.get_float('tool.tip_diameter')
        self.model = AbrasionModel(abrasion_constants(sim, r))
        self.layer = sim.get_float('part.layer_thickness')
        pp = build_part(lc.part)
        c = pp.mesh.face_centroids
        p = pp.stain.astype(float)
        reg = region_mask(c, lc.stroke) & (p > 0)
        a, b = np.asarray(lc.stroke.start), np.asarray(lc.stroke.end)
        d = (b - a) / np.linalg.norm(b - a)
        self.lateral = (c[reg, :2] - a) @ np.array([-d[1], d[0]])
        self.layers, self.areas = p[reg], pp.mesh.face_areas[reg]
        self.noise = sim.get_float('abrasion.noise', 0.0)

    def c_p(self, process: ProcessParameters, factor: float = 1.0) -> float:
        depth = self.model.stroke_depth(process, self.lateral) * factor / self.layer
        clean = (self.layers - depth) < 0.5
        return float(self.areas[clean].sum() / self.areas.sum())

    def damage(self, process: ProcessParameters) -> float:
        return self.model.damage_index(process)


class ModelRunner:
    """Experiments on the abrasion model with the sim's per-path noise (seeded)."""

    def __init__(self, truth: TrueModel, seed: int):
        self.truth, self.rng = truth, np.random.default_rng(seed)

    def run(self, process):
        f = 1.0 + self.truth.noise * float(np.clip(self.rng.standard_normal(), -2, 2))
        c = self.truth.c_p(process, f)
        dur = 0.16 / process.speed
        a0 = float(self.truth.areas.sum())
        return ExperimentResult(c, 'succeeded', '', dur, a0, a0 * (1 - c))


def true_optimum(truth: TrueModel, space, seed: int = 0, n: int = 20000) -> tuple[float, dict]:
    from scipy.optimize import minimize  # noqa: PLC0415

    rng = np.random.default_rng(seed)
    U = rng.random((n, space.dim))
    vals = np.array([truth.c_p(space.process(space.from_unit(u))) for u in U])
    best_u, best = U[int(vals.argmax())], float(vals.max())
    for k in np.argsort(-vals)[:5]:
        res = minimize(lambda z: -truth.c_p(space.process(space.from_unit(np.clip(z, 0, 1)))),
                       U[k], method='Nelder-Mead', options={'maxiter': 400, 'xatol': 1e-3,
                                                          'fatol': 1e-5})
        if -res.fun > best:
            best, best_u = float(-res.fun), np.clip(res.x, 0, 1)
    return best, space.values(space.from_unit(best_u))


def run_method(method: str, seed: int, lc, runner, budget: int) -> list[dict]:
    """The experiments (x, observed C_p) of one method and seed."""
    sp = lc.space
    if method == 'gp':
        from dataclasses import replace  # noqa: PLC0415

        n_explore = lc.settings.n_explore
        settings = replace(lc.settings, seed=seed, n_exploit=budget - n_explore)
        c = Campaign(None, sp, settings, lc.stroke, lc.part)
        c.run(runner)
        learned = c.learned()['x']
        return [{'x': e['x'], 'c_p': e['c_p'], 'outcome': e['outcome'],
                 'learned': learned} for e in c.experiments]
    rng = np.random.default_rng(10_000 + seed)
    if method == 'random':
        U = rng.random((budget, sp.dim))
    else:                          # a 3-level grid (3^d points), a seeded subset of budget
        levels = np.array(list(itertools.product((1 / 6, 0.5, 5 / 6), repeat=sp.dim)))
        U = levels[rng.choice(len(levels), budget, replace=False)]
    out = []
    for u in U:
        x = sp.from_unit(u)
        r = runner.run(sp.process(x))
        out.append({'x': sp.values(x), 'c_p': r.c_p, 'outcome': r.outcome})
    best = max(out, key=lambda e: e['c_p'])['x']
    for e in out:
        e['learned'] = best
    return out


def summarise(exps: list[dict], truth: TrueModel, space, y_th: float, opt: float) -> dict:
    first = next((i + 1 for i, e in enumerate(exps) if e['c_p'] >= y_th), None)
    trues = [truth.c_p(space.process([e['x'][n] for n in space.names])) for e in exps]
    learned = exps[0]['learned']
    p = space.process([learned[n] for n in space.names])
    lt = truth.c_p(p)
    return {'first': first, 'best_true': max(trues), 'learned_true': lt,
            'regret': opt - lt, 'regret_best': opt - max(trues),
            'learned_damage': truth.damage(p) > 1.0,
            'obs_minus_true': [e['c_p'] - t for e, t in zip(exps, trues, strict=True)]}


def repeat_optimum(runner, cell, process, layer: float, n: int) -> None:
    """Evaluation only: the same parameter set n times on the in-process cell; per run the
    observed C_p (perception), the sim's actual C_p (its stain thickness after the stroke,
    clean below half a layer, over the same region) and the error of perception's part pose
    before the stroke (the pose the stroke is placed from), in the part frame."""
    paint = cell.sim.thickness() / layer
    reg = runner.region & (paint > 0.5)
    observe, poses = cell.observe, []

    def observe_and_compare():
        out = observe()
        poses.append(np.linalg.inv(cell.sim.world.part_pose()) @ out[0])
        return out

    cell.observe = observe_and_compare
    obs, act = [], []
    for k in range(n):
        poses.clear()
        r = runner.run(process)
        th = cell.sim.thickness() / layer
        obs.append(r.c_p)
        act.append(float(runner.areas[reg & (th < 0.5)].sum() / runner.areas[reg].sum()))
        err = 1000.0 * poses[0][:3, 3]
        print(f'run {k + 1}: observed C_p {obs[-1]:.3f}, sim actual {act[-1]:.3f}; part pose '
              f'error before the stroke x {err[0]:+.1f} y {err[1]:+.1f} z {err[2]:+.1f} mm',
              flush=True)
    cell.observe = observe
    print(f'observed {min(obs):.3f}..{max(obs):.3f} (sd {np.std(obs):.3f}), sim actual '
          f'{min(act):.3f}..{max(act):.3f} (sd {np.std(act):.3f}), median |observed - actual| '
          f'{med([abs(a - b) for a, b in zip(obs, act, strict=True)]):.3f}')


def med(values):
    return statistics.median(values) if values else float('nan')


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--seeds', type=int, default=5)
    ap.add_argument('--budget', type=int, default=20, help='experiments per method and seed')
    ap.add_argument('--experiments', choices=('cell', 'model'), default='cell')
    ap.add_argument('--methods', default='gp,random,grid')
    ap.add_argument('--no-write', action='store_true', help='do not write BENCHMARKS.md')
    ap.add_argument('--json', default=None, help='also write the raw results here')
    ap.add_argument('--repeat-optimum', type=int, default=0, metavar='N',
                    help='only run the model\'s optimum N times on the cell and print the '
                         'observed and the sim\'s actual C_p of each (run-to-run spread)')
    args = ap.parse_args(argv)
    if args.repeat_optimum and args.experiments != 'cell':
        ap.error('--repeat-optimum runs on the cell: use it with --experiments cell')
    base = process_from_config(load_config('process.yaml'))
    lc = learning_from_config(load_config('learning.yaml'), base)
    sp = lc.space
    truth = TrueModel(lc)
    t0 = time.perf_counter()
    opt, opt_x = true_optimum(truth, sp)
    print(f'true optimum C_p {opt:.3f} at {opt_x} (damage index '
          f'{truth.damage(sp.process([opt_x[n] for n in sp.names])):.2f})', flush=True)
    cell = None
    if args.experiments == 'cell':
        from cleaning_cell.core.params.experiment import StrokeExperiment  # noqa: PLC0415
        from cleaning_cell.tools.learn_parameters import InProcessCoupon  # noqa: PLC0415

        cell = InProcessCoupon(lc.part)
        cell_runner = StrokeExperiment(cell, cell.mesh.vertices, cell.mesh.faces, lc.stroke)
    if args.repeat_optimum:
        repeat_optimum(cell_runner, cell, sp.process([opt_x[n] for n in sp.names]),
                       truth.layer, args.repeat_optimum)
        cell.close()
        return 0
    methods = args.methods.split(',')
    results: dict[str, list[dict]] = {m: [] for m in methods}
    load = []
    for seed in range(1, args.seeds + 1):
        for m in methods:
            runner = cell_runner if cell is not None else ModelRunner(truth, 100 * seed)
            t1 = time.perf_counter()
            exps = run_method(m, seed, lc, runner, args.budget)
            s = summarise(exps, truth, sp, lc.settings.y_th, opt)
            s['wall'] = time.perf_counter() - t1
            results[m].append(s)
            load.append(os.getloadavg()[0])
            print(f'seed {seed} {m:6s}: first >= Y_th at {s["first"]}, best true '
                  f'{s["best_true"]:.3f}, learned true {s["learned_true"]:.3f}, regret '
                  f'{s["regret"]:.3f}, damage {s["learned_damage"]}, {s["wall"]:.0f} s',
                  flush=True)
    # references: the paper's set (sine: the sim's Lissajous at 30 N drives the arm past its
    # joint speed limits, process.yaml) and process.yaml's defaults
    vmax = sp.hi[sp.names.index('speed')] if 'speed' in sp.names else 0.08
    paper = base.with_values(frequency_x=7.0, stiffness_x=5000.0, stiffness_y=5000.0,
                             amplitude_x=30.0, amplitude_y=30.0, speed=0.3 * vmax,
                             normal_force=10.0)
    refs = []
    for name, p in (('the paper\'s set (f_x 7 Hz, S 5000 N/m, F_x = F_y 30 N, v 0.3 v_max = '
                     f'{0.3 * vmax:.3f} m/s, F_z 10 N; sine)', paper),
                    ('process.yaml defaults', base)):
        measured = ''
        if cell is not None:
            measured = f'{cell_runner.run(p).c_p:.3f}'
        refs.append([name, f'{truth.c_p(p):.3f}', measured or '—',
                     f'{truth.damage(p):.2f}'])
    if cell is not None:
        cell.close()
    total = time.perf_counter() - t0
    if args.json:
        Path(args.json).write_text(json.dumps({'opt': opt, 'opt_x': opt_x, 'results': results,
                                               'refs': refs}, indent=1, default=str))
    rows = []
    for m in methods:
        rs = results[m]
        firsts = [r['first'] for r in rs]
        reached = [f for f in firsts if f is not None]
        n_miss = len(firsts) - len(reached)
        # median with "never" counted as budget + 1 (worse than any hit)
        first_med = med([f if f is not None else args.budget + 1 for f in firsts])
        rows.append([m, f'{first_med:g}' + (' (>budget)' if first_med > args.budget else ''),
                     f'{len(reached)}/{len(rs)}', f'{med([r["best_true"] for r in rs]):.3f}',
                     f'{med([r["learned_true"] for r in rs]):.3f}',
                     f'{med([r["regret"] for r in rs]):.3f} '
                     f'({med([r["regret"] / opt for r in rs]):.1%})',
                     f'{sum(r["learned_damage"] for r in rs)}/{len(rs)}',
                     f'{med([r["wall"] for r in rs]):.0f}'])
        del n_miss
    errs = [abs(x) for r in results.get('gp', []) for x in r['obs_minus_true']]
    table = markdown_table(['method', 'experiments to Y_th (median)', 'reached Y_th',
                            'best true C_p tried', 'learned set true C_p',
                            'regret (of the optimum)', 'learned set damages', 'wall s'], rows)
    ref_table = markdown_table(['parameter set', 'true C_p (model)', 'measured C_p (cell)',
                                'F_z / (v D_c)'], refs)
    exp_desc = ('the in-process sim cell (repaint, perception, one stroke, perception: what '
                '`learn_parameters` runs over DDS)' if args.experiments == 'cell'
                else 'the sim\'s abrasion model with its per-path noise')
    body = (
        '## Parameter learning\n\n'
        f'`python bench/parameter_learning.py --seeds {args.seeds} --budget {args.budget} '
        f'--experiments {args.experiments}`: GP regression (§VIII; '
        f'{lc.settings.n_explore} Latin-hypercube exploration experiments, then '
        f'{args.budget - lc.settings.n_explore} exploitation experiments chosen by expected '
        f'improvement among the candidates with P(C_p ≥ {lc.settings.y_th:g}) ≥ '
        f'{lc.settings.p_th:g}) against random search (uniform in the learning space, speed '
        'on a log scale as for the GP) and a coarse grid (3 levels per parameter, a seeded '
        f'subset of {args.budget} of the 3^{sp.dim} points), {args.budget} experiments each, '
        f'seeds 1..{args.seeds}, medians. Learned: {", ".join(sp.names)} (stiffness_y = '
        'stiffness_x, amplitude_y = amplitude_x; config/learning.yaml bounds) on the '
        f'`{lc.part}` coupon. Experiments on {exp_desc}. True C_p: the sim\'s abrasion model '
        'evaluated directly on the coupon\'s stain and the stroke region (evaluation only); its '
        f'optimum over the space: **{opt:.3f}** at '
        + ', '.join(f'{k} = {v:.4g}' for k, v in opt_x.items()) + '. '
        '"Experiments to Y_th": the first experiment whose observed C_p reached Y_th '
        f'(never = {args.budget + 1} in the median). Regret: true optimum − the learned set\'s '
        'true C_p (GP: the campaign\'s learned set; random and grid: their best observed '
        'set).\n\n'
        f'{table}\n\nReferences:\n\n{ref_table}\n\n'
        + (f'Observed (perception) − true C_p over the GP\'s experiments: median |error| '
           f'{med(errs):.3f}, 90th percentile {np.percentile(errs, 90):.3f}.\n\n'
           if errs else '')
        + f'Total wall {total:.0f} s; load average during the run '
        + ', '.join(f'{x:.1f}' for x in load[:: max(1, len(load) // 6)]) + ' (shared machine).\n')
    print(body)
    if not args.no_write:
        write_section('parameter_learning', body)
        print(f'wrote section "parameter_learning" of BENCHMARKS.md ({machine()})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
