"""Which reachability test serves which robot (§IV): the fast analytic test of each robot kind
(:mod:`reach_iiwa`, :mod:`reach_puma`) or the exact IK test, built from arguments or cell.yaml.

The one place that knows the robot modules: :mod:`reachability` (the protocol, the cone search
and the exact test) imports neither, so a new robot kind is a new module plus a line in
:data:`FAST_REACHABILITY`.
"""
from __future__ import annotations

from cleaning_cell.core.kinematics.reach_iiwa import IiwaReachability
from cleaning_cell.core.kinematics.reach_puma import PumaReachability
from cleaning_cell.core.kinematics.reachability import (
    METHODS,
    ConeSearchReachability,
    ExactReachability,
    Reachability,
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
    ``reachability.joint_margin_deg`` via ``settings.kinematics.reachability_from_config``;
    0 = the bare limits).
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


