"""Patch reachability (paper §IV): can the arm put its TCP on a point with the tool axis inside a
cone about the inward surface normal? One interface, an exact (numerical IK) and fast (analytic)
implementations, and ``reachable_patches``, the per-setup call of the setup planner.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.geometry.transforms import apply, rotate
from cleaning_cell.core.kinematics.ik import solve_tool_ik
from cleaning_cell.core.kinematics.robots import RobotModel

METHODS = ('fast', 'exact')


@runtime_checkable
class Reachability(Protocol):
    """Vertex reachability test of one robot for one tool-tilt tolerance and joint margin."""

    n_vertex_checks: int  # running count of points checked

    def check(self, points: np.ndarray, axes: np.ndarray) -> np.ndarray:
        """(N,) bool: exists q at least the joint margin inside every joint limit with the TCP
        at points[i] (N, 3), robot base frame, metres, and the tool z axis within the tilt
        tolerance of axes[i] (N, 3) (the desired tool axis, pointing INTO the surface), any
        rotation about the tool axis."""
        ...


def validate_points_axes(points: ArrayLike, axes: ArrayLike) -> tuple[NDArray, NDArray]:
    """Normalise (points, axes) to float64 (N, 3) arrays; axes are scaled to unit length.

    Raises:
        ValueError: a shape is not (N, 3), the two N differ, a value is not finite, or an axis
            is (nearly) zero; the message names the offending shape or row.
    """
    P = np.asarray(points, dtype=np.float64)
    A = np.asarray(axes, dtype=np.float64)
    if P.ndim == 1 and P.shape == (3,):
        P = P.reshape(1, 3)
    if A.ndim == 1 and A.shape == (3,):
        A = A.reshape(1, 3)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f'points must have shape (N, 3), got {P.shape}')
    if A.ndim != 2 or A.shape[1] != 3:
        raise ValueError(f'axes must have shape (N, 3), got {A.shape}')
    if P.shape[0] != A.shape[0]:
        raise ValueError(f'points {P.shape} and axes {A.shape} must have the same N')
    if not np.all(np.isfinite(P)):
        raise ValueError(f'points contain non-finite values (row {_first_bad(P)})')
    if not np.all(np.isfinite(A)):
        raise ValueError(f'axes contain non-finite values (row {_first_bad(A)})')
    norm = np.sqrt(np.einsum('ij,ij->i', A, A))
    if np.any(norm < 1e-9):
        i = int(np.argmax(norm < 1e-9))
        raise ValueError(f'axes must be non-zero; row {i} is {A[i].tolist()}')
    return np.ascontiguousarray(P), A / norm[:, None]


def _first_bad(X: NDArray) -> int:
    return int(np.argmax(~np.all(np.isfinite(X), axis=1)))


def check_margin(robot: RobotModel, joint_margin: float) -> float:
    """``joint_margin`` (rad) as a float after checking it: finite, >= 0 and leaving every joint
    a non-empty range [lower + m, upper - m].

    Raises:
        ValueError: names the value and the narrowest joint.
    """
    m = float(joint_margin)
    if not np.isfinite(m) or m < 0.0:
        raise ValueError(f'joint_margin must be a finite angle >= 0 rad, got {joint_margin!r}')
    span = robot.upper - robot.lower
    if np.any(span - 2.0 * m < 0.0):
        j = int(np.argmin(span))
        raise ValueError(f'joint_margin {m:g} rad leaves no range on joint {j + 1} '
                         f'(range {span[j]:g} rad)')
    return m


def margin_limits(robot: RobotModel, joint_margin: float) -> tuple[NDArray, NDArray]:
    """(lo, hi) (nq,) rad: the joint limits pulled ``joint_margin`` rad inwards."""
    m = check_margin(robot, joint_margin)
    return robot.lower + m, robot.upper - m


def limit_clearance(robot: RobotModel, q: ArrayLike) -> float:
    """rad: the smallest distance of a joint of q (nq,) from its nearer limit (< 0: outside)."""
    q = np.asarray(q, float)
    return float(np.min(np.minimum(q - robot.lower, robot.upper - q)))


# --- cone geometry shared by the fast implementations ------------------------------------------

def cone_basis(axes: NDArray) -> tuple[NDArray, NDArray]:
    """Two unit vectors (N, 3) each, orthonormal to each other and to the unit axes (N, 3)."""
    h = np.zeros_like(axes)
    use_x = np.abs(axes[:, 0]) < 0.9
    h[use_x, 0] = 1.0
    h[~use_x, 1] = 1.0
    e1 = np.cross(axes, h)
    e1 /= np.sqrt(np.einsum('ij,ij->i', e1, e1))[:, None]
    return e1, np.cross(axes, e1)


def ring_directions(axes: NDArray, e1: NDArray, e2: NDArray, theta: float, k: int,
                    phase: float = 0.0) -> NDArray:
    """(N, k, 3) unit directions at angle theta (rad) from each axis, k evenly spaced."""
    phi = phase + 2.0 * np.pi * np.arange(k) / k
    c, s = np.cos(theta), np.sin(theta)
    return (c * axes[:, None, :]
            + s * (np.cos(phi)[None, :, None] * e1[:, None, :]
                   + np.sin(phi)[None, :, None] * e2[:, None, :]))


def tilt_toward(axes: NDArray, target: NDArray, max_angle: float) -> NDArray:
    """(N, 3): each axis turned toward target (N, 3, unit) by min(max_angle, angle between)."""
    t_dot = np.einsum('ij,ij->i', target, axes)
    perp = target - t_dot[:, None] * axes
    n = np.sqrt(np.einsum('ij,ij->i', perp, perp))
    ang = np.minimum(np.arctan2(n, t_dot), max_angle)
    safe = n > 1e-12
    perp[safe] /= n[safe, None]
    perp[~safe] = 0.0
    return np.cos(ang)[:, None] * axes + np.sin(ang)[:, None] * perp


#: Sample rings of the cone search after the centre and the analytic candidates:
#: (angle as a fraction of the tolerance, number of directions, phase as a fraction of a step).
#: Each ring is evaluated only for the points no earlier stage has decided.
RINGS = ((1.0, 12, 0.0), (0.5, 6, 0.5), (1.0, 12, 0.5))


class ConeSearchReachability:
    """Fast reachability: an exact test for one tool direction, searched over the tilt cone.

    Subclasses set ``_S`` (the shoulder point, base frame) and implement ``_out(p, a)`` (cheap:
    surely unreachable for the whole cone), ``_feasible(p, d)`` (exact for a single tool
    direction d) and ``_solve_direction(p, d)`` (a joint witness for a feasible direction).

    ``joint_margin`` (rad, >= 0): every joint must stay this far inside its limits (the
    subclasses test the limits pulled in by it, and witnesses are confirmed against them).

    Search, each stage only for the points still open: the cone centre, four analytic candidates
    (:meth:`_candidates`), then the sample rings ``rings`` (default :data:`RINGS`: 30 more
    directions, 35 in all). A positive is always backed by a direction for which the exact
    single-direction test passed, so only the sampling can miss (false negatives).
    """

    def __init__(self, robot: RobotModel, tilt_tolerance_deg: float = 10.0,
                 rings: tuple[tuple[float, int, float], ...] = RINGS, joint_margin: float = 0.0):
        if not np.isfinite(tilt_tolerance_deg) or not 0.0 <= tilt_tolerance_deg < 90.0:
            raise ValueError(f'tilt_tolerance_deg must be in [0, 90), got {tilt_tolerance_deg!r}')
        self.robot = robot
        self.joint_margin = check_margin(robot, joint_margin)
        self.lo, self.hi = margin_limits(robot, self.joint_margin)
        self.tilt_tolerance_deg = float(tilt_tolerance_deg)
        self.tol = float(np.radians(tilt_tolerance_deg))
        self.rings = tuple((float(f), int(k), float(ph)) for f, k, ph in rings)
        self.n_vertex_checks = 0

    # --- set by subclasses ---------------------------------------------------------------------
    _S: NDArray                        # (3,) shoulder point, base frame, m
    wrist_range: tuple[float, float]   # (min, max) shoulder to wrist-centre distance, m

    @property
    def shoulder(self) -> NDArray:
        """(3,) the shoulder point in the base frame, m."""
        return self._S.copy()

    # --- subclass hooks -----------------------------------------------------------------------

    def _out(self, p: NDArray, a: NDArray) -> NDArray:
        raise NotImplementedError

    def _feasible(self, p: NDArray, d: NDArray) -> NDArray:
        raise NotImplementedError

    def _solve_direction(self, p: NDArray, d: NDArray) -> NDArray | None:
        raise NotImplementedError

    def _candidates(self, p: NDArray, a: NDArray) -> NDArray:
        """(M, 4, 3) analytic extra directions: the axis tilted by the full tolerance toward the
        shoulder ``self._S`` (reach, wrist bend), away from it (too close), down and up (the
        wrist centre W = p - L d moves up or down: the shoulder-joint limit)."""
        t = p - self._S
        t /= np.maximum(np.sqrt(np.einsum('ij,ij->i', t, t)), 1e-300)[:, None]
        down = np.broadcast_to([0.0, 0.0, -1.0], a.shape)
        return np.stack([tilt_toward(a, t, self.tol), tilt_toward(a, -t, self.tol),
                         tilt_toward(a, down, self.tol), tilt_toward(a, -down, self.tol)],
                        axis=1)

    # --- public -------------------------------------------------------------------------------
    def check(self, points: ArrayLike, axes: ArrayLike) -> NDArray[np.bool_]:
        """(N,) bool, see :class:`Reachability`; axes are normalised (zero axes raise)."""
        ok, _ = self._search(*validate_points_axes(points, axes))
        return ok

    def directions(self, points: ArrayLike, axes: ArrayLike) -> tuple[NDArray, NDArray]:
        """(ok (N,) bool, d (N, 3)): a feasible tool direction per reachable point (NaN else)."""
        return self._search(*validate_points_axes(points, axes))

    def witness(self, points: ArrayLike, axes: ArrayLike) -> tuple[NDArray, NDArray]:
        """(ok (N,) bool, q (N, nq) rad): a joint solution per reachable point, NaN elsewhere.

        Each q is confirmed by pinocchio FK (TCP within 1e-6 m, tilt within tolerance + 1e-6,
        joint limits less the joint margin); a point whose witness fails the confirmation is
        reported unreachable. One pinocchio call per point: for the few points a trajectory
        needs, not for planning.
        """
        P, A = validate_points_axes(points, axes)
        ok, D = self._search(P, A)
        Q = np.full((len(P), self.robot.nq), np.nan)
        for i in np.flatnonzero(ok):
            q = self._solve_direction(P[i], D[i])
            if q is not None and self._confirm(q, P[i], A[i]):
                Q[i] = q
            else:
                ok[i] = False
        return ok, Q

    def _confirm(self, q: NDArray, p: NDArray, a: NDArray) -> bool:
        if np.any(q < self.lo - 1e-9) or np.any(q > self.hi + 1e-9):
            return False
        T = self.robot.fk(q)
        tilt = np.arccos(np.clip(T[:3, 2] @ a, -1.0, 1.0))
        return bool(np.linalg.norm(T[:3, 3] - p) <= 1e-6 and tilt <= self.tol + 1e-6)

    # --- the search ---------------------------------------------------------------------------
    def _search(self, P: NDArray, A: NDArray) -> tuple[NDArray, NDArray]:
        n = len(P)
        self.n_vertex_checks += n
        ok = np.zeros(n, bool)
        D = np.full((n, 3), np.nan)
        idx = np.flatnonzero(~self._out(P, A))
        if idx.size == 0:
            return ok, D
        hit = self._feasible(P[idx], A[idx])            # the cone centre
        ok[idx[hit]] = True
        D[idx[hit]] = A[idx[hit]]
        idx = idx[~hit]
        if self.tol == 0.0:
            return ok, D
        for stage in range(len(self.rings) + 1):
            if idx.size == 0:
                break
            p, a = P[idx], A[idx]
            if stage == 0:
                dirs = self._candidates(p, a)
            else:
                frac, k, phase = self.rings[stage - 1]
                e1, e2 = cone_basis(a)
                dirs = ring_directions(a, e1, e2, frac * self.tol, k, 2 * np.pi * phase / k)
            m, k = dirs.shape[:2]
            feas = self._feasible(np.repeat(p, k, axis=0), dirs.reshape(-1, 3)).reshape(m, k)
            hit = feas.any(axis=1)
            first = np.argmax(feas, axis=1)
            ok[idx[hit]] = True
            D[idx[hit]] = dirs[hit, first[hit]]
            idx = idx[~hit]
        return ok, D


class ExactReachability:
    """Reachability by numerical IK (:func:`solve_tool_ik`) per point: slow, the reference.

    Points farther from the first joint's origin than the sum of the link segment lengths plus
    the TCP offset are rejected without IK (a bound, not an approximation). ``joint_margin``
    (rad): the IK bounds are the joint limits pulled in by it.
    """

    def __init__(self, robot: RobotModel, tilt_tolerance_deg: float = 10.0, seeds: int = 12,
                 rng_seed: int = 3, position_tol: float = 1e-4, witness=None,
                 joint_margin: float = 0.0):
        if not np.isfinite(tilt_tolerance_deg) or not 0.0 <= tilt_tolerance_deg < 90.0:
            raise ValueError(f'tilt_tolerance_deg must be in [0, 90), got {tilt_tolerance_deg!r}')
        self.robot = robot
        self.joint_margin = check_margin(robot, joint_margin)
        self.tilt_tolerance_deg = float(tilt_tolerance_deg)
        self.tol = float(np.radians(tilt_tolerance_deg))
        self.seeds, self.rng_seed, self.position_tol = int(seeds), int(rng_seed), position_tol
        self.witness = witness  # optional fast method: its witness q is tried as one more seed
        self.n_vertex_checks = 0
        q0 = robot.home
        O = robot.joint_origins(q0)
        tcp = robot.fk(q0)[:3, 3]
        self._centre = O[0]
        self._reach = float(np.sum(np.linalg.norm(np.diff(np.vstack([O, tcp]), axis=0), axis=1)))
        self.last_q: NDArray | None = None

    def check(self, points: ArrayLike, axes: ArrayLike) -> NDArray[np.bool_]:
        """(N,) bool, see :class:`Reachability`. Joint solutions are kept in ``last_q``."""
        P, A = validate_points_axes(points, axes)
        self.n_vertex_checks += len(P)
        ok = np.zeros(len(P), bool)
        Q = np.full((len(P), self.robot.nq), np.nan)
        near = np.linalg.norm(P - self._centre, axis=1) <= self._reach + 1e-9
        extra = None
        if self.witness is not None and near.any():
            w_ok, w_q = self.witness.witness(P[near], A[near])
            extra = np.full((len(P), self.robot.nq), np.nan)
            extra[np.flatnonzero(near)[w_ok]] = w_q[w_ok]
        for i in np.flatnonzero(near):
            seed = None if extra is None or np.isnan(extra[i, 0]) else extra[i]
            res = solve_tool_ik(self.robot, P[i], A[i], self.tol, q_seed=seed,
                                seeds=self.seeds, rng_seed=self.rng_seed,
                                position_tol=self.position_tol, margin=self.joint_margin)
            ok[i] = res.success
            if res.success:
                Q[i] = res.q
        self.last_q = Q
        return ok


def reachable_patches(reach: Reachability, T_base_part: ArrayLike, vertices: ArrayLike,
                      faces: ArrayLike, normals: ArrayLike,
                      patch_ids: ArrayLike | None = None) -> NDArray[np.bool_]:
    """(P,) bool: patch (face) f reachable iff its 3 vertices pass ``reach.check`` with the
    face's inward normal ``-normals[f]``, all moved into the robot base frame by T_base_part.

    Args:
        T_base_part: (4, 4) part pose in the robot base frame.
        vertices: (V, 3) part-frame vertices, metres. faces: (F, 3) vertex indices.
        normals: (F, 3) outward unit face normals of the cleaned side, part frame.
        patch_ids: (P,) face indices to test (default: all F faces, P = F).
    """
    T = np.asarray(T_base_part, float)
    if T.shape != (4, 4):
        raise ValueError(f'T_base_part must have shape (4, 4), got {T.shape}')
    V = np.asarray(vertices, float)
    F = np.asarray(faces)
    N = np.asarray(normals, float)
    if V.ndim != 2 or V.shape[1] != 3:
        raise ValueError(f'vertices must have shape (V, 3), got {V.shape}')
    if F.ndim != 2 or F.shape[1] != 3 or not np.issubdtype(F.dtype, np.integer):
        raise ValueError(f'faces must be integer (F, 3), got {F.shape} {F.dtype}')
    if N.shape != F.shape:
        raise ValueError(f'normals must have shape {F.shape} like faces, got {N.shape}')
    ids = np.arange(len(F)) if patch_ids is None else np.asarray(patch_ids).reshape(-1)
    if ids.size and (not np.issubdtype(ids.dtype, np.integer) or ids.min() < 0
                     or ids.max() >= len(F)):
        raise ValueError(f'patch_ids must be integer face indices in [0, {len(F)})')
    if F.size and (F.min() < 0 or F.max() >= len(V)):
        raise ValueError(f'faces index vertices outside [0, {len(V)})')
    if ids.size == 0:
        return np.zeros(0, bool)
    corners = F[ids].reshape(-1)                       # (3P,)
    points = apply(T, V[corners])
    inward = -rotate(T, N[ids])                        # (P, 3)
    axes = np.repeat(inward, 3, axis=0)
    return np.asarray(reach.check(points, axes)).reshape(-1, 3).all(axis=1)
