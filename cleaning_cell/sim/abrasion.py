"""Abrasion: Preston's law per triangle (removal rate ~ pressure x relative speed), with the normal
force from a Cartesian impedance model and the oscillation's speed from a driven mass-spring.

What makes the operation parameters worth learning (§VIII; constants in sim.yaml ``abrasion``,
read by nothing outside sim/; every one defaults to "no effect"):

- the controller passes a force overlay through a first-order bandwidth ``force_bandwidth``
  (Hz): the oscillation's displacement falls at high frequency, on top of the arm-tool
  resonance at sqrt(S / m) / 2 pi (frequency and stiffness interact);
- relative speed has an efficiency optimum (``critical_speed``): too large an oscillation
  (amplitude x frequency) wastes it;
- chatter: a soft lateral stiffness lets the tool stick-slip; removal x 1 / (1 + (mu F_z /
  (S delta_c))^2) with ``friction`` mu and ``chatter_deflection`` delta_c (m);
- loading: at a slow sweep the grit clogs with removed paint; removal x 1 / (1 + (v_l / v)^2)
  with ``loading_speed`` v_l (m/s);
- damage: too much force at a slow sweep burns the paint into the surface instead of cutting
  it; removal x 1 / (1 + (F_z / (v D_c))^n) with ``damage_impulse`` D_c (N s/m) and
  ``damage_sharpness`` n; the triangles touched with F_z / (v D_c) > 1 are marked damaged
  (ground truth, :attr:`StainState.damaged`);
- run-to-run noise: every contact path draws its own factor 1 + sigma N(0, 1) (clipped to
  +-2 sigma) on the Preston coefficient, ``noise`` sigma, from ``noise_seed``.

The process-level factors are fixed when a contact path starts (:meth:`AbrasionModel.
start_contact`, called from :meth:`AbrasionModel.oscillation_offsets`, which the controller
evaluates once at the start of every contact path: the driver applies process parameters at the
start of a path, never in the middle).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.paths.oscillation import ProcessParameters

# The process parameters of the driver contract are defined and checked once, in core
# (core/paths/oscillation.py: the trajectory side sends them, the driver checks and applies
# them).
ProcessParams = ProcessParameters


@dataclass(frozen=True)
class AbrasionConstants:
    """Preston coefficient k (m^2/N), critical speed v_c (m/s), saturation pressure (Pa),
    controller limits (max deviation m, max force N), apparent mass (kg), tool face radius (m)."""

    preston_k: float
    critical_speed: float
    saturation_pressure: float
    max_deviation: float
    max_force: float
    effective_mass: float
    tool_radius: float
    max_normal_angle_deg: float = 60.0
    force_bandwidth: float = math.inf      # Hz, force-overlay bandwidth of the controller
    friction: float = 0.0                  # tool-paint friction coefficient mu
    chatter_deflection: float = math.inf   # m, lateral deflection at which chatter halves removal
    loading_speed: float = 0.0             # m/s, v_l of the grit-loading factor
    damage_impulse: float = math.inf       # N s/m, D_c: F_z / v above it burns the paint
    damage_sharpness: float = 4.0          # n of the damage factor
    noise: float = 0.0                     # sigma of the per-contact Preston factor
    noise_seed: int = 0

    @property
    def contact_area(self) -> float:
        """Tool face area a_m = pi r^2 (m^2)."""
        return math.pi * self.tool_radius ** 2


class AbrasionModel:
    """The physics the planner must learn: force from the impedance, oscillation displacement
    from a driven damped mass-spring, removal from Preston's law with a speed efficiency."""

    def __init__(self, constants: AbrasionConstants):
        self.c = constants
        self._rng = np.random.default_rng(constants.noise_seed)
        #: removal factor of the contact path running now (process efficiency x this path's
        #: noise draw); 1 until a contact starts
        self.contact_factor = 1.0
        #: F_z / (v D_c) of the contact path running now (> 1: it damages the part)
        self.contact_damage_index = 0.0
        self.contacts = 0   # contact paths started

    # ------------------------------------------------------------------ process-level factors
    def lateral_stiffness(self, process: ProcessParams) -> float:
        """N/m: the stiffness the tool chatters against, the softest in-plane axis the
        oscillation drives (both x and y when there is no oscillation)."""
        stiff = {0: process.stiffness_x, 1: process.stiffness_y}
        if process.oscillation == 'none':
            return min(stiff.values())
        axes = [a for a in process.axes if a in stiff]
        if process.oscillation == 'sine':
            axes = axes[:1]
        return min(stiff[a] for a in axes) if axes else min(stiff.values())

    def damage_index(self, process: ProcessParams) -> float:
        """F_z / (v D_c) (dimensionless): above 1 the path burns the paint into the part."""
        if not math.isfinite(self.c.damage_impulse):
            return 0.0
        return process.normal_force / (max(process.speed, 1e-9) * self.c.damage_impulse)

    def process_efficiency(self, process: ProcessParams) -> float:
        """Removal factor (0..1] of the process as a whole: chatter x loading x damage."""
        eff = 1.0
        if self.c.friction > 0.0 and math.isfinite(self.c.chatter_deflection):
            s = max(self.lateral_stiffness(process), 1e-9)
            eff /= 1.0 + (self.c.friction * process.normal_force
                          / (s * self.c.chatter_deflection)) ** 2
        if self.c.loading_speed > 0.0:
            eff /= 1.0 + (self.c.loading_speed / max(process.speed, 1e-9)) ** 2
        eff /= 1.0 + self.damage_index(process) ** self.c.damage_sharpness
        return eff

    def start_contact(self, process: ProcessParams) -> float:
        """A contact path starts with ``process``: draw its noise factor, fix its removal
        factor (:attr:`contact_factor`) and damage index. Returns the factor."""
        noise = 1.0
        if self.c.noise > 0.0:
            noise = 1.0 + self.c.noise * float(np.clip(self._rng.standard_normal(), -2.0, 2.0))
        self.contacts += 1
        self.contact_damage_index = self.damage_index(process)
        self.contact_factor = self.process_efficiency(process) * noise
        return self.contact_factor

    def commanded_penetration(self, process: ProcessParams) -> float:
        """Setpoint depth below the surface (m): F / S_z, capped at the controller's maximum
        deviation."""
        if process.stiffness_z <= 0.0:
            return 0.0
        return min(process.normal_force / process.stiffness_z, self.c.max_deviation)

    def normal_force(self, process: ProcessParams, gap: float | NDArray[np.float64]
                     ) -> float | NDArray[np.float64]:
        """Normal force (N) for a tool whose commanded pose is ``gap`` metres short of the
        surface (negative: commanded into it): S_z * (penetration - gap), limited."""
        if np.ndim(gap) == 0:
            depth = self.commanded_penetration(process) - float(gap)
            return min(max(process.stiffness_z * depth, 0.0), self.c.max_force)
        depth = self.commanded_penetration(process) - np.asarray(gap, float)
        return np.clip(process.stiffness_z * depth, 0.0, self.c.max_force)

    def oscillation_amplitude(self, force_amplitude: float, frequency: float, stiffness: float,
                              damping: float) -> float:
        """Displacement amplitude (m) of the tool driven by a sinusoidal force: mass-spring
        response |F / (S - m w^2 + i c w)|, c = 2 zeta sqrt(S m), the force first passed through
        the controller's bandwidth (|1 / (1 + i f / f_bw)|), capped at max deviation."""
        if force_amplitude <= 0.0 or frequency <= 0.0:
            return 0.0
        m = self.c.effective_mass
        w = 2.0 * math.pi * frequency
        c = 2.0 * damping * math.sqrt(max(stiffness, 0.0) * m)
        denom = math.hypot(stiffness - m * w * w, c * w)
        if math.isfinite(self.c.force_bandwidth):
            force_amplitude /= math.hypot(1.0, frequency / self.c.force_bandwidth)
        return min(force_amplitude / denom if denom > 0 else math.inf, self.c.max_deviation)

    def oscillation_offsets(self, process: ProcessParams, t: ArrayLike
                            ) -> NDArray[np.float64]:
        """(N, 3) tool-frame displacement (m) of the oscillation at times t (N,) s.

        sine: first plane axis only; lissajous: both axes, the second a quarter period ahead;
        a displacement along tool z is left out (it modulates force, not speed). The controller
        evaluates this once when a contact path starts: it also starts the model's contact
        (:meth:`start_contact`)."""
        self.start_contact(process)
        t = np.atleast_1d(np.asarray(t, float))
        out = np.zeros((t.size, 3))
        if process.oscillation == 'none':
            return out
        axes = {'xy': (0, 1), 'xz': (0, 2), 'yz': (1, 2)}[process.plane]
        stiff = (process.stiffness_x, process.stiffness_y, process.stiffness_z)
        specs = [(axes[0], process.amplitude_x, process.frequency_x, 0.0)]
        if process.oscillation == 'lissajous':
            specs.append((axes[1], process.amplitude_y, process.frequency_y, math.pi / 2))
        for axis, amp, freq, phase in specs:
            if axis == 2:
                continue
            a = self.oscillation_amplitude(amp, freq, stiff[axis], process.damping)
            out[:, axis] = a * np.sin(2.0 * math.pi * freq * t + phase)
        return out

    def force_modulation(self, process: ProcessParams, t: float) -> float:
        """Extra normal force (N) at time t from an oscillation axis along tool z."""
        if process.oscillation == 'none' or process.plane == 'xy':
            return 0.0
        if process.oscillation == 'sine':
            return 0.0  # a sine runs along the plane's first axis, never z
        return process.amplitude_y * math.sin(2.0 * math.pi * process.frequency_y * t
                                              + math.pi / 2)

    def removal_rate(self, force: float, speed: float) -> float:
        """Thinning rate dh/dt (m/s, >= 0) under the tool face for normal force (N) and
        relative speed (m/s): k * p_eff * v * eta(v)."""
        if force <= 0.0 or speed <= 0.0:
            return 0.0
        p = force / self.c.contact_area
        p_eff = p / (1.0 + p / self.c.saturation_pressure)
        eta = 1.0 / (1.0 + (speed / self.c.critical_speed) ** 2)
        return self.c.preston_k * p_eff * speed * eta

    def mean_removal_rate(self, process: ProcessParams, n: int = 256) -> float:
        """Model evaluation (bench, calibration; no motion): the thinning rate (m/s) under the
        tool, averaged over one oscillation period, for a straight sweep at ``process.speed``
        along the oscillation's first axis on a flat face at the commanded force (gap 0), times
        the process efficiency (no noise)."""
        force = float(self.normal_force(process, 0.0))
        v = process.speed
        if process.oscillation == 'none' or process.frequency_x <= 0.0:
            return self.removal_rate(force, v) * self.process_efficiency(process)
        period = 1.0 / process.frequency_x
        if process.oscillation == 'lissajous' and process.frequency_y > 0.0:
            period = max(period, 1.0 / process.frequency_y) * 4.0
        t = (np.arange(n) + 0.5) / n * period
        d = self.oscillation_offsets_pure(process, t)
        w = np.gradient(d, t, axis=0)
        w[:, 0] += v
        u = np.linalg.norm(w[:, :2], axis=1)
        return float(self.removal_rates(force, u).mean()) * self.process_efficiency(process)

    def removal_rates(self, force: float, speed: ArrayLike) -> NDArray[np.float64]:
        """:meth:`removal_rate` for an array of speeds (N,) m/s."""
        u = np.asarray(speed, float)
        if force <= 0.0:
            return np.zeros_like(u)
        p = force / self.c.contact_area
        p_eff = p / (1.0 + p / self.c.saturation_pressure)
        eta = 1.0 / (1.0 + (u / self.c.critical_speed) ** 2)
        return np.where(u > 0.0, self.c.preston_k * p_eff * u * eta, 0.0)

    def stroke_depth(self, process: ProcessParams, lateral: ArrayLike) -> NDArray[np.float64]:
        """Model evaluation: paint depth (m) one straight stroke removes at ``lateral`` (N,) m
        from its line: mean rate x dwell 2 sqrt(r^2 - y^2) / v (0 outside the tool face)."""
        y = np.abs(np.asarray(lateral, float))
        r = self.c.tool_radius
        chord = 2.0 * np.sqrt(np.clip(r * r - y * y, 0.0, None))
        return self.mean_removal_rate(process) * chord / max(process.speed, 1e-9)

    def oscillation_offsets_pure(self, process: ProcessParams, t: ArrayLike
                                 ) -> NDArray[np.float64]:
        """:meth:`oscillation_offsets` without starting a contact (evaluation)."""
        factor, damage, contacts = self.contact_factor, self.contact_damage_index, self.contacts
        state = self._rng.bit_generator.state
        try:
            return self.oscillation_offsets(process, t)
        finally:
            self.contact_factor, self.contact_damage_index = factor, damage
            self.contacts = contacts
            self._rng.bit_generator.state = state

    def footprint(self, centroids: NDArray[np.float64], normals: NDArray[np.float64],
                  candidates: NDArray[np.int64], point: ArrayLike, axis: ArrayLike,
                  band: float) -> NDArray[np.int64]:
        """Triangles under the tool face: of ``candidates`` (indices into centroids/normals,
        (F, 3) part frame), those within the face radius of the axis through ``point``, within
        ``band`` m of it along the axis, and facing the tool."""
        if candidates.size == 0:
            return candidates
        point = np.asarray(point, float)
        axis = np.asarray(axis, float)
        d = centroids[candidates] - point
        along = d @ axis
        radial = np.linalg.norm(d - along[:, None] * axis, axis=1)
        facing = np.abs(normals[candidates] @ axis)
        cos_max = math.cos(math.radians(self.c.max_normal_angle_deg))
        keep = (radial <= self.c.tool_radius) & (np.abs(along) <= band) & (facing >= cos_max)
        return candidates[keep]


class StainState:
    """Per-triangle stain thickness (F,) metres on a part, thinned where the tool face touches.

    Args:
        centroids, normals: (F, 3) triangle centroids (m) and unit normals in the part frame.
        thickness: (F,) initial thickness, metres (>= 0).
        model: the abrasion physics.
        band: m; triangles farther than this from the contact point along the tool axis are
            not touched.
    """

    def __init__(self, centroids: ArrayLike, normals: ArrayLike, thickness: ArrayLike,
                 model: AbrasionModel, band: float):
        from scipy.spatial import cKDTree  # noqa: PLC0415

        self.centroids = np.asarray(centroids, float)
        self.normals = np.asarray(normals, float)
        h = np.asarray(thickness, float).reshape(-1)
        if h.shape != (len(self.centroids),):
            raise ValueError(f'thickness: expected ({len(self.centroids)},), got {h.shape}')
        if not np.isfinite(h).all() or (h < 0).any():
            raise ValueError('thickness: must be finite and >= 0')
        self.thickness = h.copy()
        #: ground truth (evaluation only): triangles burnt by a damaging contact (F_z / v too
        #: high for the paint, see the module docstring)
        self.damaged = np.zeros(len(h), bool)
        self.model = model
        self.band = float(band)
        self._tree = cKDTree(self.centroids)
        self._radius = math.hypot(model.c.tool_radius, self.band)
        self.version = 0   # bumped whenever the thickness changes

    def abrade(self, point: ArrayLike, axis: ArrayLike, force: float, speed: float,
               dt: float) -> int:
        """Thin the triangles under the tool face at ``point`` (3,) with tool axis (3,), both
        in the part frame, for dt s at normal force (N) and relative speed (m/s), times the
        running contact's factor (:attr:`AbrasionModel.contact_factor`). Returns the number
        of triangles touched."""
        rate = self.model.removal_rate(force, speed) * self.model.contact_factor
        cand = np.asarray(self._tree.query_ball_point(np.asarray(point, float), self._radius),
                          np.int64)
        ids = self.model.footprint(self.centroids, self.normals, cand, point, axis, self.band)
        if ids.size and self.model.contact_damage_index > 1.0:
            self.damaged[ids] = True
        if ids.size and rate > 0.0:
            h = self.thickness[ids]
            if (h > 0).any():
                self.thickness[ids] = np.maximum(h - rate * dt, 0.0)
                self.version += 1
        return int(ids.size)
