"""Joint-space solution of tool paths: cleaning-arm IK along a path with continuity, the holding
arm's joint target for a setup, and timing from the tool speed and the joint velocity limits.

The path IK is damped least squares with pinocchio, seeded from the previous waypoint (so the arm
follows one branch), full tool pose with a light weight on the roll about the tool axis (the
tool axis is what matters, the roll follows the travel direction where the arm allows), joints
kept a margin inside their limits. A waypoint fails when the solve does not converge or the
joints would jump more than allowed from the previous waypoint (``max_joint_step`` plus
``jump_ratio`` times the change of the commanded tool axis: a wrist may follow a turning axis,
but not flip branch); restarts (from the
analytic reachability's witness configuration, home and seeded random configurations) then find
the solution nearest the previous one to continue from.

Before IK, :func:`adapt_axes` asks the fast analytic reachability (the same test the setup
planner used) whether each waypoint is reachable with its commanded axis; where it is not but a
direction inside the tilt cone of the face normal is, the axis is tilted to it (the tolerance
the planner counted on), and waypoints no direction reaches are marked unreachable without IK.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.geometry.transforms import invert
from cleaning_cell.core.kinematics.ik import IkResult, solve_pose_ik
from cleaning_cell.core.kinematics.reachability import Reachability, margin_limits
from cleaning_cell.core.kinematics.registry import make_reachability
from cleaning_cell.core.kinematics.robots import RobotModel
from cleaning_cell.core.paths.tool_path import smooth_normals

#: rad, the default joint-limit margin of path IK (config: cell.yaml
#: ``reachability.joint_margin_deg``).
DEFAULT_LIMIT_MARGIN = float(np.radians(5.0))


@dataclass(frozen=True)
class TrackSettings:
    """IK along paths.

    Attributes:
        position_tol: m, TCP position error accepted.
        axis_tol: rad, angle accepted between the achieved and the commanded tool axis.
        roll_weight: weight (0..1) of the roll about the tool axis relative to the tilt.
        orientation_weight: m/rad, orientation error against position error.
        max_joint_step: rad, the largest change of any joint between consecutive waypoints with
            the same tool axis; a larger one is a change of IK branch (a split point).
        jump_ratio: rad of joint change allowed per rad of tool-axis change on top of it.
        max_iterations: damped least-squares iterations per waypoint (restarts get 3x).
        damping: lambda^2 of the damped least squares.
        limit_margin: rad kept inside the joint limits (cell.yaml
            ``reachability.joint_margin_deg``; the witness seeds use the same margin).
        limit_gain: gain of the null-space step away from the joint limits (gradient of
            sum(u^4), u = joint position scaled to [-1, 1] over the range less the margin):
            the redundancy (iiwa elbow swivel) is spent on the joints' margin.
        restarts: random restart configurations tried when tracking is lost.
        seed: RNG seed of the restarts.
    """

    position_tol: float = 2e-4
    axis_tol: float = np.radians(0.5)
    roll_weight: float = 0.3
    orientation_weight: float = 0.3
    max_joint_step: float = 0.35
    jump_ratio: float = 3.0
    max_iterations: int = 40
    damping: float = 1e-5
    limit_margin: float = DEFAULT_LIMIT_MARGIN
    limit_gain: float = 0.02
    restarts: int = 8
    seed: int = 0


@dataclass
class PathTrack:
    """Joint solution along a path of N poses.

    Attributes:
        q: (N, nq) joint angles, rad (the best attempt where ``ok`` is False).
        ok: (N,) bool, pose reached within the tolerances and the joint limits.
        new_branch: (N,) bool, the solution does not continue the previous waypoint's (a jump
            beyond ``max_joint_step`` or the first waypoint after a failure): a split point.
        position_error: (N,) m. axis_error: (N,) rad.
    """

    q: NDArray[np.float64]
    ok: NDArray[np.bool_]
    new_branch: NDArray[np.bool_]
    position_error: NDArray[np.float64]
    axis_error: NDArray[np.float64]


class PathIk:
    """Damped least-squares tool-pose IK for one arm (pinocchio), seeded along a path."""

    def __init__(self, robot: RobotModel, settings: TrackSettings | None = None):
        self.robot = robot
        self.settings = settings or TrackSettings()
        s = self.settings
        self.lo, self.hi = margin_limits(robot, s.limit_margin)
        self._mid = 0.5 * (self.lo + self.hi)
        self._half = np.maximum(0.5 * (self.hi - self.lo), 1e-9)
        self._rng = np.random.default_rng(s.seed)
        Q = self._rng.uniform(self.lo, self.hi, size=(s.restarts, robot.nq))
        # most central first (stable sort: deterministic), so the first converged restart
        # tends to be the one with the largest joint margin
        self._restart_q = Q[np.argsort(-self.clearance(Q), kind='stable')]
        try:   # the exact single-direction analytic test (tilt 0), for witness seeds
            self.reach: Reachability | None = make_reachability(robot, 'fast', 0.0,
                                                                joint_margin=s.limit_margin)
        except ValueError:   # no analytic model for this robot kind
            self.reach = None

    def clearance(self, q: ArrayLike) -> NDArray[np.float64] | float:
        """Smallest joint distance (rad) to the margin-reduced limits, per row of q (K, nq) or
        for one q (nq,): >= 0 inside, the larger the better."""
        Q = np.asarray(q, float)
        c = np.min(np.minimum(Q - self.lo, self.hi - Q), axis=-1)
        return float(c) if Q.ndim == 1 else c

    def solve(self, T_base_tcp: NDArray, q0: NDArray, iterations: int | None = None
              ) -> tuple[NDArray, float, float, bool]:
        """Solve for the TCP pose T_base_tcp (4, 4) from q0 (nq,).

        Returns (q, position error m, axis error rad, converged).
        """
        r, s = self.robot, self.settings
        model, data, fid = r.model, r.data, r.tcp_id
        p_t, R_t = T_base_tcp[:3, 3], T_base_tcp[:3, :3]
        z_t = R_t[:, 2]
        P_roll = np.eye(3) - (1.0 - s.roll_weight) * np.outer(z_t, z_t)
        w = s.orientation_weight
        q = np.clip(np.asarray(q0, float), self.lo, self.hi)
        n_it = iterations or s.max_iterations
        pos_err = axis_err = np.inf
        eye6, eye_n = np.eye(6), np.eye(r.nq)
        best, since = np.inf, 0
        lo, hi = self.lo, self.hi
        for it in range(n_it + 1):
            J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
            pin.updateFramePlacement(model, data, fid)
            M = data.oMf[fid]
            e_p = p_t - M.translation
            R = M.rotation
            pos_err = float(np.sqrt(e_p @ e_p))
            axis_err = float(np.arccos(np.clip(R[:, 2] @ z_t, -1.0, 1.0)))
            if it > 0 and pos_err <= 0.5 * s.position_tol and axis_err <= 0.5 * s.axis_tol:
                return q, pos_err, axis_err, True
            err = pos_err + w * axis_err
            if err < 0.99 * best:
                best, since = err, 0
            else:
                since += 1
                if since >= 8:                  # stalled (a limit or out of reach): give up
                    break
            e_w = pin.log3(R_t @ R.T)
            e = np.concatenate([e_p, w * (P_roll @ e_w)])
            Jw = np.vstack([J[:3], w * (P_roll @ J[3:])])
            Jp = Jw.T @ np.linalg.solve(Jw @ Jw.T + s.damping * eye6, eye6)
            u = (q - self._mid) / self._half
            dq = Jp @ e - s.limit_gain * (eye_n - Jp @ Jw) @ (4.0 * u ** 3 / self._half)
            step = np.abs(dq).max()
            if step > 0.3:
                dq *= 0.3 / step
            q = np.minimum(np.maximum(q + dq, lo), hi)
        ok = pos_err <= s.position_tol and axis_err <= s.axis_tol
        return q, pos_err, axis_err, ok

    def _witness(self, T_base_tcp: NDArray) -> list[NDArray]:
        """The analytic reachability's joint solution for this pose's point and axis, if any."""
        if self.reach is None or not hasattr(self.reach, 'witness'):
            return []
        ok, Q = self.reach.witness(T_base_tcp[None, :3, 3], T_base_tcp[None, :3, 2])
        return [Q[0]] if ok[0] else []

    def solve_restarts(self, T_base_tcp: NDArray, preferred: NDArray, random: bool = True,
                       limit: float | None = None) -> tuple[NDArray, float, float, bool]:
        """Solve from ``preferred``, then the analytic witness (swivel mid-arc, inside the
        margin), then (only while nothing has converged) home and the seeded random restarts
        (most central first); the first converged solution within ``limit`` (default
        max_joint_step) of ``preferred`` wins, else the converged one with the largest joint
        margin (:meth:`clearance`; ties: the nearest), else the attempt with least position
        error."""
        s = self.settings
        limit = s.max_joint_step if limit is None else limit
        preferred = np.asarray(preferred, float)
        best, best_key, fallback = None, None, None
        stages = [[preferred], self._witness(T_base_tcp), [self.robot.home, *self._restart_q]]
        for k, seeds in enumerate(stages):
            if k == 2 and (best is not None or not random):
                break
            for q0 in seeds:
                q, pe, ae, ok = self.solve(T_base_tcp, q0, 2 * s.max_iterations)
                if ok:
                    d = float(np.abs(q - preferred).max())
                    if d <= limit:
                        return q, pe, ae, ok
                    key = (round(self.clearance(q), 3), -d)   # 3 decimals: ~0.06 deg bins
                    if best_key is None or key > best_key:
                        best, best_key = (q, pe, ae, ok), key
                    if k == 2:
                        return best
                elif fallback is None or pe < fallback[1]:
                    fallback = (q, pe, ae, ok)
        return best if best is not None else fallback

    def step_limit(self, axis: NDArray, axis_prev: NDArray | None) -> float:
        """rad: the largest joint change allowed between two waypoints with these tool axes."""
        s = self.settings
        if axis_prev is None:
            return s.max_joint_step
        turn = float(np.arccos(np.clip(axis @ axis_prev, -1.0, 1.0)))
        return s.max_joint_step + s.jump_ratio * turn

    def reachable(self, T_base_tcp: ArrayLike) -> NDArray[np.bool_]:
        """(N,) bool: the analytic test finds the poses' points reachable with their tool axes
        (all True without an analytic model)."""
        T = np.asarray(T_base_tcp, float).reshape(-1, 4, 4)
        if self.reach is None:
            return np.ones(len(T), bool)
        return self.reach.check(T[:, :3, 3], T[:, :3, 2])

    def track(self, T_base_tcp: ArrayLike, q_start: ArrayLike | None = None,
              continue_from_start: bool = False, skip: ArrayLike | None = None,
              random_restarts: bool = True) -> PathTrack:
        """Joint solution along poses (N, 4, 4) in the robot base frame.

        Args:
            q_start: (nq,) configuration to start from (default home): the first waypoint is
                solved nearest to it.
            continue_from_start: the arm is at ``q_start`` on the path already, so a jump from
                it at the first waypoint is a split point too.
            skip: (N,) bool waypoints known to be unreachable (not solved, ``ok`` False).
            random_restarts: allow the random restarts when tracking is lost (else only the
                previous solution, the analytic witness and home are tried).
        """
        T = np.asarray(T_base_tcp, float).reshape(-1, 4, 4)
        n, nq = len(T), self.robot.nq
        out = PathTrack(np.zeros((n, nq)), np.zeros(n, bool), np.zeros(n, bool),
                        np.full(n, np.inf), np.full(n, np.inf))
        skip_m = np.zeros(n, bool) if skip is None else np.asarray(skip, bool).reshape(n)
        prev = None if not continue_from_start else np.asarray(q_start, float)
        ref = self.robot.home if q_start is None else np.asarray(q_start, float)
        z_prev = None if q_start is None or not continue_from_start else \
            self.robot.fk(q_start)[:3, 2]
        for k in range(n):
            if skip_m[k]:
                out.q[k], out.new_branch[k], prev = ref, True, None
                continue
            limit = self.step_limit(T[k, :3, 2], z_prev)
            z_prev = T[k, :3, 2]
            res = None
            if prev is not None:
                q, pe, ae, ok = self.solve(T[k], prev)
                if ok and np.abs(q - prev).max() <= limit:
                    res = (q, pe, ae, ok)
            if res is None:
                res = self.solve_restarts(T[k], prev if prev is not None else ref,
                                          random_restarts, limit)
                out.new_branch[k] = bool(
                    prev is None or not res[3] or np.abs(res[0] - prev).max() > limit)
            q, pe, ae, ok = res
            out.q[k], out.position_error[k], out.axis_error[k], out.ok[k] = q, pe, ae, ok
            prev = q if ok else None
            if ok:
                ref = q
        self._heal(T, out, 0 if continue_from_start else 1)
        return out

    def track_best(self, T_base_tcp: ArrayLike, skip: ArrayLike | None = None,
                   first: PathTrack | None = None) -> PathTrack:
        """The track (see :meth:`track`) with the fewest splits and failures over starts near
        home and the seeded restart configurations (for short paths: one track per start)."""
        def score(tr: PathTrack) -> tuple[int, int]:
            return int((~tr.ok).sum()), int(tr.new_branch[1:].sum())

        best = first
        for q0 in (self.robot.home, *self._restart_q):
            tr = self.track(T_base_tcp, q0, skip=skip)
            if best is None or score(tr) < score(best):
                best = tr
            if score(best) == (0, 0):
                break
        assert best is not None
        return best

    def _heal(self, T: NDArray, out: PathTrack, first: int) -> None:
        """Remove branch jumps where the later branch extends backwards over the earlier piece.

        At each jump k (both sides reached), the piece before it is re-tracked backwards from
        q[k]; if every waypoint is reached without a jump, it takes the new branch and the split
        at k disappears (the split moves to the piece's own start, if that was one)."""
        for k in range(max(first, 1), len(T)):
            if not (out.new_branch[k] and out.ok[k] and out.ok[k - 1]):
                continue
            i = k - 1
            while i > 0 and out.ok[i - 1] and not out.new_branch[i]:
                i -= 1
            if i == 0 and first == 0:
                continue                  # the arm already stands at the first waypoint
            prev, redo = out.q[k], []
            for j in range(k - 1, i - 1, -1):
                q, pe, ae, ok = self.solve(T[j], prev)
                if not ok or np.abs(q - prev).max() > self.step_limit(T[j, :3, 2],
                                                                       T[j + 1, :3, 2]):
                    break
                redo.append((j, q, pe, ae))
                prev = q
            else:
                for j, q, pe, ae in redo:
                    out.q[j], out.position_error[j], out.axis_error[j] = q, pe, ae
                out.new_branch[k] = False


def adapt_axes(reach_axis: Reachability, reach_cone: Reachability, points: ArrayLike,
               axes: ArrayLike, face_axes: ArrayLike, cone: float, window: int = 5
               ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Commanded tool axes made reachable where the tilt tolerance allows.

    Args:
        reach_axis: fast reachability with tilt tolerance 0 (the exact test of one axis).
        reach_cone: fast reachability whose tilt tolerance is ``cone``.
        points: (N, 3) TCP positions, robot base frame, m.
        axes: (N, 3) unit commanded tool axes (the smoothed inward normals).
        face_axes: (N, 3) unit inward face normals under the waypoints.
        cone: rad, the tilt allowed from the face normal.
        window: waypoints over which tilted axes are blended back into the path.

    Returns:
        (axes (N, 3): unchanged where reachable, else a reachable direction within ``cone`` of
        the face normal, blended with the neighbours where that stays reachable and inside the
        cone; reachable (N,) bool: some axis within the cone reaches the waypoint).
    """
    P = np.asarray(points, float).reshape(-1, 3)
    A = np.asarray(axes, float).reshape(-1, 3)
    Fa = np.asarray(face_axes, float).reshape(-1, 3)
    ok = reach_axis.check(P, A)
    if ok.all():
        return A.copy(), ok
    bad = np.flatnonzero(~ok)
    ok_c, D = reach_cone.directions(P[bad], Fa[bad])
    out = A.copy()
    out[bad[ok_c]] = D[ok_c]
    reachable = ok.copy()
    reachable[bad[ok_c]] = True
    if window > 1 and ok_c.any():
        blended = smooth_normals(out, window)
        inside = np.einsum('nd,nd->n', blended, Fa) >= np.cos(cone) - 1e-9
        use = inside & reach_axis.check(P, blended) & reachable
        out[use] = blended[use]
    return out, reachable


def reachability_pair(robot: RobotModel, cone: float,
                      joint_margin: float = DEFAULT_LIMIT_MARGIN
                      ) -> tuple[Reachability, Reachability] | None:
    """(axis test, cone test) fast reachability objects for :func:`adapt_axes`, both with the
    joint margin (rad) of the path IK (None if the robot kind has no analytic model)."""
    try:
        return (make_reachability(robot, 'fast', 0.0, joint_margin=joint_margin),
                make_reachability(robot, 'fast', float(np.degrees(cone)),
                                  joint_margin=joint_margin))
    except ValueError:
        return None


# --------------------------------------------------------------------------- holder

def holder_flange_target(T_world_part: ArrayLike, T_flange_part: ArrayLike,
                         T_world_base: ArrayLike) -> NDArray[np.float64]:
    """(4, 4) T_base_flange the holding arm needs so the part sits at T_world_part.

    T_flange_part is the grasp (part frame in the holder's flange frame, config ``grasp``).
    """
    T_world_flange = np.asarray(T_world_part, float) @ invert(T_flange_part)
    return invert(T_world_base) @ T_world_flange


def holder_joint_target(holder: RobotModel, T_world_part: ArrayLike, T_flange_part: ArrayLike,
                        q_seed: ArrayLike | None = None, rng_seed: int = 3) -> IkResult:
    """The holding arm's joint target for a setup: full-pose IK of the flange through the grasp.

    Returns the IkResult of :func:`cleaning_cell.core.kinematics.ik.solve_pose_ik` (``success``
    False when the holder cannot present the part in that pose).
    """
    T = holder_flange_target(T_world_part, T_flange_part, holder.T_world_base)
    return solve_pose_ik(holder, T, q_seed=q_seed if q_seed is not None else holder.home,
                         rng_seed=rng_seed)


# --------------------------------------------------------------------------- timing

def time_path(q: ArrayLike, points: ArrayLike | None, speed: float | ArrayLike,
              velocity_limits: ArrayLike, min_dt: float = 1e-3) -> NDArray[np.float64]:
    """Times (K,) s from 0 for a path of K joint configurations.

    Each interval lasts long enough for the TCP to move at most at ``speed`` (m/s, scalar or
    (K - 1,)) between ``points`` (K, 3) (None: joint-only motion) and for no joint to exceed
    ``velocity_limits`` (nq,) rad/s (already scaled by any safety factor).
    """
    Q = np.asarray(q, float)
    if Q.ndim != 2:
        raise ValueError(f'q must be (K, nq), got {Q.shape}')
    if len(Q) == 0:
        return np.zeros(0)
    vmax = np.asarray(velocity_limits, float).reshape(-1)
    if vmax.shape != (Q.shape[1],) or np.any(vmax <= 0):
        raise ValueError(f'velocity_limits must be ({Q.shape[1]},) positive, got {vmax}')
    dt = np.max(np.abs(np.diff(Q, axis=0)) / vmax, axis=1) if len(Q) > 1 else np.zeros(0)
    if points is not None and len(Q) > 1:
        P = np.asarray(points, float).reshape(len(Q), 3)
        v = np.broadcast_to(np.asarray(speed, float), (len(Q) - 1,))
        if np.any(v <= 0):
            raise ValueError(f'speed must be > 0 m/s, got {speed!r}')
        dt = np.maximum(dt, np.linalg.norm(np.diff(P, axis=0), axis=1) / v)
    dt = np.maximum(dt, min_dt)
    return np.concatenate([[0.0], np.cumsum(dt)])


def retime_start(q_now: ArrayLike, q: ArrayLike, times: ArrayLike, velocity_limits: ArrayLike,
                 min_dt: float = 0.05) -> NDArray[np.float64]:
    """Times of the points q[1:] of a planned joint path when the arm actually stands at q_now.

    The first interval is stretched so that q_now -> q[1] respects ``velocity_limits`` (rad/s);
    the later intervals keep their planned durations.

    Args:
        q_now: (nq,) the arm's configuration now; q: (K, nq) the planned path (q[0] planned
            start, K >= 2); times: (K,) s from the planned start.

    Returns:
        (K - 1,) s from now for q[1:].
    """
    Q = np.asarray(q, float)
    t = np.asarray(times, float).reshape(-1)
    if Q.ndim != 2 or len(Q) < 2 or t.shape != (len(Q),):
        raise ValueError(f'q must be (K >= 2, nq) with times (K,), got {Q.shape} and {t.shape}')
    vmax = np.asarray(velocity_limits, float).reshape(-1)
    first = max(t[1] - t[0], float(np.max(np.abs(Q[1] - np.asarray(q_now, float)) / vmax)),
                min_dt)
    return first + (t[1:] - t[1])
