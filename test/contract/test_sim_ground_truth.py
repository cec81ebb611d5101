"""Sim driver only (skipped for another driver): the evaluation-only ground truth topics carry
the part's true stain per triangle and its true pose."""
from __future__ import annotations

import os

import numpy as np
import pytest

pytest.importorskip('rclpy')
from sensor_msgs.msg import PointCloud2  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from cleaning_cell import conversions as cv  # noqa: E402
from cleaning_cell.config import load_config  # noqa: E402
from cleaning_cell.core.geometry.transforms import make_transform  # noqa: E402
from cleaning_cell.qos import LATCHED  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow,
              pytest.mark.skipif('CLEANING_CELL_DRIVER' in os.environ,
                                 reason='ground truth exists only in the sim driver')]


def test_ground_truth_stain_and_part_pose(driver):
    from cleaning_cell.configured import build_part, demo_part_name  # noqa: PLC0415

    _, probe = driver
    got = []
    probe.node.create_subscription(PointCloud2, 'ground_truth/stain', got.append, LATCHED)
    probe.wait(lambda: got and probe.part_pose is not None and probe.tcp['holder'] is not None,
               30, 'the ground truth topics')
    fields = cv.fields_from_pointcloud2(got[-1])
    part = build_part(demo_part_name())
    np.testing.assert_array_equal(fields['triangle_id'], np.arange(part.mesh.n_faces))
    np.testing.assert_allclose(fields['passes'], part.stain, atol=1e-4)
    layer = load_config('sim.yaml').get_float('part.layer_thickness')
    np.testing.assert_allclose(fields['thickness'], part.stain * layer, rtol=1e-5)
    g = load_config('cell.yaml')
    grasp = make_transform(g.get_vector('grasp.xyz', 3), g.get_vector('grasp.rpy', 3))
    flange = cv.matrix_from_pose(probe.tcp['holder'].pose)
    np.testing.assert_allclose(cv.matrix_from_pose(probe.part_pose.pose), flange @ grasp,
                               atol=1e-5)


def test_ground_truth_publish_sends_it_again_stamped_now(driver):
    """ground_truth/publish: the cell_manager asks for it before it evaluates an observation,
    so its copy is not the one latched when it (re)started."""
    _, probe = driver
    got = []
    probe.node.create_subscription(PointCloud2, 'ground_truth/stain', got.append, LATCHED)
    probe.wait(lambda: got, 10, 'the latched ground_truth/stain')
    client = probe.node.create_client(Trigger, 'ground_truth/publish')
    probe.wait(client.service_is_ready, 10, 'ground_truth/publish')
    t0 = probe.node.get_clock().now().nanoseconds * 1e-9
    n = len(got)
    future = client.call_async(Trigger.Request())
    probe.wait(lambda: future.done() and len(got) > n, 10, 'a fresh ground_truth/stain')
    assert future.result().success
    assert cv.seconds_from_stamp(got[-1].header.stamp) >= t0
    np.testing.assert_array_equal(cv.fields_from_pointcloud2(got[-1])['triangle_id'],
                                  cv.fields_from_pointcloud2(got[0])['triangle_id'])
