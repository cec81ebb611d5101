"""Depth-first branch-and-bound setup planner (§V, Algorithms 1-2) on a CoverProblem.

Alg. 2 at each node: stop if the time bound T_max is spent; a node covering every patch is a
solution (kept if no worse than the best); prune if current cost + lower bound >= best (the
*pruning* heuristic, step 4); if a remaining patch has a single setup left that reaches it, take
that setup (the *forced move*); otherwise branch on the setups sorted by cleaning rate (the
*guiding* heuristic, step 5). Heuristics are switchable; node expansions (calls of AddSetup) are
counted. A setup here is an option (pose, passes) of the CoverProblem; a used pose leaves the
candidate set with all its options.

Beyond the paper (both switchable, both exact):
- ``bound='strong'``: the remaining contact time (the same in every completion) plus the larger
  of (a) a dual-ascent bound: a feasible solution of the LP dual of the remaining covering
  problem, raised greedily element by element (fewest options first); it contains the
  independent-set bound (elements no single option covers two of need distinct options) and
  (b) a counting bound: ceil(remaining elements / most any option covers) options, at least the
  sum of that many cheapest option costs. The paper's bound is t_s + min t_e of one more setup.
- ``branching='element'``: branch only on the options covering the remaining element with the
  fewest options left (some option must cover it; the forced move is its special case), and drop
  the options of earlier siblings from later siblings' subtrees, so each set of options is
  visited once instead of once per ordering. The paper (``branching='all'``) branches on every
  setup that reaches a remaining patch.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from cleaning_cell.core.cost_model import CoverProblem, restrict
from cleaning_cell.core.setup_sampling import pack_rows

BOUNDS = ('paper', 'strong')
BRANCHINGS = ('all', 'element')


@dataclass
class SearchResult:
    """A solver's answer.

    Attributes:
        options: chosen option indices of the CoverProblem, in execution order.
        cost: T, s (inf if no complete plan was found).
        lower_bound: s, a proved lower bound on the optimal T.
        proved: the search finished (B&B) / HiGHS reported optimal with gap 0 (MILP).
        gap: (cost - lower_bound) / cost, 0 when proved.
        solver: 'branch_and_bound' or 'milp'.
        time: s spent; time_to_best: s until the returned plan was found.
        n_expansions: nodes expanded (B&B); n_expansions_to_best: until the returned plan.
        status: a short word: 'optimal', 'time_limit', 'node_limit', 'infeasible'.
    """

    options: list[int]
    cost: float
    lower_bound: float
    proved: bool
    gap: float
    solver: str
    time: float
    time_to_best: float = 0.0
    n_expansions: int = 0
    n_expansions_to_best: int = 0
    status: str = ''
    extra: dict = field(default_factory=dict)


class _SearchStoppedError(Exception):
    pass


def relative_gap(cost: float, lower_bound: float) -> float:
    """(cost - lower_bound) / cost, clipped to [0, 1]; 1 if there is no plan."""
    if not math.isfinite(cost):
        return 1.0
    if cost <= 0:
        return 0.0
    return float(min(1.0, max(0.0, (cost - lower_bound) / cost)))


class _Search:
    """State of one search. Two element sets: all elements (area, contact, cleaning rates) and
    the required ones (feasibility, branching, bounds); covering the required covers all."""

    def __init__(self, pb: CoverProblem, time_limit: float, guiding: bool, pruning: bool,
                 forced_move: bool, bound: str, branching: str, max_expansions: int | None,
                 cutoff: float = math.inf):
        self.pb = pb
        self.guiding, self.pruning, self.forced = guiding, pruning, forced_move
        self.bound, self.branching = bound, branching
        self.max_expansions = max_expansions
        self.t0 = time.perf_counter()
        self.deadline = self.t0 + time_limit
        V, E = pb.option_cover.shape
        R = np.flatnonzero(pb.required)
        self.cover = pb.option_cover                                # (V, E)
        self.coverT = np.ascontiguousarray(pb.option_cover.T)       # (E, V)
        self.rcover = np.ascontiguousarray(pb.option_cover[:, R])   # (V, R)
        self.rcoverT = np.ascontiguousarray(self.rcover.T)          # (R, V)
        # sparse option -> elements, for the remaining totals of options
        self.sp_all = sp.csr_matrix(pb.option_cover, dtype=np.float64)     # (V, E)
        self.sp_req = sp.csr_matrix(self.rcover, dtype=np.float64)         # (V, R)
        self.cost = pb.option_cost
        self.area = pb.element_area
        self.contact = pb.element_contact
        # options of each pose, and the required elements each pose reaches
        poses = np.unique(pb.option_pose)
        self.pose_of = np.searchsorted(poses, pb.option_pose)
        self.pose_options = [np.flatnonzero(self.pose_of == p) for p in range(poses.size)]
        self.pose_cover = (np.array([self.rcover[o].any(axis=0) for o in self.pose_options])
                           if self.pose_options else np.zeros((0, R.size), dtype=bool))
        # state over all elements
        self.Pa = np.ones(E, dtype=bool)
        self.contact_rem = float(self.contact.sum())
        # state over required elements
        self.Pr = np.ones(R.size, dtype=bool)
        self.n_rem = int(R.size)
        self.counts = self.rcover.sum(axis=0).astype(np.int64)      # options left per element
        self.pcounts = self.pose_cover.sum(axis=0).astype(np.int64)  # poses left per element
        self.avail = np.ones(V, dtype=bool)
        # strong bound: required elements in greedy order (fewest options first, dearest
        # first), the options covering each and the cheapest of them
        self.min_cost = np.array([self.cost[self.rcoverT[e]].min() for e in range(R.size)]) \
            if V else np.zeros(R.size)
        self.ind_order = np.lexsort((-self.min_cost, self.counts)) if R.size \
            else np.zeros(0, np.int64)
        self.elem_opts = [np.flatnonzero(self.rcoverT[e]) for e in range(R.size)]
        self.best_cost = cutoff        # only plans cheaper than the cutoff are wanted
        self.cutoff = cutoff
        self.best: list[int] = []
        self.found = False
        self.curr: list[int] = []
        self.n_exp = 0
        self.n_exp_best = 0
        self.t_best = 0.0

    # ----------------------------------------------------------------- bounds
    def lower_bound(self) -> float:
        """Lower bound on the cost still to pay to clean what remains with the options left."""
        if self.n_rem == 0:
            return 0.0
        if self.bound == 'paper':
            live = np.flatnonzero(self.avail & self.touches_all())
            if not live.size:
                return math.inf
            _, rc = self.remaining(live)
            return float((self.cost[live] + rc).min())
        rn = np.rint(self.sp_req @ self.Pr.astype(np.float64)).astype(np.int64)
        live = self.avail & (rn > 0)
        if not live.any():
            return math.inf
        # counting bound
        most = int(rn[live].max())
        k = -(-self.n_rem // most)
        costs = self.cost[live]
        if k > costs.size:
            return math.inf
        lb_count = float(np.partition(costs, k - 1)[:k].sum())
        # dual-ascent bound: a feasible solution y of the LP dual (max sum y_e subject to
        # sum_{e in v} y_e <= c_v for every available option v), raised greedily
        slack = np.where(self.avail, self.cost, np.inf)
        lb_dual = 0.0
        for e in self.ind_order[self.Pr[self.ind_order]].tolist():
            opts = self.elem_opts[e]
            y = slack[opts].min()
            if not np.isfinite(y):
                return math.inf
            if y > 0.0:
                slack[opts] -= y
                lb_dual += y
        return self.contact_rem + max(lb_count, lb_dual)

    def remaining(self, opts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(area m^2, contact s) each option in ``opts`` would clean of what remains."""
        d = self.sp_all[opts] @ np.stack([self.area * self.Pa, self.contact * self.Pa], axis=1)
        return d[:, 0], d[:, 1]

    def touches_all(self) -> np.ndarray:
        """(V,) bool: options reaching some remaining element."""
        return (self.sp_all @ self.Pa.astype(np.float64)) > 0.5

    # ----------------------------------------------------------------- moves
    def _take(self, c: int, drop: np.ndarray) -> tuple:
        new = np.flatnonzero(self.cover[c] & self.Pa)
        self.Pa[new] = False
        d_contact = float(self.contact[new].sum())
        self.contact_rem -= d_contact
        rnew = np.flatnonzero(self.rcover[c] & self.Pr)
        self.Pr[rnew] = False
        self.n_rem -= rnew.size
        drop = drop[self.avail[drop]]
        self._drop(drop)
        return new, rnew, d_contact, drop

    def _undo(self, new: np.ndarray, rnew: np.ndarray, d_contact: float,
              drop: np.ndarray) -> None:
        self._restore(drop)
        self.Pa[new] = True
        self.contact_rem += d_contact
        self.Pr[rnew] = True
        self.n_rem += rnew.size

    def _drop(self, opts: np.ndarray) -> None:
        if opts.size:
            self.avail[opts] = False
            self.counts -= self.rcover[opts].sum(axis=0)

    def _restore(self, opts: np.ndarray) -> None:
        if opts.size:
            self.avail[opts] = True
            self.counts += self.rcover[opts].sum(axis=0)

    # ----------------------------------------------------------------- Alg. 2
    def add_setup(self, curr_cost: float) -> None:
        self.n_exp += 1
        if time.perf_counter() > self.deadline:                       # step 1
            raise _SearchStoppedError('time_limit')
        if self.max_expansions is not None and self.n_exp > self.max_expansions:
            raise _SearchStoppedError('node_limit')
        if self.n_rem == 0:                                           # steps 2-3
            if (not self.found and not math.isfinite(self.cutoff)) \
                    or curr_cost < self.best_cost - 1e-9 * abs(self.best_cost):
                self.found = True
                self.best_cost = curr_cost
                self.best = list(self.curr)
                self.n_exp_best = self.n_exp
                self.t_best = time.perf_counter() - self.t0
            return
        if self.pruning and (self.found or math.isfinite(self.cutoff)):   # step 4
            if curr_cost + self.lower_bound() >= self.best_cost - 1e-9 * abs(self.best_cost):
                return
        rem = np.flatnonzero(self.Pr)                                 # step 5
        if self.branching == 'element':
            cnt = self.counts[rem]
            e = rem[int(np.argmin(cnt))]
            if self.counts[e] == 0:
                return
            cands = np.flatnonzero(self.avail & self.rcoverT[e])
        else:
            e = -1
            if self.forced:
                pc = self.pcounts[rem]
                i = int(np.argmin(pc))
                if pc[i] == 0:
                    return
                if pc[i] == 1:
                    e = rem[i]
            if e >= 0:
                cands = np.flatnonzero(self.avail & self.rcoverT[e])
            else:
                cands = np.flatnonzero(self.avail & self.touches_all())
        if cands.size == 0:
            return
        if self.guiding:
            ra, rc = self.remaining(cands)
            rate = ra / np.maximum(self.cost[cands] + rc, 1e-300)
            cands = cands[np.lexsort((cands, -rate))]
        excluded: list[int] = []
        for c in cands.tolist():
            p = self.pose_of[c]
            state = self._take(c, self.pose_options[p])
            if self.branching == 'all':
                self.pcounts -= self.pose_cover[p]
            self.curr.append(c)
            try:
                self.add_setup(curr_cost + float(self.cost[c]) + state[2])
            finally:
                self.curr.pop()
                if self.branching == 'all':
                    self.pcounts += self.pose_cover[p]
                self._undo(*state)
            if self.branching == 'element':
                # later siblings skip this option: sets holding it were all searched above
                one = np.array([c], dtype=np.int64)
                if self.avail[c]:
                    self._drop(one)
                    excluded.append(c)
        self._restore(np.asarray(excluded, dtype=np.int64))


def branch_and_bound(pb: CoverProblem, time_limit: float = 60.0, guiding: bool = True,
                     pruning: bool = True, forced_move: bool = True, bound: str = 'strong',
                     branching: str = 'element', max_expansions: int | None = None,
                     lazy_rows: bool = False, cutoff: float = math.inf) -> SearchResult:
    """Algorithms 1-2: the cheapest plan found within ``time_limit`` s (T_max).

    Args:
        guiding: sort branches by cleaning rate R = area / (t_e + t_s) on the remaining patches.
        pruning: prune by current cost + lower bound >= best.
        forced_move: take the only setup left for a patch (branching='all'; element branching
            always does, being its generalisation).
        bound: 'paper' (t_s + min t_e) or 'strong' (see module docstring).
        branching: 'all' (the paper) or 'element'.
        max_expansions: stop after this many node expansions (None: no limit).
        lazy_rows: search restrictions to growing element sets (:func:`row_generation`)
            instead of the whole problem at once; exact, and far faster on big problems.
        cutoff: s, look only for plans cheaper than this (a plan of that cost is known); if
            the search ends without one, the result has cost inf, proved True and lower bound
            ``cutoff``.
    """
    if lazy_rows:
        def once(sub: CoverProblem, left: float, cut: float = math.inf) -> SearchResult:
            return branch_and_bound(sub, left, guiding, pruning, forced_move, bound, branching,
                                    max_expansions, cutoff=cut)
        return row_generation(pb, once, time_limit, 'branch_and_bound', use_cutoff=True)
    if bound not in BOUNDS:
        raise ValueError(f'bound {bound!r} unknown; use one of {list(BOUNDS)}')
    if branching not in BRANCHINGS:
        raise ValueError(f'branching {branching!r} unknown; use one of {list(BRANCHINGS)}')
    if not time_limit > 0:
        raise ValueError(f'time_limit must be > 0 s, got {time_limit!r}')
    s = _Search(pb, time_limit, guiding, pruning, forced_move, bound, branching, max_expansions,
                cutoff)
    root_bound = pb.contact_total
    status = 'optimal'
    if pb.n_elements:
        saved = s.bound
        s.bound = 'strong'
        root_bound = s.lower_bound()
        s.bound = saved
    try:
        s.add_setup(0.0)
    except _SearchStoppedError as stop:
        status = str(stop)
    elapsed = time.perf_counter() - s.t0
    proved = status == 'optimal'
    if proved and not math.isfinite(s.best_cost):
        status = 'infeasible'
    if not s.found:
        s.best_cost = math.inf
    if proved and not s.found and math.isfinite(cutoff):
        lb = cutoff                    # nothing cheaper than the cutoff exists
    else:
        lb = s.best_cost if proved else min(root_bound, s.best_cost)
    return SearchResult(options=pb.order(s.best), cost=s.best_cost, lower_bound=lb,
                        proved=proved and (math.isfinite(s.best_cost) or math.isfinite(cutoff)),
                        gap=0.0 if proved else relative_gap(s.best_cost, lb),
                        solver='branch_and_bound', time=elapsed, time_to_best=s.t_best,
                        n_expansions=s.n_exp, n_expansions_to_best=s.n_exp_best, status=status,
                        extra={'bound': bound, 'branching': branching, 'guiding': guiding,
                               'pruning': pruning, 'forced_move': forced_move,
                               'root_bound': root_bound})


# --------------------------------------------------------------------------- row generation

class _Packed:
    """Bit-packed views of a problem's option cover for the row-generation helpers."""

    def __init__(self, pb: CoverProblem):
        self.by_option = pack_rows(pb.option_cover)          # (V, words over elements)
        self.by_element = pack_rows(pb.option_cover.T)       # (E, words over options)
        self.width = pb.option_cover.sum(axis=1)             # elements each option covers
        self.n_options = pb.option_cover.sum(axis=0)         # options covering each element


def initial_rows(pb: CoverProblem, packed: _Packed | None = None, n_rare: int = 40,
                 n_spread: int = 40) -> NDArray[np.int64]:
    """Elements to start row generation with: a greedy set no option covers two of (they force
    distinct setups), the elements with the fewest options, and an even spread of the rest."""
    pk = packed or _Packed(pb)
    E = pb.n_elements
    order = np.argsort(pk.n_options, kind='stable')
    picked: list[int] = []
    used = np.zeros(pk.by_element.shape[1], dtype=np.uint64)
    for e in order.tolist():
        col = pk.by_element[e]
        if not np.any(col & used):
            picked.append(e)
            used |= col
    spread = np.linspace(0, E - 1, min(n_spread, E)).round().astype(np.int64)
    return np.unique(np.concatenate([np.asarray(picked, np.int64), order[:n_rare], spread]))


def _more_rows(pk: _Packed, uncovered: NDArray[np.int64], n_add: int) -> NDArray[np.int64]:
    """Up to ``n_add`` uncovered elements, fewest options first, skipping one whose options
    include all options of an element already picked (it would be covered with that one)."""
    order = uncovered[np.argsort(pk.n_options[uncovered], kind='stable')]
    picked: list[int] = []
    picked_words = np.empty((n_add, pk.by_element.shape[1]), dtype=np.uint64)
    for e in order.tolist():
        col = pk.by_element[e]
        k = len(picked)
        if k and not np.all(np.any(picked_words[:k] & ~col, axis=1)):
            continue
        picked_words[k] = col
        picked.append(e)
        if len(picked) >= n_add:
            break
    return np.asarray(picked, dtype=np.int64)


def _polish(pb: CoverProblem, pk: _Packed, options: list[int],
            max_rounds: int = 20) -> list[int]:
    """Swap options for ones of no greater cost (and a pose not in the plan) while that leaves
    fewer elements uncovered: a primal heuristic turning a plan of a restricted problem into a
    complete one of the same cost when it can."""
    chosen = list(options)
    W = pk.by_option
    for _ in range(max_rounds):
        count = pb.option_cover[chosen].sum(axis=0)
        missing_now = int((count == 0).sum())
        if missing_now == 0:
            break
        best = (missing_now, -1, -1)
        for i, v in enumerate(chosen):
            missing = (count - pb.option_cover[v]) == 0
            mw = pack_rows(missing[None, :])[0]
            left = int(missing.sum()) - np.bitwise_count(W & mw).sum(axis=1).astype(np.int64)
            others = [int(pb.option_pose[w]) for k, w in enumerate(chosen) if k != i]
            bad = (pb.option_cost > pb.option_cost[v] + 1e-12) | np.isin(pb.option_pose, others)
            left[bad] = np.iinfo(np.int64).max
            u = int(np.argmin(left))
            if left[u] < best[0]:
                best = (int(left[u]), i, u)
        if best[1] < 0:
            break
        chosen[best[1]] = best[2]
    return chosen


def _complete(pb: CoverProblem, pk: _Packed, options: list[int]) -> list[int]:
    """``options`` plus greedily chosen options (most new elements per second) until every
    element is covered: a feasible plan (an upper bound)."""
    chosen = list(options)
    covered = pb.option_cover[chosen].any(axis=0) if chosen else np.zeros(pb.n_elements, bool)
    while not covered.all():
        mw = pack_rows(~covered[None, :])[0]
        gain = np.bitwise_count(pk.by_option & mw).sum(axis=1) / np.maximum(pb.option_cost,
                                                                             1e-9)
        v = int(np.argmax(gain))
        chosen.append(v)
        covered |= pb.option_cover[v]
    return chosen


def row_generation(pb: CoverProblem, solve_restricted: Callable[..., SearchResult],
                   time_limit: float, solver: str, n_add: int = 12,
                   use_cutoff: bool = False) -> SearchResult:
    """Solve ``pb`` exactly by solving restrictions to growing element sets (lazy rows).

    Each round solves the problem over the current elements (options dominated there removed);
    a plan covering every element of ``pb`` is optimal for ``pb`` when the round proved its
    optimum; else the uncovered elements with the fewest options join and the round repeats.
    At the time limit: the best complete plan seen (rounds' plans completed greedily) and the
    best lower bound of the rounds. With ``use_cutoff``, ``solve_restricted(sub, seconds,
    cutoff)`` is told the cost of the best complete plan (in the restricted problem's terms) and
    looks only for cheaper plans: finding none proves that plan optimal.
    """
    t0 = time.perf_counter()
    deadline = t0 + time_limit
    if pb.n_elements == 0:
        return SearchResult([], pb.contact_total, pb.contact_total, True, 0.0, solver, 0.0,
                            status='optimal')
    pk = _Packed(pb)
    rows = initial_rows(pb, pk)
    best: list[int] | None = None
    best_cost = math.inf
    lb_fixed = 0.0
    n_exp = 0
    rounds = 0
    status = 'time_limit'
    proved = False
    while True:
        left = deadline - time.perf_counter()
        if left <= 0:
            break
        rounds += 1
        sub, idx = restrict(pb, rows, pk.width)
        if use_cutoff and math.isfinite(best_cost):
            res = solve_restricted(sub, left, best_cost - pb.contact_total + sub.contact_total)
        else:
            res = solve_restricted(sub, left)
        n_exp += res.n_expansions
        if math.isfinite(res.lower_bound):
            lb_fixed = max(lb_fixed, res.lower_bound - sub.contact_total)
        if not math.isfinite(res.cost):
            if res.proved and best_cost <= (pb.contact_total + lb_fixed) * (1 + 1e-12) + 1e-9:
                proved, status = True, 'optimal'      # nothing beats the best complete plan
            break
        opts = [int(idx[v]) for v in res.options]
        covered = pb.option_cover[opts].any(axis=0)       # covers every row of this round
        if covered.all():
            full = opts
        else:                                             # an upper bound meanwhile
            full = _polish(pb, pk, opts)
            if not pb.option_cover[full].any(axis=0).all():
                full = _complete(pb, pk, full)
        c = pb.plan_cost(full)
        if c < best_cost:
            best, best_cost = full, c
        if res.proved:
            lb_fixed = max(lb_fixed, res.cost - sub.contact_total)
        if best_cost <= (pb.contact_total + lb_fixed) * (1.0 + 1e-12) + 1e-9:
            proved, status = True, 'optimal'       # a complete plan meets the lower bound
            break
        if covered.all() or not res.proved:
            break                  # (not proved: the restricted solve ran out of time)
        rows = np.union1d(rows, _more_rows(pk, np.flatnonzero(~covered), n_add))
    lb = min(best_cost, pb.contact_total + lb_fixed)
    elapsed = time.perf_counter() - t0
    return SearchResult(options=pb.order(best or []), cost=best_cost, lower_bound=lb,
                        proved=proved, gap=0.0 if proved else relative_gap(best_cost, lb),
                        solver=solver, time=elapsed, time_to_best=elapsed, n_expansions=n_exp,
                        status=status, extra={'rounds': rounds, 'rows': int(rows.size)})
