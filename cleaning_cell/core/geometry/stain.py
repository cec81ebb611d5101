"""Seeded synthetic stains: blobs of faces grown over the face adjacency graph, 1..N passes each.

A stain map is an (F,) int8 array: the number of cleaning passes each face (patch) still needs,
0 where clean.
"""
from __future__ import annotations

import heapq
import math

import numpy as np
import scipy.sparse
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.csgraph import dijkstra

from cleaning_cell.core.geometry.mesh import PartMesh

N_FOURIER = 12          # random Fourier features of the smooth noise that roughens blob outlines
NOISE_FREQUENCY = 3.0   # noise wave number, in 1 / (blob size)
NOISE_GAIN = 0.35       # log-amplitude of the noise on the growth priority
N_CANDIDATES = 64       # random candidate centres per blob (the farthest from others wins)
CENTRE_CLEARANCE = 1.5  # clearances beyond this many blob sizes count the same (ties: random)


def generate_stain(mesh: PartMesh, n_faces: int, seed: int, n_blobs: int = 3,
                   max_passes: int = 3, centres: ArrayLike | None = None) -> np.ndarray:
    """(F,) int8 passes of a seeded stain; see :func:`generate_stain_blobs` for the method."""
    return generate_stain_blobs(mesh, n_faces, seed, n_blobs, max_passes, centres)[0]


def generate_stain_blobs(mesh: PartMesh, n_faces: int, seed: int, n_blobs: int = 3,
                         max_passes: int = 3, centres: ArrayLike | None = None
                         ) -> tuple[np.ndarray, np.ndarray]:
    """A stain of exactly ``n_faces`` faces in ``n_blobs`` connected blobs; deterministic per seed.

    Blob sizes are a seeded random split of ``n_faces``. Centres are seeded random faces, each
    picked among random candidates with clearance from the mesh boundary and earlier centres;
    with ``centres``, the first blobs grow from the faces whose centroids are nearest those
    points instead (placed spots, e.g. round a rim that no single part pose reaches whole), and
    every blob has the same size (``n_faces`` split evenly).
    Each blob grows best-first over the face adjacency graph from its centre, never into a face
    of an earlier blob, so each blob is a connected set; the growth priority is the distance to
    the centre times exp(gain * smooth seeded noise), so outlines are irregular. If a blob
    cannot grow (its free component is used up), the rest goes to a new centre. Passes fall from
    ``max_passes`` at the core to 1 at the rim: the face of rank r (0 = core) in a blob of size
    n gets max_passes - floor(max_passes * sqrt((r + 0.5) / n)), clipped to [1, max_passes]
    (equal-radius rings: about 1/9, 3/9, 5/9 of a blob for 3, 2, 1 passes).

    Args:
        mesh: the part; uses face centroids, areas and adjacency.
        n_faces: number of stained faces, 0 <= n_faces <= mesh.n_faces.
        seed: the random seed (any non-negative int).
        n_blobs: number of blobs, >= 1 (at most ``n_faces`` are used).
        max_passes: highest pass count, 1..127.
        centres: (K, 3) points in the part frame (m), K <= n_blobs: the first K blob centres
            (each the free face nearest its point); the other blobs' centres are random.

    Returns:
        passes: (F,) int8 passes per face, 0 outside the stain.
        blob: (F,) int16 blob index per face (0, 1, ... in growth order), -1 outside the stain;
            there can be more than ``n_blobs`` blobs when one had to be continued elsewhere.

    Raises:
        ValueError: a bad argument (the message names it and its value).
    """
    F = mesh.n_faces
    _check_int('n_faces', n_faces, 0, F, mesh.name)
    _check_int('seed', seed, 0, 2 ** 63 - 1, mesh.name)
    _check_int('n_blobs', n_blobs, 1, 10 ** 6, mesh.name)
    _check_int('max_passes', max_passes, 1, 127, mesh.name)
    placed = _placed_centres(mesh, centres, n_blobs)
    passes = np.zeros(F, np.int8)
    blob_id = np.full(F, -1, np.int16)
    if n_faces == 0:
        return passes, blob_id
    rng = np.random.default_rng(seed)
    n_blobs = min(n_blobs, n_faces)
    sizes = _blob_sizes(rng, n_faces, n_blobs)
    if len(placed):                  # placed spots: one size, n_faces split evenly
        sizes = [n_faces // n_blobs + (k < n_faces % n_blobs) for k in range(n_blobs)]
    scale = math.sqrt(mesh.total_area * n_faces / F / n_blobs)   # m, side of a blob's area
    noise = _noise_field(mesh.face_centroids, rng, scale)
    margin = _boundary_distance(mesh)
    taken = np.zeros(F, bool)
    centres: list[int] = []
    queue = list(sizes)
    while queue:
        want = queue.pop(0)
        if len(centres) < len(placed):
            centre = _nearest_free(mesh, placed[len(centres)], taken)
        else:
            centre = _pick_centre(mesh, rng, taken, centres, margin, CENTRE_CLEARANCE * scale)
        centres.append(centre)
        priority = (np.linalg.norm(mesh.face_centroids - mesh.face_centroids[centre], axis=1)
                    * np.exp(NOISE_GAIN * noise))
        blob = _grow(mesh, centre, want, priority, taken)
        order = blob[np.lexsort((blob, priority[blob]))]        # core first
        rank = (np.arange(len(order)) + 0.5) / len(order)
        level = max_passes - np.floor(max_passes * np.sqrt(rank)).astype(np.int64)
        passes[order] = np.clip(level, 1, max_passes)
        blob_id[order] = len(centres) - 1
        taken[order] = True
        if len(order) < want:
            queue.insert(0, want - len(order))
    return passes, blob_id


def stain_stats(mesh: PartMesh, passes: np.ndarray) -> dict:
    """Summary of a stain map: face count, area (m^2), faces per pass level, blob count."""
    passes = np.asarray(passes).reshape(-1)
    stained = passes > 0
    return {
        'n_faces': int(stained.sum()),
        'area': float(mesh.face_areas[stained].sum()),
        'faces_per_pass': {int(k): int((passes == k).sum()) for k in np.unique(passes[stained])},
        'n_components': int(count_components(mesh, stained)),
    }


def count_components(mesh: PartMesh, face_mask: np.ndarray) -> int:
    """Number of edge-connected components of the faces where ``face_mask`` (F,) is true."""
    ids = np.flatnonzero(np.asarray(face_mask, bool))
    if len(ids) == 0:
        return 0
    sub = mesh.face_adjacency_matrix[ids][:, ids]
    n, _ = scipy.sparse.csgraph.connected_components(sub, directed=False)
    return int(n)


# --------------------------------------------------------------------------- helpers

def _placed_centres(mesh: PartMesh, centres: ArrayLike | None, n_blobs: int
                    ) -> NDArray[np.float64]:
    """(K, 3) checked placed centres (K = 0 without)."""
    if centres is None:
        return np.zeros((0, 3))
    c = np.asarray(centres, dtype=np.float64)
    if c.size == 0:
        return np.zeros((0, 3))
    if c.ndim != 2 or c.shape[1] != 3 or not np.isfinite(c).all():
        raise ValueError(f'{mesh.name}: stain centres must be a list of [x, y, z] points (m), '
                         f'got shape {c.shape}')
    if len(c) > n_blobs:
        raise ValueError(f'{mesh.name}: {len(c)} stain centres for n_blobs = {n_blobs} '
                         '(at most one per blob)')
    lo, hi = mesh.bounds
    far = np.flatnonzero(np.linalg.norm(np.clip(c, lo, hi) - c, axis=1) > 0.01)
    if far.size:
        raise ValueError(f'{mesh.name}: stain centre {far[0]} = {c[far[0]].tolist()} is more '
                         f'than 1 cm outside the part (bounds {lo.tolist()} .. {hi.tolist()} m)')
    return c


def _nearest_free(mesh: PartMesh, point: NDArray[np.float64], taken: np.ndarray) -> int:
    """The face not yet taken whose centroid is nearest ``point`` (3,)."""
    d = np.linalg.norm(mesh.face_centroids - point, axis=1)
    d[taken] = np.inf
    return int(np.argmin(d))


def _check_int(field: str, value: object, lo: int, hi: int, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f'{name}: stain {field} must be an integer, got {value!r}')
    if not lo <= int(value) <= hi:
        raise ValueError(f'{name}: stain {field} = {value!r} outside [{lo}, {hi}]')


def _blob_sizes(rng: np.random.Generator, n_faces: int, n_blobs: int) -> list[int]:
    """Seeded split of ``n_faces`` into ``n_blobs`` sizes >= 1 (Dirichlet(4) proportions)."""
    share = rng.dirichlet(np.full(n_blobs, 4.0))
    sizes = 1 + np.floor(share * (n_faces - n_blobs)).astype(np.int64)
    sizes[: n_faces - int(sizes.sum())] += 1        # hand out the rounding remainder
    return [int(s) for s in sizes]


def _noise_field(points: np.ndarray, rng: np.random.Generator, scale: float) -> np.ndarray:
    """Smooth seeded noise (N,) at (N, 3) points: sum_k cos(w_k . p + phi_k) / sqrt(K).

    w_k ~ N(0, (NOISE_FREQUENCY / scale)^2) per axis, phi_k ~ U[0, 2 pi); about unit variance.
    """
    w = rng.normal(0.0, NOISE_FREQUENCY / max(scale, 1e-9), size=(N_FOURIER, 3))
    phase = rng.uniform(0.0, 2.0 * math.pi, size=N_FOURIER)
    return np.cos(points @ w.T + phase).sum(axis=1) * math.sqrt(2.0 / N_FOURIER)


def _grow(mesh: PartMesh, centre: int, want: int, priority: np.ndarray,
          taken: np.ndarray) -> np.ndarray:
    """Up to ``want`` free faces grown from ``centre`` over edge adjacency, lowest priority first.

    Best-first growth: the set is connected by construction; ties break on face index.
    """
    indptr, indices = mesh.face_adjacency_matrix.indptr, mesh.face_adjacency_matrix.indices
    seen = taken.copy()
    seen[centre] = True
    heap = [(float(priority[centre]), centre)]
    out: list[int] = []
    while heap and len(out) < want:
        _, f = heapq.heappop(heap)
        out.append(f)
        for g in indices[indptr[f]:indptr[f + 1]]:
            if not seen[g]:
                seen[g] = True
                heapq.heappush(heap, (float(priority[g]), int(g)))
    return np.array(out, dtype=np.int64)


def _boundary_distance(mesh: PartMesh) -> np.ndarray:
    """(F,) distance (metres, along face adjacency) of each face from the boundary (inf: none)."""
    boundary_edges = mesh.edge_face_counts == 1
    on_boundary = np.flatnonzero(boundary_edges[mesh.face_edges].any(axis=1))
    if len(on_boundary) == 0:
        return np.full(mesh.n_faces, np.inf)
    c = mesh.face_centroids
    a = mesh.face_adjacency
    w = np.maximum(np.linalg.norm(c[a[:, 0]] - c[a[:, 1]], axis=1), 1e-12)
    F = mesh.n_faces
    graph = scipy.sparse.csr_matrix((w, (a[:, 0], a[:, 1])), shape=(F, F))
    return np.asarray(dijkstra(graph, directed=False, indices=on_boundary, min_only=True))


def _pick_centre(mesh: PartMesh, rng: np.random.Generator, taken: np.ndarray,
                 centres: list[int], margin: np.ndarray, enough: float) -> int:
    """A free face among random candidates with the largest clearance, capped at ``enough``.

    Clearance = min(distance to the boundary, half the distance to earlier centres), metres;
    candidates come in random order, so among those with clearance >= ``enough`` the first wins.
    """
    free = np.flatnonzero(~taken)
    cand = free[rng.choice(len(free), size=min(N_CANDIDATES, len(free)), replace=False)]
    score = np.minimum(margin[cand], enough)
    if centres:
        c = mesh.face_centroids
        d = np.linalg.norm(c[cand][:, None, :] - c[np.array(centres)][None, :, :], axis=2)
        score = np.minimum(score, 0.5 * d.min(axis=1))
    score = np.nan_to_num(score, posinf=enough)
    return int(cand[np.argmax(score)])
