"""Fast analytic reachability of the KUKA LBR iiwa (spherical shoulder and wrist, free joint 7).

For one tool direction d the test is exact: elbow-length limit from q4, and the swivel-angle arcs
allowed by |q2| and |q6|; the 20-degree gaps of joints 1, 3, 5 never block a goal (see below).
With a joint margin m every limit is pulled in by m: |q2|, |q4|, |q6| <= qmax - m, and joints
1, 3, 5 still never block while their range less 2 m spans at least pi (checked).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cleaning_cell.core.kinematics.reachability import ConeSearchReachability
from cleaning_cell.core.kinematics.robots import RobotModel


@dataclass(frozen=True)
class IiwaGeometry:
    """Kinematic constants of an iiwa-like arm, read from its pinocchio model.

    S: (3,) shoulder (joints 1-3 meet), base frame, m. a: shoulder-elbow, b: elbow-wrist,
    L: wrist centre to TCP along the tool axis, m. q2max, q4max, q6max: |q| limits less the
    joint margin, rad.
    """

    S: NDArray[np.float64]
    a: float
    b: float
    L: float
    q2max: float
    q4max: float
    q6max: float

    @property
    def r_max(self) -> float:
        """Largest shoulder-wrist distance (q4 = 0), m."""
        return self.a + self.b

    @property
    def r_min(self) -> float:
        """Smallest shoulder-wrist distance (|q4| = q4max), m."""
        return float(np.sqrt(self.a ** 2 + self.b ** 2 + 2 * self.a * self.b
                             * np.cos(self.q4max)))


def iiwa_geometry(robot: RobotModel, joint_margin: float = 0.0) -> IiwaGeometry:
    """Read and verify the iiwa structure from the model.

    Checks (at the home pose and two fixed random poses): 7 revolute z joints; joint 2 origin S
    fixed on the joint-1 axis; |E - S|, |W - E|, |TCP - W| constant (E, W = joint 4, 6 origins)
    with TCP - W along the tool axis; |q2|, |q4|, |q6| equal to the angles z->SE, SE->EW,
    EW->tool axis; symmetric limits on joints 2, 4, 6 and at least pi of range on 1, 3, 5, 7
    after pulling every limit in by ``joint_margin`` (rad).

    Raises:
        ValueError: the robot does not have this structure (names the failed check).
    """
    m_ = float(joint_margin)
    m = robot.model
    if robot.nq != 7 or any(m.joints[i].shortname() != 'JointModelRZ' for i in range(1, 8)):
        raise ValueError(f'{robot.name}: not an iiwa-like arm (needs 7 revolute z joints)')
    lo, hi = robot.lower, robot.upper
    for j in (1, 3, 5):
        if not np.isclose(lo[j], -hi[j]):
            raise ValueError(f'{robot.name}: joint {j + 1} limits must be symmetric, '
                             f'got [{lo[j]}, {hi[j]}]')
    for j in (0, 2, 4, 6):
        if hi[j] - lo[j] - 2 * m_ < np.pi:
            raise ValueError(f'{robot.name}: joint {j + 1} range less the margin {m_:g} rad '
                             f'must span at least pi, got [{lo[j]}, {hi[j]}]')
    for j in (1, 3, 5):
        if hi[j] - m_ <= 0.0:
            raise ValueError(f'{robot.name}: joint margin {m_:g} rad leaves joint {j + 1} '
                             f'no range (limit {hi[j]})')
    rng = np.random.default_rng(0)
    qs = [robot.home, rng.uniform(lo, hi), rng.uniform(lo, hi)]
    geo = None
    for q in qs:
        O = robot.joint_origins(q)
        X = robot.joint_axes(q)
        T = robot.fk(q)
        S, E, W, tcp, z = O[1], O[3], O[5], T[:3, 3], T[:3, 2]
        a, b, L = np.linalg.norm(E - S), np.linalg.norm(W - E), np.linalg.norm(tcp - W)
        if geo is None:
            geo = IiwaGeometry(S.copy(), float(a), float(b), float(L), float(hi[1] - m_),
                               float(hi[3] - m_), float(hi[5] - m_))
        u, v = (E - S) / a, (W - E) / b
        checks = {
            'shoulder fixed': np.allclose(S, geo.S, atol=1e-9),
            'link lengths constant': np.allclose([a, b, L], [geo.a, geo.b, geo.L], atol=1e-9),
            'tool offset along the tool axis': np.allclose(tcp - W, L * z, atol=1e-9),
            'joints 1-3 meet at S': np.allclose(np.cross(X[0], S - O[0]), 0, atol=1e-9)
            and np.allclose(np.cross(X[2], u), 0, atol=1e-9),
            'joints 5-7 meet at W': np.allclose(np.cross(X[4], v), 0, atol=1e-9)
            and np.allclose(np.cross(X[6], z), 0, atol=1e-9),
            '|q2| = angle(z1, SE)': np.isclose(np.arccos(np.clip(X[0] @ u, -1, 1)), abs(q[1])),
            '|q4| = angle(SE, EW)': np.isclose(np.arccos(np.clip(u @ v, -1, 1)), abs(q[3])),
            '|q6| = angle(EW, tool)': np.isclose(np.arccos(np.clip(v @ z, -1, 1)), abs(q[5])),
        }
        failed = [k for k, good in checks.items() if not good]
        if failed:
            raise ValueError(f'{robot.name}: not an iiwa-like arm: {failed}')
    assert geo is not None
    return geo


class IiwaReachability(ConeSearchReachability):
    """Analytic reachability of the iiwa TCP with the tool axis in a cone (free joint 7).

    For a tool direction d: wrist centre W = p - L d must satisfy r = |W - S| in [r_min, r_max]
    (q4); the elbow E then lies on a circle about S-W (swivel angle psi), and |q2| <= q2max,
    |q6| <= q6max are each ``A cos(psi - phi) >= k``: an arc of psi; the goal is feasible iff
    the two arcs meet. Joints 1, 3, 5 have |q| <= 170 deg but the flips
    (q1 + pi, -q2, q3 + pi), (q3 + pi, -q4, q5 + pi), (q5 + pi, -q6, q7 + pi) leave the flange pose
    unchanged, so one of each pair lands inside its limits; joint 7 is free (roll about the tool).

    Joint margin m (rad): q2max, q4max, q6max are reduced by m; for joints 1, 3, 5 the allowed
    set [lo + m, hi - m] (330 deg at m = 5 deg) still holds q or q + pi for every angle q (its
    gap, 30 deg, is narrower than pi), so they still never block; the witness picks, of q and
    q + pi, the one farther from the limits. The witness swivel angle is the middle of the
    feasible arc (both arcs' intersection), not its edge.
    """

    def __init__(self, robot: RobotModel, tilt_tolerance_deg: float = 10.0, **kw):
        super().__init__(robot, tilt_tolerance_deg, **kw)
        g = self.geometry = iiwa_geometry(robot, self.joint_margin)
        self._S = g.S
        self.wrist_range = (g.r_min, g.r_max)
        self._a2, self._b2 = g.a ** 2, g.b ** 2
        self._rmin2, self._rmax2 = g.r_min ** 2, g.r_max ** 2
        self._k2 = g.a * np.cos(g.q2max)        # (E - S) . z >= k2
        self._k6 = g.b * np.cos(g.q6max)        # (W - E) . d >= k6
        slack = 2.0 * g.L * np.sin(0.5 * self.tol)  # |W(d) - W(a)| over the cone
        self._out_hi2 = (g.r_max + slack) ** 2
        self._out_lo2 = max(g.r_min - slack, 0.0) ** 2

    def _out(self, p: NDArray, a: NDArray) -> NDArray:
        w = p - self._S - self.geometry.L * a
        r2 = np.einsum('ij,ij->i', w, w)
        return (r2 > self._out_hi2) | (r2 < self._out_lo2)

    def _terms(self, p: NDArray, d: NDArray):
        g = self.geometry
        w = p - self._S - g.L * d
        r2 = np.einsum('ij,ij->i', w, w)
        r = np.sqrt(np.maximum(r2, 1e-300))
        c = (self._a2 - self._b2 + r2) / (2.0 * r)
        rho = np.sqrt(np.maximum(self._a2 - c * c, 0.0))
        nz = w[:, 2] / r
        nd = np.einsum('ij,ij->i', w, d) / r
        zp2 = np.maximum(1.0 - nz * nz, 0.0)
        dp2 = np.maximum(1.0 - nd * nd, 0.0)
        zd = d[:, 2] - nz * nd                        # z_perp . d_perp
        A2 = rho * np.sqrt(zp2)
        A6 = rho * np.sqrt(dp2)
        num2 = self._k2 - c * nz                      # need A2 cos(psi - phi2) >= num2
        num6 = self._k6 - (r - c) * nd                # need A6 cos(psi - phi6') >= num6
        return r2, r, rho, zp2, dp2, zd, A2, A6, num2, num6

    def _feasible(self, p: NDArray, d: NDArray) -> NDArray:
        r2, _, _, zp2, dp2, zd, A2, A6, num2, num6 = self._terms(p, d)
        ok = (r2 <= self._rmax2) & (r2 >= self._rmin2) & (num2 <= A2) & (num6 <= A6)
        k2 = np.clip(num2 / np.maximum(A2, 1e-300), -1.0, 1.0)
        k6 = np.clip(num6 / np.maximum(A6, 1e-300), -1.0, 1.0)
        # arcs of half-width acos(k2), acos(k6) with centres Delta apart meet iff
        # acos(k2) + acos(k6) >= pi (k2 + k6 <= 0) or cos(Delta) >= cos(acos k2 + acos k6)
        rhs = (k2 * k6 - np.sqrt((1.0 - k2 * k2) * (1.0 - k6 * k6))) * np.sqrt(zp2 * dp2)
        return ok & ((k2 + k6 <= 0.0) | (-zd >= rhs))

    # --- witness: a joint solution for a feasible direction --------------------------------
    def swivel(self, p: NDArray, d: NDArray) -> NDArray | None:
        """(3,) an elbow position E inside both arcs for point p (3,), direction d (3,)."""
        g = self.geometry
        w = p - self._S - g.L * d
        r = float(np.linalg.norm(w))
        if not g.r_min - 1e-12 <= r <= g.r_max + 1e-12:
            return None
        n = w / r
        c = (self._a2 - self._b2 + r * r) / (2 * r)
        rho = np.sqrt(max(self._a2 - c * c, 0.0))
        zp = np.array([0.0, 0.0, 1.0]) - n[2] * n           # z normal to the S-W axis
        A2 = rho * float(np.linalg.norm(zp))
        if np.linalg.norm(zp) < 1e-9:                       # W straight above/below S
            zp = np.cross(n, [1.0, 0.0, 0.0])
        e1 = zp / np.linalg.norm(zp)
        e2 = np.cross(n, e1)
        dp = d - (n @ d) * n
        A6 = rho * np.linalg.norm(dp)
        num2 = self._k2 - c * n[2]
        num6 = self._k6 - (r - c) * (n @ d)
        b2 = np.pi if num2 <= -A2 else np.arccos(np.clip(num2 / max(A2, 1e-300), -1, 1))
        b6 = np.pi if num6 <= -A6 else np.arccos(np.clip(num6 / max(A6, 1e-300), -1, 1))
        phi6 = np.arctan2(-dp @ e2, -dp @ e1)
        psi = arc_middle(0.0, b2, float(phi6), b6)
        if psi is None:
            return None
        return self._S + c * n + rho * (np.cos(psi) * e1 + np.sin(psi) * e2)

    def _solve_direction(self, p: NDArray, d: NDArray) -> NDArray | None:
        E = self.swivel(p, d)
        if E is None:
            return None
        g = self.geometry
        W = p - g.L * d
        u = (E - self._S) / g.a
        v = (W - E) / g.b
        q = np.zeros(7)
        z1 = self.robot.joint_axes(q)[0]     # the upper arm lies along joint 1's axis at q2 = 0
        # each pair: joint j turns joint j+1's axis normal to (x, y); joint j+1 turns x onto y
        for j, x, y in ((0, z1, u), (2, u, v), (4, v, d)):
            _align_pair(self.robot, q, j, x, y, self.lo, self.hi)
        return q


def arc_middle(c1: float, h1: float, c2: float, h2: float, eps: float = 1e-12) -> float | None:
    """The middle (rad) of the intersection of the circle arcs [c1 - h1, c1 + h1] and
    [c2 - h2, c2 + h2] (half-widths h in [0, pi]; h >= pi is the whole circle), of its longer
    piece if it has two; None if they do not meet. Deterministic (ties: the first piece)."""
    full1, full2 = h1 >= np.pi - eps, h2 >= np.pi - eps
    if full1 and full2:
        d = np.arctan2(np.sin(c2 - c1), np.cos(c2 - c1))
        return float(c1 + 0.5 * d)          # every angle: halfway between the two centres
    if full1:
        return float(c2)
    if full2:
        return float(c1)
    d = float(np.arctan2(np.sin(c2 - c1), np.cos(c2 - c1)))     # c2 relative to c1
    best, best_len = None, -1.0
    for shift in (0.0, 2 * np.pi, -2 * np.pi):
        lo_, hi_ = max(-h1, d + shift - h2), min(h1, d + shift + h2)
        if lo_ <= hi_ + eps and hi_ - lo_ > best_len + eps:
            best, best_len = 0.5 * (lo_ + hi_), hi_ - lo_
    return None if best is None else float(c1 + best)


def _signed_angle(x: NDArray, y: NDArray, k: NDArray) -> float:
    """Angle (rad) turning x to y about unit axis k (x, y taken in the plane normal to k)."""
    return float(np.arctan2(k @ np.cross(x, y), x @ y - (k @ x) * (k @ y)))


def _wrap_into(q: float, lo: float, hi: float) -> float | None:
    """q + 2 pi k inside [lo, hi] if any k, else None."""
    v = lo + np.mod(q - lo, 2 * np.pi)
    return float(v) if v <= hi else None


def _align_pair(robot: RobotModel, q: NDArray, j: int, x: NDArray, y: NDArray,
                lo_q: NDArray | None = None, hi_q: NDArray | None = None) -> None:
    """Set q[j], q[j+1] so joint j+1's axis is normal to (x, y) and joint j+1 turns x onto y.

    x is along joint j's axis; q[j] and its flip q[j] + pi (which reverses joint j+1's axis and
    the sign of q[j+1]) are wrapped into [lo_q[j], hi_q[j]] (default the joint limits) and the
    one farther from both ends is taken. Modifies q in place.
    """
    X = robot.joint_axes(q)
    k = X[j]
    nrm = np.cross(x, y)
    if np.linalg.norm(nrm) < 1e-12:        # x parallel to y: q[j+1] = 0, q[j] free
        q[j + 1] = 0.0
        return
    target = nrm / np.linalg.norm(nrm)
    qj = q[j] + _signed_angle(X[j + 1], target, k)
    lo = robot.lower[j] if lo_q is None else lo_q[j]
    hi = robot.upper[j] if hi_q is None else hi_q[j]
    vals = [v for v in (_wrap_into(qj, lo, hi), _wrap_into(qj + np.pi, lo, hi)) if v is not None]
    q[j] = max(vals, key=lambda v: min(v - lo, hi - v)) if vals else qj
    X = robot.joint_axes(q)
    q[j + 1] = _signed_angle(x, y, X[j + 1])
