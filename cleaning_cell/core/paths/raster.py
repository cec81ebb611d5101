"""Raster paths over a pass's patch set (§VI): parallel-plane slicing, waypoints, raster direction
and boustrophedon (snake) order. Everything here is in the part frame, metres.

A pass's patches are split into islands (face-connected components). Each island is sliced by
equally spaced parallel planes whose normal is perpendicular to the sweep direction and to the
island's mean surface normal; the planes cut the island *and a margin of one footprint radius
around it* (so line ends reach the island's border), and each cut curve is kept only where the
tool footprint touches a target patch (a waypoint is useful iff a target centroid is within the
footprint radius). Runs of useless waypoints longer than ``max_clean_gap`` split a curve into
pieces: the pass does not slide over area that needs no more passes.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from cleaning_cell.core.geometry.mesh import CREASE_COS, PartMesh

DIRECTIONS = ('principal', 'cross', 'fixed')


@dataclass(frozen=True)
class RasterSettings:
    """How a patch set is rastered.

    Attributes:
        line_spacing: m, nominal distance between raster lines: tip diameter x (1 - overlap).
        footprint_radius: m, tool tip radius: a waypoint cleans target centroids within it.
        waypoint_spacing: m, distance between waypoints along a line.
        direction: 'principal' (sweep along the first principal axis of the island's patch
            centroids), 'cross' (along the second: across the principal raster) or 'fixed'
            (sweep along ``fixed_direction``).
        fixed_direction: (3,) sweep direction in the part frame for 'fixed'.
        per_island: pick the direction per island (True) or once for the whole pass (False).
        slope_percentile: the plane spacing is scaled by this (area-weighted) percentile of
            |tangential part of the plane normal| over the island, so that lines stay at most
            ``line_spacing`` apart *on the surface* where it slopes against the planes.
        min_spacing_factor: lower bound of that scale.
        max_clean_gap: m, a run of useless waypoints at most this long stays in contact.
        link_max: m, the farthest a line end may be from the next line's start to be joined to
            it in one snake (longer joins become repositioning moves).
        island_gap: m; target faces whose centroids are closer than this (and whose normals
            are within 60 deg, so the two sides of a thin wall stay apart) belong to one island
            even when no edge joins them: a stain seen as a blob with specks around it is
            rastered as one island, not one per speck (0: face-connected components only).
    """

    line_spacing: float
    footprint_radius: float
    waypoint_spacing: float
    direction: str = 'principal'
    fixed_direction: tuple[float, float, float] = (1.0, 0.0, 0.0)
    per_island: bool = True
    slope_percentile: float = 5.0
    min_spacing_factor: float = 0.5
    max_clean_gap: float = 0.02
    link_max: float = 0.1
    island_gap: float = 0.0

    def __post_init__(self) -> None:
        for name in ('line_spacing', 'footprint_radius', 'waypoint_spacing', 'link_max'):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f'RasterSettings.{name} must be finite and > 0, got {v!r}')
        if not np.isfinite(self.island_gap) or self.island_gap < 0:
            raise ValueError(f'RasterSettings.island_gap must be >= 0, got {self.island_gap!r}')
        if not np.isfinite(self.max_clean_gap) or self.max_clean_gap < 0:
            raise ValueError(f'RasterSettings.max_clean_gap must be >= 0, '
                             f'got {self.max_clean_gap!r}')
        if self.direction not in DIRECTIONS:
            raise ValueError(f'RasterSettings.direction {self.direction!r} not one of '
                             f'{list(DIRECTIONS)}')
        d = np.asarray(self.fixed_direction, float)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) < 1e-9:
            raise ValueError(f'RasterSettings.fixed_direction must be a non-zero 3-vector, got '
                             f'{self.fixed_direction!r}')
        if not 0.0 <= self.slope_percentile <= 100.0:
            raise ValueError(f'RasterSettings.slope_percentile must be in [0, 100], got '
                             f'{self.slope_percentile!r}')
        if not 0.0 < self.min_spacing_factor <= 1.0:
            raise ValueError(f'RasterSettings.min_spacing_factor must be in (0, 1], got '
                             f'{self.min_spacing_factor!r}')


@dataclass
class RasterLine:
    """One piece of a raster line: waypoints along a plane cut, in the part frame.

    Attributes:
        points: (N, 3) float64 waypoints, metres, on the mesh.
        normals: (N, 3) unit outward surface normals (vertex normals interpolated).
        face_ids: (N,) int64 triangle each waypoint lies on.
        island: index of the island (face-connected component) of the pass.
        plane: index of the slicing plane within the island (adjacent planes differ by 1).
        sweep: (3,) unit sweep direction of the island (points run along +-sweep).
    """

    points: NDArray[np.float64]
    normals: NDArray[np.float64]
    face_ids: NDArray[np.int64]
    island: int
    plane: int
    sweep: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))

    @property
    def length(self) -> float:
        """Polyline length, m."""
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())

    def reversed(self) -> RasterLine:
        """The same line traversed the other way."""
        return RasterLine(self.points[::-1].copy(), self.normals[::-1].copy(),
                          self.face_ids[::-1].copy(), self.island, self.plane, self.sweep)


# --------------------------------------------------------------------------- islands, direction

#: cos of the largest angle between the normals of two faces of one island (60 deg): a sharper
#: crease (the rim of a thin wall between its band and its sides) splits the island, since one
#: raster line cannot follow the surface round it with the tool square to it
SAME_SIDE_COS = CREASE_COS


def islands(mesh: PartMesh, face_ids: ArrayLike, gap: float = 0.0
            ) -> list[NDArray[np.int64]]:
    """Connected components of a face set, largest first: faces sharing an edge with normals
    within 60 deg (``SAME_SIDE_COS``), and (with ``gap`` > 0, m) faces whose centroids are
    closer than ``gap`` with normals within 60 deg.

    Returns a list of (k,) sorted int64 id arrays; ties keep the order of their smallest id.
    """
    ids = np.unique(np.asarray(face_ids, dtype=np.int64).reshape(-1))
    if ids.size == 0:
        return []
    if ids.min() < 0 or ids.max() >= mesh.n_faces:
        raise ValueError(f'face ids must be in [0, {mesh.n_faces}) for mesh {mesh.name!r}, got '
                         f'[{int(ids.min())}, {int(ids.max())}]')
    nrm = mesh.face_normals[ids]
    sub = mesh.face_adjacency_matrix[ids][:, ids].tocoo()
    smooth = np.einsum('ij,ij->i', nrm[sub.row], nrm[sub.col]) >= SAME_SIDE_COS
    sub = scipy.sparse.coo_matrix((np.ones(int(smooth.sum())), (sub.row[smooth],
                                                                 sub.col[smooth])),
                                  shape=sub.shape).tocsr()
    if gap > 0 and ids.size > 1:
        pairs = cKDTree(mesh.face_centroids[ids]).query_pairs(gap, output_type='ndarray')
        pairs = pairs[np.einsum('ij,ij->i', nrm[pairs[:, 0]], nrm[pairs[:, 1]])
                      >= SAME_SIDE_COS]
        near = scipy.sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                                       shape=sub.shape)
        sub = sub + near.tocsr()
    n, labels = connected_components(sub, directed=False)
    comps = [ids[labels == k] for k in range(n)]
    comps.sort(key=lambda c: (-len(c), int(c[0])))
    return comps


def _weighted_percentile(values: NDArray, weights: NDArray, q: float) -> float:
    order = np.argsort(values)
    v, w = values[order], weights[order]
    cw = np.cumsum(w)
    if cw[-1] <= 0:
        return float(np.percentile(values, q))
    return float(v[min(np.searchsorted(cw, q / 100.0 * cw[-1]), len(v) - 1)])


def _canonical_sign(v: NDArray) -> NDArray:
    """v with its largest-magnitude component made positive (a deterministic eigenvector sign)."""
    return v if v[np.argmax(np.abs(v))] >= 0 else -v


def raster_direction(mesh: PartMesh, face_ids: ArrayLike, method: str = 'principal',
                     fixed_direction: ArrayLike = (1.0, 0.0, 0.0)
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Sweep direction and slicing-plane normal for a face set.

    The sweep is the first principal axis of the area-weighted face centroids ('principal'), the
    second ('cross') or ``fixed_direction`` ('fixed'), projected perpendicular to the set's mean
    outward normal; the plane normal is sweep x mean normal, so the planes contain the sweep and
    the mean normal.

    Returns:
        (sweep (3,), plane_normal (3,)), both unit, part frame.
    """
    ids = np.asarray(face_ids, dtype=np.int64).reshape(-1)
    if ids.size == 0:
        raise ValueError('raster_direction: empty face set')
    if method not in DIRECTIONS:
        raise ValueError(f'raster direction {method!r} not one of {list(DIRECTIONS)}')
    w = mesh.face_areas[ids]
    w = w / w.sum() if w.sum() > 0 else np.full(len(ids), 1.0 / len(ids))
    c = mesh.face_centroids[ids]
    mean = w @ c
    cov = (c - mean).T @ ((c - mean) * w[:, None])
    evals, evecs = np.linalg.eigh(cov)
    evecs = evecs[:, ::-1]                          # descending variance
    nbar = w @ mesh.face_normals[ids]
    if np.linalg.norm(nbar) < 1e-6:                 # normals cancel out: use the thin axis
        nbar = evecs[:, 2]
    nbar = nbar / np.linalg.norm(nbar)
    if method == 'principal':
        candidates = [_canonical_sign(evecs[:, 0]), _canonical_sign(evecs[:, 1])]
    elif method == 'cross':
        candidates = [_canonical_sign(evecs[:, 1]), _canonical_sign(evecs[:, 0])]
    else:
        d = np.asarray(fixed_direction, float).reshape(3)
        candidates = [d / np.linalg.norm(d), _canonical_sign(evecs[:, 0]),
                      _canonical_sign(evecs[:, 1])]
    for d in candidates:
        sweep = d - (d @ nbar) * nbar
        if np.linalg.norm(sweep) > 1e-3:
            break
    sweep = sweep / np.linalg.norm(sweep)
    normal = np.cross(sweep, nbar)
    return sweep, normal / np.linalg.norm(normal)


# --------------------------------------------------------------------------- slicing

@dataclass
class _Cut:
    """A polyline where one plane cuts a face set: points on mesh edges, faces between them."""

    plane: int
    points: NDArray[np.float64]      # (K, 3)
    normals: NDArray[np.float64]     # (K, 3)
    faces: NDArray[np.int64]         # (K - 1,) face of the segment between points k and k+1


def slice_faces(mesh: PartMesh, face_ids: ArrayLike, plane_normal: ArrayLike,
                offsets: ArrayLike) -> list[_Cut]:
    """Cut a face set with the planes {x : x . plane_normal = offsets[j]} (vectorised).

    A vertex is 'above' a plane when x . n >= c, so every cut face has exactly two crossed
    edges and neighbouring faces agree on the crossing point of their shared edge; the segments
    are chained through those shared edges into polylines (open chains or closed loops, a loop
    repeats its first point at the end).

    Returns the cuts sorted by plane, then by first point along the plane.
    """
    ids = np.asarray(face_ids, dtype=np.int64).reshape(-1)
    n = np.asarray(plane_normal, float).reshape(3)
    c = np.sort(np.asarray(offsets, float).reshape(-1))
    if ids.size == 0 or c.size == 0:
        return []
    F = mesh.faces[ids]
    d = mesh.vertices @ n
    df = d[F]
    j_lo = np.searchsorted(c, df.min(axis=1), side='right')
    j_hi = np.searchsorted(c, df.max(axis=1), side='right') - 1
    counts = np.maximum(j_hi - j_lo + 1, 0)
    total = int(counts.sum())
    if total == 0:
        return []
    rows = np.repeat(np.arange(len(ids)), counts)
    start = np.repeat(np.cumsum(counts) - counts, counts)
    plane = j_lo[rows] + (np.arange(total) - start)
    above = df[rows] >= c[plane][:, None]                       # (K, 3)
    crossed = above != np.roll(above, -1, axis=1)               # side k: vertex k -> k+1
    r, side = np.nonzero(crossed)                               # exactly two per row
    side = side.reshape(-1, 2)
    edge = mesh.face_edges[ids][rows[:, None], side]            # (K, 2) mesh edge ids
    n_edges = len(mesh.edges)
    key = plane[:, None].astype(np.int64) * n_edges + edge      # (K, 2) node keys
    nodes, inv = np.unique(key.reshape(-1), return_inverse=True)
    inv = inv.reshape(-1, 2)
    # node geometry: the crossing point of edge e with plane j
    node_plane = nodes // n_edges
    e = mesh.edges[nodes % n_edges]
    da, db = d[e[:, 0]], d[e[:, 1]]
    t = np.clip((c[node_plane] - da) / (db - da), 0.0, 1.0)[:, None]
    va, vb = mesh.vertices[e[:, 0]], mesh.vertices[e[:, 1]]
    pts = va + t * (vb - va)
    seg_face = ids[rows]
    # node normals: the cut faces' corner normals (smooth within a side, kept apart at a
    # crease) interpolated along the crossed edge, averaged over the node's one or two faces
    cn = mesh.corner_normals[seg_face]                          # (K, 3 corners, 3)
    fv = mesh.faces[seg_face]                                   # (K, 3)
    nrm = np.zeros((len(nodes), 3))
    for j in range(2):
        node = inv[:, j]
        a, b = e[node, 0], e[node, 1]
        ka = np.argmax(fv == a[:, None], axis=1)
        kb = np.argmax(fv == b[:, None], axis=1)
        r_ = np.arange(len(fv))
        np.add.at(nrm, node, cn[r_, ka] * (1.0 - t[node]) + cn[r_, kb] * t[node])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    # chain: each node has at most two segments (a manifold edge has at most two faces)
    n_nodes = len(nodes)
    nbr = np.full((n_nodes, 2), -1, np.int64)
    nbr_seg = np.full((n_nodes, 2), -1, np.int64)
    fill = np.zeros(n_nodes, np.int64)
    for s, (u, v) in enumerate(inv):
        for a, b in ((u, v), (v, u)):
            if fill[a] < 2:
                nbr[a, fill[a]] = b
                nbr_seg[a, fill[a]] = s
                fill[a] += 1
    adj = scipy.sparse.coo_matrix((np.ones(len(inv)), (inv[:, 0], inv[:, 1])),
                                  shape=(n_nodes, n_nodes))
    n_comp, labels = connected_components(adj, directed=False)
    cuts: list[_Cut] = []
    visited_seg = np.zeros(len(inv), bool)
    for comp in range(n_comp):
        members = np.flatnonzero(labels == comp)
        ends = members[fill[members] == 1]
        first = int(ends.min()) if len(ends) else int(members.min())
        order, faces = [first], []
        cur = first
        while True:
            nxt = -1
            for k in range(fill[cur]):
                s = nbr_seg[cur, k]
                if not visited_seg[s]:
                    visited_seg[s] = True
                    nxt = int(nbr[cur, k])
                    faces.append(int(seg_face[s]))
                    break
            if nxt < 0:
                break
            order.append(nxt)
            cur = nxt
        order_a = np.asarray(order)
        cuts.append(_Cut(int(node_plane[first]), pts[order_a], nrm[order_a],
                         np.asarray(faces, np.int64)))
    cuts.sort(key=lambda cut: (cut.plane, tuple(np.round(cut.points[0], 9))))
    return cuts


def resample(points: NDArray, normals: NDArray, faces: NDArray, spacing: float
             ) -> tuple[NDArray, NDArray, NDArray]:
    """Resample a polyline (K, 3) at near-equal arc-length steps of at most ``spacing`` metres.

    ``faces`` (K - 1,) names the face of each polyline segment. Returns points (N, 3) including
    both ends, unit normals (N, 3) interpolated linearly, and the face (N,) each point lies on.
    """
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    length = s[-1]
    if len(points) < 2 or length <= 1e-12:
        f0 = faces[:1] if len(faces) else np.zeros(1, np.int64)
        return points[:1].copy(), normals[:1].copy(), f0.astype(np.int64)
    n_steps = max(1, int(np.ceil(length / spacing - 1e-9)))
    q = np.linspace(0.0, length, n_steps + 1)
    k = np.clip(np.searchsorted(s, q, side='right') - 1, 0, len(seg) - 1)
    t = np.where(seg[k] > 0, (q - s[k]) / np.where(seg[k] > 0, seg[k], 1.0), 0.0)[:, None]
    p = points[k] + t * (points[k + 1] - points[k])
    nr = normals[k] + t * (normals[k + 1] - normals[k])
    nr /= np.maximum(np.linalg.norm(nr, axis=1, keepdims=True), 1e-12)
    return p, nr, faces[k].astype(np.int64)


def _useful_runs(useful: NDArray[np.bool_], s: NDArray, max_gap: float
                 ) -> list[tuple[int, int]]:
    """Index ranges [i, j] (inclusive) from the first to the last useful point of each group of
    useful runs whose gaps (arc length between useful points) are at most ``max_gap``."""
    idx = np.flatnonzero(useful)
    if idx.size == 0:
        return []
    gaps = s[idx[1:]] - s[idx[:-1]]
    breaks = np.flatnonzero((idx[1:] - idx[:-1] > 1) & (gaps > max_gap + 1e-12))
    starts = np.r_[idx[0], idx[breaks + 1]]
    stops = np.r_[idx[breaks], idx[-1]]
    return list(zip(starts.tolist(), stops.tolist(), strict=True))


# --------------------------------------------------------------------------- rastering

@dataclass
class IslandRaster:
    """The raster of one island: its lines and the geometry used to make them.

    ``plane_spacing`` is the base spacing; filler lines sit at offsets between base planes.
    Line ``plane`` keys are on a lattice of ``plane_spacing / 2**refine_levels``.
    """

    island: int
    face_ids: NDArray[np.int64]
    sweep: NDArray[np.float64]
    plane_normal: NDArray[np.float64]
    plane_spacing: float
    refine_levels: int
    lines: list[RasterLine]
    uncovered_ids: NDArray[np.int64]


def _cut_lines(mesh: PartMesh, domain: NDArray, n: NDArray, offsets: NDArray, keys: NDArray,
               target_centroids: NDArray, settings: RasterSettings, island: int,
               sweep: NDArray) -> list[RasterLine]:
    """Cut ``domain`` with planes (offsets, plane keys) and keep the useful pieces."""
    target_tree = cKDTree(target_centroids)
    r = settings.footprint_radius
    order = np.argsort(offsets)
    offsets, keys = offsets[order], keys[order]
    lines = []
    for cut in slice_faces(mesh, domain, n, offsets):
        p, nr, f = resample(cut.points, cut.normals, cut.faces, settings.waypoint_spacing)
        dist, _ = target_tree.query(p, distance_upper_bound=r + 1e-9)
        useful = np.isfinite(dist)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        for i, j in _useful_runs(useful, s, settings.max_clean_gap):
            line = RasterLine(p[i:j + 1].copy(), nr[i:j + 1].copy(), f[i:j + 1].copy(),
                              island, int(keys[cut.plane]), sweep)
            if (line.points[-1] - line.points[0]) @ sweep < 0:
                line = line.reversed()
            lines.append(line)
    return lines


def _not_reached(centroids: NDArray, lines: list[RasterLine], radius: float) -> NDArray:
    """(k,) bool: centroids farther than ``radius`` from every line (sampled at radius / 5)."""
    if not lines:
        return np.ones(len(centroids), bool)
    pts = []
    for ln in lines:
        p = ln.points
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        k = np.maximum(1, np.ceil(seg / (radius / 5.0)).astype(np.int64))
        t = np.concatenate([np.arange(m) / m for m in k]) if len(seg) else np.zeros(0)
        i = np.repeat(np.arange(len(seg)), k)
        pts.append(np.vstack([p[i] + t[:, None] * (p[i + 1] - p[i]), p[-1:]]))
    d, _ = cKDTree(np.vstack(pts)).query(centroids, distance_upper_bound=radius + 1e-9)
    return ~np.isfinite(d)


def raster_island(mesh: PartMesh, island_ids: NDArray[np.int64], settings: RasterSettings,
                  island: int = 0, direction: tuple[NDArray, NDArray] | None = None,
                  centroid_tree: cKDTree | None = None, refine_levels: int = 2) -> IslandRaster:
    """Raster lines over one island of target faces (see the module docstring).

    Base planes are equally spaced (``line_spacing`` times the slope factor) and centred over
    the island; where target centroids are still outside every line's footprint (steep flanks
    where the planes' surface distance exceeds the nominal spacing), filler planes halfway
    between (then a quarter of the way, up to ``refine_levels``) are cut over those spots only.

    Args:
        island_ids: (k,) target face ids of the island.
        direction: (sweep, plane_normal) to use; default from :func:`raster_direction`.
        centroid_tree: a KD-tree over all ``mesh.face_centroids`` (built if not given).
    """
    ids = np.asarray(island_ids, dtype=np.int64)
    sweep, n = direction if direction is not None else raster_direction(
        mesh, ids, settings.direction, settings.fixed_direction)
    tree_all = centroid_tree if centroid_tree is not None else cKDTree(mesh.face_centroids)
    r = settings.footprint_radius
    nt = np.sqrt(np.clip(1.0 - (mesh.face_normals[ids] @ n) ** 2, 0.0, 1.0))
    factor = _weighted_percentile(nt, mesh.face_areas[ids], settings.slope_percentile)
    spacing = settings.line_spacing * float(np.clip(factor, settings.min_spacing_factor, 1.0))
    dv = mesh.vertices[np.unique(mesh.faces[ids])] @ n
    lo, hi = float(dv.min()), float(dv.max())
    n_planes = max(1, int(np.ceil((hi - lo) / spacing - 1e-9)))
    c0 = 0.5 * (lo + hi) - 0.5 * (n_planes - 1) * spacing
    unit = 2 ** refine_levels

    def domain_of(face_ids: NDArray) -> NDArray:
        """The faces to cut: the island's and those within a footprint of them on the same
        side (normals within 60 deg of the near island face's; the other side of a wall
        thinner than the footprint is in reach too)."""
        near = tree_all.query_ball_point(mesh.face_centroids[face_ids],
                                         r + settings.waypoint_spacing)
        own = np.repeat(face_ids, [len(x) for x in near])
        cand = np.concatenate([np.asarray(x, np.int64) for x in near])
        same = (np.einsum('ij,ij->i', mesh.face_normals[cand], mesh.face_normals[own])
                >= SAME_SIDE_COS)
        return np.unique(np.concatenate([face_ids, cand[same]]))

    keys = np.arange(n_planes) * unit
    lines = _cut_lines(mesh, domain_of(ids), n, c0 + keys * spacing / unit, keys,
                       mesh.face_centroids[ids], settings, island, sweep)
    missing = ids[_not_reached(mesh.face_centroids[ids], lines, r)]
    for level in range(1, refine_levels + 1):
        if missing.size == 0:
            break
        step = unit // 2 ** level
        pm = mesh.face_centroids[missing] @ n
        k_lo = int(np.floor((pm.min() - c0) / spacing * unit / step)) - 1
        k_hi = int(np.ceil((pm.max() - c0) / spacing * unit / step)) + 1
        k = np.arange(k_lo, k_hi + 1) * step
        k = k[k % (2 * step) != 0]                     # only the new offsets of this level
        if k.size == 0:
            continue
        lines += _cut_lines(mesh, domain_of(missing), n, c0 + k * spacing / unit, k,
                            mesh.face_centroids[missing], settings, island, sweep)
        missing = missing[_not_reached(mesh.face_centroids[missing], lines, r)]
    lines.sort(key=lambda ln: (ln.plane, float(ln.points[0] @ sweep)))
    return IslandRaster(island, ids, sweep, n, spacing, refine_levels, lines, missing)


def raster_pass(mesh: PartMesh, target_ids: ArrayLike, settings: RasterSettings,
                refine_levels: int = 2) -> list[IslandRaster]:
    """Raster every island of a pass's target faces (largest island first)."""
    comps = islands(mesh, target_ids, settings.island_gap)
    if not comps:
        return []
    tree = cKDTree(mesh.face_centroids)
    shared = None
    if not settings.per_island:
        shared = raster_direction(mesh, np.concatenate(comps), settings.direction,
                                  settings.fixed_direction)
    return [raster_island(mesh, ids, settings, k, shared, tree, refine_levels)
            for k, ids in enumerate(comps)]


# --------------------------------------------------------------------------- ordering

def _interval(line: RasterLine) -> tuple[float, float]:
    u = line.points @ line.sweep
    return float(u.min()), float(u.max())


def boustrophedon(rasters: list[IslandRaster], link_max: float,
                  start: ArrayLike | None = None) -> list[list[RasterLine]]:
    """Order raster lines into snakes (boustrophedon chains), islands one after another.

    Within an island a chain steps to the next plane in its direction (the nearest plane key
    first, so filler lines are taken on the way), entering each next line at the end nearest to
    where the last one finished (so directions alternate), as long as that end is within
    ``link_max``. A new chain starts at a line with no remaining overlapping line on one side
    (a cell boundary), nearest to the current position; islands are visited nearest-first.
    Deterministic.

    Returns:
        Chains, each a list of oriented RasterLines to be joined end to start.
    """
    pos = None if start is None else np.asarray(start, float).reshape(3)
    todo = [r for r in rasters if r.lines]
    chains: list[list[RasterLine]] = []
    while todo:
        if pos is None:
            k = 0
        else:
            k = int(np.argmin([min(np.linalg.norm(ln.points[[0, -1]] - pos, axis=1).min()
                                   for ln in r.lines) for r in todo]))
        raster = todo.pop(k)
        island_chains = _snake_island(raster.lines, link_max, pos, 2 ** raster.refine_levels)
        chains.extend(island_chains)
        pos = island_chains[-1][-1].points[-1]
    return chains


def _snake_island(lines: list[RasterLine], link_max: float, pos: NDArray | None, unit: int
                  ) -> list[list[RasterLine]]:
    """Greedy boustrophedon over one island's lines; ``unit`` plane keys = one base spacing."""
    remaining = list(range(len(lines)))
    spans = [_interval(ln) for ln in lines]

    def overlaps(a: int, b: int) -> bool:
        return spans[a][0] <= spans[b][1] and spans[b][0] <= spans[a][1]

    def is_boundary(i: int) -> bool:
        p = lines[i].plane
        side = [False, False]
        for j in remaining:
            dk = lines[j].plane - p
            if j != i and 0 < abs(dk) <= unit and overlaps(i, j):
                side[dk > 0] = True
        return not all(side)

    chains: list[list[RasterLine]] = []
    while remaining:
        pool = [i for i in remaining if is_boundary(i)] or remaining
        if pos is None:
            first = min(pool, key=lambda i: (lines[i].plane, spans[i][0]))
            line = lines[first]
        else:
            first = min(pool, key=lambda i: (
                np.linalg.norm(lines[i].points[[0, -1]] - pos, axis=1).min(), i))
            line = lines[first]
            if np.linalg.norm(line.points[-1] - pos) < np.linalg.norm(line.points[0] - pos):
                line = line.reversed()
        remaining.remove(first)
        chain = [line]
        direction = 0
        while True:
            end = chain[-1].points[-1]
            plane = chain[-1].plane
            best, best_key, best_rev = -1, (np.inf, np.inf), False
            for i in remaining:
                dk = lines[i].plane - plane
                if dk == 0 or abs(dk) > unit or (direction and np.sign(dk) != direction):
                    continue
                d0 = float(np.linalg.norm(lines[i].points[0] - end))
                d1 = float(np.linalg.norm(lines[i].points[-1] - end))
                d, rev = (d0, False) if d0 <= d1 else (d1, True)
                if d <= link_max and (abs(dk), d) < best_key:
                    best, best_key, best_rev = i, (abs(dk), d), rev
            if best < 0:
                break
            direction = int(np.sign(lines[best].plane - plane))
            remaining.remove(best)
            chain.append(lines[best].reversed() if best_rev else lines[best])
        chains.append(chain)
        pos = chain[-1].points[-1]
    return chains
