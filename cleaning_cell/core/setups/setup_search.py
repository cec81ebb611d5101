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

The code, by part: ``_Incidence`` (the problem's fixed arrays: which option covers which
element, poses, costs), ``_Remaining`` (a node's state: what is left to clean, which options are
open; taken and undone along the depth-first path), ``_LowerBounds`` (the pruning bounds, step
4), ``_GreedyCover`` (the primal heuristic: first incumbents), and ``_Search`` (the incumbent,
the branching of step 5 and the recursion of Alg. 2, ``add_setup``). :func:`branch_and_bound`
runs one search; :func:`row_generation` solves growing restrictions of a problem with it.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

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


# --------------------------------------------------------------------------- the search's parts
#
# Sizes: V options, E elements, R required elements (a subset of the E), P poses. A plan takes
# options of distinct poses covering every required element; its cost (s) is the sum of the
# option costs plus the contact time of all elements (the same for every complete plan).

class _Incidence:
    """The fixed data of one problem, in the layouts the search reads: which option covers
    which (required) element, dense and sparse, the options of each pose, and costs."""

    def __init__(self, pb: CoverProblem):
        n_options = pb.option_cover.shape[0]
        required = np.flatnonzero(pb.required)
        self.n_options, self.n_required = n_options, int(required.size)
        self.option_cost = pb.option_cost                                   # (V,) s
        self.element_area = pb.element_area                                 # (E,) m^2
        self.element_contact = pb.element_contact                           # (E,) s
        self.covers = pb.option_cover                                       # (V, E) bool
        self.covers_required = np.ascontiguousarray(pb.option_cover[:, required])  # (V, R)
        self.required_covered_by = np.ascontiguousarray(self.covers_required.T)    # (R, V)
        self.covers_sparse = sp.csr_matrix(pb.option_cover, dtype=np.float64)      # (V, E)
        self.covers_required_sparse = sp.csr_matrix(self.covers_required,
                                                    dtype=np.float64)              # (V, R)
        self.required_covered_by_sparse = sp.csr_matrix(self.required_covered_by,
                                                        dtype=np.float64)          # (R, V)
        # poses: pose_of[v] in 0..P-1; the options of each pose; the required elements a pose
        # reaches with any of its options
        poses = np.unique(pb.option_pose)
        self.pose_of = np.searchsorted(poses, pb.option_pose)                      # (V,)
        self.options_of_pose = [np.flatnonzero(self.pose_of == p) for p in range(poses.size)]
        self.pose_covers_required = (                                              # (P, R)
            np.array([self.covers_required[o].any(axis=0) for o in self.options_of_pose])
            if self.options_of_pose else np.zeros((0, required.size), dtype=bool))
        # the options sorted by pose (stable) and where each pose's run starts in that order:
        # per-pose minima by np.minimum.reduceat
        self.options_by_pose = np.argsort(self.pose_of, kind='stable')            # (V,)
        sorted_poses = self.pose_of[self.options_by_pose]
        self.pose_run_starts = (np.flatnonzero(np.r_[True, sorted_poses[1:] != sorted_poses[:-1]])
                                if n_options else np.zeros(0, np.int64))           # (P,)
        self.options_of_required = [np.flatnonzero(self.required_covered_by[e])
                                    for e in range(required.size)]                 # R x (k,)
        self.cost_step = _cost_step(self.option_cost)       # s, 0: the costs share no step

    def per_pose_min(self, values: np.ndarray) -> np.ndarray:
        """(P,) the least of ``values`` (V,) over each pose's options, in pose_run order."""
        return np.minimum.reduceat(values[self.options_by_pose], self.pose_run_starts)


class _Step(NamedTuple):
    """What taking one option changed (undone in reverse)."""

    cleaned: np.ndarray            # elements it covered first (indices into E)
    cleaned_required: np.ndarray   # required elements it covered first (indices into R)
    contact: float                 # s, contact time of ``cleaned``
    dropped: np.ndarray            # options it made unavailable (its pose's options)


class _Remaining:
    """The state of a search node: what is still to clean and which options are still open.

    Attributes:
        left: (E,) bool, element not covered yet; required_left: (R,) bool, the same for the
            required elements; n_required_left: their count.
        contact_left: s, contact time of the elements ``left``.
        available: (V,) bool, option still selectable (its pose unused, not excluded).
        options_left: (R,) int, available options covering each required element.
        poses_left: (R,) int, unused poses reaching each required element (maintained by the
            paper's branching only: the forced move).
    """

    def __init__(self, inc: _Incidence):
        self.inc = inc
        self.left = np.ones(inc.covers.shape[1], dtype=bool)
        self.contact_left = float(inc.element_contact.sum())
        self.required_left = np.ones(inc.n_required, dtype=bool)
        self.n_required_left = inc.n_required
        self.available = np.ones(inc.n_options, dtype=bool)
        self.options_left = inc.covers_required.sum(axis=0).astype(np.int64)
        self.poses_left = inc.pose_covers_required.sum(axis=0).astype(np.int64)

    def take(self, option: int, drop: np.ndarray) -> _Step:
        """Cover what ``option`` covers and make the options ``drop`` unavailable."""
        inc = self.inc
        cleaned = np.flatnonzero(inc.covers[option] & self.left)
        self.left[cleaned] = False
        contact = float(inc.element_contact[cleaned].sum())
        self.contact_left -= contact
        cleaned_required = np.flatnonzero(inc.covers_required[option] & self.required_left)
        self.required_left[cleaned_required] = False
        self.n_required_left -= cleaned_required.size
        drop = drop[self.available[drop]]
        self.exclude(drop)
        return _Step(cleaned, cleaned_required, contact, drop)

    def undo(self, step: _Step) -> None:
        """Reverse :meth:`take`."""
        self.include(step.dropped)
        self.left[step.cleaned] = True
        self.contact_left += step.contact
        self.required_left[step.cleaned_required] = True
        self.n_required_left += step.cleaned_required.size

    def exclude(self, options: np.ndarray) -> None:
        """Make available ``options`` unavailable."""
        if options.size:
            self.available[options] = False
            self.options_left -= self.inc.covers_required[options].sum(axis=0)

    def include(self, options: np.ndarray) -> None:
        """Reverse :meth:`exclude`."""
        if options.size:
            self.available[options] = True
            self.options_left += self.inc.covers_required[options].sum(axis=0)

    def gain(self, options: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(area m^2, contact s), each (len(options),): what each option would clean of what
        is left."""
        inc = self.inc
        d = inc.covers_sparse[options] @ np.stack([inc.element_area * self.left,
                                                   inc.element_contact * self.left], axis=1)
        return d[:, 0], d[:, 1]

    def touching(self) -> np.ndarray:
        """(V,) bool: options covering some element left."""
        return (self.inc.covers_sparse @ self.left.astype(np.float64)) > 0.5


class _LowerBounds:
    """Lower bounds (s) on the cost still to pay at a node (the pruning heuristic, step 4).

    ``'paper'``: the cheapest option cost plus the contact it would clean. ``'strong'``: the
    contact time left plus the largest of the counting, dual-ascent and (after
    :meth:`set_multipliers`) Lagrangian bounds of the option costs, rounded up to the costs'
    common step (module docstring).

    Attributes:
        multipliers: (R,) Lagrange multipliers u >= 0 (s per element) set at the root, or None.
        reduced_costs: (V,) s, c_v - u(v) of the last Lagrangian bound evaluated.
        lagrangian_value: s, that bound (option costs only).
    """

    def __init__(self, inc: _Incidence, node: _Remaining, kind: str):
        self.inc, self.node, self.kind = inc, node, kind
        # the dual ascent raises the required elements in this order: fewest options first,
        # then dearest cheapest option first
        self.cheapest_option = (np.array([inc.option_cost[inc.required_covered_by[e]].min()
                                          for e in range(inc.n_required)])
                                if inc.n_options else np.zeros(inc.n_required))   # (R,) s
        self.dual_order = (np.lexsort((-self.cheapest_option, node.options_left))
                           if inc.n_required else np.zeros(0, np.int64))        # (R,)
        self.multipliers: np.ndarray | None = None
        self.reduced_costs = np.zeros(inc.n_options)
        self.lagrangian_value = -math.inf

    def cost_to_go(self, kind: str | None = None) -> float:
        """s, a lower bound on the cost still to pay to clean what is left with the available
        options (inf: it cannot be cleaned); ``kind`` defaults to this search's bound."""
        node = self.node
        if node.n_required_left == 0:
            return 0.0
        if (kind or self.kind) == 'paper':
            return self._paper()
        # required elements left each option covers
        n_new = np.rint(self.inc.covers_required_sparse
                        @ node.required_left.astype(np.float64)).astype(np.int64)    # (V,)
        live = node.available & (n_new > 0)
        if not live.any():
            return math.inf
        lb_count = self._counting(n_new, live)
        if not math.isfinite(lb_count):
            return math.inf
        lb_dual = self._dual_ascent()
        if not math.isfinite(lb_dual):
            return math.inf
        lb = max(lb_count, lb_dual)
        if self.multipliers is not None:
            self.lagrangian_value, self.reduced_costs = self.lagrangian(
                self.multipliers * node.required_left)
            lb = max(lb, self.lagrangian_value)
        return node.contact_left + self.round_up(lb)

    def _paper(self) -> float:
        """The paper's bound: the least option cost plus the contact it would clean, over the
        available options touching what is left (one more setup at least)."""
        live = np.flatnonzero(self.node.available & self.node.touching())
        if not live.size:
            return math.inf
        _, contact = self.node.gain(live)
        return float((self.inc.option_cost[live] + contact).min())

    def _counting(self, n_new: np.ndarray, live: np.ndarray) -> float:
        """At least ceil(required left / most any live option covers) options, so at least
        the sum of that many cheapest live option costs (inf: not that many)."""
        most = int(n_new[live].max())
        k = -(-self.node.n_required_left // most)
        costs = self.inc.option_cost[live]
        if k > costs.size:
            return math.inf
        return float(np.partition(costs, k - 1)[:k].sum())

    def _dual_ascent(self) -> float:
        """A feasible solution y of the LP dual of covering what is left (max sum y_e subject
        to sum_{e in v} y_e <= c_v for every available option v), raised greedily element by
        element in ``dual_order``; its value sum y_e (inf: an element has no option left)."""
        node, inc = self.node, self.inc
        slack = np.where(node.available, inc.option_cost, np.inf)
        total = 0.0
        for e in self.dual_order[node.required_left[self.dual_order]].tolist():
            opts = inc.options_of_required[e]
            y = slack[opts].min()
            if not np.isfinite(y):
                return math.inf
            if y > 0.0:
                slack[opts] -= y
                total += y
        return total

    def lagrangian(self, u: np.ndarray) -> tuple[float, np.ndarray]:
        """(L(u) s, reduced costs (V,) s): the Lagrangian bound of covering what is left with
        multipliers ``u`` (R,) >= 0 on the required elements (0 on covered ones), each pose at
        most once: sum u_e + sum over poses of min(0, least reduced cost c_v - u(v) of its
        available options). A lower bound for any such ``u``."""
        reduced = self.inc.option_cost - self.inc.covers_required_sparse @ u
        negative = np.where(self.node.available, np.minimum(reduced, 0.0), 0.0)
        if not negative.size:
            return float(u.sum()), reduced
        return float(u.sum() + self.inc.per_pose_min(negative).sum()), reduced

    def reduced_cost_bounds(self, cands: np.ndarray) -> np.ndarray:
        """(len(cands),) s: lower bounds of the option costs still to pay by a completion taking
        each candidate: the Lagrangian bound of the last :meth:`cost_to_go` with that option
        forced in (its reduced cost in place of its pose's term)."""
        inc = self.inc
        reduced = self.reduced_costs
        negative = np.where(self.node.available, np.minimum(reduced, 0.0), 0.0)
        run_min = inc.per_pose_min(negative)
        pose_min = np.empty_like(run_min)
        pose_min[inc.pose_of[inc.options_by_pose[inc.pose_run_starts]]] = run_min
        return self.lagrangian_value - pose_min[inc.pose_of[cands]] + reduced[cands]

    def round_up(self, lb: float) -> float:
        """``lb`` raised to the next multiple of the common step of the option costs (a sum of
        option costs is such a multiple)."""
        step = self.inc.cost_step
        if step > 0.0 and math.isfinite(lb):
            return step * math.ceil(lb / step - 1e-6)
        return lb

    def set_multipliers(self, upper_bound: float,
                        on_better: Callable[[np.ndarray], tuple[float | None, bool]],
                        iters: int = 2000, patience: int = 50, step0: float = 2.0) -> float:
        """Subgradient ascent on L(u) at the root; keeps the best multipliers for the node
        bounds and returns the best L(u) (s).

        ``upper_bound``: s, the option costs of a known plan (inf: none). Every 10th iteration
        or later that improves L(u), ``on_better(u)`` (the primal heuristic) may find a plan:
        it returns (the new plan's option costs or None, whether the search can stop).
        """
        inc = self.inc
        if not (inc.n_options and inc.n_required):
            return 0.0
        width = np.maximum(inc.covers_required.sum(axis=1), 1)      # (V,) elements per option
        u = np.array([(inc.option_cost[o] / width[o]).min() for o in inc.options_of_required])
        best_value, best_u = -math.inf, u.copy()
        step, stall, last_offer = step0, 0, -10
        for it in range(iters):
            value, reduced = self.lagrangian(u)
            if value > best_value + 1e-9:
                best_value, best_u, stall = value, u.copy(), 0
                if it >= last_offer + 10:
                    last_offer = it
                    new_bound, stop = on_better(u)
                    if new_bound is not None:
                        upper_bound = min(upper_bound, new_bound)
                        if stop:
                            break
            else:
                stall += 1
                if stall >= patience:
                    step, stall = step / 2.0, 0
                    if step < 1e-4:
                        break
            if math.isfinite(upper_bound) and self.round_up(best_value) >= upper_bound - 1e-9:
                break
            # x(u): in each pose the option of least negative reduced cost
            by_pose = np.where(self.node.available, reduced, np.inf)[inc.options_by_pose]
            run_min = np.minimum.reduceat(by_pose, inc.pose_run_starts)
            run_len = np.diff(np.r_[inc.pose_run_starts, by_pose.size])
            pick = (by_pose <= np.repeat(run_min, run_len)) & (by_pose < 0.0)
            x = np.zeros(inc.n_options)
            x[inc.options_by_pose[pick]] = 1.0
            subgradient = 1.0 - inc.required_covered_by_sparse @ x            # (R,)
            subgradient[(u <= 0.0) & (subgradient < 0.0)] = 0.0
            norm = float(subgradient @ subgradient)
            if norm == 0.0:
                break
            target = upper_bound if math.isfinite(upper_bound) else 1.05 * abs(best_value) + 1.0
            u = np.maximum(0.0, u + step * max(target - value, 1e-6 * abs(target)) / norm
                           * subgradient)
        self.multipliers = best_u
        return best_value


class _GreedyCover:
    """The primal heuristic: complete plans by greedy covering, for a first incumbent."""

    def __init__(self, inc: _Incidence):
        self.inc = inc

    def is_plan(self, options: list[int]) -> bool:
        """``options`` cover every required element, each pose at most once."""
        inc = self.inc
        if not options:
            return inc.n_required == 0
        opts = np.asarray(options, dtype=np.int64)
        return bool(inc.covers_required[opts].any(axis=0).all()
                    and np.unique(inc.pose_of[opts]).size == opts.size)

    def plan(self, weight: np.ndarray | None = None,
             start: list[int] | None = None) -> list[int]:
        """A plan by greedy covering (most ``weight`` (R,) of new required elements per second
        of option cost, default weight 1; a pose once) from the options ``start``, its
        redundant options dropped dearest first ([] if stuck)."""
        inc = self.inc
        w = np.ones(inc.n_required) if weight is None else np.maximum(weight, 1e-9)
        left = np.ones(inc.n_required, dtype=bool)
        free = np.ones(inc.n_options, dtype=bool)
        chosen: list[int] = []
        for v in start or []:              # a partial plan to complete (poses kept distinct)
            if 0 <= v < inc.n_options and free[v]:
                chosen.append(int(v))
                left &= ~inc.covers_required[v]
                free[inc.options_of_pose[inc.pose_of[v]]] = False
        while left.any():
            gain = inc.covers_required_sparse @ (left * w)
            score = np.where(free & (gain > 0.0), gain / np.maximum(inc.option_cost, 1e-9), -1.0)
            v = int(np.argmax(score))
            if score[v] < 0:
                return []
            chosen.append(v)
            left &= ~inc.covers_required[v]
            free[inc.options_of_pose[inc.pose_of[v]]] = False
        return self._drop_redundant(chosen)

    def _drop_redundant(self, chosen: list[int]) -> list[int]:
        """``chosen`` without the options the others cover for, tried dearest first."""
        for v in sorted(chosen, key=lambda w: -self.inc.option_cost[w]):
            rest = [w for w in chosen if w != v]
            if rest and self.inc.covers_required[rest].any(axis=0).all():
                chosen = rest
        return chosen


class _Search:
    """One depth-first branch-and-bound search (Alg. 2) over a CoverProblem: the node state
    (:class:`_Remaining`), its lower bounds (:class:`_LowerBounds`), the greedy primal
    heuristic (:class:`_GreedyCover`), the incumbent, and the branching of :meth:`add_setup`.

    Two element sets: all elements (area, contact, cleaning rates) and the required ones
    (feasibility, branching, bounds); covering the required covers all. Costs are in s.
    """

    def __init__(self, pb: CoverProblem, time_limit: float, guiding: bool, pruning: bool,
                 forced_move: bool, bound: str, branching: str, max_expansions: int | None,
                 cutoff: float = math.inf):
        self.pb = pb
        self.guiding, self.pruning, self.forced_move = guiding, pruning, forced_move
        self.branching = branching
        self.max_expansions = max_expansions
        self.t0 = time.perf_counter()
        self.deadline = self.t0 + time_limit
        self.inc = _Incidence(pb)
        self.node = _Remaining(self.inc)
        self.bounds = _LowerBounds(self.inc, self.node, bound)
        self.greedy = _GreedyCover(self.inc)
        # the incumbent
        self.option_cost_floor = -math.inf  # s, known lower bound of any plan's option costs
        self.cutoff = cutoff                # s, only plans cheaper than this are wanted
        self.best_cost = cutoff             # s, of the incumbent (the cutoff until one)
        self.best: list[int] = []
        self.found = False
        self.t_best = 0.0                   # s from the start to the incumbent
        # the current branch and the counts
        self.path: list[int] = []           # options taken from the root to this node
        self.n_expansions = 0
        self.n_expansions_to_best = 0

    # ----------------------------------------------------------------- bounds and incumbent
    def lower_bound(self) -> float:
        """s, :meth:`_LowerBounds.cost_to_go` of the current node."""
        return self.bounds.cost_to_go()

    def set_multipliers(self, upper_bound: float) -> float:
        """The Lagrangian multipliers at the root (:meth:`_LowerBounds.set_multipliers`), each
        better L(u) offering the greedy plan weighted by u as incumbent; returns the best L(u)."""
        def on_better(u: np.ndarray) -> tuple[float | None, bool]:
            if not self.offer(self.greedy.plan(u)):
                return None, False
            return self.best_cost - self.pb.contact_total, self.at_floor()
        return self.bounds.set_multipliers(upper_bound, on_better)

    def at_floor(self) -> bool:
        """The incumbent's option costs reach the known lower bound ``option_cost_floor``: it
        is optimal."""
        fixed = self.best_cost - self.pb.contact_total
        return self.found and fixed <= self.option_cost_floor * (1.0 + 1e-12) + 1e-9

    def offer(self, options: list[int]) -> bool:
        """Take ``options`` as the incumbent if it is a plan cheaper than the best so far."""
        if not self.greedy.is_plan(options):
            return False
        contact = self.node.contact_left
        c = float(self.inc.option_cost[options].sum()) + contact if options else contact
        if c < self.best_cost and (not math.isfinite(self.best_cost)
                                   or c < self.best_cost - 1e-9 * abs(self.best_cost)):
            self.found, self.best_cost, self.best = True, c, list(options)
            self.t_best = time.perf_counter() - self.t0
            return True
        return False

    def _beats_best(self, cost: float) -> bool:
        return cost < self.best_cost - 1e-9 * abs(self.best_cost)

    # ----------------------------------------------------------------- branching
    def _branch_candidates(self, curr_cost: float, by_reduced_cost: bool) -> np.ndarray:
        """The options to branch on at this node, in the order to try them ((k,) option
        indices; empty: nothing to branch on, the node is a dead end).

        ``branching='element'``: the available options covering the required element with the
        fewest left. ``'all'`` (the paper): every available option touching what is left, or,
        with the forced move, the options of a required element only one pose still reaches.
        ``by_reduced_cost``: drop options whose Lagrangian bound shows no completion through
        them beats the incumbent. ``guiding``: best cleaning rate (area per second) first.
        """
        node, inc = self.node, self.inc
        rem = np.flatnonzero(node.required_left)
        if self.branching == 'element':
            e = rem[int(np.argmin(node.options_left[rem]))]
            if node.options_left[e] == 0:
                return np.zeros(0, np.int64)
            cands = np.flatnonzero(node.available & inc.required_covered_by[e])
        else:
            e = -1
            if self.forced_move:
                poses_left = node.poses_left[rem]
                i = int(np.argmin(poses_left))
                if poses_left[i] == 0:
                    return np.zeros(0, np.int64)
                if poses_left[i] == 1:
                    e = rem[i]
            if e >= 0:
                cands = np.flatnonzero(node.available & inc.required_covered_by[e])
            else:
                cands = np.flatnonzero(node.available & node.touching())
        if by_reduced_cost and cands.size:
            lb_c = np.array([self.bounds.round_up(x)
                             for x in self.bounds.reduced_cost_bounds(cands)])
            cands = cands[curr_cost + node.contact_left + lb_c
                          < self.best_cost - 1e-9 * abs(self.best_cost)]
        if cands.size and self.guiding:
            area, contact = node.gain(cands)
            rate = area / np.maximum(inc.option_cost[cands] + contact, 1e-300)
            cands = cands[np.lexsort((cands, -rate))]
        return cands

    # ----------------------------------------------------------------- Alg. 2
    def add_setup(self, curr_cost: float) -> None:
        """Expand the current node (``curr_cost``: s, paid on the path so far, contact
        included): record a complete plan, prune by the bound, else branch and recurse."""
        self.n_expansions += 1
        if time.perf_counter() > self.deadline:                       # step 1
            raise _SearchStoppedError('time_limit')
        if self.max_expansions is not None and self.n_expansions > self.max_expansions:
            raise _SearchStoppedError('node_limit')
        node = self.node
        if node.n_required_left == 0:                                 # steps 2-3
            if (not self.found and not math.isfinite(self.cutoff)) \
                    or self._beats_best(curr_cost):
                self.found = True
                self.best_cost = curr_cost
                self.best = list(self.path)
                self.n_expansions_to_best = self.n_expansions
                self.t_best = time.perf_counter() - self.t0
                if self.at_floor():
                    raise _SearchStoppedError('optimal')
            return
        by_reduced_cost = False
        if self.pruning and (self.found or math.isfinite(self.cutoff)):   # step 4
            if curr_cost + self.lower_bound() >= self.best_cost - 1e-9 * abs(self.best_cost):
                return
            by_reduced_cost = self.bounds.multipliers is not None \
                and self.bounds.kind == 'strong'
        cands = self._branch_candidates(curr_cost, by_reduced_cost)    # step 5
        excluded: list[int] = []
        for c in cands.tolist():
            pose = self.inc.pose_of[c]
            step = node.take(c, self.inc.options_of_pose[pose])
            if self.branching == 'all':
                node.poses_left -= self.inc.pose_covers_required[pose]
            self.path.append(c)
            try:
                self.add_setup(curr_cost + float(self.inc.option_cost[c]) + step.contact)
            finally:
                self.path.pop()
                if self.branching == 'all':
                    node.poses_left += self.inc.pose_covers_required[pose]
                node.undo(step)
            if self.branching == 'element':
                # later siblings skip this option: sets holding it were all searched above
                if node.available[c]:
                    node.exclude(np.array([c], dtype=np.int64))
                    excluded.append(c)
        node.include(np.asarray(excluded, dtype=np.int64))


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
    s.option_cost_floor = floor
    root_bound = pb.contact_total
    status = 'optimal'
    try:
        if pb.n_elements and bound == 'strong' and pruning:
            for start in ([incumbent] if incumbent else []) + [None]:
                s.offer(s.greedy.plan(start=start))
            if s.at_floor():
                raise _SearchStoppedError('optimal')
            s.set_multipliers(s.best_cost - pb.contact_total)
        if pb.n_elements:
            root_bound = s.bounds.cost_to_go('strong')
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
                        n_expansions=s.n_expansions,
                        n_expansions_to_best=s.n_expansions_to_best, status=status,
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
