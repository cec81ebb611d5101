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
  sum of that many cheapest option costs, and (c) a Lagrangian bound (cover rows relaxed, each
  pose at most once; multipliers set at the root by subgradient ascent), each rounded up to the
  common step of the option costs. The Lagrangian reduced costs also drop branches that cannot
  beat the incumbent, and its multipliers drive a greedy primal heuristic at the root. The
  paper's bound is t_s + min t_e of one more setup.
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

from cleaning_cell.core.setups.cost_model import CoverProblem, restrict
from cleaning_cell.core.setups.setup_sampling import pack_rows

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


def _cost_step(cost: np.ndarray) -> float:
    """The largest g > 0 with every cost an integer multiple of g (up to 1e-9 relative), 0 if
    there is none worth using (costs not on a grid of 1e-6)."""
    c = np.asarray(cost, dtype=np.float64)
    if not c.size or not np.isfinite(c).all() or (c <= 0).any():
        return 0.0
    q = np.rint(c * 1e6)
    if np.any(np.abs(q - c * 1e6) > 1e-6 * np.maximum(q, 1.0)):
        return 0.0
    g = int(np.gcd.reduce(q.astype(np.int64)))
    step = g / 1e6
    ok = np.abs(c / step - np.rint(c / step)) <= 1e-9 * np.rint(c / step)
    return float(step) if g > 0 and ok.all() else 0.0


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
        # Lagrangian bound (bound='strong'): options grouped by pose, multipliers set at the
        # root by subgradient ascent (:meth:`set_multipliers`); costs' common step for rounding
        self.pose_perm = np.argsort(self.pose_of, kind='stable')
        ps = self.pose_of[self.pose_perm]
        self.pose_starts = np.flatnonzero(np.r_[True, ps[1:] != ps[:-1]]) if V \
            else np.zeros(0, np.int64)
        self.spT_req = sp.csr_matrix(self.rcoverT, dtype=np.float64)         # (R, V)
        self.u: np.ndarray | None = None
        self.step = _cost_step(self.cost)
        self.rc = np.zeros(V)
        self.lag = -math.inf
        self.floor = -math.inf         # a known lower bound of the option costs of any plan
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
        lb = max(lb_count, lb_dual)
        if self.u is not None:
            lag, self.rc = self.lagrangian(self.u * self.Pr)
            self.lag = lag
            lb = max(lb, lag)
        return self.contact_rem + self.round_up(lb)

    def reduced_cost_bounds(self, cands: np.ndarray) -> np.ndarray:
        """(len(cands),) lower bounds of the option costs still to pay by a completion taking
        each candidate: the Lagrangian bound of the last :meth:`lower_bound` with that option
        forced in (its reduced cost in place of its pose's term)."""
        rc = self.rc
        neg = np.where(self.avail, np.minimum(rc, 0.0), 0.0)
        mins = np.minimum.reduceat(neg[self.pose_perm], self.pose_starts)
        pose_min = np.empty_like(mins)
        pose_min[self.pose_of[self.pose_perm[self.pose_starts]]] = mins
        return self.lag - pose_min[self.pose_of[cands]] + rc[cands]

    def round_up(self, lb: float) -> float:
        """``lb`` raised to the next multiple of the common step of the option costs (a sum of
        option costs is such a multiple)."""
        if self.step > 0.0 and math.isfinite(lb):
            return self.step * math.ceil(lb / self.step - 1e-6)
        return lb

    def lagrangian(self, u: np.ndarray) -> tuple[float, np.ndarray]:
        """(L(u), reduced costs): the Lagrangian bound of the remaining covering problem with
        multipliers ``u`` >= 0 on the required elements (0 on covered ones), each pose at most
        once: sum u_e + sum over poses of min(0, least reduced cost c_v - u(v) of its
        available options). A lower bound for any such ``u``."""
        rc = self.cost - self.sp_req @ u
        neg = np.where(self.avail, np.minimum(rc, 0.0), 0.0)
        if not neg.size:
            return float(u.sum()), rc
        mins = np.minimum.reduceat(neg[self.pose_perm], self.pose_starts)
        return float(u.sum() + mins.sum()), rc

    def set_multipliers(self, ub: float, iters: int = 2000, patience: int = 50,
                        lam0: float = 2.0) -> float:
        """Subgradient ascent on L(u) at the root (``ub``: an upper bound of the fixed cost);
        keeps the best multipliers for the node bounds. Each improvement of L(u) also offers
        the greedy plan weighting elements by u (a Lagrangian primal heuristic) as incumbent.
        Returns the best L(u)."""
        V, R = self.rcover.shape
        if not (V and R):
            return 0.0
        width = np.maximum(self.rcover.sum(axis=1), 1)
        u = np.array([(self.cost[o] / width[o]).min() for o in self.elem_opts])
        best_l, best_u = -math.inf, u.copy()
        lam, stall, tried = lam0, 0, -10
        for it in range(iters):
            lval, rc = self.lagrangian(u)
            if lval > best_l + 1e-9:
                best_l, best_u, stall = lval, u.copy(), 0
                if it >= tried + 10 and self.offer(self.greedy_plan(u)):
                    ub = min(ub, self.best_cost - self.pb.contact_total)
                    if self.at_floor():
                        break
                tried = it if it >= tried + 10 else tried
            else:
                stall += 1
                if stall >= patience:
                    lam, stall = lam / 2.0, 0
                    if lam < 1e-4:
                        break
            if math.isfinite(ub) and self.round_up(best_l) >= ub - 1e-9:
                break
            # x(u): in each pose the option of least negative reduced cost
            rcp = np.where(self.avail, rc, np.inf)[self.pose_perm]
            mins = np.minimum.reduceat(rcp, self.pose_starts)
            sizes = np.diff(np.r_[self.pose_starts, rcp.size])
            pick = (rcp <= np.repeat(mins, sizes)) & (rcp < 0.0)
            x = np.zeros(V)
            x[self.pose_perm[pick]] = 1.0
            g = 1.0 - self.spT_req @ x
            g[(u <= 0.0) & (g < 0.0)] = 0.0
            norm = float(g @ g)
            if norm == 0.0:
                break
            target = ub if math.isfinite(ub) else 1.05 * abs(best_l) + 1.0
            u = np.maximum(0.0, u + lam * max(target - lval, 1e-6 * abs(target)) / norm * g)
        self.u = best_u
        return best_l

    def remaining(self, opts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(area m^2, contact s) each option in ``opts`` would clean of what remains."""
        d = self.sp_all[opts] @ np.stack([self.area * self.Pa, self.contact * self.Pa], axis=1)
        return d[:, 0], d[:, 1]

    def touches_all(self) -> np.ndarray:
        """(V,) bool: options reaching some remaining element."""
        return (self.sp_all @ self.Pa.astype(np.float64)) > 0.5

    # ----------------------------------------------------------------- plans
    def is_plan(self, options: list[int]) -> bool:
        """``options`` cover every required element, each pose at most once."""
        if not options:
            return self.rcover.shape[1] == 0
        opts = np.asarray(options, dtype=np.int64)
        return bool(self.rcover[opts].any(axis=0).all()
                    and np.unique(self.pose_of[opts]).size == opts.size)

    def greedy_plan(self, weight: np.ndarray | None = None,
                    start: list[int] | None = None) -> list[int]:
        """A plan by greedy covering (most ``weight`` of new required elements per cost,
        default weight 1; a pose once) from the options ``start``, its redundant options
        dropped dearest first ([] if stuck)."""
        V, R = self.rcover.shape
        w = np.ones(R) if weight is None else np.maximum(weight, 1e-9)
        left = np.ones(R, dtype=bool)
        free = np.ones(V, dtype=bool)
        chosen: list[int] = []
        for v in start or []:              # a partial plan to complete (poses kept distinct)
            if 0 <= v < V and free[v]:
                chosen.append(int(v))
                left &= ~self.rcover[v]
                free[self.pose_options[self.pose_of[v]]] = False
        while left.any():
            gain = self.sp_req @ (left * w)
            score = np.where(free & (gain > 0.0), gain / np.maximum(self.cost, 1e-9), -1.0)
            v = int(np.argmax(score))
            if score[v] < 0:
                return []
            chosen.append(v)
            left &= ~self.rcover[v]
            free[self.pose_options[self.pose_of[v]]] = False
        return self._prune_redundant(chosen)

    def _prune_redundant(self, chosen: list[int]) -> list[int]:
        for v in sorted(chosen, key=lambda w: -self.cost[w]):
            rest = [w for w in chosen if w != v]
            if rest and self.rcover[rest].any(axis=0).all():
                chosen = rest
        return chosen

    def at_floor(self) -> bool:
        """The best plan's option costs reach the known lower bound ``floor``: it is optimal."""
        fixed = self.best_cost - self.pb.contact_total
        return self.found and fixed <= self.floor * (1.0 + 1e-12) + 1e-9

    def offer(self, options: list[int]) -> bool:
        """Take ``options`` as the incumbent if it is a plan cheaper than the best so far."""
        if not self.is_plan(options):
            return False
        c = float(self.cost[options].sum()) + self.contact_rem if options else self.contact_rem
        if c < self.best_cost and (not math.isfinite(self.best_cost)
                                   or c < self.best_cost - 1e-9 * abs(self.best_cost)):
            self.found, self.best_cost, self.best = True, c, list(options)
            self.t_best = time.perf_counter() - self.t0
            return True
        return False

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
                if self.at_floor():
                    raise _SearchStoppedError('optimal')
            return
        pruned_by_rc = False
        if self.pruning and (self.found or math.isfinite(self.cutoff)):   # step 4
            if curr_cost + self.lower_bound() >= self.best_cost - 1e-9 * abs(self.best_cost):
                return
            pruned_by_rc = self.u is not None and self.bound == 'strong'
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
        if pruned_by_rc and cands.size:
            # drop the options no completion improving on the best can take
            lb_c = np.array([self.round_up(x) for x in self.reduced_cost_bounds(cands)])
            cands = cands[curr_cost + self.contact_rem + lb_c
                          < self.best_cost - 1e-9 * abs(self.best_cost)]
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
                     lazy_rows: bool = False, cutoff: float = math.inf,
                     floor: float = -math.inf,
                     incumbent: list[int] | None = None) -> SearchResult:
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
        floor: s, a known lower bound of the option costs (contact excluded) of every plan,
            e.g. the optimum of a restriction of ``pb``: the search stops as soon as it finds a
            plan that cheap (it is optimal).
        incumbent: options of ``pb``, a (partial) plan to start from (bound='strong' with
            pruning): completed greedily, it is the first incumbent if cheaper than the cutoff.

    With bound='strong' and pruning, the root also runs a greedy primal heuristic (its plan is
    the first incumbent) and sets the multipliers of the Lagrangian bound.
    """
    if lazy_rows:
        def once(sub: CoverProblem, left: float, cut: float = math.inf,
                 floor: float = -math.inf, incumbent: list[int] | None = None) -> SearchResult:
            return branch_and_bound(sub, left, guiding, pruning, forced_move, bound, branching,
                                    max_expansions, cutoff=cut, floor=floor, incumbent=incumbent)
        return row_generation(pb, once, time_limit, 'branch_and_bound', use_cutoff=True,
                              pass_floor=True, warm_start=True)
    if bound not in BOUNDS:
        raise ValueError(f'bound {bound!r} unknown; use one of {list(BOUNDS)}')
    if branching not in BRANCHINGS:
        raise ValueError(f'branching {branching!r} unknown; use one of {list(BRANCHINGS)}')
    if not time_limit > 0:
        raise ValueError(f'time_limit must be > 0 s, got {time_limit!r}')
    s = _Search(pb, time_limit, guiding, pruning, forced_move, bound, branching, max_expansions,
                cutoff)
    s.floor = floor
    root_bound = pb.contact_total
    status = 'optimal'
    try:
        if pb.n_elements and bound == 'strong' and pruning:
            for start in ([incumbent] if incumbent else []) + [None]:
                s.offer(s.greedy_plan(start=start))
            if s.at_floor():
                raise _SearchStoppedError('optimal')
            s.set_multipliers(s.best_cost - pb.contact_total)
        if pb.n_elements:
            saved = s.bound
            s.bound = 'strong'
            root_bound = s.lower_bound()
            s.bound = saved
        s.add_setup(0.0)
    except _SearchStoppedError as stop:
        status = str(stop)
    elapsed = time.perf_counter() - s.t0
    proved = status == 'optimal'
    if proved and not math.isfinite(s.best_cost):
        status = 'infeasible'
    if not s.found:
        s.best_cost = math.inf
    else:                 # the same sum for the same plan, however it was found
        s.best_cost = pb.plan_cost(s.best)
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


def _map_options(pb: CoverProblem, sub: CoverProblem, idx: NDArray[np.int64],
                 rows: NDArray[np.int64], options: list[int]) -> list[int]:
    """Options of ``sub`` (the restriction of ``pb`` to ``rows``, its options ``idx`` of
    ``pb``) standing for ``options`` of ``pb``: the same option if kept, else the cheapest kept
    one covering at least as much of ``rows`` at no greater cost."""
    out = []
    for v in options:
        k = int(np.searchsorted(idx, v))
        if k < idx.size and idx[k] == v:
            out.append(k)
            continue
        need = pb.option_cover[v, rows]
        ok = ~np.any(need & ~sub.option_cover, axis=1) & (sub.option_cost
                                                          <= pb.option_cost[v] + 1e-12)
        if ok.any():
            cand = np.flatnonzero(ok)
            out.append(int(cand[np.argmin(sub.option_cost[cand])]))
    return out


def row_generation(pb: CoverProblem, solve_restricted: Callable[..., SearchResult],
                   time_limit: float, solver: str, n_add: int = 12,
                   use_cutoff: bool = False, pass_floor: bool = False,
                   warm_start: bool = False, lower_bound: float = 0.0) -> SearchResult:
    """Solve ``pb`` exactly by solving restrictions to growing element sets (lazy rows).

    Each round solves the problem over the current elements (options dominated there removed);
    a plan covering every element of ``pb`` is optimal for ``pb`` when the round proved its
    optimum; else the uncovered elements with the fewest options join and the round repeats.
    At the time limit: the best complete plan seen (rounds' plans completed greedily) and the
    best lower bound of the rounds. With ``use_cutoff``, ``solve_restricted(sub, seconds,
    cutoff)`` is told the cost of the best complete plan (in the restricted problem's terms) and
    looks only for cheaper plans: finding none proves that plan optimal. With ``pass_floor``,
    ``solve_restricted(sub, seconds, floor=...)`` is told the best lower bound so far (fixed
    costs, without contact time): a restriction to more elements costs at least that much.
    With ``warm_start``, ``solve_restricted(..., incumbent=...)`` is given the previous round's
    plan, in the options of this round's problem (each option or one dominating it there).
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
    lb_fixed = max(0.0, float(lower_bound))   # a known bound of the fixed costs (no contact)
    n_exp = 0
    rounds = 0
    prev: list[int] = []
    status = 'time_limit'
    proved = False
    while True:
        left = deadline - time.perf_counter()
        if left <= 0:
            break
        rounds += 1
        sub, idx = restrict(pb, rows, pk.width)
        args: list = []
        kw: dict = {}
        if use_cutoff and math.isfinite(best_cost):
            args.append(best_cost - pb.contact_total + sub.contact_total)
        if pass_floor:
            kw['floor'] = lb_fixed
        if warm_start and prev:
            kw['incumbent'] = _map_options(pb, sub, idx, rows, prev)
        res = solve_restricted(sub, left, *args, **kw)
        n_exp += res.n_expansions
        if math.isfinite(res.lower_bound):
            lb_fixed = max(lb_fixed, res.lower_bound - sub.contact_total)
        if not math.isfinite(res.cost):
            if res.proved and best_cost <= (pb.contact_total + lb_fixed) * (1 + 1e-12) + 1e-9:
                proved, status = True, 'optimal'      # nothing beats the best complete plan
            break
        opts = [int(idx[v]) for v in res.options]
        prev = opts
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
