"""sim_driver: the PyBullet cell behind the driver contract of ARCHITECTURE §3 (both arms, the
camera, contact paths with process parameters) plus evaluation-only ground truth."""
from __future__ import annotations

import queue
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, WrenchStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import (
    FloatingPointRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from cleaning_cell import conversions as cv
from cleaning_cell.config import ConfigError, load_config
from cleaning_cell.core.mesh import MeshError
from cleaning_cell.core.oscillation import process_from_config
from cleaning_cell.qos import CAMERA, COMMAND, LATCHED, SENSOR
from cleaning_cell.sim.abrasion import PATTERNS, PLANES, PROCESS_LIMITS, ProcessParams
from cleaning_cell.sim.cell import SimCell
from cleaning_cell.sim.motion import MotionResult
from cleaning_cell.sim.world import ARMS
from cleaning_cell.tools.prepare_part import build_part, demo_part_name, load_prepared

GROUND_TRUTH = 'ground_truth'   # namespace of the evaluation-only topics


@dataclass
class Command:
    """One queued command: topic it came on, id (its header stamp), arm, payload."""

    topic: str
    command_id: str
    arm: str
    kind: str                       # 'trajectory' | 'contact'
    data: tuple = field(default_factory=tuple)


class SimDriver(Node):
    """The sim cell as a driver node; the simulation runs in a worker thread so the node keeps
    answering (states, camera, stop, parameters) while a motion runs."""

    def __init__(self) -> None:
        super().__init__('sim_driver')
        cell_cfg = load_config('cell.yaml')
        sim_cfg = load_config('sim.yaml')
        self._declare_parameters(cell_cfg, sim_cfg)
        self.sim = self._build_sim(cell_cfg, sim_cfg)
        for arm in ARMS:
            self.sim.set_joint_prefix(arm, self.get_parameter(f'{arm}.joint_prefix').value)
        self.frame_id = sim_cfg.get_str('camera.frame_id', 'camera_color_optical_frame')
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.pub_js = {a: self.create_publisher(JointState, f'{a}/joint_states', SENSOR)
                       for a in ARMS}
        self.pub_tcp = {a: self.create_publisher(PoseStamped, f'{a}/tcp_pose', SENSOR)
                        for a in ARMS}
        self.pub_wrench = self.create_publisher(WrenchStamped, 'cleaner/tcp_wrench', SENSOR)
        self.pub_result = self.create_publisher(DiagnosticStatus, 'driver/result', COMMAND)
        self.pub_status = self.create_publisher(DiagnosticArray, 'driver/status', SENSOR)
        self.pub_image = self.create_publisher(Image, 'camera/color/image_raw', CAMERA)
        self.pub_info = self.create_publisher(CameraInfo, 'camera/color/camera_info', CAMERA)
        self.pub_cloud = self.create_publisher(PointCloud2, 'camera/depth/points', CAMERA)
        self.pub_depth = self.create_publisher(Image, 'camera/depth/image_raw', CAMERA)
        self.pub_gt_stain = self.create_publisher(PointCloud2, f'{GROUND_TRUTH}/stain', LATCHED)
        self.pub_gt_pose = self.create_publisher(PoseStamped, f'{GROUND_TRUTH}/part_pose',
                                                 LATCHED)
        for arm in ARMS:
            self.create_subscription(JointTrajectory, f'{arm}/joint_trajectory',
                                     lambda msg, a=arm: self.on_joint_trajectory(a, msg),
                                     COMMAND)
        self.create_subscription(Path, 'cleaner/contact_path', self.on_contact_path, COMMAND)
        self.create_service(Trigger, 'camera/capture', self.on_capture)
        self.create_service(Trigger, 'driver/stop', self.on_stop)

        self._queue: queue.Queue[Command | None] = queue.Queue(maxsize=64)
        self._stop = threading.Event()
        self._active: Command | None = None
        self._last_problem = {a: '' for a in ARMS}
        self._lock = threading.Lock()
        self._gt_dirty = True
        rate = self.get_parameter('state_rate').value
        self.create_timer(1.0 / rate, self.publish_state)
        self.create_timer(0.5, self.publish_status)
        cam_rate = self.get_parameter('camera_rate').value
        if cam_rate > 0:
            self.create_timer(1.0 / cam_rate, self.publish_frame)
        self._worker = threading.Thread(target=self._work, name='sim_driver_worker',
                                        daemon=True)
        self._worker.start()
        self.publish_ground_truth()
        self.get_logger().info(
            f'sim cell ready: part with {len(self.sim.stain.thickness)} triangles, '
            f'{int((self.sim.stain.thickness > 0).sum())} stained')

    # ------------------------------------------------------------------ parameters
    def _declare_parameters(self, cell_cfg, sim_cfg) -> None:
        d = ParameterDescriptor
        self.declare_parameter('part', '', d(description='part name in parts.yaml (default: '
                                             'its demo_part); ignored if part_folder is set'))
        self.declare_parameter('part_folder', '', d(description='a prepared part folder '
                                                    '(mesh.ply + stain.npy)'))
        self.declare_parameter('realtime', sim_cfg.get_bool('physics.realtime'),
                               d(description='pace motions to the wall clock'))
        self.declare_parameter('state_rate', 50.0, d(description='joint state / TCP / wrench '
                                                     'publishing rate, Hz'))
        self.declare_parameter('camera_rate', 0.5, d(description='frames per wall second '
                                                     'published without a request (0: only '
                                                     'on camera/capture)'))
        for arm in ARMS:
            self.declare_parameter(f'{arm}.joint_prefix',
                                   cell_cfg.get_str(f'robots.{arm}.joint_prefix'),
                                   d(description=f'{arm} joint names are <prefix>1..7',
                                     read_only=True))
        defaults = process_from_config(load_config('process.yaml'))   # the cell's defaults
        for name, (lo, hi, unit, text) in PROCESS_LIMITS.items():
            self.declare_parameter(
                f'process.{name}', float(getattr(defaults, name)),
                d(description=f'{text} [{unit}]', type=ParameterType.PARAMETER_DOUBLE,
                  floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi)]))
        self.declare_parameter('process.oscillation', defaults.oscillation,
                               d(description=f'force oscillation pattern: {list(PATTERNS)}'))
        self.declare_parameter('process.plane', defaults.plane,
                               d(description=f'oscillation plane of the tool frame: '
                                             f'{list(PLANES)}'))

    def _on_set_parameters(self, params) -> SetParametersResult:
        from cleaning_cell.sim.abrasion import check_process_value  # noqa: PLC0415

        for prm in params:
            if prm.name.startswith('process.'):
                value = prm.value
                if prm.type_ == prm.Type.INTEGER:
                    value = float(value)
                reason = check_process_value(prm.name.split('.', 1)[1], value)
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
            if prm.name == 'realtime':
                self.sim.settings = _replace(self.sim.settings, realtime=bool(prm.value))
                self.sim.runner.s = self.sim.settings
        return SetParametersResult(successful=True)

    def process(self) -> ProcessParams:
        """The process parameters now (applied at the start of a contact path)."""
        values = {}
        for name in PROCESS_LIMITS:
            values[name] = float(self.get_parameter(f'process.{name}').value)
        values['oscillation'] = self.get_parameter('process.oscillation').value
        values['plane'] = self.get_parameter('process.plane').value
        return ProcessParams(**values)

    def _build_sim(self, cell_cfg, sim_cfg) -> SimCell:

        folder = self.get_parameter('part_folder').value
        if folder:
            mesh, passes = load_prepared(folder)
        else:
            name = self.get_parameter('part').value or demo_part_name()
            prepared = build_part(name)
            mesh, passes = prepared.mesh, prepared.stain
        sim = SimCell.from_passes(mesh.vertices, mesh.faces, passes, cell_cfg, sim_cfg)
        if self.get_parameter('realtime').value != sim.settings.realtime:
            sim.settings = _replace(sim.settings, realtime=self.get_parameter('realtime').value)
            sim.runner.s = sim.settings
        return sim

    # ------------------------------------------------------------------ commands in
    def on_joint_trajectory(self, arm: str, msg: JointTrajectory) -> None:
        cid = cv.stamp_id(msg.header.stamp)
        topic = f'{arm}/joint_trajectory'
        try:
            names, times, positions, _ = cv.arrays_from_joint_trajectory(msg)
        except ValueError as exc:
            self._publish_result(Command(topic, cid, arm, 'trajectory'),
                                 MotionResult('refused', str(exc)))
            return
        self._enqueue(Command(topic, cid, arm, 'trajectory', (names, times, positions)))

    def on_contact_path(self, msg: Path) -> None:
        cid = cv.stamp_id(msg.header.stamp)
        cmd = Command('cleaner/contact_path', cid, 'cleaner', 'contact')
        if msg.header.frame_id not in ('', 'world'):
            self._publish_result(cmd, MotionResult(
                'refused', f'contact path frame {msg.header.frame_id!r}: expected world'))
            return
        try:
            times, poses = cv.poses_from_path(msg)
        except ValueError as exc:
            self._publish_result(cmd, MotionResult('refused', f'bad contact path: {exc}'))
            return
        cmd.data = (times, poses)
        self._enqueue(cmd)

    def _enqueue(self, cmd: Command) -> None:
        try:
            self._queue.put_nowait(cmd)
        except queue.Full:
            self._publish_result(cmd, MotionResult('refused', 'command queue full (64)'))

    def on_stop(self, request, response):
        self._stop.set()
        dropped = 0
        while True:
            try:
                cmd = self._queue.get_nowait()
            except queue.Empty:
                break
            if cmd is not None:
                dropped += 1
                self._publish_result(cmd, MotionResult('aborted', 'stopped by driver/stop '
                                                       'before it started'))
        active = self._active
        response.success = True
        response.message = (f'stopped {active.topic if active else "nothing"}; '
                            f'{dropped} queued commands dropped')
        return response

    # ------------------------------------------------------------------ worker
    def _work(self) -> None:
        while True:
            cmd = self._queue.get()
            if cmd is None:
                return
            self._stop.clear()
            self._active = cmd
            t0 = time.monotonic()
            try:
                if cmd.kind == 'trajectory':
                    res = self.sim.move_joints(cmd.arm, *cmd.data, stop=self._stop.is_set)
                else:
                    res = self.sim.run_contact_path(*cmd.data, self.process(),
                                                    stop=self._stop.is_set)
            except Exception as exc:  # a bug must not kill the driver: report it
                self.get_logger().error(f'{cmd.topic} {cmd.command_id}: {exc!r}')
                res = MotionResult('aborted', f'internal error: {exc!r}')
            res.values.setdefault('wall_time', round(time.monotonic() - t0, 4))
            self._active = None
            self._last_problem[cmd.arm] = '' if res.ok else res.reason
            self._gt_dirty = True
            self._publish_result(cmd, res)
            self.publish_ground_truth()

    def _publish_result(self, cmd: Command, res: MotionResult) -> None:
        level = {'succeeded': 'ok', 'refused': 'warn'}.get(res.outcome, 'error')
        values = {'command_id': cmd.command_id, 'command': cmd.topic, 'outcome': res.outcome,
                  'duration': float(res.duration), 'peak_force': float(res.peak_force),
                  'reason': res.reason}
        values.update({k: v for k, v in res.values.items() if k not in values})
        msg = cv.diagnostic_status('sim_driver/result', level,
                                   f'{res.outcome}: {res.reason}' if res.reason else res.outcome,
                                   values)
        self.pub_result.publish(msg)
        if not res.ok:
            self.get_logger().warn(f'{cmd.topic} {cmd.command_id} {res.outcome}: {res.reason}')

    # ------------------------------------------------------------------ state out
    def publish_state(self) -> None:
        stamp = self.get_clock().now().to_msg()
        for arm in ARMS:
            self.pub_js[arm].publish(cv.joint_state(
                self.sim.joint_names(arm), self.sim.joint_positions(arm),
                self.sim.joint_velocities(arm), stamp=stamp))
            self.pub_tcp[arm].publish(cv.pose_stamped_from_matrix(self.sim.tcp_pose(arm),
                                                                  'world', stamp))
        self.pub_wrench.publish(cv.wrench_stamped((0.0, 0.0, self.sim.force), (0.0, 0.0, 0.0),
                                                  'tool', stamp))

    def publish_status(self) -> None:
        active = self._active
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        for arm in ARMS:
            mine = active is not None and active.arm == arm
            mode = ('contact' if mine and active.kind == 'contact'
                    else 'trajectory' if mine else 'idle')
            problem = self._last_problem[arm]
            msg.status.append(cv.diagnostic_status(
                f'sim_driver/{arm}', 'warn' if problem else 'ok',
                problem or 'ok',
                {'mode': mode, 'active': mine, 'safety': problem or 'ok',
                 'tracking_error': self.sim.tracking_error(arm),
                 'sim_time': round(self.sim.time, 4), 'queued': self._queue.qsize()}))
        self.pub_status.publish(msg)

    def publish_frame(self) -> str:
        """Render a fresh frame and publish image, info, depth and cloud with one stamp."""
        frame = self.sim.capture()
        stamp = self.get_clock().now().to_msg()
        cam = self.sim.camera.model
        self.pub_image.publish(cv.image_from_rgb(frame.rgb, self.frame_id, stamp))
        self.pub_info.publish(cv.camera_info(cam.width, cam.height, cam.K, self.frame_id, stamp))
        self.pub_depth.publish(cv.image_from_depth(frame.depth, self.frame_id, stamp))
        self.pub_cloud.publish(cv.pointcloud2_from_xyz(frame.points, self.frame_id, stamp))
        return cv.stamp_id(stamp)

    def on_capture(self, request, response):
        try:
            response.message = f'frame {self.publish_frame()}'
            response.success = True
        except Exception as exc:  # report, keep running
            response.success, response.message = False, f'capture failed: {exc!r}'
        return response

    def publish_ground_truth(self) -> None:
        """Evaluation only: stain thickness per triangle and the true part pose."""
        if not self._gt_dirty:
            return
        self._gt_dirty = False
        stamp = self.get_clock().now().to_msg()
        h = self.sim.thickness()
        self.pub_gt_stain.publish(cv.pointcloud2_from_fields(
            {'triangle_id': np.arange(len(h), dtype=np.uint32),
             'thickness': h.astype(np.float32),
             'passes': (h / self.sim.layer_thickness).astype(np.float32)}, 'part', stamp))
        self.pub_gt_pose.publish(cv.pose_stamped_from_matrix(self.sim.part_pose(), 'world',
                                                             stamp))

    def destroy_node(self) -> None:
        self._stop.set()
        try:
            self._queue.put_nowait(None)
        except queue.Full:
            pass
        self._worker.join(timeout=5.0)
        self.sim.close()
        super().destroy_node()


def _replace(settings, **changes):
    from dataclasses import replace  # noqa: PLC0415

    return replace(settings, **changes)


def main(args=None) -> None:
    rclpy.init(args=args)
    node = None
    try:
        node = SimDriver()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ConfigError, MeshError, ValueError) as exc:
        print(f'sim_driver: {exc}', file=sys.stderr)
        raise SystemExit(1) from None
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
