"""The driver contract suite's harness: starts the driver under test once per module and gives the
tests a probe node that talks to it over DDS, as the trajectory and perception nodes would.

The driver command comes from ``$CLEANING_CELL_DRIVER`` (a shell-style command line; default the
sim driver: ``python -m cleaning_cell.nodes.sim_driver``); ``$CLEANING_CELL_DRIVER_NODE`` names
the node holding the ``process.*`` parameters (default ``sim_driver``). A real KUKA bridge is
checked by pointing these at it, with the part clamped in the holder (see the README).
``CLEANING_CELL_DRIVER=kuka_bridge`` is a shortcut: the KUKA bridge on the fake LBR iiwa arms
(test/peers/kuka_rig.py; the process parameters on node ``kuka_bridge``).
"""
from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # graph_utils
sys.path.insert(0, str(Path(__file__).resolve().parent))      # driver_probe
from graph_utils import NodeProcess  # noqa: E402

rclpy = pytest.importorskip('rclpy')
from driver_probe import ARMS, DEFAULT_DRIVER, Probe  # noqa: E402, F401


@pytest.fixture(scope='module')
def driver():
    """(process, probe): the driver under test, started once per test module."""
    cmd = shlex.split(os.environ.get('CLEANING_CELL_DRIVER', DEFAULT_DRIVER))
    if cmd == ['kuka_bridge']:      # the bridge on the fake robots
        cmd = [sys.executable, str(Path(__file__).resolve().parents[1] / 'peers' / 'kuka_rig.py')]
        os.environ.setdefault('CLEANING_CELL_DRIVER_NODE', 'kuka_bridge')
    proc = NodeProcess('driver_under_test', executable=cmd).start()
    rclpy.init()
    probe = Probe()
    try:
        try:
            if 'kuka_rig' in ' '.join(cmd):   # three processes start on a loaded machine
                probe.wait(lambda: all(probe.joint_states[a] is not None for a in ARMS), 120,
                           'the bridge\'s joint states')
            for arm in ARMS:
                probe.positions(arm)
        except AssertionError:
            raise AssertionError('the driver did not come up:\n' + proc.output()) from None
        yield proc, probe
    finally:
        probe.node.destroy_node()
        rclpy.try_shutdown()
        code = proc.stop()
        assert code == 0, f'driver exited with {code}:\n{proc.output()[-4000:]}'
