"""Tool paths in the part frame (§VI): raster lines joined into contact segments, arc-length
splines, tool frames, splitting and the poses of repositioning moves (retreat, transit, approach).

Tool frame (the TCP, ARCHITECTURE §3): z into the surface (the smoothed inward normal), x along
the travel direction of the raster line, y = z x x. The sign of x is kept along a contact segment
(x . sweep >= 0) so the tool does not spin at the snake's turns, and on the short links between
lines x keeps the direction of the line before: the oscillation axis stays on the raster lines.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import BSpline, make_interp_spline
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation, Slerp

from cleaning_cell.core.geometry.mesh import CREASE_COS, PartMesh
from cleaning_cell.core.paths.raster import RasterLine

# --------------------------------------------------------------------------- the surface

class SurfaceProjector:
    """Closest points on a part mesh (open3d raycasting scene), with smooth normals."""

    def __init__(self, mesh: PartMesh):
        self.mesh = mesh
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh.to_open3d()))

    def project(self, points: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
        """Closest mesh points (N, 3), smooth outward normals (N, 3) (the face's corner normals,
        so a point at a crease takes its own side's) and face ids (N,) int64."""
        p = np.asarray(points, float).reshape(-1, 3)
        if len(p) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64)
        res = self.scene.compute_closest_points(o3d.core.Tensor(p.astype(np.float32)))
        face = res['primitive_ids'].numpy().astype(np.int64)
        uv = res['primitive_uvs'].numpy().astype(np.float64)
        tri = self.mesh.faces[face]
        w = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)  # barycentric
        q = np.einsum('nk,nkd->nd', w, self.mesh.vertices[tri])
        n = np.einsum('nk,nkd->nd', w, self.mesh.corner_normals[face])   # crease-aware
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        return q, n, face

    def height(self, points: ArrayLike) -> NDArray[np.float64]:
        """(N,) signed distance, m, of points above the cleaned side (along the face normal)."""
        p = np.asarray(points, float).reshape(-1, 3)
        q, _, face = self.project(p)
        return np.einsum('nd,nd->n', p - q, self.mesh.face_normals[face])


# --------------------------------------------------------------------------- segments

@dataclass
class ContactSegment:
    """A contact path in the part frame: waypoints the tool follows in contact.

    Attributes:
        points: (N, 3) waypoints on the mesh, metres.
        normals: (N, 3) unit outward surface normals (smoothed; tool z = -normal).
        face_ids: (N,) int64 triangle under each waypoint.
        link: (N,) bool, waypoint on a link between two raster lines.
        sweep: (3,) unit sweep direction of the island.
        island: island index within the pass (-1: a dab, a short stroke over one patch whose
            ``reference`` is that patch's normal).
        frames: (N, 4, 4) T_part_tool per waypoint (filled by :func:`finish_segment`).
        reference: (N, 3) unit outward normal the tool tilt is measured against: the mean
            normal under the footprint (filled by :func:`finish_segment`).
    """

    points: NDArray[np.float64]
    normals: NDArray[np.float64]
    face_ids: NDArray[np.int64]
    link: NDArray[np.bool_]
    sweep: NDArray[np.float64]
    island: int = 0
    frames: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 4, 4)))
    reference: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))

    def __len__(self) -> int:
        return len(self.points)

    @property
    def is_dab(self) -> bool:
        """A short stroke over one patch (tilt measured against that patch's normal)."""
        return self.island == -1

    @property
    def arc_length(self) -> NDArray[np.float64]:
        """(N,) cumulative arc length along the waypoints, m (starts at 0)."""
        return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.points, axis=0),
                                                              axis=1))])

    @property
    def length(self) -> float:
        """Segment length, m."""
        return float(self.arc_length[-1])

    def sub(self, i: int, j: int) -> ContactSegment:
        """Waypoints i..j-1 as a new segment (frames and reference kept if present)."""
        frames = self.frames[i:j].copy() if len(self.frames) else self.frames
        ref = self.reference[i:j].copy() if len(self.reference) else self.reference
        return ContactSegment(self.points[i:j].copy(), self.normals[i:j].copy(),
                              self.face_ids[i:j].copy(), self.link[i:j].copy(), self.sweep,
                              self.island, frames, ref)

    def spline(self) -> BSpline:
        """Interpolating spline (degree <= 3) of the points over arc length (scipy)."""
        return fit_arc_length_spline(self.points)[1]


def fit_arc_length_spline(points: ArrayLike) -> tuple[NDArray[np.float64], BSpline]:
    """Arc length s (N,) of the waypoints and a C2 spline p(s) through them (degree min(3, N-1)).

    Consecutive duplicate points are dropped from the fit (s must increase).

    Raises:
        ValueError: fewer than two distinct points.
    """
    p = np.asarray(points, float).reshape(-1, 3)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    keep = np.r_[True, np.diff(s) > 1e-9]
    if keep.sum() < 2:
        raise ValueError(f'a spline needs two distinct points, got {len(p)} point(s) spanning '
                         f'{s[-1]:.3g} m')
    k = int(min(3, keep.sum() - 1))
    return s, make_interp_spline(s[keep], p[keep], k=k)


def smooth_normals(normals: ArrayLike, window: int) -> NDArray[np.float64]:
    """(N, 3) unit normals averaged over a centred window of ``window`` waypoints (shrinking at
    the ends); window 1 returns the normals normalised."""
    n = np.asarray(normals, float).reshape(-1, 3)
    h = max(0, int(window) // 2)
    if h == 0 or len(n) < 2:
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    c = np.vstack([np.zeros((1, 3)), np.cumsum(n, axis=0)])
    idx = np.arange(len(n))
    lo, hi = np.clip(idx - h, 0, len(n)), np.clip(idx + h + 1, 0, len(n))
    out = c[hi] - c[lo]
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def clamp_to_cone(normals: ArrayLike, reference: ArrayLike, max_angle: float
                  ) -> NDArray[np.float64]:
    """Unit normals (N, 3) rotated towards ``reference`` (N, 3) until within ``max_angle`` rad."""
    n = np.asarray(normals, float).reshape(-1, 3)
    r = np.asarray(reference, float).reshape(-1, 3)
    r = r / np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-12)
    cosang = np.clip(np.einsum('nd,nd->n', n, r), -1.0, 1.0)
    ang = np.arccos(cosang)
    out = n.copy()
    bad = ang > max_angle
    if np.any(bad):
        perp = n[bad] - cosang[bad, None] * r[bad]
        pn = np.linalg.norm(perp, axis=1, keepdims=True)
        perp = np.divide(perp, pn, out=np.zeros_like(perp), where=pn > 1e-12)
        out[bad] = np.cos(max_angle) * r[bad] + np.sin(max_angle) * perp
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """[i, j) ranges of the runs of True in a (N,) bool array."""
    d = np.diff(np.r_[False, mask, False].astype(np.int8))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(),
                    strict=True))


def travel_tangents(points: ArrayLike, sweep: ArrayLike, link: ArrayLike | None = None
                    ) -> NDArray[np.float64]:
    """(N, 3) unit travel directions: the derivative of an arc-length spline fitted to each run
    of line waypoints (so a line's end does not see the turn to the next line), signed along
    ``sweep``; link waypoints take the direction of the line waypoint before them."""
    p = np.asarray(points, float).reshape(-1, 3)
    sw = np.asarray(sweep, float).reshape(3)
    lk = np.zeros(len(p), bool) if link is None else np.asarray(link, bool).reshape(-1)
    t = np.broadcast_to(sw, p.shape).copy()
    for i, j in _runs(~lk):
        if j - i < 2:
            continue
        try:
            s, spl = fit_arc_length_spline(p[i:j])
        except ValueError:
            continue
        t[i:j] = spl.derivative()(s)
    t = np.where(np.einsum('nd,d->n', t, sw)[:, None] < 0, -t, t)
    if lk.any() and not lk.all():
        idx = np.maximum.accumulate(np.where(~lk, np.arange(len(p)), -1))
        idx[idx < 0] = int(np.flatnonzero(~lk)[0])          # links before the first line
        t = t[idx]
    return t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)


def tool_frames(points: ArrayLike, normals: ArrayLike, sweep: ArrayLike,
                link: ArrayLike | None = None) -> NDArray[np.float64]:
    """(N, 4, 4) T_part_tool: origin at the waypoint, z = -normal, x along travel (see module).

    Args:
        points: (N, 3) waypoints, m; normals: (N, 3) unit outward normals;
        sweep: (3,) the island's sweep direction (fixes the sign of x);
        link: (N,) bool waypoints on links (x held from the previous line waypoint).
    """
    p = np.asarray(points, float).reshape(-1, 3)
    z = -np.asarray(normals, float).reshape(-1, 3)
    z /= np.maximum(np.linalg.norm(z, axis=1, keepdims=True), 1e-12)
    sw = np.asarray(sweep, float).reshape(3)
    t = travel_tangents(p, sw, link)
    x = t - np.einsum('nd,nd->n', t, z)[:, None] * z
    xn = np.linalg.norm(x, axis=1, keepdims=True)
    fallback = sw[None, :] - (z @ sw)[:, None] * z
    x = np.where(xn > 1e-6, x / np.maximum(xn, 1e-12), fallback)
    x /= np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
    y = np.cross(z, x)
    T = np.tile(np.eye(4), (len(p), 1, 1))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = x, y, z, p
    return T


def footprint_normals(mesh: PartMesh, points: ArrayLike, radius: float,
                      centroid_tree: cKDTree | None = None,
                      fallback: ArrayLike | None = None) -> NDArray[np.float64]:
    """(N, 3) unit area-weighted mean outward normal of the faces whose centroid lies within
    ``radius`` of each point: the surface the tool disc sits on. Points with no face in reach
    take ``fallback`` (N, 3) (default: the normal of the nearest face).

    With ``fallback`` (the normals of the faces under the points), only faces on the same side
    as it count (normal within 60 deg of it, ``CREASE_COS``): on a wall thinner than ``radius``
    the faces of its other side lie in reach too, and their opposite normals would cancel the
    mean (a spot just under a 4 mm rim then got a normal 80 deg off its face)."""
    p = np.asarray(points, float).reshape(-1, 3)
    tree = centroid_tree if centroid_tree is not None else cKDTree(mesh.face_centroids)
    pairs = cKDTree(p).sparse_distance_matrix(tree, radius, output_type='ndarray')
    if fallback is not None:
        own = np.asarray(fallback, float).reshape(-1, 3)
        same = (np.einsum('ij,ij->i', mesh.face_normals[pairs['j']], own[pairs['i']])
                >= CREASE_COS)
        pairs = pairs[same]
    acc = np.zeros((len(p), 3))
    w = mesh.face_areas[pairs['j']][:, None] * mesh.face_normals[pairs['j']]
    np.add.at(acc, pairs['i'], w)
    norm = np.linalg.norm(acc, axis=1)
    empty = norm < 1e-12
    if empty.any():
        if fallback is not None:
            acc[empty] = np.asarray(fallback, float).reshape(-1, 3)[empty]
        else:
            _, nearest = tree.query(p[empty])
            acc[empty] = mesh.face_normals[nearest]
        norm = np.linalg.norm(acc, axis=1)
    return acc / np.maximum(norm, 1e-12)[:, None]


def finish_segment(seg: ContactSegment, mesh: PartMesh, normal_window: int,
                   max_tilt: float, footprint_radius: float,
                   centroid_tree: cKDTree | None = None) -> ContactSegment:
    """Set the segment's tool axes and frames (in place; returns the segment).

    The reference normal of a waypoint is the mean normal under the tool footprint
    (:func:`footprint_normals`) kept within ``max_tilt`` rad of the surface normal at the
    waypoint (where the footprint overhangs a rim, the faces beyond the edge tilt the mean);
    the commanded normal is that, averaged over ``normal_window`` waypoints and kept within
    ``max_tilt`` rad of both the reference and the waypoint's surface normal.
    """
    local = seg.normals
    ref = clamp_to_cone(footprint_normals(mesh, seg.points, footprint_radius, centroid_tree,
                                          local), local, max_tilt)
    seg.reference = ref
    seg.normals = clamp_to_cone(clamp_to_cone(smooth_normals(ref, normal_window), ref, max_tilt),
                                local, max_tilt)
    seg.frames = tool_frames(seg.points, seg.normals, seg.sweep, seg.link)
    return seg


def _link_points(projector: SurfaceProjector, a: NDArray, b: NDArray, spacing: float
                 ) -> tuple[NDArray, NDArray, NDArray]:
    """Interior points of the chord a -> b projected on the mesh (about ``spacing`` apart)."""
    n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing - 1e-9)))
    t = np.arange(1, n)[:, None] / n
    return projector.project(a + t * (b - a))


def join_chain(chain: list[RasterLine], projector: SurfaceProjector, target_centroids: NDArray,
               footprint_radius: float, waypoint_spacing: float, max_clean_gap: float,
               link_max: float) -> list[ContactSegment]:
    """Join a boustrophedon chain's lines into contact segments.

    Consecutive lines are linked along the surface (the chord between them projected on the
    mesh) when the link is at most ``link_max`` long and its clean stretch (waypoints whose
    footprint reaches no target centroid) is at most ``max_clean_gap``; otherwise the chain is
    split there and the next segment starts a new contact (a repositioning move in between).
    """
    tree = cKDTree(target_centroids)
    segments: list[ContactSegment] = []
    pts, nrm, fid, lnk = [], [], [], []

    def flush() -> None:
        if pts:
            segments.append(ContactSegment(np.vstack(pts), np.vstack(nrm), np.concatenate(fid),
                                           np.concatenate(lnk), chain[0].sweep,
                                           chain[0].island))
        pts.clear(), nrm.clear(), fid.clear(), lnk.clear()

    for k, line in enumerate(chain):
        if k > 0:
            a, b = pts[-1][-1], line.points[0]
            ok = np.linalg.norm(b - a) <= link_max + 1e-12
            if ok:
                lp, ln, lf = _link_points(projector, a, b, waypoint_spacing)
                if len(lp):
                    d, _ = tree.query(lp, distance_upper_bound=footprint_radius + 1e-9)
                    clean = ~np.isfinite(d)
                    step = np.linalg.norm(b - a) / (len(lp) + 1)
                    ok = _longest_run(clean) * step <= max_clean_gap + 1e-12
            if ok and len(lp):
                pts.append(lp), nrm.append(ln), fid.append(lf)
                lnk.append(np.ones(len(lp), bool))
            elif not ok:
                flush()
        pts.append(line.points), nrm.append(line.normals), fid.append(line.face_ids)
        lnk.append(np.zeros(len(line.points), bool))
    flush()
    for seg in segments:       # drop repeated points where a line starts on the last one's end
        keep = np.r_[True, np.linalg.norm(np.diff(seg.points, axis=0), axis=1) > 1e-9]
        if not keep.all():
            seg.points, seg.normals = seg.points[keep], seg.normals[keep]
            seg.face_ids, seg.link = seg.face_ids[keep], seg.link[keep]
            if len(seg.reference):
                seg.reference = seg.reference[keep]
    return segments


def _longest_run(mask: NDArray[np.bool_]) -> int:
    """Length of the longest run of True in a (N,) bool array."""
    if not mask.any():
        return 0
    padded = np.r_[False, mask, False].astype(np.int8)
    d = np.diff(padded)
    return int((np.flatnonzero(d == -1) - np.flatnonzero(d == 1)).max())


def split_ranges(ok: ArrayLike, break_before: ArrayLike, arc_length: ArrayLike,
                 min_length: float) -> tuple[list[tuple[int, int]], NDArray[np.int64]]:
    """Where to split a segment the arm cannot follow everywhere.

    Args:
        ok: (N,) bool, the arm reaches the waypoint.
        break_before: (N,) bool, a new contact must start at this waypoint (a joint jump).
        arc_length: (N,) m along the segment.
        min_length: m, shorter pieces are dropped.

    Returns:
        (kept pieces as [i, j) index ranges in order, (M,) int64 indices of the waypoints
        not executed: unreachable or in a dropped piece).
    """
    ok = np.asarray(ok, bool).reshape(-1)
    brk = np.asarray(break_before, bool).reshape(-1)
    s = np.asarray(arc_length, float).reshape(-1)
    ranges, dropped, i, n = [], [], 0, len(ok)
    while i < n:
        if not ok[i]:
            dropped.append(i)
            i += 1
            continue
        j = i + 1
        while j < n and ok[j] and not brk[j]:
            j += 1
        if j - i >= 2 and s[j - 1] - s[i] >= min_length - 1e-12:
            ranges.append((i, j))
        else:
            dropped.extend(range(i, j))
        i = j
    return ranges, np.asarray(dropped, np.int64)


# --------------------------------------------------------------------------- repositioning

def lift(T_part_tool: ArrayLike, distance: float) -> NDArray[np.float64]:
    """(4, 4) the tool pose moved ``distance`` m back along its own -z (off the surface)."""
    T = np.array(T_part_tool, float)
    T[:3, 3] -= distance * T[:3, 2]
    return T


def _interpolate_poses(T_a: NDArray, T_b: NDArray, waypoints: NDArray, spacing: float
                       ) -> NDArray[np.float64]:
    """Poses along the polyline ``waypoints`` (K, 3) from T_a to T_b: every corner of the
    polyline, and points at most ``spacing`` m apart on each leg; orientation slerped by arc
    length. First and last are T_a and T_b."""
    seg = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    q = np.concatenate([s[k] + np.arange(max(1, int(np.ceil(seg[k] / spacing - 1e-9))))
                        / max(1, int(np.ceil(seg[k] / spacing - 1e-9))) * seg[k]
                        for k in range(len(seg))] + [[total]])
    k = np.clip(np.searchsorted(s, q, side='right') - 1, 0, len(seg) - 1)
    t = np.where(seg[k] > 0, (q - s[k]) / np.where(seg[k] > 0, seg[k], 1.0), 0.0)
    pos = waypoints[k] + t[:, None] * (waypoints[k + 1] - waypoints[k])
    rots = Rotation.from_matrix(np.stack([T_a[:3, :3], T_b[:3, :3]]))
    frac = q / total if total > 0 else np.zeros_like(q)
    R = Slerp([0.0, 1.0], rots)(frac).as_matrix()
    T = np.tile(np.eye(4), (len(q), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, pos
    T[0], T[-1] = T_a, T_b
    return T


def transit_poses(T_from: ArrayLike, T_to: ArrayLike, clearance: float,
                  projector: SurfaceProjector, spacing: float, max_raise: int = 6
                  ) -> NDArray[np.float64]:
    """Poses (K, 4, 4), part frame, of a repositioning move between two contact poses.

    Retreat along the tool axis by ``clearance``, move to above the next start, approach along
    its axis; the lifted poses are poses n and K - 1 - n, n = ceil(clearance / spacing). If the
    straight move between them would pass closer than half the clearance to the surface (a
    convex bump in between), the middle is raised along the mean normal (doubling up to
    ``max_raise`` times). First pose = T_from, last = T_to.
    """
    Ta, Tb = np.asarray(T_from, float), np.asarray(T_to, float)
    A, B = lift(Ta, clearance), lift(Tb, clearance)
    up = -(Ta[:3, 2] + Tb[:3, 2])
    up = up / np.linalg.norm(up) if np.linalg.norm(up) > 1e-9 else -Ta[:3, 2]
    mid = 0.5 * (A[:3, 3] + B[:3, 3])
    via = [A[:3, 3], B[:3, 3]]
    raise_by = clearance
    for _ in range(max_raise + 1):
        probe = _interpolate_poses(A, B, np.array(via), spacing)[:, :3, 3]
        if projector.height(probe).min() >= 0.5 * clearance:
            break
        via = [A[:3, 3], mid + raise_by * up, B[:3, 3]]
        raise_by *= 2.0
    path = np.vstack([Ta[:3, 3], np.array(via), Tb[:3, 3]])
    return _interpolate_poses(Ta, Tb, path, spacing)


def approach_poses(T_contact: ArrayLike, clearance: float, height: float, spacing: float
                   ) -> NDArray[np.float64]:
    """Poses (K, 4, 4) from ``height`` above a contact pose down its axis, through the pose
    ``clearance`` above it (always one of the poses), to the contact pose."""
    T = np.asarray(T_contact, float)
    top, near = lift(T, max(height, clearance)), lift(T, clearance)
    return _interpolate_poses(top, T, np.vstack([top[:3, 3], near[:3, 3], T[:3, 3]]),
                              spacing)


def retreat_poses(T_contact: ArrayLike, clearance: float, height: float, spacing: float
                  ) -> NDArray[np.float64]:
    """Poses (K, 4, 4) from a contact pose up its axis (through ``clearance``) to ``height``."""
    return approach_poses(T_contact, clearance, height, spacing)[::-1].copy()
