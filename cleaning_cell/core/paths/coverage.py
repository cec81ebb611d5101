"""Footprint coverage on the mesh: which triangles the tool disc sweeps along contact paths, how
many times, and the share of a pass's target area covered and cleaned more than once.

A triangle is swept when its centroid comes within the footprint radius (the tip radius) of the
path, sampled densely between waypoints; each separate entry of the footprint is one visit, so a
triangle under two neighbouring raster lines counts two visits (overlap).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from cleaning_cell.core.geometry.mesh import PartMesh


@dataclass
class CoverageReport:
    """Coverage of one pass.

    Attributes:
        target_area: m^2 of the pass's target patches.
        covered_area: m^2 of target patches visited at least once.
        coverage: covered_area / target_area (1.0 for an empty target).
        overlap_area: m^2 of target patches visited more than once.
        off_target_area: m^2 of non-target patches swept (cleaned though not needed).
        uncovered_ids: (U,) int64 sorted target patch ids never visited.
        visits: (F,) int32 visits per mesh triangle.
    """

    target_area: float
    covered_area: float
    coverage: float
    overlap_area: float
    off_target_area: float
    uncovered_ids: NDArray[np.int64]
    visits: NDArray[np.int32]

    @property
    def overlap(self) -> float:
        """overlap_area / target_area (0.0 for an empty target)."""
        return self.overlap_area / self.target_area if self.target_area > 0 else 0.0


def densify(points: ArrayLike, spacing: float) -> NDArray[np.float64]:
    """Points (N, 3) of a polyline resampled with steps of at most ``spacing`` m (ends kept)."""
    p = np.asarray(points, float).reshape(-1, 3)
    if len(p) < 2:
        return p.copy()
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    k = np.maximum(1, np.ceil(seg / spacing).astype(np.int64))
    t = np.concatenate([np.arange(n) / n for n in k])
    i = np.repeat(np.arange(len(seg)), k)
    out = p[i] + t[:, None] * (p[i + 1] - p[i])
    return np.vstack([out, p[-1:]])


def footprint_visits(mesh: PartMesh, paths: Sequence[ArrayLike], radius: float,
                     sample_spacing: float | None = None,
                     centroid_tree: cKDTree | None = None) -> NDArray[np.int32]:
    """(F,) int32 number of separate visits of the tool footprint to each triangle.

    Args:
        paths: contact paths, each (N, 3) points in the mesh frame, metres.
        radius: footprint radius, m.
        sample_spacing: m between path samples (default radius / 5).
        centroid_tree: a cKDTree over ``mesh.face_centroids`` (built if not given).
    """
    if not np.isfinite(radius) or radius <= 0:
        raise ValueError(f'footprint radius must be > 0 m, got {radius!r}')
    h = radius / 5.0 if sample_spacing is None else float(sample_spacing)
    visits = np.zeros(mesh.n_faces, np.int32)
    samples, index, base = [], [], 0
    for path in paths:
        s = densify(path, h)
        if len(s) == 0:
            continue
        samples.append(s)
        index.append(base + np.arange(len(s)))
        base += len(s) + 2          # a gap in the sample index separates paths
    if not samples:
        return visits
    S = np.vstack(samples)
    idx = np.concatenate(index)
    tree = centroid_tree if centroid_tree is not None else cKDTree(mesh.face_centroids)
    pairs = cKDTree(S).sparse_distance_matrix(tree, radius, output_type='ndarray')
    if len(pairs) == 0:
        return visits
    sample, face = idx[pairs['i']], pairs['j'].astype(np.int64)
    order = np.lexsort((sample, face))
    sample, face = sample[order], face[order]
    new = np.ones(len(face), bool)
    new[1:] = (face[1:] != face[:-1]) | (sample[1:] != sample[:-1] + 1)
    np.add.at(visits, face[new], 1)
    return visits


def swept_triangles(mesh: PartMesh, paths: Sequence[ArrayLike], radius: float,
                    centroid_tree: cKDTree | None = None) -> NDArray[np.int64]:
    """(S,) int64 sorted ids of the triangles the footprint (``radius`` m) visited at least
    once along ``paths`` (each (N, 3) m, mesh frame): one pass over each, however many times
    its raster lines overlap there."""
    return np.flatnonzero(footprint_visits(mesh, paths, radius,
                                           centroid_tree=centroid_tree) > 0).astype(np.int64)


def coverage_report(mesh: PartMesh, target_ids: ArrayLike, paths: Sequence[ArrayLike],
                    radius: float, sample_spacing: float | None = None,
                    centroid_tree: cKDTree | None = None) -> CoverageReport:
    """Coverage and overlap of ``paths`` over the target triangles ``target_ids`` (T,)."""
    ids = np.unique(np.asarray(target_ids, dtype=np.int64).reshape(-1))
    if ids.size and (ids.min() < 0 or ids.max() >= mesh.n_faces):
        raise ValueError(f'target ids must be in [0, {mesh.n_faces}) for mesh {mesh.name!r}')
    visits = footprint_visits(mesh, paths, radius, sample_spacing, centroid_tree)
    a = mesh.face_areas
    target = np.zeros(mesh.n_faces, bool)
    target[ids] = True
    target_area = float(a[ids].sum())
    covered = float(a[target & (visits > 0)].sum())
    return CoverageReport(
        target_area=target_area,
        covered_area=covered,
        coverage=covered / target_area if target_area > 0 else 1.0,
        overlap_area=float(a[target & (visits > 1)].sum()),
        off_target_area=float(a[~target & (visits > 0)].sum()),
        uncovered_ids=ids[visits[ids] == 0],
        visits=visits)
