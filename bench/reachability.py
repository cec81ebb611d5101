"""Benchmark of the reachability tests: fast (analytic) vs exact (numerical IK) vertex checks per
second and their agreement, for the iiwa and the Puma 560. Writes section 'reachability'.

    python bench/reachability.py [--quick]

Cases per robot (all in the robot base frame, tool tilt tolerance and joint margin from
config/cell.yaml, the same for fast and exact):
  sine      random setups of the synthetic sine part (surfaces.make_surface('sine'), 1.6 x 1.6 x
            0.5 m, 28,800 faces, 86,400 vertex checks per setup = one reachable_patches call):
            part origin x ~ U[0.2, 1.0] m, y ~ U[-0.6, 0.6] m, alpha ~ U[0, 2 pi), and z such that
            the surface mid-height (0.25 m above the part origin) is within +-0.2 m of the
            shoulder height (iiwa 0.36 m, Puma 0.672 m).
  boundary  points concentrated at the workspace boundary, three equal parts: (1) wrist centre
            W at the outer shell r_max +- N(2 cm) with a random tool axis; (2) FK of random
            configurations with one limited joint (iiwa q2/q4/q6, Puma q1/q2/q3/q5) at its limit
            +- N(5 deg), TCP moved N(1 cm), axis tilted up to 1.5x the tolerance; (3) the same with
            the arm stretched (iiwa q4 ~ 0, Puma elbow straight).
Fast: checks per CPU-second of this process (median of 5 runs, one thread: the BLAS/OpenMP
thread variables are set to 1 before numpy loads), and wall-clock for reference.
Exact: solve_tool_ik per point (config seeds + home) on a random subsample of n checks; fast-vs-
exact agreement, false positives (fast yes, exact no) and false negatives (fast no, exact yes)
as fractions of n. An exact "no" that the fast method's witness joint solution disproves (FK
within 1e-6 m, tilt and limits) is an exact-IK miss; FP* counts the false positives left after
removing those.
"""
from __future__ import annotations

import os

for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS',
             'NUMEXPR_NUM_THREADS', 'VECLIB_MAXIMUM_THREADS'):
    os.environ[_var] = '1'

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.report import markdown_table, write_section  # noqa: E402
from cleaning_cell.config import load_config  # noqa: E402
from cleaning_cell.configured import load_robot  # noqa: E402
from cleaning_cell.core.geometry.surfaces import make_surface  # noqa: E402
from cleaning_cell.core.geometry.transforms import apply, make_transform, rotate  # noqa: E402
from cleaning_cell.core.kinematics.reachability import cone_basis, reachable_patches  # noqa: E402
from cleaning_cell.core.kinematics.robots import RobotModel  # noqa: E402
from cleaning_cell.settings.kinematics import (  # noqa: E402
    joint_margin_from_config,
    reachability_from_config,
)

SEED = 20240601


def sine_setups(shoulder_z: float, k: int, rng: np.random.Generator) -> list[np.ndarray]:
    """k random part poses (4, 4) in the robot base frame (see the module docstring)."""
    out = []
    for _ in range(k):
        z = shoulder_z - 0.25 + rng.uniform(-0.2, 0.2)
        out.append(make_transform((rng.uniform(0.2, 1.0), rng.uniform(-0.6, 0.6), z),
                                  (0.0, 0.0, rng.uniform(0.0, 2 * np.pi))))
    return out


def vertex_checks(T: np.ndarray, mesh) -> tuple[np.ndarray, np.ndarray]:
    """The (3F, 3) points and inward axes reachable_patches checks for setup T."""
    P = apply(T, mesh.vertices[mesh.faces.reshape(-1)])
    A = np.repeat(-rotate(T, mesh.face_normals), 3, axis=0)
    return P, A


def _tilt(axes: np.ndarray, max_angle: float, rng: np.random.Generator) -> np.ndarray:
    e1, e2 = cone_basis(axes)
    th = rng.uniform(0.0, max_angle, len(axes))
    ph = rng.uniform(0.0, 2 * np.pi, len(axes))
    return (np.cos(th)[:, None] * axes
            + np.sin(th)[:, None] * (np.cos(ph)[:, None] * e1 + np.sin(ph)[:, None] * e2))


def boundary_sample(robot: RobotModel, fast, n: int,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n points + axes concentrated at the workspace boundary (see the module docstring)."""
    g = fast.geometry
    k = n // 3
    r_max = fast.wrist_range[1]
    if robot.kind == 'iiwa':
        limited, stretch = (1, 3, 5), (3, 0.0)
    else:
        limited, stretch = (0, 1, 2, 4), (2, -g.gamma)    # q3 + gamma = 0: forearm in line
    # (1) outer shell
    u = rng.normal(size=(k, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    a = rng.normal(size=(k, 3))
    a /= np.linalg.norm(a, axis=1)[:, None]
    P1 = fast.shoulder + (r_max + rng.normal(0.0, 0.02, k))[:, None] * u + g.L * a
    # (2) one joint near a limit, (3) stretched arm
    parts = [(P1, a)]
    for mode in ('limit', 'stretch'):
        m = n - 2 * k if mode == 'stretch' else k
        Q = rng.uniform(robot.lower, robot.upper, size=(m, robot.nq))
        if mode == 'limit':
            j = rng.choice(limited, m)
            side = np.where(rng.random(m) < 0.5, robot.upper[j], robot.lower[j])
            Q[np.arange(m), j] = side + rng.normal(0.0, np.radians(5), m)
        else:
            Q[:, stretch[0]] = stretch[1] + rng.normal(0.0, np.radians(3), m)
        T = np.array([robot.fk(q) for q in Q])
        P = T[:, :3, 3] + rng.normal(0.0, 0.01, (m, 3))
        parts.append((P, _tilt(T[:, :3, 2], 1.5 * fast.tol, rng)))
    return np.concatenate([p for p, _ in parts]), np.concatenate([x for _, x in parts])


def time_fast(fn, repeats: int) -> tuple[float, float]:
    """Median (CPU seconds, wall seconds) of ``repeats`` calls of fn."""
    cpu, wall = [], []
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return statistics.median(cpu), statistics.median(wall)


def compare(robot, fast, exact, P, A, n_exact, rng) -> dict:
    """Exact IK on a random subsample of n_exact checks; agreement with fast."""
    idx = rng.choice(len(P), size=min(n_exact, len(P)), replace=False)
    p, a = P[idx], A[idx]
    ok_fast = fast.check(p, a)
    c0 = time.process_time()
    ok_exact = exact.check(p, a)
    t_exact = time.process_time() - c0
    fp = ok_fast & ~ok_exact
    misses = 0
    if fp.any():                       # exact said no: does the fast witness prove it wrong?
        w_ok, _ = fast.witness(p[fp], a[fp])
        misses = int(w_ok.sum())
    n = len(idx)
    return dict(n=n, exact_rate=n / t_exact, reach=ok_exact.mean(),
                agree=np.mean(ok_fast == ok_exact), fp=fp.sum() / n,
                fn=(~ok_fast & ok_exact).sum() / n, fp_star=(fp.sum() - misses) / n,
                misses=misses)


def run(quick: bool) -> str:
    cfg = load_config('cell.yaml')
    tol = cfg.get_float('tool.tilt_tolerance_deg')
    margin_deg = float(np.degrees(joint_margin_from_config(cfg)))
    n_setups, n_boundary, n_exact, repeats = (4, 30000, 150, 3) if quick else (20, 90000, 2000, 5)
    mesh = make_surface('sine')
    rows, notes = [], []
    for arm in ('cleaner', 'puma560'):
        robot = load_robot(arm, cfg)
        fast = reachability_from_config(robot, cfg, method='fast')   # tilt, joint margin
        exact = reachability_from_config(robot, cfg, method='exact')
        rng = np.random.default_rng(SEED)
        setups = sine_setups(float(fast.shoulder[2]), n_setups, rng)
        checks = [vertex_checks(T, mesh) for T in setups]
        n_sine = sum(len(p) for p, _ in checks)

        def sine_calls(fast=fast, setups=setups):
            for T in setups:
                reachable_patches(fast, T, mesh.vertices, mesh.faces, mesh.face_normals)

        PB, AB = boundary_sample(robot, fast, n_boundary, rng)
        chunk = 3 * mesh.n_faces

        def boundary_calls(fast=fast, PB=PB, AB=AB, chunk=chunk):
            for i in range(0, len(PB), chunk):
                fast.check(PB[i:i + chunk], AB[i:i + chunk])

        P_sine = np.concatenate([p for p, _ in checks])
        A_sine = np.concatenate([a for _, a in checks])
        for case, fn, n_fast, (P, A) in (('sine', sine_calls, n_sine, (P_sine, A_sine)),
                                         ('boundary', boundary_calls, len(PB), (PB, AB))):
            cpu, wall = time_fast(fn, repeats)
            res = compare(robot, fast, exact, P, A, n_exact, rng)
            fast_rate = n_fast / cpu
            rows.append([robot.kind, case, f'{n_fast:,}', f'{fast_rate:,.0f}',
                         f'{n_fast / wall:,.0f}', f'{res["exact_rate"]:,.1f}',
                         f'{fast_rate / res["exact_rate"]:,.0f}', res['n'],
                         f'{res["reach"]:.1%}', f'{res["agree"]:.2%}',
                         f'{res["agree"] + res["misses"] / res["n"]:.2%}', f'{res["fp"]:.2%}',
                         f'{res["fp_star"]:.2%}', f'{res["fn"]:.2%}', res['misses']])
            print(' | '.join(str(c) for c in rows[-1]), flush=True)
            if robot.kind == 'iiwa' and case == 'sine':
                notes.append(
                    f'iiwa sine targets: fast {fast_rate:,.0f} checks/s (>= 1,000,000: '
                    f'{"met" if fast_rate >= 1e6 else "NOT met"}), agreement '
                    f'{res["agree"]:.2%} (>= 99%: {"met" if res["agree"] >= 0.99 else "NOT met"})'
                    f', false positives {res["fp"]:.2%} (<= 0.5%: '
                    f'{"met" if res["fp"] <= 0.005 else "NOT met"}).')
    header = ['robot', 'case', 'fast checks', 'fast checks/s (CPU, median)',
              'fast checks/s (wall)', 'exact checks/s', 'fast/exact', 'n exact',
              'reachable (exact)', 'agreement', 'agreement*', 'FP', 'FP*', 'FN',
              'exact misses']
    body = ['## Reachability (`bench/reachability.py`' + (' --quick' if quick else '') + ')', '',
            f'Tool tilt tolerance {tol:g} deg, joint margin {margin_deg:g} deg (both tests); '
            f'{n_setups} sine setups per robot, '
            f'{n_boundary:,} boundary points, exact IK on {n_exact} random checks per case '
            f'({cfg.get_int("reachability.exact_seeds")} random seeds + home, seed '
            f'{cfg.get_int("reachability.exact_seed")}); fast timings median of {repeats} runs. '
            'FP / FN are fractions of the exact subsample; exact misses: exact IK said no but the '
            'fast witness q is confirmed by FK (a proof of reachability); FP* = FP minus those, '
            'agreement* counts them as reachable. Cases are described in the '
            "script's docstring. Figures from a shared 2-core machine: rerun on a quiet one.",
            '', markdown_table(header, rows), '', *notes]
    return '\n'.join(body)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--quick', action='store_true', help='fewer setups and exact checks')
    ap.add_argument('--no-write', action='store_true', help='print only, leave BENCHMARKS.md')
    args = ap.parse_args(argv)
    text = run(args.quick)
    print(text)
    if not args.no_write:
        write_section('reachability', text)


if __name__ == '__main__':
    main()
