"""Free-space joint moves of one arm while the other waits (§VI repositioning moves): the
straight joint line when it is clear, else OMPL (RRTConnect by default) with shortcutting, then a
rest-to-rest trajectory within the joint velocity and acceleration limits. ROS-free.

Units: radians, seconds, metres.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from cleaning_cell.core.motion.collision import ARMS, CellCollision
from cleaning_cell.core.motion.timing import time_parameterise

#: OMPL geometric planners by config name.
PLANNERS = ('RRTConnect', 'RRT', 'RRTstar', 'InformedRRTstar', 'AORRTC')
#: m, the lever from the joint axes to the farthest tracked point used to turn max_step into
#: a joint-space motion-check step (the iiwa reaches ~1.2 m from joint 2 with tool or part).
LEVER = 1.2
#: The planner checks motions this many times coarser than max_step; the final path is then
#: re-validated at max_step (and planned again at the fine resolution if that fails).
COARSE = 3.0
#: rad; a start or goal this far outside a joint limit (a measured position at the limit) is
#: clamped onto it, farther is refused.
LIMIT_TOLERANCE = 0.01


@dataclass(frozen=True)
class FreeMotionSettings:
    """Settings of free moves (cell.yaml ``motion_planning`` and ``robots.<arm>`` limits).

    Angles rad, velocities rad/s, accelerations rad/s^2, lengths m, times s.
    """

    planner: str = 'RRTConnect'
    time_limit: float = 2.0
    simplify: bool = True
    seed: int = 11
    max_step: float = 0.01
    collision_margin: float = 0.005
    velocity_scale: float = 0.5
    acceleration_scale: float = 1.0
    sample_dt: float = 0.04
    joint_margin: float = math.radians(5.0)
    velocity_limits: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    acceleration_limits: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    def limits(self, arm: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(7,) scaled velocity (rad/s) and acceleration (rad/s^2) limits of an arm."""
        if arm not in self.velocity_limits or arm not in self.acceleration_limits:
            raise ValueError(f'no velocity/acceleration limits for arm {arm!r}')
        return (self.velocity_scale * self.velocity_limits[arm],
                self.acceleration_scale * self.acceleration_limits[arm])


@dataclass
class FreeMotion:
    """A planned free move of one arm.

    times (K,) s from 0 and q (K, 7) rad: the trajectory (linear between samples);
    waypoints (M, 7) rad: the validated geometric path; planning_time s (collision checks,
    planning, simplification, validation; not the timing); method 'straight' | the planner name
    in lower case | 'none'; ok / reason: why it failed ('' when ok).
    """

    arm: str
    times: NDArray[np.float64]
    q: NDArray[np.float64]
    waypoints: NDArray[np.float64]
    planning_time: float
    method: str
    ok: bool
    reason: str = ''

    @property
    def duration(self) -> float:
        """s, the trajectory's length in time (0 when empty)."""
        return float(self.times[-1]) if len(self.times) else 0.0


class FreeMotionPlanner:
    """Plans collision-free joint moves of one arm with :class:`CellCollision`.

    Args:
        collision: the cell's collision model (its grasp is the one used).
        settings: :class:`FreeMotionSettings` (``settings.motion.free_motion_settings(cell)``).
    """

    def __init__(self, collision: CellCollision, settings: FreeMotionSettings):
        if settings.planner not in PLANNERS:
            raise ValueError(f'unknown planner {settings.planner!r}; known: {PLANNERS}')
        self.collision = collision
        self.settings = settings

    # ------------------------------------------------------------------ public
    def plan(self, arm: str, q_from: ArrayLike, q_to: ArrayLike, q_other: ArrayLike,
             tool_contact_first: float = 0.0) -> FreeMotion:
        """A collision-free trajectory of ``arm`` from q_from (7,) to q_to (7,) rad while the
        other arm stays at q_other (7,). A start or goal up to :data:`LIMIT_TOLERANCE` outside
        the joint limits is clamped onto them (the trajectory starts at the clamped start).

        ``tool_contact_first`` (m): the first this-many metres of travel may keep tool-face
        contact with the part (an escape out of a contact path; no margin applies there).
        Never raises for an infeasible query: returns ``ok=False`` with the reason.
        """
        t0 = time.perf_counter()
        s = self.settings
        cc = self.collision
        if arm not in ARMS:
            raise ValueError(f'arm must be one of {ARMS}, got {arm!r}')
        qa, qb, qo = (np.asarray(v, float).reshape(-1) for v in (q_from, q_to, q_other))
        for name, v in (('q_from', qa), ('q_to', qb), ('q_other', qo)):
            if v.shape != (7,) or not np.isfinite(v).all():
                raise ValueError(f'{name}: expected 7 finite joint angles, got {v}')
        if tool_contact_first < 0:
            raise ValueError(f'tool_contact_first must be >= 0, got {tool_contact_first}')

        def fail(reason: str, method: str = 'none') -> FreeMotion:
            return FreeMotion(arm, np.zeros(0), np.zeros((0, 7)), np.zeros((0, 7)),
                              time.perf_counter() - t0, method, False, reason)

        def pair(q: NDArray) -> tuple[NDArray, NDArray]:
            return (qo, q) if arm == 'cleaner' else (q, qo)

        lo, hi = cc.lower[arm], cc.upper[arm]
        for name, v in (('start', qa), ('goal', qb)):
            if (v < lo - LIMIT_TOLERANCE).any() or (v > hi + LIMIT_TOLERANCE).any():
                return fail(f'{name} {np.round(v, 4).tolist()} outside the {arm} joint limits '
                            f'{np.round(lo, 4).tolist()}..{np.round(hi, 4).tolist()}')
        qa, qb = np.clip(qa, lo, hi), np.clip(qb, lo, hi)  # a measured start may overshoot
        margin = s.collision_margin
        # everything at zero margin; the pairs the motion changes at the margin as well
        if not cc.is_valid(*pair(qb), margin=0.0):
            return fail('goal in collision: ' + ', '.join(cc.collisions(*pair(qb), margin=0.0)))
        if not cc.is_valid(*pair(qb), margin=margin, moving=arm):
            return fail(f'goal closer than the collision margin ({margin * 1000:.0f} mm): '
                        + ', '.join(cc.collisions(*pair(qb), margin=margin, moving=arm)))
        escape = tool_contact_first
        if not cc.is_valid(*pair(qa), tool_contact=escape > 0, margin=0.0):
            return fail('start in collision: ' + ', '.join(
                cc.collisions(*pair(qa), tool_contact=escape > 0, margin=0.0)))
        if not cc.is_valid(*pair(qa), margin=margin, moving=arm):
            escape = max(escape, 2.0 * margin)  # start inside the margin: leave it first
        ok, _, _ = cc.path_valid(arm, np.array([qa, qb]), qo, s.max_step, escape, margin)
        if ok:
            return self._finish(arm, np.array([qa, qb]), 'straight', t0)
        method = s.planner.lower()
        deadline = t0 + s.time_limit
        reason = ''
        for coarse in (COARSE, 1.0):
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                break
            W, reason = self._ompl(arm, qa, qb, qo, escape, remaining, coarse)
            if W is None:
                continue
            ok, i, why = cc.path_valid(arm, W, qo, s.max_step, escape, margin)
            if ok:
                return self._finish(arm, W, method, t0)
            reason = f'planned path failed the fine check: {why}'
        return fail(reason or f'no path within the time limit {s.time_limit:g} s', method)

    def path_valid(self, arm: str, Q: ArrayLike, q_other: ArrayLike,
                   tool_contact_first: float = 0.0) -> tuple[bool, int, str]:
        """:meth:`CellCollision.path_valid` of a joint path Q (K, 7) rad at the settings'
        max_step and collision margin: (ok, index of the first bad waypoint or -1, reason)."""
        s = self.settings
        return self.collision.path_valid(arm, Q, q_other, s.max_step, tool_contact_first,
                                         s.collision_margin)

    def set_grasp(self, T_flange_part: ArrayLike) -> None:
        """The part (4, 4) in the holder's link_7 frame, as observed (moves the collision part)."""
        self.collision.set_grasp(T_flange_part)

    def plan_holder(self, q_from: ArrayLike, q_to: ArrayLike, q_cleaner: ArrayLike
                    ) -> FreeMotion:
        """The holder moves the part (a setup change) while the cleaner waits at q_cleaner."""
        return self.plan('holder', q_from, q_to, q_cleaner)

    # ------------------------------------------------------------------ internals
    def _finish(self, arm: str, W: NDArray, method: str, t0: float) -> FreeMotion:
        vel, acc = self.settings.limits(arm)
        planning_time = time.perf_counter() - t0
        times, q = time_parameterise(W, vel, acc, self.settings.sample_dt)
        return FreeMotion(arm, times, q, W, planning_time, method, True)

    def _ompl(self, arm: str, qa: NDArray, qb: NDArray, qo: NDArray, escape: float,
              time_limit: float, coarse: float) -> tuple[NDArray | None, str]:
        """OMPL geometric plan; (waypoints (M, 7) or None, reason)."""
        s = self.settings
        cc = self.collision
        level = ou.getLogLevel()
        ou.setLogLevel(ou.LOG_NONE)
        try:
            # the seed generator is reset before anything below creates its RNG: the same query
            # gives the same path (OMPL logs an error if RNGs existed before; it still reseeds)
            ou.RNG.setSeed(s.seed)
            space = ob.RealVectorStateSpace(7)
            bounds = ob.RealVectorBounds(7)
            lo = np.minimum(cc.lower[arm] + s.joint_margin, np.minimum(qa, qb))
            hi = np.maximum(cc.upper[arm] - s.joint_margin, np.maximum(qa, qb))
            for j in range(7):
                bounds.setLow(j, float(lo[j]))
                bounds.setHigh(j, float(hi[j]))
            space.setBounds(bounds)
            si = ob.SpaceInformation(space)
            margin = s.collision_margin
            start_pts = cc.tracked_points(arm, qa) if escape > 0 else None
            other = qo

            def valid(state) -> bool:  # noqa: ANN001 - an OMPL state
                q = np.fromiter((state[j] for j in range(7)), float, 7)
                near = (start_pts is not None
                        and cc.displacement(arm, start_pts, cc.tracked_points(arm, q)) < escape)
                pair = (other, q) if arm == 'cleaner' else (q, other)
                return cc.is_valid(*pair, tool_contact=near, margin=0.0 if near else margin,
                                   moving=arm)

            si.setStateValidityChecker(valid)
            step = coarse * s.max_step / LEVER  # rad of joint motion between motion checks
            si.setStateValidityCheckingResolution(step / space.getMaximumExtent())
            si.setup()
            pdef = ob.ProblemDefinition(si)
            start, goal = si.allocState(), si.allocState()
            for j in range(7):
                start[j] = float(qa[j])
                goal[j] = float(qb[j])
            pdef.setStartAndGoalStates(start, goal)
            planner = getattr(og, s.planner)(si)
            planner.setProblemDefinition(pdef)
            planner.setup()
            planner.solve(float(time_limit))
            if not pdef.hasExactSolution():
                return None, (f'{s.planner} found no path within {time_limit:.2f} s '
                              f'(motion checks every {math.degrees(step):.2f} deg)')
            path = pdef.getSolutionPath()
            if s.simplify:
                ps = og.PathSimplifier(si)
                ps.reduceVertices(path)
                ps.partialShortcutPath(path)
                ps.reduceVertices(path)
            W = np.array([[path.getState(i)[j] for j in range(7)]
                          for i in range(path.getStateCount())])
            W[0], W[-1] = qa, qb
            return W, ''
        finally:
            ou.setLogLevel(level)
