"""The stages of planning one pass (§VI), chained by name from trajectory.yaml ``pipeline``.

A stage has one method, ``run(planner, draft)``: it reads and extends the :class:`PassDraft`
(the contact motions in order, the waypoints the arm could not follow, the notes, the motions of
the pass). The default chain, ``raster -> touch_up -> dabs -> repositioning``:

- ``raster``: raster the target patches, join the snakes into contact segments, IK along them;
- ``touch_up``: raster the target patches left uncovered again, across then along the raster
  (``coverage.touch_up_rounds``);
- ``dabs``: a short stroke over each single patch still uncovered (``coverage.max_dabs``);
- ``repositioning``: approach, the transits between contacts, retreat.

``none`` is the no-op (a stage left out for a test, or a chain without repositioning). The
algorithms stay the planner's (core/paths/pass_planner.py); a stage only says when each runs.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from cleaning_cell.core.paths.coverage import CoverageReport, coverage_report

#: the chain of trajectory.yaml ``pipeline`` when it is not given
DEFAULT_PIPELINE = ('raster', 'touch_up', 'dabs', 'repositioning')


@dataclass
class PassDraft:
    """One pass while it is planned: target ``ids`` (T,) on the part at ``T_wp`` (4, 4), the arm
    starting at ``q0`` (nq,); ``contacts`` (contact Motions in execution order), ``failed``
    (part-frame points (K, 3) of waypoints not executed), ``notes``, and ``motions`` (the whole
    pass once repositioned)."""

    ids: NDArray[np.int64]
    T_wp: NDArray[np.float64]
    q0: NDArray[np.float64]
    contacts: list = field(default_factory=list)
    failed: list[NDArray[np.float64]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    motions: list = field(default_factory=list)

    @property
    def q_last(self) -> NDArray[np.float64]:
        """(nq,) where the arm is after the contacts so far (``q0`` before any): a pass whose
        patches are all too small for a raster line starts its touch-ups and dabs from there."""
        return self.contacts[-1].q[-1] if self.contacts else self.q0

    def add_touch_up(self, more: list, failed: list[NDArray[np.float64]], label: str,
                     n_uncovered: int) -> None:
        """Add a touch-up's contacts ``more`` with a note (``label``: 'touch-up (cross):
        {n} segment(s)', 'touch-up: {n} dab(s)') and the points it could not execute."""
        if more:
            self.contacts += more
            self.notes.append(f'{label.format(n=len(more))} over {n_uncovered} uncovered '
                              'patches')
        self.failed += failed


class PassStage(Protocol):
    """One step of planning a pass."""

    def run(self, planner: Any, draft: PassDraft) -> None:
        """Extend ``draft`` using ``planner`` (a PassPlanner: mesh, settings, helpers)."""


def draft_coverage(planner: Any, draft: PassDraft) -> CoverageReport:
    """Coverage of the draft's target by its contact segments so far."""
    s = planner.settings
    return coverage_report(planner.mesh, draft.ids, [m.segment.points for m in draft.contacts],
                           s.raster.footprint_radius, centroid_tree=planner._centroid_tree)


class NoStage:
    """The no-op stage."""

    def run(self, planner: Any, draft: PassDraft) -> None:
        return None


class RasterStage:
    """Raster, contact segments, IK along them (split where the arm cannot follow)."""

    def run(self, planner: Any, draft: PassDraft) -> None:
        contacts, failed = planner._contact_motions(draft.ids, draft.T_wp, draft.q0,
                                                    planner.settings.raster)
        draft.contacts += contacts
        draft.failed += failed


class TouchUpStage:
    """Target patches left uncovered (branch flips, reach): raster them again, first across
    the raster, then along it (``touch_up_rounds`` rounds)."""

    def run(self, planner: Any, draft: PassDraft) -> None:
        s = planner.settings
        for direction in ('cross', s.raster.direction)[:s.touch_up_rounds]:
            cov = draft_coverage(planner, draft)
            if cov.uncovered_ids.size == 0:
                break
            more, failed2 = planner._contact_motions(
                cov.uncovered_ids, draft.T_wp, draft.q_last,
                replace(s.raster, direction=direction))
            draft.add_touch_up(more, failed2, f'touch-up ({direction}): {{n}} segment(s)',
                               cov.uncovered_ids.size)


class DabStage:
    """Single patches still uncovered: a short stroke across each (a dab), at most
    ``max_dabs``."""

    def run(self, planner: Any, draft: PassDraft) -> None:
        if planner.settings.max_dabs <= 0:
            return
        cov = draft_coverage(planner, draft)
        if cov.uncovered_ids.size:
            more, failed2 = planner._dab_motions(cov.uncovered_ids, draft.T_wp, draft.q_last)
            draft.add_touch_up(more, failed2, 'touch-up: {n} dab(s)', cov.uncovered_ids.size)


class RepositionStage:
    """Approach, the contacts with a transit between each two, retreat."""

    def run(self, planner: Any, draft: PassDraft) -> None:
        contacts, T_wp = draft.contacts, draft.T_wp
        if not contacts:
            return
        motions = [planner._approach(draft.q0, contacts[0], T_wp)]
        for a, b in zip(contacts[:-1], contacts[1:], strict=True):
            motions.append(a)
            motions.append(planner._transit(a, b, T_wp))
        motions.append(contacts[-1])
        motions.append(planner._retreat(contacts[-1], T_wp))
        draft.motions = motions


#: stage name (trajectory.yaml ``pipeline``) -> its class
STAGES: dict[str, type] = {'raster': RasterStage, 'touch_up': TouchUpStage, 'dabs': DabStage,
                           'repositioning': RepositionStage, 'none': NoStage}


def make_pipeline(names: tuple[str, ...] | list[str]) -> list[PassStage]:
    """The stages named, in order.

    Raises:
        ValueError: an unknown name (the message lists the known ones).
    """
    unknown = [n for n in names if n not in STAGES]
    if unknown:
        raise ValueError(f'unknown pass stage(s) {unknown}; known: {sorted(STAGES)}')
    return [STAGES[n]() for n in names]
