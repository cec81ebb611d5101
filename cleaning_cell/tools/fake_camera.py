"""fake_camera: the cell's RGB-D camera for tests of a robot bridge (the camera is its own device,
not the robot's): renders the sim's world in kinematic mode (sim/world.py, sim/camera.py) with
both arms where their stacks' ``/<ns>/joint_states`` say (as published by tools/fake_lbr.py or
real robots), the part on the holder's flange at cell.yaml's grasp.

Offers the contract's camera topics (``camera/color/image_raw``, ``camera/color/camera_info``,
``camera/depth/points``, ``camera/depth/image_raw``; a frame only on ``camera/capture``) and,
evaluation only, the world's part pose on ``ground_truth/part_pose`` (latched, 1 Hz). The stain
is the part's initial one (nothing abrades here).
"""
from __future__ import annotations

import threading
import time

import numpy as np
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_srvs.srv import Trigger

from cleaning_cell import conversions as cv
from cleaning_cell.config import load_config
from cleaning_cell.nodes.node_main import run_node
from cleaning_cell.qos import CAMERA, LATCHED
from cleaning_cell.settings.sim import camera, sim_world

ARMS = ('holder', 'cleaner')
NAME = 'fake_camera'


class FakeCamera(Node):
    def __init__(self) -> None:
        super().__init__(NAME)
        d = ParameterDescriptor
        self.declare_parameter('part', '', d(read_only=True))
        self.declare_parameter('part_folder', '', d(read_only=True))
        for arm in ARMS:
            self.declare_parameter(f'{arm}.namespace', f'lbr_{arm}', d(read_only=True))
            self.declare_parameter(f'{arm}.joint_prefix', '', d(
                description='empty: <ns>_A', read_only=True))
        from cleaning_cell.configured import build_part, demo_part_name  # noqa: PLC0415
        from cleaning_cell.core.geometry.parts import load_prepared  # noqa: PLC0415
        folder = self.get_parameter('part_folder').value
        if folder:
            mesh, stain = load_prepared(folder)
        else:
            prepared = build_part(self.get_parameter('part').value or demo_part_name())
            mesh, stain = prepared.mesh, prepared.stain
        cell, sim = load_config('cell.yaml'), load_config('sim.yaml')
        self.world = sim_world(cell, sim, mesh.vertices, mesh.faces,
                               np.asarray(stain, float) * sim.get_float('part.layer_thickness'))
        self.camera = camera(cell, sim)
        self.frame_id = sim.get_str('camera.frame_id', 'camera_color_optical_frame')
        self.lock = threading.Lock()
        self.q: dict[str, np.ndarray | None] = dict.fromkeys(ARMS)
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        for arm in ARMS:
            ns = self.get_parameter(f'{arm}.namespace').value.strip('/')
            prefix = self.get_parameter(f'{arm}.joint_prefix').value or f'{ns}_A'
            names = [f'{prefix}{i}' for i in range(1, 8)]
            self.create_subscription(JointState, f'/{ns}/joint_states',
                                     lambda m, a=arm, n=names: self.on_state(a, n, m), qos)
        self.pub_image = self.create_publisher(Image, 'camera/color/image_raw', CAMERA)
        self.pub_info = self.create_publisher(CameraInfo, 'camera/color/camera_info', CAMERA)
        self.pub_cloud = self.create_publisher(PointCloud2, 'camera/depth/points', CAMERA)
        self.pub_depth = self.create_publisher(Image, 'camera/depth/image_raw', CAMERA)
        self.pub_gt = self.create_publisher(PoseStamped, 'ground_truth/part_pose', LATCHED)
        self.create_service(Trigger, 'camera/capture', self.on_capture,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.create_timer(1.0, self.publish_part_pose)

    def on_state(self, arm: str, names: list[str], msg: JointState) -> None:
        try:
            idx = [list(msg.name).index(n) for n in names]
        except ValueError:
            return
        with self.lock:
            self.q[arm] = np.array([msg.position[i] for i in idx], float)

    def _sync(self) -> bool:
        with self.lock:
            qs = dict(self.q)
        if any(q is None for q in qs.values()):
            return False
        for arm, q in qs.items():
            self.world.set_joints(arm, q)
        self.world.sync_attached()
        return True

    def publish_part_pose(self) -> None:
        if self._sync():
            self.pub_gt.publish(cv.pose_stamped_from_matrix(
                self.world.part_pose(), 'world', self.get_clock().now().to_msg()))

    def on_capture(self, request, response):
        try:
            if not self._sync():
                response.success, response.message = False, 'no joint states of both arms yet'
                return response
            frame = self.camera.capture(self.world.client, time.monotonic())
            stamp = self.get_clock().now().to_msg()
            m = self.camera.model
            self.pub_image.publish(cv.image_from_rgb(frame.rgb, self.frame_id, stamp))
            self.pub_info.publish(cv.camera_info(m.width, m.height, m.K, self.frame_id, stamp))
            self.pub_depth.publish(cv.image_from_depth(frame.depth, self.frame_id, stamp))
            self.pub_cloud.publish(cv.pointcloud2_from_xyz(frame.points, self.frame_id, stamp))
            response.success, response.message = True, f'frame {cv.stamp_id(stamp)}'
        except Exception as exc:  # noqa: BLE001 - report, keep running
            response.success, response.message = False, f'capture failed: {exc!r}'
        return response

    def shutdown(self) -> None:
        self.world.close()
        self.destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the camera until SIGINT (exit 0)."""
    run_node(NAME, FakeCamera, threads=2, args=args)


if __name__ == '__main__':
    main()
