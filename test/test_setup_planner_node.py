"""Graph test: the setup_planner node plans from a published stain map; its plan/setups,
plan/assignment and setup_planner/status must match the core planner run on the same map, with the
same parameters; uncoverable patches are reported; bad parameters and requests are refused."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseArray
from graph_utils import NodeProcess, wait_for
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from cleaning_cell import conversions as conv
from cleaning_cell.config import Config, load_config
from cleaning_cell.configured import build_part, grasp_from_config, load_robot, setup_planner
from cleaning_cell.core.setups.setup_planning import (
    make_contact_check,
    part_from_stain,
)
from cleaning_cell.inprocess import CONTACT_MARGIN
from cleaning_cell.qos import LATCHED
from cleaning_cell.settings.motion import cell_collision

pytestmark = pytest.mark.graph
FAR = {'space.region_xyz': [0.55, 0.1, 0.0], 'space.hi': [0.1, 0.1, 0.3],
       'space.periodic': [False, False, False]}    # only part of the bowl is reachable there


def core_plan(part, overrides=None):
    cfg = load_config('planner.yaml').section('setup_planner.ros__parameters')
    data = copy.deepcopy(cfg.data)
    for name, value in (overrides or {}).items():
        group, key = name.split('.')
        data[group][key] = value
    cell = load_config('cell.yaml')
    planner = setup_planner(Config(data, 'test'), cell)
    if planner.settings.confirm_collision:      # as the node does: the cell's collision model
        grasp = grasp_from_config(cell)
        collision = cell_collision(cell, part.mesh.vertices, part.mesh.faces, grasp)
        planner.contact_check = make_contact_check(load_robot('holder', cell), grasp, collision,
                                                   CONTACT_MARGIN)
    return planner.plan(part)


def stain_msg(mesh, passes):
    ids = np.flatnonzero(passes > 0)
    c = np.asarray(mesh.face_centroids)[ids]
    n = np.asarray(mesh.face_normals)[ids]
    f = {'x': c[:, 0], 'y': c[:, 1], 'z': c[:, 2], 'normal_x': n[:, 0], 'normal_y': n[:, 1],
         'normal_z': n[:, 2]}
    fields = {k: v.astype(np.float32) for k, v in f.items()}
    fields.update(area=np.asarray(mesh.face_areas)[ids].astype(np.float32),
                  triangle_id=ids.astype(np.uint32), passes=passes[ids].astype(np.uint8),
                  observed=np.ones(ids.size, np.uint8))
    return conv.pointcloud2_from_fields(fields, 'part')


class Probe:
    def __init__(self):
        self.node = rclpy.create_node('setup_planner_probe')
        self.got: dict[str, list] = {'plan/setups': [], 'plan/assignment': [],
                                     'plan/markers': [], 'setup_planner/status': []}
        for topic, typ in (('plan/setups', PoseArray), ('plan/assignment', PointCloud2),
                           ('plan/markers', MarkerArray),
                           ('setup_planner/status', DiagnosticStatus)):
            self.node.create_subscription(typ, topic, self.got[topic].append, LATCHED)
        self.pub = self.node.create_publisher(PointCloud2, 'stain/patches', LATCHED)
        self.plan = self.node.create_client(Trigger, 'setup_planner/plan')
        self.params = AsyncParameterClient(self.node, 'setup_planner')

    def spin(self):
        rclpy.spin_once(self.node, timeout_sec=0.05)

    def call(self, timeout=120.0):
        wait_for(self.plan.service_is_ready, 60, 'setup_planner/plan', spin=self.spin)
        fut = self.plan.call_async(Trigger.Request())
        wait_for(fut.done, timeout, 'the plan reply', spin=self.spin)
        return fut.result()

    def set(self, **params):
        wait_for(lambda: self.params.services_are_ready(), 30, 'parameter services',
                 spin=self.spin)
        ps = [Parameter(k.replace('__', '.'), value=v) for k, v in params.items()]
        fut = self.params.set_parameters(ps)
        wait_for(fut.done, 30, 'set_parameters', spin=self.spin)
        return fut.result().results

    def latest_status(self, phase):
        def ok():
            return self.got['setup_planner/status'] and conv.values_from_diagnostic(
                self.got['setup_planner/status'][-1]).get('phase') == phase
        wait_for(ok, 60, f'setup_planner/status phase {phase}', spin=self.spin)
        return self.got['setup_planner/status'][-1]


def check_against_core(probe, plan, part, n_before):
    wait_for(lambda: len(probe.got['plan/setups']) > n_before
             and len(probe.got['plan/assignment']) > n_before
             and len(probe.got['plan/markers']) > n_before, 30, 'the plan topics',
             spin=probe.spin)
    setups = conv.matrices_from_pose_array(probe.got['plan/setups'][-1])
    assert probe.got['plan/setups'][-1].header.frame_id == 'world'
    np.testing.assert_allclose(setups, plan.poses, atol=1e-6)
    a = conv.fields_from_pointcloud2(probe.got['plan/assignment'][-1])
    assert probe.got['plan/assignment'][-1].header.frame_id == 'part'
    assert a['setup_index'].dtype == np.int32 and a['triangle_id'].dtype == np.uint32
    np.testing.assert_array_equal(a['triangle_id'], part.patch_ids)
    np.testing.assert_array_equal(a['setup_index'], plan.assignment)
    np.testing.assert_array_equal(a['passes'], part.passes)
    markers = probe.got['plan/markers'][-1].markers
    arrows = [m for m in markers if m.type == m.ARROW and m.action == m.ADD]
    tris = [m for m in markers if m.type == m.TRIANGLE_LIST]
    assert len(arrows) == plan.n_setups
    assert sum(len(m.points) for m in tris) == 3 * part.patch_ids.size


def test_node_plans_like_the_core_and_reports_uncoverable_patches():
    prepared = build_part('demo_bowl')
    mesh, passes = prepared.mesh, prepared.stain.astype(np.int64)
    part = part_from_stain(mesh, passes)
    proc = NodeProcess('cleaning_cell.nodes.setup_planner',
                       ['--ros-args', '--params-file', 'config/planner.yaml']).start()
    rclpy.init()
    probe = Probe()
    try:
        # no stain map yet: refused, the node keeps serving
        reply = probe.call()
        assert not reply.success and 'no stain map' in reply.message
        probe.pub.publish(stain_msg(mesh, passes))
        wait_for(lambda: probe.node.count_subscribers('stain/patches') >= 1, 30,
                 'the node to subscribe', spin=probe.spin)
        want = core_plan(part)
        n = len(probe.got['plan/setups'])
        reply = probe.call()
        assert reply.success, reply.message
        check_against_core(probe, want, part, n)
        st = probe.latest_status('planned')
        v = conv.values_from_diagnostic(st)
        assert conv.level_name(st) == 'ok' and v['uncoverable'] == ''
        assert int(v['setups']) == want.n_setups and v['proved_optimal'] == 'True'
        assert float(v['stain_area_left_m2']) == pytest.approx(part.areas.sum(), rel=1e-6)

        # bad parameters are refused with the reason; the plan is unchanged
        res = probe.set(sampling__method='grid')
        assert not res[0].successful and 'sampling.method' in res[0].reason
        res = probe.set(space__hi=[1.0, -1.0, 6.0])
        assert not res[0].successful and 'lo < hi' in res[0].reason

        # a region where part of the bowl is out of reach: reported, the rest planned
        res = probe.set(**{k.replace('.', '__'): v for k, v in FAR.items()})
        assert all(r.successful for r in res), [r.reason for r in res]
        want = core_plan(part, FAR)
        assert want.uncoverable.size and want.n_setups >= 1
        n = len(probe.got['plan/setups'])
        reply = probe.call()
        assert reply.success and 'unreachable' in reply.message, reply.message
        check_against_core(probe, want, part, n)
        st = probe.latest_status('planned')
        v = conv.values_from_diagnostic(st)
        assert conv.level_name(st) == 'warn'
        ids = [int(i) for i in v['uncoverable'].split(',')]
        assert ids == part.patch_ids[want.uncoverable].tolist()
        assert float(v['uncoverable_area_m2']) == pytest.approx(want.uncoverable_area)
        assert int(v['uncoverable_count']) == len(ids)

        # a stain map naming a triangle the part does not have: refused, still serving
        bad = stain_msg(mesh, passes)
        f = conv.fields_from_pointcloud2(bad)
        f['triangle_id'][0] = mesh.n_faces + 5
        probe.pub.publish(conv.pointcloud2_from_fields(f, 'part'))
        st = probe.latest_status('error')
        assert 'not a face' in st.message
        assert proc.alive()
    finally:
        probe.node.destroy_node()
        rclpy.try_shutdown()
        code = proc.stop()
    assert code == 0, proc.output()
