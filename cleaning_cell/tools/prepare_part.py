"""Prepare a part once: build or load its mesh, subdivide, validate, stain; write it to a folder.

The command line over :mod:`cleaning_cell.core.geometry.parts` (where building, checking,
writing and loading a prepared part live), plus the optional cell checks (``--check-cell``: the
cell holds the part without collision and the cleaning arm reaches some of it). Writes
``<out>/<name>/mesh.ply`` (triangle index = patch id), ``stain.npy`` ((F,) int8 passes, the
ground truth) and ``part.json``; every node then loads the same files with
:func:`~cleaning_cell.core.geometry.parts.load_prepared`.

    python -m cleaning_cell.tools.prepare_part --part demo_bowl --out out/parts
    python -m cleaning_cell.tools.prepare_part --mesh bowl.stl --max-face-area 1e-5 \\
        --stain-faces 1000 --seed 1 --name foo
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from cleaning_cell.config import Config, ConfigError, load_config
from cleaning_cell.configured import prepare_part, setup_planner
from cleaning_cell.core.geometry.mesh import MeshError, PartMesh
from cleaning_cell.core.geometry.parts import MAX_FACES, PreparedPart, load_prepared_part


def cell_fit_problems(mesh: PartMesh, views: int = 1, cell: Config | None = None) -> list[str]:
    """Why the cell cannot hold this part (empty: it can): the part on the holder's flange
    (cell.yaml grasp) collides with the table, an arm or the holder itself in one of the first
    ``views`` observation configurations of cell.yaml (the first is the holder's home, where
    it presents the part), the cleaner at home. Checked with the planner's collision model
    (core/motion/collision.py), before anything moves; about 0.3-1 s.
    """
    from cleaning_cell.inprocess import observation_views  # noqa: PLC0415
    from cleaning_cell.settings.motion import cell_collision  # noqa: PLC0415

    cell = cell if cell is not None else load_config('cell.yaml')
    configs = observation_views(cell)
    if not 1 <= views <= len(configs):
        raise ValueError(f'views must be in 1..{len(configs)} (cell.yaml observation.views), '
                         f'got {views}')
    collision = cell_collision(cell, mesh.vertices, mesh.faces)
    q_cleaner = cell.get_vector('robots.cleaner.home', 7)
    extent = mesh.bounds[1] - mesh.bounds[0]
    size = ' x '.join(f'{e:.3f}' for e in extent)
    problems = []
    for k in range(views):
        hits = [p for p in collision.collisions(configs[k], q_cleaner) if 'part' in p]
        if hits:
            problems.append(f'at observation view {k} (holder {np.round(configs[k], 2).tolist()}'
                            f' rad) the part ({size} m) touches: {", ".join(hits)}')
    return problems


def cell_reach(mesh: PartMesh, planner: Config | None = None, cell: Config | None = None,
               n_faces: int = 300, time_limit: float = 5.0) -> tuple[float, int]:
    """How much of the part the cleaning arm can reach at all: the fraction of ``n_faces``
    faces spread over the part (every k-th) that some setup of the planner's space reaches
    with the tool axis near the normal, the holder presenting it (the setup planner's own
    sampling, stopped after ``time_limit`` s). Returns (fraction, setups evaluated)."""
    from cleaning_cell.core.setups.setup_planning import Part  # noqa: PLC0415

    cell = cell if cell is not None else load_config('cell.yaml')
    if planner is None:
        planner = load_config('planner.yaml').section('setup_planner.ros__parameters')
    ids = np.unique(np.linspace(0, mesh.n_faces - 1, min(n_faces, mesh.n_faces)).astype(int))
    part = Part(mesh, ids, np.ones(ids.size, np.int64), np.asarray(mesh.face_areas)[ids])
    pl = setup_planner(planner, cell)
    cands = pl.candidates_for(part, time.perf_counter() + time_limit)
    return float(cands.covered.mean()) if ids.size else 0.0, int(cands.n_rfc)


def summary(prepared: PreparedPart) -> str:
    """One line describing a prepared part."""
    i = prepared.info
    s = i['stain']
    per = '/'.join(str(s['faces_per_pass'].get(str(k), 0)) for k in range(1, s['max_passes'] + 1))
    where = f' -> {prepared.folder}' if prepared.folder else ''
    return (f'{i["name"]}: {i["n_faces"]} faces, {i["total_area"] * 1e4:.1f} cm^2, max face '
            f'{i["face_area"]["max"] * 1e6:.2f} mm^2 (limit {i["max_face_area"] * 1e6:.2f}); '
            f'stain {s["n_faces"]} faces, {s["area"] * 1e4:.1f} cm^2, passes 1..'
            f'{s["max_passes"]}: {per}, seed {s["seed"]}{where}')


def main(argv: list[str] | None = None) -> int:
    """Command line entry point; returns the exit code (2 on bad input)."""
    parser = argparse.ArgumentParser(
        prog='prepare_part', description='Write a prepared part mesh and its stain ground truth.')
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument('--part', help='a part name from config/parts.yaml')
    src.add_argument('--mesh', help='an STL/OBJ/PLY mesh file (metres unless --scale)')
    src.add_argument('--check', metavar='FOLDER',
                     help='only check a prepared part folder (as every node loads it)')
    parser.add_argument('--out', default='out/parts', help='output root (default out/parts)')
    parser.add_argument('--name', help='part name = output sub-folder (default part/file stem)')
    parser.add_argument('--max-face-area', type=float, help='m^2; every face at most this')
    parser.add_argument('--stain-faces', type=int, help='number of stained faces')
    parser.add_argument('--seed', type=int, help='stain seed')
    parser.add_argument('--blobs', type=int, help='number of stain blobs')
    parser.add_argument('--max-passes', type=int, help='passes at the blob cores')
    parser.add_argument('--scale', type=float, default=1.0,
                        help='metres per mesh file unit (0.001 for a file in millimetres)')
    parser.add_argument('--config', default='parts.yaml', help='parts YAML (default parts.yaml)')
    parser.add_argument('--max-faces', type=int, default=MAX_FACES,
                        help=f'refuse a mesh that would have more faces (default {MAX_FACES:,})')
    parser.add_argument('--force', action='store_true',
                        help='overwrite an existing <out>/<name> folder')
    parser.add_argument('--check-cell', action='store_true',
                        help='also refuse a part the cell cannot hold (it collides with the '
                             'table or an arm where the holder presents it) or reach (no setup '
                             'of planner.yaml lets the cleaning arm reach any of its faces)')
    parser.add_argument('--views', type=int, default=1,
                        help='observation views the job uses (for --check-cell; default 1)')
    args = parser.parse_args(argv)

    def progress(line: str) -> None:
        print(f'prepare_part: {line}', file=sys.stderr, flush=True)

    def check_cell(prepared: PreparedPart) -> None:
        """Refuse (ValueError) a part the cell cannot hold or reach; say how much it reaches."""
        where = prepared.folder if prepared.folder is not None else prepared.mesh.name
        problems = cell_fit_problems(prepared.mesh, args.views)
        if problems:
            raise ValueError(f'{where}: the cell cannot hold this part: '
                             f'{"; ".join(problems)} (a smaller part, or scale it: --scale)')
        reach, n = cell_reach(prepared.mesh)
        if reach == 0.0:
            raise ValueError(f'{where}: the cell cannot reach this part: the cleaning arm '
                             f'reaches none of its faces from any of the {n} part poses '
                             'sampled in planner.yaml space (a larger part, or another grasp '
                             'in cell.yaml)')
        progress(f'{prepared.mesh.name}: the cell holds it; the cleaning arm reaches '
                 f'{reach:.0%} of its faces (a sample of them, from {n} part poses)')
    try:
        if args.check:
            prepared = load_prepared_part(args.check)
            if args.check_cell:
                check_cell(prepared)
        else:
            prepared = prepare_part(args.part, args.out, mesh_path=args.mesh, name=args.name,
                                    max_face_area=args.max_face_area,
                                    stain_faces=args.stain_faces, seed=args.seed,
                                    n_blobs=args.blobs, max_passes=args.max_passes,
                                    scale=args.scale, config=args.config, force=args.force,
                                    max_faces=args.max_faces, progress=progress,
                                    check=check_cell if args.check_cell else None)
    except (MeshError, ConfigError, ValueError) as exc:
        print(f'prepare_part: error: {exc}', file=sys.stderr)
        return 2
    except MemoryError:
        print('prepare_part: error: out of memory: use a larger --max-face-area or a lower '
              '--max-faces', file=sys.stderr)
        return 2
    print(summary(prepared) if 'stain' in prepared.info and 'face_area' in prepared.info
          else f'{prepared.mesh.name}: {prepared.mesh.n_faces} faces -> {prepared.folder}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
