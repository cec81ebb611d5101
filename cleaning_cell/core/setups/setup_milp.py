"""The exact setup planner: the CoverProblem as a MILP solved by HiGHS (scipy.optimize.milp).

    minimise    sum_v c_v x_v                    (option costs t_s + L t_r; contact is constant)
    subject to  sum_{v covers e} x_v >= 1        for every required element e
                sum_{v of pose j} x_v <= 1       for every pose j
                x_v in {0, 1}

HiGHS is told ``mip_rel_gap=0``, so "optimal" means a proved optimum (gap 0; its absolute gap
tolerance of 1e-6 s still applies); at the time bound it returns its best plan and the gap.
"""
from __future__ import annotations

import math
import time

import numpy as np
import scipy.sparse as sp
from scipy.optimize import Bounds, LinearConstraint, milp

from cleaning_cell.core.setups.cost_model import CostModel, CoverProblem, build_cover_problem
from cleaning_cell.core.setups.setup_search import (
    SearchResult,
    branch_and_bound,
    relative_gap,
    row_generation,
)


def solve_milp(pb: CoverProblem, time_limit: float = 10.0, mip_rel_gap: float = 0.0,
               presolve: bool = True, lazy_rows: bool = True,
               floor: float = -math.inf, pass_bound: bool = True) -> SearchResult:
    """The optimal plan of ``pb`` (or the best within ``time_limit`` s, with its gap).

    Args:
        lazy_rows: solve MILPs over growing element sets (setup_search.row_generation) until
            the plan covers everything: exact, and much smaller MILPs than the whole problem.
        floor: s, a known lower bound of the option costs of every plan (the optimum of a
            restriction of ``pb``), added as the row ``sum c_v x_v >= floor``: HiGHS stops as
            soon as it finds a plan that cheap, and starts its bound there.
        pass_bound: start the lazy rows from :func:`pass_level_bound` (exact either way).
    """
    if lazy_rows:
        t0 = time.perf_counter()
        lb = pass_level_bound(pb, 0.5 * time_limit) if pass_bound else 0.0

        def once(sub: CoverProblem, left: float, floor: float = -math.inf) -> SearchResult:
            r = solve_milp(sub, left, mip_rel_gap, presolve, lazy_rows=False, floor=floor)
            if r.status == 'infeasible' and math.isfinite(floor):
                # every plan of this restriction is cheaper than the floor (it has too few
                # options left to reach it): solve it without; the floor stays a bound
                left -= r.time
                r = solve_milp(sub, max(left, 1e-3), mip_rel_gap, presolve, lazy_rows=False)
            return r
        res = row_generation(pb, once, time_limit - (time.perf_counter() - t0), 'milp',
                             pass_floor=True, lower_bound=lb)
        res.time = time.perf_counter() - t0
        res.extra['pass_level_bound'] = lb
        return res
    if not time_limit > 0:
        raise ValueError(f'time_limit must be > 0 s, got {time_limit!r}')
    if not 0.0 <= mip_rel_gap < 1.0:
        raise ValueError(f'mip_rel_gap must be in [0, 1), got {mip_rel_gap!r}')
    t0 = time.perf_counter()
    V, E = pb.option_cover.shape
    if E == 0:
        return SearchResult([], pb.contact_total, pb.contact_total, True, 0.0, 'milp',
                            time.perf_counter() - t0, status='optimal')
    if V == 0 or not pb.option_cover.any(axis=0).all():
        return SearchResult([], math.inf, math.inf, False, 1.0, 'milp',
                            time.perf_counter() - t0, status='infeasible')
    # only the required elements: covering them covers the rest (exact, and far fewer rows)
    A_cover = sp.csr_matrix(pb.option_cover[:, pb.required].T.astype(np.float64))  # (R, V)
    poses, pose_idx = np.unique(pb.option_pose, return_inverse=True)
    A_pose = sp.csr_matrix((np.ones(V), (pose_idx.reshape(-1), np.arange(V))),
                           shape=(poses.size, V))
    constraints = [LinearConstraint(A_cover, lb=1.0, ub=np.inf)]
    multi = np.bincount(pose_idx.reshape(-1)) > 1
    if multi.any():
        constraints.append(LinearConstraint(A_pose[multi], lb=-np.inf, ub=1.0))
    if math.isfinite(floor) and floor > 0:
        # the tolerance keeps a plan costing exactly ``floor`` feasible
        constraints.append(LinearConstraint(pb.option_cost[None, :], lb=floor - 1e-6,
                                            ub=np.inf))
    res = milp(c=pb.option_cost, integrality=np.ones(V), bounds=Bounds(0.0, 1.0),
               constraints=constraints,
               options={'time_limit': float(time_limit), 'mip_rel_gap': float(mip_rel_gap),
                        'presolve': bool(presolve), 'disp': False})
    elapsed = time.perf_counter() - t0
    if res.x is None:
        status = 'time_limit' if res.status == 1 else 'infeasible'
        bound = getattr(res, 'mip_dual_bound', None)
        lb = pb.contact_total + float(bound) if bound is not None and np.isfinite(bound) \
            else pb.contact_total
        return SearchResult([], math.inf, lb, False, 1.0, 'milp', elapsed, status=status,
                            extra={'message': res.message})
    chosen = [int(v) for v in np.flatnonzero(res.x > 0.5)]
    cost = pb.plan_cost(chosen)
    bound = getattr(res, 'mip_dual_bound', None)
    if bound is None or not np.isfinite(bound):
        bound = res.fun if res.status == 0 else 0.0
    lb = min(cost, pb.contact_total + float(bound))
    gap = relative_gap(cost, lb)
    optimal = res.status == 0 and mip_rel_gap == 0.0 and gap <= 1e-9
    return SearchResult(options=pb.order(chosen), cost=cost, lower_bound=lb,
                        proved=optimal, gap=gap, solver='milp', time=elapsed,
                        time_to_best=elapsed,
                        status='optimal' if res.status == 0 else 'time_limit',
                        extra={'message': res.message,
                               'mip_gap': float(getattr(res, 'mip_gap', 0.0) or 0.0),
                               'node_count': int(getattr(res, 'mip_node_count', 0) or 0)})


def pass_level_bound(pb: CoverProblem, time_limit: float = 5.0) -> float:
    """A lower bound (s) of the fixed costs (setups and passes, contact excluded) of every plan.

    A plan's fixed cost is sum over its options of t_s(pose) + t_r L >= t_s_min n_1 + t_r
    sum_L n_L, n_L = options with at least L passes. The elements needing >= L passes can only
    be covered by such options, one per pose, so n_L >= tau_L, the fewest poses whose options of
    level >= L cover them (a unit-cost cover, solved exactly by branch-and-bound with lazy rows;
    its lower bound is used if the time runs out). The MILP's LP relaxation is much weaker on
    large instances: it lets every setup be fractional, while the tau_L are integers.
    """
    if pb.n_elements == 0 or pb.n_options == 0:
        return 0.0
    t0 = time.perf_counter()
    t_s = float(pb.pose_setup_time[np.unique(pb.option_pose)].min())
    unit = CostModel(setup_time=1.0, tool_width=1.0, tool_speed=1.0, reposition_time=0.0)
    total = 0.0
    levels = np.unique(pb.element_passes)
    for L in range(1, int(levels.max()) + 1):
        elems = np.flatnonzero(pb.element_passes >= L)
        opts = np.flatnonzero(pb.option_level >= L)
        if not elems.size:
            break
        # per pose, the union of its options of level >= L (an option's cover lies within it)
        opts = opts[np.argsort(pb.option_pose[opts], kind='stable')]
        pose = pb.option_pose[opts]
        starts = np.flatnonzero(np.r_[True, pose[1:] != pose[:-1]])
        cover = np.logical_or.reduceat(pb.option_cover[np.ix_(opts, elems)], starts, axis=0)
        sub = build_cover_problem(cover, np.ones(elems.size), np.ones(elems.size, np.int64),
                                  unit)
        if sub.uncoverable.size:
            return 0.0                                      # infeasible: nothing to bound
        left = time_limit - (time.perf_counter() - t0)
        if left <= 0:
            break
        r = branch_and_bound(sub, left, lazy_rows=True)
        tau = (r.cost if r.proved else r.lower_bound) - sub.contact_total
        tau = math.ceil(tau - 1e-6) if math.isfinite(tau) else 0
        total += pb.reposition_time * tau + (t_s * tau if L == 1 else 0.0)
    return total
