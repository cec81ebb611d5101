"""Sim driver only (skipped for another driver), issue 17: bad start-up parameters exit 2 with
one line naming the parameter and value; SIGINT mid-motion always exits 0 without a traceback."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('rclpy')
import rclpy  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from driver_probe import Probe  # noqa: E402
from graph_utils import ROOT, NodeProcess  # noqa: E402

from cleaning_cell import conversions as cv  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow,
              pytest.mark.skipif('CLEANING_CELL_DRIVER' in os.environ,
                                 reason='the sim driver\'s own behaviour')]
MODULE = 'cleaning_cell.nodes.sim_driver'


@pytest.mark.parametrize('param,text', [
    ('state_rate:=0.0', 'parameter state_rate = 0.0 outside [1, 1000]'),
    ('state_rate:=-10.0', 'parameter state_rate = -10.0 outside [1, 1000]'),
    ('camera_rate:=-1.0', 'parameter camera_rate = -1.0 outside [0, 30]'),
    ('process.frequency_x:=-1.0', 'parameter process.frequency_x = -1.0 outside [0, 15]'),
    ('process.oscillation:=square', "parameter process.oscillation = 'square' refused: "
                                    "oscillation 'square' not one of ['none', 'sine', "
                                    "'lissajous']"),
])
def test_bad_start_up_parameter_exits_2_with_one_line(param, text):
    run = subprocess.run([sys.executable, '-m', MODULE, '--ros-args', '-p', param],
                         capture_output=True, text=True, timeout=120, cwd=str(ROOT),
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert run.returncode == 2, (run.returncode, run.stderr)
    lines = [ln for ln in run.stderr.splitlines()     # less pybullet's import banner
             if ln.strip() and not ln.startswith('pybullet build time')]
    assert lines == [f'sim_driver: {text}'], run.stderr
    assert 'Traceback' not in run.stdout + run.stderr


@pytest.fixture
def probe():
    rclpy.init()
    p = Probe()
    yield p
    p.node.destroy_node()
    rclpy.try_shutdown()


def test_sigint_mid_motion_exits_0_without_a_traceback(probe):
    codes = []
    for k in range(5):
        drv = NodeProcess(MODULE, ['--ros-args', '-p', 'realtime:=true']).start()
        try:
            probe.joint_states = dict.fromkeys(probe.joint_states)
            arm = ('holder', 'cleaner')[k % 2]
            names = probe.names(arm)
            q0 = probe.positions(arm)
            target = q0.copy()
            target[6] += 0.4 if q0[6] < 2.5 else -0.4
            probe.wait(lambda a=arm: probe.pub_traj[a].get_subscription_count() > 0, 30,
                       'the driver to subscribe the trajectory topic')
            stamp = probe.stamp()
            probe.pub_traj[arm].publish(cv.joint_trajectory_from_arrays(
                names, np.array([30.0]), target[None], stamp=stamp))
            probe.wait(lambda a=arm, q=q0: np.abs(probe.positions(a) - q).max() > 0.002, 30,
                       'the arm to move')
        finally:
            os.killpg(drv.proc.pid, signal.SIGINT)
            drv.proc.wait(30)
        out = drv.output()
        codes.append(drv.proc.returncode)
        assert drv.proc.returncode == 0, out[-3000:]
        assert 'Traceback' not in out and 'Exception' not in out, out[-3000:]
        res = probe.result_for(cv.stamp_id(stamp), 10)       # its result still went out
        assert res['outcome'] == 'aborted' and 'shutting down' in res['reason'], res
    assert codes == [0] * 5
