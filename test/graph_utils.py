"""Helpers for node-graph tests: start node processes in their own process group, wait for
conditions with a timeout, and stop them with SIGINT (then SIGKILL if they hang).

Usage::

    with NodeProcess('cleaning_cell.nodes.sim_driver', ['--ros-args', '-p', 'x:=1']) as drv:
        ...
        wait_for(lambda: got_message, timeout=20, what='a joint state')
    assert drv.returncode == 0      # main() caught ExternalShutdownException and exited cleanly
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def wait_for(condition: Callable[[], bool], timeout: float, what: str,
             spin: Callable[[], None] | None = None, period: float = 0.02) -> None:
    """Poll ``condition`` (calling ``spin`` between polls) until true; fail on timeout."""
    deadline = time.monotonic() + timeout
    while True:
        if spin is not None:
            spin()
        if condition():
            return
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout:.0f} s waiting for {what}')
        if spin is None:
            time.sleep(period)


class NodeProcess:
    """A node (``python -m module args``) in its own process group; output to a log file."""

    def __init__(self, module: str, args: Sequence[str] = (), env: dict | None = None,
                 executable: Sequence[str] | None = None):
        self.module = module
        self.cmd = list(executable) if executable else [sys.executable, '-m', module]
        self.cmd += list(args)
        self.env = dict(os.environ, **(env or {}))
        self.env.setdefault('PYTHONPATH', str(ROOT))
        self.log = tempfile.NamedTemporaryFile(prefix=module.replace('.', '_') + '_',
                                               suffix='.log', delete=False)
        self.proc: subprocess.Popen | None = None
        self.returncode: int | None = None

    def start(self) -> NodeProcess:
        self.proc = subprocess.Popen(self.cmd, env=self.env, stdout=self.log,
                                     stderr=subprocess.STDOUT, start_new_session=True,
                                     cwd=str(ROOT))
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def output(self) -> str:
        self.log.flush()
        return Path(self.log.name).read_text(errors='replace')

    def stop(self, timeout: float = 15.0) -> int:
        """SIGINT the process group, wait, SIGKILL on timeout. Returns the exit code."""
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self.returncode = self.proc.returncode
        return self.returncode

    def __enter__(self) -> NodeProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
