"""Cleaning performance C_p = (C0 - C1) / (Ih * Iw) from binary stain images (§VII), and the
stained area (m²) from per-triangle passes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.geometry.mesh import PartMesh


@dataclass(frozen=True)
class CleaningPerformance:
    """C_p (dimensionless); C0, C1 stained pixels before / after in the target region; Ih, Iw
    its height and width in pixels (its bounding box)."""

    c_p: float
    c0: int
    c1: int
    ih: int
    iw: int

    def as_dict(self) -> dict[str, float | int]:
        return {'C_p': self.c_p, 'C0': self.c0, 'C1': self.c1, 'Ih': self.ih, 'Iw': self.iw}


def cleaning_performance(stain_before: ArrayLike, stain_after: ArrayLike,
                         region: ArrayLike | None = None) -> CleaningPerformance:
    """C_p = (C0 - C1) / (Ih Iw) of binary stain images (H, W) bool (True = stain, black in
    §VII), counted inside ``region`` (H, W) bool (default the whole image); Ih x Iw is the
    region's bounding box, the paper's rectangular target region.

    Raises:
        ValueError: shapes differ, or the region is empty.
    """
    b = np.asarray(stain_before, bool)
    a = np.asarray(stain_after, bool)
    r = np.ones(b.shape, bool) if region is None else np.asarray(region, bool)
    if not (b.shape == a.shape == r.shape) or b.ndim != 2:
        raise ValueError(f'stain images and region must be (H, W) of one shape, got '
                         f'{b.shape}, {a.shape}, {r.shape}')
    rows, cols = np.flatnonzero(r.any(axis=1)), np.flatnonzero(r.any(axis=0))
    if len(rows) == 0:
        raise ValueError('cleaning_performance: the target region is empty')
    ih, iw = int(rows[-1] - rows[0] + 1), int(cols[-1] - cols[0] + 1)
    c0, c1 = int((b & r).sum()), int((a & r).sum())
    return CleaningPerformance((c0 - c1) / (ih * iw), c0, c1, ih, iw)


def stain_image_from_triangles(triangle_ids: ArrayLike, passes: ArrayLike) -> NDArray[np.bool_]:
    """Binary stain image (H, W): pixels whose triangle (``triangle_ids`` (H, W), -1 = none)
    needs passes > 0 (``passes`` (F,)). Renders a per-triangle estimate into a view, e.g. the
    previous estimate as the 'before' image of the current frame."""
    ids = np.asarray(triangle_ids)
    p = np.asarray(passes)
    out = np.zeros(ids.shape, bool)
    on = ids >= 0
    if on.any() and ids[on].max() >= len(p):
        raise ValueError(f'triangle id {int(ids[on].max())} out of range for {len(p)} passes')
    out[on] = p[ids[on]] > 0
    return out


def stained_area(mesh: PartMesh, passes: ArrayLike, min_passes: int = 1) -> float:
    """Area (m²) of the triangles needing at least ``min_passes`` passes (``passes`` (F,))."""
    p = np.asarray(passes)
    if p.shape != (mesh.n_faces,):
        raise ValueError(f'passes: expected ({mesh.n_faces},) for mesh {mesh.name!r}, '
                         f'got {p.shape}')
    return float(mesh.face_areas[p >= min_passes].sum())
