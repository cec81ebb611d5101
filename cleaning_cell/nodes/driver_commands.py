"""The command side of the driver contract, shared by ``sim_driver`` and ``kuka_bridge``.

Commands (``<arm>/joint_trajectory``, ``cleaner/contact_path``) are checked, queued and run
one at a time by a worker thread; each gets exactly one ``driver/result`` (DiagnosticStatus,
``command_id`` = its header stamp ``<sec>.<nanosec>``, ``#<n>`` added to a zero stamp).
``driver/stop`` stops the running command and drops the queued ones (each ``aborted``); a
command queued before a stop never starts. A driver node mixes :class:`DriverCommands` into
its rclpy Node, calls :meth:`_init_commands` in its constructor (after its publishers, with
``pub_result``) and fills the hooks:

- ``_execute(cmd) -> MotionResult`` (required): run the motion; poll ``self._stop``.
- ``_refusal(cmd) -> str``: why a command is refused before it is queued ('' = queue it).
- ``_halt(arm) -> bool``: bring an arm to rest at once when a stop comes (a real arm: hold;
  True = a hold was sent, its latency goes into the result as ``hold_latency``).
- ``_on_internal_error(cmd)``: after ``_execute`` raised (the arm is then held, say).
- ``_before_result()``: before every result is published (the sim persists its state).
- ``_after_result(cmd, res)``: after a command's result (the sim publishes its state).
- ``_idle_wait() -> float`` / ``_on_idle()``: how long the worker waits for a command, and what
  it does when none came (the sim publishes its state).
"""
from __future__ import annotations

import itertools
import queue
import threading
import time
from dataclasses import dataclass, field

from nav_msgs.msg import Path
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType
from rclpy.exceptions import ParameterException
from rclpy.parameter import Parameter
from trajectory_msgs.msg import JointTrajectory

from cleaning_cell import conversions as cv
from cleaning_cell.config import load_config
from cleaning_cell.core.paths.oscillation import (
    PATTERNS,
    PLANES,
    PROCESS_LIMITS,
    process_value_error,
)
from cleaning_cell.nodes.node_main import StartupError
from cleaning_cell.settings.paths import process_from_config
from cleaning_cell.sim.motion import MotionResult

QUEUE_SIZE = 64
STOPPED_BEFORE = 'stopped by driver/stop before it started'


@dataclass
class Command:
    """One queued command: topic it came on, id (its header stamp), arm, payload."""

    topic: str
    command_id: str
    arm: str
    kind: str                       # 'trajectory' | 'contact'
    data: tuple = field(default_factory=tuple)
    stop_epoch: int = 0             # driver/stop calls before it was queued


class DriverCommands:
    """Mixin for an rclpy Node: the driver contract's command queue, worker, stop, results."""

    def _init_commands(self, name: str, arms: tuple[str, ...]) -> None:
        """Set up the queue and start the worker thread; ``name`` prefixes the result
        status (``<name>/result``)."""
        self._driver_name = name
        self._queue: queue.Queue[Command | None] = queue.Queue(maxsize=QUEUE_SIZE)
        self._stop = threading.Event()
        self._closing = threading.Event()
        self._active: Command | None = None
        self._stop_epoch = 0                # driver/stop calls so far
        self._stop_time = 0.0               # monotonic s of the last one
        self._hold_latency: float | None = None   # s from a stop to the hold sent (_halt)
        self._zero_ids = itertools.count(1)  # commands with a zero stamp so far
        self._last_problem = {a: '' for a in arms}
        self._lock = threading.Lock()       # _active, _stop_epoch, _stop
        self._worker = threading.Thread(target=self._work, name=f'{name}_worker', daemon=True)
        self._worker.start()

    # ------------------------------------------------------------------ hooks
    def _execute(self, cmd: Command) -> MotionResult:
        raise NotImplementedError

    def _refusal(self, cmd: Command) -> str:
        return ''

    def _halt(self, arm: str) -> bool:
        return False

    def _on_internal_error(self, cmd: Command) -> None:
        pass

    def _before_result(self) -> None:
        pass

    def _after_result(self, cmd: Command, res: MotionResult) -> None:
        pass

    def _idle_wait(self) -> float:
        return 0.1

    def _on_idle(self) -> None:
        pass

    # ------------------------------------------------------------------ parameters
    def _declare(self, name: str, default, descriptor: ParameterDescriptor):
        """declare_parameter, a refused start-up value raised as StartupError naming it (an
        integer given for a double, ``state_rate:=10``, is taken as that float)."""
        override = self._parameter_overrides.get(name)
        value = override.value if override is not None else default
        if (descriptor.type == ParameterType.PARAMETER_DOUBLE and override is not None
                and override.type_ == Parameter.Type.INTEGER):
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

    def _declare_process_parameters(self) -> None:
        """``process.*``, the contract's process parameters: process.yaml's values as the
        defaults, PROCESS_LIMITS' ranges; a bad start-up value raises StartupError."""
        defaults = process_from_config(load_config('process.yaml'))   # the cell's defaults
        for name, (lo, hi, unit, text) in PROCESS_LIMITS.items():
            self._declare(f'process.{name}', float(getattr(defaults, name)), ParameterDescriptor(
                description=f'{text} [{unit}]', type=ParameterType.PARAMETER_DOUBLE,
                floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi)]))
        self._declare('process.oscillation', defaults.oscillation, ParameterDescriptor(
            description=f'force oscillation pattern: {list(PATTERNS)}'))
        self._declare('process.plane', defaults.plane, ParameterDescriptor(
            description=f'oscillation plane of the tool frame: {list(PLANES)}'))
        # what the descriptors cannot say (a choice of strings), checked as at run time
        for name in ('process.oscillation', 'process.plane'):
            value = self.get_parameter(name).value
            reason = process_value_error(name.split('.', 1)[1], value)
            if reason:
                raise StartupError(f'parameter {name} = {value!r} refused: {reason}')

    @staticmethod
    def _process_refusal(params) -> str:
        """Why a set_parameters request is refused for its ``process.*`` values ('' = not)."""
        for prm in params:
            if prm.name.startswith('process.'):
                value = float(prm.value) if prm.type_ == prm.Type.INTEGER else prm.value
                reason = process_value_error(prm.name.split('.', 1)[1], value)
                if reason:
                    return reason
        return ''

    # ------------------------------------------------------------------ commands in
    def _command_id(self, stamp) -> str:
        cid = cv.stamp_id(stamp)
        if stamp.sec == 0 and stamp.nanosec == 0:
            cid = f'{cid}#{next(self._zero_ids)}'
        return cid

    def on_joint_trajectory(self, arm: str, msg: JointTrajectory) -> None:
        cmd = Command(f'{arm}/joint_trajectory', self._command_id(msg.header.stamp), arm,
                      'trajectory')
        try:
            names, times, positions, _ = cv.arrays_from_joint_trajectory(msg)
        except ValueError as exc:
            self._publish_result(cmd, MotionResult('refused', str(exc)))
            return
        cmd.data = (names, times, positions)
        self._enqueue(cmd)

    def on_contact_path(self, msg: Path) -> None:
        cmd = Command('cleaner/contact_path', self._command_id(msg.header.stamp), 'cleaner',
                      'contact')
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
        why = self._refusal(cmd)
        if why:
            self._publish_result(cmd, MotionResult('refused', why))
            return
        with self._lock:
            cmd.stop_epoch = self._stop_epoch
        try:
            self._queue.put_nowait(cmd)
        except queue.Full:
            self._publish_result(cmd, MotionResult('refused',
                                                   f'command queue full ({QUEUE_SIZE})'))

    def on_stop(self, request, response):
        """driver/stop: the running command stops (the arm halted at once), the queued ones
        are dropped, each with an ``aborted`` result."""
        t0 = time.monotonic()
        with self._lock:        # the worker cannot start or end a command in between
            self._stop_epoch += 1
            active = self._active
            self._stop_time = t0
            self._stop.set()
            # halt now, not at the worker's next step; inside the lock, so the result of the
            # stopped command (written under it) carries this stop's hold latency
            self._hold_latency = None
            if active is not None and self._halt(active.arm):
                self._hold_latency = time.monotonic() - t0
        dropped = 0
        while True:
            try:
                cmd = self._queue.get_nowait()
            except queue.Empty:
                break
            if cmd is not None:
                dropped += 1
                self._publish_result(cmd, MotionResult('aborted', STOPPED_BEFORE))
        self._before_result()
        response.success = True
        what = f'{active.topic} {active.command_id}' if active else 'nothing'
        response.message = f'stopped {what}; {dropped} queued commands dropped'
        return response

    # ------------------------------------------------------------------ worker
    def _work(self) -> None:
        while not self._closing.is_set():
            wait = self._idle_wait()
            try:
                cmd = self._queue.get(timeout=wait) if wait > 0 else self._queue.get_nowait()
            except queue.Empty:
                if not self._closing.is_set():
                    self._on_idle()
                continue
            if cmd is None:
                return
            try:
                self._run(cmd)
            except Exception as exc:  # noqa: BLE001 - the worker must not die silently
                self.get_logger().error(f'{cmd.topic} {cmd.command_id}: {exc!r}')

    def _run(self, cmd: Command) -> None:
        with self._lock:
            started = cmd.stop_epoch == self._stop_epoch and not self._closing.is_set()
            if started:
                self._stop.clear()
                self._active = cmd
        if not started:   # a driver/stop (or the shutdown) came after it was queued
            reason = 'driver shutting down' if self._closing.is_set() else STOPPED_BEFORE
            self._publish_result(cmd, MotionResult('aborted', reason))
            return
        t0 = time.monotonic()
        try:
            res = self._execute(cmd)
        except Exception as exc:  # noqa: BLE001 - a bug must not kill the driver: report it
            self.get_logger().error(f'{cmd.topic} {cmd.command_id}: {exc!r}')
            self._on_internal_error(cmd)
            res = MotionResult('aborted', f'internal error: {exc!r}')
        res.values.setdefault('wall_time', round(time.monotonic() - t0, 4))
        if self._closing.is_set() and res.outcome == 'aborted':
            res.reason = res.reason.replace('stopped by driver/stop',
                                            'stopped: driver shutting down')
        with self._lock:
            self._active = None
            if self._stop.is_set() and res.outcome == 'aborted':   # s from the stop request
                res.values['stop_latency'] = round(time.monotonic() - self._stop_time, 4)
                if self._hold_latency is not None:
                    res.values['hold_latency'] = round(self._hold_latency, 5)
        self._last_problem[cmd.arm] = '' if res.ok else res.reason
        self._publish_result(cmd, res)
        self._after_result(cmd, res)

    def _publish_result(self, cmd: Command, res: MotionResult) -> None:
        """``driver/result`` for one command (``_before_result`` first: a persisted state is
        then true of the result too)."""
        self._before_result()
        level = {'succeeded': 'ok', 'refused': 'warn'}.get(res.outcome, 'error')
        values = {'command_id': cmd.command_id, 'command': cmd.topic, 'outcome': res.outcome,
                  'duration': float(res.duration), 'peak_force': float(res.peak_force),
                  'reason': res.reason}
        values.update({k: v for k, v in res.values.items() if k not in values})
        self.pub_result.publish(cv.diagnostic_status(
            f'{self._driver_name}/result', level,
            f'{res.outcome}: {res.reason}' if res.reason else res.outcome, values))
        if not res.ok:
            self.get_logger().warn(f'{cmd.topic} {cmd.command_id} {res.outcome}: {res.reason}')

    def _stop_worker(self) -> None:
        """At shutdown: stop the running motion (halted), end the worker (the results of
        what it ran still published)."""
        self._closing.set()
        with self._lock:
            self._stop_epoch += 1
            self._stop.set()
            active = self._active
        if active is not None:
            self._halt(active.arm)
        try:
            self._queue.put_nowait(None)
        except queue.Full:
            pass
        self._worker.join(timeout=10.0)
