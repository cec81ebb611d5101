"""Benchmark: setup planning on the four synthetic surfaces of §IX-A (Tables II-V), for the Puma
560 (the paper's robot) and the LBR iiwa, written side by side with the paper into BENCHMARKS.md.

    python bench/setup_planning.py [--quick] [--robots puma560,iiwa] [--surfaces sine,...]

Reachability results are cached per case in cache/setup_planning/ (git-ignored): one call is a
pure function of the setup, so a rerun looks results up instead of recomputing them. Every n_rfc
reported is the number of distinct reachability calls the algorithm itself made; "reach s" is
n_rfc times the measured mean time of one call, "search s" the measured solver time.
"""
from __future__ import annotations

import argparse
import hashlib
import math
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.report import BENCHMARKS, markdown_table, write_section  # noqa: E402
from cleaning_cell.config import load_config  # noqa: E402
from cleaning_cell.configured import load_robot, stain_for  # noqa: E402
from cleaning_cell.core.geometry.surfaces import make_surface  # noqa: E402
from cleaning_cell.core.geometry.transforms import make_transform  # noqa: E402
from cleaning_cell.core.kinematics.registry import make_reachability  # noqa: E402
from cleaning_cell.core.setups.cost_model import CostModel, build_cover_problem  # noqa: E402
from cleaning_cell.core.setups.setup_milp import solve_milp  # noqa: E402
from cleaning_cell.core.setups.setup_planning import make_patch_reach, make_reach_fn  # noqa: E402
from cleaning_cell.core.setups.setup_sampling import (  # noqa: E402
    Candidates,
    CountingReach,
    fine_uniform,
    hierarchical,
    random_sampling,
)
from cleaning_cell.core.setups.setup_search import branch_and_bound  # noqa: E402
from cleaning_cell.core.setups.setup_space import SetupSpace, default_space  # noqa: E402
from cleaning_cell.settings.paths import process_from_config  # noqa: E402
from cleaning_cell.settings.setups import cost_model_from_config  # noqa: E402

CACHE = ROOT / 'cache' / 'setup_planning'
SURFACES = ('sine', 'schwefel', 'concave_bowl', 'hyperboloid')
ROBOTS = ('puma560', 'iiwa')
TILT_DEG = 10.0                       # tool axis within 10 deg of the inward normal (cell.yaml)
# Placement (the paper gives none): the sampled [0, 1 m] x [0, 1 m] region's corner in the
# robot base frame (region_xyz) and the height of the part frame (lowest point of the part)
# above the base frame origin (rest_z). The region lies in front of the robot, centred on its
# x axis: part centres 0..1 m ahead and -0.5..0.5 m to the side.
PLACEMENT = {
    'puma560': {'region_xyz': (0.0, -0.5, 0.0), 'rest_z': 0.0},
    'iiwa': {'region_xyz': (0.0, -0.5, 0.0), 'rest_z': -0.2},
}
FINE_STEPS = (0.05, 0.05, math.radians(10.0))     # Table II resolution: 50 mm, 50 mm, 10 deg
COARSE = (3, 3, 6)                                # first hierarchical grid: 54 setups
PAPER_COARSE = (3, 3, 4)                          # the paper's 36 (Table III, 'none' row)
KEEPS = ('refined', 'visited')                    # the paper's candidates, and ours
DESCENT_STEPS = FINE_STEPS                        # descent steps = the fine lattice spacing

PAPER_II = {'sine': (4, 36), 'schwefel': (1, 1), 'concave_bowl': (5, 531),
            'hyperboloid': (4, 751)}              # (setups in solution, non-dominated setups)
PAPER_II_NRFC = 16317
PAPER_III = {  # descent: {surface: (setups, n_rfc)}
    'none': {'sine': (5, 36), 'schwefel': (1, 36), 'concave_bowl': (6, 36),
             'hyperboloid': (5, 36)},
    'CA_XY': {'sine': (4, 536), 'schwefel': (1, 264), 'concave_bowl': (5, 574),
              'hyperboloid': (4, 457)},
    'CA_XY_A': {'sine': (5, 1074), 'schwefel': (1, 811), 'concave_bowl': (5, 1179),
                'hyperboloid': (4, 1089)},
    'CA_XYA': {'sine': (5, 659), 'schwefel': (1, 426), 'concave_bowl': (7, 1209),
               'hyperboloid': (5, 671)},
}
PAPER_IV = {  # descent: {surface: likelihood}; the paper lists 4 rows (CA_XY_T = CA_XY_alpha)
    'none': {'sine': 0.0, 'schwefel': 0.13, 'concave_bowl': 0.01, 'hyperboloid': 0.05},
    'CA_XY': {'sine': 0.19, 'schwefel': 0.35, 'concave_bowl': 0.21, 'hyperboloid': 0.32},
    'CA_XY_A': {'sine': 0.07, 'schwefel': 0.54, 'concave_bowl': 0.04, 'hyperboloid': 0.01},
    'CA_XYA': {'sine': 0.05, 'schwefel': 0.43, 'concave_bowl': 0.05, 'hyperboloid': 0.08},
}
PAPER_V = {  # (guiding, pruning): {surface: node expansions}
    (True, True): {'sine': 20286, 'concave_bowl': 353630, 'hyperboloid': 569},
    (False, True): {'sine': 39822, 'concave_bowl': 362208, 'hyperboloid': 679},
    (True, False): {'sine': 1176109, 'concave_bowl': 16240590, 'hyperboloid': 3104},
    (False, False): {'sine': 1188175, 'concave_bowl': 16242862, 'hyperboloid': 3138},
}


# --------------------------------------------------------------------------- cases

class ReachStore(dict):
    """setup key -> (P,) bool, loaded from and saved to an npz file; times every computation."""

    def __init__(self, path: Path, n_patches: int):
        super().__init__()
        self.path = path
        self.n_patches = n_patches
        self.compute_time = 0.0
        self.n_computed = 0
        self.dirty = False
        if path.exists():
            with np.load(path) as z:
                keys, bits = z['keys'], z['bits']
                self.compute_time = float(z['compute_time'])
                self.n_computed = int(z['n_computed'])
            cover = np.unpackbits(bits, axis=1, count=n_patches).astype(bool)
            for k, c in zip(map(tuple, keys.tolist()), cover, strict=True):
                c.setflags(write=False)
                super().__setitem__(k, c)

    def __setitem__(self, key, value) -> None:
        self.dirty = True
        super().__setitem__(key, value)

    def save(self) -> None:
        if not self.dirty:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        keys = np.array(list(self.keys()), dtype=np.float64)
        bits = np.packbits(np.array(list(self.values()), dtype=bool), axis=1)
        tmp = self.path.with_suffix('.tmp.npz')
        np.savez_compressed(tmp, keys=keys, bits=bits, compute_time=self.compute_time,
                            n_computed=self.n_computed)
        tmp.replace(self.path)
        self.dirty = False

    @property
    def mean_call(self) -> float:
        return self.compute_time / self.n_computed if self.n_computed else float('nan')


@dataclass
class Case:
    robot: str
    surface: str
    space: SetupSpace
    fn: object                     # sample -> (P,) bool, timed
    store: ReachStore
    areas: np.ndarray
    passes: np.ndarray
    fine_counts: list
    results: dict = field(default_factory=dict)
    raw: object = None             # sample -> (P,) bool, untimed and picklable (the workers')

    def reach(self) -> CountingReach:
        """A fresh counting wrapper over the shared store (its own n_rfc)."""
        return CountingReach(self.space, self.fn, self.store)


def make_case(robot_name: str, surface: str) -> Case:
    robot = load_robot(robot_name)
    reach = make_reachability(robot, 'fast', TILT_DEG)
    mesh = make_surface(surface)
    stain = stain_for(surface, mesh)
    ids = np.flatnonzero(stain > 0)
    place = PLACEMENT[robot_name]
    space = default_space(make_transform(place['region_xyz']),
                          make_transform((0.0, 0.0, place['rest_z'])))
    patch_reach = make_patch_reach(reach, mesh, ids, np.eye(4))
    raw = make_reach_fn(space, patch_reach, ids.size)
    tag = hashlib.sha1(repr((robot_name, surface, place, TILT_DEG, ids.size,
                             int(stain.sum()))).encode()).hexdigest()[:10]
    store = ReachStore(CACHE / f'{robot_name}_{surface}_{tag}.npz', ids.size)

    def timed(sample):
        t0 = time.perf_counter()
        out = raw(sample)
        store.compute_time += time.perf_counter() - t0
        store.n_computed += 1
        return out

    return Case(robot_name, surface, space, timed, store, mesh.face_areas[ids],
                stain[ids].astype(np.int64), space.counts_for_steps(FINE_STEPS), raw=raw)


def main_collect(robots, surfaces) -> None:
    """Fill the reach cache with the fine grid of every case (the expensive part)."""
    for r in robots:
        for s in surfaces:
            case = make_case(r, s)
            t0 = time.perf_counter()
            c = fine_uniform(case.space, case.reach(), case.fine_counts)
            case.store.save()
            print(f'{r:8s} {s:13s} fine grid: {c.n_rfc} calls, {len(c)} non-dominated, '
                  f'covered {c.covered.mean():.3f}, {time.perf_counter() - t0:.0f} s, '
                  f'mean call {case.store.mean_call * 1e3:.1f} ms', flush=True)


# --------------------------------------------------------------------------- runs

@dataclass
class Run:
    """One sampler run and its plan."""

    n_candidates: int
    n_rfc: int
    setups: int
    cost: float
    solver: str
    proved: bool
    sample_s: float              # measured sampler time (reach results looked up)
    reach_s: float               # n_rfc x mean measured reach call
    build_s: float
    solve_s: float
    extra: dict = field(default_factory=dict)


def plan_run(case: Case, cands: Candidates, cost: CostModel, time_limit: float,
             solver: str = 'milp', sample_s: float = 0.0) -> Run:
    t0 = time.perf_counter()
    pb = build_cover_problem(cands.cover, case.areas, case.passes, cost)
    build_s = time.perf_counter() - t0
    if solver == 'milp':
        r = solve_milp(pb, time_limit)
    else:
        r = branch_and_bound(pb, time_limit, lazy_rows=True)
    return Run(len(cands), cands.n_rfc, len(r.options), r.cost, r.solver, r.proved,
               sample_s, cands.n_rfc * case.store.mean_call, build_s, r.time,
               {'result': r, 'problem': pb})


def timed_sampler(fn, *args, **kw):
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t0


def run_table_ii(case: Case, cost: CostModel, bb_limit: float) -> dict:
    cands, t = timed_sampler(fine_uniform, case.space, case.reach(), case.fine_counts)
    milp = plan_run(case, cands, cost, 60.0, 'milp', t)
    pb = milp.extra['problem']
    bb = branch_and_bound(pb, bb_limit, lazy_rows=True)
    return {'candidates': cands, 'milp': milp, 'bb': bb, 'problem': pb}


def run_table_iii(case: Case, cost: CostModel, descents) -> dict:
    """{(coarse grid, descent, keep): Run}: every descent on our coarse grid, and CA_XY on the
    paper's, each keeping the refined setups only (the paper) or every setup visited."""
    out = {}
    runs = [(COARSE, d) for d in descents] + [(PAPER_COARSE, 'CA_XY')]
    for coarse, d in runs:
        for keep in KEEPS:
            cands, t = timed_sampler(hierarchical, case.space, case.reach(), coarse,
                                     case.fine_counts, d, DESCENT_STEPS,
                                     max_rfc=int(np.prod(case.fine_counts)), keep=keep)
            out[(coarse, d, keep)] = plan_run(case, cands, cost, 60.0, 'milp', t)
    return out


def run_table_iv(case: Case, cost: CostModel, descents, trials: int, opt: Run,
                 target: np.ndarray, time_limit: float, budget: float = math.inf) -> dict:
    """Likelihood that random sampling's candidates hold a plan as cheap as the fine-uniform
    optimum T* (they are points of the fine grid, so none is cheaper), each trial planned by
    the exact solver: a hit when its plan costs T*; undecided when it neither reached T* nor
    proved its optimum within the time bound. Trials of one (descent, keep) stop once
    ``budget`` s are spent (the number done is reported)."""
    out = {}
    for d in descents:
        for keep in KEEPS:
            hits = unknown = 0
            n_rfc, n_cand, secs, solve = [], [], [], []
            t_start = time.perf_counter()
            for k in range(trials):
                if time.perf_counter() - t_start > budget:
                    break
                cands, t = timed_sampler(random_sampling, case.space, case.reach(), 1000 + k,
                                         2000, d, DESCENT_STEPS, target, None, 100,
                                         case.fine_counts, keep=keep)
                t0 = time.perf_counter()
                pb = build_cover_problem(cands.cover, case.areas, case.passes, cost)
                r = solve_milp(pb, time_limit)
                hit = r.cost <= opt.cost * (1.0 + 1e-9)
                hits += hit
                unknown += not hit and not r.proved
                n_rfc.append(cands.n_rfc)
                n_cand.append(len(cands))
                solve.append(r.time)
                secs.append(t + time.perf_counter() - t0)
            done = len(secs)
            out[(d, keep)] = {'p': hits / max(done, 1), 'unknown': unknown,
                              'n_rfc': statistics.median(n_rfc),
                              'n_cand': statistics.median(n_cand),
                              'secs': statistics.median(secs),
                              'solve': statistics.median(solve), 'trials': done}
    return out


HEURISTICS = [(True, True), (False, True), (True, False), (False, False)]


def run_table_v(case: Case, cost: CostModel, max_exp: int, time_limit: float) -> dict:
    """Node expansions on the 36-setup coarse grid (the paper's Table V instance size), for the
    paper's search (branching on every setup, its bound) and ours (element branching, strong
    bound), each with the two heuristics on and off."""
    cands = fine_uniform(case.space, case.reach(), list(PAPER_COARSE))
    pb = build_cover_problem(cands.cover, case.areas, case.passes, cost)
    exact = solve_milp(pb, 30.0)
    out = {'n_candidates': len(cands), 'optimum': exact.cost, 'setups': len(exact.options),
           'milp_s': exact.time, 'milp_proved': exact.proved}
    for mode, kw in (('paper', {'bound': 'paper', 'branching': 'all'}),
                     ('paper+strong', {'bound': 'strong', 'branching': 'all'}),
                     ('ours', {'bound': 'strong', 'branching': 'element'})):
        for g, p in HEURISTICS:
            r = branch_and_bound(pb, time_limit, guiding=g, pruning=p, forced_move=True,
                                 max_expansions=max_exp, **kw)
            out[(mode, g, p)] = r
    return out


# --------------------------------------------------------------------------- report

def fmt_s(x: float) -> str:
    return f'{x:.2f}' if x < 10 else f'{x:.1f}' if x < 100 else f'{x:.0f}'


def report(results: dict, quick: bool, trials: int, elapsed: float) -> str:
    robots = [r for r in ROBOTS if r in results]
    out = ['## Setup planning (§IX-A, Tables II-V)', '',
           f'`python bench/setup_planning.py{" --quick" if quick else ""}` '
           f'({elapsed / 60:.1f} min). Paper: Puma 560, its placement and stains unknown. '
           'Here: the four surfaces of config/parts.yaml with their seeded 3-blob stains '
           '(4200-4800 stained faces, 1-3 passes), tool axis within 10 deg of the inward '
           'normal, the fast reachability of core/kinematics/reachability.py, cost model of '
           'config/planner.yaml (t_s 30 s, t_r 10 s per pass). Placement: the sampled '
           '[0, 1 m] x [0, 1 m] region lies in front of the robot: part centres 0..1 m ahead '
           'of the base and -0.5..0.5 m to the side, part resting at '
           + ', '.join(f'z = {PLACEMENT[r]["rest_z"]:+.2f} m ({r})' for r in ROBOTS)
           + ' in the base frame (the Puma shoulder is at 0.67 m, the iiwa\'s at 0.36 m). '
           'n_rfc = distinct reachability calls of the algorithm; reach s = n_rfc x the '
           'measured mean call; search s = measured solver time.', '']
    # Table II
    out += ['### Table II: fine uniform sampling (50 mm, 50 mm, 10 deg)', '']
    rows = []
    for r in robots:
        for sfc in SURFACES:
            res = results[r].get(sfc)
            if not res:
                continue
            t2 = res['ii']
            m, bb = t2['milp'], t2['bb']
            ps, pn = PAPER_II[sfc]
            rows.append([r, sfc, f'{m.setups} ({ps})', f'{m.n_candidates} ({pn})',
                         f'{m.n_rfc} ({PAPER_II_NRFC})', fmt_s(m.reach_s),
                         f'{m.cost:.0f}', 'yes' if m.proved else 'no', fmt_s(m.solve_s),
                         f'{bb.cost:.0f}', 'yes' if bb.proved else 'no', fmt_s(bb.time),
                         f'{bb.n_expansions}'])
    out.append(markdown_table(
        ['robot', 'surface', 'setups (paper)', 'non-dominated (paper)', 'n_rfc (paper)',
         'reach s', 'T* s', 'MILP proved', 'MILP s', 'B&B T s', 'B&B proved', 'B&B s',
         'B&B nodes'], rows))
    out += ['', 'MILP and B&B both use lazy rows (core/setups/setup_search.row_generation); T* is '
            'the plan time incl. the constant contact time. The paper counts 16317 = '
            '21 x 21 x 37 setups (alpha = 0 and 360 deg both); here alpha is periodic: '
            '21 x 21 x 36.', '']
    # Table III
    out += ['### Table III: hierarchical uniform sampling', '',
            'Coarse grid 3 x 3 x 6 (alpha every 60 deg; the paper\'s 36 = 3 x 3 x 4 is the last '
            'row of each case), spacing halved along x, y, alpha in turn; descent steps 50 mm / '
            '10 deg. A run stops when its candidates cover every stained patch, at the finest '
            'grid, or after as many calls as the fine grid (15876). Candidates: "refined" = the '
            'setups the descents end at (the paper); "visited" = every setup the run evaluated '
            '(ours: the same calls). Cells: setups in the plan, n_rfc; * = the plan costs the '
            'fine-uniform optimum T*.', '']
    rows = []
    for r in robots:
        for sfc in SURFACES:
            res = results[r].get(sfc)
            if not res or 'iii' not in res:
                continue
            fine = res['ii']['milp']
            keys = list(dict.fromkeys(k[:2] for k in res['iii']))      # run order
            for coarse, d in keys:
                cells = []
                for keep in KEEPS:
                    run = res['iii'][(coarse, d, keep)]
                    star = '*' if run.cost <= fine.cost * (1 + 1e-9) else ''
                    cells += [f'{run.setups}{star}', f'{run.n_rfc}',
                              f'{fine.n_rfc / max(run.n_rfc, 1):.0f}x',
                              fmt_s(run.sample_s + run.reach_s), fmt_s(run.solve_s)]
                ps, pn = PAPER_III[d][sfc]
                grid = ' x '.join(map(str, coarse))
                rows.append([r, sfc, fine.setups, grid, d, f'{ps} / {pn}'] + cells)
    out.append(markdown_table(
        ['robot', 'surface', 'fine setups', 'coarse', 'descent', 'paper setups / n_rfc',
         'refined: setups', 'n_rfc', 'fewer calls', 'sample s', 'MILP s',
         'visited: setups', 'n_rfc', 'fewer calls', 'sample s', 'MILP s'], rows))
    # Table IV
    out += ['', f'### Table IV: random sampling, likelihood of the fine-uniform optimum over '
            f'{trials} trials', '',
            'Random setups are drawn from the fine grid\'s points (seeds 1000..) and descents '
            'step by its spacing, so every reachability result is a lookup of the Table II grid '
            '(the paper samples continuously). Each trial is planned by the exact solver; a '
            'trial reaches the optimum when its plan costs T*; "undecided" = neither that nor a '
            'proved optimum within the time bound (counted as a miss). Each (descent, '
            'candidates) cell stops after its time budget; fewer trials are then noted.', '']
    rows = []
    for r in robots:
        for sfc in SURFACES:
            res = results[r].get(sfc)
            if not res or 'iv' not in res:
                continue
            for d in sorted({k[0] for k in res['iv']}, key=list(PAPER_IV).index):
                paper = PAPER_IV.get(d, {}).get(sfc)
                cells = []
                for keep in KEEPS:
                    v = res['iv'][(d, keep)]
                    cells += [f'{v["p"]:.2f}' + ('' if v['trials'] == trials
                                                 else f' ({v["trials"]} trials)'),
                              f'{v["unknown"]}', f'{v["n_rfc"]:.0f}',
                              f'{v["n_cand"]:.0f}', fmt_s(v['solve']), fmt_s(v['secs'])]
                rows.append([r, sfc, d, '-' if paper is None else f'{paper:.2f}'] + cells)
    out.append(markdown_table(['robot', 'surface', 'descent', 'paper',
                               'refined: P(opt)', 'undecided', 'median n_rfc', 'candidates',
                               'MILP s', 'trial s',
                               'visited: P(opt)', 'undecided', 'median n_rfc', 'candidates',
                               'MILP s', 'trial s'], rows))
    # Table V
    out += ['', '### Table V: node expansions, heuristics on/off', '',
            'On the 36-setup coarse grid (the paper: the sine with 36 uniform samples, 12 '
            'non-dominated). "paper" = Alg. 2 as written (branch on every setup reaching a '
            'remaining patch, bound t_s + min t_e); "+strong" = the same with the strong bound; '
            '"ours" = element branching + strong bound. Expansions until the search ended '
            '(proved); ">" = stopped at the node/time limit (then, in brackets, how far its '
            'best plan is from the optimum). The paper\'s bound ignores the contact time of all '
            'but one remaining setup; contact time (the same in every plan) is most of T here, '
            'so that bound prunes almost nothing.', '']
    rows = []
    for r in robots:
        for sfc in SURFACES:
            res = results[r].get(sfc)
            if not res or 'v' not in res:
                continue
            v = res['v']
            for g, p in HEURISTICS:
                cells = []
                for mode in ('paper', 'paper+strong', 'ours'):
                    run = v[(mode, g, p)]
                    txt = f'{run.n_expansions}' if run.proved else f'> {run.n_expansions}'
                    if not run.proved or abs(run.cost - v['optimum']) > 1e-6:
                        txt += f' ({run.cost - v["optimum"]:+.0f} s)'
                    cells.append(txt)
                paper = PAPER_V[(g, p)].get(sfc)
                rows.append([r, sfc, f'{v["n_candidates"]} / {v["setups"]}',
                             fmt_s(v['milp_s']) + ('' if v['milp_proved'] else ' (not proved)'),
                             'on' if g else 'off', 'on' if p else 'off',
                             '-' if paper is None else str(paper)] + cells)
    out.append(markdown_table(['robot', 'surface', 'non-dominated / setups', 'MILP s',
                               'guiding', 'pruning', 'paper', 'paper search', '+strong',
                               'ours'], rows))
    out += ['', '### Against the issue\'s targets', ''] + criteria(results) + ['']
    out += ['### Why the figures differ from the paper\'s', '', WHY]
    return '\n'.join(out)


WHY = (
    'The paper gives neither the robot placement nor the stains, so the instances differ: '
    'here each surface carries three seeded blobs (config/parts.yaml) and every mesh '
    'triangle is a patch (4200-4800 patches, nearly every one its own element), while the '
    'paper\'s patch count is not stated. With our placement most parts are cleanable in one or '
    'two setups, where the paper needed up to five; the Puma hyperboloid (the part is 1.2 m '
    'across, the Puma reaches 0.86 m from its shoulder) is the hard case with six. Fewer '
    'setups in the optimum mean fewer non-dominated setups are needed, so our counts in Table '
    'II are those of a much larger and finer-grained patch set (thousands of distinct cover '
    'sets), not comparable one to one. n_rfc of the fine grid is 21 x 21 x 36 = 15876 here '
    '(alpha periodic), 16317 = 21 x 21 x 37 in the paper. Table III: the paper\'s "refined" '
    'hierarchy misses the optimum on some cases here because a descent walks away from its '
    'start (the start may be the setup the optimum needs); keeping every visited setup costs no '
    'call and recovers it. The 60 deg coarse alpha keeps the first two levels on the 10 deg '
    'lattice of the fine grid; the paper\'s 90 deg reaches only 45 and 22.5 deg steps. Table '
    'IV: random setups are drawn from the fine grid here, so likelihoods are those of '
    'recovering a plan of the grid\'s optimum cost, and our stains need fewer setups, which '
    'makes a hit likelier. Table V: the paper\'s bound (t_s + min t_e) leaves out the contact '
    'time of every other remaining setup; with contact time the bulk of T it prunes little, '
    'and the element branching + strong bound cut the expansions by orders of magnitude.')


def criteria(results: dict) -> list[str]:
    """The issue's "done when" lines, each with the measured figures and yes / no."""
    lines = []
    for r in [x for x in ROBOTS if x in results]:
        for sfc in SURFACES:
            res = results[r].get(sfc)
            if not res:
                continue
            m, bb = res['ii']['milp'], res['ii']['bb']
            ok1 = m.proved and m.solve_s <= 10.0
            ok2 = abs(bb.cost - m.cost) <= 1e-6 * m.cost
            line = (f'- {r} {sfc}: MILP proves the fine-uniform optimum (gap 0) within 10 s: '
                    f'{"yes" if ok1 else "no"} ({fmt_s(m.solve_s)} s, '
                    f'{"proved" if m.proved else "not proved"}); B&B, T_max 60 s, same cost: '
                    f'{"yes" if ok2 else "no"} ({bb.cost:.1f} vs {m.cost:.1f} s, '
                    f'{fmt_s(bb.time)} s)')
            if 'iii' in res:
                for keep in KEEPS:
                    h = res['iii'][(COARSE, 'CA_XY', keep)]
                    ratio = m.n_rfc / max(h.n_rfc, 1)
                    ok3 = h.setups == m.setups and ratio >= 10
                    line += (f'; hierarchical CA_XY ({keep}) {h.setups} setups (fine {m.setups}) '
                             f'with {ratio:.1f}x fewer calls: {"yes" if ok3 else "no"}')
            if 'v' in res:
                line += '; node expansions for all four heuristic settings: yes'
            lines.append(line)
    return lines


# --------------------------------------------------------------------------- executor scaling

SCALING_WORKERS = (1, 2)
EXTRAPOLATE = (16, 64)


def _worker_cpu(ex) -> float:
    """CPU s (user + system) the executor's worker processes used so far."""
    import psutil  # noqa: PLC0415

    total = 0.0
    for pid in ex.worker_pids():
        try:
            t = psutil.Process(pid).cpu_times()
            total += t.user + t.system
        except psutil.Error:
            pass
    return total


def run_scaling_case(case: Case, workers: int) -> dict:
    """Fine-uniform sampling of ``case`` computed (no reach cache) on ``workers`` local
    processes: the parallel part (every grid setup, in work units) and the serial rest (the
    sampler reading the results, dominance elimination) timed apart."""
    import os  # noqa: PLC0415
    import resource  # noqa: PLC0415

    from cleaning_cell.core.setups.candidate_executor import (  # noqa: PLC0415
        ExecutorSettings,
        make_executor,
        measure_overhead,
    )
    from cleaning_cell.core.setups.parallel_sampling import ParallelReach  # noqa: PLC0415

    ex = make_executor(ExecutorSettings('processes', workers))
    try:
        empty = measure_overhead(ex, 200)                  # also starts the workers
        reach = CountingReach(case.space, case.raw)
        reach.parallel = ParallelReach(ex, case.raw)
        grid = case.space.grid(case.fine_counts)
        load0 = os.getloadavg()[0]
        cpu0 = resource.getrusage(resource.RUSAGE_SELF)
        wcpu0 = _worker_cpu(ex)
        t0 = time.perf_counter()
        reach.prefetch(grid)
        t_par = time.perf_counter() - t0
        units = list(ex.unit_times)
        cands = fine_uniform(case.space, reach, case.fine_counts)
        wall = time.perf_counter() - t0
        cpu1 = resource.getrusage(resource.RUSAGE_SELF)
        cpu = (cpu1.ru_utime - cpu0.ru_utime + cpu1.ru_stime - cpu0.ru_stime
               + _worker_cpu(ex) - wcpu0)
        load1 = os.getloadavg()[0]
    finally:
        ex.close()
    work = sum(units)
    return {'workers': workers, 'wall': wall, 'parallel': t_par, 'serial': wall - t_par,
            'cpu': cpu, 'work': work, 'units': len(units), 'n_rfc': cands.n_rfc,
            'overhead': max(workers * t_par - work, 0.0) / max(len(units), 1),
            'empty': empty, 'load': (load0, load1), 'candidates': cands}


def scaling_report(rows: list, cases: list, command: str) -> str:
    """The setup_scaling section: measured 1- and 2-worker runs, per-task cost, extrapolation."""
    out = ['## Setup planning on more workers (fine uniform, local processes)', '',
           f'`{command}`: the fine-uniform candidates (21 x 21 x 36 = 15876 setups) computed, '
           'not read from the reach cache, on 1 and 2 local worker processes '
           '(`executor.kind: processes`, auto work units: 4 per worker). Wall = the '
           'fine_uniform call; parallel = the grid evaluated in work units; serial = the rest '
           '(reading the results, dominance elimination) in the planner process; CPU = planner '
           'process + workers; work = worker seconds inside the units. Per-task overhead = '
           '(workers x parallel wall - work) / units (submission, pickling, transfer, '
           'waiting for the slowest unit); empty task = the same measured with empty units. '
           f'Cases: {", ".join(cases)}.', '',
           '| case | workers | wall s | parallel s | serial s | CPU s | work s | units | '
           'per-task overhead s | overhead / unit | empty task ms | speed-up | load avg '
           'before / after | same candidates |',
           '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for case, res in rows:
        base = res[0]
        for r in res:
            same = (np.array_equal(r['candidates'].samples, base['candidates'].samples)
                    and np.array_equal(r['candidates'].cover, base['candidates'].cover))
            per_unit = r['work'] / max(r['units'], 1)
            out.append(
                f'| {case} | {r["workers"]} | {fmt_s(r["wall"])} | {fmt_s(r["parallel"])} | '
                f'{fmt_s(r["serial"])} | {fmt_s(r["cpu"])} | {fmt_s(r["work"])} | {r["units"]}'
                f' | {r["overhead"]:.3f} | {r["overhead"] / per_unit:.1%} | '
                f'{r["empty"] * 1e3:.2f} | {base["wall"] / r["wall"]:.2f}x | '
                f'{r["load"][0]:.1f} / {r["load"][1]:.1f} | {"yes" if same else "NO"} |')
    import os  # noqa: PLC0415

    cores = os.cpu_count() or 1
    worst = max(max(r['load']) for _, res in rows for r in res)
    if worst > 0.5 * cores:
        out += ['', f'**The machine was shared while this ran** (load average up to {worst:.1f} '
                f'on {cores} cores, mostly other users\' jobs): wall and work seconds include '
                'waiting for a core, the workers got less than a core each (CPU s < wall s), '
                'so the 2-worker speed-up says more about the other load than about this '
                f'code. Re-run on a quiet machine: `{command}`.']
    out += ['', '**Extrapolated** (not measured): T(N) = serial + (work_1 + 4 N o) / N, '
            'with work_1 and serial from the 1-worker run, o the per-task overhead of the '
            '2-worker run and 4 N work units; assumes every worker as fast as one core here '
            '(no memory or network contention), the per-task cost of the cluster as measured '
            'locally (a remote dask scheduler adds a network round trip per unit, '
            'milliseconds over a LAN), and the same serial part '
            '(Amdahl, serial fraction f = serial / wall of the 1-worker run).', '',
            '| case | serial fraction f | ' + ' | '.join(f'T({n}) s | speed-up {n}'
                                                      for n in EXTRAPOLATE) + ' |',
            '|---|---|' + '---|---|' * len(EXTRAPOLATE)]
    for case, res in rows:
        one, two = res[0], res[-1]
        f = one['serial'] / one['wall']
        cells = []
        for n in EXTRAPOLATE:
            t = one['serial'] + (one['work'] + 4 * n * two['overhead']) / n
            cells += [fmt_s(t), f'{one["wall"] / t:.1f}x']
        out.append(f'| {case} | {f:.3f} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(out)


def main_scaling(robots, surfaces, command: str, write: bool) -> int:
    rows = []
    for r in robots:
        for sfc in surfaces:
            case = make_case(r, sfc)
            res = []
            for w in SCALING_WORKERS:
                got = run_scaling_case(case, w)
                res.append(got)
                print(f'{r:8s} {sfc:13s} {w} workers: wall {got["wall"]:.1f} s (parallel '
                      f'{got["parallel"]:.1f}, serial {got["serial"]:.2f}), CPU '
                      f'{got["cpu"]:.1f} s, {got["units"]} units, per-task overhead '
                      f'{got["overhead"] * 1e3:.1f} ms (empty {got["empty"] * 1e3:.2f} ms), '
                      f'speed-up {res[0]["wall"] / got["wall"]:.2f}x, load '
                      f'{got["load"][0]:.1f}/{got["load"][1]:.1f}', flush=True)
            rows.append((f'{r} {sfc}', res))
    body = scaling_report(rows, [c for c, _ in rows], command)
    if write:
        write_section('setup_scaling', body)
        print(f'wrote the setup_scaling section of {BENCHMARKS}')
    else:
        print(body)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--quick', action='store_true', help='fewer trials and smaller limits')
    ap.add_argument('--collect', action='store_true', help='only fill the reach cache')
    ap.add_argument('--robots', default=','.join(ROBOTS))
    ap.add_argument('--surfaces', default=','.join(SURFACES))
    ap.add_argument('--iv-budget', type=float, default=120.0,
                    help='s of Table IV trials per (case, descent, candidates)')
    ap.add_argument('--no-write', action='store_true', help='print, do not write BENCHMARKS.md')
    ap.add_argument('--scaling', action='store_true',
                    help='only the fine-uniform cases on 1 and 2 local worker processes '
                         '(computed, not cached): the setup_scaling section')
    a = ap.parse_args(argv)
    robots, surfaces = a.robots.split(','), a.surfaces.split(',')
    if a.scaling:
        cmd = 'python bench/setup_planning.py --scaling'
        if a.robots != ','.join(ROBOTS):
            cmd += f' --robots {a.robots}'
        if a.surfaces != ','.join(SURFACES):
            cmd += f' --surfaces {a.surfaces}'
        return main_scaling(robots, surfaces, cmd, not a.no_write)
    if a.collect:
        main_collect(robots, surfaces)
        return 0
    t_start = time.perf_counter()
    cost = cost_model_from_config(load_config('planner.yaml').section(
        'setup_planner.ros__parameters'), load_config('cell.yaml'),
        process_from_config(load_config('process.yaml')).speed)
    trials = 10 if a.quick else 100
    descents_iii = ['none', 'CA_XY', 'CA_XY_A', 'CA_XYA']
    descents_iv = ['none', 'CA_XY', 'CA_XY_A', 'CA_XYA']       # the paper's Table IV rows
    results: dict = {}
    for r in robots:
        results[r] = {}
        for sfc in surfaces:
            t0 = time.perf_counter()
            case = make_case(r, sfc)
            res = results[r][sfc] = {}
            res['ii'] = run_table_ii(case, cost, 20.0 if a.quick else 60.0)
            res['iii'] = run_table_iii(case, cost, descents_iii)
            target = res['ii']['candidates'].covered
            res['iv'] = run_table_iv(case, cost, descents_iv, trials, res['ii']['milp'], target,
                                     5.0 if a.quick else 10.0, a.iv_budget)
            res['v'] = run_table_v(case, cost, 10_000 if a.quick else 50_000,
                                       2.0 if a.quick else 8.0)
            case.store.save()
            m = res['ii']['milp']
            h = res['iii'][(COARSE, 'CA_XY', 'visited')]
            print(f'{r:8s} {sfc:13s} {time.perf_counter() - t0:6.1f} s: fine {m.setups} setups '
                  f'T {m.cost:.0f} ({"proved" if m.proved else "not proved"}, MILP '
                  f'{m.solve_s:.1f} s); hierarchical CA_XY/visited {h.setups} setups '
                  f'n_rfc {h.n_rfc}', flush=True)
    body = report(results, a.quick, trials, time.perf_counter() - t_start)
    if a.no_write:
        print(body)
    else:
        write_section('setup_planning', body)
        print(f'wrote the setup_planning section of {BENCHMARKS}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
