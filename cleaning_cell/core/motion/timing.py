"""Time parameterisation of piecewise-linear joint paths within velocity and acceleration limits.

Each straight joint segment gets a trapezoidal (or triangular) speed profile from rest to rest,
so the arm stops at every corner and follows the validated path exactly; the result is sampled
densely because the sim interpolates LINEARLY between trajectory points. ROS-free.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray


def _profile(vmax: float, amax: float) -> tuple[float, float]:
    """(duration, acceleration time) of a rest-to-rest move of unit length, speed <= vmax and
    acceleration <= amax (path parameter s in [0, 1], 1/s and 1/s^2)."""
    if vmax * vmax / amax >= 1.0:   # never reaches vmax: triangle
        ta = math.sqrt(1.0 / amax)
        return 2.0 * ta, ta
    ta = vmax / amax
    return 1.0 / vmax + ta, ta


def _s_of_t(t: NDArray[np.float64], T: float, ta: float, amax: float) -> NDArray[np.float64]:
    """Path parameter s (same shape as t) of the profile of :func:`_profile`."""
    v = amax * ta
    s = np.where(t < ta, 0.5 * amax * t ** 2,
                 np.where(t <= T - ta, 0.5 * amax * ta ** 2 + v * (t - ta),
                          1.0 - 0.5 * amax * (T - t) ** 2))
    return np.clip(s, 0.0, 1.0)


def time_parameterise(waypoints: ArrayLike, velocity: ArrayLike, acceleration: ArrayLike,
                      dt: float = 0.04) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Rest-to-rest timing of the straight segments between waypoints.

    Args:
        waypoints: (M, n) joint path, rad (M >= 1).
        velocity: (n,) joint speed limits, rad/s (> 0), already scaled.
        acceleration: (n,) joint acceleration limits, rad/s^2 (> 0), already scaled.
        dt: s, the largest time between consecutive samples.

    Returns:
        times (K,) s from 0 and q (K, n) rad. Between consecutive samples no joint moves faster
        than ``velocity`` and the finite-difference accelerations
        ((v[k+1] - v[k]) / ((h[k] + h[k+1]) / 2), v = dq / h) stay within ``acceleration``.
        Every waypoint is a sample (the robot stops there).
    """
    W = np.asarray(waypoints, float)
    if W.ndim != 2 or len(W) < 1:
        raise ValueError(f'waypoints: expected (M, n), got {W.shape}')
    vel = np.asarray(velocity, float).reshape(-1)
    acc = np.asarray(acceleration, float).reshape(-1)
    if vel.shape != (W.shape[1],) or acc.shape != (W.shape[1],):
        raise ValueError(f'limits must have shape ({W.shape[1]},)')
    if (vel <= 0).any() or (acc <= 0).any() or dt <= 0:
        raise ValueError('velocity, acceleration and dt must be > 0')
    vel, acc = vel * (1.0 - 1e-6), acc * (1.0 - 1e-6)  # strictly inside after rounding
    times, qs = [0.0], [W[0]]
    for a, b in zip(W[:-1], W[1:], strict=True):
        d = b - a
        m = np.abs(d)
        if m.max() <= 1e-12:
            continue
        nz = m > 1e-12
        vmax = float(np.min(vel[nz] / m[nz]))
        amax = float(np.min(acc[nz] / m[nz]))
        T, ta = _profile(vmax, amax)
        n = max(2, math.ceil(T / dt))
        t = np.linspace(0.0, T, n + 1)[1:]
        s = _s_of_t(t, T, ta, amax)
        s[-1] = 1.0
        times.extend(times[-1] + t)
        qs.extend(a + s[:, None] * d)
    return np.array(times), np.array(qs)


def check_limits(times: ArrayLike, q: ArrayLike, velocity: ArrayLike, acceleration: ArrayLike
                 ) -> tuple[float, float]:
    """Largest ratios (velocity, acceleration) of a sampled trajectory (times (K,) s, q (K, n)
    rad) to its limits (n,), with the finite differences of :func:`time_parameterise` (<= 1:
    within the limits)."""
    t = np.asarray(times, float)
    Q = np.asarray(q, float)
    if len(t) < 2:
        return 0.0, 0.0
    h = np.diff(t)
    v = np.diff(Q, axis=0) / h[:, None]
    vr = float(np.max(np.abs(v) / np.asarray(velocity, float)))
    if len(t) < 3:
        return vr, 0.0
    a = np.diff(v, axis=0) / (0.5 * (h[:-1] + h[1:]))[:, None]
    ar = float(np.max(np.abs(a) / np.asarray(acceleration, float)))
    return vr, ar
