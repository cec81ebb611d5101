"""The job in one process (tests and benchmarks): the same sequencer as the graph's coordinator
(nodes/cell_manager.py), on the in-process ports (cleaning_cell/inprocess.py). The main job is
the graph: ``bash scripts/run_job.sh``.

    python -m cleaning_cell.job [--part demo_bowl] [--out report] [--rounds 3]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from cleaning_cell.config import ConfigError, load_config


class Log:
    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.lines: list[str] = []

    def __call__(self, text: str) -> None:
        line = f'[{time.perf_counter() - self.t0:7.1f} s] {text}'
        print(line, flush=True)
        self.lines.append(line)


def run(part: str | None, out: Path, rounds: int, log: Log, stop_area_cm2: float = 0.0,
        time_budget: float = 0.0, resume: bool = False, process_file: str = 'process.yaml',
        band_sigma: float | None = None) -> tuple[dict, dict]:
    """Run the job in-process; returns (final job state, summary). ``process_file``: the
    process parameters (a learned file's campaign turns the adjustment of §X on; its band
    mean +- ``band_sigma`` sigma, default the file's)."""
    from cleaning_cell.core.job.sequencer import JobSequencer, JobSettings, JobStore  # noqa
    from cleaning_cell.settings.params import adjuster_from_config  # noqa: PLC0415
    from cleaning_cell.inprocess import InProcessCell, part_views  # noqa: PLC0415
    from cleaning_cell.report import write_report  # noqa: PLC0415
    from cleaning_cell.configured import sim_cell  # noqa: PLC0415
    from cleaning_cell.configured import build_part, demo_part_name  # noqa: PLC0415

    out.mkdir(parents=True, exist_ok=True)
    cell_cfg = load_config('cell.yaml')
    name = part or demo_part_name()
    prepared = build_part(name)
    mesh = prepared.mesh
    log(f'part {name!r}: {mesh.n_faces} triangles, {mesh.total_area * 1e4:.1f} cm^2')
    sim = sim_cell(mesh.vertices, mesh.faces, prepared.stain, cell_cfg,
                   load_config('sim.yaml'), load_config('trajectory.yaml'), passes=True)
    try:
        cell = InProcessCell(mesh, sim, cell_cfg, process_file)
        adjuster, note = adjuster_from_config(load_config(process_file), band_sigma)
        log(f'process parameters from {process_file}; adjustment {note}')
        store = JobStore(out / 'job')
        if not resume and store.path.exists():
            store.path.unlink()
        settings = JobSettings(name, rounds, stop_area_cm2 * 1e-4, time_budget,
                               part_views(name, cell_cfg), process_file,
                               cell.process.as_dict())
        seq = JobSequencer(cell, settings, store, evaluate=cell.evaluate, log=log,
                           adjuster=adjuster, adjustment_note=note)
        state = seq.run()
        summary = write_report(out, state, name, time.perf_counter() - log.t0, cell.images,
                               log.lines, {'sim_time_s': sim.time, 'mode': 'in-process'})
    finally:
        sim.close()
    return state, summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='cleaning_cell.job', description=__doc__.split('\n')[0])
    ap.add_argument('--part', default=None, help='part name in config/parts.yaml '
                    '(default: its demo_part)')
    ap.add_argument('--out', default='report', help='report folder (default: report)')
    ap.add_argument('--rounds', type=int, default=3,
                    help='observe-plan-clean rounds before the final observation (default 3)')
    ap.add_argument('--stop-area', type=float, default=0.0,
                    help='cm^2: stop when perception sees at most this much stain (default 0)')
    ap.add_argument('--time-budget', type=float, default=0.0,
                    help='s: start no pass after this (default 0 = none)')
    ap.add_argument('--process-file', default='process.yaml',
                    help='process parameters (e.g. learn_parameters\' learned_process.yaml: '
                         'its campaign turns the adjustment during the job on)')
    ap.add_argument('--band-sigma', type=float, default=None,
                    help='adjustment band: observed C_p outside the prediction\'s mean +- this '
                         'many sigma re-selects (default the file\'s, 2)')
    args = ap.parse_args(argv)
    if args.rounds < 0:
        ap.error('--rounds must be >= 0')
    log = Log()
    try:
        state, summary = run(args.part, Path(args.out), args.rounds, log, args.stop_area,
                             args.time_budget, process_file=args.process_file,
                             band_sigma=args.band_sigma)
    except (ConfigError, ValueError) as exc:
        print(f'cleaning_cell.job: error: {exc}', file=sys.stderr)
        return 2
    print(f'report: {Path(args.out) / "report.md"} (stained area removed: '
          f'{summary["true_stained_area_removed_fraction"]:.1%})')
    if not state.get('clean'):
        print(f'cleaning_cell.job: stopped before the part was clean: {state["end_reason"]}',
              file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
