"""fake_lbr: a stand-in for two real LBR iiwa 14 arms behind lbr_fri_ros2_stack (or
kroshu/kuka_drivers), for testing a bridge without hardware. It knows nothing of the cell's
driver contract: it offers what the robots' stacks offer, per arm namespace ``/<ns>``:

- ``/<ns>/joint_trajectory_controller/joint_trajectory`` (trajectory_msgs/JointTrajectory,
  reliable): joint_trajectory_controller topic semantics: a new message replaces the running
  trajectory, header stamp 0 = start on receipt, position-only points interpolated linearly
  from the controller's current desired state, an empty message holds; joint names must be
  the controller's (any order), else the message is rejected (logged).
- ``/<ns>/joint_states`` (sensor_msgs/JointState, reliable, at the controller rate): names
  ``<prefix>1..7`` (lbr_fri_ros2_stack: ``<ns>_A1..A7``; kuka_drivers: ``joint_1..7``).
- lbr_fri_ros2_stack: ``/<ns>/force_torque_broadcaster/wrench`` (geometry_msgs/WrenchStamped,
  frame ``<ns>_link_ee``): the external force on the flange estimated as the stack does (10 Hz
  low-pass, then a 2 N / 0.5 Nm per-axis dead band subtracted, lbr_system_config.yaml).
  kuka_drivers: ``/<ns>/external_torque_broadcaster/joint_states`` (effort = tau_ext = J^T F)
  and a lifecycle ``/<ns>/robot_manager`` (configure, activate; no joint motion and no joint
  states until active).

The arm: a first-order lag (``lag`` s) on the commanded reference, its joint speeds within the
data-sheet velocity limits (cell.yaml) and their change within ``acceleration_limit`` (10
rad/s^2, lbr_fri_ros2_stack's iiwa14 MoveIt joint_limits.yaml), braking in time far from the
reference, integrated at ``sim_rate`` Hz. (With cell.yaml's 300 deg/s^2, the planner's
moderate value, the drive saturates under the contact's 100 Hz corrections and the force loop
limit-cycles: p5-p95 7.6-17.4 N for 12 N on the offline model, 10.2-14.8 N at 10 rad/s^2.)
The contact: the part hangs on the holder's flange at cell.yaml's grasp; the cleaner's tool
face pressing ``d`` m into the part surface (ray cast along the tool axis) feels
F = ``contact_stiffness`` * d along -tool z (a spring: tool pad, part and arm compliance in
series), plus seeded sensor noise.

For tests: ``fake_lbr/<arm>/true_force`` (the spring force, the truth a benchmark compares the
bridge's measurement with). The cell's camera is another device: tools/fake_camera.py.
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from cleaning_cell import conversions as cv
from cleaning_cell.config import load_config
from cleaning_cell.configured import load_robot
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.kinematics.robots import RobotModel
from cleaning_cell.nodes.node_main import StartupError, ranged, run_node

ARMS = ('holder', 'cleaner')
NAME = 'fake_lbr'
BRAKE_ZONE = 0.005    # rad: farther than this from the reference the drive brakes in time
SYSTEM_DEFAULT = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class FakeArm:
    """One simulated LBR: joint_trajectory_controller + drive dynamics. Angles rad, (7,)."""

    def __init__(self, ns: str, names: list[str], robot: RobotModel, amax: np.ndarray,
                 lag: float, q0: np.ndarray):
        self.ns = ns
        self.names = names
        self.robot = robot
        self.vmax = robot.velocity_limits
        self.amax = np.asarray(amax, float)
        self.lag = lag
        self.lock = threading.Lock()
        self.p = np.array(q0, float)          # limiter output (the drive's reference)
        self.v = np.zeros(7)
        self.q = self.p.copy()                # measured
        self.qd = np.zeros(7)
        self.desired = self.p.copy()          # the controller's desired state
        self.traj: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None
        self.clipped = 0                      # steps a reference beyond a joint limit was cut

    def command(self, now: float, names: list[str], times: np.ndarray, Q: np.ndarray) -> str:
        """A JointTrajectory arrived (start = now): '' or why it was rejected."""
        if sorted(names) != sorted(self.names):
            return f'joints {names} do not match the controller\'s {self.names}'
        order = [names.index(n) for n in self.names]
        with self.lock:
            if len(times) == 0:               # an empty trajectory: hold
                self.traj = None
                return ''
            Q = np.asarray(Q, float)[:, order]
            if (np.diff(times) <= 0).any() or times[0] < 0:
                return 'time_from_start must increase'
            t = np.concatenate([[0.0], times]) if times[0] > 0 else times
            P = np.vstack([self.desired, Q]) if times[0] > 0 else Q
            self.traj = (now, t, P, P[-1])
        return ''

    def step(self, now: float, dt: float) -> None:
        with self.lock:
            if self.traj is not None:
                t0, t, P, _ = self.traj
                tau = now - t0
                if tau >= t[-1]:
                    self.desired = P[-1].copy()
                    self.traj = None
                else:
                    self.desired = np.array([np.interp(tau, t, P[:, j]) for j in range(7)])
            r = np.clip(self.desired, self.robot.lower, self.robot.upper)
            if (r != self.desired).any():
                self.clipped += 1
            # a first-order lag (time constant ``lag``) on the commanded reference, its speed
            # within the data-sheet velocity limits, its speed change within the acceleration
            # limits (and braking in time when far from the reference)
            e = r - self.q
            tau = max(self.lag, dt)
            speed = np.abs(e) / tau
            far = np.abs(e) > BRAKE_ZONE
            speed[far] = np.minimum(speed[far], np.sqrt(2.0 * self.amax[far] * np.abs(e[far])))
            v_des = np.clip(np.sign(e) * speed, -self.vmax, self.vmax)
            a = np.clip((v_des - self.v) / dt, -self.amax, self.amax)
            self.v = self.v + a * dt
            q_new = self.q + self.v * dt
            self.p = r
            self.qd = self.v.copy()
            self.q = q_new

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        with self.lock:
            return self.q.copy(), self.qd.copy()


class FakeLbr(Node):
    """Two fake LBR iiwa arms on their stack's topics (module docstring)."""

    def __init__(self) -> None:
        super().__init__(NAME)
        d = ParameterDescriptor
        self.declare_parameter('stack', 'lbr_fri_ros2_stack', d(
            description='lbr_fri_ros2_stack | kuka_drivers', read_only=True))
        for arm in ARMS:
            self.declare_parameter(f'{arm}.namespace', f'lbr_{arm}', d(read_only=True))
            self.declare_parameter(f'{arm}.joint_prefix', '', d(
                description='empty: <ns>_A (lbr_fri_ros2_stack) or joint_ (kuka_drivers)',
                read_only=True))
        self.declare_parameter('part', '', d(read_only=True))
        self.declare_parameter('part_folder', '', d(read_only=True))
        fixed = ' (read-only: set at start)'
        self.declare_parameter('update_rate', 100.0, ranged(
            'Hz, joint states and wrench published' + fixed, 1.0, 1000.0, read_only=True))
        self.declare_parameter('sim_rate', 250.0, ranged(
            'Hz, the arms integrated' + fixed, 1.0, 10000.0, read_only=True))
        self.declare_parameter('lag', 0.01, ranged(
            's, first-order lag of the drive' + fixed, 0.0, 1.0, read_only=True))
        # lbr_fri_ros2_stack iiwa14_moveit_config joint_limits.yaml max_acceleration (the
        # drives' capability; cell.yaml's 300 deg/s^2 is the planner's moderate value)
        self.declare_parameter('acceleration_limit', 10.0, ranged(
            'rad/s^2 per joint' + fixed, 0.01, 1000.0, read_only=True))
        self.declare_parameter('contact_stiffness', 2500.0, ranged('N/m', 0.0, 1e7))
        self.declare_parameter('force_noise', 0.3, ranged('N, sigma per axis', 0.0, 100.0))
        self.declare_parameter('force_cutoff', 10.0, ranged('Hz, estimator low-pass', 0.01,
                                                            1000.0))
        self.declare_parameter('force_deadband', 2.0, ranged('N (torque: a quarter)', 0.0,
                                                             100.0))
        self.declare_parameter('seed', 1, ranged('force noise seed' + fixed, 0, 2 ** 31 - 1,
                                                 integer=True, read_only=True))
        self.stack = self.get_parameter('stack').value
        if self.stack not in ('lbr_fri_ros2_stack', 'kuka_drivers'):
            raise StartupError(f'parameter stack = {self.stack!r} refused: not one of '
                               f"['kuka_drivers', 'lbr_fri_ros2_stack']")
        cell = load_config('cell.yaml')
        self.rng = np.random.default_rng(int(self.get_parameter('seed').value))
        self.arms: dict[str, FakeArm] = {}
        for arm in ARMS:
            ns = self.get_parameter(f'{arm}.namespace').value.strip('/')
            prefix = self.get_parameter(f'{arm}.joint_prefix').value or (
                f'{ns}_A' if self.stack == 'lbr_fri_ros2_stack' else 'joint_')
            robot = load_robot(arm, cell)
            amax = np.full(7, float(self.get_parameter('acceleration_limit').value))
            self.arms[arm] = FakeArm(ns, [f'{prefix}{i}' for i in range(1, 8)], robot, amax,
                                     float(self.get_parameter('lag').value), robot.home)
        self.T_flange_part = make_transform(cell.get_vector('grasp.xyz', 3),
                                            cell.get_vector('grasp.rpy', 3))
        self._load_part()
        self.active = {a: self.stack != 'kuka_drivers' for a in ARMS}
        self.true_force = 0.0
        self._f_filt = np.zeros(6)
        self.lock = threading.Lock()
        self.pub_js, self.pub_w, self.pub_true = {}, {}, {}
        for arm, fa in self.arms.items():
            self.pub_js[arm] = self.create_publisher(JointState, f'/{fa.ns}/joint_states',
                                                     SYSTEM_DEFAULT)
            self.create_subscription(
                JointTrajectory, f'/{fa.ns}/joint_trajectory_controller/joint_trajectory',
                lambda m, a=arm: self.on_trajectory(a, m), SYSTEM_DEFAULT)
            self.pub_true[arm] = self.create_publisher(WrenchStamped,
                                                       f'{NAME}/{arm}/true_force',
                                                       SYSTEM_DEFAULT)
            if self.stack == 'lbr_fri_ros2_stack':
                self.pub_w[arm] = self.create_publisher(
                    WrenchStamped, f'/{fa.ns}/force_torque_broadcaster/wrench', SYSTEM_DEFAULT)
            else:
                self.pub_w[arm] = self.create_publisher(
                    JointState, f'/{fa.ns}/external_torque_broadcaster/joint_states',
                    SYSTEM_DEFAULT)
        if self.stack == 'kuka_drivers':
            self._lifecycle_services()
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._loop, name='fake_lbr_loop', daemon=True)
        self._thread.start()
        self.get_logger().info(f'fake {self.stack}: ' + ', '.join(
            f'/{fa.ns} ({fa.names[0]}..{fa.names[-1]})' for fa in self.arms.values()))

    # ------------------------------------------------------------------ geometry
    def _load_part(self) -> None:
        import open3d as o3d  # noqa: PLC0415

        from cleaning_cell.configured import build_part, demo_part_name  # noqa: PLC0415
        from cleaning_cell.core.geometry.parts import load_prepared  # noqa: PLC0415
        folder = self.get_parameter('part_folder').value
        if folder:
            mesh, stain = load_prepared(folder)
        else:
            prepared = build_part(self.get_parameter('part').value or demo_part_name())
            mesh, stain = prepared.mesh, prepared.stain
        self.mesh, self.stain = mesh, stain
        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(np.asarray(mesh.vertices, np.float32),
                                  np.asarray(mesh.faces, np.uint32))

    def part_pose(self, q_holder: np.ndarray) -> np.ndarray:
        r = self.arms['holder'].robot
        return r.T_world_base @ r.fk_flange(q_holder) @ self.T_flange_part

    def penetration(self, q_holder: np.ndarray, q_cleaner: np.ndarray) -> float:
        """m the cleaner's tool face is pressed into the part along the tool axis (>= 0)."""
        T_part = self.part_pose(q_holder)
        T_tcp = self.arms['cleaner'].robot.fk_world(q_cleaner)
        R, p = T_part[:3, :3], T_part[:3, 3]
        z = R.T @ T_tcp[:3, 2]
        o = R.T @ (T_tcp[:3, 3] - p)
        reach = 0.03
        ray = np.concatenate([o - reach * z, z]).astype(np.float32)[None]
        t = float(self._scene.cast_rays(self._o3d.core.Tensor(ray))['t_hit'].numpy()[0])
        if not math.isfinite(t) or t > 2 * reach:
            return 0.0
        return max(0.0, reach - t)

    # ------------------------------------------------------------------ controller
    def on_trajectory(self, arm: str, msg: JointTrajectory) -> None:
        fa = self.arms[arm]
        if not self.active[arm]:
            self.get_logger().warn(f'/{fa.ns}: trajectory ignored, robot_manager not active',
                                   throttle_duration_sec=2.0)
            return
        names = list(msg.joint_names)
        if any(len(p.positions) != len(names) for p in msg.points):
            self.get_logger().error(f'/{fa.ns}: trajectory rejected: point size')
            return
        times = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9
                          for p in msg.points])
        Q = np.array([list(p.positions) for p in msg.points], float).reshape(-1, len(names))
        why = fa.command(time.monotonic(), names, times, Q)
        if why:
            self.get_logger().error(f'/{fa.ns}: trajectory rejected: {why}')

    def _loop(self) -> None:
        dt = 1.0 / float(self.get_parameter('sim_rate').value)
        every = max(1, round(float(self.get_parameter('sim_rate').value)
                             / float(self.get_parameter('update_rate').value)))
        k = 0
        t_next = time.monotonic()
        while not self._closing.is_set():
            t_next += dt
            now = time.monotonic()
            for arm, fa in self.arms.items():
                if self.active[arm]:
                    fa.step(now, dt)
            k += 1
            if k % every == 0:
                try:
                    self._publish(dt * every)
                except Exception as exc:  # noqa: BLE001 - keep the robot alive, say why
                    if not self._closing.is_set():
                        self.get_logger().error(f'publish failed: {exc!r}',
                                                throttle_duration_sec=5.0)
            pause = t_next - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            elif pause < -0.1:                 # fell behind (a loaded machine): resync
                t_next = time.monotonic()

    def _publish(self, period: float) -> None:
        stamp = self.get_clock().now().to_msg()
        states = {a: fa.state() for a, fa in self.arms.items()}
        for arm, fa in self.arms.items():
            if self.active[arm]:
                q, qd = states[arm]
                self.pub_js[arm].publish(cv.joint_state(fa.names, q, qd, np.zeros(7),
                                                        stamp=stamp))
        # contact: the spring between the tool face and the part
        k_c = float(self.get_parameter('contact_stiffness').value)
        force = k_c * self.penetration(states['holder'][0], states['cleaner'][0])
        self.true_force = force
        f_true = np.array([0.0, 0.0, -force, 0.0, 0.0, 0.0])   # on the robot, ee frame
        fc = float(self.get_parameter('force_cutoff').value)
        alpha = 1.0 - math.exp(-2 * math.pi * fc * period)
        noise = self.rng.normal(0.0, float(self.get_parameter('force_noise').value), 6)
        noise[3:] *= 0.1
        self._f_filt += alpha * (f_true + noise - self._f_filt)
        th = float(self.get_parameter('force_deadband').value)
        ths = np.array([th, th, th, th / 4, th / 4, th / 4])
        est = np.sign(self._f_filt) * np.maximum(np.abs(self._f_filt) - ths, 0.0)
        cl = self.arms['cleaner']
        self.pub_true['cleaner'].publish(cv.wrench_stamped(f_true[:3], f_true[3:],
                                                           f'{cl.ns}_link_ee', stamp))
        if not self.active['cleaner']:
            return
        if self.stack == 'lbr_fri_ros2_stack':
            self.pub_w['cleaner'].publish(cv.wrench_stamped(est[:3], est[3:],
                                                            f'{cl.ns}_link_ee', stamp))
        else:
            q = states['cleaner'][0]
            r = cl.robot
            R = r.fk(q)[:3, :3]
            w_base = np.concatenate([R @ self._f_filt[:3], R @ self._f_filt[3:]])
            tau = r.jacobian(q).T @ w_base
            self.pub_w['cleaner'].publish(cv.joint_state(cl.names, q, None, tau, stamp=stamp))

    # ------------------------------------------------------------------ kuka_drivers
    def _lifecycle_services(self) -> None:
        """A robot_manager per arm with lifecycle_msgs GetState / ChangeState (configure 1,
        activate 3, deactivate 4, cleanup 2)."""
        from lifecycle_msgs.msg import State, Transition  # noqa: PLC0415
        from lifecycle_msgs.srv import ChangeState, GetState  # noqa: PLC0415

        self._lc = {a: State.PRIMARY_STATE_UNCONFIGURED for a in ARMS}
        labels = {State.PRIMARY_STATE_UNCONFIGURED: 'unconfigured',
                  State.PRIMARY_STATE_INACTIVE: 'inactive', State.PRIMARY_STATE_ACTIVE: 'active'}
        moves = {(State.PRIMARY_STATE_UNCONFIGURED, Transition.TRANSITION_CONFIGURE):
                 State.PRIMARY_STATE_INACTIVE,
                 (State.PRIMARY_STATE_INACTIVE, Transition.TRANSITION_ACTIVATE):
                 State.PRIMARY_STATE_ACTIVE,
                 (State.PRIMARY_STATE_ACTIVE, Transition.TRANSITION_DEACTIVATE):
                 State.PRIMARY_STATE_INACTIVE,
                 (State.PRIMARY_STATE_INACTIVE, Transition.TRANSITION_CLEANUP):
                 State.PRIMARY_STATE_UNCONFIGURED}

        def get(arm, request, response):
            response.current_state = State(id=self._lc[arm], label=labels[self._lc[arm]])
            return response

        def change(arm, request, response):
            nxt = moves.get((self._lc[arm], request.transition.id))
            response.success = nxt is not None
            if nxt is not None:
                self._lc[arm] = nxt
                self.active[arm] = nxt == State.PRIMARY_STATE_ACTIVE
            return response
        group = MutuallyExclusiveCallbackGroup()
        for arm, fa in self.arms.items():
            self.create_service(GetState, f'/{fa.ns}/robot_manager/get_state',
                                lambda rq, rs, a=arm: get(a, rq, rs), callback_group=group)
            self.create_service(ChangeState, f'/{fa.ns}/robot_manager/change_state',
                                lambda rq, rs, a=arm: change(a, rq, rs), callback_group=group)

    def shutdown(self) -> None:
        self._closing.set()
        self._thread.join(timeout=5.0)
        self.destroy_node()


def main(args: list[str] | None = None) -> None:
    """Run the fake robots until SIGINT (exit 0)."""
    run_node(NAME, FakeLbr, threads=3, args=args)


if __name__ == '__main__':
    main()
