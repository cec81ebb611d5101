"""Benchmark of the executed job (issue 11 item 5, issue 10's timing line): the whole
observe-plan-clean job run in-process on the sim for several parts, measured from the job state
(decisions never read ground truth; the ground truth here is for evaluation only), and the graph
job against the in-process job on the same part. Writes section 'execution' of BENCHMARKS.md.

    python bench/execution.py [--quick] [--parts demo_bowl,saddle_panel] [--rounds 3]
                              [--repeats 1] [--no-graph] [--commit HEAD | --worktree]

Per part (``cleaning_cell.job.run``, a fresh process each): the ground-truth stained area
removed (area of the triangles with at least half a paint layer left, first observation vs
last) in all and per pass (the bench evaluates the sim's ground truth after every pass by
wrapping ``InProcessCell.run_pass``), motions stopped by the driver (outcome 'aborted') and
refused before moving, by reason; the smallest joint margin to the cleaner's limits over every
executed contact step (sampled from the sim at each physics step of the contact phase through
the contact runner's per-step force callback), free moves, how many needed the OMPL planner and
their planning time; setups planned / presented; robot time (sum of every command's duration,
setup changes and parking included), the cleaning rate (removed area / robot time; the paper's
physical cell: 0.167 cm^2/s) and the wall time.

Graph vs in-process: ``bash scripts/run_job.sh`` (every node its own process) and the
in-process job on demo_bowl_single, same rounds, back to back; the graph's end-of-job ground
truth comes from the sim driver's state file.

The code measured is a commit (default HEAD), exported with ``git archive`` into a temp folder,
so edits in progress in the working tree do not leak into the numbers; ``--worktree`` measures
the checkout as it is.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.report import machine, markdown_table, write_section  # noqa: E402

PARTS = ('demo_bowl_rim', 'demo_bowl', 'demo_bowl_single', 'saddle_panel', 'elliptic_dome')
GRAPH_PART = 'demo_bowl_single'
PAPER_RATE = 0.167          # cm^2/s, the paper's physical cell


# ---------------------------------------------------------------------------- child: one job
def _child(source: Path, part: str, rounds: int, out: Path) -> dict:
    """Run one in-process job on the code in ``source``; returns the measurements."""
    sys.path.insert(0, str(source))
    import numpy as np  # noqa: PLC0415

    import cleaning_cell  # noqa: PLC0415
    from cleaning_cell.inprocess import InProcessCell  # noqa: PLC0415
    from cleaning_cell.job import Log, run  # noqa: PLC0415
    from cleaning_cell.sim.cell import SimCell  # noqa: PLC0415

    if Path(cleaning_cell.__file__).resolve().parents[1] != source.resolve():
        raise RuntimeError(f'cleaning_cell imported from {cleaning_cell.__file__}, '
                           f'not from {source}')
    after_pass: list[dict] = []
    contact_margin: list[dict] = []       # per contact command: min margin, joint
    run_pass = InProcessCell.run_pass
    run_contact_path = SimCell.run_contact_path

    def run_pass_evaluated(self, setup_index, pass_number, request_id=''):
        out = run_pass(self, setup_index, pass_number, request_id)
        ev = self.evaluate()          # ground truth, evaluation only
        after_pass.append({'area_cm2': ev['area_needing_a_pass_cm2'],
                           'paint_left': ev['paint_volume_left']})
        return out

    def run_contact_sampled(self, *args, **kwargs):
        arm = self.world.arms['cleaner']
        lower, upper = np.asarray(arm.lower, float), np.asarray(arm.upper, float)
        rec = {'margin_rad': float('inf'), 'joint': -1, 'steps': 0}

        def on_force(force, _orig=self._on_force):
            q = self.world.joint_positions('cleaner')
            m = np.minimum(q - lower, upper - q)
            j = int(m.argmin())
            rec['steps'] += 1
            if m[j] < rec['margin_rad']:
                rec['margin_rad'], rec['joint'] = float(m[j]), j
            _orig(force)

        self._on_force = on_force     # the contact runner calls it once per step
        try:
            return run_contact_path(self, *args, **kwargs)
        finally:
            del self._on_force
            contact_margin.append(rec)

    InProcessCell.run_pass = run_pass_evaluated
    SimCell.run_contact_path = run_contact_sampled
    log = Log()
    t0 = time.perf_counter()
    state, summary = run(part, out, rounds, log)
    wall = time.perf_counter() - t0
    return {'part': part, 'rounds': rounds, 'state': state, 'summary': summary,
            'after_pass': after_pass, 'contact_margin': contact_margin, 'wall_s': wall}


# ---------------------------------------------------------------------------- metrics
def _commands(state: dict) -> list[dict]:
    return [c for p in state['passes'] for c in p.get('commands', [])] + list(
        state.get('commands', []))


def _category(reason: str) -> str:
    from cleaning_cell.core.job.executor import stop_category  # noqa: PLC0415
    return stop_category(reason)


_FACES: dict[str, object] = {}


def _face_areas(part: str):
    """(F,) m^2 of the part's triangles (the code measured builds the part)."""
    if part not in _FACES:
        from cleaning_cell.configured import build_part  # noqa: PLC0415
        _FACES[part] = build_part(part).mesh.face_areas
    return _FACES[part]


def _area_cm2(part: str, passes) -> float:
    """Ground truth: area (cm^2) of the triangles with at least half a layer left."""
    import numpy as np  # noqa: PLC0415
    p = np.asarray(passes, float)
    return float(_face_areas(part)[p >= 0.5].sum() * 1e4)


def _observed_area(part: str, ev: dict | None) -> float:
    """The ground-truth area recorded beside an observation: the in-process cell's
    ``area_needing_a_pass_cm2``, or from the graph's per-triangle ``gt_passes``."""
    if not ev:
        return float('nan')
    if 'area_needing_a_pass_cm2' in ev:
        return float(ev['area_needing_a_pass_cm2'])
    if 'gt_passes' in ev:
        return _area_cm2(part, ev['gt_passes'])
    return float('nan')


def metrics(res: dict) -> dict:
    """The benchmark's figures from one job's result. Removal: ground truth at the first
    observation -> at the end of the job (after its last pass: the bench's evaluation after
    every pass in-process, the sim driver's state file for the graph; else the last observation
    with a ground-truth record)."""
    state, summary, part = res['state'], res['summary'], res['part']
    obs_areas = [_observed_area(part, o.get('evaluation')) for o in state['observations']]
    first = obs_areas[0] if obs_areas else float('nan')
    known = [a for a in obs_areas if a == a]
    if res['after_pass']:
        last, last_from = res['after_pass'][-1]['area_cm2'], 'after the last pass'
    elif res.get('final_passes') is not None:
        last, last_from = _area_cm2(part, res['final_passes']), 'the sim driver\'s state file'
    else:
        last, last_from = (known[-1] if known else float('nan')), 'the last observation'
    cmds = _commands(state)
    stops, refusals, reasons = Counter(), Counter(), Counter()
    for c in cmds:
        if c.get('outcome') == 'aborted':
            stops[_category(str(c.get('reason', '')))] += 1
            reasons[f"stopped ({c.get('kind')}): {str(c.get('reason', ''))[:90]}"] += 1
        elif c.get('outcome') not in ('succeeded', None):
            refusals[_category(str(c.get('reason', '')))] += 1
            reasons[f"refused ({c.get('kind')}): {str(c.get('reason', ''))[:90]}"] += 1
    free = [c for c in cmds if c.get('kind') != 'contact']
    # 'none': refused before the planner ran (start or goal in collision)
    tried = [c for c in free if c.get('method') not in ('', 'straight', 'none', None)]
    ompl = [c for c in tried if c.get('outcome') != 'refused']
    plan_t = [float(c.get('planning_time', 0.0)) for c in free]
    robot = sum(float(c.get('duration', 0.0)) for c in cmds)
    removed = first - last
    passes = []
    before = first
    for p, ev in zip(state['passes'], res['after_pass'] or [None] * len(state['passes']),
                     strict=True):
        after = ev['area_cm2'] if ev else float('nan')
        passes.append({'round': p['round'], 'setup': p['setup_index'] + 1,
                       'pass': p['pass_number'], 'outcome': p['outcome'],
                       'contact_s': float(p.get('contact_time', 0.0)),
                       'removed_cm2': before - after, 'after_cm2': after})
        before = after if ev else before
    margins = [m for m in res['contact_margin'] if m['steps'] > 0]
    mmin = min(margins, key=lambda m: m['margin_rad']) if margins else None
    import math  # noqa: PLC0415
    return {
        'part': res['part'], 'rounds': state.get('round', 0), 'clean': bool(state.get('clean')),
        'end_reason': state.get('end_reason', ''),
        'observations': len(state['observations']), 'passes': len(state['passes']),
        'first_cm2': first, 'last_cm2': last, 'removed_cm2': removed,
        'removed_frac': removed / first if first > 0 else float('nan'),
        'last_from': last_from, 'observed_cm2': obs_areas,
        'per_pass': passes, 'stops': dict(stops), 'refusals': dict(refusals),
        'reasons': dict(reasons),
        'contact_steps': sum(m['steps'] for m in margins),
        'min_margin_deg': math.degrees(mmin['margin_rad']) if mmin else float('nan'),
        'min_margin_joint': mmin['joint'] + 1 if mmin else 0,
        'free_moves': len(free), 'ompl_moves': len(ompl),
        'ompl_failed': len(tried) - len(ompl),
        'plan_sum_s': sum(plan_t), 'plan_median_s': statistics.median(plan_t) if plan_t else 0.0,
        'ompl_median_s': (statistics.median(float(c.get('planning_time', 0.0)) for c in ompl)
                          if ompl else 0.0),
        'ompl_failed_s': sum(float(c.get('planning_time', 0.0)) for c in tried
                             if c.get('outcome') == 'refused'),
        'setups_planned': sum(len(p['passes']) for p in state['plans']),
        'setups_presented': len(state.get('executed_setups', [])),
        'setup_changes': sum(1 for c in cmds if c.get('kind') == 'holder'
                             and c.get('outcome') == 'succeeded'),
        'motions': len(cmds),
        'robot_s': robot, 'contact_s': sum(float(p.get('contact_time', 0.0))
                                           for p in state['passes']),
        'rate': removed / robot if robot > 0 else 0.0,
        'report_rate': summary.get('cleaning_rate_cm2_s', float('nan')),
        'wall_s': float(summary.get('wall_time_s', res.get('wall_s', 0.0))),
        # the sequencer's own clock, start of the job to its end, the same code in both
        # modes (the graph's nodes are up before it starts; job_client's wall includes that)
        'job_s': float(state.get('elapsed_s', float('nan'))),
    }


def median_metrics(runs: list[dict]) -> dict:
    """Numeric fields: the median over the repeats whose job ran (observed and was evaluated at
    least once); the rest from the median-removal one. ``failures``: the end reasons of the
    repeats that did not run (all of them when none ran: then the first is returned)."""
    ran = [r for r in runs if r['observations'] > 0 and r['removed_frac'] == r['removed_frac']]
    failures = [r['end_reason'] for r in runs if r not in ran]
    if not ran:
        return dict(runs[0], repeats=len(runs), failures=failures)
    ordered = sorted(ran, key=lambda r: r['removed_frac'])
    out = dict(ordered[len(ordered) // 2], repeats=len(runs), failures=failures)
    for k, v in ran[0].items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            out[k] = statistics.median(r[k] for r in ran)
    return out


# ---------------------------------------------------------------------------- running
def export_commit(commit: str, dest: Path) -> str:
    """``git archive`` of ``commit`` into ``dest``; returns the full hash."""
    full = subprocess.run(['git', '-C', str(ROOT), 'rev-parse', commit], check=True,
                          capture_output=True, text=True).stdout.strip()
    arch = subprocess.run(['git', '-C', str(ROOT), 'archive', full], check=True,
                          capture_output=True).stdout
    subprocess.run(['tar', '-x', '-C', str(dest)], input=arch, check=True)
    return full


def run_child(source: Path, part: str, rounds: int, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    result = out / 'bench.json'
    cmd = [sys.executable, str(Path(__file__).resolve()), '--child', '--source', str(source),
           '--part', part, '--rounds', str(rounds), '--out', str(out)]
    t0 = time.perf_counter()
    with open(out / 'child.log', 'w') as logf:
        proc = subprocess.run(cmd, stdout=logf, stderr=subprocess.STDOUT, cwd=str(source))
    wall = time.perf_counter() - t0
    if proc.returncode != 0 or not result.exists():
        tail = (out / 'child.log').read_text().splitlines()[-5:]
        return {'part': part, 'failed': f'exit {proc.returncode}: ' + ' | '.join(tail),
                'process_wall_s': wall}
    res = json.loads(result.read_text())
    res['process_wall_s'] = wall
    return res


def _venv_ready(source: Path) -> str:
    """Why this interpreter's venv cannot run the graph job of ``source`` as it is ('' = it
    can): run_job.sh calls setup_env.sh, which would install into the venv unless its stamp
    matches the requirements of the code measured; the bench never lets it install."""
    import hashlib  # noqa: PLC0415

    venv = Path(sys.prefix)
    if sys.prefix == sys.base_prefix:
        return f'{sys.executable} is not a venv\'s python: run the bench with .venv/bin/python'
    stamp = venv / '.cleaning_cell_deps'
    want = hashlib.sha256((source / 'requirements.txt').read_bytes()
                          + (source / 'constraints.txt').read_bytes()).hexdigest()
    if not stamp.is_file() or stamp.read_text().strip() != want:
        return (f'{venv} was not set up for the requirements of the code measured '
                f'(run scripts/setup_env.sh first)')
    return ''


def run_graph(source: Path, part: str, rounds: int, out: Path) -> dict:
    why = _venv_ready(source)
    if why:
        return {'part': part, 'failed': why, 'process_wall_s': 0.0}
    env = dict(os.environ, CLEANING_CELL_VENV=sys.prefix)
    env.pop('ROS_DOMAIN_ID', None)
    t0 = time.perf_counter()
    with open(out.parent / f'{out.name}.log', 'w') as logf:
        proc = subprocess.run(['bash', str(source / 'scripts' / 'run_job.sh'), '--part', part,
                               '--rounds', str(rounds), '--out', str(out)],
                              stdout=logf, stderr=subprocess.STDOUT, cwd=str(source), env=env)
    wall = time.perf_counter() - t0
    state_file, summary_file = out / 'job' / 'state.json', out / 'summary.json'
    if not state_file.exists() or not summary_file.exists():
        tail = (out.parent / f'{out.name}.log').read_text().splitlines()[-5:]
        return {'part': part, 'failed': f'exit {proc.returncode}: ' + ' | '.join(tail),
                'process_wall_s': wall}
    final = None
    npz = out / 'job' / 'cell_state.npz'
    if npz.exists():            # ground truth at the end (evaluation only)
        import numpy as np  # noqa: PLC0415

        from cleaning_cell.config import load_config  # noqa: PLC0415
        layer = load_config('sim.yaml').get_float('part.layer_thickness', lo=1e-9, hi=1e-2)
        with np.load(npz) as d:
            final = d['thickness'] / layer
    return {'part': part, 'state': json.loads(state_file.read_text()),
            'summary': json.loads(summary_file.read_text()), 'after_pass': [],
            'contact_margin': [], 'final_passes': final, 'process_wall_s': wall,
            'exit': proc.returncode}


# ---------------------------------------------------------------------------- output
def _fmt_counts(d: dict) -> str:
    return ', '.join(f'{k} {v}' for k, v in sorted(d.items())) if d else 'none'


def _f(x: float, spec: str) -> str:
    return 'n/a' if x != x else format(x, spec)


def part_table(rows: list[dict]) -> str:
    header = ['part', 'rounds', 'passes', 'stained area removed (first -> end cm^2)',
              'ended', 'stopped by the driver', 'refused before moving',
              'min joint margin in contact (deg)', 'free moves (by OMPL)',
              'free-move planning s (sum / median / OMPL median)',
              'setups planned / presented', 'robot s (contact)', 'rate cm^2/s', 'wall s']
    out = []
    for r in rows:
        if 'failed' in r:
            out.append([r['part'], 'failed', '', r['failed'][:200]] + [''] * (len(header) - 4))
            continue
        out.append([
            r['part'], r['rounds'], r['passes'],
            f"{_f(r['removed_frac'] * 100, '.1f')} % ({r['first_cm2']:.1f} -> "
            f"{r['last_cm2']:.1f})",
            'clean' if r['clean'] else r['end_reason'][:70],
            _fmt_counts(r['stops']), _fmt_counts(r['refusals']),
            (f"{r['min_margin_deg']:.2f} (J{r['min_margin_joint']})"
             if r['min_margin_joint'] else 'n/a'),
            f"{r['free_moves']} ({r['ompl_moves']}"
            + (f"; {r['ompl_failed']} found none" if r['ompl_failed'] else '') + ')',
            f"{r['plan_sum_s']:.2f} / {r['plan_median_s']:.3f} / {r['ompl_median_s']:.2f}",
            f"{r['setups_planned']} / {r['setups_presented']}",
            f"{r['robot_s']:.0f} ({r['contact_s']:.0f})", f"{r['rate']:.3f}",
            f"{r['wall_s']:.0f}"])
    return markdown_table(header, out)


def pass_table(rows: list[dict]) -> str:
    header = ['part', 'round', 'setup', 'pass', 'outcome', 'contact s', 'removed cm^2',
              'removed % of first', 'left cm^2']
    out = []
    for r in rows:
        if 'failed' in r:
            continue
        for p in r['per_pass']:
            out.append([r['part'], p['round'], p['setup'], p['pass'], p['outcome'],
                        f"{p['contact_s']:.1f}", _f(p['removed_cm2'], '.2f'),
                        _f(100 * p['removed_cm2'] / r['first_cm2'], '.1f'),
                        _f(p['after_cm2'], '.2f')])
    return markdown_table(header, out)


def graph_table(graph: dict, inproc: dict) -> tuple[str, list[str]]:
    header = ['job', 'passes', 'stained area removed (first -> end cm^2)', 'robot s',
              'job s (sequencer clock)', 'wall s (job_client / run)', 'wall s (end to end)',
              'ended']
    rows, notes = [], []
    for name, r in (('graph (scripts/run_job.sh)', graph), ('in-process', inproc)):
        if 'failed' in r:
            rows.append([name, 'failed', r['failed'][:200], '', '', '', '', ''])
            continue
        rows.append([name, r['passes'], f"{r['removed_frac'] * 100:.2f} % "
                     f"({r['first_cm2']:.1f} -> {r['last_cm2']:.1f})", f"{r['robot_s']:.0f}",
                     f"{r['job_s']:.1f}", f"{r['wall_s']:.1f}", f"{r['process_wall_s']:.1f}",
                     'clean' if r['clean'] else r['end_reason'][:70]])
    for name, r in (('graph', graph), ('in-process', inproc)):
        for why in r.get('failures', []):
            notes.append(f'{name}: one of the {r["repeats"]} jobs did not run (not in the '
                         f'medians): {why}')
    if 'failed' not in graph and 'failed' not in inproc:
        g, i = graph['removed_frac'], inproc['removed_frac']
        rel = (g / i - 1.0) if i > 0 else float('nan')
        ratio = graph['job_s'] / inproc['job_s']
        ratio_wall = graph['wall_s'] / inproc['wall_s']
        ratio_e2e = graph['process_wall_s'] / inproc['process_wall_s']
        notes.append(f'Removal: graph {g:.2%} vs in-process {i:.2%}: '
                     f'{(g - i) * 100:+.2f} percentage points, {rel:+.2%} relative (target '
                     f'within +-1 %: {"met" if abs(rel) <= 0.01 else "not met"}).')
        notes.append(f'Wall time: graph / in-process = {ratio:.2f}x (the job on the '
                     f'sequencer\'s clock, the target\'s measure: <= 1.5x '
                     f'{"met" if ratio <= 1.5 else "not met"}), {ratio_wall:.2f}x (job_client '
                     f'from its start, waiting for the nodes, vs run()), {ratio_e2e:.2f}x '
                     f'(end to end, node start-up and shutdown included)'
                     + ('.' if (graph['passes'], graph['observations'])
                        == (inproc['passes'], inproc['observations']) else
                        f'; not the same work: the graph ran {graph["passes"]} passes and '
                        f'{graph["observations"]} observations, in-process '
                        f'{inproc["passes"]} and {inproc["observations"]}.'))
        for name, r in (('graph', graph), ('in-process', inproc)):
            notes.append(f'{name}: ended "{r["end_reason"]}"; ground truth at the end from '
                         f'{r["last_from"]}; stopped by the driver: '
                         f'{_fmt_counts(r["stops"])}; refused: {_fmt_counts(r["refusals"])}; '
                         f'free moves {r["free_moves"]} ({r["ompl_moves"]} OMPL, planning '
                         f'{r["plan_sum_s"]:.2f} s).')
    return markdown_table(header, rows), notes


def _git(*args: str) -> str:
    return subprocess.run(['git', '-C', str(ROOT), *args], capture_output=True,
                          text=True).stdout.strip()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true',
                    help=f'only {GRAPH_PART} with 2 rounds (and its graph comparison)')
    ap.add_argument('--parts', default=','.join(PARTS), help='comma-separated part names')
    ap.add_argument('--rounds', type=int, default=3)
    ap.add_argument('--repeats', type=int, default=1, help='jobs per part (median)')
    ap.add_argument('--pairs', type=int, default=0,
                    help='graph / in-process pairs (median; default: --repeats)')
    ap.add_argument('--no-graph', action='store_true', help='skip the graph comparison')
    ap.add_argument('--commit', default='HEAD', help='the commit measured (default HEAD)')
    ap.add_argument('--worktree', action='store_true',
                    help='measure the checkout as it is instead of a commit')
    ap.add_argument('--keep', default='', help='keep the job folders here (default: temp)')
    ap.add_argument('--no-write', action='store_true', help='print only, no BENCHMARKS.md')
    # child mode (internal)
    ap.add_argument('--child', action='store_true', help=argparse.SUPPRESS)
    ap.add_argument('--source', default='', help=argparse.SUPPRESS)
    ap.add_argument('--part', default='', help=argparse.SUPPRESS)
    ap.add_argument('--out', default='', help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    pairs = args.pairs or args.repeats
    if args.child:
        res = _child(Path(args.source), args.part, args.rounds, Path(args.out))
        (Path(args.out) / 'bench.json').write_text(json.dumps(res, default=float))
        return 0

    parts = [GRAPH_PART] if args.quick else [p for p in args.parts.split(',') if p]
    rounds = 2 if args.quick else args.rounds
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix='bench_execution_') as tmp:
        work = Path(args.keep) if args.keep else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        if args.worktree:
            source, commit = ROOT, _git('rev-parse', 'HEAD')
            dirty = _git('status', '--porcelain', '--', 'cleaning_cell', 'config', 'scripts')
            measured = f'the working tree at {commit[:10]}' + (
                ' with uncommitted changes' if dirty else '')
        else:
            source = work / 'src'
            source.mkdir(exist_ok=True)
            commit = export_commit(args.commit, source)
            measured = f'commit {commit[:10]} (`git archive`, not the working tree)'
        sys.path.insert(0, str(source))      # stop_category etc. from the code measured
        print(f'measuring {measured}; load average {os.getloadavg()[0]:.2f}', flush=True)
        load = [os.getloadavg()[0]]
        rows = []
        for part in parts:
            runs = []
            for k in range(args.repeats):
                res = run_child(source, part, rounds, work / f'{part}_{k}')
                if 'failed' in res:
                    print(f'{part}: FAILED {res["failed"]}', flush=True)
                    runs = [res]
                    break
                m = metrics(res)
                m['process_wall_s'] = res['process_wall_s']
                runs.append(m)
                print(f"{part} [{k + 1}/{args.repeats}]: removed {m['removed_frac']:.1%} "
                      f"({m['first_cm2']:.1f} -> {m['last_cm2']:.1f} cm^2), "
                      f"{m['passes']} passes, stops {_fmt_counts(m['stops'])}, refused "
                      f"{_fmt_counts(m['refusals'])}, min margin {m['min_margin_deg']:.2f} deg, "
                      f"OMPL {m['ompl_moves']}/{m['free_moves']}, rate {m['rate']:.3f} cm^2/s, "
                      f"wall {m['wall_s']:.0f} s", flush=True)
            rows.append(runs[0] if 'failed' in runs[0] else median_metrics(runs))
            load.append(os.getloadavg()[0])
        graph = inproc = None
        if not args.no_graph:
            runs: dict[str, list[dict]] = {'graph': [], 'in-process': []}
            for k in range(pairs):          # back to back, graph first
                for name, fn in (('graph', run_graph), ('in-process', run_child)):
                    r = fn(source, GRAPH_PART, rounds,
                           work / f'{name.replace("-", "")}_{k}')
                    load.append(os.getloadavg()[0])
                    if 'failed' in r:
                        print(f'{name}: FAILED {r["failed"]}', flush=True)
                        runs[name] = [r]
                        continue
                    m = dict(metrics(r), process_wall_s=r['process_wall_s'])
                    runs[name].append(m)
                    print(f"{name} [{k + 1}/{pairs}]: removed {m['removed_frac']:.2%}, "
                          f"{m['passes']} passes, wall {m['wall_s']:.0f} s (end to end "
                          f"{m['process_wall_s']:.0f} s)", flush=True)
                if any('failed' in v[0] for v in runs.values()):
                    break
            graph, inproc = ((v[0] if 'failed' in v[0] else median_metrics(v))
                             for v in (runs['graph'], runs['in-process']))
    total = time.perf_counter() - t_start

    table = part_table(rows)
    print('\n' + table + '\n')
    passes = pass_table(rows)
    print(passes + '\n')
    reasons = []
    for r in rows:
        if 'failed' not in r and not r['clean']:
            reasons.append(f"- {r['part']}: ended: {r['end_reason']}")
        for why in r.get('failures', []):
            reasons.append(f"- {r['part']}: one of the {r['repeats']} jobs did not run: {why}")
        for text, n in sorted(r.get('reasons', {}).items(), key=lambda kv: -kv[1]):
            reasons.append(f"- {r['part']}: {n} x {text}")
    gtab, gnotes = ('', [])
    if graph is not None:
        gtab, gnotes = graph_table(graph, inproc)
        print(gtab + '\n' + '\n'.join(gnotes) + '\n')
    if reasons:
        print('\n'.join(reasons))
    if args.no_write:
        return 0
    cmd = 'python bench/execution.py' + (' --quick' if args.quick else '') + (
        f' --parts {args.parts}' if not args.quick and args.parts != ','.join(PARTS) else '') + (
        f' --repeats {args.repeats}' if args.repeats != 1 else '') + (
        f' --pairs {pairs}' if pairs != args.repeats else '')
    body = (
        '## Execution (`bench/execution.py`)\n\n'
        f'`{cmd}` ({total / 60:.1f} min), measuring {measured}. The whole job in-process '
        f'(`cleaning_cell.job.run`, {rounds} rounds, a fresh process per job, '
        f'{args.repeats} job(s) per part' + (', medians; the per-pass rows and the reasons '
                                             'from the job with the median removal'
                                             if args.repeats > 1 else '') + '), '
        'figures from the job state. Stained area: ground truth (evaluation only) of the '
        'triangles with at least half a paint layer left, first observation -> last; per pass '
        'from the sim evaluated after every pass (a bench hook around `InProcessCell.run_pass`). '
        'Stopped by the driver = outcome aborted; refused = not started (no IK, no clear path, '
        'the driver refused the input), by `stop_category`. Joint margin: the smallest distance '
        'of any cleaner joint to its limit over every physics step of every executed contact '
        'phase (approach and retract excluded; the planner keeps 5 deg, cell.yaml '
        'reachability.joint_margin_deg). Free moves: every command but the contact paths '
        '(parking, setup changes, approaches, transits, retreats, escapes); OMPL = planned '
        'around an obstacle (not the straight joint line); planning time from each command\'s '
        'record. Robot time: every command\'s duration (setup changes and parking included); '
        f'rate = removed area / robot time (the paper\'s physical cell: {PAPER_RATE} cm^2/s). '
        'Wall: the job\'s own clock (part build, sim start, perception model included). '
        'Load average during the run (the machine is shared): '
        + ', '.join(f'{x:.1f}' for x in load) + '.\n\n'
        f'{table}\n\n### Per pass\n\n{passes}\n')
    if reasons:
        body += '\nStops and refusals, by reason:\n\n' + '\n'.join(reasons) + '\n'
    if graph is not None:
        body += (f'\n### Graph vs in-process ({GRAPH_PART}, {rounds} rounds)\n\n'
                 f'{pairs} pair(s), ' + ('medians; ' if pairs > 1 else '')
                 + '`bash scripts/run_job.sh` (five node processes over DDS, the recorder '
                 'and job_client) and the in-process job (as above), back to back. Job s: '
                 'the sequencer\'s own clock from the start of the job to its end, the same '
                 'code measuring the same span in both modes (the graph\'s nodes are up '
                 'before it starts, as a cell\'s are before a job). Wall s: job_client from '
                 'its start (waiting for the nodes included) / `job.run()` (the part built '
                 'included). End to end: the whole command.\n\n'
                 f'{gtab}\n\n' + '\n'.join(f'- {n}' for n in gnotes) + '\n')
    write_section('execution', body)
    print(f'wrote section "execution" of BENCHMARKS.md ({machine()})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
