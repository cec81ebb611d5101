"""Perception's camera subscriptions use sensor-data QoS: a best-effort camera driver (what most
real RGB-D drivers are) feeds it. A test camera publishes best effort only (a reliable
subscriber would never match it); perception's subscriptions match it, are best effort in the
graph, and perception/observe localises the part and publishes the stain map from its frame."""
from __future__ import annotations

import threading

import pytest
import rclpy
from geometry_msgs.msg import PoseStamped
from graph_utils import NodeProcess, wait_for
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy, qos_profile_sensor_data
from render_scene import blob_stain, facing_pose, make_bowl, render_scene
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_srvs.srv import Trigger

from cleaning_cell import conversions as conv
from cleaning_cell.configured import camera_from_config
from cleaning_cell.core.geometry.mesh import save_mesh
from cleaning_cell.qos import LATCHED

pytestmark = pytest.mark.graph
CAMERA_TOPICS = ('camera/color/image_raw', 'camera/depth/points', 'camera/color/camera_info')


class BestEffortCamera(Node):
    """camera/capture publishes one rendered frame on best-effort publishers."""

    def __init__(self, scene):
        super().__init__('best_effort_camera')
        group = ReentrantCallbackGroup()
        q = qos_profile_sensor_data
        self.pub_rgb = self.create_publisher(Image, 'camera/color/image_raw', q)
        self.pub_cloud = self.create_publisher(PointCloud2, 'camera/depth/points', q)
        self.pub_info = self.create_publisher(CameraInfo, 'camera/color/camera_info', q)
        self.create_service(Trigger, 'camera/capture', self.on_capture, callback_group=group)
        self.scene = scene
        self.poses: list[PoseStamped] = []
        self.create_subscription(PoseStamped, 'part/pose', self.poses.append, LATCHED,
                                 callback_group=group)
        self.observe = self.create_client(Trigger, 'perception/observe', callback_group=group)

    def on_capture(self, request, response):
        s = self.scene
        stamp = self.get_clock().now().to_msg()
        frame = 'camera_color_optical_frame'
        self.pub_info.publish(conv.camera_info(s.camera.width, s.camera.height, s.camera.K,
                                               frame, stamp))
        self.pub_rgb.publish(conv.image_from_rgb(s.rgb, frame, stamp))
        self.pub_cloud.publish(conv.pointcloud2_from_xyz(s.cloud, frame, stamp))
        response.success = True
        return response


def test_perception_is_fed_by_a_best_effort_camera(tmp_path):
    mesh = make_bowl()
    path = tmp_path / 'bowl.ply'
    save_mesh(mesh, path)
    camera = camera_from_config()
    T = facing_pose(camera, (0.02, -0.03, 0.47), 20.0, 0.7, 0.4)
    scene = render_scene(mesh, T, blob_stain(mesh, 3), camera, seed=3)
    rclpy.init()
    cam = BestEffortCamera(scene)
    executor = MultiThreadedExecutor(num_threads=3)
    executor.add_node(cam)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    proc = NodeProcess('cleaning_cell.nodes.perception', [
        '--ros-args', '-p', f'mesh_file:={path}', '-p', 'capture_timeout:=5.0',
        '-p', 'frame_timeout:=15.0', '-p', 'use_prior:=false']).start()
    try:
        wait_for(lambda: cam.observe.service_is_ready() or not proc.alive(), 60,
                 'the perception/observe service')
        assert proc.alive(), proc.output()
        pubs = (cam.pub_rgb, cam.pub_cloud, cam.pub_info)
        wait_for(lambda: all(p.get_subscription_count() >= 1 for p in pubs), 20,
                 'perception to match the best-effort camera publishers')
        def perception_subs(topic):
            return [i for i in cam.get_subscriptions_info_by_topic(topic)
                    if i.node_name == 'perception']
        wait_for(lambda: all(perception_subs(t) for t in CAMERA_TOPICS), 20,
                 "perception's camera subscriptions in the graph")
        for topic in CAMERA_TOPICS:
            qos = perception_subs(topic)[0].qos_profile
            assert qos.reliability == ReliabilityPolicy.BEST_EFFORT, (topic, str(qos))
        future = cam.observe.call_async(Trigger.Request())
        wait_for(future.done, 60, 'the perception/observe response')
        res = future.result()
        assert res.success, res.message + proc.output()
        wait_for(lambda: bool(cam.poses), 10, 'part/pose')
        est = conv.matrix_from_pose(cam.poses[-1].pose)
        import numpy as np
        assert np.linalg.norm(est[:3, 3] - scene.T_world_part[:3, 3]) < 0.005
    finally:
        code = proc.stop()
        executor.shutdown()
        spinner.join(5)
        cam.destroy_node()
        rclpy.try_shutdown()
    assert code == 0, proc.output()
