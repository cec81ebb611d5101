"""Which reachability test serves which robot (§IV): the fast analytic test of each robot kind
(:mod:`reach_iiwa`, :mod:`reach_puma`) or the exact IK test, built from arguments or cell.yaml.

The one place that knows the robot modules: :mod:`reachability` (the protocol, the cone search
and the exact test) imports neither, so a new robot kind is a new module plus a line in
:data:`FAST_REACHABILITY`.
"""
from __future__ import annotations

from cleaning_cell.config import Config
from cleaning_cell.core.kinematics.reach_iiwa import IiwaReachability
from cleaning_cell.core.kinematics.reach_puma import PumaReachability
from cleaning_cell.core.kinematics.reachability import (
    METHODS,
    ConeSearchReachability,
    ExactReachability,
    Reachability,
    joint_margin_from_config,
)
from cleaning_cell.core.kinematics.robots import RobotModel

#: robot kind (RobotModel.kind) -> its fast analytic reachability test.
FAST_REACHABILITY: dict[str, type[ConeSearchReachability]] = {
    'iiwa': IiwaReachability,
    'puma560': PumaReachability,
}


def make_reachability(robot: RobotModel, method: str = 'fast', tilt_tolerance_deg: float = 10.0,
                      joint_margin: float = 0.0, **kw) -> Reachability:
    """The reachability test of ``robot``: ``'fast'`` (analytic, per robot kind) or ``'exact'``.

    ``joint_margin`` (rad, >= 0): joints must stay this far inside their limits (cell.yaml
    ``reachability.joint_margin_deg`` via :func:`reachability_from_config`; 0 = the bare limits).
    ``kw`` go to the implementation (exact: seeds, rng_seed, position_tol, witness; fast:
    rings).
    """
    kw['joint_margin'] = joint_margin
    if method == 'exact':
        return ExactReachability(robot, tilt_tolerance_deg, **kw)
    if method != 'fast':
        raise ValueError(f'reachability method must be one of {list(METHODS)}, got {method!r}')
    fast = FAST_REACHABILITY.get(robot.kind)
    if fast is None:
        raise ValueError(f'no fast reachability for robot kind {robot.kind!r} (fast: '
                         f"{sorted(FAST_REACHABILITY)}); use method='exact'")
    return fast(robot, tilt_tolerance_deg, **kw)


def reachability_from_config(robot: RobotModel, cfg: Config, method: str | None = None,
                             **kw) -> Reachability:
    """make_reachability with method, tilt tolerance, joint margin and exact-IK settings from
    ``cell.yaml``."""
    method = method or cfg.get_str('reachability.method', 'fast', choices=METHODS)
    tol = cfg.get_float('tool.tilt_tolerance_deg', lo=0.0, hi=89.0)
    kw.setdefault('joint_margin', joint_margin_from_config(cfg))
    if method == 'exact':
        kw.setdefault('seeds', cfg.get_int('reachability.exact_seeds', 12, lo=0, hi=1000))
        kw.setdefault('rng_seed', cfg.get_int('reachability.exact_seed', 3))
        kw.setdefault('position_tol', cfg.get_float('reachability.exact_position_tol', 1e-4,
                                                    lo=1e-9, hi=0.01))
    return make_reachability(robot, method, tol, **kw)
