"""Candidate evaluation on an executor (core/setups/candidate_executor.py): the setups of a
fine grid or of one hierarchical level are independent, so they are cut into work units and
evaluated on the executor's workers; the samplers then read the results as if they had computed
them (same calls counted, same order, same candidates as the serial run).

``ParallelReach`` is what :attr:`setup_sampling.CountingReach.parallel` holds: the executor,
the picklable reachability function (the same pure function the counting wrapper calls) and a
``poll`` that stops the evaluation by raising (the planner's deadline and cancel checks).
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.setups.candidate_executor import CandidateExecutor
from cleaning_cell.core.setups.setup_sampling import CountingReach, ReachFn, descend
from cleaning_cell.core.setups.setup_space import SetupSpace


@dataclass
class _ReachContext:
    """What a reach unit needs on a worker: the reachability function."""

    fn: ReachFn


def reach_unit(ctx: _ReachContext, samples: list) -> tuple[NDArray[np.uint8], int]:
    """(packed (n, ceil(P / 8)) covers, P) of the setups ``samples`` (each (D,))."""
    covers = np.array([np.asarray(ctx.fn(s), dtype=bool) for s in samples], dtype=bool)
    return np.packbits(covers, axis=1), int(covers.shape[1])


class _LookupStopError(Exception):
    """A lookup descent went far enough past its first unknown setup."""


class _Lookup:
    """A reach function that only looks up ``store``: an unknown setup is recorded in
    ``missing`` and answered with nothing reached; ``slack`` asks after the first unknown
    one it raises _LookupStopError (the rest of that climb step's neighbours are recorded
    too, the steps after it would follow a made-up answer)."""

    def __init__(self, space: SetupSpace, store: dict, n_patches: int, slack: int):
        self.space, self.store, self.slack = space, store, slack
        self.empty = np.zeros(n_patches, dtype=bool)
        self.missing: dict = {}
        self.after = -1                       # asks since the first unknown setup

    def __call__(self, sample: NDArray[np.float64]) -> NDArray[np.bool_]:
        if self.after >= 0:
            self.after += 1
            if self.after > self.slack:
                raise _LookupStopError
        x = self.space.normalize(sample)
        k = self.space.key(x)
        c = self.store.get(k)
        if c is not None:
            return c
        self.missing.setdefault(k, x)
        self.after = max(self.after, 0)
        return self.empty


def _unpack(bits: NDArray[np.uint8], n: int) -> NDArray[np.bool_]:
    return np.unpackbits(bits, axis=-1, count=n).astype(bool)


class ParallelReach:
    """Evaluates setups of a counting reachability wrapper on ``executor``.

    Args:
        fn: sample (D,) -> (P,) bool, pure and picklable (cloudpickle): what the wrapper's own
            function computes, without its deadline or cancel checks (``poll`` does those).
        poll: called while waiting; raises to stop (outstanding units are cancelled).
    """

    def __init__(self, executor: CandidateExecutor, fn: ReachFn,
                 poll: Callable[[], None] | None = None):
        self.executor, self.fn, self.poll = executor, fn, poll

    def prefetch(self, reach: CountingReach, samples: Sequence[ArrayLike]) -> None:
        """Put the setups of ``samples`` not in ``reach.store`` there (not counted as asked)."""
        todo, keys = [], set()
        for s in samples:
            x = reach.space.normalize(s)
            k = reach.space.key(x)
            if k not in reach.store and k not in keys:
                keys.add(k)
                todo.append(x)
        for unit, (bits, n) in self.executor.map(reach_unit, _ReachContext(self.fn), todo,
                                                 self.poll):
            for x, c in zip(todo[unit], _unpack(bits, n), strict=True):
                c.setflags(write=False)
                reach.store.setdefault(reach.space.key(x), c)

    def descents(self, space: SetupSpace, reach: CountingReach, starts: Sequence[ArrayLike],
                 variant: str, steps: ArrayLike, weights: ArrayLike | None,
                 max_iter: int) -> list[Callable[[], tuple[NDArray, NDArray]]]:
        """Thunks of :func:`setup_sampling.descend_many`, after every setup the descents from
        ``starts`` will ask for was computed on the executor, in rounds: each round replays
        every unfinished descent on what is known, collects the setups of its next climb step
        that are unknown, and computes all of them together. The thunks then descend here,
        looking everything up (the serial order of calls, the serial results)."""
        starts = [space.normalize(s) for s in starts]
        self.prefetch(reach, starts)
        if starts:
            n_p = reach.store[space.key(starts[0])].size
            slack = 2 * space.dim
            active = list(range(len(starts)))
            while active:
                missing: dict = {}
                still = []
                for i in active:
                    look = _Lookup(space, reach.store, n_p, slack)
                    try:
                        descend(space, look, starts[i], variant, steps, weights, max_iter)
                    except _LookupStopError:
                        pass
                    if look.missing:
                        missing.update(look.missing)
                        still.append(i)
                self.prefetch(reach, list(missing.values()))
                active = still
        return [lambda s=s: descend(space, reach, s, variant, steps, weights, max_iter)
                for s in starts]
