"""The configuration space of setups (a list of axes, default x, y, alpha on a plane) and the part
pose of a sample in it.

A sample is a (D,) float64 vector, one value per axis (metres for x, y, z; radians for alpha,
beta, gamma). Its pose is::

    T_world_part = T_world_region @ Trans(x, y, z) @ Rz(alpha) @ Ry(beta) @ Rx(gamma) @ T_rest

where ``T_world_region`` places the sampled region in the world (its corner for the default
[0, 1 m] x [0, 1 m] region) and ``T_rest`` is the part's resting pose on the plane (e.g. its
height above it). Axes not in the space take the value 0.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.geometry.transforms import make_transform

TRANSLATION_AXES = ('x', 'y', 'z')
ROTATION_AXES = ('alpha', 'beta', 'gamma')     # about z, y, x (applied in that order)
KNOWN_AXES = TRANSLATION_AXES + ROTATION_AXES


@dataclass(frozen=True)
class Axis:
    """One axis of the configuration space: [lo, hi] (periodic: [lo, hi) wrapping)."""

    name: str
    lo: float
    hi: float
    periodic: bool = False

    def __post_init__(self) -> None:
        if self.name not in KNOWN_AXES:
            raise ValueError(f'axis {self.name!r} unknown; known axes: {list(KNOWN_AXES)}')
        if not (math.isfinite(self.lo) and math.isfinite(self.hi) and self.hi > self.lo):
            raise ValueError(f'axis {self.name!r}: need finite lo < hi, '
                             f'got [{self.lo}, {self.hi}]')

    @property
    def span(self) -> float:
        return self.hi - self.lo

    @property
    def is_rotation(self) -> bool:
        return self.name in ROTATION_AXES

    def grid(self, count: int) -> NDArray[np.float64]:
        """(count,) evenly spaced values: [lo, hi] with both ends, or [lo, hi) if periodic
        (count 1: the middle of a bounded axis, lo of a periodic one)."""
        if count < 1:
            raise ValueError(f'axis {self.name!r}: grid count must be >= 1, got {count}')
        if self.periodic:
            return self.lo + self.span * np.arange(count) / count
        if count == 1:
            return np.array([0.5 * (self.lo + self.hi)])
        return np.linspace(self.lo, self.hi, count)

    def count_for_step(self, step: float) -> int:
        """Grid count whose spacing is ``step`` (rounded to the nearest whole division)."""
        if not step > 0:
            raise ValueError(f'axis {self.name!r}: step must be > 0, got {step}')
        k = max(1, int(round(self.span / step)))
        return k if self.periodic else k + 1

    def refine_count(self, count: int) -> int:
        """Grid count with half the spacing; the old grid values stay on the new grid."""
        return 2 * count if self.periodic else 2 * count - 1 if count > 1 else 3


class SetupSpace:
    """Axes plus the frames mapping a sample to a part pose."""

    def __init__(self, axes: Sequence[Axis], T_world_region: ArrayLike | None = None,
                 T_rest: ArrayLike | None = None):
        if not axes:
            raise ValueError('a setup space needs at least one axis')
        names = [a.name for a in axes]
        if len(set(names)) != len(names):
            raise ValueError(f'axes must be distinct, got {names}')
        self.axes: tuple[Axis, ...] = tuple(axes)
        self.T_world_region = np.eye(4) if T_world_region is None else np.asarray(
            T_world_region, dtype=np.float64).copy()
        self.T_rest = np.eye(4) if T_rest is None else np.asarray(T_rest, np.float64).copy()
        for name, T in (('T_world_region', self.T_world_region), ('T_rest', self.T_rest)):
            if T.shape != (4, 4) or not np.isfinite(T).all():
                raise ValueError(f'{name} must be a finite (4, 4) transform, got {T.shape}')
        self.lo = np.array([a.lo for a in self.axes])
        self.hi = np.array([a.hi for a in self.axes])
        self.periodic = np.array([a.periodic for a in self.axes])

    def __repr__(self) -> str:
        axes = ', '.join(f'{a.name}[{a.lo:g},{a.hi:g}{")" if a.periodic else "]"}'
                         for a in self.axes)
        return f'SetupSpace({axes})'

    @property
    def dim(self) -> int:
        return len(self.axes)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)

    def index(self, name: str) -> int:
        """Position of axis ``name`` in a sample."""
        return self.names.index(name)

    def _check(self, sample: ArrayLike) -> NDArray[np.float64]:
        s = np.asarray(sample, dtype=np.float64)
        if s.shape[-1:] != (self.dim,):
            raise ValueError(f'sample must have {self.dim} values ({", ".join(self.names)}), '
                             f'got shape {s.shape}')
        return s

    def normalize(self, sample: ArrayLike) -> NDArray[np.float64]:
        """Wrap periodic axes into [lo, hi); bounded axes are left as they are."""
        s = self._check(sample).copy()
        p = self.periodic
        if p.any():
            s[..., p] = self.lo[p] + np.mod(s[..., p] - self.lo[p], self.hi[p] - self.lo[p])
        return s

    def contains(self, sample: ArrayLike) -> bool | NDArray[np.bool_]:
        """Bounded axes within [lo, hi] (periodic ones always are)."""
        s = self._check(sample)
        b = ~self.periodic
        tol = 1e-12 * np.maximum(1.0, np.abs(self.hi - self.lo))
        ok = ((s[..., b] >= self.lo[b] - tol[b]) & (s[..., b] <= self.hi[b] + tol[b])).all(-1)
        return bool(ok) if np.ndim(ok) == 0 else ok

    def key(self, sample: ArrayLike, decimals: int = 9) -> tuple[float, ...]:
        """A hashable key of a sample (normalised, rounded): equal keys = the same setup."""
        s = np.round(self.normalize(sample), decimals) + 0.0   # + 0.0 turns -0.0 into 0.0
        p = self.periodic
        s[p] = np.where(s[p] >= np.round(self.hi[p], decimals), np.round(self.lo[p], decimals),
                        s[p])
        return tuple(float(v) for v in s)

    def grid(self, counts: Sequence[int]) -> NDArray[np.float64]:
        """(prod(counts), D) samples of the uniform grid, last axis fastest."""
        if len(counts) != self.dim:
            raise ValueError(f'need {self.dim} grid counts, got {list(counts)}')
        values = [a.grid(int(c)) for a, c in zip(self.axes, counts, strict=True)]
        mesh = np.meshgrid(*values, indexing='ij')
        return np.stack([m.reshape(-1) for m in mesh], axis=1)

    def counts_for_steps(self, steps: Sequence[float]) -> list[int]:
        """Grid counts whose spacing is ``steps`` (one per axis, metres / radians)."""
        if len(steps) != self.dim:
            raise ValueError(f'need {self.dim} steps, got {list(steps)}')
        return [a.count_for_step(float(h)) for a, h in zip(self.axes, steps, strict=True)]

    def random(self, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
        """(n, D) samples uniform in the space (periodic axes in [lo, hi))."""
        return self.lo + (self.hi - self.lo) * rng.random((int(n), self.dim))

    def pose(self, sample: ArrayLike) -> NDArray[np.float64]:
        """(4, 4) T_world_part of one sample."""
        s = self._check(sample)
        if s.ndim != 1:
            raise ValueError(f'pose() takes one sample of shape ({self.dim},), got {s.shape}')
        v = dict.fromkeys(KNOWN_AXES, 0.0)
        v.update(zip(self.names, (float(x) for x in s), strict=True))
        T = make_transform((v['x'], v['y'], v['z']), (v['gamma'], v['beta'], v['alpha']))
        return self.T_world_region @ T @ self.T_rest

    def poses(self, samples: ArrayLike) -> NDArray[np.float64]:
        """(N, 4, 4) T_world_part of (N, D) samples."""
        S = self._check(samples).reshape(-1, self.dim)
        return np.array([self.pose(s) for s in S]).reshape(-1, 4, 4)


def default_space(T_world_region: ArrayLike | None = None,
                  T_rest: ArrayLike | None = None) -> SetupSpace:
    """The paper's space (§IX): x, y in [0, 1] m, alpha in [0, 2 pi) about z."""
    return SetupSpace([Axis('x', 0.0, 1.0), Axis('y', 0.0, 1.0),
                       Axis('alpha', 0.0, 2.0 * math.pi, periodic=True)], T_world_region, T_rest)
