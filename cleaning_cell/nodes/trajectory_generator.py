"""trajectory_generator: executes the job's motions on the driver contract with the one pass
executor (core/job/executor.py): a pass of the current plan (the holder presents the part when
the setup changes, then approach, contact paths with the process parameters, repositioning,
retreat, each free move checked for collisions and planned around obstacles when its straight
line is not clear, a failed motion recovered from by backing out and re-approaching), a setup
change alone, or parking both arms at their observation poses. Publishes the planned paths as
markers.

The request and result documents: nodes/trajectory_request.py; the markers:
nodes/trajectory_markers.py.
"""
from __future__ import annotations

import json
import threading
import time

import numpy as np
from geometry_msgs.msg import PoseArray, PoseStamped
from rcl_interfaces.msg import (
    FloatingPointRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from cleaning_cell import conversions as cv
from cleaning_cell.config import load_config
from cleaning_cell.configured import (
    build_part,
    demo_part_name,
    grasp_from_config,
    load_robot,
    settings_from_config,
)
from cleaning_cell.core.geometry.parts import load_prepared
from cleaning_cell.core.geometry.transforms import invert, rotation_angle
from cleaning_cell.core.job.executor import PassExecutor
from cleaning_cell.core.paths.oscillation import (
    CHOICES,
    LIMITS,
    ProcessParameters,
    validate_process,
)
from cleaning_cell.core.paths.pass_planner import PassPlan, PassPlanner
from cleaning_cell.core.paths.pass_sets import SetupPatches, setups_from_assignment
from cleaning_cell.inprocess import contact_check, make_free_motions, observation_views
from cleaning_cell.nodes.driver_client import DriverArms, DriverLostError
from cleaning_cell.nodes.node_main import StartupError, run_node
from cleaning_cell.nodes.trajectory_markers import pass_markers
from cleaning_cell.nodes.trajectory_request import parse_request, result_document
from cleaning_cell.qos import COMMAND, LATCHED
from cleaning_cell.settings.paths import arm_velocity_limits, process_from_config

CELL_REACH = 5.0    # m; a setup pose farther from world's origin is not in this cell


class TrajectoryGenerator(Node):
    """Plans passes of the current plan (core PassPlanner) and executes them with the one pass
    executor (core/job/executor.py) over the driver contract, in a worker thread so the node
    keeps answering (markers, cancel, parameters) while a pass runs."""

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
        self._assigned = False                          # a plan/assignment was received
        self.plans: dict[tuple[int, int], PassPlan] = {}
        self.part_pose: np.ndarray | None = None
        self._lock = threading.Lock()
        self._busy: str | None = None                   # request id running
        self._done: dict[str, str] = {}                 # request id -> its result document
        self._cancel = threading.Event()
        self._started = False                           # a request has run since start-up
        self._thread: threading.Thread | None = None    # the request running

        driver = self.get_parameter('driver_node').value
        self.arms = DriverArms(self, self.prefix, driver,
                               self.get_parameter('timeout_factor').value,
                               self.get_parameter('timeout_margin').value)
        self.motions = make_free_motions(self.cell, self.mesh, self.grasp)
        self.executor_ = PassExecutor(self.arms, self.planner, self.motions,
                                      holder_speed=self.holder_speed,
                                      cancelled=self._cancel.is_set)
        self.views = observation_views(self.cell)
        self.pub_result = self.create_publisher(String, 'trajectory/result', COMMAND)
        self.pub_markers = self.create_publisher(MarkerArray, 'trajectory/markers', LATCHED)
        self.pub_refuted = self.create_publisher(PointCloud2, 'plan/refuted', COMMAND)
        self._plan_stamp = None                         # plan/setups' stamp: the plan's id
        self.create_subscription(PoseArray, 'plan/setups', self.on_setups, LATCHED)
        self.create_subscription(PointCloud2, 'plan/assignment', self.on_assignment, LATCHED)
        self.create_subscription(PoseStamped, 'part/pose', self.on_part_pose, LATCHED)
        self.create_subscription(String, 'trajectory/execute', self.on_execute, COMMAND)
        self.create_service(Trigger, 'trajectory_generator/cancel', self.on_cancel)
        self.create_timer(0.2, self.on_tick)
        self.get_logger().info(f'trajectory generator ready: part {self.mesh.name!r} with '
                               f'{self.mesh.n_faces} triangles, driver {driver!r}, free moves '
                               f'{type(self.motions).__name__}')

    # ------------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        d = ParameterDescriptor
        self.declare_parameter('part', '', d(description='part name in parts.yaml (default: its '
                                             'demo_part); ignored if part_folder is set',
                                             read_only=True))
        self.declare_parameter('part_folder', '', d(description='a prepared part folder '
                                                    '(mesh.ply + stain.npy)', read_only=True))
        self.declare_parameter('driver_node', 'sim_driver',
                               d(description='the driver node: its process.* parameters are '
                                             'set before a contact path', read_only=True))
        for arm in ('cleaner', 'holder'):
            self.declare_parameter(f'{arm}.joint_prefix',
                                   self.cell.get_str(f'robots.{arm}.joint_prefix'),
                                   d(description=f'{arm} joint names are <prefix>1..7',
                                     read_only=True))
        self.declare_parameter('timeout_factor', 3.0, d(
            description='a command fails without a result within factor x planned duration '
                        '+ timeout_margin (then driver/stop is called)',
            type=ParameterType.PARAMETER_DOUBLE, read_only=True,
            floating_point_range=[FloatingPointRange(from_value=1.0, to_value=100.0)]))
        self.declare_parameter('timeout_margin', 30.0, d(
            description='s added to every command timeout', type=ParameterType.PARAMETER_DOUBLE,
            read_only=True,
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
        self.declare_parameter('prefetch', False, d(
            description='plan every pass of a new plan in the background (markers)'))
        self.declare_parameter('process_file', '', d(
            description='process parameters YAML (process.yaml keys, e.g. the learned '
                        'learned_process.yaml of learn_parameters); default config/process.yaml',
            read_only=True))
        process_file = self.get_parameter('process_file').value or 'process.yaml'
        proc_cfg = load_config(process_file)
        defaults = process_from_config(proc_cfg)
        self.get_logger().info(f'process parameters from {process_file}: {defaults.as_dict()}')
        # the part's damage limit: no contact path is sent with a higher pressing force
        self.force_limit = proc_cfg.get_float('part.force_limit', 100.0, lo=0.0, hi=100.0)
        self._force_source = f'{proc_cfg.source} part.force_limit'

        for name, (lo, hi) in LIMITS.items():
            self.declare_parameter(f'process.{name}', float(getattr(defaults, name)), d(
                description=f'process parameter {name} sent with every contact path',
                type=ParameterType.PARAMETER_DOUBLE,
                floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi)]))
        for name, choices in CHOICES.items():
            self.declare_parameter(f'process.{name}', getattr(defaults, name),
                                   d(description=f'process parameter {name}: {list(choices)}'))
        force = float(self.get_parameter('process.normal_force').value)
        if force > self.force_limit:
            raise StartupError(f'parameter process.normal_force = {force:g} N is over the '
                               f'part\'s force limit {self.force_limit:g} N '
                               f'({self._force_source})')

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
            force = values.get('normal_force')
            if force is not None and force > self.force_limit:
                return SetParametersResult(
                    successful=False,
                    reason=f'process.normal_force {force:g} N is over the part\'s force limit '
                           f'{self.force_limit:g} N ({self._force_source}); lower it')
            if self._busy is not None:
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
        far = np.flatnonzero(np.abs(setups[:, :3, 3]).max(axis=1, initial=0.0) > CELL_REACH)
        if far.size:
            k = int(far[0])
            self.get_logger().error(
                f'plan/setups rejected: setup {k} at {setups[k, :3, 3].tolist()} m is outside '
                f'the cell (every coordinate within {CELL_REACH:g} m of world); the previous '
                f'plan stays')
            return
        with self._lock:
            self.setups = setups
            self._plan_stamp = msg.header.stamp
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
        with self._lock:
            self.patches, self.uncoverable = patches, uncoverable
            self.plans.clear()
            self._assigned = True
        self.get_logger().info(f'assignment: {sum(len(p.patch_ids) for p in patches.values())} '
                               f'patches in {len(patches)} setups, {len(uncoverable)} '
                               f'uncoverable')

    def on_part_pose(self, msg: PoseStamped) -> None:
        """The grasp as observed: part/pose (ICP) in the holder's flange frame, from the
        holder's joint state (only while the holder stands still)."""
        try:
            T = cv.matrix_from_pose(msg.pose)
        except ValueError as exc:
            self.get_logger().error(f'part/pose rejected: {exc}')
            return
        self.part_pose = T
        if (self.get_parameter('grasp_source').value != 'observed'
                or not self.arms.has_state('holder') or self._busy is not None):
            return
        q = self.arms.joint_positions('holder')
        grasp = invert(self.holder.fk_world(q)) @ T
        off = float(np.linalg.norm(grasp[:3, 3] - self.grasp_config[:3, 3]))
        ang = rotation_angle(grasp[:3, :3], self.grasp_config[:3, :3])
        if (off <= self.get_parameter('grasp_tolerance').value
                and ang <= np.radians(self.get_parameter('grasp_tolerance_deg').value)):
            self.grasp = grasp
            self.planner.T_flange_part = grasp
            self.motions.set_grasp(grasp)
        else:
            self.get_logger().warn(f'observed grasp {off * 1000:.1f} mm / {np.degrees(ang):.1f} '
                                   f'deg from the config: kept the config grasp')

    # ------------------------------------------------------------------ requests
    def on_execute(self, msg: String) -> None:
        req, problem = parse_request(msg.data)
        if problem:
            self._reply(req, 'refused', problem)
            return
        rid = str(req.get('request_id', ''))
        with self._lock:
            if rid and rid in self._done:                 # a re-sent request: same answer
                self.pub_result.publish(String(data=self._done[rid]))
                return
            if self._busy is not None:
                if rid == self._busy:
                    self._reply(req, 'accepted', 'running')
                else:
                    self._reply(req, 'refused', f'busy with request {self._busy!r}')
                return
            action = req.get('action', 'pass')
            if action == 'park' and not 0 <= int(req.get('view', 0)) < len(self.views):
                self._reply(req, 'refused', f'view {req.get("view")} outside the '
                                            f'{len(self.views)} observation views of cell.yaml')
                return
            if action == 'pass':
                problem = self._check_pass(req)
                if not problem:
                    try:
                        self._request_process(req)
                    except (TypeError, ValueError) as exc:
                        problem = str(exc)
                if problem:
                    self._reply(req, 'refused', problem)
                    return
            self._busy = rid
            self._cancel.clear()
        self._reply(req, 'accepted', '')
        self._thread = threading.Thread(target=self._run, args=(req,), name=f'request {rid}',
                                        daemon=True)
        self._thread.start()

    def _check_pass(self, req: dict) -> str:
        k, i = int(req['setup_index']), int(req['pass'])
        if self.setups is None or not self._assigned:
            return 'no plan yet (plan/setups and plan/assignment)'
        if not self.patches:
            return (f'the plan has nothing to clean ({self.uncoverable.size} patches '
                    f'uncoverable, none assigned to a setup): no pass {i} in setup {k}')
        if not 0 <= k < len(self.setups):
            return f'setup_index {k} outside the plan\'s {len(self.setups)} setups'
        if k not in self.patches or i > self.patches[k].max_passes:
            top = self.patches[k].max_passes if k in self.patches else 0
            return f'setup {k} needs {top} passes: no pass {i}'
        return ''

    def _run(self, req: dict) -> None:
        t0 = time.monotonic()
        action = req.get('action', 'pass')
        plan = None
        swept: list[int] = []
        holder_moved = False
        commands: list[dict] = []
        first: list = []            # a restarted generator's move home before its first pass
        try:
            if not self._started:       # a predecessor's command may still run: let it end,
                self._started = True    # then start a pass from home, as every pass does
                still = self.arms.wait_idle()
                if still:
                    self.get_logger().warn(still)
                home = self.executor_.homes['cleaner']
                if (action == 'pass' and np.abs(self.arms.joint_positions('cleaner')
                                                - home).max() > 1e-3):
                    self.executor_.free_move('cleaner', 'park', home, first,
                                             tool_contact_first=self.executor_._lift)
            if action == 'park':
                view = int(req.get('view', 0))
                commands = [c.as_dict() for c in self.executor_.park(
                    holder_view=self.views[view])]
                outcome = 'succeeded' if all(c['outcome'] == 'succeeded' for c in commands) \
                    else 'aborted'
                reason = '; '.join(c['reason'] for c in commands if c['reason'])
            elif action == 'present':
                outcome, reason, commands = self._present(int(req['setup_index']))
                holder_moved = bool(commands)
            else:
                k, i = int(req['setup_index']), int(req['pass'])
                outcome, reason, pre = self._present(k)
                holder_moved = bool(pre)
                commands = pre
                if outcome == 'succeeded':
                    proc = self._request_process(req)
                    plan = self._plan_now(k, i, proc)
                    self._publish_refuted(k, plan)
                    self._publish_markers(current=(k, i))
                    out = self.executor_.run(plan, proc)
                    commands += [c.as_dict() for c in out.commands]
                    outcome, reason = out.outcome, out.reason
                    swept = self.planner.swept_ids(out.swept_paths).tolist()
        except DriverLostError as exc:      # no joint states: the driver is gone
            outcome, reason = 'aborted', str(exc)
        except Exception as exc:  # a bug must not kill the node: report it
            if not self.arms.closing.is_set():      # (not the node going away under it)
                self.get_logger().error(f'request {req.get("request_id")!r}: {exc!r}')
            outcome, reason = 'aborted', f'internal error: {exc!r}'
        commands = [c.as_dict() for c in first] + commands
        try:
            self._reply(req, outcome, reason, plan, commands, holder_moved,
                        time.monotonic() - t0, final=True, swept=swept)
        except Exception:  # noqa: BLE001 - the node went away under a request still waiting
            if not self.arms.closing.is_set():
                raise

    def _present(self, k: int) -> tuple[str, str, list[dict]]:
        if self.setups is None or not 0 <= k < len(self.setups):
            return 'refused', f'no setup {k} in the plan', []
        q_seed = self.arms.joint_positions('holder')
        target = self.planner.holder_target(self.setups[k], q_seed)
        if target is None or not target.success:
            return 'refused', (f'the holding arm cannot present the part in setup {k} (pose IK '
                               f'failed)'), []
        tol = self.get_parameter('holder_tolerance').value
        cmds = [c.as_dict() for c in self.executor_.present(target.q, tolerance=tol)]
        bad = [c for c in cmds if c['outcome'] != 'succeeded']
        if bad:
            return 'aborted', f'{bad[-1]["kind"]}: {bad[-1]["reason"]}', cmds
        return 'succeeded', '', cmds

    def _request_process(self, req: dict) -> ProcessParameters:
        """The pass's process parameters: the node's ``process.*`` with the request's
        ``process`` over them (checked by check_request against the driver's limits; the
        part's force limit checked here)."""
        proc = self._process()
        extra = req.get('process')
        if not extra:
            return proc
        proc = ProcessParameters(**{**proc.as_dict(), **extra})
        if proc.normal_force > self.force_limit:
            raise ValueError(f'request process.normal_force {proc.normal_force:g} N is over '
                             f'the part\'s force limit {self.force_limit:g} N '
                             f'({self._force_source})')
        return proc

    def _plan_now(self, k: int, i: int, process: ProcessParameters | None = None) -> PassPlan:
        """Pass i of setup k on the part where it is now: the holder's joint state x the grasp
        (as observed), never the plan's nominal pose nor any ground truth."""
        with self._lock:
            sp = self.patches[k]
        q_holder = self.arms.joint_positions('holder')
        T_world_part = self.holder.fk_world(q_holder) @ self.grasp
        self.planner.process = process or self._process()
        self.planner.contact_valid = contact_check(self.motions, q_holder)
        plan = self.planner.plan_pass(T_world_part, sp.pass_patches(i), i, k,
                                      q_start=self.arms.joint_positions('cleaner'), holder=None)
        with self._lock:
            self.plans[(k, i)] = plan
        return plan

    def _publish_refuted(self, k: int, plan: PassPlan) -> None:
        """``plan/refuted``: the triangles of setup k the pass found no contact path over
        (stamped with the plan's plan/setups stamp), for the setup planner's next plan."""
        ids = plan.unreachable_ids
        if ids.size == 0 or self._plan_stamp is None:
            return
        self.pub_refuted.publish(cv.pointcloud2_from_fields({
            'triangle_id': ids.astype(np.uint32),
            'setup_index': np.full(ids.size, k, np.int32)}, 'part', self._plan_stamp))

    def interrupt(self) -> None:
        """The node is stopping: the running request ends where it waits."""
        self._cancel.set()
        self.arms.cancelled.set()
        self.arms.closing.set()

    def shutdown(self) -> None:
        """End the running request where it waits (its result published, 'aborted'), then
        destroy the node: nothing uses it afterwards."""
        self.interrupt()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
        self.destroy_node()

    def on_cancel(self, request, response):
        rid = self._busy
        if rid is None:
            response.success, response.message = False, 'nothing running'
            return response
        self._cancel.set()
        self.arms.cancelled.set()
        stopped = self.arms.stop()
        response.success, response.message = True, f'cancelled request {rid!r}; {stopped}'
        return response

    def on_tick(self) -> None:
        if self._busy is None:
            self.arms.cancelled.clear()
            self._prefetch()

    def _prefetch(self) -> None:
        """Plan one not yet planned pass of the current plan (markers of all passes)."""
        if not self.get_parameter('prefetch').value or self.setups is None:
            return
        for k in sorted(self.patches):
            if k >= len(self.setups):
                continue
            for i in range(1, self.patches[k].max_passes + 1):
                if (k, i) not in self.plans:
                    self.planner.process = self._process()
                    self.plans[(k, i)] = self.planner.plan_pass(
                        self.setups[k], self.patches[k].pass_patches(i), i, k, holder=None)
                    self._publish_markers()
                    return

    def _reply(self, req: dict, outcome: str, reason: str, plan: PassPlan | None = None,
               commands: list | None = None, holder_moved: bool = False,
               duration: float = 0.0, final: bool = False, swept: list | None = None) -> None:
        doc = result_document(req, outcome, reason, plan, commands, holder_moved, duration,
                              swept)
        text = json.dumps(doc)
        if final:
            with self._lock:
                if doc['request_id']:
                    self._done[doc['request_id']] = text
                self._busy = None
        self.pub_result.publish(String(data=text))
        line = f'request {doc["request_id"]!r}: {outcome}{": " + reason if reason else ""}'
        if outcome in ('refused', 'aborted', 'partial'):
            self.get_logger().warn(line)
        elif final:
            self.get_logger().info(line)

    # ------------------------------------------------------------------ markers
    def _publish_markers(self, current: tuple[int, int] | None = None) -> None:
        with self._lock:
            plans = dict(self.plans)
        self.pub_markers.publish(pass_markers(plans, self._process(), current))


def main(args: list[str] | None = None) -> None:
    """Run the node until SIGINT or SIGTERM (exit 0); bad start-up input: one line on
    stderr, exit 2 (nodes/node_main.py)."""
    run_node('trajectory_generator', TrajectoryGenerator, threads=1, args=args)


if __name__ == '__main__':
    main()
