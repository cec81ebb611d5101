"""sim_driver: the PyBullet cell behind the driver contract of ARCHITECTURE §3 (both arms, the
camera, contact paths with process parameters) plus evaluation-only ground truth."""
from __future__ import annotations

import itertools
import os
import queue
import threading
import time
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, WrenchStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import (
    FloatingPointRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from cleaning_cell import conversions as cv
from cleaning_cell.config import load_config
from cleaning_cell.core.geometry.parts import build_part, demo_part_name, load_prepared
from cleaning_cell.core.paths.oscillation import process_from_config
from cleaning_cell.nodes.node_main import StartupError, run_node
from cleaning_cell.qos import CAMERA, COMMAND, LATCHED, SENSOR
from cleaning_cell.sim.abrasion import (
    PATTERNS,
    PLANES,
    PROCESS_LIMITS,
    ProcessParams,
    check_process_value,
)
from cleaning_cell.sim.cell import SimCell, StateFileError
from cleaning_cell.sim.motion import MotionResult
from cleaning_cell.sim.world import ARMS

GROUND_TRUTH = 'ground_truth'   # namespace of the evaluation-only topics
RATE_LIMITS = {'state_rate': (1.0, 1000.0), 'camera_rate': (0.0, 30.0)}   # Hz




@dataclass
class Command:
    """One queued command: topic it came on, id (its header stamp), arm, payload."""

    topic: str
    command_id: str
    arm: str
    kind: str                       # 'trajectory' | 'contact'
    data: tuple = field(default_factory=tuple)
    stop_epoch: int = 0             # driver/stop calls before it was queued


class SimDriver(Node):
    """The sim cell as a driver node; the simulation runs in a worker thread so the node keeps
    answering (states, camera, stop, parameters) while a motion runs."""

    def __init__(self) -> None:
        super().__init__('sim_driver')
        cell_cfg = load_config('cell.yaml')
        sim_cfg = load_config('sim.yaml')
        self._declare_parameters(cell_cfg, sim_cfg)
        self.sim = self._build_sim(cell_cfg, sim_cfg)
        self._paint = self.sim.thickness()   # the part's own stain: what sim/repaint re-applies
        self._state_file = self.get_parameter('state_file').value
        self._state_lock = threading.Lock()
        self.state_write_time = 0.0     # s, the last state file write
        try:
            for arm in ARMS:
                self.sim.set_joint_prefix(arm, self.get_parameter(f'{arm}.joint_prefix').value)
            if self._state_file:
                self._open_state_file()
        except BaseException:
            self.sim.close()
            raise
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
        # sim only (parameter learning's fresh coupon): re-apply the part's stain
        self.create_service(Trigger, 'sim/repaint', self.on_repaint)
        # its own callback group (and executor thread): a stop is answered at once, also while
        # a camera frame is being rendered and published
        self.create_service(Trigger, 'driver/stop', self.on_stop,
                            callback_group=MutuallyExclusiveCallbackGroup())

        self._queue: queue.Queue[Command | None] = queue.Queue(maxsize=64)
        self._stop = threading.Event()
        self._closing = threading.Event()
        self._active: Command | None = None
        self._stop_epoch = 0                # driver/stop calls so far
        self._stop_time = 0.0               # monotonic s of the last one
        self._zero_ids = itertools.count(1)  # commands with a zero stamp so far
        self._last_problem = {a: '' for a in ARMS}
        self._lock = threading.Lock()       # _active, _stop_epoch, _stop
        self._gt_lock = threading.Lock()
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
    def _declare(self, name: str, default, descriptor: ParameterDescriptor):
        """declare_parameter, a refused start-up value raised as StartupError naming it."""
        override = self._parameter_overrides.get(name)
        value = override.value if override is not None else default
        if (descriptor.type == ParameterType.PARAMETER_DOUBLE and override is not None
                and override.type_ == Parameter.Type.INTEGER):    # state_rate:=10 means 10.0
            value = float(value)
            self._parameter_overrides[name] = Parameter(name, Parameter.Type.DOUBLE, value)
        for r in descriptor.floating_point_range:
            if (isinstance(value, (int, float)) and not isinstance(value, bool)
                    and not r.from_value <= value <= r.to_value):
                raise StartupError(f'parameter {name} = {value!r} outside '
                                   f'[{r.from_value:g}, {r.to_value:g}]')
        try:
            return self.declare_parameter(name, default, descriptor)
        except ParameterException as exc:
            reason = str(exc).removesuffix(f': {name}')
            raise StartupError(f'parameter {name} = {value!r} refused: {reason}') from None

    def _declare_parameters(self, cell_cfg, sim_cfg) -> None:
        d = ParameterDescriptor
        fixed = ' (read-only: set at start)'
        self._declare('part', '', d(description='part name in parts.yaml (default: its '
                                    'demo_part); ignored if part_folder is set' + fixed,
                                    read_only=True))
        self._declare('part_folder', '', d(description='a prepared part folder (mesh.ply + '
                                           'stain.npy)' + fixed, read_only=True))
        self._declare('state_file', '', d(
            description='.npz file keeping the physical state (stain, joints, sim clock) '
                        'across driver restarts; loaded at start if it exists, written after '
                        'every command result and driver/stop; empty: none' + fixed,
            read_only=True))
        self._declare('realtime', sim_cfg.get_bool('physics.realtime'),
                      d(description='pace motions to the wall clock'))
        lo, hi = RATE_LIMITS['state_rate']
        self._declare('state_rate', 50.0, d(
            description=f'joint state / TCP / wrench publishing rate, Hz, in [{lo:g}, {hi:g}]'
                        + fixed, type=ParameterType.PARAMETER_DOUBLE, read_only=True,
            floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi)]))
        lo, hi = RATE_LIMITS['camera_rate']
        self._declare('camera_rate', 0.5, d(
            description=f'frames per wall second published without a request (0: only on '
                        f'camera/capture), in [{lo:g}, {hi:g}]' + fixed,
            type=ParameterType.PARAMETER_DOUBLE, read_only=True,
            floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi)]))
        for arm in ARMS:
            self._declare(f'{arm}.joint_prefix', cell_cfg.get_str(f'robots.{arm}.joint_prefix'),
                          d(description=f'{arm} joint names are <prefix>1..7', read_only=True))
        defaults = process_from_config(load_config('process.yaml'))   # the cell's defaults
        for name, (lo, hi, unit, text) in PROCESS_LIMITS.items():
            self._declare(
                f'process.{name}', float(getattr(defaults, name)),
                d(description=f'{text} [{unit}]', type=ParameterType.PARAMETER_DOUBLE,
                  floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi)]))
        self._declare('process.oscillation', defaults.oscillation,
                      d(description=f'force oscillation pattern: {list(PATTERNS)}'))
        self._declare('process.plane', defaults.plane,
                      d(description=f'oscillation plane of the tool frame: {list(PLANES)}'))
        # what the descriptors cannot say (a choice of strings), checked as at run time
        for name in ('process.oscillation', 'process.plane'):
            value = self.get_parameter(name).value
            reason = check_process_value(name.split('.', 1)[1], value)
            if reason:
                raise StartupError(f'parameter {name} = {value!r} refused: {reason}')

    def _on_set_parameters(self, params) -> SetParametersResult:
        for prm in params:
            if prm.name.startswith('process.'):
                value = prm.value
                if prm.type_ == prm.Type.INTEGER:
                    value = float(value)
                reason = check_process_value(prm.name.split('.', 1)[1], value)
                if reason:
                    return SetParametersResult(successful=False, reason=reason)
        for prm in params:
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

    # ------------------------------------------------------------------ state file
    def _open_state_file(self) -> None:
        """Restore the state file if it exists (StartupError if it cannot be used), else
        start fresh and write it."""
        path = self._state_file
        if os.path.exists(path):
            try:
                got = self.sim.load_state(path)
            except StateFileError as exc:
                raise StartupError(str(exc)) from None
            self.get_logger().info(
                f'state restored from {path}: sim time {got["sim_time"]:.3f} s, '
                f'{got["stained"]} stained triangles, holder q '
                f'{self.sim.joint_positions("holder").round(4).tolist()}, cleaner q '
                f'{self.sim.joint_positions("cleaner").round(4).tolist()}')
            return
        try:
            self.sim.save_state(path)
        except OSError as exc:
            raise StartupError(f'state file {path}: cannot be written: {exc}') from None
        self.get_logger().info(f'no state file {path}: fresh cell state, written there')

    def persist(self) -> None:
        """Write the state file now (if one is set); a failed write is logged, not raised."""
        if not self._state_file:
            return
        with self._state_lock:
            t0 = time.perf_counter()
            try:
                self.sim.save_state(self._state_file)
            except OSError as exc:
                self.get_logger().error(f'state file {self._state_file}: write failed: {exc}')
                return
            self.state_write_time = time.perf_counter() - t0

    # ------------------------------------------------------------------ commands in
    def _command_id(self, stamp) -> str:
        """The header stamp ``<sec>.<nanosec>``; a zero stamp (the default) gets
        ``0.000000000#<n>``, n counting such commands from 1, so results stay apart."""
        cid = cv.stamp_id(stamp)
        if stamp.sec == 0 and stamp.nanosec == 0:
            cid = f'{cid}#{next(self._zero_ids)}'
        return cid

    def on_joint_trajectory(self, arm: str, msg: JointTrajectory) -> None:
        cid = self._command_id(msg.header.stamp)
        topic = f'{arm}/joint_trajectory'
        try:
            names, times, positions, _ = cv.arrays_from_joint_trajectory(msg)
        except ValueError as exc:
            self._publish_result(Command(topic, cid, arm, 'trajectory'),
                                 MotionResult('refused', str(exc)))
            return
        self._enqueue(Command(topic, cid, arm, 'trajectory', (names, times, positions)))

    def on_contact_path(self, msg: Path) -> None:
        cid = self._command_id(msg.header.stamp)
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
        with self._lock:
            cmd.stop_epoch = self._stop_epoch
        try:
            self._queue.put_nowait(cmd)
        except queue.Full:
            self._publish_result(cmd, MotionResult('refused', 'command queue full (64)'))

    def on_stop(self, request, response):
        with self._lock:        # the worker cannot start a command in between
            self._stop_epoch += 1
            active = self._active
            self._stop_time = time.monotonic()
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
        self.persist()
        response.success = True
        what = f'{active.topic} {active.command_id}' if active else 'nothing'
        response.message = f'stopped {what}; {dropped} queued commands dropped'
        return response

    # ------------------------------------------------------------------ worker
    def _work(self) -> None:
        while not self._closing.is_set():
            try:
                cmd = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            if cmd is None:
                return
            try:
                self._run(cmd)
            except Exception as exc:  # noqa: BLE001 - the worker must not die silently
                self.get_logger().error(f'{cmd.topic} {cmd.command_id}: {exc!r}')

    def _run(self, cmd: Command) -> None:
        with self._lock:
            if cmd.stop_epoch != self._stop_epoch or self._closing.is_set():
                started = False
            else:
                started = True
                self._stop.clear()
                self._active = cmd
        if not started:   # a driver/stop (or the shutdown) came after it was queued
            reason = ('driver shutting down' if self._closing.is_set()
                      else 'stopped by driver/stop before it started')
            self._publish_result(cmd, MotionResult('aborted', reason))
            return
        t0 = time.monotonic()
        try:
            if cmd.kind == 'trajectory':
                res = self.sim.move_joints(cmd.arm, *cmd.data, stop=self._stop.is_set)
            else:
                res = self.sim.run_contact_path(*cmd.data, self.process(),
                                                stop=self._stop.is_set)
        except Exception as exc:  # noqa: BLE001 - a bug must not kill the driver: report it
            self.get_logger().error(f'{cmd.topic} {cmd.command_id}: {exc!r}')
            res = MotionResult('aborted', f'internal error: {exc!r}')
        res.values.setdefault('wall_time', round(time.monotonic() - t0, 4))
        if self._closing.is_set() and res.outcome == 'aborted':
            res.reason = res.reason.replace('stopped by driver/stop',
                                            'stopped: driver shutting down')
        with self._lock:
            self._active = None
            if self._stop.is_set() and res.outcome == 'aborted':   # s from the stop request
                res.values['stop_latency'] = round(time.monotonic() - self._stop_time, 4)
        self._last_problem[cmd.arm] = '' if res.ok else res.reason
        with self._gt_lock:
            self._gt_dirty = True
        self._publish_result(cmd, res)
        self.publish_ground_truth()

    def _publish_result(self, cmd: Command, res: MotionResult) -> None:
        """Persist the state (the result is then true of the file too), publish the result."""
        self.persist()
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
            values = {'mode': mode, 'active': mine, 'safety': problem or 'ok',
                      'tracking_error': self.sim.tracking_error(arm),
                      'sim_time': round(self.sim.time, 4), 'queued': self._queue.qsize()}
            if self._state_file:
                values['state_write_time'] = round(self.state_write_time, 5)
            msg.status.append(cv.diagnostic_status(
                f'sim_driver/{arm}', 'warn' if problem else 'ok', problem or 'ok', values))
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
        except Exception as exc:  # noqa: BLE001 - report, keep running
            response.success, response.message = False, f'capture failed: {exc!r}'
        return response

    def on_repaint(self, request, response):
        """Sim only: re-apply the part's stain (its parts.yaml / prepared stain, as at start);
        refused while a command runs or waits. The stain texture, the ground truth and the
        state file follow."""
        with self._lock:
            busy = self._active is not None or not self._queue.empty()
        if busy:
            response.success = False
            response.message = 'busy: a command is running or queued; repaint after it'
            return response
        with self.sim.lock:
            self.sim.stain.thickness[:] = self._paint
            self.sim.stain.damaged[:] = False
            self.sim.stain.version += 1
        with self._gt_lock:
            self._gt_dirty = True
        self.persist()
        self.publish_ground_truth()
        response.success = True
        response.message = (f'repainted: {int((self._paint > 0).sum())} triangles, '
                            f'{float(self._paint.max(initial=0.0)):.2e} m thickest')
        return response

    def publish_ground_truth(self) -> None:
        """Evaluation only: stain thickness per triangle and the true part pose."""
        with self._gt_lock:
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

    def shutdown(self) -> None:
        """Stop the running motion and the worker (its results still published), write the
        state, destroy the node. Call while the context is still valid."""
        self._closing.set()
        with self._lock:
            self._stop_epoch += 1
            self._stop.set()
        try:
            self._queue.put_nowait(None)
        except queue.Full:
            pass
        self._worker.join(timeout=10.0)
        self.persist()
        self.sim.close()
        self.destroy_node()


def _replace(settings, **changes):
    from dataclasses import replace  # noqa: PLC0415

    return replace(settings, **changes)


def main(args: list[str] | None = None) -> None:
    """Run the node until SIGINT or SIGTERM (exit 0); bad start-up input: one line on
    stderr, exit 2 (nodes/node_main.py)."""
    run_node('sim_driver', SimDriver, threads=2, startup_errors=(StateFileError,), args=args)


if __name__ == '__main__':
    main()
