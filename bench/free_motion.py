"""Benchmark: free-space moves of the demo bowl cell (core/motion), on one core.

    python bench/free_motion.py [--n 40] [--seed 0]

Three kinds of move, N each: the cleaner from home to an approach pose over the bowl (TCP 3 cm
above a random inner-surface point, tool axis along the inward normal, by IK), the cleaner
between two such approach poses (repositioning between passes), and the holder between two
random collision-free presentation poses near its home while the cleaner waits at home; plus a
stress set: the cleaner between random collision-free configurations anywhere in its limits.
Prints the median and 95th percentile planning time, the fraction that needed OMPL, failures,
and the median collision-check time. Figures only: BENCHMARKS.md is written elsewhere.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from cleaning_cell.config import load_config  # noqa: E402
from cleaning_cell.configured import build_part, load_robot  # noqa: E402
from cleaning_cell.core.geometry.transforms import invert  # noqa: E402
from cleaning_cell.core.kinematics.ik import solve_tool_ik  # noqa: E402
from cleaning_cell.core.motion.collision import CellCollision  # noqa: E402
from cleaning_cell.settings.motion import cell_collision, free_motion_planner  # noqa: E402

APPROACH = 0.03   # m above the surface (trajectory.yaml motion.clearance)


def approach_poses(cc: CellCollision, mesh, cell, n: int, rng: np.random.Generator,
                   margin: float) -> list[np.ndarray]:
    """Up to n cleaner configurations (7,) over random bowl faces, collision-free."""
    robot = load_robot('cleaner', cell)
    q_holder = np.array(cell.get('robots.holder.home'))
    T_part = cc.tcp_world('holder', q_holder) @ cc.T_flange_part
    base_inv = invert(robot.T_world_base)
    normals = mesh.face_normals @ T_part[:3, :3].T
    centres = mesh.face_centroids @ T_part[:3, :3].T + T_part[:3, 3]
    tcp_home = robot.fk_world(robot.home)[:3, 3]
    facing = np.where(np.einsum('ij,ij->i', normals, tcp_home - centres) > 0)[0]
    out: list[np.ndarray] = []
    tries = 0
    while len(out) < n and tries < 20 * n:
        tries += 1
        f = int(rng.choice(facing))
        p = centres[f] + APPROACH * normals[f]
        axis = -normals[f]
        res = solve_tool_ik(robot, base_inv[:3, :3] @ p + base_inv[:3, 3],
                            base_inv[:3, :3] @ axis, math.radians(10.0), q_seed=robot.home,
                            seeds=4, rng_seed=int(rng.integers(1 << 30)), margin=math.radians(5))
        if res.success and cc.is_valid(q_holder, res.q, margin=margin):
            out.append(res.q)
    return out


def presentation_poses(cc: CellCollision, cell, n: int, rng: np.random.Generator,
                       margin: float) -> list[np.ndarray]:
    """Up to n holder configurations near home, collision-free with the cleaner at home."""
    home = np.array(cell.get('robots.holder.home'))
    q_cleaner = np.array(cell.get('robots.cleaner.home'))
    lo = cc.lower['holder'] + math.radians(5)
    hi = cc.upper['holder'] - math.radians(5)
    out: list[np.ndarray] = []
    while len(out) < n:
        q = np.clip(home + rng.normal(0.0, 0.5, 7), lo, hi)
        part_z = (cc.tcp_world('holder', q) @ cc.T_flange_part)[2, 3]
        if part_z > 0.25 and cc.is_valid(q, q_cleaner, margin=margin):
            out.append(q)
    return out


def random_cleaner_poses(cc: CellCollision, cell, n: int, rng: np.random.Generator,
                        margin: float) -> list[np.ndarray]:
    """Up to n cleaner configurations uniform in the limits (5 deg inside), collision-free,
    tool face above 10 cm: hard moves, mostly around the part or the other arm."""
    q_holder = np.array(cell.get('robots.holder.home'))
    lo = cc.lower['cleaner'] + math.radians(5)
    hi = cc.upper['cleaner'] - math.radians(5)
    out: list[np.ndarray] = []
    while len(out) < n:
        q = rng.uniform(lo, hi)
        if cc.tcp_world('cleaner', q)[2, 3] > 0.1 and cc.is_valid(q_holder, q, margin=margin):
            out.append(q)
    return out


def summarise(name: str, results: list) -> None:
    ok = [r for r in results if r.ok]
    t = np.array([r.planning_time for r in results]) * 1000
    straight = [r.planning_time * 1000 for r in ok if r.method == 'straight']
    ompl = [r.planning_time * 1000 for r in ok if r.method != 'straight']
    print(f'{name:34s} n={len(results):3d}  median {np.median(t):7.1f} ms  '
          f'p95 {np.percentile(t, 95):7.1f} ms  OMPL {len(ompl) / max(1, len(results)):5.0%}  '
          f'failed {len(results) - len(ok)}')
    if straight:
        print(f'{"":34s} straight: median {np.median(straight):7.1f} ms ({len(straight)})')
    if ompl:
        print(f'{"":34s} OMPL:     median {np.median(ompl):7.1f} ms, '
              f'p95 {np.percentile(ompl, 95):7.1f} ms ({len(ompl)})')
    if ok:
        print(f'{"":34s} trajectory: median duration {np.median([r.duration for r in ok]):.2f} s,'
              f' median {np.median([len(r.waypoints) for r in ok]):.0f} waypoints')
    for r in results:
        if not r.ok:
            print(f'{"":34s} failed: {r.reason}')


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--n', type=int, default=40, help='moves per kind')
    ap.add_argument('--seed', type=int, default=0)
    args = ap.parse_args(argv)
    if hasattr(os, 'sched_setaffinity'):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    cell = load_config('cell.yaml')
    mesh = build_part('demo_bowl').mesh
    t = time.perf_counter()
    cc = cell_collision(cell, mesh.vertices, mesh.faces)
    print(f'demo bowl: {len(mesh.faces)} triangles; CellCollision built in '
          f'{time.perf_counter() - t:.2f} s; {len(cc._pairs)} pairs checked')
    planner = free_motion_planner(cell, cc)
    s = planner.settings
    print(f'{s.planner}, time limit {s.time_limit:g} s, max_step {s.max_step * 1000:.0f} mm, '
          f'margin {s.collision_margin * 1000:.0f} mm, seed {s.seed}')
    rng = np.random.default_rng(args.seed)
    qh = np.array(cell.get('robots.holder.home'))
    qc = np.array(cell.get('robots.cleaner.home'))
    # collision-check timing over random configurations near home
    ts, ts_pair, ts_clear = [], [], []
    for _ in range(500):
        a = np.clip(qh + rng.normal(0, 0.3, 7), cc.lower['holder'], cc.upper['holder'])
        b = np.clip(qc + rng.normal(0, 0.3, 7), cc.lower['cleaner'], cc.upper['cleaner'])
        t = time.perf_counter()
        cc.is_valid(a, b, margin=s.collision_margin)
        ts.append(time.perf_counter() - t)
        t = time.perf_counter()
        cc.is_valid_pairwise(a, b, margin=s.collision_margin)
        ts_pair.append(time.perf_counter() - t)
        if len(ts_clear) < 100:
            t = time.perf_counter()
            cc.clearance(a, b)
            ts_clear.append(time.perf_counter() - t)
    print(f'is_valid median {np.median(ts) * 1e6:.0f} us (broad phase), '
          f'{np.median(ts_pair) * 1e6:.0f} us (all pairs); clearance median '
          f'{np.median(ts_clear) * 1e3:.2f} ms')
    goals = approach_poses(cc, mesh, cell, args.n + 1, rng, s.collision_margin)
    holder = presentation_poses(cc, cell, args.n + 1, rng, s.collision_margin)
    wide = random_cleaner_poses(cc, cell, args.n + 1, rng, s.collision_margin)
    print(f'{len(goals)} cleaner approach poses, {len(holder)} holder presentation poses, '
          f'{len(wide)} random cleaner poses')
    summarise('cleaner home -> approach pose',
              [planner.plan('cleaner', qc, g, qh) for g in goals[:args.n]])
    summarise('cleaner approach -> approach',
              [planner.plan('cleaner', a, b, qh) for a, b in zip(goals[:-1], goals[1:],
                                                                 strict=True)])
    summarise('holder presentation -> presentation',
              [planner.plan_holder(a, b, qc) for a, b in zip(holder[:-1], holder[1:],
                                                             strict=True)])
    summarise('cleaner random -> random (stress)',
              [planner.plan('cleaner', a, b, qh) for a, b in zip(wide[:-1], wide[1:],
                                                                 strict=True)])
    return 0


if __name__ == '__main__':
    sys.exit(main())
