"""Bad input to the perception node (issue 17): a saturated image is refused as such (never
"clean"), a real 0-point cloud is refused, n_clusters takes effect before the first observation
and is refused with the reason after it, start-up parameters give one line and exit 2 (an
integer for a float parameter is accepted)."""
from __future__ import annotations

import subprocess
import sys
import threading

import numpy as np
import pytest
import rclpy
from graph_utils import ROOT, NodeProcess, wait_for
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from render_scene import make_bowl
from test_perception_node import FakeCamera, _observe, _scene

from cleaning_cell import conversions as conv
from cleaning_cell.config import load_config
from cleaning_cell.configured import camera_from_config
from cleaning_cell.core.geometry.mesh import save_mesh
from cleaning_cell.core.geometry.transforms import invert, make_transform

pytestmark = pytest.mark.graph


class BadCamera(FakeCamera):
    """FakeCamera with two more faults: an all-white image, a cloud of 0 points."""

    def on_capture(self, request, response):
        if self.mode not in ('white', 'zero'):
            return super().on_capture(request, response)
        s = self.scene
        rgb = np.full_like(s.rgb, 255) if self.mode == 'white' else s.rgb
        cloud = s.cloud if self.mode == 'white' else np.zeros((0, 3), np.float32)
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
    path = tmp_path_factory.mktemp('bad_perception') / 'bowl.ply'
    save_mesh(mesh, path)
    rclpy.init()
    cam = BadCamera()
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(cam)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    proc = NodeProcess('cleaning_cell.nodes.perception', [     # integers for float parameters
        '--ros-args', '-p', f'mesh_file:={path}', '-p', 'capture_timeout:=20',
        '-p', 'frame_timeout:=15']).start()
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


def _params(cam):
    client = AsyncParameterClient(cam, 'perception')
    wait_for(lambda: client.services_are_ready(), 10, 'the parameter services')

    def set_one(name, value):
        future = client.set_parameters([Parameter(name, value=value)])
        wait_for(future.done, 10, f'setting {name}')
        return future.result().results[0]

    def get(name):
        future = client.get_parameters([name])
        wait_for(future.done, 10, f'getting {name}')
        return future.result().values[0]
    return set_one, get


def test_bad_frames_and_n_clusters(graph):
    cam, proc, mesh = graph
    set_one, get = _params(cam)
    v = get('capture_timeout')                    # -p capture_timeout:=20 taken as 20.0
    assert v.type == 3 and v.double_value == 20.0
    camera = camera_from_config()
    cell = load_config('cell.yaml')
    T_flange_part = make_transform(cell.get_vector('grasp.xyz', 3),
                                   cell.get_vector('grasp.rpy', 3))
    scene = _scene(mesh, camera, 0.4, 3)
    cam.scene, cam.holder_pose = scene, scene.T_world_part @ invert(T_flange_part)

    # before any observation a bad frame changes nothing, and n_clusters takes effect
    cam.mode = 'white'
    res = _observe(cam)
    assert not res.success and 'camera/color/image_raw is saturated: 100% of the pixels are ' \
        'white' in res.message, res.message
    assert 'stain/patches' not in cam.received         # never "clean"
    cam.mode = 'zero'
    res = _observe(cam)
    assert not res.success and 'empty cloud' in res.message, res.message
    assert set_one('n_clusters', 3).successful
    assert set_one('n_clusters', 4).successful

    cam.mode = 'good'
    res = _observe(cam)
    assert res.success, res.message
    # after it: n_clusters lowered or raised is refused with the reason; observe still works
    for value in (2, 3, 6):
        r = set_one('n_clusters', value)
        assert not r.successful and 'n_clusters is fixed at 4 since the first observation' \
            in r.reason and 'state_file' in r.reason, r.reason
    assert get('n_clusters').integer_value == 4
    cam.mode = 'white'
    res = _observe(cam)
    assert not res.success and 'saturated' in res.message
    cam.mode = 'good'
    res = _observe(cam)
    assert res.success, res.message
    assert proc.alive()


@pytest.mark.parametrize('args,expected', [
    (['-p', 'n_clusters:=20'], 'perception: parameter n_clusters: value 20 refused: must be an '
                               'integer in [2, 8] levels'),
    (['-p', 'capture_timeout:=0.0'], 'perception: parameter capture_timeout: value 0.0 refused'),
    (['-p', 'frame_timeout:=soon'], "perception: parameter frame_timeout: value 'soon' refused: "
                                    'must be a number in [0.05, 120.0] s'),
    (['-p', 'mesh_file:=/nowhere/part.ply'], 'perception: cannot load the part: '
                                             '/nowhere/part.ply: mesh file not found'),
])
def test_bad_start_up_parameters_are_one_line_and_exit_2(args, expected):
    res = subprocess.run([sys.executable, '-m', 'cleaning_cell.nodes.perception', '--ros-args',
                          *args], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode == 2, res.stdout + res.stderr
    lines = [s for s in res.stderr.splitlines() if s.strip()]
    assert len(lines) == 1 and lines[0].startswith(expected), lines
    assert 'perception: perception:' not in res.stderr
    assert 'Traceback' not in res.stdout + res.stderr


def test_joint_prefixes_are_start_up_parameters_as_in_the_other_nodes(graph):
    """`-p holder.joint_prefix:=lbr_A` means the same to perception as to the driver and the
    trajectory generator (it read cell.yaml's prefix before, so arm removal silently found no
    joints); read-only, like theirs."""
    cam, proc, _ = graph
    set_one, get = _params(cam)
    cell = load_config('cell.yaml')
    for arm in ('holder', 'cleaner'):
        assert get(f'{arm}.joint_prefix').string_value == cell.get_str(
            f'robots.{arm}.joint_prefix')
    res = set_one('holder.joint_prefix', 'lbr_A')
    assert not res.successful and 'read-only' in res.reason.lower(), res
    assert proc.alive()
