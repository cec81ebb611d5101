"""Candidate setups (§IV): fine uniform, hierarchical and random sampling, the six "gradient
descent" refinements of Table I, elimination of dominated setups, and the n_rfc count.

Every sampler takes a reachability function ``reach(sample (D,)) -> (P,) bool`` (patch i is
reachable in that setup), so it never depends on a robot model; one call is one reachability
function call (n_rfc). ``CountingReach`` wraps it, memoises by setup and counts distinct calls.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.setups.setup_space import SetupSpace

ReachFn = Callable[[NDArray[np.float64]], NDArray[np.bool_]]

# Table I: name -> (scoring, axes per phase). Scoring 'I' conservative; 'II' two rounds,
# conservative then absolute. 'xy' = the translation axes of the space, 'a' = the rotation axes.
DESCENT_VARIANTS: dict[str, tuple[str, tuple[str, ...]]] = {
    'none': ('', ()),
    'C_XY': ('I', ('xy',)),
    'CA_XY': ('II', ('xy',)),
    'C_XY_A': ('I', ('xy', 'a')),
    'CA_XY_A': ('II', ('xy', 'a')),
    'C_XYA': ('I', ('xya',)),
    'CA_XYA': ('II', ('xya',)),
}
SAMPLERS = ('fine_uniform', 'hierarchical', 'random')
# What a refining sampler keeps as candidates: 'refined' = the setups its descents end at (the
# paper, §IV-B/C); 'visited' = every setup it evaluated on the way (starts and descent steps
# too). Both spend the same reachability calls; 'visited' only keeps what they already told.
KEEP_MODES = ('refined', 'visited')


class CountingReach:
    """Memoising, counting wrapper of a reachability function.

    ``n_rfc`` counts the distinct setups this wrapper was asked about (a repeated setup is looked
    up, not recomputed). ``store`` may be a dict shared between wrappers over the same function
    (a benchmark re-running samplers): results are then computed once, while each wrapper still
    counts the calls its own run made.
    """

    def __init__(self, space: SetupSpace, fn: ReachFn, store: dict | None = None):
        self.space = space
        self.fn = fn
        self.store: dict = {} if store is None else store
        self._mine: dict = {}                 # key -> normalised sample, in call order
        #: evaluates many setups at once on an executor (parallel_sampling.ParallelReach);
        #: None: every setup is computed here when asked
        self.parallel = None

    @property
    def n_rfc(self) -> int:
        return len(self._mine)

    def __call__(self, sample: ArrayLike) -> NDArray[np.bool_]:
        s = self.space.normalize(sample)
        k = self.space.key(s)
        self._mine.setdefault(k, s)
        out = self.store.get(k)
        if out is None:
            out = np.asarray(self.fn(s), dtype=bool).copy()
            if out.ndim != 1:
                raise ValueError(f'reachability function returned shape {out.shape}; '
                                 f'expected (P,) bool')
            out.setflags(write=False)
            self.store[k] = out
        return out

    def record(self, sample: ArrayLike, cover: ArrayLike) -> None:
        """Count ``sample`` as asked, with ``cover`` computed elsewhere (a worker's descent,
        replayed in the order the serial run asks)."""
        s = self.space.normalize(sample)
        k = self.space.key(s)
        self._mine.setdefault(k, s)
        if k not in self.store:
            c = np.asarray(cover, dtype=bool).copy()
            c.setflags(write=False)
            self.store[k] = c

    def prefetch(self, samples: Sequence[ArrayLike]) -> None:
        """Compute the setups not yet known on :attr:`parallel` (no-op without it); they are
        counted only when asked."""
        if self.parallel is not None:
            self.parallel.prefetch(self, samples)

    def evaluated(self, since: int = 0) -> tuple[list, list]:
        """(samples, covers) of the distinct setups this wrapper was asked about, in call
        order, from its ``since``-th call on (``since`` = an earlier ``n_rfc``)."""
        keys = list(self._mine)[since:]
        return [self._mine[k] for k in keys], [self.store[k] for k in keys]


def as_counting(space: SetupSpace, reach: ReachFn | CountingReach) -> CountingReach:
    """``reach`` itself if it already counts over ``space``, else a new counting wrapper."""
    if isinstance(reach, CountingReach) and reach.space is space:
        return reach
    return CountingReach(space, reach)


@dataclass
class Candidates:
    """Candidate setups: samples (M, D) and what each reaches, cover (M, P) bool.

    ``n_rfc`` is the number of reachability function calls spent finding them.
    """

    samples: NDArray[np.float64]
    cover: NDArray[np.bool_]
    n_rfc: int
    method: str = ''

    def __post_init__(self) -> None:
        self.samples = np.asarray(self.samples, dtype=np.float64)
        self.cover = np.asarray(self.cover, dtype=bool)
        if self.samples.ndim != 2 or self.cover.ndim != 2 \
                or self.samples.shape[0] != self.cover.shape[0]:
            raise ValueError(f'samples (M, D) and cover (M, P) disagree: {self.samples.shape}, '
                             f'{self.cover.shape}')

    def __len__(self) -> int:
        return int(self.samples.shape[0])

    @property
    def covered(self) -> NDArray[np.bool_]:
        """(P,) bool: reached by at least one candidate."""
        return self.cover.any(axis=0)

    def subset(self, rows: ArrayLike) -> Candidates:
        rows = np.asarray(rows, dtype=np.int64)
        return Candidates(self.samples[rows], self.cover[rows], self.n_rfc, self.method)


# --------------------------------------------------------------------------- dominance

def pack_rows(M: ArrayLike) -> NDArray[np.uint64]:
    """(n, W) uint64 words of the rows of an (n, m) bool matrix (bit order of np.packbits)."""
    B = np.packbits(np.asarray(M, dtype=bool), axis=1)
    pad = (-B.shape[1]) % 8
    if pad or B.shape[1] == 0:
        B = np.pad(B, ((0, 0), (0, pad if B.shape[1] else 8)))
    return np.ascontiguousarray(B).view(np.uint64)


def non_dominated(cover: ArrayLike, cost: ArrayLike | None = None) -> NDArray[np.int64]:
    """Rows of ``cover`` no other row dominates, ascending.

    Row r is dominated when another row r' covers everything r covers at no greater cost
    (``cost`` (M,), default all equal); of identical rows with equal cost the first is kept.
    Empty rows (covering nothing) are always dropped.

    Args:
        cover: (M, P) bool.
    """
    C = np.asarray(cover, dtype=bool)
    if C.ndim != 2:
        raise ValueError(f'cover must be (M, P) bool, got shape {C.shape}')
    M = C.shape[0]
    w = np.zeros(M) if cost is None else np.asarray(cost, dtype=np.float64).reshape(-1)
    if w.shape != (M,):
        raise ValueError(f'cost must be ({M},), got {w.shape}')
    size = C.sum(axis=1)
    rows = np.flatnonzero(size > 0)
    if rows.size == 0:
        return rows.astype(np.int64)
    words = pack_rows(C[rows])
    # identical rows: only the cheapest (then first) can survive
    _, inverse = np.unique(words, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    first = np.lexsort((rows, w[rows], inverse))
    lead = np.ones(first.size, dtype=bool)
    lead[1:] = inverse[first[1:]] != inverse[first[:-1]]
    uniq = np.sort(first[lead])
    rows, words = rows[uniq], words[uniq]
    sub = C[rows]
    order = np.lexsort((rows, w[rows], -size[rows]))    # biggest first, then cheapest, then index
    n, P = sub.shape
    # kept rows: packed words (subset test) and an element-major membership table (the
    # dominators of a row all contain its rarest element: only those are tested)
    kept_words = np.empty_like(words)
    kept_cost = np.empty(n)
    member = np.zeros((P, 64), dtype=bool)             # member[e, k]: kept row k has e
    per_elem = np.zeros(P, dtype=np.int64)              # kept rows holding each element
    kept_rows = []
    k = 0
    for o in order:
        elems = np.flatnonzero(sub[o])
        if k:
            # candidates hold the row's rarest elements; then a full subset test
            m = min(6, elems.size)
            rare = elems[np.argpartition(per_elem[elems], m - 1)[:m]]
            cand_mask = member[rare[0], :k].copy()
            for e in rare[1:]:
                cand_mask &= member[e, :k]
            cand = np.flatnonzero(cand_mask)
            if cand.size:
                cand = cand[kept_cost[cand] <= w[rows[o]]]
                if cand.size and not np.all(np.any(words[o] & ~kept_words[cand], axis=1)):
                    continue
        if k == member.shape[1]:
            member = np.concatenate([member, np.zeros_like(member)], axis=1)
        kept_words[k] = words[o]
        kept_cost[k] = w[rows[o]]
        member[elems, k] = True
        per_elem[elems] += 1
        kept_rows.append(rows[o])
        k += 1
    return np.sort(np.asarray(kept_rows, dtype=np.int64))


def eliminate_dominated(c: Candidates) -> Candidates:
    """The non-dominated candidates (same n_rfc)."""
    return c.subset(non_dominated(c.cover))


# --------------------------------------------------------------------------- descent

def _phase_axes(space: SetupSpace, phase: str) -> list[int]:
    trans = [i for i, a in enumerate(space.axes) if not a.is_rotation]
    rot = [i for i, a in enumerate(space.axes) if a.is_rotation]
    return {'xy': trans, 'a': rot, 'xya': trans + rot}[phase]


def _score(cover: NDArray[np.bool_], weights: NDArray[np.float64],
           ref: NDArray[np.bool_] | None) -> float:
    """Absolute score w(P2); conservative (ref = P1): w(P2) if P1 within P2 else w(P1 & P2)."""
    if ref is None or not np.any(ref & ~cover):
        return float(weights[cover].sum())
    return float(weights[ref & cover].sum())


def _climb(space: SetupSpace, reach: CountingReach, x: NDArray, cover: NDArray,
           axes: Sequence[int], steps: NDArray, weights: NDArray, ref: NDArray | None,
           max_iter: int) -> tuple[NDArray, NDArray]:
    """Steepest ascent by +-step along ``axes`` until no neighbour scores strictly higher."""
    current = _score(cover, weights, ref)
    for _ in range(max_iter):
        best_score, best = current, None
        for i in axes:
            for sign in (1.0, -1.0):
                y = x.copy()
                y[i] += sign * steps[i]
                if not space.contains(y):
                    continue
                y = space.normalize(y)
                c = reach(y)
                s = _score(c, weights, ref)
                if s > best_score * (1.0 + 1e-12) + 1e-300:
                    best_score, best = s, (y, c)
        if best is None:
            break
        x, cover = best
        current = best_score
    return x, cover


def descend(space: SetupSpace, reach: ReachFn | CountingReach, start: ArrayLike,
            variant: str, steps: ArrayLike, weights: ArrayLike | None = None,
            max_iter: int = 100) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Refine one setup by a Table I variant (§IV-D); returns (sample (D,), cover (P,)).

    Args:
        variant: one of DESCENT_VARIANTS ('none' returns the start).
        steps: (D,) step per axis (m, rad).
        weights: (P,) score of each patch (its area; default 1 = the paper's |P|).
        max_iter: most steps per phase.
    """
    if variant not in DESCENT_VARIANTS:
        raise ValueError(f'descent variant {variant!r} unknown; use one of '
                         f'{list(DESCENT_VARIANTS)}')
    reach = as_counting(space, reach)
    x = space.normalize(start)
    cover = reach(x)
    scoring, phases = DESCENT_VARIANTS[variant]
    if not phases:
        return x, cover
    h = np.asarray(steps, dtype=np.float64).reshape(-1)
    if h.shape != (space.dim,) or not (h > 0).all():
        raise ValueError(f'steps must be ({space.dim},) positive, got {h.tolist()}')
    w = np.ones(cover.size) if weights is None else np.asarray(weights, np.float64)
    if w.shape != cover.shape:
        raise ValueError(f'weights must be ({cover.size},), got {w.shape}')
    rounds = [True] if scoring == 'I' else [True, False]     # conservative?
    for conservative in rounds:
        ref = cover.copy() if conservative else None
        for phase in phases:
            x, cover = _climb(space, reach, x, cover, _phase_axes(space, phase), h, w, ref,
                              max_iter)
    return x, cover


def descend_many(space: SetupSpace, reach: CountingReach, starts: Sequence[ArrayLike],
                 variant: str, steps: ArrayLike, weights: ArrayLike | None = None,
                 max_iter: int = 100) -> list[Callable[[], tuple[NDArray, NDArray]]]:
    """One thunk per start giving :func:`descend`'s (sample, cover), to be called in order
    (a caller may skip some). Serial: each thunk descends when called. With
    ``reach.parallel``: the descents run on its executor and each thunk replays its descent's
    reachability calls into ``reach`` in the serial order (same n_rfc, same results)."""
    if reach.parallel is not None:
        return reach.parallel.descents(space, reach, starts, variant, steps, weights, max_iter)
    return [lambda s=s: descend(space, reach, s, variant, steps, weights, max_iter)
            for s in starts]


# --------------------------------------------------------------------------- samplers

def _collect(space: SetupSpace, samples: list, covers: list, keys: set,
             x: NDArray, c: NDArray) -> None:
    k = space.key(x)
    if k not in keys:
        keys.add(k)
        samples.append(x)
        covers.append(np.asarray(c, dtype=bool))


def _as_candidates(space: SetupSpace, samples: list, covers: list, n_p: int, n_rfc: int,
                   method: str) -> Candidates:
    S = np.asarray(samples, dtype=np.float64).reshape(-1, space.dim)
    C = np.asarray(covers, dtype=bool).reshape(-1, n_p)
    return eliminate_dominated(Candidates(S, C, n_rfc, method))


def _check_keep(keep: str) -> None:
    if keep not in KEEP_MODES:
        raise ValueError(f'keep={keep!r} unknown; use one of {list(KEEP_MODES)}')


def fine_uniform(space: SetupSpace, reach: ReachFn | CountingReach,
                 counts: Sequence[int]) -> Candidates:
    """§IV-A: every setup of the uniform grid with ``counts`` per axis, dominated ones removed."""
    reach = as_counting(space, reach)
    start = reach.n_rfc
    grid = space.grid(counts)
    reach.prefetch(grid)
    covers = [reach(s) for s in grid]
    n_p = covers[0].size if covers else 0
    out = _as_candidates(space, list(grid), covers, n_p, reach.n_rfc - start, 'fine_uniform')
    return out


def hierarchical(space: SetupSpace, reach: ReachFn | CountingReach, coarse_counts: Sequence[int],
                 max_counts: Sequence[int], descent: str = 'CA_XY',
                 steps: ArrayLike | None = None, target: ArrayLike | None = None,
                 weights: ArrayLike | None = None, refine_order: Sequence[str] | None = None,
                 max_iter: int = 100, max_rfc: int | None = None,
                 keep: str = 'refined') -> Candidates:
    """§IV-B: grid, refine new grid setups by ``descent``, drop dominated; while the union misses
    a ``target`` patch, halve the spacing along one axis (cycling through ``refine_order``) until
    no axis can be refined without exceeding ``max_counts``, or ``max_rfc`` reachability calls
    are spent (checked after each refined setup).

    Args:
        coarse_counts, max_counts: grid counts per axis, first level and finest allowed.
        steps: (D,) descent steps (required unless descent is 'none').
        target: (P,) bool patches to cover (default all).
        refine_order: axis names in refinement order (default the space's order).
        keep: one of KEEP_MODES: candidates (and the coverage test) from the refined setups
            only, or from every setup visited.
    """
    _check_keep(keep)
    reach = as_counting(space, reach)
    start = reach.n_rfc
    counts = [int(c) for c in coarse_counts]
    max_counts = [int(c) for c in max_counts]
    if len(counts) != space.dim or len(max_counts) != space.dim:
        raise ValueError(f'need {space.dim} coarse and max counts, got {coarse_counts}, '
                         f'{max_counts}')
    order = [space.index(n) for n in (refine_order or space.names)]
    samples: list = []
    covers: list = []
    keys: set = set()
    seen: set = set()
    turn = 0
    tgt = None
    spent = False
    while True:
        level = [s for s in space.grid(counts)
                 if space.key(s) not in seen and space.key(s) not in keys]
        runs = descend_many(space, reach, level, descent, steps if steps is not None
                            else np.ones(space.dim), weights, max_iter)
        for s, run in zip(level, runs, strict=True):
            k = space.key(s)
            if k in seen or k in keys:
                continue
            seen.add(k)
            x, c = run()
            _collect(space, samples, covers, keys, x, c)
            if max_rfc is not None and reach.n_rfc - start >= max_rfc:
                spent = True
                break
        if keep == 'visited':
            samples, covers = reach.evaluated(start)
            keys = {space.key(x) for x in samples}
        C = np.asarray(covers, dtype=bool)
        nd = non_dominated(C)
        samples = [samples[i] for i in nd]
        covers = [covers[i] for i in nd]
        if tgt is None:
            tgt = (np.ones(C.shape[1], dtype=bool) if target is None
                   else np.asarray(target, dtype=bool))
        union = C[nd].any(axis=0) if nd.size else np.zeros(C.shape[1], dtype=bool)
        if spent or not np.any(tgt & ~union):
            break
        refinable = [i for i in order
                     if space.axes[i].refine_count(counts[i]) <= max_counts[i]]
        if not refinable:
            break
        # next axis in the cycle that can still be refined
        for _ in range(len(order)):
            i = order[turn % len(order)]
            turn += 1
            if i in refinable:
                counts[i] = space.axes[i].refine_count(counts[i])
                break
    n_p = covers[0].size if covers else (0 if tgt is None else tgt.size)
    return _as_candidates(space, samples, covers, n_p, reach.n_rfc - start,
                          f'hierarchical/{descent}')


def random_sampling(space: SetupSpace, reach: ReachFn | CountingReach, seed: int,
                    max_samples: int, descent: str = 'CA_XY', steps: ArrayLike | None = None,
                    target: ArrayLike | None = None, weights: ArrayLike | None = None,
                    max_iter: int = 100, lattice: Sequence[int] | None = None,
                    keep: str = 'refined') -> Candidates:
    """§IV-C: random setup, refine by ``descent``, keep if new; until the kept setups cover
    ``target`` (default all patches) or ``max_samples`` were drawn; then drop dominated.

    Args:
        lattice: grid counts per axis: draw setups uniformly from that grid's points instead
            of the continuous space (with ``steps`` equal to its spacing, every setup visited
            lies on the grid).
        keep: one of KEEP_MODES (see hierarchical).
    """
    _check_keep(keep)
    reach = as_counting(space, reach)
    start = reach.n_rfc
    rng = np.random.default_rng(seed)
    if lattice is not None:
        values = [a.grid(int(c)) for a, c in zip(space.axes, lattice, strict=True)]
    samples: list = []
    covers: list = []
    keys: set = set()
    union = None
    tgt = None
    for _ in range(int(max_samples)):
        if lattice is None:
            s = space.random(1, rng)[0]
        else:
            s = np.array([v[rng.integers(v.size)] for v in values])
        x, c = descend(space, reach, s, descent, steps if steps is not None
                       else np.ones(space.dim), weights, max_iter)
        if tgt is None:
            tgt = np.ones(c.size, dtype=bool) if target is None else np.asarray(target, bool)
            union = np.zeros(c.size, dtype=bool)
        if keep == 'visited':
            new_s, new_c = reach.evaluated(start + len(samples))
            for y, cy in zip(new_s, new_c, strict=True):
                samples.append(y)
                covers.append(cy)
                union |= cy
        else:
            _collect(space, samples, covers, keys, x, c)
            union |= c
        if not np.any(tgt & ~union):
            break
    n_p = 0 if tgt is None else tgt.size
    return _as_candidates(space, samples, covers, n_p, reach.n_rfc - start, f'random/{descent}')
