"""Process parameters of a contact path (§VIII) and the force-oscillation overlay pattern (Fig. 3b)
for visualisation.

The names are the driver's ``process.*`` parameters (ARCHITECTURE §3). Under Cartesian impedance a
force oscillation F sin(2 pi f t) against a stiffness S moves the tool by about F / S
(quasi-static: below the arm-tool resonance), so the overlaid pattern is the path plus, along the
first axis of the oscillation plane (tool x for 'xy'), F_x / S_x sin(2 pi f_x t) and, for
Lissajous, along the second axis F_y / S_y sin(2 pi f_y t + pi / 2). An axis along tool z
modulates the force instead and is not drawn.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

PATTERNS = ('none', 'sine', 'lissajous')
PLANES = ('xy', 'xz', 'yz')
LISSAJOUS_PHASE = 0.5 * math.pi

#: name -> (lo, hi, unit, description) of every numeric process parameter of the driver contract,
#: with the controller's limits (KUKA Sunrise Cartesian impedance: translational stiffness
#: 0-5000 N/m, rotational 0-300 Nm/rad, damping ratio 0.1-1, oscillation up to 15 Hz).
PROCESS_LIMITS: dict[str, tuple[float, float, str, str]] = {
    'speed': (0.001, 0.5, 'm/s', 'tool speed along a contact path the driver times itself'),
    'normal_force': (0.0, 100.0, 'N', 'force pressing the tool into the surface (tool z)'),
    'stiffness_x': (0.0, 5000.0, 'N/m', 'Cartesian stiffness along tool x'),
    'stiffness_y': (0.0, 5000.0, 'N/m', 'Cartesian stiffness along tool y'),
    'stiffness_z': (0.0, 5000.0, 'N/m', 'Cartesian stiffness along tool z (normal)'),
    'stiffness_rot': (0.0, 300.0, 'Nm/rad', 'rotational stiffness'),
    'damping': (0.1, 1.0, '1', 'Lehr damping ratio of the impedance'),
    'frequency_x': (0.0, 15.0, 'Hz', 'oscillation frequency along the first plane axis'),
    'frequency_y': (0.0, 15.0, 'Hz', 'oscillation frequency along the second plane axis'),
    'amplitude_x': (0.0, 50.0, 'N', 'oscillation force amplitude along the first plane axis'),
    'amplitude_y': (0.0, 50.0, 'N', 'oscillation force amplitude along the second plane axis'),
}
#: (lo, hi) of every numeric field.
LIMITS: dict[str, tuple[float, float]] = {k: (v[0], v[1]) for k, v in PROCESS_LIMITS.items()}
CHOICES: dict[str, tuple[str, ...]] = {'oscillation': PATTERNS, 'plane': PLANES}


@dataclass(frozen=True)
class ProcessParameters:
    """What travels with every contact path to the driver (§VIII), SI units. Every field is
    required: the values come from config/process.yaml
    (``settings.paths.process_from_config``) or a learned process file, the one source of the
    defaults."""

    speed: float
    normal_force: float
    stiffness_x: float
    stiffness_y: float
    stiffness_z: float
    stiffness_rot: float
    damping: float
    oscillation: str
    plane: str
    frequency_x: float
    frequency_y: float
    amplitude_x: float
    amplitude_y: float

    def __post_init__(self) -> None:
        validate_process(asdict(self), 'ProcessParameters')

    def as_dict(self) -> dict[str, float | str]:
        return asdict(self)

    def with_values(self, **values: object) -> ProcessParameters:
        """A copy with some fields replaced (validated)."""
        return replace(self, **values)

    @property
    def axes(self) -> tuple[int, int]:
        """Tool-frame axis indices (0 x, 1 y, 2 z) of the plane's first and second axis."""
        return {'xy': (0, 1), 'xz': (0, 2), 'yz': (1, 2)}[self.plane]

    def displacement_amplitudes(self) -> NDArray[np.float64]:
        """(3,) quasi-static oscillation amplitude F / S along tool x, y, z, m (z left 0)."""
        out = np.zeros(3)
        if self.oscillation == 'none':
            return out
        stiff = (self.stiffness_x, self.stiffness_y, self.stiffness_z)
        specs = [(self.axes[0], self.amplitude_x)]
        if self.oscillation == 'lissajous':
            specs.append((self.axes[1], self.amplitude_y))
        for axis, amp in specs:
            if axis < 2 and stiff[axis] > 0:
                out[axis] = amp / stiff[axis]
        return out


def process_value_error(name: str, value: object) -> str | None:
    """None if ``value`` is valid for process parameter ``name``, else the reason (naming the
    parameter, the value and the limits with their unit). The one check of a process value:
    the planner's config, the driver's ROS parameters and the sim all use it."""
    if name in CHOICES:
        choices = CHOICES[name]
        return None if value in choices else f'{name} {value!r} not one of {list(choices)}'
    if name not in PROCESS_LIMITS:
        return f'unknown process parameter {name!r}'
    lo, hi, unit, _ = PROCESS_LIMITS[name]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f'{name} must be a number, got {value!r}'
    if not math.isfinite(value) or not lo <= value <= hi:
        return f'{name} = {value!r} {unit} outside [{lo}, {hi}] {unit}'
    return None


def validate_process(values: dict, source: str) -> None:
    """Check every process field; raise ValueError naming ``source``, the field and the value."""
    unknown = sorted(set(values) - set(LIMITS) - set(CHOICES))
    if unknown:
        raise ValueError(f'{source}: unknown process parameter(s) {unknown}; known: '
                         f'{sorted([*LIMITS, *CHOICES])}')
    for name, value in values.items():
        reason = process_value_error(name, value)
        if reason:
            raise ValueError(f'{source}: process parameter {reason}')


def driver_parameters(params: ProcessParameters, prefix: str = 'process.') -> dict[str, object]:
    """The driver's ``process.*`` ROS parameters (name -> value) for these process parameters."""
    return {prefix + k: (float(v) if k in LIMITS else v) for k, v in asdict(params).items()}


@dataclass
class OverlayPattern:
    """The oscillation drawn over a path: times (M,) s, points (M, 3) m, offsets (M, 2) m along
    the first and second axis of the oscillation plane."""

    times: NDArray[np.float64]
    points: NDArray[np.float64]
    offsets: NDArray[np.float64]


def overlay_pattern(times: ArrayLike, frames: ArrayLike, params: ProcessParameters,
                    samples_per_period: int = 24) -> OverlayPattern:
    """The path with the force oscillation overlaid (Fig. 3b), for visualisation.

    Args:
        times: (N,) s, non-decreasing, of the waypoints.
        frames: (N, 4, 4) tool poses (origin = the path point; axes = the oscillation axes).
        params: the process parameters (oscillation, plane, f, F, S).
        samples_per_period: samples per period of the fastest oscillation.

    Returns:
        OverlayPattern sampled uniformly in time (never coarser than the waypoints); offsets are
        the displacements along the plane's first and second axis, m.
    """
    t = np.asarray(times, float).reshape(-1)
    T = np.asarray(frames, float).reshape(-1, 4, 4)
    if len(t) != len(T) or len(t) == 0:
        raise ValueError(f'times {t.shape} and frames {T.shape} must hold the same N >= 1 poses')
    if np.any(np.diff(t) < 0) or not np.all(np.isfinite(t)):
        raise ValueError('times must be finite and non-decreasing')
    lissajous = params.oscillation == 'lissajous'
    f = max(params.frequency_x, params.frequency_y if lissajous else 0.0)
    duration = t[-1] - t[0]
    if params.oscillation == 'none' or f <= 0 or duration <= 0:
        ts = t.copy()
    else:
        n = max(len(t), int(math.ceil(duration * f * samples_per_period)) + 1)
        ts = np.linspace(t[0], t[-1], n)
    k = np.clip(np.searchsorted(t, ts, side='right') - 1, 0, max(len(t) - 2, 0))
    kn = np.minimum(k + 1, len(t) - 1)
    span = t[kn] - t[k]
    a = np.where(span > 0, (ts - t[k]) / np.where(span > 0, span, 1.0), 0.0)[:, None]
    base = T[k, :3, 3] * (1 - a) + T[kn, :3, 3] * a
    amp = params.displacement_amplitudes()
    i0, i1 = params.axes
    tau = ts - t[0]
    o0 = amp[i0] * np.sin(2 * math.pi * params.frequency_x * tau)
    o1 = (amp[i1] * np.sin(2 * math.pi * params.frequency_y * tau + LISSAJOUS_PHASE)
          if lissajous else np.zeros_like(ts))
    pts = base.copy()
    for axis, off in ((i0, o0), (i1, o1)):
        if axis < 2:
            d = T[k, :3, axis] * (1 - a) + T[kn, :3, axis] * a
            d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
            pts += off[:, None] * d
    return OverlayPattern(ts, pts, np.stack([o0, o1], axis=1))
