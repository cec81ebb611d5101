"""kuka_bridge: the cell's driver contract (README "Interface contract", test/contract) on top of
the ROS 2 interface of two real LBR iiwa arms, one robot namespace per arm.

Robot side (per arm, names relative to ``<arm>.robot_namespace``; stack ``lbr_fri_ros2_stack``,
or ``kuka_drivers`` by configuration, cleaning_cell/bridge/contact.py STACKS):

- publishes ``joint_trajectory_controller/joint_trajectory`` (trajectory_msgs/JointTrajectory,
  reliable: ros2_controllers subscribes with SystemDefaultsQoS), joints ``<robot prefix>1..7``;
- subscribes ``joint_states`` (joint_state_broadcaster) and the wrench:
  ``force_torque_broadcaster/wrench`` (geometry_msgs/WrenchStamped, lbr_fri_ros2_stack) or
  ``external_torque_broadcaster/joint_states`` (external torques, kuka_drivers: wrench by
  J^+T tau); best effort, which matches a reliable or a best-effort publisher;
- kuka_drivers: drives the lifecycle ``robot_manager`` to active (configure, activate) through
  lifecycle_msgs services.

Cell side: exactly sim_driver's contract (less the camera, the ground truth and sim/repaint,
which are not the robot's): ``<arm>/joint_states``, ``<arm>/tcp_pose``, ``cleaner/tcp_wrench``,
``driver/result``, ``driver/status``, ``<arm>/joint_trajectory``, ``cleaner/contact_path``,
``driver/stop``, ``process.*`` with the same limits, refusals and reasons (the validators are
sim/motion.py's, shared).

Free-space moves are validated and forwarded to the controller as one trajectory; contact
paths are validated (part, force limit, path IK, velocities) and streamed at the controller
rate, one point per period (bridge/contact.py ContactStream). ``driver/stop`` sends a hold at
the measured position from the service thread at once. No joint states for ``state_timeout``
s aborts the arm's motion and refuses commands until the stream is back.
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, WrenchStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import (
    FloatingPointRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from cleaning_cell import conversions as cv
from cleaning_cell.bridge.contact import (
    STACKS,
    AdmittanceSettings,
    ContactStream,
    linear_reference,
    pressing_force,
    wrench_from_external_torques,
)
from cleaning_cell.config import load_config
from cleaning_cell.configured import load_robot
from cleaning_cell.core.geometry.transforms import invert, make_transform
from cleaning_cell.core.kinematics.robots import RobotModel
from cleaning_cell.core.paths.oscillation import (
    PROCESS_LIMITS,
    ProcessParameters,
)
from cleaning_cell.nodes.driver_commands import Command, DriverCommands
from cleaning_cell.nodes.node_main import StartupError, run_node
from cleaning_cell.qos import COMMAND, SENSOR
from cleaning_cell.sim.motion import (
    MotionResult,
    MotionSettings,
    RefusedError,
    SurfaceQuery,
    canonical_trajectory,
    plan_contact,
    retime_for_limits,
    solve_tcp_ik,
)

ARMS = ('holder', 'cleaner')
NAME = 'kuka_bridge'
#: to the robot: reliable like the controller's subscription (SystemDefaultsQoS)
ROBOT_COMMAND = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: from the robot: best effort, compatible with a reliable or best-effort broadcaster
ROBOT_STATE = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
SETTLE_TOLERANCE = 0.01   # rad, a forwarded trajectory is done when every joint is this close
SETTLE_TIMEOUT = 2.0      # s after its end time


class _ArmShim:
    """What sim/motion.py plan_contact reads of the sim's world: the cleaner's joint names."""

    def __init__(self, names: list[str]):
        self.arms = {'cleaner': type('A', (), {'joint_names': names})()}


class ArmLink:
    """One robot: its namespace, names both sides, model and latest state (thread-safe)."""

    def __init__(self, arm: str, namespace: str, robot_prefix: str, cell_prefix: str,
                 robot: RobotModel):
        self.arm = arm
        self.ns = namespace.strip('/')
        self.robot_names = [f'{robot_prefix}{i}' for i in range(1, 8)]
        self.names = [f'{cell_prefix}{i}' for i in range(1, 8)]
        self.robot = robot
        self.lock = threading.Lock()
        self.q: np.ndarray | None = None
        self.qd = np.zeros(7)
        self.stamp = None
        self.last = 0.0                  # monotonic s of the last joint state
        self.lost = ''                   # why the stream counts as lost ('' = fine)
        self.lost_since = 0.0
        self.force = 0.0                 # N pressing force (cleaner)
        self.force_seq = 0               # wrench messages so far
        self.force_time = 0.0            # monotonic s of the last one
        self.wrench = np.zeros(6)        # ee frame, sign applied
        self.last_cmd: np.ndarray | None = None
        self.sent: tuple[float, np.ndarray, np.ndarray] | None = None   # forwarded trajectory
        self.lifecycle = 'n/a'           # robot_manager state label (kuka_drivers)
        self.pub_traj = None

    def topic(self, rel: str) -> str:
        return f'/{self.ns}/{rel}' if self.ns else f'/{rel}'

    def positions(self) -> np.ndarray | None:
        with self.lock:
            return None if self.q is None else self.q.copy()


class KukaBridge(DriverCommands, Node):
    """The driver contract over two LBR iiwa arms' ROS 2 stacks (module docstring)."""

    def __init__(self) -> None:
        super().__init__(NAME)
        self.cell_cfg = load_config('cell.yaml')
        self._declare_parameters()
        stack = self.get_parameter('stack').value
        self.stack = STACKS[stack]
        self.rate = float(self.get_parameter('control_rate').value)
        self.dt = 1.0 / self.rate
        self.timeout = float(self.get_parameter('state_timeout').value)
        self.links: dict[str, ArmLink] = {}
        for arm in ARMS:
            ns = self.get_parameter(f'{arm}.robot_namespace').value
            prefix = (self.get_parameter(f'{arm}.robot_joint_prefix').value
                      or str(self.stack['joint_prefix']).format(ns=ns.strip('/')))
            self.links[arm] = ArmLink(arm, ns, prefix,
                                      self.get_parameter(f'{arm}.joint_prefix').value,
                                      load_robot(arm, self.cell_cfg))
        self.T_flange_part = make_transform(self.cell_cfg.get_vector('grasp.xyz', 3),
                                            self.cell_cfg.get_vector('grasp.rpy', 3))
        self._load_part()
        self.settings = self._motion_settings()
        self.path_ik = self._path_ik()
        self.add_on_set_parameters_callback(self._on_set_parameters)

        state_group = ReentrantCallbackGroup()
        self.pub_js = {a: self.create_publisher(JointState, f'{a}/joint_states', SENSOR)
                       for a in ARMS}
        self.pub_tcp = {a: self.create_publisher(PoseStamped, f'{a}/tcp_pose', SENSOR)
                        for a in ARMS}
        self.pub_wrench = self.create_publisher(WrenchStamped, 'cleaner/tcp_wrench', SENSOR)
        self.pub_result = self.create_publisher(DiagnosticStatus, 'driver/result', COMMAND)
        self.pub_status = self.create_publisher(DiagnosticArray, 'driver/status', SENSOR)
        for arm, link in self.links.items():
            link.pub_traj = self.create_publisher(
                JointTrajectory, link.topic(str(self.stack['trajectory_topic'])), ROBOT_COMMAND)
            self.create_subscription(JointState, link.topic(str(self.stack['state_topic'])),
                                     lambda m, a=arm: self.on_robot_state(a, m), ROBOT_STATE,
                                     callback_group=state_group)
            self.create_subscription(JointTrajectory, f'{arm}/joint_trajectory',
                                     lambda m, a=arm: self.on_joint_trajectory(a, m), COMMAND)
        cl = self.links['cleaner']
        if self.stack['wrench'] == 'force_torque':
            self.create_subscription(WrenchStamped, cl.topic(str(self.stack['wrench_topic'])),
                                     self.on_robot_wrench, ROBOT_STATE,
                                     callback_group=state_group)
        else:
            self.create_subscription(JointState, cl.topic(str(self.stack['wrench_topic'])),
                                     self.on_external_torques, ROBOT_STATE,
                                     callback_group=state_group)
        self.create_subscription(Path, 'cleaner/contact_path', self.on_contact_path, COMMAND)
        self.create_service(Trigger, 'driver/stop', self.on_stop,
                            callback_group=MutuallyExclusiveCallbackGroup())

        self.create_timer(self.dt, self.watch_states, callback_group=state_group)
        self.create_timer(0.5, self.publish_status)
        self._init_commands(NAME, ARMS)
        self._lifecycle_thread = None
        if self.stack['lifecycle'] and self.get_parameter('lifecycle.manage').value:
            self._lifecycle_thread = threading.Thread(target=self._drive_lifecycle,
                                                      name='kuka_bridge_lifecycle', daemon=True)
            self._lifecycle_thread.start()
        self.get_logger().info(
            f'bridge to {stack}: ' + ', '.join(
                f'{a} -> /{lk.ns} ({lk.robot_names[0]}..{lk.robot_names[-1]})'
                for a, lk in self.links.items()) + f', {self.rate:g} Hz')

    # ------------------------------------------------------------------ parameters
    def _double(self, name: str, default: float, lo: float, hi: float, text: str,
                read_only: bool = False) -> None:
        self._declare(name, float(default), ParameterDescriptor(
            description=text + (' (read-only: set at start)' if read_only else ''),
            type=ParameterType.PARAMETER_DOUBLE, read_only=read_only,
            floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi)]))

    def _declare_parameters(self) -> None:
        d = ParameterDescriptor
        fixed = ' (read-only: set at start)'
        stack = self._parameter_overrides.get('stack')
        stack_name = stack.value if stack is not None else 'lbr_fri_ros2_stack'
        if stack_name not in STACKS:
            raise StartupError(f"parameter stack = {stack_name!r} refused: not one of "
                               f'{sorted(STACKS)}')
        self._declare('stack', 'lbr_fri_ros2_stack',
                      d(description=f'the robots\' ROS 2 stack: {sorted(STACKS)}' + fixed,
                        read_only=True))
        prof = STACKS[stack_name]
        self._declare('part', '', d(description='part name in parts.yaml (default: its '
                                    'demo_part); ignored if part_folder is set' + fixed,
                                    read_only=True))
        self._declare('part_folder', '', d(description='a prepared part folder' + fixed,
                                           read_only=True))
        for arm in ARMS:
            self._declare(f'{arm}.robot_namespace', f'lbr_{arm}', d(
                description=f'namespace of the {arm} robot\'s stack (its robot_name / '
                            f'namespace launch argument)' + fixed, read_only=True))
            self._declare(f'{arm}.robot_joint_prefix', '', d(
                description='the robot\'s joint names are <prefix>1..7 (empty: the stack\'s '
                            f'default, {prof["joint_prefix"]!r})' + fixed, read_only=True))
            self._declare(f'{arm}.joint_prefix',
                          self.cell_cfg.get_str(f'robots.{arm}.joint_prefix'),
                          d(description=f'{arm} joint names of the cell contract: '
                                        f'<prefix>1..7' + fixed, read_only=True))
        self._double('control_rate', float(prof['update_rate']), 1.0, 1000.0,
                     'Hz of the streamed contact setpoints (the controller_manager '
                     'update_rate)', read_only=True)
        self._double('state_timeout', 0.2, 0.01, 10.0,
                     's without joint states after which an arm\'s stream counts as lost')
        self._double('wrench.sign', -1.0, -1.0, 1.0,
                     'pressing force = sign * measured ee force z (-1: the wrench is the '
                     'external force on the robot)')
        self._double('wrench.deadband', float(prof['wrench_deadband']), 0.0, 20.0,
                     'N the estimator subtracts from |f| (lbr_fri_ros2_stack force_z_th); '
                     'added back to a non-zero reading')
        self._double('admittance.stiffness', 2500.0, 100.0, 1e6,
                     'N/m expected contact stiffness (tool pad + part + arm)')
        self._double('admittance.bandwidth', 15.0, 0.1, 200.0,
                     'rad/s force loop bandwidth at the expected stiffness')
        self._double('admittance.max_offset', 0.01, 0.0, 0.05,
                     'm largest normal offset and overlay amplitude')
        self._double('part_force_limit', 40.0, 0.0, 500.0,
                     'N, the part\'s damage limit: a larger force is refused or aborts')
        self._declare('lifecycle.manage', True, d(
            description='kuka_drivers: configure and activate each robot_manager' + fixed,
            read_only=True))
        self._declare_process_parameters()

    def _on_set_parameters(self, params) -> SetParametersResult:
        reason = self._process_refusal(params)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        for prm in params:
            if prm.name == 'part_force_limit':
                from dataclasses import replace  # noqa: PLC0415

                self.settings = replace(self.settings, damage_force_limit=float(prm.value))
        return SetParametersResult(successful=True)

    def process(self) -> ProcessParameters:
        """The process parameters now (applied at the start of a contact path)."""
        values = {n: float(self.get_parameter(f'process.{n}').value) for n in PROCESS_LIMITS}
        values['oscillation'] = self.get_parameter('process.oscillation').value
        values['plane'] = self.get_parameter('process.plane').value
        return ProcessParameters(**values)

    def _load_part(self) -> None:
        from cleaning_cell.configured import build_part, demo_part_name  # noqa: PLC0415
        from cleaning_cell.core.geometry.parts import load_prepared  # noqa: PLC0415

        folder = self.get_parameter('part_folder').value
        if folder:
            mesh, _ = load_prepared(folder)
        else:
            mesh = build_part(self.get_parameter('part').value or demo_part_name()).mesh
        self.surface = SurfaceQuery(mesh.vertices, mesh.faces, self.part_pose)

    def _motion_settings(self) -> MotionSettings:
        """The contract's motion limits (the numbers sim_driver reads from sim.yaml; the
        approach distance and speed are trajectory.yaml motion.clearance and
        motion.approach_speed, one source for planner and driver)."""
        traj = load_config('trajectory.yaml')
        clearance = traj.get_float('motion.clearance', lo=1e-3, hi=0.5)
        approach_speed = traj.get_float('motion.approach_speed', lo=1e-3, hi=1.0)
        return MotionSettings(
            dt=self.dt, drive='kinematic', motor_gain=1.0, realtime=True, collision_every=1,
            velocity_tolerance=1.02, start_tolerance=0.02, ik_position_tol=5e-4,
            ik_orientation_tol=math.radians(0.5), ik_max_iterations=200, ik_damping=1e-4,
            face_band=0.006, damage_force_limit=float(self.get_parameter(
                'part_force_limit').value),
            surface_tolerance=0.005, max_tilt=math.radians(25.0), max_contact_speed=0.5,
            approach_distance=clearance, approach_speed=approach_speed, free_speed_scale=0.5,
            contact_start_tolerance=0.002)

    def _path_ik(self):
        from cleaning_cell.configured import settings_from_config  # noqa: PLC0415
        from cleaning_cell.core.paths.joint_path import PathIk  # noqa: PLC0415

        track = settings_from_config(load_config('trajectory.yaml'), self.cell_cfg).track
        return PathIk(self.links['cleaner'].robot, track)

    # ------------------------------------------------------------------ geometry
    def part_pose(self) -> np.ndarray:
        """(4, 4) T_world_part: the holder's measured flange times the grasp."""
        h = self.links['holder']
        q = h.positions()
        if q is None:
            raise RefusedError(f'no joint states yet on {h.topic("joint_states")}')
        return h.robot.T_world_base @ h.robot.fk_flange(q) @ self.T_flange_part

    def tcp_world(self, arm: str, q: np.ndarray) -> np.ndarray:
        r = self.links[arm].robot
        return r.T_world_base @ (r.fk(q) if arm == 'cleaner' else r.fk_flange(q))

    # ------------------------------------------------------------------ robot side in
    def on_robot_state(self, arm: str, msg: JointState) -> None:
        link = self.links[arm]
        try:
            idx = [list(msg.name).index(n) for n in link.robot_names]
        except ValueError:
            self.get_logger().warn(
                f'{link.topic("joint_states")}: joints {list(msg.name)}, expected '
                f'{link.robot_names} (set {arm}.robot_joint_prefix)',
                throttle_duration_sec=5.0)
            return
        q = np.array([msg.position[i] for i in idx], float)
        qd = (np.array([msg.velocity[i] for i in idx], float)
              if len(msg.velocity) == len(msg.name) else np.zeros(7))
        with link.lock:
            link.q, link.qd, link.stamp = q, qd, msg.header.stamp
            link.last = time.monotonic()
        stamp = self.get_clock().now().to_msg()
        self.pub_js[arm].publish(cv.joint_state(link.names, q, qd, stamp=stamp))
        self.pub_tcp[arm].publish(cv.pose_stamped_from_matrix(self.tcp_world(arm, q), 'world',
                                                              stamp))

    def _publish_force(self, w: np.ndarray) -> None:
        link = self.links['cleaner']
        sign = float(self.get_parameter('wrench.sign').value)
        force = pressing_force(float(w[2]), sign, float(self.get_parameter(
            'wrench.deadband').value))
        link.wrench = sign * np.asarray(w, float)
        link.force = force
        link.force_time = time.monotonic()
        link.force_seq += 1
        self.pub_wrench.publish(cv.wrench_stamped(
            (link.wrench[0], link.wrench[1], force), link.wrench[3:], 'tool',
            self.get_clock().now().to_msg()))

    def on_robot_wrench(self, msg: WrenchStamped) -> None:
        f, m = msg.wrench.force, msg.wrench.torque
        self._publish_force(np.array([f.x, f.y, f.z, m.x, m.y, m.z]))

    def on_external_torques(self, msg: JointState) -> None:
        link = self.links['cleaner']
        q = link.positions()
        try:
            idx = [list(msg.name).index(n) for n in link.robot_names]
        except ValueError:
            return
        if q is None or len(msg.effort) != len(msg.name):
            return
        tau = np.array([msg.effort[i] for i in idx], float)
        r = link.robot
        w = wrench_from_external_torques(r.jacobian(q), tau, r.fk(q)[:3, :3])
        self._publish_force(w)

    def watch_states(self) -> None:
        """At the control rate: an arm whose joint states are older than state_timeout is
        lost (its motion aborts, commands are refused) until they come back."""
        now = time.monotonic()
        self.timeout = float(self.get_parameter('state_timeout').value)
        for arm, link in self.links.items():
            with link.lock:
                have, age = link.q is not None, now - link.last
            if have and age > self.timeout and not link.lost:
                link.lost = (f'robot state stream lost: no joint states on '
                             f'{link.topic("joint_states")} for {age:.2f} s (timeout '
                             f'{self.timeout:g} s)')
                link.lost_since = now
                self.get_logger().error(f'{arm}: {link.lost}')
            elif have and age <= self.timeout and link.lost:
                self.get_logger().info(f'{arm}: joint states on {link.topic("joint_states")} '
                                       f'back after {now - link.lost_since:.2f} s')
                link.lost = ''

    def unavailable(self, arm: str) -> str:
        """Why the arm cannot take a command now ('' if it can)."""
        link = self.links[arm]
        if link.positions() is None:
            return f'no joint states yet on {link.topic("joint_states")}'
        if link.lost:
            return link.lost
        if self._lifecycle_thread is not None and link.lifecycle != 'active':
            return (f'robot_manager of /{link.ns} is {link.lifecycle}, not active')
        return ''

    # ------------------------------------------------------------------ lifecycle
    def _drive_lifecycle(self) -> None:
        """kuka_drivers: bring each arm's robot_manager to active (configure, activate)."""
        from lifecycle_msgs.msg import Transition  # noqa: PLC0415
        from lifecycle_msgs.srv import ChangeState, GetState  # noqa: PLC0415

        group = MutuallyExclusiveCallbackGroup()
        clients = {a: (self.create_client(GetState, lk.topic('robot_manager/get_state'),
                                          callback_group=group),
                       self.create_client(ChangeState, lk.topic('robot_manager/change_state'),
                                          callback_group=group))
                   for a, lk in self.links.items()}

        def call(client, request, timeout=10.0):
            fut = client.call_async(request)
            t_end = time.monotonic() + timeout
            while not fut.done() and time.monotonic() < t_end and not self._closing.is_set():
                time.sleep(0.01)
            return fut.result() if fut.done() else None
        pending = set(ARMS)
        while pending and not self._closing.is_set():
            for arm in sorted(pending):
                link = self.links[arm]
                get, change = clients[arm]
                if not (get.service_is_ready() and change.service_is_ready()):
                    link.lifecycle = 'not found'
                    continue
                res = call(get, GetState.Request())
                if res is None:
                    continue
                label = res.current_state.label
                link.lifecycle = label
                if label == 'active':
                    pending.discard(arm)
                    self.get_logger().info(f'{arm}: robot_manager of /{link.ns} active')
                    continue
                step = {'unconfigured': Transition.TRANSITION_CONFIGURE,
                        'inactive': Transition.TRANSITION_ACTIVATE}.get(label)
                if step is None:
                    continue
                req = ChangeState.Request()
                req.transition.id = step
                ok = call(change, req)
                if ok is not None and not ok.success:
                    self.get_logger().warn(f'{arm}: robot_manager of /{link.ns}: transition '
                                           f'{step} from {label} failed',
                                           throttle_duration_sec=5.0)
            time.sleep(0.2)

    # ------------------------------------------------------------------ driver contract
    # (nodes/driver_commands.py: queue, worker, stop and results; these are its hooks)
    def _refusal(self, cmd: Command) -> str:
        return self.unavailable(cmd.arm) or (self.unavailable('holder')
                                             if cmd.kind == 'contact' else '')

    def _halt(self, arm: str) -> bool:
        self.hold(arm)
        return True

    def _on_internal_error(self, cmd: Command) -> None:
        self.hold(cmd.arm)

    def _execute(self, cmd: Command) -> MotionResult:
        why = self.unavailable(cmd.arm)
        if why:
            return MotionResult('refused', why)
        if cmd.kind == 'trajectory':
            return self._run_trajectory(cmd.arm, *cmd.data)
        return self._run_contact(*cmd.data)

    # ------------------------------------------------------------------ robot side out
    def send_point(self, arm: str, q: np.ndarray, after: float) -> None:
        """One-point trajectory to the arm's controller: reach q (7,) rad ``after`` s from now
        (header stamp 0: start on receipt)."""
        link = self.links[arm]
        sec = int(after)
        pt = JointTrajectoryPoint(positions=[float(x) for x in q],
                                  time_from_start=Duration(sec=sec,
                                                           nanosec=int((after - sec) * 1e9)))
        link.pub_traj.publish(JointTrajectory(joint_names=link.robot_names, points=[pt]))
        with link.lock:
            link.last_cmd = np.asarray(q, float)
            link.sent = None

    def reference(self, arm: str) -> np.ndarray | None:
        """(7,) where the arm's controller is being told to be now: the last streamed point,
        or the forwarded trajectory sampled at the time since it was sent (the controller's
        desired state, as far as the bridge knows it)."""
        link = self.links[arm]
        with link.lock:
            if link.sent is None:
                return None if link.last_cmd is None else link.last_cmd.copy()
            t_sent, t, Q = link.sent
        tau = time.monotonic() - t_sent
        return np.array([np.interp(tau, t, Q[:, j]) for j in range(7)])

    def hold(self, arm: str) -> None:
        """Hold the arm where it is commanded to be now (one control period to get there): no
        jerk back to a measured position that lags, and no stale state needed when the state
        stream is lost; the measured position if nothing was commanded yet."""
        q = self.reference(arm)
        if q is None:
            q = self.links[arm].positions()
        if q is not None:
            self.send_point(arm, q, self.dt)

    def halt(self, arm: str, why: str) -> None:
        """Stop the arm for the reason ``why`` (driver/stop or a lost state stream)."""
        self.hold(arm)

    def send_trajectory(self, arm: str, t: np.ndarray, Q: np.ndarray) -> None:
        """The whole validated trajectory (t (K,) from 0 with Q[0] = now) to the controller."""
        link = self.links[arm]
        msg = cv.joint_trajectory_from_arrays(link.robot_names, t[1:], Q[1:])
        link.pub_traj.publish(msg)
        with link.lock:
            link.last_cmd = Q[-1]
            link.sent = (time.monotonic(), np.asarray(t, float), np.asarray(Q, float))

    def _interrupted(self, arm: str, also: tuple[str, ...] = ()) -> str:
        """Why the running motion must stop now ('' if it may go on)."""
        if self._stop.is_set():
            return 'stopped by driver/stop'
        for a in (arm, *also):
            if self.links[a].lost:
                return self.links[a].lost
        return ''

    def _run_trajectory(self, arm: str, names, times, positions) -> MotionResult:
        link = self.links[arm]
        r = link.robot
        q_now = link.positions()
        try:
            t, Q = canonical_trajectory(names, times, positions, link.names, q_now, r.lower,
                                        r.upper, r.velocity_limits, self.settings)
        except RefusedError as exc:
            return MotionResult('refused', str(exc))
        t0 = time.monotonic()
        self.send_trajectory(arm, t, Q)
        end = t0 + float(t[-1])
        while True:
            why = self._interrupted(arm)
            if why:
                self.halt(arm, why)
                return MotionResult('aborted', why, time.monotonic() - t0)
            now = time.monotonic()
            q = link.positions()
            err = float(np.abs(q - Q[-1]).max())
            if now >= end and err <= SETTLE_TOLERANCE:
                return MotionResult('succeeded', '', float(t[-1]),
                                    values={'tracking_error': round(err, 5),
                                            'settle_time': round(now - end, 4)})
            if now > end + SETTLE_TIMEOUT:
                self.hold(arm)
                return MotionResult('aborted', f'the arm did not reach the trajectory\'s end '
                                    f'within {SETTLE_TIMEOUT:g} s: {err:.4f} rad away',
                                    now - t0)
            time.sleep(self.dt / 2)

    def _stream(self, arm: str, reference, duration: float, also: tuple[str, ...] = (),
                on_step=None) -> tuple[str, float]:
        """Send reference(t) (7,) every control period for ``duration`` s (reaching its end
        one period later). Returns (reason or '', elapsed s)."""
        dt = self.dt
        t0 = time.monotonic()
        k = 0
        while True:
            k += 1
            t = min(k * dt, duration)
            why = self._interrupted(arm, also)
            if why:
                self.halt(arm, why)
                return why, time.monotonic() - t0
            q = reference(t)
            if on_step is not None:
                problem = on_step(t, q)
                if problem:
                    self.hold(arm)
                    return problem, time.monotonic() - t0
            self.send_point(arm, q, dt)
            if t >= duration:
                return '', time.monotonic() - t0
            pause = t0 + k * dt - time.monotonic()
            if pause > 0:
                time.sleep(pause)

    def _run_contact(self, times, poses) -> MotionResult:
        link = self.links['cleaner']
        r = link.robot
        proc = self.process()
        s = self.settings
        q_now = link.positions()
        try:
            plan = plan_contact(r, _ArmShim(link.names), self.surface, times, poses, proc,
                                q_now, r.velocity_limits, s, self.path_ik)
        except RefusedError as exc:
            return MotionResult('refused', str(exc))
        t_start = time.monotonic()
        peak = 0.0
        forces: list[float] = []

        def result(outcome: str, reason: str = '', **values) -> MotionResult:
            return MotionResult(outcome, reason, time.monotonic() - t_start, peak, values)
        retract = make_transform((0.0, 0.0, -s.approach_distance))
        pre = plan.poses[0] @ retract
        tcp_now = self.tcp_world('cleaner', q_now)
        also = ('holder',)
        q_start = q_now
        if np.linalg.norm(tcp_now[:3, 3] - plan.poses[0][:3, 3]) > s.contact_start_tolerance:
            at_pre = (np.linalg.norm(tcp_now[:3, 3] - pre[:3, 3]) <= s.contact_start_tolerance
                      and tcp_now[:3, 2] @ pre[:3, 2] >= math.cos(s.ik_orientation_tol * 4))
            q_pre = q_now
            if not at_pre:
                T_base = invert(r.T_world_base) @ pre
                q_pre, ok = solve_tcp_ik(r, r.T_world_base @ T_base, plan.q[0],
                                         s.ik_position_tol, s.ik_orientation_tol,
                                         s.ik_max_iterations, s.ik_damping, axis_only=True)
                if not ok:
                    return result('refused', 'no IK solution for the approach pose above '
                                  'pose 0')
                d1 = retime_for_limits(q_now, q_pre, r.velocity_limits, s.free_speed_scale)
                why, _ = self._stream('cleaner', lambda t: linear_reference(q_now, q_pre, d1, t),
                                      d1, also)
                if why:
                    return result('aborted', f'approach: {why}')
            q_start = q_pre
        d2 = max(s.approach_distance / s.approach_speed, 0.1)
        why, _ = self._stream('cleaner', lambda t: linear_reference(q_start, plan.q[0], d2, t),
                              d2, also)
        if why:
            return result('aborted', f'approach: {why}')

        stream = ContactStream(plan.times, plan.q, plan.poses, plan.jpinv, proc,
                               AdmittanceSettings(
                                   float(self.get_parameter('admittance.stiffness').value),
                                   float(self.get_parameter('admittance.bandwidth').value),
                                   float(self.get_parameter('admittance.max_offset').value)))
        vmax = r.velocity_limits
        q_prev = [plan.q[0]]
        state = {'seq': link.force_seq, 'time': time.monotonic()}

        def reference(t: float) -> np.ndarray:
            # integrate the force error only over fresh measurements (a stalled wrench stream
            # must not wind the admittance into the part), at most two periods at a time
            seq, f, t_f = link.force_seq, link.force, link.force_time
            dt_f = 0.0
            if seq != state['seq']:
                dt_f = min(t_f - state['time'], 2 * self.dt)
                state['seq'], state['time'] = seq, t_f
            return stream.step(t, max(dt_f, 0.0), f)

        def check(t: float, q: np.ndarray) -> str:
            nonlocal peak
            f = link.force
            age = time.monotonic() - link.force_time
            if age > self.timeout:
                return (f'force-torque stream lost: no wrench on '
                        f'{link.topic(str(self.stack["wrench_topic"]))} for {age:.2f} s')
            forces.append(f)
            peak = max(peak, f)
            if f > s.damage_force_limit:
                return (f'contact force {f:.1f} N exceeded the part\'s damage limit '
                        f'{s.damage_force_limit:g} N at t = {t:.3f} s')
            qd = (q - q_prev[0]) / self.dt
            q_prev[0] = q
            over = np.abs(qd) / vmax
            if over.max() > s.velocity_tolerance * 1.5:
                j = int(over.argmax())
                return (f'velocity limit exceeded during contact: {link.names[j]} at '
                        f'{abs(qd[j]):.3f} rad/s > {vmax[j]:.3f} rad/s (oscillation too fast?)')
            if ((q < r.lower) | (q > r.upper)).any():
                j = int(np.argmax(np.maximum(r.lower - q, q - r.upper)))
                return f'joint limit reached during contact: {link.names[j]} = {q[j]:.4f} rad'
            return ''
        t_contact = time.monotonic()
        why, _ = self._stream('cleaner', reference, stream.duration, also, on_step=check)
        contact_time = time.monotonic() - t_contact
        if why:
            return result('aborted', why, contact_time=round(contact_time, 4))
        # retract straight back along the tool axis from where the arm is
        q_end = link.positions()
        q_up, ok = solve_tcp_ik(r, plan.poses[-1] @ retract, q_end, s.ik_position_tol,
                                s.ik_orientation_tol, s.ik_max_iterations, s.ik_damping,
                                axis_only=True)
        if ok:
            why, _ = self._stream('cleaner', lambda t: linear_reference(q_end, q_up, d2, t),
                                  d2, also)
            if why:
                return result('aborted', f'retract: {why}')
        f = np.array(forces)
        tail = f[int(0.2 * len(f)):] if len(f) > 5 else f    # after the force ramp-in
        return result('succeeded', '', contact_time=round(contact_time, 4),
                      mean_force=round(float(f.mean()) if f.size else 0.0, 3),
                      median_force=round(float(np.median(tail)) if tail.size else 0.0, 3),
                      set_force=proc.normal_force)

    # ------------------------------------------------------------------ status
    def publish_status(self) -> None:
        active = self._active
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        now = time.monotonic()
        for arm, link in self.links.items():
            mine = active is not None and active.arm == arm
            mode = ('contact' if mine and active.kind == 'contact'
                    else 'trajectory' if mine else 'idle')
            problem = self.unavailable(arm) or self._last_problem[arm]
            q = link.positions()
            err = (float(np.abs(link.last_cmd - q).max())
                   if q is not None and link.last_cmd is not None else 0.0)
            values = {'mode': mode, 'active': mine, 'safety': problem or 'ok',
                      'tracking_error': round(err, 5),
                      'state_age': round(now - link.last, 4) if link.last else -1.0,
                      'robot_namespace': f'/{link.ns}', 'lifecycle': link.lifecycle,
                      'queued': self._queue.qsize()}
            msg.status.append(cv.diagnostic_status(
                f'{NAME}/{arm}', 'warn' if problem else 'ok', problem or 'ok', values))
        self.pub_status.publish(msg)

    def shutdown(self) -> None:
        """Stop the running motion (hold), end the worker, destroy the node."""
        self._stop_worker()
        self.destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the bridge until SIGINT or SIGTERM (exit 0); bad start-up input: one line on
    stderr, exit 2 (nodes/node_main.py)."""
    run_node(NAME, KukaBridge, threads=4, args=args)


if __name__ == '__main__':
    main()
