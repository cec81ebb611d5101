"""Bad input to the setup_planner node (issue 17): an empty stain map is a valid empty plan,
an all-unreachable map is answered within search.time_limit, a rejected map is never silently
replaced by the previous one, a bad start-up parameter is one line and exit 2."""
from __future__ import annotations

import copy
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from graph_utils import ROOT, NodeProcess, wait_for
from test_setup_planner_node import Probe, stain_msg

from cleaning_cell import conversions as conv
from cleaning_cell.config import Config, load_config
from cleaning_cell.configured import build_part, setup_planner
from cleaning_cell.core.setups.setup_planning import Part, SetupPlanner, part_from_stain

AWAY = [5.0, 5.0, 0.0]      # m: a setup region neither arm reaches


def planner(**overrides) -> SetupPlanner:
    data = copy.deepcopy(load_config('planner.yaml').section('setup_planner.ros__parameters')
                         .data)
    for name, value in overrides.items():
        group, key = name.split('__')
        data[group][key] = value
    return setup_planner(Config(data, 'test'), load_config('cell.yaml'))


# ------------------------------------------------------------------ core

def test_core_empty_map_is_a_valid_empty_plan():
    mesh = build_part('elliptic_dome').mesh
    pl = planner()
    for part in (Part(mesh, [], [], []),
                 Part(mesh, [3, 7], [0, 0], mesh.face_areas[[3, 7]])):
        plan = pl.plan(part)
        assert plan.nothing_to_clean and plan.n_setups == 0 and plan.cost == 0.0
        assert plan.assignment.tolist() == [-1] * part.patch_ids.size
        assert plan.summary().startswith('nothing to clean')
        assert pl.candidates is None                            # nothing was sampled


def test_core_all_unreachable_is_answered_within_the_time_limit():
    p = build_part('elliptic_dome')
    pl = planner(space__region_xyz=AWAY, search__time_limit=2.0)
    t0 = time.perf_counter()
    plan = pl.plan(part_from_stain(p.mesh, p.stain))
    took = time.perf_counter() - t0
    assert took < 2.0 + 0.5, took
    assert plan.n_setups == 0 and plan.uncoverable.size == (p.stain > 0).sum()
    assert plan.summary().startswith('nothing reachable: none of the 800 stained patches')
    assert 'sampling stopped at the time limit' in plan.summary()


# ------------------------------------------------------------------ the node

@pytest.mark.graph
def test_node_empty_unreachable_and_rejected_maps():
    prepared = build_part('elliptic_dome')
    mesh, passes = prepared.mesh, prepared.stain.astype(np.int64)
    limit = 3.0
    proc = NodeProcess('cleaning_cell.nodes.setup_planner', [
        '--ros-args', '-p', 'part:=elliptic_dome', '-p', f'search.time_limit:={limit}',
        '-p', f'space.region_xyz:={AWAY}']).start()
    rclpy.init()
    probe = Probe()
    try:
        # every patch unreachable: "nothing reachable" within the time limit, sampling included
        probe.pub.publish(stain_msg(mesh, passes))
        wait_for(lambda: probe.node.count_subscribers('stain/patches') >= 1, 60,
                 'the node to subscribe', spin=probe.spin)
        deadline = time.monotonic() + 30
        while True:                # until the map has arrived; the call that plans is timed
            t0 = time.monotonic()
            reply = probe.call(timeout=60)
            took = time.monotonic() - t0
            if not reply.message.startswith('no stain map') or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        assert reply.success and reply.message.startswith('nothing reachable: none of the 800'), \
            reply.message
        assert took < limit + 1.5, took
        v = conv.values_from_diagnostic(probe.latest_status('planned'))
        assert int(v['uncoverable_count']) == 800 and int(v['setups']) == 0

        # a rejected map: the previous one is dropped, and plan says so
        bad = conv.fields_from_pointcloud2(stain_msg(mesh, passes))
        bad['triangle_id'][0] = mesh.n_faces + 5
        probe.pub.publish(conv.pointcloud2_from_fields(bad, 'part'))
        st = probe.latest_status('error')
        assert 'not a face' in st.message and 'the previous map is dropped' in st.message
        reply = probe.call()
        assert not reply.success
        assert reply.message.startswith('no valid stain map: the last stain/patches was '
                                        'rejected'), reply.message

        # empty maps: 0 patches, or every patch at 0 passes: a valid empty plan
        n = len(probe.got['plan/setups'])
        probe.pub.publish(stain_msg(mesh, np.zeros(mesh.n_faces, np.int64)))
        wait_for(lambda: not probe.got['setup_planner/status'][-1].message.startswith(
            'stain/patches rejected'), 30, 'the empty map', spin=probe.spin)
        reply = probe.call()
        assert reply.success and reply.message.startswith('nothing to clean'), reply.message
        wait_for(lambda: len(probe.got['plan/setups']) > n
                 and len(probe.got['plan/assignment']) > n, 30, 'the empty plan',
                 spin=probe.spin)
        assert len(probe.got['plan/setups'][-1].poses) == 0
        assert conv.fields_from_pointcloud2(probe.got['plan/assignment'][-1])[
            'triangle_id'].size == 0
        st = probe.latest_status('planned')
        assert conv.level_name(st) == 'ok' and st.message.startswith('nothing to clean')
        f = conv.fields_from_pointcloud2(stain_msg(mesh, passes))
        f['passes'][:] = 0                                 # all passes 0
        probe.pub.publish(conv.pointcloud2_from_fields(f, 'part'))
        time.sleep(0.5)
        reply = probe.call()
        assert reply.success and reply.message.startswith('nothing to clean'), reply.message
        assert proc.alive()
    finally:
        probe.node.destroy_node()
        rclpy.try_shutdown()
        code = proc.stop()
    assert code == 0, proc.output()


@pytest.mark.parametrize('arg,expected', [
    ('search.time_limit:=0.0', 'setup_planner: parameter search.time_limit: value 0.0 outside '
                               '[0.01, 3600]'),
    ('search.time_limit:=5000.0', 'value 5000.0 outside [0.01, 3600]'),
    ('search.time_limit:=fast', "value 'fast' must be float like the default 60.0"),
])
def test_bad_start_up_parameter_is_one_line_and_exit_2(arg, expected):
    res = subprocess.run([sys.executable, '-m', 'cleaning_cell.nodes.setup_planner',
                          '--ros-args', '-p', arg], capture_output=True, text=True,
                         timeout=120, cwd=ROOT)
    assert res.returncode == 2, res.stderr
    lines = [s for s in res.stderr.splitlines() if s.strip()]
    assert len(lines) == 1 and expected in lines[0], lines
    assert 'Traceback' not in res.stdout + res.stderr


@pytest.mark.graph
def test_integers_for_float_parameters_are_taken_as_floats():
    proc = NodeProcess('cleaning_cell.nodes.setup_planner', [
        '--ros-args', '-p', 'part:=elliptic_dome', '-p', 'search.time_limit:=4',
        '-p', 'space.region_xyz:=[-1, 0, 0]']).start()
    rclpy.init()
    node = rclpy.create_node('time_limit_probe')
    try:
        from rclpy.parameter_client import AsyncParameterClient
        client = AsyncParameterClient(node, 'setup_planner')

        def spin():
            rclpy.spin_once(node, timeout_sec=0.05)
        wait_for(client.services_are_ready, 60, 'the parameter services', spin=spin)
        fut = client.get_parameters(['search.time_limit', 'space.region_xyz'])
        wait_for(fut.done, 30, 'get_parameters', spin=spin)
        value, xyz = fut.result().values
        assert value.type == 3 and value.double_value == 4.0      # PARAMETER_DOUBLE
        assert xyz.type == 8 and list(xyz.double_array_value) == [-1.0, 0.0, 0.0]
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        code = proc.stop()
    assert code == 0, proc.output()
