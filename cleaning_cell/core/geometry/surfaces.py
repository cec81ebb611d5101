"""The synthetic test parts of the paper (§IX-A) and the demo bowl (§IX-B) as PartMesh.

Part frame: metres, z up, centred in x, y, lowest point at z = 0, cleaned side facing +z (the
outside for the hyperboloid, the inside for the bowls).
"""
from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Sequence

import numpy as np
from scipy.optimize import minimize_scalar

from cleaning_cell.core.geometry.mesh import PartMesh, subdivide_to_area

SYNTHETIC_MAX_FACE_AREA = 1.5e-4   # m^2 (1.5 cm^2, §IX-A)
DEMO_MAX_FACE_AREA = 1.0e-5        # m^2 (10 mm^2, §IX-B)
FILL = 0.92        # structured meshes aim at faces of FILL * max area before subdivision
SCHWEFEL_G_MAX = 418.9829          # max of x sin(sqrt|x|) on [-500, 500], at x = 420.9687

ParamMap = Callable[[np.ndarray, np.ndarray], np.ndarray]


# --------------------------------------------------------------------------- surfaces

def sine_surface(size: float = 1.6, height: float = 0.5, period: float = 0.8,
                 max_face_area: float = SYNTHETIC_MAX_FACE_AREA, name: str = 'sine') -> PartMesh:
    """Sine height field, 1.6 x 1.6 x 0.5 m by default (Fig. 5a).

    z(x, y) = (height / 4) (sin(2 pi x / period) + sin(2 pi y / period)) + height / 2,
    x, y in [-size/2, size/2]; peak to peak ``height`` (0 .. height when the square holds a full
    period). Cleaned side +z.
    """
    _check_positive(name, size=size, height=height, period=period, max_face_area=max_face_area)
    k = 2.0 * math.pi / period

    def profile(t: np.ndarray) -> np.ndarray:
        return 0.25 * height * np.sin(k * t)

    def z(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return profile(x) + profile(y) + 0.5 * height

    return _height_field(z, profile, size, size, max_face_area, name)


def schwefel_surface(size: float = 0.6, height: float = 0.35,
                     max_face_area: float = SYNTHETIC_MAX_FACE_AREA,
                     name: str = 'schwefel') -> PartMesh:
    """Schwefel function surface, 0.6 x 0.6 x 0.35 m by default (Fig. 5b).

    f(X, Y) = 418.9829 d - X sin(sqrt|X|) - Y sin(sqrt|Y|), d = 2, on [-500, 500]^2, whose range
    is [0, 4 * 418.9829]. Scaled: X = 1000 x / size, z = height f / (4 * 418.9829), x, y in
    [-size/2, size/2]; lowest point z = 0 at X = Y = 420.9687. Cleaned side +z.
    """
    _check_positive(name, size=size, height=height, max_face_area=max_face_area)
    scale_x = 1000.0 / size
    scale_z = height / (4.0 * SCHWEFEL_G_MAX)

    def profile(t: np.ndarray) -> np.ndarray:
        X = scale_x * t
        return -scale_z * X * np.sin(np.sqrt(np.abs(X)))

    def z(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return 2.0 * SCHWEFEL_G_MAX * scale_z + profile(x) + profile(y)

    return _height_field(z, profile, size, size, max_face_area, name)


def concave_bowl(diameter: float = 1.2, depth: float = 0.53,
                 max_face_area: float = SYNTHETIC_MAX_FACE_AREA,
                 name: str = 'concave_bowl') -> PartMesh:
    """Paraboloid bowl, 1.2 m diameter x 0.53 m deep by default (Fig. 5c), cleaned inside.

    z = depth (r / R)^2 for r = sqrt(x^2 + y^2) <= R = diameter / 2; bottom at the origin,
    normals point into the bowl (up at the bottom).
    """
    _check_positive(name, diameter=diameter, depth=depth, max_face_area=max_face_area)
    R = 0.5 * diameter

    def param(u: np.ndarray, th: np.ndarray) -> np.ndarray:
        r = R * u
        return _stack(r * np.cos(th), r * np.sin(th), depth * u * u)

    def project(p: np.ndarray) -> np.ndarray:
        return _with_z(p, depth * (p[:, 0] ** 2 + p[:, 1] ** 2) / R ** 2)

    mesh = _ring_mesh(param, FILL * max_face_area, apex=True, name=name)
    return subdivide_to_area(mesh, max_face_area, project=project)


def hyperboloid(diameter: float = 1.2, height: float = 0.412, waist_diameter: float = 0.84,
                max_face_area: float = SYNTHETIC_MAX_FACE_AREA,
                name: str = 'hyperboloid') -> PartMesh:
    """Hyperboloid of one sheet, 1.2 m end diameter x 0.412 m tall by default (Fig. 5d).

    (x^2 + y^2) / a^2 - (z - h/2)^2 / c^2 = 1 for z in [0, h], a = waist_diameter / 2 and
    c = (h/2) / sqrt((R/a)^2 - 1) so that both end circles have radius R = diameter / 2.
    Open at both ends; cleaned outside (normals point away from the axis).
    """
    _check_positive(name, diameter=diameter, height=height, waist_diameter=waist_diameter,
                    max_face_area=max_face_area)
    R, a = 0.5 * diameter, 0.5 * waist_diameter
    if a >= R:
        raise ValueError(f'{name}: waist_diameter {waist_diameter!r} must be less than '
                         f'diameter {diameter!r}')
    c = 0.5 * height / math.sqrt((R / a) ** 2 - 1.0)

    def radius(z: np.ndarray) -> np.ndarray:
        return a * np.sqrt(1.0 + ((z - 0.5 * height) / c) ** 2)

    def param(u: np.ndarray, th: np.ndarray) -> np.ndarray:
        z = height * u
        r = radius(z)
        return _stack(r * np.cos(th), r * np.sin(th), z)

    def project(p: np.ndarray) -> np.ndarray:
        r = np.hypot(p[:, 0], p[:, 1])
        s = radius(p[:, 2]) / np.where(r > 0, r, 1.0)
        return np.stack([p[:, 0] * s, p[:, 1] * s, p[:, 2]], axis=1)

    mesh = _ring_mesh(param, FILL * max_face_area, apex=False, name=name, outward=True)
    return subdivide_to_area(mesh, max_face_area, project=project)


def demo_bowl(semi_axes: tuple[float, float] = (0.2021, 0.1555), depth: float = 0.1394,
              skew: float = 0.15, tilt_deg: float = 5.0, tilt_azimuth_deg: float = 30.0,
              mean_face_area: float = 9.45e-6, max_face_area: float = DEMO_MAX_FACE_AREA,
              name: str = 'demo_bowl') -> PartMesh:
    """The physical test bowl of §IX-B (about 15,644 faces, 1472.8 cm^2, faces < 10 mm^2).

    Shape, chosen with no rigid symmetry so that ICP recovers its full pose: the skewed elliptic
    paraboloid z = depth (X^2 + Y^2) (1 + skew X), X = x / a, Y = y / b, (a, b) = ``semi_axes``
    (ratio 1.3, major axis x; ``skew`` makes the +x end steeper than the -x end: an egg-shaped
    plan), cut by the rim plane z = depth + tan(tilt) (x cos(phi) + y sin(phi)), tilted by
    ``tilt_deg`` towards azimuth phi = ``tilt_azimuth_deg`` (off both axes, so no mirror plane
    either). One sheet: the cleaned inside, normals point into the bowl. Part frame origin at
    the bottom of the bowl (where the holding arm grips it from below), z up along the bowl
    axis. Default size about 400 x 310 mm at the rim, 125 to 165 mm deep; the area matches the
    paper's 1472.8 cm^2 (a single sheet of that area cannot be a 20 cm bowl).

    Meshed as rings of near-equal-area triangles (``mean_face_area``), then subdivided so that
    every face is at most ``max_face_area``.
    """
    a, b = (float(v) for v in semi_axes)
    _check_positive(name, semi_axis_a=a, semi_axis_b=b, depth=depth,
                    mean_face_area=mean_face_area, max_face_area=max_face_area)
    if not 0.0 <= tilt_deg < 45.0:
        raise ValueError(f'{name}: tilt_deg must be in [0, 45), got {tilt_deg!r}')
    if not 0.0 <= skew <= 0.3:
        raise ValueError(f'{name}: skew must be in [0, 0.3], got {skew!r}')
    t = math.tan(math.radians(tilt_deg))
    phi = math.radians(tilt_azimuth_deg)

    def height(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return depth * (X * X + Y * Y) * (1.0 + skew * X)

    def rim_rho(th: np.ndarray) -> np.ndarray:
        """Elliptic radius where the ray at angle th meets the rim plane (Newton, from 1)."""
        c, k = np.cos(th), a * np.cos(th) * math.cos(phi) + b * np.sin(th) * math.sin(phi)
        rho = np.ones_like(th)
        for _ in range(12):                   # quadratic convergence: ~1e-16 after 6
            g = depth * rho ** 2 * (1.0 + skew * rho * c) - depth - t * k * rho
            dg = depth * rho * (2.0 + 3.0 * skew * rho * c) - t * k
            rho = rho - g / dg
        return rho

    def param(u: np.ndarray, th: np.ndarray) -> np.ndarray:
        rho = u * rim_rho(th)                 # rim_rho on theta's own shape, then broadcast
        X, Y = rho * np.cos(th), rho * np.sin(th)
        return _stack(a * X, b * Y, height(X, Y))

    def project(p: np.ndarray) -> np.ndarray:
        return _with_z(p, height(p[:, 0] / a, p[:, 1] / b))

    mesh = _ring_mesh(param, mean_face_area, apex=True, name=name)
    return subdivide_to_area(mesh, max_face_area, project=project)


SURFACES: dict[str, Callable[..., PartMesh]] = {
    'sine': sine_surface,
    'schwefel': schwefel_surface,
    'concave_bowl': concave_bowl,
    'hyperboloid': hyperboloid,
    'demo_bowl': demo_bowl,
}


def make_surface(surface: str, /, **overrides: object) -> PartMesh:
    """Build the named surface (one of :data:`SURFACES`) with keyword overrides of its defaults.

    Raises:
        ValueError: unknown surface name or parameter, or a bad parameter value.
    """
    if surface not in SURFACES:
        raise ValueError(f'unknown surface {surface!r}; known: {", ".join(SURFACES)}')
    fn = SURFACES[surface]
    accepted = list(inspect.signature(fn).parameters)
    unknown = sorted(set(overrides) - set(accepted))
    if unknown:
        raise ValueError(f'surface {surface!r}: unknown parameter(s) {", ".join(unknown)} '
                         f'(accepted: {", ".join(accepted)})')
    if 'semi_axes' in overrides and overrides['semi_axes'] is not None:
        sa = overrides['semi_axes']
        if not isinstance(sa, (list, tuple)) or len(sa) != 2:
            raise ValueError(f'surface {surface!r}: semi_axes must be two numbers, got {sa!r}')
        overrides['semi_axes'] = tuple(sa)
    return fn(**overrides)


# --------------------------------------------------------------------------- meshing helpers

def _check_positive(name: str, **values: object) -> None:
    for key, value in values.items():
        if (isinstance(value, bool) or not isinstance(value, (int, float))
                or not math.isfinite(value) or value <= 0):
            raise ValueError(f'{name}: {key} must be a positive number, got {value!r}')


def _stack(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    x, y, z = np.broadcast_arrays(x, y, z)
    return np.stack([x, y, z], axis=-1)


def _with_z(p: np.ndarray, z: np.ndarray) -> np.ndarray:
    out = np.array(p, dtype=np.float64)
    out[:, 2] = z
    return out


def _arc_length_nodes(profile: Callable[[np.ndarray], np.ndarray], length: float,
                      spacing: float) -> np.ndarray:
    """Abscissae in [-length/2, length/2] equally spaced in arc length of (t, profile(t)).

    Every interior extremum of the profile is a node (the mesh reaches the surface's true
    lowest and highest points); between extrema, nodes are equally spaced in arc length.
    """
    t = np.linspace(-0.5 * length, 0.5 * length, 20001)
    p = profile(t)
    s = np.r_[0.0, np.cumsum(np.hypot(np.diff(t), np.diff(p)))]
    slope = np.diff(p)
    extrema = np.flatnonzero(slope[:-1] * slope[1:] < 0) + 1        # fine-sample indices
    s_ext = []
    for i in extrema:                         # refine each extremum between its neighbours
        sign = 1.0 if p[i] < p[i - 1] else -1.0
        best = minimize_scalar(lambda x, g=sign: g * float(profile(np.array([x]))[0]),
                               bounds=(t[i - 1], t[i + 1]), method='bounded',
                               options={'xatol': 1e-12})
        s_ext.append(np.interp(best.x, t, s))
    breaks = np.r_[0.0, s_ext, s[-1]]
    pieces = [np.linspace(lo, hi, max(1, math.ceil((hi - lo) / spacing)) + 1)[:-1]
              for lo, hi in zip(breaks[:-1], breaks[1:], strict=True)]
    s_nodes = np.r_[np.concatenate(pieces), s[-1]]
    nodes = np.interp(s_nodes, s, t)
    nodes[0], nodes[-1] = -0.5 * length, 0.5 * length
    return nodes


def _height_field(z: Callable[[np.ndarray, np.ndarray], np.ndarray],
                  profile: Callable[[np.ndarray], np.ndarray], size_x: float, size_y: float,
                  max_face_area: float, name: str) -> PartMesh:
    """Grid mesh of a separable-slope height field z(x, y) = c + profile(x) + profile(y).

    Grid lines are equally spaced in arc length of each axis profile, so a cell's area is at
    most spacing^2 (area element sqrt(1 + zx^2 + zy^2) <= sqrt(1 + zx^2) sqrt(1 + zy^2)); each
    cell is cut along its shorter diagonal, then faces are subdivided to ``max_face_area``.
    """
    spacing = math.sqrt(2.0 * FILL * max_face_area)
    xs = _arc_length_nodes(profile, size_x, spacing)
    ys = _arc_length_nodes(profile, size_y, spacing)
    X, Y = np.meshgrid(xs, ys)                     # (ny, nx)
    vertices = np.stack([X.ravel(), Y.ravel(), z(X, Y).ravel()], axis=1)
    idx = np.arange(X.size).reshape(X.shape)
    v00, v10 = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()      # (x0,y0), (x1,y0)
    v11, v01 = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()        # (x1,y1), (x0,y1)
    d_main = np.linalg.norm(vertices[v00] - vertices[v11], axis=1)
    d_anti = np.linalg.norm(vertices[v10] - vertices[v01], axis=1)
    main = (d_main <= d_anti)[:, None]
    t1 = np.where(main, np.stack([v00, v10, v11], 1), np.stack([v00, v10, v01], 1))
    t2 = np.where(main, np.stack([v00, v11, v01], 1), np.stack([v10, v11, v01], 1))
    faces = np.stack([t1, t2], axis=1).reshape(-1, 3)           # CCW seen from +z

    def project(p: np.ndarray) -> np.ndarray:
        return _with_z(p, z(p[:, 0], p[:, 1]))

    return subdivide_to_area(PartMesh(vertices, faces, name), max_face_area, project=project)


def _ring_mesh(param: ParamMap, face_area: float, apex: bool, name: str,
               outward: bool = False) -> PartMesh:
    """Near-equal-area triangulation of a surface given as rings u = const of param(u, theta).

    ``param(u, theta) -> (..., 3)`` for u in [0, 1], theta in [0, 2 pi), periodic in theta; with
    ``apex`` all of u = 0 is one point (a disk), else u = 0 is a boundary circle (a tube). Ring
    levels are equally spaced (about the height of an equilateral triangle of ``face_area``)
    along the mean meridian arc length. On each ring, vertices are placed at equal increments of
    |dP/dtheta| * w(theta) (w = local distance to the neighbouring rings), 2 * face_area per
    vertex, so every triangle (base on one ring, apex on the next) has about ``face_area``.
    Neighbouring rings are zipped by angle. Faces are counter-clockwise seen along +z at the
    apex (disk), or seen from outside the tube if ``outward``.
    """
    n_u, n_t = 401, 720
    u_fine = np.linspace(0.0, 1.0, n_u)
    t_fine = np.linspace(0.0, 2.0 * math.pi, n_t, endpoint=False)
    grid = param(u_fine[:, None], t_fine[None, :])                      # (U, T, 3)
    s = np.concatenate([np.zeros((1, n_t)),
                        np.cumsum(np.linalg.norm(np.diff(grid, axis=0), axis=2), axis=0)])
    s_mean = s.mean(axis=1)
    edge = math.sqrt(4.0 * face_area / math.sqrt(3.0))
    n_rings = max(2, round(s_mean[-1] / (0.5 * math.sqrt(3.0) * edge)))
    levels = np.interp(np.linspace(0.0, s_mean[-1], n_rings + 1), s_mean, u_fine)
    levels[0], levels[-1] = 0.0, 1.0
    # arc length of each ring level along every fine meridian: (n_rings + 1, T)
    pos = levels * (n_u - 1)
    j0 = np.minimum(pos.astype(np.int64), n_u - 2)
    frac = (pos - j0)[:, None]
    s_rings = (1.0 - frac) * s[j0] + frac * s[j0 + 1]

    first = 1 if apex else 0
    rings: list[np.ndarray] = []
    vertices = [param(np.zeros(1), np.zeros(1)).reshape(1, 3)] if apex else []
    count = 1 if apex else 0
    for i in range(first, n_rings + 1):
        lo, hi = max(i - 1, 0), min(i + 1, n_rings)
        width = (s_rings[hi] - s_rings[lo]) / (hi - lo)                 # (T,) band width
        pts = param(np.full(n_t, levels[i]), t_fine)                     # (T, 3)
        dtheta = 2.0 * math.pi / n_t
        speed = np.linalg.norm(np.roll(pts, -1, axis=0) - np.roll(pts, 1, axis=0),
                               axis=1) / (2.0 * dtheta)
        density = speed * width                                          # area per radian
        cum = np.r_[0.0, np.cumsum(0.5 * (density + np.roll(density, -1)) * dtheta)]
        n_pts = max(5 if i == first else 3, round(cum[-1] / (2.0 * face_area)))
        targets = (np.arange(n_pts) + 0.5 * (i % 2)) * cum[-1] / n_pts
        theta = np.interp(targets, cum, np.r_[t_fine, 2.0 * math.pi])
        vertices.append(param(np.full(n_pts, levels[i]), theta))
        rings.append(np.stack([np.arange(count, count + n_pts), theta], axis=1))
        count += n_pts
    faces = []
    if apex:
        ids = rings[0][:, 0].astype(np.int64)
        faces.append(np.stack([np.zeros_like(ids), ids, np.roll(ids, -1)], axis=1))
    for inner, outer in zip(rings[:-1], rings[1:], strict=True):
        faces.append(_zip_rings(inner, outer))
    f = np.concatenate(faces)
    if outward:
        f = f[:, ::-1]
    return PartMesh(np.concatenate(vertices), f, name)


def _zip_rings(inner: np.ndarray, outer: np.ndarray) -> np.ndarray:
    """Triangles of the band between two rings, each (n, 2) [vertex id, theta] sorted by theta.

    Walks both rings once, always advancing the ring whose next vertex comes first in angle;
    faces are counter-clockwise with theta increasing counter-clockwise and inner -> outer.
    """
    ia, ta = inner[:, 0].astype(np.int64), inner[:, 1]
    ib, tb = outer[:, 0].astype(np.int64), outer[:, 1]
    na, nb = len(ia), len(ib)
    # angle of the next vertex after each step, unwrapped past 2 pi
    next_a = np.r_[ta[1:], ta[0] + 2.0 * math.pi]
    next_b = np.r_[tb[1:], tb[0] + 2.0 * math.pi]
    events = np.r_[next_a, next_b]
    is_a = np.r_[np.ones(na, bool), np.zeros(nb, bool)]
    order = np.lexsort((~is_a, events))
    is_a = is_a[order]
    p = np.r_[0, np.cumsum(is_a)[:-1]]          # inner position before each step
    q = np.r_[0, np.cumsum(~is_a)[:-1]]         # outer position before each step
    a0, a1 = ia[p % na], ia[(p + 1) % na]
    b0, b1 = ib[q % nb], ib[(q + 1) % nb]
    return np.where(is_a[:, None], np.stack([a0, b0, a1], 1), np.stack([a0, b0, b1], 1))


# --------------------------------------------------------------------------- closed shells

def demo_bowl_shell(thickness: float = 0.004, semi_axes: tuple[float, float] = (0.2021, 0.1555),
                    depth: float = 0.1394, skew: float = 0.15, tilt_deg: float = 5.0,
                    tilt_azimuth_deg: float = 30.0, mean_face_area: float = 9.45e-6,
                    max_face_area: float = DEMO_MAX_FACE_AREA,
                    name: str = 'demo_bowl_shell') -> PartMesh:
    """The demo bowl with a wall ``thickness`` (m): a closed shell, cleanable inside and out.

    Faces, in order: the inside, exactly :func:`demo_bowl` with the same parameters (same
    vertices and faces, indices 0 .. F_in - 1, normals into the bowl); the outside, the inside's
    vertices moved ``thickness`` along minus their vertex normals, winding reversed (normals
    out of the material); the rim band joining the two rim loops (normals out of the wall).
    The outer sheet and the band are then subdivided (midpoint splits, no projection) until
    every face is at most ``max_face_area``; the inside faces are never split (their longest
    sides are not shared with a face that is split), so they keep their indices. Part frame as
    for the demo bowl: origin at the inside bottom, the outside bottom at z = -thickness.
    Closed (every edge in two faces) and consistently oriented.
    """
    _check_positive(name, thickness=thickness, max_face_area=max_face_area)
    if thickness > 0.03:
        raise ValueError(f'{name}: thickness must be at most 0.03 m, got {thickness!r}')
    inner = demo_bowl(semi_axes=semi_axes, depth=depth, skew=skew, tilt_deg=tilt_deg,
                      tilt_azimuth_deg=tilt_azimuth_deg, mean_face_area=mean_face_area,
                      max_face_area=max_face_area, name=name)
    v, f = inner.vertices, inner.faces
    n = len(v)
    loop = _boundary_loop(f)                 # rim vertices in the winding of the inside faces
    a, b = loop, np.roll(loop, -1)
    band = np.concatenate([np.stack([b, a, a + n], 1), np.stack([b, a + n, b + n], 1)])
    shell = PartMesh(np.concatenate([v, v - thickness * inner.vertex_normals]),
                     np.concatenate([f, f[:, ::-1] + n, band]), name)
    out = subdivide_to_area(shell, max_face_area)
    if not np.array_equal(out.faces[: len(f)], f):     # guard of the index promise above
        raise ValueError(f'{name}: subdivision split inside faces; use a smaller thickness')
    return out


def _boundary_loop(faces: np.ndarray) -> np.ndarray:
    """Vertex ids of the single boundary loop of a disk mesh, following the face winding."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    _, inv, count = np.unique(np.sort(e, axis=1), axis=0, return_inverse=True,
                              return_counts=True)
    directed = e[count[inv.reshape(-1)] == 1]
    nxt = dict(zip(directed[:, 0].tolist(), directed[:, 1].tolist(), strict=True))
    loop = [int(directed[0, 0])]
    while nxt[loop[-1]] != loop[0]:
        loop.append(nxt[loop[-1]])
        if len(loop) > len(directed):
            raise ValueError('the mesh boundary is not a single loop')
    if len(loop) != len(directed):
        raise ValueError('the mesh boundary is not a single loop')
    return np.array(loop, dtype=np.int64)


SURFACES['demo_bowl_shell'] = demo_bowl_shell


# --------------------------------------------------------------------------- more cell parts

def saddle_panel(size: tuple[float, float] = (0.36, 0.27), rise: float = 0.03,
                 sag: float = 0.025, skew: float = 0.2,
                 bosses: Sequence[Sequence[float]] = (),
                 max_face_area: float = DEMO_MAX_FACE_AREA,
                 name: str = 'saddle_panel') -> PartMesh:
    """A shallow saddle-shaped panel that fits between the arms, cleaned on its upper side.

    z = rise X^2 (1 + skew X) - sag Y^2, X = 2 x / Lx, Y = 2 y / Ly in [-1, 1], (Lx, Ly) =
    ``size``: the ends at x = +-Lx/2 curl up (the +x end higher, by ``skew``: no rigid symmetry,
    so ICP recovers the full pose), the sides at y = +-Ly/2 curl down. ``bosses``: locating
    features [x, y, height, radius] (m) added as smooth bumps h exp(-r^2 / (2 radius^2)): a
    shallow saddle alone is nearly invariant to a slide along y combined with a roll about x
    (its y section is close to a circular arc), which point-to-plane ICP cannot see; a boss
    off the centre line pins that slide (the test coupon has two). Part frame origin at the
    saddle point (panel centre, where the holding arm grips it from below), z up; normals +z.
    Meshed on a uniform grid (each cell cut along its shorter diagonal, faces of about 0.92 x
    ``max_face_area``), then subdivided onto the surface until every face is at most
    ``max_face_area``.
    """
    lx, ly = (float(v) for v in size)
    _check_positive(name, size_x=lx, size_y=ly, rise=rise, sag=sag,
                    max_face_area=max_face_area)
    if not 0.0 <= skew <= 0.5:
        raise ValueError(f'{name}: skew must be in [0, 0.5], got {skew!r}')
    boss = []
    for k, b in enumerate(bosses or ()):
        if (not isinstance(b, (list, tuple)) or len(b) != 4
                or not all(isinstance(v, (int, float)) and np.isfinite(v) for v in b)
                or b[3] <= 0 or abs(b[2]) > 0.05 or abs(b[0]) > 0.5 * lx
                or abs(b[1]) > 0.5 * ly):
            raise ValueError(f'{name}: bosses[{k}] must be [x, y, height, radius] inside the '
                             f'panel, |height| <= 0.05 m, radius > 0; got {b!r}')
        boss.append(tuple(float(v) for v in b))

    def z(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        X, Y = 2.0 * x / lx, 2.0 * y / ly
        out = rise * X * X * (1.0 + skew * X) - sag * Y * Y
        for bx, by, h, r in boss:
            out = out + h * np.exp(-((x - bx) ** 2 + (y - by) ** 2) / (2.0 * r * r))
        return out

    return _grid_height_field(z, lx, ly, max_face_area, name)


def elliptic_dome(semi_axes: tuple[float, float] = (0.18, 0.14), height: float = 0.09,
                  skew: float = 0.15, mean_face_area: float = 9.45e-6,
                  max_face_area: float = DEMO_MAX_FACE_AREA,
                  name: str = 'elliptic_dome') -> PartMesh:
    """A skewed elliptic dome (a cover, cleaned outside) that fits between the arms.

    z = height (1 - X^2 - Y^2) (1 + skew X), X = x / a, Y = y / b, (a, b) = ``semi_axes``, over
    the elliptic base X^2 + Y^2 <= 1 (the base rim lies in z = 0); ``skew`` makes the +x side
    taller and steeper (no rigid symmetry). Part frame origin at the centre of the base (the
    holding arm grips the dome from below), z up; normals point out of the dome (up at the top).
    Meshed as rings of near-equal-area triangles (``mean_face_area``), then subdivided onto the
    surface until every face is at most ``max_face_area``.
    """
    a, b = (float(v) for v in semi_axes)
    _check_positive(name, semi_axis_a=a, semi_axis_b=b, height=height,
                    mean_face_area=mean_face_area, max_face_area=max_face_area)
    if not 0.0 <= skew <= 0.3:
        raise ValueError(f'{name}: skew must be in [0, 0.3], got {skew!r}')

    def zf(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return height * (1.0 - X * X - Y * Y) * (1.0 + skew * X)

    def param(u: np.ndarray, th: np.ndarray) -> np.ndarray:
        X, Y = u * np.cos(th), u * np.sin(th)
        return _stack(a * X, b * Y, zf(X, Y))

    def project(p: np.ndarray) -> np.ndarray:
        return _with_z(p, zf(p[:, 0] / a, p[:, 1] / b))

    mesh = _ring_mesh(param, mean_face_area, apex=True, name=name)
    return subdivide_to_area(mesh, max_face_area, project=project)


def _grid_height_field(z: Callable[[np.ndarray, np.ndarray], np.ndarray], size_x: float,
                       size_y: float, max_face_area: float, name: str) -> PartMesh:
    """Uniform-grid mesh of a height field z(x, y) on [-sx/2, sx/2] x [-sy/2, sy/2], normals +z.

    The grid step h makes a cell's two triangles about FILL * max_face_area each where the
    surface is steepest (area element sqrt(1 + zx^2 + zy^2) sampled on a fine grid); then faces
    are subdivided onto the surface to ``max_face_area``.
    """
    fx = np.linspace(-0.5 * size_x, 0.5 * size_x, 401)
    fy = np.linspace(-0.5 * size_y, 0.5 * size_y, 401)
    FX, FY = np.meshgrid(fx, fy)
    zz = z(FX, FY)
    zy_, zx_ = np.gradient(zz, fy, fx)
    stretch = float(np.sqrt(1.0 + zx_ ** 2 + zy_ ** 2).max())
    step = math.sqrt(2.0 * FILL * max_face_area / stretch)
    xs = np.linspace(-0.5 * size_x, 0.5 * size_x, max(2, math.ceil(size_x / step)) + 1)
    ys = np.linspace(-0.5 * size_y, 0.5 * size_y, max(2, math.ceil(size_y / step)) + 1)
    X, Y = np.meshgrid(xs, ys)
    vertices = np.stack([X.ravel(), Y.ravel(), z(X, Y).ravel()], axis=1)
    idx = np.arange(X.size).reshape(X.shape)
    v00, v10 = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    v11, v01 = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    d_main = np.linalg.norm(vertices[v00] - vertices[v11], axis=1)
    d_anti = np.linalg.norm(vertices[v10] - vertices[v01], axis=1)
    main = (d_main <= d_anti)[:, None]
    t1 = np.where(main, np.stack([v00, v10, v11], 1), np.stack([v00, v10, v01], 1))
    t2 = np.where(main, np.stack([v00, v11, v01], 1), np.stack([v10, v11, v01], 1))
    faces = np.stack([t1, t2], axis=1).reshape(-1, 3)

    def project(p: np.ndarray) -> np.ndarray:
        return _with_z(p, z(p[:, 0], p[:, 1]))

    return subdivide_to_area(PartMesh(vertices, faces, name), max_face_area, project=project)


SURFACES['saddle_panel'] = saddle_panel
SURFACES['elliptic_dome'] = elliptic_dome
