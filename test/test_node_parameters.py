"""Every node's parameters as it declares them: each numeric parameter has a range (rclpy then
refuses a value outside it at start-up and on a set, instead of a ZeroDivisionError or a silent
nonsense later), each one described as read at start-up only is read-only, and a refused
start-up value is one line on stderr with exit 2.

The nodes are built in this process (rclpy, no spinning) and their declared parameters read back
with ``describe_parameters``: what ``ros2 param describe`` would show.
"""
from __future__ import annotations

import importlib
import os
import subprocess
import sys

import pytest

pytest.importorskip('rclpy')

from rcl_interfaces.msg import ParameterType  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NODES = [
    ('cleaning_cell.nodes.cell_manager', 'CellManager'),
    ('cleaning_cell.nodes.setup_planner', 'SetupPlannerNode'),
    ('cleaning_cell.nodes.perception', 'PerceptionNode'),
    ('cleaning_cell.nodes.trajectory_generator', 'TrajectoryGenerator'),
    ('cleaning_cell.nodes.sim_driver', 'SimDriver'),
    ('cleaning_cell.nodes.kuka_bridge', 'KukaBridge'),
    ('cleaning_cell.tools.fake_camera', 'FakeCamera'),
    ('cleaning_cell.tools.fake_lbr', 'FakeLbr'),
]
NUMERIC = (ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_INTEGER)


@pytest.fixture(scope='module')
def declared():
    """module -> [(name, descriptor)] of every node, built once."""
    import rclpy  # noqa: PLC0415

    rclpy.init()
    out = {}
    try:
        for module, cls in NODES:
            node = getattr(importlib.import_module(module), cls)()
            try:
                names = sorted(n for n in node._parameters if n != 'use_sim_time')
                out[module] = list(zip(names, node.describe_parameters(names), strict=True))
            finally:
                stop = getattr(node, 'shutdown', None)
                stop() if callable(stop) else node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return out


@pytest.mark.parametrize('module', [m for m, _ in NODES])
def test_every_numeric_parameter_has_a_range(declared, module):
    params = declared[module]
    assert params, f'{module} declares no parameter'
    missing = [n for n, d in params if d.type in NUMERIC
               and not (d.floating_point_range or d.integer_range)]
    assert missing == [], f'{module}: numeric parameters without a range: {missing}'
    for n, d in params:
        for r in d.floating_point_range or d.integer_range:
            assert r.from_value < r.to_value, (module, n)


@pytest.mark.parametrize('module', [m for m, _ in NODES])
def test_start_up_only_parameters_are_read_only(declared, module):
    wrong = [n for n, d in declared[module]
             if ('read-only' in d.description or 'read at start' in d.description)
             and not d.read_only]
    assert wrong == [], f'{module}: described as start-up only but writable: {wrong}'


def test_the_nodes_count_their_start_up_parameters(declared):
    # the parameters read once when the node starts (a change would be silently ignored)
    expected = {
        'cleaning_cell.nodes.sim_driver': {'state_rate', 'camera_rate', 'part', 'part_folder',
                                           'state_file', 'holder.joint_prefix',
                                           'cleaner.joint_prefix'},
        'cleaning_cell.nodes.trajectory_generator': {'timeout_factor', 'timeout_margin'},
        'cleaning_cell.tools.fake_lbr': {'update_rate', 'sim_rate', 'lag',
                                         'acceleration_limit', 'seed'},
    }
    for module, names in expected.items():
        ro = {n for n, d in declared[module] if d.read_only}
        assert names <= ro, (module, sorted(names - ro))


@pytest.mark.parametrize('module,override,line', [
    ('cleaning_cell.nodes.trajectory_generator', 'timeout_factor:=-1.0',
     'trajectory_generator: parameter timeout_factor = -1.0 refused: out of range Min: 1.0, '
     'Max: 100.0'),
    ('cleaning_cell.tools.fake_lbr', 'update_rate:=0.0',
     'fake_lbr: parameter update_rate = 0.0 refused: out of range Min: 1.0, Max: 1000.0'),
])
def test_a_value_out_of_range_is_one_line_and_exit_2(module, override, line):
    env = dict(os.environ, PYTHONPATH=ROOT)
    res = subprocess.run([sys.executable, '-m', module, '--ros-args', '-p', override],
                         capture_output=True, text=True, timeout=120, env=env, cwd=ROOT)
    err = [x for x in res.stderr.splitlines() if x.strip() and 'pybullet build time' not in x]
    assert res.returncode == 2, res.stderr
    assert len(err) == 1 and err[0].startswith(line), err
