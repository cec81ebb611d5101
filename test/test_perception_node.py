"""Graph test: a test camera driver (rendered frames, camera/capture) + the perception node.

observe is called; the published stain map must match the core pipeline run on the same frame,
and bad input (empty cloud, wrong part, black image, silent camera) gets success=False with a
reason while the node keeps serving.
"""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from graph_utils import NodeProcess, wait_for
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from render_scene import arm_clutter, blob_stain, facing_pose, make_bowl, render_scene
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_srvs.srv import Trigger

from cleaning_cell import conversions as conv
from cleaning_cell.config import load_config
from cleaning_cell.configured import camera_from_config
from cleaning_cell.core.geometry.mesh import save_mesh
from cleaning_cell.core.geometry.transforms import invert, make_transform
from cleaning_cell.core.perception.localisation import localise, part_model
from cleaning_cell.core.perception.triangle_passes import stain_from_frame
from cleaning_cell.qos import CAMERA, LATCHED, SENSOR
from cleaning_cell.settings.perception import localisation_from_config, visibility_from_config


class FakeCamera(Node):
    """Serves camera/capture by publishing the current scene (or a broken version of it)."""

    def __init__(self):
        super().__init__('fake_camera')
        group = ReentrantCallbackGroup()
        self.pub_rgb = self.create_publisher(Image, 'camera/color/image_raw', CAMERA)
        self.pub_cloud = self.create_publisher(PointCloud2, 'camera/depth/points', CAMERA)
        self.pub_info = self.create_publisher(CameraInfo, 'camera/color/camera_info', CAMERA)
        self.pub_holder = self.create_publisher(PoseStamped, 'holder/tcp_pose', SENSOR)
        self.create_service(Trigger, 'camera/capture', self.on_capture, callback_group=group)
        self.scene = None
        self.holder_pose = None
        self.mode = 'good'
        self.captures_done = 0
        self.received: dict[str, object] = {}
        for topic, typ in (('stain/patches', PointCloud2), ('part/pose', PoseStamped),
                           ('cleaning/performance', DiagnosticStatus),
                           ('perception/debug_image', Image)):
            self.create_subscription(
                typ, topic, lambda m, t=topic: self.received.__setitem__(t, m), LATCHED,
                callback_group=group)
        self.observe = self.create_client(Trigger, 'perception/observe', callback_group=group)

    def on_capture(self, request, response):
        if self.mode == 'silent':
            time.sleep(4.0)                 # longer than the node's capture_timeout
        s = self.scene
        rgb, cloud = s.rgb, s.cloud
        if self.mode == 'empty':
            cloud = np.full_like(cloud, np.nan)
        elif self.mode == 'black':
            rgb = np.zeros_like(rgb)
        stamp = self.get_clock().now().to_msg()
        frame = 'camera_color_optical_frame'
        self.pub_holder.publish(conv.pose_stamped_from_matrix(self.holder_pose, 'world', stamp))
        self.pub_info.publish(conv.camera_info(s.camera.width, s.camera.height, s.camera.K,
                                               frame, stamp))
        self.pub_rgb.publish(conv.image_from_rgb(rgb, frame, stamp))
        self.pub_cloud.publish(conv.pointcloud2_from_xyz(cloud, frame, stamp))
        self.captures_done += 1
        response.success = True
        return response


@pytest.fixture(scope='module')
def graph(tmp_path_factory):
    mesh = make_bowl()
    path = tmp_path_factory.mktemp('perception') / 'bowl.ply'
    save_mesh(mesh, path)
    rclpy.init()
    cam = FakeCamera()
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(cam)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    proc = NodeProcess('cleaning_cell.nodes.perception', [
        '--ros-args', '-p', f'mesh_file:={path}', '-p', 'capture_timeout:=2.0',
        '-p', 'frame_timeout:=15.0']).start()
    try:
        wait_for(lambda: cam.observe.service_is_ready() or not proc.alive(), 60,
                 'the perception/observe service')
        assert proc.alive(), proc.output()
        yield cam, proc, mesh
    finally:
        code = proc.stop()
        executor.shutdown()
        spinner.join(5)
        cam.destroy_node()
        rclpy.try_shutdown()
        assert code == 0, proc.output()


def _observe(cam: FakeCamera, timeout: float = 30.0) -> Trigger.Response:
    future = cam.observe.call_async(Trigger.Request())
    wait_for(future.done, timeout, 'the perception/observe response')
    return future.result()


def _scene(mesh, camera, spin: float, seed: int):
    T = facing_pose(camera, (0.02, -0.03, 0.47), 20.0, 0.7, spin)
    return render_scene(mesh, T, blob_stain(mesh, seed), camera, clutter=arm_clutter(T),
                        seed=seed)


def test_observe_publishes_the_core_stain_map_and_refuses_bad_input(graph):
    cam, proc, mesh = graph
    camera = camera_from_config()
    T_flange_part = make_transform(load_config('cell.yaml').get_vector('grasp.xyz', 3),
                                   load_config('cell.yaml').get_vector('grasp.rpy', 3))
    scene = _scene(mesh, camera, 0.4, 3)
    prior = scene.T_world_part @ make_transform((0.008, -0.005, 0.004), (0.03, -0.02, 0.04))
    cam.scene, cam.holder_pose = scene, prior @ invert(T_flange_part)

    res = _observe(cam)
    assert res.success, res.message
    wait_for(lambda: 'stain/patches' in cam.received and 'perception/debug_image'
             in cam.received, 10, 'the stain map and debug image')

    # the same frame through the core pipeline: the same pose, then the same stain map
    cfg = load_config('perception.yaml')
    params = localisation_from_config(cfg)
    model = part_model(mesh, params)
    loc = localise(scene.cloud.astype(np.float64), camera, model, params, prior)
    published = conv.matrix_from_pose(cam.received['part/pose'].pose)
    np.testing.assert_allclose(published, loc.T_world_part, atol=5e-4)  # open3d threads
    T_camera_part = invert(camera.T_world_camera) @ published
    core = stain_from_frame(model.projector, T_camera_part, camera, scene.rgb,
                            scene.cloud[..., 2].astype(np.float64), None,
                            vis_params=visibility_from_config(cfg, 0.0015))
    f = conv.fields_from_pointcloud2(cam.received['stain/patches'])
    assert cam.received['stain/patches'].header.frame_id == 'part'
    expected = np.flatnonzero(core.estimate.passes > 0)
    np.testing.assert_array_equal(np.sort(f['triangle_id']), expected)
    order = np.argsort(f['triangle_id'])
    np.testing.assert_array_equal(f['passes'][order], core.estimate.passes[expected])
    np.testing.assert_array_equal(f['observed'][order], core.estimate.observed[expected])
    np.testing.assert_allclose(f['area'][order], mesh.face_areas[expected], rtol=1e-6)
    np.testing.assert_allclose(np.stack([f['x'], f['y'], f['z']], 1)[order],
                               mesh.face_centroids[expected], atol=1e-6)
    # and it is the true stain on the visible triangles
    vis = core.estimate.observed
    true_stained = scene.passes > 0
    agree = np.mean((core.estimate.passes[vis] > 0) == true_stained[vis])
    assert agree > 0.97
    assert np.linalg.norm(published[:3, 3] - scene.T_world_part[:3, 3]) < 0.003
    perf = conv.values_from_diagnostic(cam.received['cleaning/performance'])
    assert float(perf['C_p']) == 0.0 and int(perf['C0']) == int(perf['C1']) > 0
    assert float(perf['stained_area_m2']) == pytest.approx(
        mesh.face_areas[core.estimate.passes > 0].sum(), rel=1e-9)
    debug = conv.rgb_from_image(cam.received['perception/debug_image'])
    assert debug.shape == scene.rgb.shape and (debug != scene.rgb).any()

    # bad input: each refused with its reason, the node keeps serving
    cam.mode = 'empty'
    res = _observe(cam)
    assert not res.success and 'empty cloud' in res.message
    cam.mode = 'black'
    res = _observe(cam)
    assert not res.success and 'black' in res.message
    cam.mode = 'silent'
    done = cam.captures_done
    res = _observe(cam)
    assert not res.success and 'did not answer within 2 s' in res.message, (
        res.message + proc.output())
    wait_for(lambda: cam.captures_done > done, 10, 'the late capture to finish')
    cam.mode = 'good'
    wrong = make_bowl(radius=0.09, depth=0.09, tab=False)
    cam.scene = render_scene(wrong, scene.T_world_part, np.zeros(wrong.n_faces, np.int8),
                             camera, seed=4)
    res = _observe(cam)
    assert not res.success and 'poor fit' in res.message, res.message

    # back to the stained part after a cleaning pass: C_p > 0 against the previous map
    cleaned = np.maximum(scene.passes.astype(int) - 1, 0)
    cam.scene = render_scene(mesh, scene.T_world_part, cleaned, camera,
                             clutter=arm_clutter(scene.T_world_part), seed=5)
    cam.received.pop('cleaning/performance', None)
    res = _observe(cam)
    assert res.success, res.message
    wait_for(lambda: 'cleaning/performance' in cam.received, 10, 'the new C_p')
    perf = conv.values_from_diagnostic(cam.received['cleaning/performance'])
    assert int(perf['C0']) > int(perf['C1']) and float(perf['C_p']) > 0
    assert proc.alive()


def test_parameters_are_validated(graph):
    cam, proc, _ = graph
    client = AsyncParameterClient(cam, 'perception')
    wait_for(lambda: client.services_are_ready(), 10, 'the parameter services')

    def set_one(name, value):
        future = client.set_parameters([Parameter(name, value=value)])
        wait_for(future.done, 10, f'setting {name}')
        return future.result().results[0]

    bad = set_one('n_clusters', 1)
    assert not bad.successful and 'n_clusters' in bad.reason and '2' in bad.reason
    bad = set_one('capture_timeout', 0.0)
    assert not bad.successful and 'capture_timeout' in bad.reason
    bad = set_one('mesh_file', '/elsewhere.ply')
    assert not bad.successful and 'start-up only' in bad.reason
    # (a change after the first observation is refused, before it it takes effect:
    # test_bad_input_perception.py)
    assert set_one('n_clusters', 4).successful
    assert proc.alive()


def test_observe_against_the_sim_driver():
    """The real driver: its camera/capture, joint states and holder pose; the estimate against
    the driver's ground-truth topics (read by the test only)."""
    pytest.importorskip('cleaning_cell.nodes.sim_driver')
    own_init = not rclpy.ok()
    if own_init:
        rclpy.init()
    ns = ['-r', '__ns:=/with_sim']          # apart from the fake camera of the other tests
    node = Node('sim_driver_probe', namespace='/with_sim')
    got: dict[str, object] = {}
    for topic, typ in (('stain/patches', PointCloud2), ('part/pose', PoseStamped),
                       ('ground_truth/stain', PointCloud2),
                       ('ground_truth/part_pose', PoseStamped)):
        node.create_subscription(typ, topic, lambda m, t=topic: got.__setitem__(t, m), LATCHED)
    observe = node.create_client(Trigger, 'perception/observe')
    # the single-sheet bowl: its whole stain is in the first view (the shell demo needs its
    # three observation views for that)
    part = ['-p', 'part:=demo_bowl_single']
    driver = NodeProcess('cleaning_cell.nodes.sim_driver',
                         ['--ros-args', *ns, '-p', 'camera_rate:=0.0', *part]).start()
    perception = NodeProcess('cleaning_cell.nodes.perception', ['--ros-args', *ns, *part]).start()
    try:
        spin = lambda: rclpy.spin_once(node, timeout_sec=0.05)  # noqa: E731
        wait_for(lambda: observe.service_is_ready() or not perception.alive(), 120,
                 'perception/observe', spin)
        assert perception.alive(), perception.output()
        result = None
        for _ in range(3):        # the driver may still be starting its camera service, or
            future = observe.call_async(Trigger.Request())    # slow to answer under load
            wait_for(future.done, 60, 'the observe response', spin)
            result = future.result()
            if result.success or not ('not available' in result.message
                                      or 'did not answer' in result.message):
                break
        assert result.success, result.message + '\n' + perception.output()
        wait_for(lambda: {'stain/patches', 'ground_truth/stain', 'ground_truth/part_pose',
                          'part/pose'} <= set(got), 30, 'the stain map and ground truth', spin)
        est = conv.matrix_from_pose(got['part/pose'].pose)
        true = conv.matrix_from_pose(got['ground_truth/part_pose'].pose)
        assert np.linalg.norm(est[:3, 3] - true[:3, 3]) < 0.003
        patches = conv.fields_from_pointcloud2(got['stain/patches'])
        gt = conv.fields_from_pointcloud2(got['ground_truth/stain'])
        true_passes = np.rint(gt['passes']).astype(int)
        seen = patches['observed'] > 0
        found = patches['triangle_id'][seen]
        precision = np.mean(true_passes[found] > 0)
        assert precision > 0.9 and seen.sum() > 0.5 * (true_passes > 0).sum()
    finally:
        assert perception.stop() == 0, perception.output()
        driver.stop()
        node.destroy_node()
        if own_init:
            rclpy.try_shutdown()
