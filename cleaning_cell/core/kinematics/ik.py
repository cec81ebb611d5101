"""Exact numerical inverse kinematics with pinocchio: bounded least squares from several seeds.

Tool IK (TCP position + tool axis inside a cone, free roll about the axis) for the cleaning arm,
full 6-D flange-pose IK for the holding arm. Nothing cell-specific: robots come as RobotModel.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from cleaning_cell.core.kinematics.robots import RobotModel

#: Weight of the tilt / orientation residual (metres per radian) against position error.
ANGLE_WEIGHT = 0.2
#: Seeds are pulled this far (rad) inside the joint limits: least_squares wants x0 strictly inside.
_INSIDE = 1e-7


@dataclass
class IkResult:
    """Outcome of an IK solve.

    success: position_error <= position_tol and tilt within tolerance (+1e-6 rad), q in limits.
    q: (nq,) joint angles, rad (the best found, even on failure).
    position_error: |TCP - target|, m. tilt: angle between tool axis and target axis, rad
    (for pose IK: the rotation angle between achieved and target flange orientation).
    """

    success: bool
    q: NDArray[np.float64]
    position_error: float
    tilt: float
    seeds_tried: int = 0


def fk_tcp(robot: RobotModel, q: ArrayLike) -> NDArray[np.float64]:
    """(4, 4) TCP pose in the robot base frame for q (nq,), rad."""
    return robot.fk(q)


def _unit(v: ArrayLike, what: str) -> NDArray[np.float64]:
    v = np.asarray(v, float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f'{what} must be a finite 3-vector, got shape {v.shape}')
    n = np.linalg.norm(v)
    if n < 1e-9:
        raise ValueError(f'{what} must be non-zero, got {v.tolist()}')
    return v / n


def seed_configurations(robot: RobotModel, n_random: int, rng_seed: int,
                        q_seed: ArrayLike | None = None,
                        extra: ArrayLike | None = None, margin: float = 0.0
                        ) -> NDArray[np.float64]:
    """(K, nq) start points: q_seed (if any), extra rows, home, then n_random uniform in limits.

    Every row is pulled strictly inside the limits less ``margin`` (rad).
    """
    lo, hi = robot.lower + margin, robot.upper - margin
    rows = []
    if q_seed is not None:
        rows.append(np.asarray(q_seed, float).reshape(1, -1))
    if extra is not None:
        rows.append(np.asarray(extra, float).reshape(-1, robot.nq))
    rows.append(robot.home.reshape(1, -1))
    rng = np.random.default_rng(rng_seed)
    rows.append(rng.uniform(lo, hi, size=(n_random, robot.nq)))
    Q = np.vstack(rows)
    if Q.shape[1] != robot.nq:
        raise ValueError(f'seed configurations must have {robot.nq} columns, got {Q.shape}')
    return np.clip(Q, lo + _INSIDE, hi - _INSIDE)


class _Stop:
    """least_squares callback: stop on success, or when the cost stalls far above success.

    Stall: after ``warmup`` iterations the cost fell by less than ``stall`` (fraction) over the
    last ``window`` iterations while still above ``100 * done_cost``.
    """

    def __init__(self, done_cost: float, warmup: int = 8, window: int = 4, stall: float = 0.05):
        self.done_cost, self.warmup, self.window, self.stall = done_cost, warmup, window, stall
        self.costs: list[float] = []

    def __call__(self, intermediate_result) -> None:
        c = float(intermediate_result.cost)
        self.costs.append(c)
        if c <= self.done_cost:
            raise StopIteration
        k = len(self.costs)
        if (k > self.warmup and c > 100.0 * self.done_cost
                and c > (1.0 - self.stall) * self.costs[k - 1 - self.window]):
            raise StopIteration


def _frame_jacobian(robot: RobotModel, q: NDArray, frame_id: int, reference
                    ) -> tuple[NDArray[np.float64], pin.SE3]:
    """(J (6, nq) in ``reference``, placement in world) of a frame at q (rad), one pass of
    forward kinematics."""
    pin.computeJointJacobians(robot.model, robot.data, q)      # also runs forward kinematics
    pin.updateFramePlacement(robot.model, robot.data, frame_id)
    J = pin.getFrameJacobian(robot.model, robot.data, frame_id, reference)
    return np.array(J), robot.data.oMf[frame_id]


def _least_squares(residual, jac, q0: NDArray, robot: RobotModel, done_cost: float,
                   max_nfev: int, margin: float = 0.0):
    """Bounded least squares (scipy dogbox: fast on small problems with active bounds) inside
    the joint limits less ``margin`` (rad)."""
    return least_squares(residual, q0, jac=jac,
                         bounds=(robot.lower + margin, robot.upper - margin),
                         method='dogbox', xtol=1e-12, ftol=1e-12, gtol=1e-12,
                         max_nfev=max_nfev, callback=_Stop(done_cost))


class _ToolProblem:
    """Residual (position (3), weighted tilt excess (3)) and its Jacobian for least_squares.

    The tilt residual is z - t, t the direction of the cone (axis, tol) closest to the tool
    axis z: zero inside the cone, |z - t| = 2 sin((theta - tol) / 2) outside, smooth at tol = 0.
    """

    def __init__(self, robot: RobotModel, point: NDArray, axis: NDArray, tol: float):
        self.robot, self.point, self.axis, self.tol = robot, point, axis, tol
        self.cos_tol, self.sin_tol = np.cos(tol), np.sin(tol)
        self._q: NDArray | None = None

    def _update(self, q: NDArray) -> None:
        if self._q is not None and np.array_equal(q, self._q):
            return
        self.J, M = _frame_jacobian(self.robot, q, self.robot.tcp_id, pin.LOCAL_WORLD_ALIGNED)
        self._q = q.copy()
        self.p = np.array(M.translation)
        self.z = np.array(M.rotation[:, 2])

    def tilt(self) -> float:
        return float(np.arccos(np.clip(self.z @ self.axis, -1.0, 1.0)))

    def _cone(self) -> tuple[NDArray, NDArray]:
        """t (3,) and dt/dz (3, 3); t = z (no residual) when z is inside the cone."""
        a, z = self.axis, self.z
        if self.tilt() <= self.tol:
            return z, np.eye(3)
        zp = z - (z @ a) * a
        n = np.linalg.norm(zp)
        if n < 1e-12:  # z = -a: any cone rim direction is closest; pick one, no derivative
            e = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
            e /= np.linalg.norm(e)
            return self.cos_tol * a + self.sin_tol * e, np.zeros((3, 3))
        e = zp / n
        P = np.eye(3) - np.outer(a, a)
        dt = self.sin_tol / n * (np.eye(3) - np.outer(e, e)) @ P
        return self.cos_tol * a + self.sin_tol * e, dt

    def residual(self, q: NDArray) -> NDArray:
        self._update(q)
        t, _ = self._cone()
        return np.concatenate([self.p - self.point, ANGLE_WEIGHT * (self.z - t)])

    def jac(self, q: NDArray) -> NDArray:
        self._update(q)
        out = np.zeros((6, self.robot.nq))
        out[:3] = self.J[:3]
        _, dt = self._cone()
        dz = np.cross(self.J[3:].T, self.z).T          # (3, nq): omega_j x z
        out[3:] = ANGLE_WEIGHT * (np.eye(3) - dt) @ dz
        return out


def solve_tool_ik(robot: RobotModel, point: ArrayLike, axis: ArrayLike, tol: float,
                  q_seed: ArrayLike | None = None, seeds: int = 12, rng_seed: int = 3,
                  position_tol: float = 1e-4, extra_seeds: ArrayLike | None = None,
                  max_nfev: int = 60, margin: float = 0.0) -> IkResult:
    """TCP at ``point`` with the tool z axis within ``tol`` of ``axis``, any roll about it,
    every joint at least ``margin`` (rad) inside its limits.

    Args:
        point: (3,) TCP target in the robot base frame, m.
        axis: (3,) desired tool z axis (normalised here; zero/non-finite raises ValueError).
        tol: tilt tolerance, rad (>= 0).
        q_seed: (nq,) tried first; then extra_seeds (K, nq), home, ``seeds`` random in limits.
        position_tol: success threshold on the position error, m.
        margin: rad, >= 0 and less than half of every joint's range.

    Returns the first successful IkResult, or the best failure (least residual).
    """
    p = np.asarray(point, float).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f'point must be a finite 3-vector, got shape {p.shape}')
    a = _unit(axis, 'axis')
    if not np.isfinite(tol) or tol < 0:
        raise ValueError(f'tol must be >= 0 rad, got {tol!r}')
    margin = float(margin)
    if not np.isfinite(margin) or margin < 0 or np.any(robot.upper - robot.lower <= 2 * margin):
        raise ValueError(f'margin must be >= 0 rad and leave every joint a range, got {margin!r}')
    lo, hi = robot.lower + margin, robot.upper - margin
    prob = _ToolProblem(robot, p, a, float(tol))
    done = 0.5 * (0.1 * position_tol) ** 2   # cost = 0.5 |residual|^2
    best: IkResult | None = None
    best_cost = np.inf
    starts = seed_configurations(robot, seeds, rng_seed, q_seed, extra_seeds, margin)
    for k, q0 in enumerate(starts, start=1):
        sol = _least_squares(prob.residual, prob.jac, q0, robot, done, max_nfev, margin)
        q = np.clip(sol.x, lo, hi)
        prob.residual(q)
        err = float(np.linalg.norm(prob.p - p))
        tilt = prob.tilt()
        ok = err <= position_tol and tilt <= tol + 1e-6
        cost = err + ANGLE_WEIGHT * max(0.0, tilt - tol)
        if ok or cost < best_cost:
            best, best_cost = IkResult(ok, q, err, tilt, k), cost
        if ok:
            break
    assert best is not None
    best.seeds_tried = len(starts) if not best.success else best.seeds_tried
    return best


class _PoseProblem:
    """Residual (position (3), weighted log3 orientation error (3)) for a flange pose target."""

    def __init__(self, robot: RobotModel, T_target: NDArray):
        self.robot = robot
        self.p_t = T_target[:3, 3].copy()
        self.R_t = T_target[:3, :3].copy()
        self._q: NDArray | None = None

    def _update(self, q: NDArray) -> None:
        if self._q is not None and np.array_equal(q, self._q):
            return
        self.J, M = _frame_jacobian(self.robot, q, self.robot.flange_id, pin.LOCAL)
        self._q = q.copy()
        self.R = np.array(M.rotation)
        self.p = np.array(M.translation)
        self.E = self.R_t.T @ self.R
        self.e = np.array(pin.log3(self.E))

    def residual(self, q: NDArray) -> NDArray:
        self._update(q)
        return np.concatenate([self.p - self.p_t, ANGLE_WEIGHT * self.e])

    def jac(self, q: NDArray) -> NDArray:
        self._update(q)
        lin = self.R @ self.J[:3]
        ang = np.array(pin.Jlog3(self.E)) @ self.J[3:]
        return np.vstack([lin, ANGLE_WEIGHT * ang])


def solve_pose_ik(robot: RobotModel, T_base_flange_target: ArrayLike,
                  q_seed: ArrayLike | None = None, seeds: int = 12, rng_seed: int = 3,
                  position_tol: float = 1e-4, orientation_tol: float = 1e-3,
                  max_nfev: int = 80) -> IkResult:
    """Flange at the full 6-D pose ``T_base_flange_target`` (4, 4) in the robot base frame.

    ``tilt`` of the result is the remaining rotation angle, rad; success iff position error
    <= position_tol (m) and rotation error <= orientation_tol (rad).
    """
    T = np.asarray(T_base_flange_target, float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f'T_base_flange_target must be a finite (4, 4) matrix, got {T.shape}')
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError('T_base_flange_target rotation is not a rotation matrix')
    prob = _PoseProblem(robot, T)
    done = 0.5 * min(0.1 * position_tol, 0.1 * ANGLE_WEIGHT * orientation_tol) ** 2
    best: IkResult | None = None
    best_cost = np.inf
    starts = seed_configurations(robot, seeds, rng_seed, q_seed)
    for k, q0 in enumerate(starts, start=1):
        sol = _least_squares(prob.residual, prob.jac, q0, robot, done, max_nfev)
        q = np.clip(sol.x, robot.lower, robot.upper)
        prob.residual(q)
        err = float(np.linalg.norm(prob.p - prob.p_t))
        ang = float(np.linalg.norm(prob.e))
        ok = err <= position_tol and ang <= orientation_tol
        cost = err + ANGLE_WEIGHT * ang
        if ok or cost < best_cost:
            best, best_cost = IkResult(ok, q, err, ang, k), cost
        if ok:
            break
    assert best is not None
    best.seeds_tried = len(starts) if not best.success else best.seeds_tried
    return best
