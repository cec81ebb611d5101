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

from cleaning_cell.core.cost_model import CoverProblem
from cleaning_cell.core.setup_search import SearchResult, relative_gap, row_generation


def solve_milp(pb: CoverProblem, time_limit: float = 10.0, mip_rel_gap: float = 0.0,
               presolve: bool = True, lazy_rows: bool = True,
               floor: float = -math.inf) -> SearchResult:
    """The optimal plan of ``pb`` (or the best within ``time_limit`` s, with its gap).

    Args:
        lazy_rows: solve MILPs over growing element sets (setup_search.row_generation) until
            the plan covers everything: exact, and much smaller MILPs than the whole problem.
        floor: s, a known lower bound of the option costs of every plan (the optimum of a
            restriction of ``pb``), added as the row ``sum c_v x_v >= floor``: HiGHS stops as
            soon as it finds a plan that cheap, and starts its bound there.
    """
    if lazy_rows:
        def once(sub: CoverProblem, left: float, floor: float = -math.inf) -> SearchResult:
            return solve_milp(sub, left, mip_rel_gap, presolve, lazy_rows=False, floor=floor)
        return row_generation(pb, once, time_limit, 'milp', pass_floor=True)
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
