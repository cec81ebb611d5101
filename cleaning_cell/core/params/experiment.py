"""One parameter-learning experiment (§VIII) on the test coupon: a straight contact stroke along
the coupon's x axis through its centre, and its cleaning performance from two stain estimates.

The stroke runs from ``start`` to ``end`` (part frame x, y, m) on the stained side (+z); the tool
axis is along the inward surface normal, tool x along the stroke (the sine oscillation of plane
``xy`` runs along the sweep). The target region (the paper's Ih x Iw, §VII) is the strip under
the tool face where the tool passes over its whole width: triangles whose centroid lies within
``half_width`` of the stroke's line and at least ``margin`` from its ends, stained before the
stroke. C_p = (A0 - A1) / A0: the area of that region stained before (A0) less the area still
stained after (A1), over A0 (the paper counts pixels; the per-triangle estimate of perception
weighs each triangle by its area, the same measure on the part instead of in the image).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.job.ports import CommandResult
from cleaning_cell.core.paths.oscillation import ProcessParameters


class ExperimentError(RuntimeError):
    """An experiment could not be run or measured (the reason in the message)."""


@dataclass(frozen=True)
class StrokeSpec:
    """The experiment's stroke, part frame, metres: ``start`` / ``end`` (x, y) on the coupon,
    ``n_poses`` contact poses, region ``half_width`` (= tool radius) and end ``margin``."""

    start: tuple[float, float] = (-0.08, 0.0)
    end: tuple[float, float] = (0.08, 0.0)
    n_poses: int = 41
    half_width: float = 0.02
    margin: float = 0.02

    def __post_init__(self) -> None:
        if self.n_poses < 2:
            raise ValueError(f'stroke.n_poses must be >= 2, got {self.n_poses}')
        if self.half_width <= 0 or self.margin < 0:
            raise ValueError(f'stroke.half_width must be > 0 and margin >= 0, got '
                             f'{self.half_width}, {self.margin}')
        if self.length <= 2 * self.margin:
            raise ValueError(f'stroke: length {self.length:.3f} m leaves no region inside the '
                             f'margins of {self.margin} m')

    @property
    def length(self) -> float:
        """m, start to end."""
        return math.dist(self.start, self.end)


def region_mask(centroids: ArrayLike, spec: StrokeSpec) -> NDArray[np.bool_]:
    """(F,) bool: triangles (centroids (F, 3) part frame, m) inside the stroke's strip."""
    c = np.asarray(centroids, float)[:, :2]
    a, b = np.asarray(spec.start, float), np.asarray(spec.end, float)
    d = (b - a) / spec.length
    s = (c - a) @ d
    lateral = np.abs((c - a) @ np.array([-d[1], d[0]]))
    return (lateral <= spec.half_width) & (s >= spec.margin) & (s <= spec.length - spec.margin)


@dataclass(frozen=True)
class StrokePerformance:
    """C_p of one stroke, with the region's stained area before (a0) and after (a1), m^2."""

    c_p: float
    a0: float
    a1: float
    n_region: int


def stroke_performance(region: ArrayLike, areas: ArrayLike, passes_before: ArrayLike,
                       passes_after: ArrayLike) -> StrokePerformance:
    """C_p = (A0 - A1) / A0 over ``region`` (F,) bool, triangle areas (F,) m^2, estimated passes
    (F,) before and after (> 0 = stained).

    Raises:
        ExperimentError: nothing of the region was stained before (no fresh paint?).
    """
    r = np.asarray(region, bool)
    w = np.asarray(areas, float)
    before = r & (np.asarray(passes_before) > 0)
    after = before & (np.asarray(passes_after) > 0)
    a0, a1 = float(w[before].sum()), float(w[after].sum())
    if a0 <= 0.0:
        raise ExperimentError('the stroke\'s region shows no stain before the stroke (was the '
                              'coupon repainted? is it in the camera\'s view?)')
    return StrokePerformance((a0 - a1) / a0, a0, a1, int(before.sum()))


def stroke_poses(vertices: ArrayLike, faces: ArrayLike, T_world_part: ArrayLike,
                 spec: StrokeSpec) -> NDArray[np.float64]:
    """(K, 4, 4) world contact poses along the stroke on the part (vertices (V, 3), faces
    (F, 3) part frame) at pose ``T_world_part`` (4, 4): points found by casting down -z of the
    part frame onto its +z side, tool z into the surface (minus the face normal), tool x along
    the stroke.

    Raises:
        ExperimentError: a stroke point misses the part.
    """
    import open3d as o3d  # noqa: PLC0415

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(np.asarray(vertices, np.float32), np.asarray(faces, np.uint32))
    a, b = np.asarray(spec.start, float), np.asarray(spec.end, float)
    s = np.linspace(0.0, 1.0, spec.n_poses)[:, None]
    xy = a + s * (b - a)
    top = float(np.asarray(vertices, float)[:, 2].max()) + 0.05
    rays = np.column_stack([xy, np.full(len(xy), top), np.zeros((len(xy), 2)),
                            -np.ones(len(xy))]).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    t = hit['t_hit'].numpy()
    if not np.isfinite(t).all():
        raise ExperimentError(f'stroke point {xy[~np.isfinite(t)][0].round(3).tolist()} misses '
                              f'the part')
    pts = rays[:, :3].astype(float) + t[:, None].astype(float) * rays[:, 3:].astype(float)
    nrm = hit['primitive_normals'].numpy().astype(float)
    nrm *= np.where(nrm[:, 2:3] < 0, -1.0, 1.0)
    T = np.asarray(T_world_part, float)
    pw = pts @ T[:3, :3].T + T[:3, 3]
    nw = nrm @ T[:3, :3].T
    along = pw[-1] - pw[0]
    out = np.zeros((len(pw), 4, 4))
    for k, (p, n) in enumerate(zip(pw, nw, strict=True)):
        z = -n / np.linalg.norm(n)
        x = along - (along @ z) * z
        x /= np.linalg.norm(x)
        out[k, :3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        out[k, :3, 3] = p
        out[k, 3, 3] = 1.0
    return out


# ---------------------------------------------------------------------- one experiment, any cell

@dataclass
class ExperimentResult:
    """What one experiment measured: C_p (from perception before / after), the stroke's outcome
    (succeeded / aborted / refused, the driver's reason), its robot time (s), the region's
    stained area before and after (m^2), and extra values (perception's own C_p, ...)."""

    c_p: float
    outcome: str = 'succeeded'
    reason: str = ''
    duration: float = 0.0
    a0: float = 0.0
    a1: float = 0.0
    extra: dict = field(default_factory=dict)

    @property
    def rate(self) -> float:
        """m^2/s of stain cleaned per second of stroke (0 without a duration)."""
        return (self.a0 - self.a1) / self.duration if self.duration > 0 else 0.0


class CouponCell(Protocol):
    """What an experiment needs of a cell (DDS clients of the driver and perception, or the
    in-process sim): each call blocks until done."""

    def repaint(self) -> str:
        """Fresh paint on the coupon (sim: ``sim/repaint``; a real cell: an operator)."""
        ...

    def home_cleaner(self) -> CommandResult:
        """Move the cleaning arm out of the camera's view (its home)."""
        ...

    def observe(self) -> tuple[NDArray[np.float64], NDArray[np.int64], float]:
        """(T_world_part (4, 4), passes (F,) per triangle, perception's own C_p). Raises
        ExperimentError with perception's reason."""
        ...

    def stroke(self, times: NDArray[np.float64], poses: NDArray[np.float64],
               process: ProcessParameters) -> CommandResult:
        """One contact path with these process parameters."""
        ...


class StrokeExperiment:
    """The ExperimentRunner of a campaign: per experiment repaint, clear the view, observe,
    one timed stroke along ``spec`` with the candidate parameters, clear the view, observe,
    C_p over the stroke's region (module docstring).

    Perception may refuse a frame (a poor fit on a noisy frame happens about once in tens of
    frames of the coupon): an observation is tried ``observe_attempts`` times before the
    experiment fails (the retries are recorded).

    Args:
        cell: the CouponCell; vertices (V, 3), faces (F, 3): the coupon mesh (part frame);
        spec: the stroke; observe_attempts: tries per observation (>= 1).
    """

    def __init__(self, cell: CouponCell, vertices: ArrayLike, faces: ArrayLike,
                 spec: StrokeSpec | None = None, observe_attempts: int = 3):
        v = np.asarray(vertices, float)
        f = np.asarray(faces, np.int64)
        spec = spec or StrokeSpec()
        self.cell, self.vertices, self.faces, self.spec = cell, v, f, spec
        self.observe_attempts = max(1, int(observe_attempts))
        self.retries: list[str] = []
        tri = v[f]
        self.centroids = tri.mean(axis=1)
        self.areas = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]),
                                          axis=1)
        self.region = region_mask(self.centroids, spec)

    def _observe(self):
        for k in range(self.observe_attempts):
            try:
                return self.cell.observe()
            except ExperimentError as exc:
                if k + 1 == self.observe_attempts:
                    raise ExperimentError(f'{exc} ({self.observe_attempts} attempts)') from None
                self.retries.append(str(exc))
        raise AssertionError('unreachable')

    def run(self, process: ProcessParameters):
        msg = self.cell.repaint()
        res = self.cell.home_cleaner()
        if not res.ok:
            raise ExperimentError(f'cleaner home before the stroke: {res.outcome}: {res.reason}')
        self.retries = []
        T0, before, _ = self._observe()
        poses = stroke_poses(self.vertices, self.faces, T0, self.spec)
        seg = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
        times = np.concatenate([[0.0], np.cumsum(seg)]) / process.speed
        stroke = self.cell.stroke(times, poses, process)
        res = self.cell.home_cleaner()
        if not res.ok:
            raise ExperimentError(f'cleaner home after the stroke: {res.outcome}: {res.reason}')
        _, after, cp_perception = self._observe()
        perf = stroke_performance(self.region, self.areas, before, after)
        duration = float(stroke.values.get('contact_time', times[-1])) if stroke.ok else 0.0
        return ExperimentResult(perf.c_p, stroke.outcome, stroke.reason, duration, perf.a0,
                                perf.a1, {'perception_c_p': float(cp_perception),
                                          'peak_force': float(stroke.peak_force),
                                          'region_triangles': perf.n_region,
                                          'repaint': msg,
                                          'observe_retries': list(self.retries)})
