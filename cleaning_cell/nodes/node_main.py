"""One way to run a node's process, used by every node's ``main``.

- SIGINT / SIGTERM end the process with exit 0. The package installs its own handlers instead of
  rclpy's: rclpy's handler shuts the context down at once, under the feet of a spinning executor
  ("failed to initialize wait set") and of worker threads and timers still publishing. Here a
  signal only sets a flag; the spin loop sees it within ``SPIN_PERIOD``, calls the node's
  ``interrupt`` (if it has one: a long callback, a plan call say, ends soon), lets the callbacks
  that are running finish, calls the node's own ``shutdown`` (if it has one) while the context
  is still valid, destroys the node and only then shuts rclpy down.
- A bad start-up input (a parameter, a config file, a part mesh, a state file): one line on
  stderr, ``<node>: <message naming file, field and value>``, and exit 2, no traceback. A
  parameter rclpy itself refuses (outside its descriptor's range, of the wrong type) is one of
  them: ``<node>: parameter <name> = <value> refused: <reason>``.
"""
from __future__ import annotations

import re
import signal
import sys
import threading
import time
from collections.abc import Callable

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import (
    ExternalShutdownException,
    MultiThreadedExecutor,
    SingleThreadedExecutor,
)
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

SPIN_PERIOD = 0.05    # s, how soon a signal is seen
DRAIN_TIMEOUT = 10.0  # s, the longest wait for running callbacks at shutdown


class StartupError(ValueError):
    """A start-up input the node refuses; the message names the input and its value."""


_REFUSED = re.compile(r'Invalid parameter value \((?P<value>.*)\) for parameter\. '
                      r'Reason: (?:Parameter \S+ )?(?P<reason>.*?)(?:: (?P<name>[\w.]+))?$',
                      re.S)


def ranged(description: str, lo: float, hi: float, *, integer: bool = False,
           read_only: bool = False) -> ParameterDescriptor:
    """A numeric parameter's descriptor with its range [lo, hi] (rclpy refuses a value outside
    it, at start-up and on a set) and the range in the description."""
    d = ParameterDescriptor(description=f'{description} [{lo:g}, {hi:g}]', read_only=read_only)
    if integer:
        d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
    else:
        d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi))]
    return d


def parameter_refusal(exc: ParameterException) -> str:
    """One line for a parameter rclpy refused at declaration (range, type, read-only):
    ``parameter <name> = <value> refused: <reason>``."""
    text = ' '.join(str(exc).split())
    m = _REFUSED.match(text)
    if m is None:
        return f'parameter refused: {text}'
    name = m.group('name') or '?'
    return f'parameter {name} = {m.group("value")} refused: {m.group("reason")}'


def run_node(name: str, make_node: Callable[[], Node], *, threads: int = 2,
             startup_errors: tuple[type[BaseException], ...] = (),
             args: list[str] | None = None) -> None:
    """Create the node with ``make_node()``, spin it until SIGINT or SIGTERM, stop it cleanly.

    ``startup_errors``: exception types raised by ``make_node`` that mean bad input (always
    including ValueError, of which the package's ConfigError, MeshError and StartupError are
    kinds); each becomes one line on stderr and exit 2. Exit 0 after a signal."""
    quit_ = threading.Event()

    def on_signal(signum, frame) -> None:
        quit_.set()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    code = 0
    try:
        try:
            node = make_node()
        except (ValueError, ParameterException, *startup_errors) as exc:
            message = parameter_refusal(exc) if isinstance(exc, ParameterException) else str(exc)
            prefix = f'{name}: '
            while message.startswith(prefix):          # never 'perception: perception: ...'
                message = message[len(prefix):]
            print(f'{name}: {message}', file=sys.stderr, flush=True)
            code = 2
            return
        executor = (MultiThreadedExecutor(num_threads=threads) if threads > 1
                    else SingleThreadedExecutor())
        executor.add_node(node)
        try:
            while not quit_.is_set() and rclpy.ok():
                executor.spin_once(timeout_sec=SPIN_PERIOD)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        interrupt = getattr(node, 'interrupt', None)
        if callable(interrupt):         # "stop what you are doing": long callbacks end soon
            interrupt()
        drain(executor, name)
        shutdown = getattr(node, 'shutdown', None)
        if callable(shutdown):          # the node's own ordered stop (it destroys itself)
            shutdown()
            node = None
        executor.shutdown(timeout_sec=1.0)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        # the process is ending: a second SIGINT / SIGTERM (a second Ctrl-C, or one sent to
        # the process group after one sent to the process) must not kill it with -2 / -15
        # while the interpreter finalises (which restores the default handlers it set)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
        if code:
            raise SystemExit(code)


def drain(executor, name: str, timeout: float = DRAIN_TIMEOUT) -> None:
    """Wait for the callbacks still running in the executor's threads (rclpy 7.1's shutdown()
    does not: a timer finishing after destroy_node would use a destroyed publisher)."""
    deadline = time.monotonic() + timeout
    for task in list(getattr(executor, '_futures', ())):
        while not task.done() and time.monotonic() < deadline:
            time.sleep(0.005)
        if task.done() and not task.cancelled() and task.exception() is not None:
            print(f'{name}: a callback failed during shutdown: {task.exception()!r}',
                  file=sys.stderr)
