"""Where candidate setups are evaluated: in this process (``serial``), in local worker processes
(``processes``, concurrent.futures over spawned processes) or on a dask.distributed cluster
(``dask``: a scheduler address, or a LocalCluster of local processes).

ROS-free; dask and cloudpickle are imported only when an executor that needs them is made. A
job is a *context* (what every work unit needs, e.g. the reachability function: shipped once
per job and kept by each worker) and a list of *items* cut into work units; a unit runs
``task(context, unit_items)`` on a worker. Results come back in submission order, so what a
caller builds from them does not depend on which worker finished first: with a pure task the
result is bit-identical to the serial run.
"""
from __future__ import annotations

import atexit
import hashlib
import math
import os
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

EXECUTORS = ('serial', 'processes', 'dask')
POLL_PERIOD = 0.2        # s between polls while a unit is outstanding
UNITS_PER_WORKER = 4     # auto sizing: about this many units per worker and job
CACHED_CONTEXTS = 4      # contexts a worker keeps (one per recent job)


@dataclass(frozen=True)
class ExecutorSettings:
    """planner.yaml ``executor`` as values.

    Attributes:
        kind: one of EXECUTORS.
        workers: processes (``processes``, or the LocalCluster of ``dask`` without a
            scheduler); 0 = one per core.
        scheduler: ``dask``: the scheduler's address (``tcp://host:8786``); '' = start a
            LocalCluster of ``workers`` processes.
        min_unit: fewest items per work unit (auto sizing), so that the per-task overhead
            stays a small share of the unit's work.
        unit_size: items per work unit; 0 = auto (about UNITS_PER_WORKER units per worker,
            at least ``min_unit`` items each).
    """

    kind: str = 'serial'
    workers: int = 0
    scheduler: str = ''
    min_unit: int = 16
    unit_size: int = 0

    def __post_init__(self) -> None:
        if self.kind not in EXECUTORS:
            raise ValueError(f'executor kind {self.kind!r} not one of {list(EXECUTORS)}')
        for name in ('workers', 'unit_size'):
            if getattr(self, name) < 0:
                raise ValueError(f'executor {name} must be >= 0, got {getattr(self, name)!r}')
        if self.min_unit < 1:
            raise ValueError(f'executor min_unit must be >= 1, got {self.min_unit!r}')
        if self.scheduler and self.kind != 'dask':
            raise ValueError(f'executor scheduler {self.scheduler!r} is only used with kind '
                             f'dask, not {self.kind!r}')
        if self.scheduler and '://' not in self.scheduler:
            raise ValueError(f'executor scheduler {self.scheduler!r} is not an address like '
                             f'tcp://host:8786')

    @property
    def n_workers(self) -> int:
        return self.workers or os.cpu_count() or 1


def unit_bounds(n_items: int, n_workers: int, settings: ExecutorSettings) -> list[slice]:
    """Cut ``n_items`` into consecutive work units (slices), see ExecutorSettings."""
    if n_items <= 0:
        return []
    if settings.unit_size:
        size = settings.unit_size
    else:
        size = max(settings.min_unit, math.ceil(n_items / (UNITS_PER_WORKER * n_workers)))
    return [slice(i, min(i + size, n_items)) for i in range(0, n_items, size)]


# --------------------------------------------------------------------------- worker side

_CONTEXTS: OrderedDict[str, Any] = OrderedDict()


def _context(token: str, payload: Any) -> Any:
    """The unpickled context of job ``token``, unpickled once per worker process."""
    ctx = _CONTEXTS.get(token)
    if ctx is None:
        import cloudpickle  # noqa: PLC0415

        ctx = cloudpickle.loads(payload)
        _CONTEXTS[token] = ctx
        while len(_CONTEXTS) > CACHED_CONTEXTS:
            _CONTEXTS.popitem(last=False)
    return ctx


def _run_unit(task: Callable[[Any, list], Any], token: str, payload: Any,
              items: list) -> tuple[Any, float]:
    """(task's result, s of worker time spent in it) of one unit, on a worker."""
    ctx = _context(token, payload)
    t0 = time.perf_counter()
    out = task(ctx, items)
    return out, time.perf_counter() - t0


def noop_task(context: Any, items: list) -> int:
    """A task that does nothing (the per-task overhead measurement)."""
    return len(items)


# --------------------------------------------------------------------------- executors

class CandidateExecutor:
    """Serial: every unit in this process, one after another (no pickling)."""

    kind = 'serial'

    def __init__(self, settings: ExecutorSettings | None = None):
        self.settings = settings or ExecutorSettings()
        #: s of worker time of each unit of the last :meth:`map` (its order)
        self.unit_times: list[float] = []

    @property
    def n_workers(self) -> int:
        return 1

    def map(self, task: Callable[[Any, list], Any], context: Any, items: Sequence,
            poll: Callable[[], None] | None = None) -> Iterator[tuple[slice, Any]]:
        """(unit slice into ``items``, ``task(context, items[unit])``) per unit, in order.

        ``poll()`` is called between units and, on a pool, at least every POLL_PERIOD s while
        waiting; it stops the job by raising (outstanding units are then cancelled). Lazy:
        the serial executor runs a unit only when the caller asks for it.
        """
        self.unit_times = []
        for unit in unit_bounds(len(items), self.n_workers, self.settings):
            if poll is not None:
                poll()
            t0 = time.perf_counter()
            out = task(context, list(items[unit]))
            self.unit_times.append(time.perf_counter() - t0)
            yield unit, out

    def close(self) -> None:
        """Stop the workers (nothing to stop here)."""

    def __enter__(self) -> CandidateExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def describe(self) -> str:
        return 'serial'


class _PoolExecutor(CandidateExecutor):
    """What the process and dask executors share: the context shipped once per job, units
    submitted at once, results taken in submission order while polling."""

    def __init__(self, settings: ExecutorSettings):
        super().__init__(settings)
        self._closed = False
        atexit.register(self.close)

    def _submit(self, task, token: str, payload: Any, items: list):
        raise NotImplementedError

    def _payload(self, token: str, blob: bytes) -> Any:
        return blob

    def _wait(self, future, timeout: float) -> bool:
        """True when ``future`` is done within ``timeout`` s."""
        import concurrent.futures as cf  # noqa: PLC0415

        return bool(cf.wait([future], timeout=timeout).done)

    def _cancel(self, futures: list) -> None:
        for f in futures:
            f.cancel()

    def map(self, task, context, items, poll=None):
        import cloudpickle  # noqa: PLC0415

        self.unit_times = []
        units = unit_bounds(len(items), self.n_workers, self.settings)
        if not units:
            return
        blob = cloudpickle.dumps(context)
        token = hashlib.sha1(blob).hexdigest()
        payload = self._payload(token, blob)
        futures = [self._submit(task, token, payload, list(items[u])) for u in units]
        try:
            for unit, fut in zip(units, futures, strict=True):
                while True:
                    if poll is not None:
                        poll()
                    if self._wait(fut, POLL_PERIOD):
                        break
                out, secs = fut.result()
                self.unit_times.append(secs)
                yield unit, out
        finally:
            self._cancel(futures)


class ProcessExecutor(_PoolExecutor):
    """Local worker processes (concurrent.futures, spawned: safe in a process that runs
    DDS threads, which a fork is not)."""

    kind = 'processes'

    def __init__(self, settings: ExecutorSettings):
        import concurrent.futures as cf  # noqa: PLC0415
        import multiprocessing as mp  # noqa: PLC0415

        super().__init__(settings)
        self._workers = settings.n_workers
        self._pool = cf.ProcessPoolExecutor(self._workers, mp_context=mp.get_context('spawn'))

    @property
    def n_workers(self) -> int:
        return self._workers

    def worker_pids(self) -> list[int]:
        """Process ids of the workers started so far."""
        return [p.pid for p in list(self._pool._processes.values())]

    def _submit(self, task, token, payload, items):
        return self._pool.submit(_run_unit, task, token, payload, items)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._pool.shutdown(wait=True, cancel_futures=True)

    def describe(self) -> str:
        return f'processes ({self._workers} workers)'


class DaskExecutor(_PoolExecutor):
    """A dask.distributed cluster: the scheduler at ``settings.scheduler``, or a LocalCluster
    of ``settings.workers`` single-threaded worker processes."""

    kind = 'dask'

    def __init__(self, settings: ExecutorSettings):
        from dask.distributed import Client, LocalCluster  # noqa: PLC0415

        super().__init__(settings)
        self._cluster = None
        self.client = None
        if settings.scheduler:
            self.client = Client(settings.scheduler, timeout=30)
        else:
            self._cluster = LocalCluster(n_workers=settings.n_workers, threads_per_worker=1,
                                         processes=True, dashboard_address=None)
            self.client = Client(self._cluster)
        self._scattered: dict[str, Any] = {}

    @property
    def n_workers(self) -> int:
        return max(1, sum(w['nthreads'] for w in
                          self.client.scheduler_info()['workers'].values()))

    def _payload(self, token, blob):
        if token not in self._scattered:         # once per job, on every worker
            self._scattered = {token: self.client.scatter(blob, broadcast=True, hash=False)}
        return self._scattered[token]

    def _wait(self, future, timeout):
        from dask.distributed import wait  # noqa: PLC0415

        try:
            wait(future, timeout=timeout)
        except TimeoutError:
            return False
        return True

    def _submit(self, task, token, payload, items):
        return self.client.submit(_run_unit, task, token, payload, items, pure=False)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._scattered = {}
            if self.client is not None:
                self.client.close()
            if self._cluster is not None:
                self._cluster.close()

    def describe(self) -> str:
        where = self.settings.scheduler or 'LocalCluster'
        return f'dask ({where}, {self.n_workers} workers)'


def make_executor(settings: ExecutorSettings | None) -> CandidateExecutor:
    """The executor ``settings`` ask for (serial when None); close it when done."""
    settings = settings or ExecutorSettings()
    if settings.kind == 'processes':
        return ProcessExecutor(settings)
    if settings.kind == 'dask':
        return DaskExecutor(settings)
    return CandidateExecutor(settings)


def measure_overhead(executor: CandidateExecutor, n_tasks: int = 200) -> float:
    """s per task of an empty task through ``executor`` (its workers kept busy with
    ``n_tasks`` units of one item): wall x workers / tasks, the worker time a unit costs
    besides its work (submission, pickling, transfer, scheduling)."""
    items = list(range(n_tasks))
    saved = executor.settings
    executor.settings = ExecutorSettings(saved.kind, saved.workers, saved.scheduler, 1, 1)
    try:
        list(executor.map(noop_task, None, items[:executor.n_workers]))   # warm the workers
        t0 = time.perf_counter()
        list(executor.map(noop_task, None, items))
        return (time.perf_counter() - t0) * executor.n_workers / n_tasks
    finally:
        executor.settings = saved
