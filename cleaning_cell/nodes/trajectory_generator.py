"""trajectory_generator: executes pass i of setup k of the current plan on the driver contract
(holder move, approach, contact paths with the process parameters, repositioning, retreat) and
reports the outcome; publishes the planned paths as markers.

Request (``trajectory/execute``, std_msgs/String, JSON, schema version 1)::

    {"schema": "cleaning_cell/trajectory_request", "version": 1, "request_id": "r1",
     "setup_index": 0, "pass": 1}

``setup_index`` is 0-based (the order of ``plan/setups``), ``pass`` is 1-based (pass k covers the
setup's patches needing at least k passes). Result (``trajectory/result``, String, JSON)::

    {"schema": "cleaning_cell/trajectory_result", "version": 1, "request_id": "r1",
     "setup_index": 0, "pass": 1, "outcome": "succeeded" | "aborted" | "refused",
     "reason": "", "holder_moved": true, "duration": 12.3,
     "commands": [{"command_id": "...", "command": "cleaner/contact_path", "kind": "contact",
                   "outcome": "succeeded", "duration": 3.1, "peak_force": 10.4, "reason": ""}],
     "plan": {"target_patches": 120, "contact_segments": 2, "repositioning_moves": 1,
              "contact_time": 20.1, "repositioning_time": 14.2, "coverage": 1.0,
              "target_area_m2": 0.001, "overlap_m2": 0.0004, "unreachable_patch_ids": [],
              "uncovered_patch_ids": [], "planning_time": 0.2, "notes": []}}
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Point, PoseArray, PoseStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import (
    FloatingPointRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rcl_interfaces.srv import SetParameters
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import ColorRGBA, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from cleaning_cell import conversions as cv
from cleaning_cell.config import ConfigError, load_config
from cleaning_cell.core.joint_path import retime_start, time_path
from cleaning_cell.core.mesh import MeshError
from cleaning_cell.core.oscillation import (
    CHOICES,
    LIMITS,
    ProcessParameters,
    driver_parameters,
    overlay_pattern,
    process_from_config,
    validate_process,
)
from cleaning_cell.core.pass_planner import (
    PassPlan,
    PassPlanner,
    arm_velocity_limits,
    grasp_from_config,
    settings_from_config,
)
from cleaning_cell.core.pass_sets import SetupPatches, setups_from_assignment
from cleaning_cell.core.robots import load_robot
from cleaning_cell.core.transforms import invert, rotation_angle
from cleaning_cell.qos import COMMAND, LATCHED, SENSOR
from cleaning_cell.tools.prepare_part import build_part, demo_part_name, load_prepared

REQUEST_SCHEMA = 'cleaning_cell/trajectory_request'
RESULT_SCHEMA = 'cleaning_cell/trajectory_result'
SCHEMA_VERSION = 1
TOPICS = {'holder': 'holder/joint_trajectory', 'cleaner': 'cleaner/joint_trajectory',
          'contact': 'cleaner/contact_path'}


@dataclass
class Step:
    """One command of a job: a joint move of an arm, the process parameters, or a contact path."""

    kind: str                           # holder | params | approach | contact | transit | retreat
    motion: object = None               # core Motion (cleaner steps)
    q_target: np.ndarray | None = None  # holder target
    expected: float = 0.0               # planned duration, s
    command_id: str = ''                # set when the command is sent
    command: str = ''
    started: float = 0.0                # became the current step (monotonic s)
    sent_at: float = 0.0                # command sent
    result: dict = field(default_factory=dict)


@dataclass
class Job:
    request_id: str
    setup_index: int
    pass_number: int
    plan: PassPlan
    steps: list[Step]
    index: int = 0
    started: float = 0.0
    holder_moved: bool = False


class TrajectoryGenerator(Node):
    """Plans passes of the current plan (core PassPlanner) and executes them step by step, each
    command waiting for its ``driver/result``."""

    def __init__(self) -> None:
        super().__init__('trajectory_generator')
        self.cell = load_config('cell.yaml')
        self._declare_parameters()
        self.settings = settings_from_config(load_config('trajectory.yaml'), self.cell)
        self.mesh = self._load_part()
        self.cleaner = load_robot('cleaner', self.cell)
        self.holder = load_robot('holder', self.cell)
        self.holder_speed = (arm_velocity_limits(self.cell, 'holder')
                             * self.settings.velocity_scale)
        self.grasp_config = grasp_from_config(self.cell)
        self.grasp = self.grasp_config.copy()
        self.planner = PassPlanner(self.mesh, self.cleaner, self.settings, self._process(),
                                   self.holder, self.grasp)
        self.prefix = {a: self.get_parameter(f'{a}.joint_prefix').value
                       for a in ('cleaner', 'holder')}
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.setups: np.ndarray | None = None          # (q, 4, 4) T_world_part
        self.patches: dict[int, SetupPatches] = {}
        self.uncoverable = np.zeros(0, np.int64)
        self.plans: dict[tuple[int, int], PassPlan] = {}
        self.q_now: dict[str, np.ndarray | None] = {'cleaner': None, 'holder': None}
        self.part_pose: np.ndarray | None = None
        self.job: Job | None = None
        self._last_stamp = 0
        self._params_future = None

        self.pub_traj = {a: self.create_publisher(JointTrajectory, f'{a}/joint_trajectory',
                                                  COMMAND) for a in ('cleaner', 'holder')}
        self.pub_path = self.create_publisher(Path, 'cleaner/contact_path', COMMAND)
        self.pub_result = self.create_publisher(String, 'trajectory/result', COMMAND)
        self.pub_markers = self.create_publisher(MarkerArray, 'trajectory/markers', LATCHED)
        self.create_subscription(PoseArray, 'plan/setups', self.on_setups, LATCHED)
        self.create_subscription(PointCloud2, 'plan/assignment', self.on_assignment, LATCHED)
        self.create_subscription(PoseStamped, 'part/pose', self.on_part_pose, LATCHED)
        for arm in ('cleaner', 'holder'):
            self.create_subscription(JointState, f'{arm}/joint_states',
                                     lambda msg, a=arm: self.on_joint_state(a, msg), SENSOR)
        self.create_subscription(DiagnosticStatus, 'driver/result', self.on_driver_result,
                                 COMMAND)
        self.create_subscription(String, 'trajectory/execute', self.on_execute, COMMAND)
        self.create_service(Trigger, 'trajectory_generator/cancel', self.on_cancel)
        driver = self.get_parameter('driver_node').value
        self.param_client = self.create_client(SetParameters, f'{driver}/set_parameters')
        self.create_timer(0.05, self.on_tick)
        self.get_logger().info(f'trajectory generator ready: part {self.mesh.name!r} with '
                               f'{self.mesh.n_faces} triangles, driver {driver!r}')

    # ------------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        d = ParameterDescriptor
        self.declare_parameter('part', '', d(description='part name in parts.yaml (default: its '
                                             'demo_part); ignored if part_folder is set',
                                             read_only=True))
        self.declare_parameter('part_folder', '', d(description='a prepared part folder '
                                                    '(mesh.ply + stain.npy)', read_only=True))
        self.declare_parameter('driver_node', 'sim_driver',
                               d(description='the driver node: commands wait until it '
                                             'subscribes; its process.* parameters are set '
                                             'before a contact path', read_only=True))
        for arm in ('cleaner', 'holder'):
            self.declare_parameter(f'{arm}.joint_prefix',
                                   self.cell.get_str(f'robots.{arm}.joint_prefix'),
                                   d(description=f'{arm} joint names are <prefix>1..7',
                                     read_only=True))
        self.declare_parameter('timeout_factor', 3.0, d(
            description='a command fails without a result within factor x planned duration '
                        '+ timeout_margin', type=ParameterType.PARAMETER_DOUBLE,
            floating_point_range=[FloatingPointRange(from_value=1.0, to_value=100.0)]))
        self.declare_parameter('timeout_margin', 30.0, d(
            description='s added to every command timeout', type=ParameterType.PARAMETER_DOUBLE,
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=3600.0)]))
        self.declare_parameter('holder_tolerance', 0.01, d(
            description='rad: the holder is at its setup target (no move) within this',
            type=ParameterType.PARAMETER_DOUBLE,
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=0.5)]))
        self.declare_parameter('grasp_source', 'observed', d(
            description="'observed': the grasp from part/pose and the holder's joint state "
                        "(when within grasp_tolerance of the config); 'config': cell.yaml"))
        self.declare_parameter('grasp_tolerance', 0.02, d(
            description='m an observed grasp may differ from the config grasp',
            type=ParameterType.PARAMETER_DOUBLE,
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=0.2)]))
        self.declare_parameter('grasp_tolerance_deg', 10.0, d(
            description='deg an observed grasp may turn from the config grasp',
            type=ParameterType.PARAMETER_DOUBLE,
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=90.0)]))
        self.declare_parameter('prefetch', True, d(
            description='plan every pass of a new plan in the background (markers)'))
        defaults = process_from_config(load_config('process.yaml'))
        for name, (lo, hi) in LIMITS.items():
            self.declare_parameter(f'process.{name}', float(getattr(defaults, name)), d(
                description=f'process parameter {name} sent with every contact path',
                type=ParameterType.PARAMETER_DOUBLE,
                floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi)]))
        for name, choices in CHOICES.items():
            self.declare_parameter(f'process.{name}', getattr(defaults, name),
                                   d(description=f'process parameter {name}: {list(choices)}'))

    def _process(self) -> ProcessParameters:
        values = {n: float(self.get_parameter(f'process.{n}').value) for n in LIMITS}
        values.update({n: self.get_parameter(f'process.{n}').value for n in CHOICES})
        return ProcessParameters(**values)

    def _on_set_parameters(self, params) -> SetParametersResult:
        values = {}
        for prm in params:
            if prm.name.startswith('process.'):
                v = float(prm.value) if prm.type_ == Parameter.Type.INTEGER else prm.value
                values[prm.name.split('.', 1)[1]] = v
            elif prm.name == 'grasp_source' and prm.value not in ('observed', 'config'):
                return SetParametersResult(successful=False,
                                           reason=f"grasp_source {prm.value!r} not one of "
                                                  f"['observed', 'config']")
        if values:
            try:
                validate_process(values, 'trajectory_generator')
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            if self.job is not None:
                return SetParametersResult(successful=False,
                                           reason='a pass is running: process parameters '
                                                  'apply to the next request')
            self.plans.clear()                           # timing depends on the speed
        return SetParametersResult(successful=True)

    def _load_part(self):

        folder = self.get_parameter('part_folder').value
        if folder:
            mesh, _ = load_prepared(folder)
            return mesh
        name = self.get_parameter('part').value or demo_part_name()
        return build_part(name).mesh

    # ------------------------------------------------------------------ inputs
    def on_setups(self, msg: PoseArray) -> None:
        try:
            setups = cv.matrices_from_pose_array(msg)
        except ValueError as exc:
            self.get_logger().error(f'plan/setups rejected: {exc}')
            return
        if msg.header.frame_id not in ('', 'world'):
            self.get_logger().error(f'plan/setups in frame {msg.header.frame_id!r}: expected '
                                    f'world; ignored')
            return
        self.setups = setups
        self.plans.clear()
        self.get_logger().info(f'plan: {len(setups)} setups')
        self._publish_markers()

    def on_assignment(self, msg: PointCloud2) -> None:
        try:
            f = cv.fields_from_pointcloud2(msg, ['triangle_id', 'setup_index', 'passes'])
            patches, uncoverable = setups_from_assignment(f['triangle_id'], f['setup_index'],
                                                          f['passes'])
        except (KeyError, ValueError) as exc:
            self.get_logger().error(f'plan/assignment rejected: {exc}')
            return
        ids = np.concatenate([p.patch_ids for p in patches.values()] + [uncoverable])
        if ids.size and ids.max() >= self.mesh.n_faces:
            self.get_logger().error(f'plan/assignment names triangle {int(ids.max())} but part '
                                    f'{self.mesh.name!r} has {self.mesh.n_faces}; ignored')
            return
        self.patches, self.uncoverable = patches, uncoverable
        self.plans.clear()
        self.get_logger().info(f'assignment: {sum(len(p.patch_ids) for p in patches.values())} '
                               f'patches in {len(patches)} setups, {len(uncoverable)} '
                               f'uncoverable')

    def on_joint_state(self, arm: str, msg: JointState) -> None:
        names, pos, _ = cv.arrays_from_joint_state(msg)
        want = [f'{self.prefix[arm]}{i}' for i in range(1, 8)]
        if all(n in names for n in want):
            self.q_now[arm] = np.array([pos[names.index(n)] for n in want])

    def on_part_pose(self, msg: PoseStamped) -> None:
        try:
            T = cv.matrix_from_pose(msg.pose)
        except ValueError as exc:
            self.get_logger().error(f'part/pose rejected: {exc}')
            return
        self.part_pose = T
        q = self.q_now['holder']
        job = self.job
        busy = (job is not None and job.index < len(job.steps)
                and job.steps[job.index].kind == 'holder')
        if self.get_parameter('grasp_source').value != 'observed' or q is None or busy:
            return
        grasp = invert(self.holder.T_world_base @ self.holder.fk_flange(q)) @ T
        off = float(np.linalg.norm(grasp[:3, 3] - self.grasp_config[:3, 3]))
        ang = rotation_angle(grasp[:3, :3], self.grasp_config[:3, :3])
        if (off <= self.get_parameter('grasp_tolerance').value
                and ang <= np.radians(self.get_parameter('grasp_tolerance_deg').value)):
            self.grasp = grasp
            self.planner.T_flange_part = grasp
        else:
            self.get_logger().warn(f'observed grasp {off * 1000:.1f} mm / {np.degrees(ang):.1f} '
                                   f'deg from the config: kept the config grasp')

    # ------------------------------------------------------------------ requests
    def on_execute(self, msg: String) -> None:
        try:
            req = json.loads(msg.data)
            if not isinstance(req, dict):
                raise ValueError('not a JSON object')
        except ValueError as exc:
            self._reply({'request_id': ''}, 'refused', f'request is not valid JSON: {exc}')
            return
        problem = _check_request(req)
        if problem:
            self._reply(req, 'refused', problem)
            return
        if self.job is not None:
            self._reply(req, 'refused', f'busy with request {self.job.request_id!r}')
            return
        k, i = int(req['setup_index']), int(req['pass'])
        if self.setups is None or not self.patches:
            self._reply(req, 'refused', 'no plan yet (plan/setups and plan/assignment)')
            return
        if not 0 <= k < len(self.setups):
            self._reply(req, 'refused', f'setup_index {k} outside the plan\'s '
                                        f'{len(self.setups)} setups')
            return
        if k not in self.patches or i > self.patches[k].max_passes:
            top = self.patches[k].max_passes if k in self.patches else 0
            self._reply(req, 'refused', f'setup {k} needs {top} passes: no pass {i}')
            return
        plan = self._plan(k, i)
        holder = self.planner.holder_target(self.setups[k], self.q_now['holder'])
        if not plan.contacts:
            self._reply(req, 'refused', 'no patch of the pass is reachable: '
                                        + '; '.join(plan.notes), plan)
            return
        if holder is None or not holder.success:
            self._reply(req, 'refused', f'the holding arm cannot present the part in setup '
                                        f'{k} (pose IK failed)', plan)
            return
        self.job = self._make_job(req, plan, holder.q)
        self._publish_markers(current=(k, i))
        self.get_logger().info(f'request {self.job.request_id!r}: setup {k} pass {i}, '
                               f'{len(self.job.steps)} steps, {plan.n_segments} contact '
                               f'segments, coverage {plan.coverage.coverage:.4f}')
        self._next()

    def on_cancel(self, request, response):
        if self.job is None:
            response.success, response.message = False, 'nothing running'
        else:
            rid = self.job.request_id
            self._finish('aborted', 'cancelled (the running command completes on the driver)')
            response.success, response.message = True, f'cancelled request {rid!r}'
        return response

    def _plan(self, k: int, i: int) -> PassPlan:
        key = (k, i)
        if key not in self.plans:
            sp = self.patches[k]
            self.planner.process = self._process()
            self.plans[key] = self.planner.plan_pass(self.setups[k], sp.pass_patches(i), i, k,
                                                     holder=None)
        return self.plans[key]

    def _make_job(self, req: dict, plan: PassPlan, q_holder: np.ndarray) -> Job:
        steps = []
        qh = self.q_now['holder']
        tol = self.get_parameter('holder_tolerance').value
        if qh is None or np.abs(qh - q_holder).max() > tol:
            steps.append(Step('holder', q_target=q_holder))
        contact_seen = False
        for m in plan.motions:
            if m.kind == 'contact' and not contact_seen:
                steps.append(Step('params'))
                contact_seen = True
            steps.append(Step(m.kind, motion=m, expected=m.duration))
        return Job(str(req.get('request_id', '')), int(req['setup_index']), int(req['pass']),
                   plan, steps, started=time.monotonic(),
                   holder_moved=steps[0].kind == 'holder')

    # ------------------------------------------------------------------ execution
    def _stamp(self) -> Time:
        """A unique, increasing header stamp (the command id)."""
        ns = max(self.get_clock().now().nanoseconds, self._last_stamp + 1)
        self._last_stamp = ns
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def _timeout(self, step: Step) -> float:
        return (self.get_parameter('timeout_factor').value * step.expected
                + self.get_parameter('timeout_margin').value)

    def _next(self) -> None:
        job = self.job
        if job is None:
            return
        if job.index >= len(job.steps):
            self._finish('succeeded')
            return
        step = job.steps[job.index]
        step.started = time.monotonic()
        self._send(step)

    def _send(self, step: Step) -> None:
        """Send the step's command if its receiver is there (else on_tick retries)."""
        vlim = self.settings.joint_speed
        if step.kind == 'params':
            step.command = f'{self.get_parameter("driver_node").value}/set_parameters'
            if self.param_client.service_is_ready():
                self._send_params(step)
            return
        arm = 'holder' if step.kind == 'holder' else 'cleaner'
        pub = self.pub_path if step.kind == 'contact' else self.pub_traj[arm]
        step.command = TOPICS['contact' if step.kind == 'contact' else arm]
        if not self._driver_listens(pub, step.command):
            return
        stamp = self._stamp()
        step.command_id = cv.stamp_id(stamp)
        step.sent_at = time.monotonic()
        if step.kind == 'holder':
            q0 = self.q_now['holder'] if self.q_now['holder'] is not None else self.holder.home
            t = time_path(np.stack([q0, step.q_target]), None, np.inf, self.holder_speed,
                          min_dt=0.5)
            step.expected = float(t[-1])
            self.pub_traj['holder'].publish(cv.joint_trajectory_from_arrays(
                self._names('holder'), t[1:], step.q_target[None], stamp=stamp))
        elif step.kind == 'contact':
            m = step.motion
            self.pub_path.publish(cv.path_from_poses(m.times, m.T_world_tool, 'world', stamp))
        else:
            m = step.motion
            q0 = self.q_now['cleaner'] if self.q_now['cleaner'] is not None else m.q[0]
            t = retime_start(q0, m.q, m.times, vlim)
            step.expected = float(t[-1])
            self.pub_traj['cleaner'].publish(cv.joint_trajectory_from_arrays(
                self._names('cleaner'), t, m.q[1:], stamp=stamp))

    def _driver_listens(self, pub, topic: str) -> bool:
        """The driver node subscribes to ``topic`` and every subscriber discovered so far is
        matched to our publisher (a volatile command sent earlier would be lost)."""
        infos = self.get_subscriptions_info_by_topic(self.resolve_topic_name(topic))
        driver = self.get_parameter('driver_node').value
        return (any(i.node_name == driver for i in infos)
                and pub.get_subscription_count() >= len(infos))

    def _send_params(self, step: Step) -> None:
        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg()
                          for k, v in driver_parameters(self._process()).items()]
        step.sent_at = time.monotonic()
        step.command_id = 'set_parameters'
        future = self.param_client.call_async(req)
        self._params_future = future
        future.add_done_callback(lambda f, st=step: self._on_params_done(st, f))

    def _on_params_done(self, step: Step, future) -> None:
        job = self.job
        if job is None or job.index >= len(job.steps) or job.steps[job.index] is not step:
            return
        try:
            results = future.result().results
        except Exception as exc:  # the service call itself failed
            self._finish('aborted', f'set_parameters failed: {exc!r}')
            return
        bad = [r.reason for r in results if not r.successful]
        step.result = {'command_id': step.command_id, 'command': step.command, 'kind': 'params',
                       'outcome': 'refused' if bad else 'succeeded', 'duration': 0.0,
                       'peak_force': 0.0, 'reason': '; '.join(bad)}
        if bad:
            self._finish('aborted', f'driver refused the process parameters: {"; ".join(bad)}')
            return
        job.index += 1
        self._next()

    def on_driver_result(self, msg: DiagnosticStatus) -> None:
        job = self.job
        if job is None or job.index >= len(job.steps):
            return
        values = cv.values_from_diagnostic(msg)
        step = job.steps[job.index]
        if not step.command_id or values.get('command_id') != step.command_id:
            return
        step.result = {'command_id': step.command_id, 'command': step.command,
                       'kind': step.kind, 'outcome': values.get('outcome', 'unknown'),
                       'duration': _float(values.get('duration')),
                       'peak_force': _float(values.get('peak_force')),
                       'reason': values.get('reason', '')}
        if step.result['outcome'] != 'succeeded':
            self._finish('aborted', f'{step.kind} ({step.command}) {step.result["outcome"]}: '
                                    f'{step.result["reason"]}')
            return
        job.index += 1
        self._next()

    def on_tick(self) -> None:
        job = self.job
        if job is None:
            self._prefetch()
            return
        if job.index >= len(job.steps):
            return
        step = job.steps[job.index]
        now = time.monotonic()
        if not step.command_id:                       # not sent yet: no service / subscriber
            waited = now - step.started
            if waited > self.get_parameter('timeout_margin').value:
                what = 'service' if step.kind == 'params' else 'the driver on'
                self._finish('aborted', f'{what} {step.command} not available within '
                                        f'{waited:.1f} s')
            else:
                self._send(step)
            return
        if now - step.sent_at > self._timeout(step):
            self._finish('aborted', f'no driver/result for {step.kind} ({step.command} '
                                    f'{step.command_id}) within {self._timeout(step):.1f} s')

    def _prefetch(self) -> None:
        """Plan one not yet planned pass of the current plan (markers of all passes)."""
        if not self.get_parameter('prefetch').value or self.setups is None:
            return
        for k in sorted(self.patches):
            if k >= len(self.setups):
                continue
            for i in range(1, self.patches[k].max_passes + 1):
                if (k, i) not in self.plans:
                    self._plan(k, i)
                    self._publish_markers()
                    return

    def _finish(self, outcome: str, reason: str = '') -> None:
        job = self.job
        if job is None:
            return
        self.job = None
        commands = [s.result or {'command_id': s.command_id, 'command': s.command,
                                 'kind': s.kind, 'outcome': 'not sent' if not s.command_id
                                 else 'no result', 'duration': 0.0, 'peak_force': 0.0,
                                 'reason': ''}
                    for s in job.steps]
        req = {'request_id': job.request_id, 'setup_index': job.setup_index,
               'pass': job.pass_number}
        self._reply(req, outcome, reason, job.plan, commands, job.holder_moved,
                    time.monotonic() - job.started)
        text = f'request {job.request_id!r}: {outcome}{": " + reason if reason else ""}'
        if outcome == 'succeeded':
            self.get_logger().info(text)
        else:
            self.get_logger().warn(text)

    def _reply(self, req: dict, outcome: str, reason: str, plan: PassPlan | None = None,
               commands: list | None = None, holder_moved: bool = False,
               duration: float = 0.0) -> None:
        doc = {'schema': RESULT_SCHEMA, 'version': SCHEMA_VERSION,
               'request_id': str(req.get('request_id', '')),
               'setup_index': req.get('setup_index'), 'pass': req.get('pass'),
               'outcome': outcome, 'reason': reason, 'holder_moved': holder_moved,
               'duration': round(duration, 4), 'commands': commands or [],
               'plan': _plan_summary(plan) if plan is not None else None}
        self.pub_result.publish(String(data=json.dumps(doc)))
        if outcome == 'refused':
            self.get_logger().warn(f'request {doc["request_id"]!r} refused: {reason}')

    def _names(self, arm: str) -> list[str]:
        return [f'{self.prefix[arm]}{i}' for i in range(1, 8)]

    # ------------------------------------------------------------------ markers
    def _publish_markers(self, current: tuple[int, int] | None = None) -> None:
        arr = MarkerArray(markers=[Marker(action=Marker.DELETEALL)])
        for (k, i), plan in sorted(self.plans.items()):
            ns = f'setup{k}/pass{i}'
            for j, m in enumerate(plan.motions):
                contact = m.kind == 'contact'
                color = (0.1, 0.8, 0.2, 1.0) if contact else (1.0, 0.55, 0.0, 0.6)
                arr.markers.append(_line_strip(f'{ns}/{"contact" if contact else "reposition"}',
                                               j, m.T_world_tool[:, :3, 3],
                                               0.003 if contact else 0.0015, color))
            if current == (k, i):
                for j, m in enumerate(plan.contacts):
                    ov = overlay_pattern(m.times, m.T_world_tool, self._process())
                    arr.markers.append(_line_strip(f'{ns}/oscillation', j, ov.points, 0.0008,
                                                   (0.2, 0.4, 1.0, 0.9)))
        self.pub_markers.publish(arr)


def _line_strip(ns: str, mid: int, points: np.ndarray, width: float,
                rgba: tuple[float, float, float, float]) -> Marker:
    """A LINE_STRIP marker in world (kept here until conversions.py has marker helpers)."""
    m = Marker(ns=ns, id=int(mid), type=Marker.LINE_STRIP, action=Marker.ADD)
    m.header.frame_id = 'world'
    m.pose.orientation.w = 1.0
    m.scale.x = float(width)
    m.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
    m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in points]
    return m


def _float(value: str | None) -> float:
    try:
        return float(value) if value is not None else 0.0
    except ValueError:
        return 0.0


def _check_request(req: dict) -> str:
    """'' if the request document is valid, else the problem."""
    if req.get('schema', REQUEST_SCHEMA) != REQUEST_SCHEMA:
        return f'schema {req.get("schema")!r}: expected {REQUEST_SCHEMA!r}'
    if req.get('version', SCHEMA_VERSION) != SCHEMA_VERSION:
        return f'version {req.get("version")!r}: this node speaks version {SCHEMA_VERSION}'
    for key, lo in (('setup_index', 0), ('pass', 1)):
        v = req.get(key)
        if isinstance(v, bool) or not isinstance(v, int):
            return f'{key} must be an integer, got {v!r}'
        if v < lo:
            return f'{key} must be >= {lo}, got {v}'
    return ''


def _plan_summary(plan: PassPlan) -> dict:
    cov = plan.coverage
    return {'target_patches': int(plan.target_ids.size),
            'contact_segments': plan.n_segments,
            'repositioning_moves': plan.n_repositions,
            'contact_time': round(plan.contact_time, 4),
            'repositioning_time': round(plan.reposition_time, 4),
            'coverage': round(cov.coverage, 6),
            'target_area_m2': cov.target_area,
            'overlap_m2': cov.overlap_area,
            'unreachable_patch_ids': plan.unreachable_ids.tolist(),
            'uncovered_patch_ids': cov.uncovered_ids.tolist(),
            'planning_time': round(plan.planning_time, 4),
            'notes': list(plan.notes)}


def main(args=None) -> None:
    rclpy.init(args=args)
    node = None
    try:
        node = TrajectoryGenerator()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ConfigError, MeshError, ValueError) as exc:
        if node is None:
            print(f'trajectory_generator: {exc}', flush=True)
            raise SystemExit(2) from None
        raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
