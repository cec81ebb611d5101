"""cell_manager: the job's coordinator on the graph. ``cell_manager/start_job`` runs the one job
sequencer (core/job/sequencer.py) over DDS clients of the other nodes: ``perception/observe``
(then ``stain/patches``, ``cleaning/performance``, ``part/pose``), ``setup_planner/plan`` (then
``plan/setups``, ``plan/assignment``, ``setup_planner/status``), ``trajectory/execute`` ->
``trajectory/result`` (park, present a setup, run a pass), ``driver/stop``. ``cell/status``
(latched) says at every step where the job is. The job state goes to ``job_folder/state.json``
after every step (atomically); a restarted cell_manager with the same folder resumes the job
(it re-observes first) when ``resume`` is true.

A node that restarts under the job does not end it: a perception or setup_planner call whose
node died (a new instance of it appeared, or it left the graph) is sent again once the node is
back (up to ``restart_timeout`` s); a trajectory request is re-sent to a restarted generator
(same request id: answered, never run twice); after the driver's loss the job waits for
``driver/status`` again before the interrupted step runs again.

Evaluation only: with ``record_ground_truth`` the sim's ``ground_truth/stain`` is recorded
beside each observation for the report; the sequencer never reads it.
"""
from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray, PoseStamped
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from cleaning_cell import conversions as cv
from cleaning_cell.config import ConfigError, load_config
from cleaning_cell.configured import demo_part_name
from cleaning_cell.core.geometry.transforms import rotation_angle
from cleaning_cell.core.job.sequencer import (
    JobError,
    JobSequencer,
    JobSettings,
    JobStore,
    PlanSummary,
    Seen,
)
from cleaning_cell.inprocess import part_views
from cleaning_cell.nodes.node_main import run_node
from cleaning_cell.qos import COMMAND, LATCHED, SENSOR
from cleaning_cell.settings.params import adjuster_from_config
from cleaning_cell.settings.paths import process_from_config

REQUEST_SCHEMA = 'cleaning_cell/trajectory_request'
#: s between re-sends of a trajectory request not yet acknowledged (a request published while
#: discovery still matches the generator's reader can be lost; a duplicate is answered, not run)
RESEND_PERIOD = 0.5
QUERY_PERIOD = 5.0     # s between queries of an acknowledged request still running


class JobInterruptedError(Exception):
    """The coordinator is shutting down (SIGINT): the job stops where it is, not finished, and
    resumes from the job folder when the coordinator starts again."""


def stamp_ns(msg) -> int:
    """A stamped message's header stamp, ns."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


class Latest:
    """The latest message of a topic and how many arrived, with a wait for the next one."""

    def __init__(self, cond: threading.Condition, closing: threading.Event | None = None):
        self.cond, self.msg, self.count = cond, None, 0
        self.closing = closing

    def __call__(self, msg) -> None:
        with self.cond:
            self.msg, self.count = msg, self.count + 1
            self.cond.notify_all()

    def wait_after(self, count: int, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        with self.cond:
            while self.count <= count:
                if self.closing is not None and self.closing.is_set():
                    raise JobInterruptedError(f'shutting down while waiting for {what}')
                left = deadline - time.monotonic()
                if left <= 0:
                    raise JobError(f'no {what} within {timeout:g} s')
                self.cond.wait(min(left, 0.2))
            return self.msg


class DdsCell:
    """The JobCell port over DDS, on ``node`` (calls block in the job's thread)."""

    def __init__(self, node: Node, group):
        self.node = node
        self.cond = threading.Condition()
        self.closing = threading.Event()        # the node shuts down: every wait ends
        self.patches, self.perf, self.pose = (Latest(self.cond, self.closing) for _ in range(3))
        self.setups, self.assign, self.planner_status = (Latest(self.cond, self.closing)
                                                         for _ in range(3))
        self.gt_stain, self.gt_pose = Latest(self.cond), Latest(self.cond)
        self._seen_pose: np.ndarray | None = None     # (4, 4) the last part/pose observed
        self._observe_started: int | None = None     # ns (ROS clock), the last observe call
        self.results: dict[str, dict] = {}
        self.abort = threading.Event()
        for topic, typ, cb in (('stain/patches', PointCloud2, self.patches),
                               ('cleaning/performance', DiagnosticStatus, self.perf),
                               ('part/pose', PoseStamped, self.pose),
                               ('plan/setups', PoseArray, self.setups),
                               ('plan/assignment', PointCloud2, self.assign),
                               ('setup_planner/status', DiagnosticStatus, self.planner_status),
                               ('ground_truth/stain', PointCloud2, self.gt_stain),
                               ('ground_truth/part_pose', PoseStamped, self.gt_pose)):
            node.create_subscription(typ, topic, cb, LATCHED, callback_group=group)
        node.create_subscription(String, 'trajectory/result', self._on_result, COMMAND,
                                 callback_group=group)
        self.driver_status = Latest(self.cond)
        node.create_subscription(DiagnosticArray, 'driver/status', self.driver_status, SENSOR,
                                 callback_group=group)
        self.pub_execute = node.create_publisher(String, 'trajectory/execute', COMMAND)
        self.observe_client = node.create_client(Trigger, 'perception/observe',
                                                 callback_group=group)
        self.plan_client = node.create_client(Trigger, 'setup_planner/plan',
                                              callback_group=group)
        self.cancel_client = node.create_client(Trigger, 'trajectory_generator/cancel',
                                                callback_group=group)
        self.stop_client = node.create_client(Trigger, 'driver/stop', callback_group=group)
        self.gt_client = node.create_client(Trigger, 'ground_truth/publish',
                                            callback_group=group)
        self.request_timeout = 900.0
        self.service_timeout = 60.0
        self.restart_timeout = 60.0       # s to wait for a node that died under a call
        self._seen_ids: np.ndarray | None = None      # stained triangles of the last observe
        self._seen_map: tuple[dict, dict] = ({}, {})  # its {id: passes}, {id: area}
        self._assignment: dict | None = None          # the last plan's per-triangle fields

    # ------------------------------------------------------------------ plumbing
    def _on_result(self, msg: String) -> None:
        try:
            doc = json.loads(msg.data)
        except ValueError:
            return
        rid = str(doc.get('request_id', ''))
        with self.cond:
            if doc.get('outcome') == 'accepted' and rid in self.results:
                return                          # a late ack never hides the final result
            self.results[rid] = doc
            self.cond.notify_all()

    def call(self, client, what: str, timeout: float) -> Trigger.Response:
        if not self._wait_service(client, min(timeout, 30.0), what):
            raise JobError(f'{what} is not available (is its node running?)')
        done = threading.Event()
        future = client.call_async(Trigger.Request())
        future.add_done_callback(lambda _f: done.set())
        end = time.monotonic() + timeout
        while not done.wait(0.2):
            self._check_closing(what)
            if time.monotonic() > end:
                future.cancel()
                raise JobError(f'{what} did not answer within {timeout:g} s')
        return future.result()

    def _wait_service(self, client, timeout: float, what: str) -> bool:
        """``client.wait_for_service`` in short steps, so that a shutdown ends the wait."""
        end = time.monotonic() + timeout
        while not client.wait_for_service(timeout_sec=0.2):
            self._check_closing(what)
            if time.monotonic() > end:
                return False
        return True

    def _check_closing(self, what: str) -> None:
        if self.closing.is_set():
            raise JobInterruptedError(f'shutting down during {what}')

    def _instances(self, topic: str, node_name: str, subscribers: bool = False) -> set:
        """Endpoint ids of ``node_name``'s publishers (subscriptions) on ``topic``: a new id is
        a new instance of the node (a killed node stays in the graph until its lease ends)."""
        get = (self.node.get_subscriptions_info_by_topic if subscribers
               else self.node.get_publishers_info_by_topic)
        return {tuple(i.endpoint_gid) for i in get(self.node.resolve_topic_name(topic))
                if i.node_name == node_name}

    def call_node(self, client, what: str, timeout: float, node_name: str, topic: str,
                  transient: tuple[str, ...] = (), prepare: Callable[[], object] | None = None
                  ) -> tuple[Trigger.Response, object]:
        """``call`` that survives the node's restart: when a new instance of ``node_name``
        appears on ``topic`` (its publisher) during the call, or the node's instances are all
        gone, the call is sent again once the service is back, for up to ``restart_timeout`` s.
        A failure answered by a just restarted instance, or one starting with a ``transient``
        message, is also tried again within that time; any other failure is returned.
        ``prepare()`` runs before each attempt; returns (the response, what prepare returned).
        """
        known = self._instances(topic, node_name)
        until = None                                    # restart deadline, once one happened
        fresh_failures = 0
        while True:
            self._check_closing(what)
            if self.abort.is_set():
                raise JobError('aborted')
            wait = self.restart_timeout if until is not None else min(timeout, 30.0)
            if not self._wait_service(client, wait, what):
                raise JobError(f'{what} is not available (is its node running?)')
            before = self._instances(topic, node_name)
            prepared = prepare() if prepare is not None else None
            done = threading.Event()
            future = client.call_async(Trigger.Request())
            future.add_done_callback(lambda _f, d=done: d.set())
            end, lost = time.monotonic() + timeout, ''
            while not done.wait(0.2):
                now_ids = self._instances(topic, node_name)
                if now_ids - before:
                    lost = f'{node_name} restarted during the call'
                elif before and not now_ids:
                    lost = f'{node_name} left the graph during the call'
                if lost or time.monotonic() > end or self.abort.is_set() \
                        or self.closing.is_set():
                    break
            if not done.is_set():
                future.cancel()
                self._check_closing(what)
                if self.abort.is_set():
                    raise JobError('aborted')
                if not lost:
                    raise JobError(f'{what} did not answer within {timeout:g} s')
            res = future.result() if done.is_set() else None
            fresh = bool(known and self._instances(topic, node_name) - known)
            if res is not None and fresh and not res.success:
                fresh_failures += 1
                fresh = fresh_failures <= 2             # then it is a real refusal
            if res is not None and (res.success or not (
                    fresh or res.message.startswith(transient))):
                return res, prepared
            until = until if until is not None else time.monotonic() + self.restart_timeout
            why = lost or f'{"a restarted " if fresh else ""}{node_name} answered ' \
                          f'{res.message!r}'
            if time.monotonic() > until:
                raise JobError(f'{what}: {why}; not back within {self.restart_timeout:g} s')
            self.node.get_logger().warn(f'{what}: {why}: calling again')
            self._settle(client, topic, node_name, until)

    def _settle(self, client, topic: str, node_name: str, until: float) -> None:
        """Wait until every instance of the node on ``topic`` also offers the service (the
        new one is matched), and a little more."""
        service = client.service_name
        while time.monotonic() < until and not self.abort.is_set():
            self._check_closing(service)
            n = len(self._instances(topic, node_name))
            if n and self.node.count_services(service) >= n:
                break
            time.sleep(0.2)
        time.sleep(1.0)

    def wait_driver(self) -> bool:
        """After the driver's loss: True once ``driver/status`` arrives again (within
        ``restart_timeout`` s)."""
        with self.cond:
            n = self.driver_status.count
        try:
            self.driver_status.wait_after(n, self.restart_timeout, 'driver/status')
        except JobError:
            return False
        time.sleep(1.0)              # its joint states reach the generator
        return True

    def execute(self, doc: dict, request_id: str) -> dict:
        """Send a trajectory request until it is acknowledged, then wait for its final result
        (re-sent when the trajectory generator restarted meanwhile: a new instance of it
        appeared, or it had none; and while it has no plan yet, for ``restart_timeout`` s)."""
        doc = {'schema': REQUEST_SCHEMA, 'version': 1, 'request_id': request_id, **doc}
        text = String(data=json.dumps(doc))
        deadline = time.monotonic() + self.request_timeout
        sent_at, acked = 0.0, False
        gens = self._instances('trajectory/execute', 'trajectory_generator', True)
        no_plan_until = None
        while True:
            self._check_closing(f'trajectory request {request_id}')
            if self.abort.is_set():
                raise JobError('aborted')
            now = time.monotonic()
            n_gen = self.pub_execute.get_subscription_count()
            ids = self._instances('trajectory/execute', 'trajectory_generator', True)
            if ids - gens:                     # a restarted generator: it needs the request
                self.node.get_logger().warn(f'request {request_id}: the trajectory generator '
                                            f'restarted: sending it again')
                with self.cond:
                    self.results.pop(request_id, None)
                acked, sent_at = False, 0.0
            gens = ids
            if n_gen == 0:
                acked = False                  # the generator is gone: re-send when it's back
            elif ((not acked and now - sent_at > RESEND_PERIOD)
                  or (acked and now - sent_at > QUERY_PERIOD)):
                # unacknowledged: re-send; acknowledged: ask again now and then, a final result
                # lost on the way is then published again (a known id is answered, not re-run)
                self.pub_execute.publish(text)
                sent_at = now
            with self.cond:
                res = self.results.get(request_id)
                reason = str(res.get('reason', '')) if res is not None else ''
                if res is not None and res.get('outcome') == 'accepted':
                    acked = True
                elif res is not None and reason.startswith('busy with'):
                    self.results.pop(request_id)     # an earlier request still runs: wait
                    acked = False
                elif (res is not None and reason.startswith('no plan yet')
                      and (no_plan_until is None or now < no_plan_until)):
                    self.results.pop(request_id)     # a restarted generator: the plan comes
                    acked = False                    # (latched) soon
                    no_plan_until = no_plan_until or now + self.restart_timeout
                elif res is not None:
                    return self.results.pop(request_id)
                if now > deadline:
                    raise JobError(f'no result for trajectory request {request_id} within '
                                   f'{self.request_timeout:g} s')
                self.cond.wait(0.1)

    # ------------------------------------------------------------------ JobCell
    def park(self, request_id: str, view: int = 0) -> list[dict]:
        return self._commands(self.execute({'action': 'park', 'view': view}, request_id),
                              'park')

    @staticmethod
    def _commands(res: dict, kind: str) -> list[dict]:
        """A request's command records; a failure without any as one record (its reason)."""
        cmds = res.get('commands', [])
        if res.get('outcome') != 'succeeded' and not cmds:
            cmds = [{'kind': kind, 'outcome': res.get('outcome'),
                     'reason': res.get('reason', '')}]
        return cmds

    def observe(self) -> Seen:
        def counts():
            with self.cond:
                return self.patches.count, self.perf.count, self.pose.count
        self._observe_started = self.node.get_clock().now().nanoseconds
        res, n = self.call_node(self.observe_client, 'perception/observe', self.service_timeout,
                                'perception', 'part/pose', prepare=counts)
        if not res.success:
            raise JobError(res.message)
        patches = self.patches.wait_after(n[0], 10.0, 'stain/patches after observe')
        perf = self.perf.wait_after(n[1], 10.0, 'cleaning/performance after observe')
        pose = self.pose.wait_after(n[2], 10.0, 'part/pose after observe')
        f = cv.fields_from_pointcloud2(patches, ['triangle_id', 'passes', 'area'])
        stained = f['passes'] > 0
        values = cv.values_from_diagnostic(perf)
        area = float(np.asarray(f['area'], float)[stained].sum())
        self._seen_ids = np.sort(np.asarray(f['triangle_id'], np.int64)[stained])
        tid = np.asarray(f['triangle_id'], np.int64)
        self._seen_map = ({int(i): int(p) for i, p in zip(tid, f['passes'], strict=True)
                           if p > 0},
                          {int(i): float(a) for i, a in zip(tid, f['area'], strict=True)})
        self._seen_pose = cv.matrix_from_pose(pose.pose)
        return Seen(int(stained.sum()), area, float(values.get('C_p', values.get('c_p', 0.0))),
                    cv.matrix_from_pose(pose.pose).tolist(), res.message)

    def plan(self, executed: list[int]) -> PlanSummary:
        def counts():
            with self.cond:
                return self.setups.count, self.assign.count, self.planner_status.count
        t0 = time.monotonic()
        until = t0 + self.restart_timeout
        while True:
            # 'no stain map yet': a restarted planner whose (latched) stain map is on its way
            res, n = self.call_node(self.plan_client, 'setup_planner/plan',
                                    self.request_timeout, 'setup_planner',
                                    'setup_planner/status', ('no stain map yet',), counts)
            if not res.success:
                raise JobError(res.message)
            self.setups.wait_after(n[0], 10.0, 'plan/setups after plan')
            assign = self.assign.wait_after(n[1], 10.0, 'plan/assignment after plan')
            f = cv.fields_from_pointcloud2(assign, ['triangle_id', 'setup_index', 'passes'])
            ids = np.sort(np.asarray(f['triangle_id'], np.int64))
            if (self._seen_ids is None or np.array_equal(ids, self._seen_ids)
                    or time.monotonic() > until):
                break
            self.node.get_logger().warn(      # it planned an earlier stain map: plan again
                f'setup_planner planned {ids.size} triangles, the last observation saw '
                f'{self._seen_ids.size}: its stain map is not the latest yet; planning again')
            time.sleep(1.0)
        k, passes = np.asarray(f['setup_index']), np.asarray(f['passes'])
        self._assignment = {'ids': np.asarray(f['triangle_id'], np.int64), 'setup': k,
                            'passes': passes}
        n_setups = int(k.max()) + 1 if k.size and k.max() >= 0 else 0
        status = {}
        try:
            status = cv.values_from_diagnostic(self.planner_status.wait_after(
                n[2], 5.0, 'setup_planner/status after plan'))
        except JobError:
            pass
        return PlanSummary([int(passes[k == j].max()) for j in range(n_setups)],
                           [int((k == j).sum()) for j in range(n_setups)],
                           int((k < 0).sum()), float(status.get('uncoverable_area_m2', 0.0)),
                           float(status.get('cost_s', 0.0)), res.message,
                           time.monotonic() - t0)

    def present(self, setup_index: int, request_id: str) -> list[dict]:
        res = self.execute({'action': 'present', 'setup_index': setup_index}, request_id)
        cmds = res.get('commands', [])
        if res.get('outcome') != 'succeeded' and not cmds:
            cmds = [{'kind': 'holder', 'outcome': res.get('outcome'),
                     'reason': res.get('reason', '')}]
        return cmds

    def stain_map(self) -> tuple[dict, dict]:
        """({triangle id: passes > 0}, {triangle id: area m^2}) of the last observation."""
        return self._seen_map

    def pass_region(self, setup_index: int, pass_number: int) -> np.ndarray:
        """Triangle ids pass ``pass_number`` of setup ``setup_index`` targets (the last
        plan/assignment: the setup's triangles needing at least that many passes)."""
        a = self._assignment
        if a is None:
            return np.zeros(0, np.int64)
        return np.sort(a['ids'][(a['setup'] == setup_index) & (a['passes'] >= pass_number)])

    def run_pass(self, setup_index: int, pass_number: int, request_id: str,
                 process: dict | None = None) -> dict:
        doc = {'action': 'pass', 'setup_index': setup_index, 'pass': pass_number}
        if process is not None:          # the job's adjustment (§X): this pass's parameters
            doc['process'] = process
        res = self.execute(doc, request_id)
        plan = res.get('plan') or {}
        cmds = res.get('commands', [])
        return {'setup_index': setup_index, 'pass_number': pass_number,
                'outcome': res.get('outcome'), 'reason': res.get('reason', ''),
                'commands': cmds, 'duration': res.get('duration', 0.0),
                'contact_time': sum(c.get('contact_time', 0.0) for c in cmds),
                'peak_force': max([c.get('peak_force', 0.0) for c in cmds] or [0.0]),
                'n_targets': plan.get('target_patches', 0),
                'coverage': plan.get('coverage', float('nan')),
                'segments': plan.get('contact_segments', 0),
                'planning_time': plan.get('planning_time', 0.0),
                'free_planning_time': sum(c.get('planning_time', 0.0) for c in cmds)}

    def evaluate(self, timeout: float = 5.0) -> dict:
        """Evaluation only: the sim's ground-truth stain (triangles with >= half a layer),
        from a message stamped after the last observation started: when the latest is older,
        the sim is asked to publish it again (``ground_truth/publish``) and up to ``timeout`` s
        are given for it; else the latest is taken and how old it is recorded as
        ``ground_truth_stale_s``."""
        since = self._observe_started
        deadline = time.monotonic() + timeout
        with self.cond:
            if self.gt_stain.msg is None:         # no simulator: no ground truth
                return {}
            fresh = since is None or stamp_ns(self.gt_stain.msg) >= since
        if not fresh and self.gt_client.service_is_ready():
            self.gt_client.call_async(Trigger.Request())
        with self.cond:
            while (not fresh and time.monotonic() < deadline
                   and stamp_ns(self.gt_stain.msg) < since):
                self.cond.wait(0.1)
            msg = self.gt_stain.msg
        out_of_date = (since - stamp_ns(msg)) * 1e-9 if since is not None else 0.0
        f = cv.fields_from_pointcloud2(msg, ['triangle_id', 'passes'])
        out = {'ground_truth_passes': np.asarray(f['passes'], float)}
        if out_of_date > 0:
            out['ground_truth_stale_s'] = round(out_of_date, 3)
        true_pose = self.gt_pose.msg
        if true_pose is not None and self._seen_pose is not None:
            T_true, T_seen = cv.matrix_from_pose(true_pose.pose), self._seen_pose
            out['pose_error_mm'] = float(np.linalg.norm(T_seen[:3, 3] - T_true[:3, 3]) * 1000)
            out['pose_error_deg'] = float(np.degrees(rotation_angle(T_seen[:3, :3],
                                                                    T_true[:3, :3])))
        return out


class CellManager(Node):
    """The coordinator: start_job / abort_job, cell/status, the job folder."""

    def __init__(self) -> None:
        super().__init__('cell_manager')
        d = ParameterDescriptor
        self.declare_parameter('part', '', d(description='part name (for the record)',
                                             read_only=True))
        self.declare_parameter('rounds', 3, d(
            description='observe-plan-clean rounds before the final observation',
            integer_range=[IntegerRange(from_value=0, to_value=100, step=1)]))
        self.declare_parameter('stop_area_cm2', 0.0, d(
            description='stop when perception sees at most this much stain, cm^2',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1e4)]))
        self.declare_parameter('time_budget', 0.0, d(
            description='s: start no pass after this (0 = none)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1e6)]))
        self.declare_parameter('views', 0, d(
            description='observation views per observation (0: the part\'s parts.yaml '
                        'observation_views, default 1)',
            integer_range=[IntegerRange(from_value=0, to_value=20, step=1)]))
        self.declare_parameter('job_folder', 'report/job', d(
            description='the job state (state.json) goes here after every step',
            read_only=True))
        self.declare_parameter('resume', True, d(
            description='start_job goes on with an unfinished job found in job_folder'))
        self.declare_parameter('auto_start', False, d(
            description='start (or resume) the job as soon as the node is up', read_only=True))
        self.declare_parameter('record_ground_truth', True, d(
            description='evaluation only: record ground_truth/stain beside each observation'))
        self.declare_parameter('restart_timeout', 60.0, d(
            description='s to wait for a node that died under a call (perception, '
                        'setup_planner, the driver) to come back before the job stops',
            floating_point_range=[FloatingPointRange(from_value=1.0, to_value=3600.0)]))
        self.declare_parameter('process_file', '', d(
            description='the process parameters YAML the job runs with (give the trajectory '
                        'generator the same; e.g. learn_parameters\' learned_process.yaml); '
                        'checked at start and logged with the job; default config/process.yaml',
            read_only=True))
        self.declare_parameter('adjust_band_sigma', 0.0, d(
            description='adjustment during the job (§X, with a learned process_file): a pass '
                        'whose C_p is outside the GP prediction\'s mean +- this many sigma '
                        're-selects the next pass\'s parameters (0: the file\'s, default 2)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=100.0)],
            read_only=True))
        self.process_file = self.get_parameter('process_file').value or 'process.yaml'
        proc_cfg = load_config(self.process_file)
        self.process = process_from_config(proc_cfg)
        self._proc_cfg = proc_cfg
        # checked at start (a malformed campaign is bad input); built afresh for every job
        self.adjustment_note = adjuster_from_config(
            proc_cfg, self.get_parameter('adjust_band_sigma').value or None)[1]
        group = ReentrantCallbackGroup()
        self.cell = DdsCell(self, group)
        self.pub_status = self.create_publisher(DiagnosticStatus, 'cell/status', LATCHED)
        self.create_service(Trigger, 'cell_manager/start_job', self.on_start,
                            callback_group=group)
        self.create_service(Trigger, 'cell_manager/abort_job', self.on_abort,
                            callback_group=group)
        self._thread: threading.Thread | None = None
        self.sequencer: JobSequencer | None = None
        self.store = JobStore(self.get_parameter('job_folder').value)
        self.status({'phase': 'idle'}, 'ready: call cell_manager/start_job')
        if self.get_parameter('auto_start').value:
            self._start()

    def status(self, values: dict, message: str = '') -> None:
        level = 'error' if 'refused' in str(values.get('end_reason', '')) else 'ok'
        if not message:
            message = (f'{values.get("phase")}: round {values.get("round")}'
                       + (f', setup {values["setup"]}' if values.get('setup') else '')
                       + (f', pass {values["pass"]}' if values.get('pass') else '')
                       + (f'; {values["end_reason"]}' if values.get('end_reason') else ''))
        self.pub_status.publish(cv.diagnostic_status('cell_manager', level, message, values))

    def _evaluate(self) -> dict:
        if not self.get_parameter('record_ground_truth').value:
            return {}
        ev = self.cell.evaluate()
        if 'ground_truth_passes' in ev:
            p = ev.pop('ground_truth_passes')
            ev['gt_faces_needing_a_pass'] = int((p >= 0.5).sum())
            ev['gt_passes'] = p.round(3).tolist()
        return ev

    def _start(self) -> tuple[bool, str]:
        if self._thread is not None and self._thread.is_alive():
            return False, 'a job is running'
        saved = None
        try:
            saved = self.store.load()
        except JobError as exc:
            return False, str(exc)
        if saved is not None and (saved.get('finished')
                                  or not self.get_parameter('resume').value):
            self.store.path.unlink()
            saved = None
        views = self.get_parameter('views').value
        if views == 0:
            try:
                views = part_views(self.get_parameter('part').value or demo_part_name(),
                                   load_config('cell.yaml'))
            except (ConfigError, ValueError) as exc:
                return False, str(exc)
        settings = JobSettings(self.get_parameter('part').value,
                               self.get_parameter('rounds').value,
                               self.get_parameter('stop_area_cm2').value * 1e-4,
                               self.get_parameter('time_budget').value, views,
                               self.process_file, self.process.as_dict())
        self.cell.abort.clear()
        self.cell.restart_timeout = float(self.get_parameter('restart_timeout').value)
        adjuster, self.adjustment_note = adjuster_from_config(
            self._proc_cfg, self.get_parameter('adjust_band_sigma').value or None)
        self.sequencer = JobSequencer(self.cell, settings, self.store, on_status=self.status,
                                      evaluate=self._evaluate,
                                      log=lambda s: self.get_logger().info(s),
                                      adjuster=adjuster,
                                      adjustment_note=self.adjustment_note)
        self.get_logger().info(f'job process parameters ({self.process_file}): '
                               f'{self.process.as_dict()}; adjustment {self.adjustment_note}')
        self._thread = threading.Thread(target=self._run, name='job', daemon=True)
        self._thread.start()
        return True, ('resuming the job in ' if saved else 'job started in ') + str(
            self.store.folder)

    def _run(self) -> None:
        try:
            state = self.sequencer.run()
            self.status({'phase': 'done', 'round': state['round'],
                         'end_reason': state['end_reason'], 'clean': state.get('clean', False),
                         'elapsed_s': round(state['elapsed_s'], 2)},
                        f'done: {state["end_reason"]}')
        except JobInterruptedError as exc:    # SIGINT: the job folder keeps it resumable
            self.get_logger().info(f'job interrupted ({exc}): it resumes from '
                                   f'{self.store.folder} when cell_manager starts again')
        except JobError as exc:
            self.get_logger().error(f'job stopped: {exc}')
            self.status({'phase': 'error', 'end_reason': str(exc)}, f'job stopped: {exc}')
        except Exception as exc:  # report, keep the node up
            if self.cell.closing.is_set():      # the node is going away under the job
                return
            self.get_logger().error(f'job failed: {exc!r}')
            self.status({'phase': 'error', 'end_reason': repr(exc)}, f'job failed: {exc!r}')

    def on_start(self, request, response):
        response.success, response.message = self._start()
        return response

    def interrupt(self) -> None:
        """The node is stopping: the job thread ends where it waits (the job stays
        resumable)."""
        self.cell.closing.set()
        with self.cell.cond:
            self.cell.cond.notify_all()

    def shutdown(self) -> None:
        """Stop the job thread where it waits (the job stays resumable), then the node."""
        self.interrupt()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
        self.destroy_node()

    def on_abort(self, request, response):
        if self._thread is None or not self._thread.is_alive():
            response.success, response.message = False, 'no job running'
            return response
        self.cell.abort.set()
        msgs = []
        for client, what in ((self.cell.cancel_client, 'trajectory_generator/cancel'),
                             (self.cell.stop_client, 'driver/stop')):
            try:
                msgs.append(f'{what}: {self.cell.call(client, what, 2.0).message}')
            except JobError as exc:
                msgs.append(str(exc))
        response.success, response.message = True, 'aborting: ' + '; '.join(msgs)
        return response


def main(args: list[str] | None = None) -> None:
    """Run the node until SIGINT or SIGTERM (exit 0); bad start-up input: one line on
    stderr, exit 2 (nodes/node_main.py)."""
    run_node('cell_manager', CellManager, threads=4, args=args)


if __name__ == '__main__':
    main()
