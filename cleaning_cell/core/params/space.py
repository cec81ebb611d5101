"""The operation-parameter space of parameter learning (§VIII): which process parameters are
learned, their bounds, and the mapping between the unit cube the GP works in and the driver's
``process.*`` values.

The bounds come from the learning configuration (config/learning.yaml ``parameters``) and are
checked against the controller's limits (:data:`cleaning_cell.core.paths.oscillation.LIMITS`,
what the driver validates every ``process.*`` value against) and the part's force limit: a space
whose bounds the driver would refuse is an error, so no proposal of it is ever refused.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.paths.oscillation import LIMITS, ProcessParameters, validate_process


class ParameterSpaceError(ValueError):
    """A bad learning configuration; the message names the field and the value."""


@dataclass(frozen=True)
class ParamSpec:
    """One learned parameter: process field ``name`` in [lo, hi] (its unit), the process
    fields ``tied`` to it (set to the same value, e.g. stiffness_y = stiffness_x), and how it
    maps to the unit cube: 'linear' or 'log' (for a parameter whose effect goes with its ratio,
    like speed: dwell time ~ 1 / v; needs lo > 0)."""

    name: str
    lo: float
    hi: float
    tied: tuple[str, ...] = ()
    scale: str = 'linear'


class ParameterSpace:
    """Learned parameters (d of them) over a base process.

    Args:
        specs: the learned parameters, in order (the columns of every x (d,)).
        base: values of every process field not learned (process.yaml).
        force_limit: N, the part's normal-force limit; normal_force's upper bound must not
            exceed it (nor may normal_force plus an oscillation amplitude along the normal).
        source: where the specs came from, for error messages.

    Raises:
        ParameterSpaceError: empty set, unknown or repeated field, lo >= hi, a bound outside
            the controller's limits or over the force limit.
    """

    def __init__(self, specs: list[ParamSpec] | tuple[ParamSpec, ...], base: ProcessParameters,
                 force_limit: float, source: str = 'parameters'):
        specs = tuple(specs)
        if not specs:
            raise ParameterSpaceError(f'{source}: empty parameter set: name at least one '
                                      f'process parameter to learn (e.g. speed: [0.005, 0.08])')
        seen: set[str] = set()
        for s in specs:
            for name in (s.name, *s.tied):
                if name not in LIMITS:
                    raise ParameterSpaceError(
                        f'{source}.{s.name}: {name!r} is not a numeric process parameter '
                        f'(one of {sorted(LIMITS)})')
                if name in seen:
                    raise ParameterSpaceError(f'{source}.{s.name}: {name!r} appears twice')
                seen.add(name)
            if not (np.isfinite(s.lo) and np.isfinite(s.hi)) or s.lo >= s.hi:
                raise ParameterSpaceError(f'{source}.{s.name}: bounds [{s.lo}, {s.hi}] must be '
                                          f'finite with lo < hi')
            if s.scale not in ('linear', 'log') or (s.scale == 'log' and s.lo <= 0):
                raise ParameterSpaceError(f'{source}.{s.name}: scale {s.scale!r} must be '
                                          f'linear or log (log needs lo > 0)')
            lo, hi = LIMITS[s.name]
            for name in s.tied:
                lo, hi = max(lo, LIMITS[name][0]), min(hi, LIMITS[name][1])
            if s.lo < lo or s.hi > hi:
                raise ParameterSpaceError(
                    f'{source}.{s.name}: bounds [{s.lo:g}, {s.hi:g}] outside the controller '
                    f'limits [{lo:g}, {hi:g}] (the driver would refuse such a value)')
        if not np.isfinite(force_limit) or force_limit <= 0:
            raise ParameterSpaceError(f'{source}: force_limit must be > 0 N, got {force_limit!r}')
        self.specs = specs
        self.base = base
        self.force_limit = float(force_limit)
        self.source = source
        worst = self.process(self.hi)
        peak = worst.normal_force + self._normal_overlay(worst)
        if peak > self.force_limit:
            raise ParameterSpaceError(
                f'{source}.normal_force: up to {peak:g} N along the normal (force plus any '
                f'overlay on the normal axis) exceeds the part\'s force limit '
                f'{self.force_limit:g} N')

    @staticmethod
    def _normal_overlay(p: ProcessParameters) -> float:
        if p.oscillation == 'none' or p.plane == 'xy':
            return 0.0
        return p.amplitude_y if p.oscillation == 'lissajous' else 0.0

    @classmethod
    def from_mapping(cls, data: object, base: ProcessParameters, force_limit: float,
                     source: str = 'parameters') -> ParameterSpace:
        """From ``{name: [lo, hi]}`` or ``{name: {bounds: [lo, hi], tied: [names]}}``."""
        if data is None or (isinstance(data, dict) and not data):
            return cls([], base, force_limit, source)
        if not isinstance(data, dict):
            raise ParameterSpaceError(f'{source}: a mapping name -> [lo, hi], got {data!r}')
        specs = []
        for name, v in data.items():
            tied: tuple[str, ...] = ()
            scale = 'linear'
            if isinstance(v, dict):
                tied = tuple(v.get('tied', ()) or ())
                scale = str(v.get('scale', 'linear'))
                v = v.get('bounds')
            if (not isinstance(v, (list, tuple)) or len(v) != 2
                    or not all(isinstance(b, (int, float)) and not isinstance(b, bool)
                               for b in v)):
                raise ParameterSpaceError(f'{source}.{name}: bounds must be [lo, hi] numbers, '
                                          f'got {v!r}')
            specs.append(ParamSpec(str(name), float(v[0]), float(v[1]), tied, scale))
        return cls(specs, base, force_limit, source)

    # ------------------------------------------------------------------ geometry
    @property
    def dim(self) -> int:
        return len(self.specs)

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.specs]

    @property
    def lo(self) -> NDArray[np.float64]:
        return np.array([s.lo for s in self.specs])

    @property
    def hi(self) -> NDArray[np.float64]:
        return np.array([s.hi for s in self.specs])

    @property
    def _log(self) -> NDArray[np.bool_]:
        return np.array([s.scale == 'log' for s in self.specs])

    def to_unit(self, x: ArrayLike) -> NDArray[np.float64]:
        """(n, d) or (d,) parameter values -> the unit cube (linear or log per parameter)."""
        x = np.asarray(x, float)
        lg = self._log
        lo, hi = self.lo, self.hi
        lin = (x - lo) / (hi - lo)
        with np.errstate(divide='ignore', invalid='ignore'):
            lgu = np.log(np.maximum(x, 1e-300) / lo) / np.log(hi / np.where(lg, lo, 1.0))
        return np.where(lg, lgu, lin)

    def from_unit(self, u: ArrayLike) -> NDArray[np.float64]:
        """(n, d) or (d,) unit-cube points -> parameter values, clipped into the bounds."""
        u = np.clip(np.asarray(u, float), 0.0, 1.0)
        lo, hi = self.lo, self.hi
        lin = lo + u * (hi - lo)
        lgv = lo * (hi / lo) ** u if self._log.any() else lin
        return np.clip(np.where(self._log, lgv, lin), lo, hi)

    def contains(self, x: ArrayLike) -> bool:
        x = np.asarray(x, float)
        return bool(np.all(x >= self.lo) and np.all(x <= self.hi))

    def values(self, x: ArrayLike) -> dict[str, float]:
        """{name: value} of the learned parameters at x (d,)."""
        return {n: float(v) for n, v in zip(self.names, np.asarray(x, float), strict=True)}

    def process(self, x: ArrayLike) -> ProcessParameters:
        """The full process parameters at x (d,): the base with the learned (and tied) fields
        set. Raises ParameterSpaceError outside the bounds."""
        x = np.asarray(x, float).reshape(-1)
        if x.shape != (self.dim,):
            raise ParameterSpaceError(f'{self.source}: expected {self.dim} values '
                                      f'({self.names}), got {x.shape}')
        if not self.contains(x):
            raise ParameterSpaceError(f'{self.source}: {self.values(x)} outside the bounds')
        changes: dict[str, float] = {}
        for s, v in zip(self.specs, x, strict=True):
            changes[s.name] = float(v)
            for t in s.tied:
                changes[t] = float(v)
        d = {**self.base.as_dict(), **changes}
        validate_process(d, self.source)
        return ProcessParameters(**d)

    def describe(self) -> list[dict[str, object]]:
        """JSON-able description (the campaign file stores it and checks it on resume)."""
        return [{'name': s.name, 'lo': s.lo, 'hi': s.hi, 'tied': list(s.tied), 'scale': s.scale}
                for s in self.specs]
