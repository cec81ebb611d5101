"""The ``setup_planner`` node: plans the setups (part poses), their order and the patches each
cleans from the latest stain map; publishes the plan, RViz markers and the cell status.

Subscribes ``stain/patches`` (PointCloud2, frame ``part``) and ``part/pose`` (PoseStamped,
world). Publishes ``plan/setups`` (PoseArray of T_world_part, execution order),
``plan/assignment`` (PointCloud2: triangle_id, setup_index (-1 = uncoverable), passes, x, y, z),
``plan/markers`` (MarkerArray) and ``setup_planner/status`` (DiagnosticStatus). Service
``setup_planner/plan`` (std_srvs/Trigger) plans from the latest stain map. Parameters: every key
of ``config/planner.yaml`` (``cost.setup_time``, ``sampling.method``, ...), validated by the
same core code that reads the file.
"""
from __future__ import annotations

import array
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Point, PoseArray, PoseStamped
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import ColorRGBA
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from cleaning_cell import conversions as conv
from cleaning_cell.config import Config, ConfigError, load_config
from cleaning_cell.configured import node_part_mesh
from cleaning_cell.core.geometry.mesh import MeshError  # open3d loaded before the node exists
from cleaning_cell.core.setups.candidate_executor import (
    CandidateExecutor,
    ExecutorSettings,
    make_executor,
)
from cleaning_cell.core.setups.setup_planning import (
    Part,
    PlanCancelledError,
    SetupPlan,
    SetupPlanner,
    make_contact_check,
)
from cleaning_cell.nodes.node_main import run_node
from cleaning_cell.qos import COMMAND, LATCHED
from cleaning_cell.settings.paths import process_from_config
from cleaning_cell.settings.setups import (
    cost_model_from_config,
    executor_settings_from_config,
    settings_from_config,
    setup_planner,
    setup_space_from_config,
)

SECTION = 'setup_planner.ros__parameters'
NODE_ONLY = {'part', 'part_folder', 'mesh_file', 'plan_on_stain'}
STARTUP_ONLY = {'part', 'part_folder', 'mesh_file'}
# name: (description, lo, hi) of the numeric parameters; the rest: description only
RANGES = {
    'cost.setup_time': ('s, t_s: changing the part pose', 0.0, 1e5),
    'cost.overlap': ('fraction of the tip width shared by adjacent raster lines', 0.0, 0.95),
    'cost.reposition_time': ('s per pass: approach, retract, jumps', 0.0, 1e4),
    'sampling.fine_step': ('m, fine grid step along translation axes', 1e-4, 10.0),
    'sampling.fine_step_deg': ('deg, fine grid step along rotation axes', 0.01, 360.0),
    'sampling.descent_step': ('m per descent step along translation axes', 1e-4, 10.0),
    'sampling.descent_step_deg': ('deg per descent step along rotation axes', 0.01, 360.0),
    'sampling.descent_max_iter': ('most steps per descent phase', 1, 10000),
    'sampling.random_seed': ('seed of random sampling', 0, 2 ** 31 - 1),
    'sampling.max_rfc': ('hierarchical sampling stops after this many reach calls', 1,
                         10_000_000),
    'sampling.random_max_samples': ('random sampling gives up after this many', 1, 1_000_000),
    'search.time_limit': ('s, T_max of a whole plan call: sampling, then the solvers', 0.01,
                          3600.0),
    'search.confirm_rounds': ('most replans after the exact check drops a patch', 1, 20),
    'holder.ik_seeds': ('random restarts of the holder pose IK', 0, 100),
    'executor.workers': ('worker processes (processes, dask LocalCluster); 0 = one per core',
                         0, 4096),
    'executor.min_unit': ('fewest setups per work unit', 1, 1_000_000),
    'executor.unit_size': ('setups per work unit; 0 = auto', 0, 1_000_000),
}
_SECTION_TEXT = {
    'space': {
        'axes': 'setup axes: x, y, z (m), alpha, beta, gamma (rad, about z, y, x)',
        'lo': 'lower bound per axis', 'hi': 'upper bound per axis',
        'periodic': 'axis wraps (angles)', 'region_xyz': 'm, region corner in world',
        'region_rpy': 'rad, region orientation', 'rest_xyz': 'm, part frame offset',
        'rest_rpy': 'rad, part frame rotation'},
    'sampling': {
        'method': 'fine_uniform | hierarchical | random',
        'coarse_counts': 'first hierarchical grid, points per axis',
        'refine_order': 'axes refined in turn',
        'keep': 'refined (descent end points, the paper) | visited (every setup evaluated)',
        'descent': 'none | C_XY | CA_XY | C_XY_A | CA_XY_A | C_XYA | CA_XYA (Table I)'},
    'search': {
        'solver': 'auto | milp | branch_and_bound',
        'guiding': 'sort branches by cleaning rate', 'pruning': 'lower-bound pruning',
        'forced_move': 'take the only setup of a patch', 'bound': 'paper | strong',
        'branching': 'all | element', 'confirm': 'none | exact (numerical IK)'},
    'holder': {
        'check': 'setups must be reachable by the holding arm (pose IK through the grasp)'},
    'executor': {
        'kind': 'where candidate setups are evaluated: serial | processes | dask',
        'scheduler': "dask scheduler address (tcp://host:8786); '' = a LocalCluster"},
}
TEXT = {f'{section}.{key}': text for section, texts in _SECTION_TEXT.items()
        for key, text in texts.items()} | {
    'part': 'parts.yaml part the stain map refers to (default: its demo_part)',
    'part_folder': 'a prepared part folder (tools.prepare_part): its mesh.ply',
    'mesh_file': 'a part mesh file (triangle index = patch id)',
    'plan_on_stain': 'plan whenever a new stain map arrives',
}
PALETTE = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
           (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5),
           (0.74, 0.74, 0.13), (0.09, 0.75, 0.81)]


def _flatten(d: dict, prefix: str = '') -> dict:
    out = {}
    for k, v in d.items():
        name = f'{prefix}{k}'
        if isinstance(v, dict):
            out.update(_flatten(v, name + '.'))
        else:
            out[name] = v
    return out


def _nest(flat: dict) -> dict:
    out: dict = {}
    for name, v in flat.items():
        node = out
        *head, last = name.split('.')
        for k in head:
            node = node.setdefault(k, {})
        node[last] = v
    return out


def _plain(v):
    """A parameter value as plain Python (arrays -> lists)."""
    if isinstance(v, (array.array, tuple, list)):
        return list(v)
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else f'{x:g}'


def _descriptor(name: str, value) -> ParameterDescriptor:
    text, lo, hi = RANGES.get(name, (TEXT.get(name, name), None, None))
    d = ParameterDescriptor(description=text)
    if lo is not None and isinstance(value, int) and not isinstance(value, bool):
        d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
    elif lo is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi))]
    return d


def check_planner_config(cfg: Config, cell: Config, tool_speed: float) -> None:
    """Raise ConfigError naming the field if the planner configuration is invalid."""
    space = setup_space_from_config(cfg)
    settings = settings_from_config(cfg)
    cost_model_from_config(cfg, cell, tool_speed)
    executor_settings_from_config(cfg)
    if settings.sampler == 'hierarchical' and len(settings.coarse_counts) != space.dim:
        raise ConfigError(f'{cfg.source}: field \'sampling.coarse_counts\': needs {space.dim} '
                          f'values ({", ".join(space.names)}), got {list(settings.coarse_counts)}')
    bad = [o for o in settings.refine_order if o not in space.names]
    if bad:
        raise ConfigError(f'{cfg.source}: field \'sampling.refine_order\': {bad} not axes of '
                          f'the space {list(space.names)}')


class SetupPlannerNode(Node):
    """Thin adapter: stain map -> core.setups.setup_planning.SetupPlanner -> plan messages."""

    def __init__(self) -> None:
        super().__init__('setup_planner')
        self.declare_parameter('config_file', 'planner.yaml', ParameterDescriptor(
            description='planner YAML giving the parameter defaults (name in config/ or a path)'))
        self.declare_parameter('process_file', 'process.yaml', ParameterDescriptor(
            description='process parameters (name in config/ or a path): the cost model '
                        'sweeps at their speed', read_only=True))
        defaults = load_config(self.get_parameter('config_file').value).section(SECTION)
        self.tool_speed = process_from_config(
            load_config(self.get_parameter('process_file').value)).speed
        self._names = []
        for name, value in _flatten(defaults.data).items():
            self._declare(name, value)
            self._names.append(name)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.cell = load_config('cell.yaml')
        check_planner_config(self._config(), self.cell, self.tool_speed)   # the file itself
        self.mesh = self._load_mesh()

        self._lock = threading.Lock()
        self._plan_lock = threading.Lock()              # one plan at a time
        self._closing = threading.Event()               # set by interrupt(): stop planning
        self._planner: SetupPlanner | None = None
        self._stain: Part | None = None
        self._stain_msg: PointCloud2 | None = None
        self._stain_error = ''                          # why the last map was rejected
        self._part_pose: np.ndarray | None = None
        self._plan: SetupPlan | None = None
        self._executor: CandidateExecutor | None = None   # made at the first plan
        self._executor_settings: ExecutorSettings | None = None
        group = ReentrantCallbackGroup()
        self._planning = MutuallyExclusiveCallbackGroup()
        self.create_subscription(PointCloud2, 'stain/patches', self.on_stain, LATCHED,
                                 callback_group=group)
        self.create_subscription(PoseStamped, 'part/pose', self.on_part_pose, LATCHED,
                                 callback_group=group)
        self.create_subscription(PointCloud2, 'plan/refuted', self.on_refuted, COMMAND,
                                 callback_group=group)
        self._plan_stamp = None                         # the last plan's plan/setups stamp
        self.pub_setups = self.create_publisher(PoseArray, 'plan/setups', LATCHED)
        self.pub_assign = self.create_publisher(PointCloud2, 'plan/assignment', LATCHED)
        self.pub_markers = self.create_publisher(MarkerArray, 'plan/markers', LATCHED)
        self.pub_stain_markers = self.create_publisher(MarkerArray, 'stain/markers', LATCHED)
        self.pub_status = self.create_publisher(DiagnosticStatus, 'setup_planner/status', LATCHED)
        self.create_service(Trigger, 'setup_planner/plan', self.on_plan,
                            callback_group=self._planning)
        self._status('idle', 'ok', f'ready: part {self.mesh.name!r} ({self.mesh.n_faces} '
                                   f'triangles); waiting for stain/patches')
        self.get_logger().info(f'setup_planner ready: part {self.mesh.name!r}')

    # ------------------------------------------------------------------ parameters
    def _declare(self, name: str, value) -> None:
        """Declare ``name`` with its planner.yaml default; a start-up override of the wrong
        type or out of range is one ConfigError line (exit 2), an integer (or integer list)
        given for a float parameter (``-p search.time_limit:=10``) is taken as that float."""
        over = self._parameter_overrides.get(name)
        if (over is not None and isinstance(value, float)
                and over.type_ == Parameter.Type.INTEGER):
            self._parameter_overrides[name] = Parameter(name, Parameter.Type.DOUBLE,
                                                        float(over.value))
        elif (over is not None and isinstance(value, list) and value
              and all(isinstance(v, float) for v in value)
              and over.type_ == Parameter.Type.INTEGER_ARRAY):      # [5, 5, 0] for floats
            self._parameter_overrides[name] = Parameter(
                name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in over.value])
        try:
            self.declare_parameter(name, value, _descriptor(name, value))
        except (InvalidParameterTypeException, InvalidParameterValueException):
            got = _plain(over.value) if over is not None else value
            text, lo, hi = RANGES.get(name, (TEXT.get(name, name), None, None))
            if lo is not None and isinstance(got, (int, float)) and not isinstance(got, bool):
                why = f'outside [{_num(lo)}, {_num(hi)}] ({text})'
            else:
                why = f'must be {type(value).__name__} like the default {value!r} ({text})'
            raise ConfigError(f'parameter {name}: value {got!r} {why}') from None

    def _config(self, overrides: dict | None = None) -> Config:
        flat = {n: _plain(self.get_parameter(n).value) for n in self._names
                if n not in NODE_ONLY}
        for k, v in (overrides or {}).items():
            if k in flat:
                flat[k] = _plain(v)
        return Config(_nest(flat), 'setup_planner parameters')

    def _check_parameters(self, params: list[Parameter]) -> SetParametersResult:
        changes = {}
        for p in params:
            if p.name in STARTUP_ONLY and self.executor is not None:
                return SetParametersResult(successful=False,
                                           reason=f'{p.name} is read at start-up only')
            changes[p.name] = p.value
        try:
            check_planner_config(self._config(changes), self.cell, self.tool_speed)
        except (ConfigError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        with self._lock:
            if any(n not in NODE_ONLY for n in changes):
                self._planner = None                  # rebuilt (and resampled) at next plan
        return SetParametersResult(successful=True)

    def _load_mesh(self):
        try:
            return node_part_mesh(self.get_parameter('part_folder').value,
                                  self.get_parameter('mesh_file').value,
                                  self.get_parameter('part').value)
        except (MeshError, ValueError, TypeError) as exc:
            raise ConfigError(f'setup_planner: cannot load the part: {exc}') from None

    def _get_planner(self) -> SetupPlanner:
        with self._lock:
            if self._planner is None:
                planner = setup_planner(self._config(), self.cell, self.tool_speed)
                planner.cancelled = self._closing.is_set
                planner.executor = self._get_executor()
                if planner.settings.confirm_collision:     # the cell's collision model
                    planner.contact_check = self._contact_check()
                self._planner = planner
            return self._planner

    def _get_executor(self) -> CandidateExecutor:
        """The candidate executor of ``executor.*``, kept across plans (a pool's workers
        start once); remade when those parameters changed. Called under ``_lock``."""
        settings = executor_settings_from_config(self._config())
        if self._executor is None or settings != self._executor_settings:
            if self._executor is not None:
                self._executor.close()
            self._executor = make_executor(settings)
            self._executor_settings = settings
            self.get_logger().info(f'candidate setups evaluated by {self._executor.describe()}')
        return self._executor

    def shutdown(self) -> None:
        """Stop the executor's workers (run_node calls this after the last callback)."""
        if self._executor is not None:
            self._executor.close()
            self._executor = None

    def _contact_check(self):
        """The exact check's collision test (core/setups/setup_planning.make_contact_check) on the
        cell's collision model with this part on the holder at cell.yaml's grasp."""
        from cleaning_cell.configured import (  # noqa: PLC0415
            grasp_from_config,
            load_robot,
        )
        from cleaning_cell.inprocess import CONTACT_MARGIN  # noqa: PLC0415
        from cleaning_cell.settings.motion import cell_collision  # noqa: PLC0415

        grasp = grasp_from_config(self.cell)
        collision = cell_collision(self.cell, self.mesh.vertices, self.mesh.faces, grasp)
        return make_contact_check(load_robot('holder', self.cell), grasp, collision,
                                  CONTACT_MARGIN)

    def interrupt(self) -> None:
        """The node is stopping: a plan call in progress ends within one evaluation."""
        self._closing.set()

    # ------------------------------------------------------------------ inputs
    def on_stain(self, msg: PointCloud2) -> None:
        try:
            f = conv.fields_from_pointcloud2(msg, ['triangle_id', 'passes', 'area'])
            ids = f['triangle_id'].astype(np.int64)
            order = np.argsort(ids, kind='stable')
            ids, passes = ids[order], f['passes'].astype(np.int64)[order]
            areas = f['area'].astype(np.float64)[order]
            keep = passes > 0
            part = Part(self.mesh, ids[keep], passes[keep], areas[keep])
        except (ValueError, KeyError) as exc:
            dropped = ' (the previous map is dropped: plan waits for a valid one)' \
                if self._stain is not None else ''
            with self._lock:                       # never plan on a stale map unannounced
                self._stain, self._stain_msg = None, None
                self._stain_error = f'the last stain/patches was rejected: {exc}'
            self.get_logger().error(f'stain/patches rejected: {exc}{dropped}')
            self._status('error', 'error', f'stain/patches rejected: {exc}{dropped}')
            return
        with self._lock:
            self._stain, self._stain_msg = part, msg
            self._stain_error = ''
        self._publish_stain_markers(part, msg.header.stamp)
        line = (f'stain map: {part.patch_ids.size} triangles need passes, '
                f'{part.areas.sum() * 1e4:.1f} cm^2')
        self.get_logger().info(line)
        self._status('idle', 'ok', f'{line}; ready to plan (setup_planner/plan)')
        if self.get_parameter('plan_on_stain').value:
            threading.Thread(target=self._plan_and_publish, daemon=True).start()

    def on_part_pose(self, msg: PoseStamped) -> None:
        try:
            self._part_pose = conv.matrix_from_pose(msg.pose)
        except ValueError as exc:
            self.get_logger().error(f'part/pose rejected: {exc}')

    # ------------------------------------------------------------------ planning
    def on_plan(self, request: Trigger.Request, response: Trigger.Response
                ) -> Trigger.Response:
        response.success, response.message = self._plan_and_publish()
        return response

    def _plan_and_publish(self) -> tuple[bool, str]:
        with self._plan_lock:
            return self._plan_locked()

    def _plan_locked(self) -> tuple[bool, str]:
        with self._lock:
            part, error = self._stain, self._stain_error
        if part is None:
            if error:
                return False, f'no valid stain map: {error}; send a valid stain/patches'
            return False, 'no stain map yet (stain/patches)'
        self._status('planning', 'ok', f'planning {part.patch_ids.size} triangles')
        t0 = time.perf_counter()
        try:
            plan = self._get_planner().plan(part)
        except PlanCancelledError:
            return False, 'planning cancelled: the node is shutting down'
        except (ConfigError, ValueError) as exc:
            self._status('error', 'error', f'planning failed: {exc}')
            return False, f'planning failed: {exc}'
        except Exception as exc:  # keep serving; say what it was
            self.get_logger().error(f'planning failed unexpectedly: {exc!r}')
            self._status('error', 'error', f'internal error: {exc!r}')
            return False, f'internal error: {exc!r}'
        elapsed = time.perf_counter() - t0
        self._plan = plan
        stamp = self.get_clock().now().to_msg()
        self._plan_stamp = (stamp.sec, stamp.nanosec)
        self.pub_setups.publish(conv.pose_array_from_matrices(list(plan.poses), 'world', stamp))
        self.pub_assign.publish(self._assignment_msg(part, plan, stamp))
        self.pub_markers.publish(self._markers(part, plan, stamp))
        self._publish_stain_markers(part, stamp)
        level = 'warn' if plan.uncoverable.size else 'ok'
        message = f'{plan.summary()} in {elapsed:.1f} s'
        self._status('planned', level, message, plan, part, elapsed)
        self.get_logger().info(f'plan: {message}')
        return True, message

    def on_refuted(self, msg: PointCloud2) -> None:
        """``plan/refuted`` (trajectory generator): triangles a setup of the last plan has no
        contact path over; the next plan gives them to another setup (SetupPlanner.refute)."""
        try:
            f = conv.fields_from_pointcloud2(msg, ['triangle_id', 'setup_index'])
        except (KeyError, ValueError) as exc:
            self.get_logger().error(f'plan/refuted rejected: {exc}')
            return
        with self._plan_lock:
            if (msg.header.stamp.sec, msg.header.stamp.nanosec) != self._plan_stamp:
                self.get_logger().warn('plan/refuted names a plan other than the last one; '
                                       'ignored')
                return
            ids = np.asarray(f['triangle_id'], np.int64)
            ks = np.asarray(f['setup_index'], np.int64)
            n = 0
            for k in np.unique(ks).tolist():
                try:
                    n += self._get_planner().refute(int(k), ids[ks == k])
                except ValueError as exc:
                    self.get_logger().error(f'plan/refuted rejected: {exc}')
                    return
        self.get_logger().info(f'plan/refuted: {ids.size} triangles of setup(s) '
                               f'{sorted(set(ks.tolist()))} left out of their setup '
                               f'({n} pairs removed)')

    def _assignment_msg(self, part: Part, plan: SetupPlan, stamp) -> PointCloud2:
        centroids = np.asarray(self.mesh.face_centroids)[part.patch_ids]
        return conv.pointcloud2_from_fields({
            'x': centroids[:, 0].astype(np.float32), 'y': centroids[:, 1].astype(np.float32),
            'z': centroids[:, 2].astype(np.float32),
            'triangle_id': part.patch_ids.astype(np.uint32),
            'setup_index': plan.assignment.astype(np.int32),
            'passes': np.clip(part.passes, 0, 255).astype(np.uint8)}, 'part', stamp)

    def _markers(self, part: Part, plan: SetupPlan, stamp) -> MarkerArray:
        out = MarkerArray(markers=[Marker(action=Marker.DELETEALL)])
        T = self._part_pose if self._part_pose is not None else (
            plan.poses[0] if plan.n_setups else np.eye(4))
        tri = np.asarray(self.mesh.vertices)[np.asarray(self.mesh.faces)[part.patch_ids]]
        tri = tri @ T[:3, :3].T + T[:3, 3]                    # (P, 3, 3) in world
        groups = [(k, plan.assignment == k) for k in range(plan.n_setups)]
        groups.append((-1, plan.assignment < 0))
        for k, sel in groups:
            if not sel.any():
                continue
            m = Marker(ns='stain' if k >= 0 else 'uncoverable', id=max(k, 0),
                       type=Marker.TRIANGLE_LIST, action=Marker.ADD)
            m.header.frame_id, m.header.stamp = 'world', stamp
            m.pose.orientation.w = 1.0
            m.scale.x = m.scale.y = m.scale.z = 1.0
            r, g, b = PALETTE[k % len(PALETTE)] if k >= 0 else (0.1, 0.1, 0.1)
            m.color = ColorRGBA(r=r, g=g, b=b, a=1.0)
            m.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
                        for p in tri[sel].reshape(-1, 3)]
            out.markers.append(m)
        for k in range(plan.n_setups):
            r, g, b = PALETTE[k % len(PALETTE)]
            arrow = Marker(ns='setups', id=k, type=Marker.ARROW, action=Marker.ADD)
            arrow.header.frame_id, arrow.header.stamp = 'world', stamp
            arrow.pose = conv.pose_from_matrix(plan.poses[k])
            arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.15, 0.015, 0.015
            arrow.color = ColorRGBA(r=r, g=g, b=b, a=1.0)
            label = Marker(ns='setup_labels', id=k, type=Marker.TEXT_VIEW_FACING,
                           action=Marker.ADD, text=f'setup {k + 1}: {int(plan.passes[k])} '
                                                    f'pass{"es" if plan.passes[k] > 1 else ""}')
            label.header.frame_id, label.header.stamp = 'world', stamp
            label.pose = conv.pose_from_matrix(plan.poses[k])
            label.pose.position.z += 0.08
            label.scale.z = 0.04
            label.color = ColorRGBA(r=r, g=g, b=b, a=1.0)
            out.markers += [arrow, label]
        return out

    def _publish_stain_markers(self, part: Part, stamp) -> None:
        """stain/markers: the stain map in world (at the last part/pose) coloured by passes
        left: 1 yellow, 2 orange, 3+ red (RViz places it: no TF needed)."""
        T = self._part_pose
        if T is None:
            return
        try:
            tri = np.asarray(self.mesh.vertices)[np.asarray(self.mesh.faces)[part.patch_ids]]
            tri = tri @ T[:3, :3].T + T[:3, 3]
            self.pub_stain_markers.publish(MarkerArray(markers=[
                Marker(ns='stain_passes', id=0, action=Marker.DELETEALL),
                self._passes_marker(part, T, tri, stamp)]))
        except (ValueError, IndexError) as exc:
            self.get_logger().error(f'stain/markers not published: {exc}')

    def _passes_marker(self, part: Part, T: np.ndarray, tri: np.ndarray, stamp) -> Marker:
        """ns 'stain_passes': the stain triangles in world coloured by passes left, 0.5 mm
        off the surface (over plan/markers' 'stain' by setup when both are shown)."""
        m = Marker(ns='stain_passes', id=0, type=Marker.TRIANGLE_LIST, action=Marker.ADD)
        m.header.frame_id, m.header.stamp = 'world', stamp
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = 1.0
        m.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
        n = np.asarray(self.mesh.face_normals)[part.patch_ids] @ T[:3, :3].T
        pts = (tri + 5e-4 * n[:, None, :]).reshape(-1, 3)
        lut = [ColorRGBA(r=0.78, g=0.78, b=0.77, a=1.0), ColorRGBA(r=0.95, g=0.79, b=0.3, a=1.0),
               ColorRGBA(r=0.92, g=0.49, b=0.16, a=1.0), ColorRGBA(r=0.77, g=0.16, b=0.16, a=1.0)]
        m.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in pts]
        m.colors = [lut[min(int(p), 3)] for p in np.repeat(np.asarray(part.passes), 3)]
        return m

    def _status(self, phase: str, level: str, message: str, plan: SetupPlan | None = None,
                part: Part | None = None, elapsed: float = 0.0) -> None:
        values: dict[str, object] = {'phase': phase}
        if plan is not None and part is not None:
            unc = part.patch_ids[plan.uncoverable]
            values.update({
                'setup': f'0/{plan.n_setups}', 'pass': '0',
                'stain_area_left_m2': float(part.areas.sum()),
                'uncoverable': ','.join(str(int(i)) for i in unc),
                'uncoverable_count': int(unc.size),
                'uncoverable_area_m2': float(plan.uncoverable_area),
                'setups': plan.n_setups, 'cost_s': float(plan.cost),
                'solver': plan.solver, 'proved_optimal': plan.proved, 'gap': float(plan.gap),
                'n_candidates': plan.n_candidates, 'n_rfc': plan.n_rfc,
                'n_expansions': plan.n_expansions, 'plan_time_s': float(elapsed)})
        self.pub_status.publish(conv.diagnostic_status('setup_planner', level, message,
                                                       values))


def main(args: list[str] | None = None) -> None:
    """Run the node until SIGINT or SIGTERM (exit 0); bad start-up input: one line on
    stderr, exit 2 (nodes/node_main.py)."""
    run_node('setup_planner', SetupPlannerNode, threads=3, args=args)


if __name__ == '__main__':
    main()
