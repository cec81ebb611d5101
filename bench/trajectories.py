"""Benchmark of trajectory generation (§VI): for the demo bowl's setup plan and the four synthetic
surfaces, the time to generate all passes (one core), planned coverage, overlap, contact segments
and repositioning time (what the executed job removes: bench/execution.py). Writes section
'trajectories' of BENCHMARKS.md.

    python bench/trajectories.py [--quick]

The bowl's plan comes from the setup planner (config/planner.yaml, as the node would plan it).
The synthetic surfaces (up to 1.6 m, too big for the holding arm) get one setup each at a fixed
part pose in front of the cleaning arm (the same as test/test_coverage.py) over the stained
patches the arm reaches there (fast reachability, the planner's criterion).
"""
from __future__ import annotations

import os

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')     # one core, before numpy loads

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.report import machine, markdown_table, write_section  # noqa: E402
from cleaning_cell.config import load_config  # noqa: E402
from cleaning_cell.configured import load_robot, pass_planner, setup_planner, stain_for  # noqa: E402
from cleaning_cell.core.geometry.surfaces import make_surface  # noqa: E402
from cleaning_cell.core.geometry.transforms import invert, make_transform  # noqa: E402
from cleaning_cell.core.kinematics.reachability import reachable_patches  # noqa: E402
from cleaning_cell.core.paths.pass_planner import PassPlan, PassPlanner  # noqa: E402
from cleaning_cell.core.paths.pass_sets import pass_patch_sets  # noqa: E402
from cleaning_cell.settings.kinematics import reachability_from_config  # noqa: E402

#: Part poses (world) of the synthetic surfaces' single setup; see test/test_coverage.py.
SYNTHETIC = {
    'sine': (0.07, 0.13, -0.15),
    'schwefel': (-0.01, -0.13, -0.01),
    'concave_bowl': (0.09, 0.12, 0.1),
    'hyperboloid': (0.24, -0.04, -0.32),
}


def bowl_case():
    """(mesh, [(setup index, T_world_part, patch ids, passes)]) of the demo bowl's plan."""
    from cleaning_cell.configured import build_part, demo_part_name  # noqa: PLC0415
    from cleaning_cell.core.setups.setup_planning import part_from_stain  # noqa: PLC0415

    cell = load_config('cell.yaml')
    cfg = load_config('planner.yaml').section('setup_planner.ros__parameters')
    prepared = build_part(demo_part_name())
    part = part_from_stain(prepared.mesh, prepared.stain)
    plan = setup_planner(cfg, cell).plan(part)
    setups = []
    for k in range(plan.n_setups):
        mine = plan.assignment == k
        setups.append((k, plan.poses[k], part.patch_ids[mine], part.passes[mine]))
    return prepared.mesh, setups, plan.summary()


def synthetic_case(name: str, cleaner):
    mesh = make_surface(name)
    stain = stain_for(name, mesh)
    T = make_transform(SYNTHETIC[name])
    stained = np.flatnonzero(stain > 0)
    reach = reachability_from_config(cleaner, load_config('cell.yaml'), method='fast')  # margin
    ok = reachable_patches(reach, invert(cleaner.T_world_base) @ T, mesh.vertices, mesh.faces,
                           mesh.face_normals, stained)
    ids = stained[ok]
    return mesh, [(0, T, ids, stain[ids].astype(np.int64))], \
        f'{ok.sum()} of {stained.size} stained patches reachable'


def generate_all(planner: PassPlanner, setups) -> list[PassPlan]:
    plans = []
    for k, T, ids, passes in setups:
        for i, target in enumerate(pass_patch_sets(ids, passes), start=1):
            plans.append(planner.plan_pass(T, target, i, k, holder=None))
    return plans


def run(name: str, mesh, setups, note: str, cleaner, repeats: int) -> dict:
    planner = pass_planner(mesh, cleaner)
    generate_all(planner, setups[:1])                           # warm caches (KD-trees)
    times, plans = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        plans = generate_all(planner, setups)
        times.append(time.perf_counter() - t0)
    cov = [p.coverage.coverage for p in plans]
    area = sum(p.coverage.target_area for p in plans)
    return {
        'part': name, 'setups': len(setups), 'passes': len(plans),
        'patches': int(sum(len(s[2]) for s in setups)),
        'time': statistics.median(times),
        'cov_min': min(cov),
        'cov_mean': float(np.average(cov, weights=[p.coverage.target_area for p in plans])),
        'overlap': sum(p.coverage.overlap_area for p in plans) / area if area else 0.0,
        'segments': sum(p.n_segments for p in plans),
        'repositions': sum(p.n_repositions for p in plans),
        't_c': sum(p.contact_time for p in plans),
        't_r': sum(p.reposition_time for p in plans),
        'unreachable': sum(p.unreachable_ids.size for p in plans),
        'note': note,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='one timing run per part')
    args = ap.parse_args(argv)
    repeats = 1 if args.quick else 5
    cleaner = load_robot('cleaner')
    rows = []
    mesh, setups, note = bowl_case()
    rows.append(run('demo_bowl (setup plan)', mesh, setups, note, cleaner, repeats))
    for name in SYNTHETIC:
        mesh, setups, note = synthetic_case(name, cleaner)
        rows.append(run(name, mesh, setups, note, cleaner, max(1, repeats // 2)))
    for r in rows:
        print(f"{r['part']:24s} {r['passes']} passes  {r['time']:6.2f} s  planned coverage min "
              f"{r['cov_min']:.4f}  overlap {r['overlap']:.2f}  segments {r['segments']}  "
              f"t_c {r['t_c']:.0f} s  t_r {r['t_r']:.0f} s  unreachable {r['unreachable']}")
    header = ['part', 'setups', 'passes', 'patches', 'time, all passes (s)',
              'planned coverage min', 'planned coverage (area-weighted)', 'overlap',
              'contact segments', 'repositioning moves', 't_c (s)', 't_r (s)',
              'unreachable patches']
    table = markdown_table(header, [[
        r['part'], r['setups'], r['passes'], r['patches'], f"{r['time']:.2f}",
        f"{r['cov_min']:.4f}", f"{r['cov_mean']:.4f}", f"{r['overlap']:.2f}", r['segments'],
        r['repositions'], f"{r['t_c']:.0f}", f"{r['t_r']:.0f}", r['unreachable']]
        for r in rows])
    notes = '\n'.join(f"- {r['part']}: {r['note']}" for r in rows)
    body = (
        '## Trajectory generation (§VI)\n\n'
        f'`python bench/trajectories.py{" --quick" if args.quick else ""}`: every pass of every '
        'setup (raster, contact segments, cleaning-arm IK along them, touch-up, repositioning, '
        'planned coverage), one core; time is the median of '
        f'{repeats} runs for the bowl ({max(1, repeats // 2)} for the synthetic parts). '
        'Planned coverage: share of each pass\'s target area whose triangle centroids come '
        'within the tip radius of a planned contact path (min over passes, and area-weighted; '
        'what the executed job removes is in the Execution section); overlap: target '
        'area swept more than once / target area; t_c / t_r: contact / repositioning time '
        'summed over the passes (t_r includes the approach, the moves between segments, the '
        'retreat home and the lead-in/out of each contact). Target: all passes of the bowl\'s '
        'plan in <= 5 s, planned coverage >= 0.99.\n\n'
        f'{table}\n\n{notes}\n')
    write_section('trajectories', body)
    print(f'wrote section "trajectories" of BENCHMARKS.md ({machine()})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
