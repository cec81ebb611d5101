"""Fast analytic reachability of the Puma 560: closed-form wrist-centre IK (Paul & Zhang: four
arm solutions), the q5 tool-axis limit (wrist flip), q6 free; vectorised over points.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from cleaning_cell.core.kinematics.reachability import ConeSearchReachability
from cleaning_cell.core.kinematics.robots import RobotModel


@dataclass(frozen=True)
class PumaGeometry:
    """DH constants of a Puma-560-like arm read from its pinocchio model (metres, rad).

    O: (3,) DH frame-0 origin (the shoulder) in the base frame; a2, a3, d3, d4: the DH lengths;
    L: wrist centre to TCP along the tool axis (d6 + TCP offset); lo, hi: (6,) joint limits
    pulled in by the joint margin.
    """

    O: NDArray[np.float64]
    a2: float
    a3: float
    d3: float
    d4: float
    L: float
    lo: NDArray[np.float64]
    hi: NDArray[np.float64]

    @property
    def l3(self) -> float:
        """Elbow to wrist-centre distance, m."""
        return float(np.hypot(self.a3, self.d4))

    @property
    def gamma(self) -> float:
        """Angle of the elbow-wrist vector in the link-3 x-y plane, rad."""
        return float(np.arctan2(self.d4, self.a3))


def _dh_of(placement) -> tuple[float, float, float]:
    """(a, d, alpha) of a joint placement written as Tz(d) Tx(a) Rx(alpha); None if not one."""
    t = np.array(placement.translation)
    R = np.array(placement.rotation)
    alpha = float(np.arctan2(R[2, 1], R[1, 1]))
    c, s = np.cos(alpha), np.sin(alpha)
    Rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if abs(t[1]) > 1e-9 or not np.allclose(R, Rx, atol=1e-9):
        raise ValueError('joint placement is not a DH link Tz(d) Tx(a) Rx(alpha)')
    return float(t[0]), float(t[2]), alpha


def puma_geometry(robot: RobotModel, joint_margin: float = 0.0) -> PumaGeometry:
    """Read the DH table back from the model and check the Puma structure the IK needs; the
    limits ``lo``, ``hi`` are the joint limits pulled in by ``joint_margin`` (rad).

    Raises:
        ValueError: not a 6-joint revolute-z DH chain with a1 = d1 = d2 = a4 = d5 = a5 = 0,
            alpha = (pi/2, 0, -pi/2, pi/2, -pi/2), flange along z6; names the failure.
    """
    m = robot.model
    if robot.nq != 6 or any(m.joints[i].shortname() != 'JointModelRZ' for i in range(1, 7)):
        raise ValueError(f'{robot.name}: not a Puma-like arm (needs 6 revolute z joints)')
    base = m.jointPlacements[1]
    if not np.allclose(np.array(base.rotation), np.eye(3), atol=1e-9):
        raise ValueError(f'{robot.name}: joint 1 frame must be aligned with the base frame')
    try:
        dh = [_dh_of(m.jointPlacements[i]) for i in range(2, 7)]      # links 1..5
        fl = m.frames[robot.flange_id]
        a6, d6, al6 = _dh_of(fl.placement) if fl.parentJoint == 6 else (np.nan,) * 3
    except ValueError as exc:
        raise ValueError(f'{robot.name}: {exc}') from None
    (a1, d1, al1), (a2, d2, al2), (a3, d3, al3), (a4, d4, al4), (a5, d5, al5) = dh
    h = np.pi / 2
    want = {'a1': (a1, 0), 'd1': (d1, 0), 'd2': (d2, 0), 'a4': (a4, 0), 'a5': (a5, 0),
            'd5': (d5, 0), 'a6': (a6, 0), 'alpha6': (al6, 0), 'alpha1': (al1, h),
            'alpha2': (al2, 0), 'alpha3': (al3, -h), 'alpha4': (al4, h), 'alpha5': (al5, -h)}
    bad = [k for k, (v, w) in want.items() if not np.isclose(v, w, atol=1e-9)]
    if bad:
        raise ValueError(f'{robot.name}: not a Puma-like DH chain: {bad} differ')
    m_ = float(joint_margin)
    lo, hi = robot.lower + m_, robot.upper - m_
    if not np.isclose(lo[4], -hi[4]) or hi[3] - lo[3] < np.pi or hi[5] - lo[5] < 2 * np.pi \
            or hi[4] <= 0.0 or np.any(hi[:3] - lo[:3] <= 0.0):
        raise ValueError(f'{robot.name}: wrist limits less the margin {m_:g} rad must allow '
                         f'the flip (q4 range >= pi, symmetric q5, q6 range >= 2 pi)')
    return PumaGeometry(np.array(base.translation, float), a2, a3, d3, d4,
                        float(d6 + robot.tcp_offset), lo, hi)


def _in_limits(q: NDArray, lo: float, hi: float) -> NDArray:
    """q + 2 pi k inside [lo, hi] for some integer k (elementwise)."""
    return lo + np.mod(q - lo, 2 * np.pi) <= hi


def _cos_range(lo: float, hi: float) -> tuple[float, float]:
    """(min, max) of cos over the angle interval [lo, hi] (rad, hi - lo < 2 pi)."""
    ends = [np.cos(lo), np.cos(hi)]
    k0 = np.ceil(lo / np.pi)
    inner = [np.cos(k * np.pi) for k in np.arange(k0, np.floor(hi / np.pi) + 1)]
    vals = ends + inner
    return float(min(vals)), float(max(vals))


def _arc_test(lo: float, hi: float) -> tuple[float, float, float]:
    """(cos c, sin c, cos h) such that q is in [lo, hi] modulo 2 pi iff
    cos q cos c + sin q sin c >= cos h (c the middle, h the half-width of the range)."""
    c, h = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return float(np.cos(c)), float(np.sin(c)), float(np.cos(min(h, np.pi)))


class PumaReachability(ConeSearchReachability):
    """Analytic reachability of the Puma 560 TCP with the tool axis in a cone.

    For a tool direction d: wrist centre W = p - L d; shoulder left/right (sign of X) and elbow
    up/down (sign of acos K) give four (q1, q2, q3), each checked against the limits modulo
    2 pi; the wrist then reaches d iff the angle between the forearm axis z3 and d is <= q5max
    (q4 or q4 + pi fits its 280-degree range; q6 is the free roll).

    Joint margin m (rad): every range is pulled in by m (q1-q3 arcs, q3's wrist-distance range,
    |q5| <= q5max - m); q4 (280 - 2 m deg) and q6 (532 - 2 m deg) still allow the flip and the
    free roll for m < 50 deg. The witness takes, of the feasible arm solutions and of the two
    wrist solutions, the one farthest from the limits.
    """

    def __init__(self, robot: RobotModel, tilt_tolerance_deg: float = 10.0, **kw):
        super().__init__(robot, tilt_tolerance_deg, **kw)
        g = self.geometry = puma_geometry(robot, self.joint_margin)
        self._S = g.O
        l3 = g.l3
        self._cos5 = np.cos(g.hi[4])
        self._arcs = [_arc_test(g.lo[j], g.hi[j]) for j in range(3)]
        self._kc = 1.0 / (2 * g.a2 * l3)
        self._k0 = g.a2 ** 2 + l3 ** 2
        # shoulder-wrist distance in the arm plane, D^2 = a2^2 + l3^2 + 2 a2 l3 cos(q3 + gamma):
        # its range over the q3 limits bounds |W - O|^2 = D^2 + d3^2
        cmin, cmax = _cos_range(g.lo[2] + g.gamma, g.hi[2] + g.gamma)
        d_max2 = self._k0 + 2 * g.a2 * l3 * cmax + g.d3 ** 2
        d_min2 = self._k0 + 2 * g.a2 * l3 * cmin + g.d3 ** 2
        self.wrist_range = (float(np.sqrt(d_min2)), float(np.sqrt(d_max2)))
        slack = 2.0 * g.L * np.sin(0.5 * self.tol)     # |W(d) - W(a)| over the cone
        self._out_hi2 = (np.sqrt(d_max2) + slack) ** 2
        self._out_lo2 = max(np.sqrt(d_min2) - slack, 0.0) ** 2
        self._out_cyl2 = max(g.d3 - slack, 0.0) ** 2   # W within d3 of the joint-1 axis

    def _out(self, p: NDArray, a: NDArray) -> NDArray:
        w = p - self._S - self.geometry.L * a
        rho2 = w[:, 0] * w[:, 0] + w[:, 1] * w[:, 1]
        r2 = rho2 + w[:, 2] * w[:, 2]
        return (r2 > self._out_hi2) | (r2 < self._out_lo2) | (rho2 < self._out_cyl2)

    def arm_solutions(self, p: NDArray, d: NDArray,
                      with_cs: bool = True) -> tuple[NDArray, NDArray | None]:
        """For points p (M, 3) and tool directions d (M, 3) the four arm solutions (shoulder
        sign of X x elbow sign of sin(q3 + gamma)) as ``(ok (M, 4), cs (M, 4, 3, 2))``: ok
        includes the joint limits of q1-q3 and the q5 limit; cs holds (cos, sin) of q1, q2, q3
        (None unless ``with_cs``).

        Algebraic (no trigonometric calls): cos/sin of each joint come from the wrist-centre
        geometry and a range [lo, hi] modulo 2 pi is the test cos(q - mid) >= cos(half-width).
        """
        g = self.geometry
        m = len(p)
        ok = np.zeros((m, 4), bool)
        cs = np.full((m, 4, 3, 2), np.nan) if with_cs else None
        w = p - self._S - g.L * d
        wx, wy, wz = w[:, 0], w[:, 1], w[:, 2]
        rho2 = wx * wx + wy * wy
        X2 = rho2 - g.d3 * g.d3
        K = (X2 + wz * wz - self._k0) * self._kc
        sel = np.flatnonzero((X2 >= 0.0) & (np.abs(K) <= 1.0) & (rho2 > 0.0))
        if sel.size == 0:
            return ok, cs
        wx, wy, wz, rho2, X2, K = wx[sel], wy[sel], wz[sel], rho2[sel], X2[sel], K[sel]
        dd = d[sel]
        X = np.sqrt(X2)[:, None] * np.array([1.0, 1.0, -1.0, -1.0])        # (M, 4)
        sphi = np.sqrt(1.0 - K * K)[:, None] * np.array([1.0, -1.0, 1.0, -1.0])
        K = K[:, None]
        wx, wy, wz, rho2 = wx[:, None], wy[:, None], wz[:, None], rho2[:, None]
        c1 = (wx * X - wy * g.d3) / rho2                   # q1 = atan2(wy, wx) - atan2(-d3, X)
        s1 = (wy * X + wx * g.d3) / rho2
        cg, sg = g.a3 / g.l3, g.d4 / g.l3                  # q3 = phi - gamma
        c3 = K * cg + sphi * sg
        s3 = sphi * cg - K * sg
        u = g.a2 + g.l3 * K                                # q2 = atan2(wz, X) - atan2(l3 s, u)
        v = g.l3 * sphi
        D2 = X * X + wz * wz
        c2 = (X * u + wz * v) / D2
        s2 = (wz * u - X * v) / D2
        s23 = s2 * c3 + c2 * s3
        c23 = c2 * c3 - s2 * s3
        dz3 = -(c1 * dd[:, :1] + s1 * dd[:, 1:2]) * s23 + c23 * dd[:, 2:3]   # z3 . d
        good = dz3 >= self._cos5
        for (cc, ss), (mc, ms, mh) in zip(((c1, s1), (c2, s2), (c3, s3)), self._arcs, strict=True):
            good &= cc * mc + ss * ms >= mh
        ok[sel] = good
        if cs is not None:
            cs[sel] = np.stack([np.stack([c1, s1], -1), np.stack([c2, s2], -1),
                                np.stack([c3, s3], -1)], axis=2)
        return ok, cs

    def _feasible(self, p: NDArray, d: NDArray) -> NDArray:
        ok, _ = self.arm_solutions(p, d, with_cs=False)
        return ok.any(axis=1)

    def _solve_direction(self, p: NDArray, d: NDArray) -> NDArray | None:
        ok, cs = self.arm_solutions(p[None], d[None])
        if not ok[0].any():
            return None
        best, best_m = None, -np.inf
        for k in np.flatnonzero(ok[0]):      # the solution farthest from the limits
            q = self._solution(cs[0, k], d)
            m = float(np.min(np.minimum(q - self.geometry.lo, self.geometry.hi - q)))
            if m > best_m + 1e-12:
                best, best_m = q, m
        return best

    def _solution(self, cs: NDArray, d: NDArray) -> NDArray:
        """(6,) q of one arm solution ((cos, sin) of q1-q3 (3, 2)) with the wrist reaching d."""
        g = self.geometry
        q = np.zeros(6)
        for j, (c, s) in enumerate(cs):
            q[j] = g.lo[j] + np.mod(np.arctan2(s, c) - g.lo[j], 2 * np.pi)
        # DH frame 3 = joint 4's frame at q4 = 0
        pin.forwardKinematics(self.robot.model, self.robot.data, q)
        v = self.robot.data.oMi[4].rotation.T @ d          # d in frame 3 = (-c4 s5, -s4 s5, c5)
        q5 = float(np.arctan2(np.hypot(v[0], v[1]), v[2]))
        q4 = float(np.arctan2(-v[1], -v[0])) if q5 > 1e-12 else 0.0
        wrists = [(g.lo[3] + np.mod(a4 - g.lo[3], 2 * np.pi), a5)
                  for a4, a5 in ((q4, q5), (q4 + np.pi, -q5))
                  if _in_limits(np.array(a4), g.lo[3], g.hi[3])]
        if not wrists:        # cannot happen with q4's range >= pi; keep the old fallback
            wrists = [(g.lo[3] + np.mod(q4 + np.pi - g.lo[3], 2 * np.pi), -q5)]
        q[3], q[4] = max(wrists, key=lambda w: min(w[0] - g.lo[3], g.hi[3] - w[0],
                                                   g.hi[4] - abs(w[1])))
        return q
