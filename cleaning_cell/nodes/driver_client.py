"""The Arms port over DDS: a node's client of the driver contract (ARCHITECTURE §3).

Commands go out as ``<arm>/joint_trajectory`` and ``cleaner/contact_path`` with a unique header
stamp (the command id); each call blocks (in the caller's thread, never the executor's) until
the matching ``driver/result``. A command without a result within factor x expected duration +
margin is stopped through ``driver/stop`` and reported aborted. The driver's loss (no joint
states for ``loss_timeout`` s, or its node left the graph) while a command waits is reported at
once (a driver whose states are only late is told apart by asking it for a parameter):
aborted, reason ``driver lost: ...``. The process parameters are set on the driver
(``<driver>/set_parameters``) before a contact path when they changed (again after a loss: a
restarted driver starts with its defaults).
"""
from __future__ import annotations

import threading
import time

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Path
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from cleaning_cell import conversions as cv
from cleaning_cell.core.job.ports import ARMS, CommandResult
from cleaning_cell.core.paths.oscillation import driver_parameters
from cleaning_cell.qos import COMMAND, SENSOR


class DriverLostError(TimeoutError):
    """The driver is gone (no joint states, or its node left the graph); ``driver lost: ...``."""


def _float(value: str | None) -> float:
    try:
        return float(value) if value is not None else 0.0
    except ValueError:
        return 0.0


class DriverArms:
    """Arms port on ``node`` (create it in the node's __init__; call it from a worker thread).

    Args:
        node: the rclpy node (its executor must spin while a call waits).
        prefixes: joint name prefix per arm (``<prefix>1..7``).
        driver_node: the node holding the ``process.*`` parameters.
        timeout_factor, timeout_margin: a command fails without a result after factor x its
            expected duration + margin seconds.
        loss_timeout: s without a joint state after which the driver is taken as lost.
    """

    def __init__(self, node: Node, prefixes: dict[str, str], driver_node: str = 'sim_driver',
                 timeout_factor: float = 3.0, timeout_margin: float = 30.0,
                 loss_timeout: float = 0.5):
        self.node = node
        self.prefixes = dict(prefixes)
        self.driver_node = driver_node
        self.timeout_factor, self.timeout_margin = timeout_factor, timeout_margin
        self.loss_timeout = loss_timeout
        self._last_state = 0.0                        # monotonic s of the latest joint state
        self._graph_checked = 0.0
        self._in_graph = False                        # the driver's node was seen in the graph
        self._cond = threading.Condition()
        self._q: dict[str, np.ndarray | None] = {a: None for a in ARMS}
        self._seq = {a: 0 for a in ARMS}              # joint states received per arm
        self._fresh_after = {a: 0 for a in ARMS}      # the next reading must be newer than this
        self._results: dict[str, dict] = {}
        self._last_ns = 0
        self._process_sent: dict | None = None
        self.pub_traj = {a: node.create_publisher(JointTrajectory, f'{a}/joint_trajectory',
                                                  COMMAND) for a in ARMS}
        self.pub_path = node.create_publisher(Path, 'cleaner/contact_path', COMMAND)
        for arm in ARMS:
            node.create_subscription(JointState, f'{arm}/joint_states',
                                     lambda m, a=arm: self._on_joint_state(a, m), SENSOR)
        node.create_subscription(DiagnosticStatus, 'driver/result', self._on_result, COMMAND)
        self._busy_seen = (0.0, False)    # (monotonic s, a motion runs or is queued): the
        # latest driver/status
        node.create_subscription(DiagnosticArray, 'driver/status', self._on_status, SENSOR)
        self.stop_client = node.create_client(Trigger, 'driver/stop')
        self.param_client = node.create_client(SetParameters, f'{driver_node}/set_parameters')
        self.probe_client = node.create_client(GetParameters, f'{driver_node}/get_parameters')
        self.cancelled = threading.Event()
        #: set when the node shuts down: every wait ends at once (nothing spins any more)
        self.closing = threading.Event()

    # ------------------------------------------------------------------ inputs
    def _on_joint_state(self, arm: str, msg: JointState) -> None:
        names, pos, _ = cv.arrays_from_joint_state(msg)
        want = [f'{self.prefixes[arm]}{i}' for i in range(1, 8)]
        if all(n in names for n in want):
            with self._cond:
                self._q[arm] = np.array([pos[names.index(n)] for n in want])
                self._seq[arm] += 1
                self._last_state = time.monotonic()
                self._cond.notify_all()

    def _on_status(self, msg: DiagnosticArray) -> None:
        busy = False
        for st in msg.status:
            values = cv.values_from_diagnostic(st)
            busy |= (str(values.get('active', '')).lower() == 'true'
                     or _float(values.get('queued')) > 0)
        with self._cond:
            self._busy_seen = (time.monotonic(), busy)
            self._cond.notify_all()

    def wait_idle(self, timeout: float = 120.0) -> str:
        """Wait while ``driver/status`` (when the driver publishes one) says a motion runs or
        is queued: one a restarted client's predecessor sent. '' or what is still running."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                t, busy = self._busy_seen
                if not busy or time.monotonic() - t > 2.0:      # idle, or no status (lately)
                    return ''
                if self.closing.is_set():
                    return 'shutting down'
                left = deadline - time.monotonic()
                if left <= 0:
                    return f'the driver is still busy after {timeout:g} s'
                self._cond.wait(min(left, 0.2))

    def _on_result(self, msg: DiagnosticStatus) -> None:
        values = cv.values_from_diagnostic(msg)
        cid = values.get('command_id')
        if cid:
            with self._cond:
                self._results[cid] = values
                self._cond.notify_all()

    def lost(self) -> str:
        """'' while the driver is there; else why it is taken as lost (``driver lost: ...``):
        no joint state for ``loss_timeout`` s (once one came) and no answer to a parameter
        request, or its node left the graph (once it was seen there)."""
        now = time.monotonic()
        if self._last_state and now - self._last_state > self.loss_timeout:
            if self._answers():               # alive, only late (a loaded machine): go on
                self._last_state = time.monotonic()
                return ''
            return (f'driver lost: no joint states for {now - self._last_state:.1f} s '
                    f'(loss_timeout {self.loss_timeout:g} s) and no answer from '
                    f'{self.driver_node}')
        if now - self._graph_checked > 0.5:            # the graph: at most twice a second
            self._graph_checked = now
            there = self.driver_node in self.node.get_node_names()
            if self._in_graph and not there:
                self._in_graph = False
                return f'driver lost: node {self.driver_node!r} left the graph'
            self._in_graph = there
        return ''

    def _answers(self, timeout: float = 0.8) -> bool:
        """The driver's process answers a parameter request within ``timeout`` s (a killed
        driver's services still look ready until its DDS lease ends, but nothing answers)."""
        if not self.probe_client.service_is_ready():
            return False
        done = threading.Event()
        future = self.probe_client.call_async(GetParameters.Request(names=['realtime']))
        future.add_done_callback(lambda _f: done.set())
        if done.wait(timeout):
            return True
        self.probe_client.remove_pending_request(future)
        return False

    # ------------------------------------------------------------------ Arms port
    def joint_positions(self, arm: str, timeout: float = 5.0) -> np.ndarray:
        """(7,) rad: the latest joint state, received after the last command's result.
        Raises DriverLostError (a TimeoutError) when none comes within ``timeout``."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._q[arm] is None or self._seq[arm] <= self._fresh_after[arm]:
                if self.closing.is_set():
                    raise DriverLostError('driver lost: the node is shutting down')
                left = deadline - time.monotonic()
                if left <= 0:
                    raise DriverLostError(f'driver lost: no {arm}/joint_states with joints '
                                     f'{self.prefixes[arm]}1..7 within {timeout:g} s')
                self._cond.wait(min(left, 0.2))
            return self._q[arm].copy()

    def has_state(self, arm: str) -> bool:
        return self._q[arm] is not None

    def _stamp(self) -> Time:
        ns = max(self.node.get_clock().now().nanoseconds, self._last_ns + 1)
        self._last_ns = ns
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def _wait_listener(self, pub, topic: str, timeout: float) -> bool:
        """The driver subscribes to ``topic`` and every subscriber is matched to ``pub``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not self.closing.is_set():
            infos = self.node.get_subscriptions_info_by_topic(self.node.resolve_topic_name(topic))
            if infos and pub.get_subscription_count() >= len(infos):
                return True
            time.sleep(0.05)
        return False

    def _send_and_wait(self, pub, topic: str, msg, stamp: Time, expected: float
                       ) -> CommandResult:
        if not self._wait_listener(pub, topic, self.timeout_margin):
            return CommandResult('aborted', f'the driver on {topic} is not available within '
                                            f'{self.timeout_margin:g} s')
        cid = cv.stamp_id(stamp)
        lost = self.lost()
        if lost:
            self._process_sent = None
            return CommandResult('aborted', f'{lost}; {topic} {cid} not sent')
        pub.publish(msg)
        timeout = self.timeout_factor * expected + self.timeout_margin
        deadline = time.monotonic() + timeout
        with self._cond:
            while cid not in self._results:
                left = deadline - time.monotonic()
                if left <= 0 or self.cancelled.is_set() or self.closing.is_set():
                    break
                self._cond.wait(min(left, 0.1))
                if cid not in self._results:
                    self._cond.release()            # the graph query outside the lock
                    try:
                        lost = self.lost()
                    finally:
                        self._cond.acquire()
                    if lost:
                        break
            values = self._results.pop(cid, None)
            for a in ARMS:          # positions read from now on are measured after the result
                self._fresh_after[a] = self._seq[a]
        if values is None and lost:
            self._process_sent = None                   # a restarted driver has its defaults
            return CommandResult('aborted', f'{lost}; {topic} {cid} had no result')
        if values is None:
            why = ('cancelled' if self.cancelled.is_set()
                   else f'no driver/result for {topic} {cid} within {timeout:.1f} s')
            stopped = self.stop()
            return CommandResult('aborted', f'{why}; driver/stop: {stopped}')
        return CommandResult(values.get('outcome', 'unknown'), values.get('reason', ''),
                             _float(values.get('duration')), _float(values.get('peak_force')),
                             {k: _float(v) for k, v in values.items()
                              if k in ('contact_time', 'mean_force', 'tracking_error')})

    def move_joints(self, arm: str, times: np.ndarray, positions: np.ndarray) -> CommandResult:
        stamp = self._stamp()
        names = [f'{self.prefixes[arm]}{i}' for i in range(1, 8)]
        msg = cv.joint_trajectory_from_arrays(names, np.asarray(times, float),
                                              np.asarray(positions, float), stamp=stamp)
        return self._send_and_wait(self.pub_traj[arm], f'{arm}/joint_trajectory', msg, stamp,
                                   float(np.asarray(times)[-1]))

    def contact_path(self, times: np.ndarray, poses: np.ndarray, process: object
                     ) -> CommandResult:
        problem = self.set_process(process)
        if problem:
            return CommandResult('refused', problem)
        stamp = self._stamp()
        msg = cv.path_from_poses(np.asarray(times, float), np.asarray(poses, float), 'world',
                                 stamp)
        return self._send_and_wait(self.pub_path, 'cleaner/contact_path', msg, stamp,
                                   float(np.asarray(times)[-1]) + 5.0)

    def set_process(self, process: object, timeout: float = 10.0) -> str:
        """Set the driver's process.* parameters (when they changed); '' or the problem."""
        values = driver_parameters(process)
        if values == self._process_sent:
            return ''
        if self.closing.is_set():
            return 'not set: the node is shutting down'
        if not self.param_client.wait_for_service(timeout_sec=timeout):
            return f'{self.driver_node}/set_parameters is not available within {timeout:g} s'
        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        done = threading.Event()
        future = self.param_client.call_async(req)
        future.add_done_callback(lambda _f: done.set())
        end = time.monotonic() + timeout
        while not done.wait(0.1):
            if self.closing.is_set() or time.monotonic() > end:
                return f'{self.driver_node}/set_parameters did not answer within {timeout:g} s'
        bad = [r.reason for r in future.result().results if not r.successful]
        if bad:
            return f'the driver refused the process parameters: {"; ".join(bad)}'
        self._process_sent = values
        return ''

    def stop(self, timeout: float = 2.0) -> str:
        """Call ``driver/stop``; its answer or why there was none."""
        if self.closing.is_set():
            return 'not called: the node is shutting down'
        if not self.stop_client.wait_for_service(timeout_sec=min(timeout, 1.0)):
            return 'driver/stop not available'
        done = threading.Event()
        future = self.stop_client.call_async(Trigger.Request())
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout):
            return f'driver/stop did not answer within {timeout:g} s'
        return future.result().message
