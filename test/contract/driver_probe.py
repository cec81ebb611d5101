"""The driver contract's probe: a test node holding the latest messages of every driver output,
with command helpers that wait for the matching ``driver/result``. Used by the contract suite's
conftest and by the sim driver's own graph tests (persistence, lifecycle)."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, WrenchStamped
from nav_msgs.msg import Path as PathMsg
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # graph_utils
from graph_utils import wait_for  # noqa: E402

from cleaning_cell import conversions as cv  # noqa: E402
from cleaning_cell.qos import CAMERA, COMMAND, LATCHED, SENSOR  # noqa: E402

ARMS = ('holder', 'cleaner')
DEFAULT_DRIVER = f'{sys.executable} -m cleaning_cell.nodes.sim_driver'


class Probe:
    """A test node: latest messages of every driver output, and command helpers that wait for
    the matching ``driver/result``."""

    def __init__(self) -> None:
        self.node = rclpy.create_node('driver_contract_probe')
        n = self.node
        self.joint_states: dict[str, JointState | None] = dict.fromkeys(ARMS)
        self.tcp: dict[str, PoseStamped | None] = dict.fromkeys(ARMS)
        self.wrenches: list[WrenchStamped] = []
        self.results: list[DiagnosticStatus] = []
        self.status: DiagnosticArray | None = None
        self.images: list[Image] = []
        self.infos: list[CameraInfo] = []
        self.clouds: list[PointCloud2] = []
        self.part_pose: PoseStamped | None = None
        for arm in ARMS:
            n.create_subscription(JointState, f'{arm}/joint_states',
                                  lambda m, a=arm: self.joint_states.__setitem__(a, m), SENSOR)
            n.create_subscription(PoseStamped, f'{arm}/tcp_pose',
                                  lambda m, a=arm: self.tcp.__setitem__(a, m), SENSOR)
        n.create_subscription(WrenchStamped, 'cleaner/tcp_wrench', self.wrenches.append, SENSOR)
        n.create_subscription(DiagnosticStatus, 'driver/result', self.results.append, COMMAND)
        n.create_subscription(DiagnosticArray, 'driver/status',
                              lambda m: setattr(self, 'status', m), SENSOR)
        n.create_subscription(Image, 'camera/color/image_raw', self.images.append, CAMERA)
        n.create_subscription(CameraInfo, 'camera/color/camera_info', self.infos.append, CAMERA)
        n.create_subscription(PointCloud2, 'camera/depth/points', self.clouds.append, CAMERA)
        for topic in ('ground_truth/part_pose', 'part/pose'):
            n.create_subscription(PoseStamped, topic,
                                  lambda m: setattr(self, 'part_pose', m), LATCHED)
        self.pub_traj = {a: n.create_publisher(JointTrajectory, f'{a}/joint_trajectory', COMMAND)
                         for a in ARMS}
        self.pub_path = n.create_publisher(PathMsg, 'cleaner/contact_path', COMMAND)
        self.capture_client = n.create_client(Trigger, 'camera/capture')
        self.stop_client = n.create_client(Trigger, 'driver/stop')
        self.params = AsyncParameterClient(n, os.environ.get('CLEANING_CELL_DRIVER_NODE',
                                                             'sim_driver'))
        self._next_id = 1000

    # -- plumbing
    def spin(self) -> None:
        rclpy.spin_once(self.node, timeout_sec=0.02)

    def wait(self, condition, timeout: float, what: str) -> None:
        wait_for(condition, timeout, what, spin=self.spin)

    def stamp(self) -> Time:
        self._next_id += 1
        return Time(sec=self._next_id, nanosec=123)

    def positions(self, arm: str) -> np.ndarray:
        self.wait(lambda: self.joint_states[arm] is not None, 30, f'{arm}/joint_states')
        return np.array(self.joint_states[arm].position)

    def names(self, arm: str) -> list[str]:
        self.positions(arm)
        return list(self.joint_states[arm].name)

    def settle(self, arm: str, seconds: float = 0.3) -> np.ndarray:
        """Joint positions after a few fresh messages."""
        self.joint_states[arm] = None
        self.positions(arm)
        deadline = self.node.get_clock().now().nanoseconds + seconds * 1e9
        self.wait(lambda: self.node.get_clock().now().nanoseconds > deadline, seconds + 5,
                  'a short settle')
        return self.positions(arm)

    def result_for(self, command_id: str, timeout: float) -> dict[str, str]:
        def find():
            for r in self.results:
                if cv.values_from_diagnostic(r).get('command_id') == command_id:
                    return r
            return None
        self.wait(lambda: find() is not None, timeout, f'driver/result of command {command_id}')
        return cv.values_from_diagnostic(find())

    # -- commands
    def send_trajectory(self, arm: str, names, times, positions, timeout: float = 60.0
                        ) -> dict[str, str]:
        stamp = self.stamp()
        msg = cv.joint_trajectory_from_arrays(names, np.asarray(times, float),
                                              np.asarray(positions, float), stamp=stamp)
        self.wait(lambda: self.node.count_subscribers(f'{arm}/joint_trajectory') > 0, 30,
                  f'the driver to subscribe {arm}/joint_trajectory')
        self.pub_traj[arm].publish(msg)
        return self.result_for(cv.stamp_id(stamp), timeout)

    def send_raw_trajectory(self, arm: str, msg: JointTrajectory, timeout: float = 60.0
                            ) -> dict[str, str]:
        msg.header.stamp = self.stamp()
        self.pub_traj[arm].publish(msg)
        return self.result_for(cv.stamp_id(msg.header.stamp), timeout)

    def send_path(self, times, poses, timeout: float = 120.0) -> dict[str, str]:
        stamp = self.stamp()
        self.wait(lambda: self.node.count_subscribers('cleaner/contact_path') > 0, 30,
                  'the driver to subscribe cleaner/contact_path')
        self.pub_path.publish(cv.path_from_poses(times, poses, 'world', stamp))
        return self.result_for(cv.stamp_id(stamp), timeout)

    def call(self, client, timeout: float = 30.0):
        self.wait(client.service_is_ready, 30, f'service {client.srv_name}')
        future = client.call_async(Trigger.Request())
        self.wait(future.done, timeout, f'reply of {client.srv_name}')
        return future.result()

    def set_params(self, **values: float | str):
        """Set process.* parameters; returns the SetParametersResult list."""
        return self.set_driver_params({f'process.{k}': v for k, v in values.items()})

    def set_driver_params(self, values: dict):
        """Set driver parameters by full name; returns the SetParametersResult list."""
        self.wait(lambda: self.params.services_are_ready(), 30, 'the parameter services')
        future = self.params.set_parameters([Parameter(k, value=v) for k, v in values.items()])
        self.wait(future.done, 30, 'set_parameters reply')
        return future.result().results
