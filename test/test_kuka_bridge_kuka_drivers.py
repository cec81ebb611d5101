"""kuka_bridge with stack:=kuka_drivers on the fake robots in that configuration (issue 13): the
bridge drives each arm's lifecycle robot_manager (lifecycle_msgs GetState / ChangeState) to
active before it accepts commands, joint names joint_1..7, the wrench from the external joint
torques."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

pytest.importorskip('rclpy')

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_kuka_bridge import start_rig, stop_rig  # noqa: E402

from cleaning_cell import conversions as cv  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow]


def test_kuka_drivers_configuration_activates_the_robot_managers():
    """stack:=kuka_drivers on both sides: the bridge drives each lifecycle robot_manager to
    active, then moves an arm; the wrench comes from the external joint torques."""
    # state loss is test_kuka_bridge's subject: here a stalled process (the shared 2-core CI
    # machine) must not count as a lost stream
    proc, probe, _ = start_rig('--no-camera', '--bridge-args', '-p', 'stack:=kuka_drivers',
                               '-p', 'state_timeout:=3.0',
                               '--fake-args', '-p', 'stack:=kuka_drivers')
    try:
        def active():
            s = probe.status
            if s is None:
                return False
            vals = [cv.values_from_diagnostic(st) for st in s.status]
            return len(vals) == 2 and all(v.get('lifecycle') == 'active' for v in vals)
        probe.wait(active, 60, 'both robot_managers active')
        names = probe.names('holder')
        assert names[0] == 'holder_joint_1', names
        q0 = probe.settle('holder')
        target = q0.copy()
        target[6] += 0.2
        res = probe.send_trajectory('holder', names, [1.0], [target])
        assert res['outcome'] == 'succeeded', f"{res.get('reason')!r} {res}"
        probe.wait(lambda: len(probe.wrenches) > 5, 20, 'cleaner/tcp_wrench')
        assert abs(probe.wrenches[-1].wrench.force.z) < 3.0    # nothing touches the tool
    finally:
        stop_rig(proc, probe)
