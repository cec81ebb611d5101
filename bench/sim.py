"""Benchmark of the sim cell: simulated seconds per wall second during a contact pass (with and
without camera frames requested meanwhile) and render time per frame, into BENCHMARKS.md.

    .venv/bin/python -m bench.sim
"""
from __future__ import annotations

import statistics
import sys
import threading
import time
from pathlib import Path

import numpy as np

from bench.report import machine, markdown_table, median_time, write_section
from cleaning_cell.config import load_config
from cleaning_cell.configured import sim_cell_from_passes
from cleaning_cell.core.geometry.surfaces import make_surface
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.settings.paths import process_from_config
from cleaning_cell.sim.cell import SimCell
from cleaning_cell.sim.motion import solve_tcp_ik

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
from test_sim_cell import path_on_part  # noqa: E402  (the same path the tests clean)


def contact_pass(cell: SimCell, mesh, q_home: np.ndarray, capture_period: float | None
                 ) -> tuple[float, float, float, int]:
    """One 7 cm contact pass at 1 cm/s with a 7 Hz sine; returns (contact sim s, contact wall
    s, CPU s of the sim thread, frames rendered meanwhile). Frames are requested every
    ``capture_period`` wall s."""
    poses, _ = path_on_part(mesh, cell.part_pose(), np.linspace(0.045, 0.115, 36), 0.0)
    frames = []
    done = threading.Event()

    def camera_client() -> None:
        while not done.wait(capture_period):
            cell.capture()
            frames.append(time.perf_counter())
    th = threading.Thread(target=camera_client) if capture_period else None
    if th:
        th.start()
    try:
        res = cell.run_contact_path(np.zeros(len(poses)), poses,
                                    process_from_config(load_config('process.yaml')).with_values(
                                        speed=0.01, oscillation='sine', frequency_x=7.0,
                                        amplitude_x=20.0))
    finally:
        done.set()
        if th:
            th.join()
    assert res.ok, res
    up, ok = solve_tcp_ik(cell.robots['cleaner'], cell.tcp_pose('cleaner')
                          @ make_transform((0, 0, -0.1)), cell.joint_positions('cleaner'))
    names = cell.joint_names('cleaner')
    assert ok and cell.move_joints('cleaner', names, [1.0], [up]).ok
    assert cell.move_joints('cleaner', names, [2.0], [q_home]).ok
    v = res.values
    return v['contact_time'], v['contact_wall_time'], v['contact_cpu_time'], len(frames)


def main() -> None:
    mesh = make_surface('demo_bowl')
    passes = np.where(np.linalg.norm(mesh.face_centroids[:, :2] - [0.08, 0.0], axis=1) < 0.04,
                      2, 0)
    rows = []
    for drive in ('motors', 'kinematic'):
        from cleaning_cell.config import load_config  # noqa: PLC0415

        sim = load_config('sim.yaml')
        sim.data['physics']['drive'] = drive
        cell = sim_cell_from_passes(mesh.vertices, mesh.faces, passes, sim=sim)
        q_home = cell.joint_positions('cleaner')
        for period in (None, 0.5):
            ratios, cpu, frames = [], [], 0
            for _ in range(3):
                sim_s, wall_s, cpu_s, n = contact_pass(cell, mesh, q_home, period)
                ratios.append(sim_s / wall_s)
                cpu.append(sim_s / cpu_s)
                frames += n
            rows.append([drive, 'none' if period is None else f'every {period:g} s wall',
                         f'{sim_s:.2f}', f'{statistics.median(cpu):.1f}x',
                         f'{statistics.median(ratios):.1f}x', frames])
        if drive == 'motors':
            render = median_time(cell.capture, repeats=7)
            raw = median_time(lambda c=cell: c.camera.render(c.world.client), repeats=7)
        cell.close()
    body = ['## Sim cell (`bench/sim.py`)', '',
            'Contact pass over the demo bowl (15.7k triangles): 7 cm at 1 cm/s, 7 Hz sine, '
            'physics step 1/240 s; median of 3 passes. Real-time factor = simulated contact '
            'seconds per CPU second of the sim thread (what one core delivers; the frames are '
            'rendered on another thread) and per wall second (includes waiting for the other '
            'engineers\' jobs on this shared 2-core machine and for the renderer\'s lock).', '',
            markdown_table(['drive', 'camera frames requested', 'contact s (sim)',
                            'sim s / CPU s', 'sim s / wall s', 'frames rendered'], rows), '',
            f'Camera frame 640x480 (TinyRenderer + noise + organised cloud): '
            f'{render * 1000:.0f} ms median of 7; render alone {raw * 1000:.0f} ms.']
    write_section('sim', '\n'.join(body))
    print('\n'.join(body))
    print(machine())


if __name__ == '__main__':
    main()
