"""SIGINT exits 0 every time: the five nodes of the main job, stopped 20 times each in the
middle of a job (the cell_manager starts it on its own; SIGINT comes at a seeded random moment
of it: parking, observing, planning, presenting, cleaning), exit 0 without a traceback.

Each round starts a new job (its own job folder and state files).
"""
import os
import random

import pytest
from graph_utils import NodeProcess, wait_for

rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402

from cleaning_cell import conversions as cv  # noqa: E402
from cleaning_cell.qos import LATCHED  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow]
NODES = ('sim_driver', 'perception', 'setup_planner', 'trajectory_generator', 'cell_manager')
ROUNDS = 20
SEED = 7


def test_every_node_exits_0_on_sigint_mid_job_20_times(tmp_path):
    rng = random.Random(SEED)
    def extra(job) -> dict:
        return {'sim_driver': ['-p', f'state_file:={job}/cell_state.npz'],
                'perception': ['-p', f'state_file:={job}/perception_state.npz'],
                'cell_manager': ['-p', f'job_folder:={job}', '-p', 'auto_start:=true',
                                 '-p', 'rounds:=3']}
    rclpy.init()
    probe = rclpy.create_node('sigint_probe')
    phases: list[str] = []
    failures, seen = [], set()

    def spin() -> None:
        rclpy.spin_once(probe, timeout_sec=0.05)
    try:
        for k in range(ROUNDS):
            phases.clear()
            sub = probe.create_subscription(    # new each round: no message of the last one
                DiagnosticStatus, 'cell/status',
                lambda m: phases.append(str(cv.values_from_diagnostic(m).get('phase'))),
                LATCHED)
            job = tmp_path / f'job{k}'        # a new job each time: stops in its first 12 s
            job.mkdir()
            procs = [NodeProcess(f'cleaning_cell.nodes.{n}',
                                 ['--ros-args', '-p', 'part:=demo_bowl_single',
                                  *extra(job).get(n, [])]).start() for n in NODES]
            try:
                wait_for(lambda: set(NODES) <= set(probe.get_node_names()), 120.0,
                         f'round {k}: the five nodes to join the graph', spin=spin)
                wait_for(lambda: any(p not in ('ready', 'None') for p in phases), 60.0,
                         f'round {k}: the job to start', spin=spin)
                _spin_for(probe, rng.uniform(0.5, 12.0))
                seen.add(phases[-1])
            finally:
                codes = [p.stop(timeout=20.0) for p in procs]
                probe.destroy_subscription(sub)
            for name, proc, code in zip(NODES, procs, codes, strict=True):
                out = proc.output()
                if code != 0 or 'Traceback' in out:
                    failures.append(f'round {k}: {name} exited {code}:\n{out[-1500:]}')
                os.unlink(proc.log.name)
            assert not failures, '\n'.join(failures)
    finally:
        probe.destroy_node()
        rclpy.try_shutdown()
    assert len(seen) >= 3, seen           # the stops fell in different phases of the job


def _spin_for(node, seconds: float) -> None:
    import time  # noqa: PLC0415

    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
