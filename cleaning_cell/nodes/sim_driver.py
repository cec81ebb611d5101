"""sim_driver: the PyBullet cell behind the driver contract of ARCHITECTURE §3 (both arms, the
camera, contact paths with process parameters) plus evaluation-only ground truth."""
from __future__ import annotations

import os
import threading
import time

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
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from cleaning_cell import conversions as cv
from cleaning_cell.config import load_config
from cleaning_cell.configured import build_part, demo_part_name, sim_cell
from cleaning_cell.core.geometry.parts import load_prepared
from cleaning_cell.core.paths.oscillation import PROCESS_LIMITS, ProcessParameters
from cleaning_cell.nodes.driver_commands import Command, DriverCommands
from cleaning_cell.nodes.node_main import StartupError, run_node
from cleaning_cell.qos import CAMERA, COMMAND, LATCHED, SENSOR
from cleaning_cell.sim.cell import SimCell, StateFileError
from cleaning_cell.sim.motion import MotionResult
from cleaning_cell.sim.world import ARMS

GROUND_TRUTH = 'ground_truth'   # namespace of the evaluation-only topics
RATE_LIMITS = {'state_rate': (1.0, 1000.0), 'camera_rate': (0.0, 30.0)}   # Hz




class SimDriver(DriverCommands, Node):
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
        # the executor has one thread (motions run in the worker thread): a stop that comes
        # while a camera frame is rendered and published (about 0.1 s) waits for it; its own
        # callback group lets a multi-threaded executor answer it at once
        self.create_service(Trigger, 'driver/stop', self.on_stop,
                            callback_group=MutuallyExclusiveCallbackGroup())

        self._gt_lock = threading.Lock()
        self._gt_dirty = True
        # the state is published by the worker thread (between commands, and from the
        # simulation loop of a motion), not by a timer: a 50 Hz timer woke the executor and
        # took the GIL from the stepping thread 50 times a second, which made the sim's
        # motions 1.5-2x slower than the same motions in one process
        self._state_period = 1.0 / float(self.get_parameter('state_rate').value)
        self._next_state = 0.0              # monotonic s when the state is due again
        self.create_timer(0.5, self.publish_status)
        cam_rate = self.get_parameter('camera_rate').value
        if cam_rate > 0:
            self.create_timer(1.0 / cam_rate, self.publish_frame)
        self._init_commands('sim_driver', ARMS)
        self.publish_ground_truth()
        gt_period = float(self.get_parameter('ground_truth_period').value)
        if gt_period > 0:
            self.create_timer(gt_period, lambda: self.publish_ground_truth(force=True))
        # evaluation only: publish ground_truth/* now, stamped now (the cell_manager asks
        # before it evaluates an observation, so its copy is not an old latched one)
        self.create_service(Trigger, 'ground_truth/publish', self.on_publish_ground_truth)
        self.get_logger().info(
            f'sim cell ready: part with {len(self.sim.stain.thickness)} triangles, '
            f'{int((self.sim.stain.thickness > 0).sum())} stained')

    # ------------------------------------------------------------------ parameters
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
        self._declare('state_rate', 20.0, d(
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
        self._declare('ground_truth_period', 0.0, d(
            description='evaluation only: s between re-publications of ground_truth/* even '
                        'when nothing changed (0: on a change and on ground_truth/publish; '
                        'the stain cloud is 12 bytes a triangle)' + fixed,
            type=ParameterType.PARAMETER_DOUBLE,
            read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=60.0)]))
        self._declare_process_parameters()

    def _on_set_parameters(self, params) -> SetParametersResult:
        reason = self._process_refusal(params)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        for prm in params:
            if prm.name == 'realtime':
                self.sim.settings = _replace(self.sim.settings, realtime=bool(prm.value))
                self.sim.runner.s = self.sim.settings
        return SetParametersResult(successful=True)

    def process(self) -> ProcessParameters:
        """The process parameters now (applied at the start of a contact path)."""
        values = {}
        for name in PROCESS_LIMITS:
            values[name] = float(self.get_parameter(f'process.{name}').value)
        values['oscillation'] = self.get_parameter('process.oscillation').value
        values['plane'] = self.get_parameter('process.plane').value
        return ProcessParameters(**values)

    def _build_sim(self, cell_cfg, sim_cfg) -> SimCell:
        folder = self.get_parameter('part_folder').value
        if folder:
            mesh, passes = load_prepared(folder)
        else:
            name = self.get_parameter('part').value or demo_part_name()
            prepared = build_part(name)
            mesh, passes = prepared.mesh, prepared.stain
        sim = sim_cell(mesh.vertices, mesh.faces, passes, cell_cfg, sim_cfg,
                       load_config('trajectory.yaml'), passes=True)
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

    # ------------------------------------------------------------------ driver contract
    # (nodes/driver_commands.py: queue, worker, stop and results; these are its hooks)
    def _execute(self, cmd: Command) -> MotionResult:
        if cmd.kind == 'trajectory':
            return self.sim.move_joints(cmd.arm, *cmd.data, stop=self._motion_step)
        return self.sim.run_contact_path(*cmd.data, self.process(), stop=self._motion_step)

    def _before_result(self) -> None:
        self.persist()           # the state file is then true of the result too

    def _after_result(self, cmd: Command, res: MotionResult) -> None:
        with self._gt_lock:
            self._gt_dirty = True
        self.publish_state()             # at once: the first state after a result is fresh
        self.publish_ground_truth()

    def _idle_wait(self) -> float:
        return min(0.1, max(0.0, self._next_state - time.monotonic()))

    def _on_idle(self) -> None:
        """The state, when it is due (``state_rate``, wall clock): between commands, and at
        every simulation step of a motion (``_motion_step``)."""
        if time.monotonic() >= self._next_state:
            self.publish_state()

    def _motion_step(self) -> bool:
        """Called by the sim at every simulation step of a motion (worker thread): publish
        the state when it is due; True = stop now."""
        self._on_idle()
        return self._stop.is_set()

    # ------------------------------------------------------------------ state out
    def publish_state(self) -> None:
        """Joint states, TCP poses and the wrench, one stamp (the worker thread calls it at
        ``state_rate``)."""
        self._next_state = time.monotonic() + self._state_period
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

    def on_publish_ground_truth(self, request, response):
        """``ground_truth/publish`` (evaluation only): the ground truth again, stamped now."""
        self.publish_ground_truth(force=True)
        response.success, response.message = True, 'ground truth published'
        return response

    def publish_ground_truth(self, force: bool = False) -> None:
        """Evaluation only: stain thickness per triangle and the true part pose, stamped now
        (when they changed, or ``force``: the periodic re-publication)."""
        with self._gt_lock:
            if not (self._gt_dirty or force):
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
        self._stop_worker()
        self.persist()
        self.sim.close()
        self.destroy_node()


def _replace(settings, **changes):
    from dataclasses import replace  # noqa: PLC0415

    return replace(settings, **changes)


def main(args: list[str] | None = None) -> None:
    """Run the node until SIGINT or SIGTERM (exit 0); bad start-up input: one line on
    stderr, exit 2 (nodes/node_main.py)."""
    run_node('sim_driver', SimDriver, threads=1, startup_errors=(StateFileError,), args=args)


if __name__ == '__main__':
    main()
