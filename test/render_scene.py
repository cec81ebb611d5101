"""Test helper: render stained-part scenes (RGB, noisy depth, cloud) with PyBullet directly.

Ground truth (the true part pose, per-triangle passes, per-pixel stain level) is returned for
the tests and the benchmark only; perception code never sees it.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pybullet as p
from scipy.spatial import Delaunay

from cleaning_cell.configured import camera_from_config
from cleaning_cell.core.geometry.mesh import PartMesh
from cleaning_cell.core.geometry.transforms import invert, make_transform, to_quat
from cleaning_cell.core.perception.camera_model import (
    CameraModel,
    backproject,
    depth_from_zbuffer,
    opengl_projection_matrix,
    opengl_view_matrix,
)

# Stain colour per number of passes (0 = clean), RGB in [0, 1]: darker with more paint layers.
STAIN_COLOURS = np.array([[0.86, 0.82, 0.74], [0.62, 0.50, 0.38],
                          [0.42, 0.31, 0.22], [0.22, 0.15, 0.10]])
TABLE_COLOUR = (0.45, 0.47, 0.50, 1.0)
CLUTTER_COLOUR = (0.95, 0.55, 0.10, 1.0)   # KUKA orange


@dataclass
class Scene:
    """One rendered frame and its ground truth.

    rgb (H, W, 3) uint8; depth (H, W) float64 metres with noise, NaN = no return; cloud
    (H, W, 3) float32 optical frame; T_world_part / T_camera_part (4, 4) true poses; passes (F,)
    true passes; pixel_passes (H, W) int8 true stain level per pixel (-1 = not the part).
    """

    camera: CameraModel
    rgb: np.ndarray
    depth: np.ndarray
    cloud: np.ndarray
    T_world_part: np.ndarray
    T_camera_part: np.ndarray
    passes: np.ndarray
    pixel_passes: np.ndarray


def make_bowl(radius: float = 0.12, depth: float = 0.06, spacing: float = 0.005,
              tab: bool = True, name: str = 'test_bowl') -> PartMesh:
    """A paraboloid bowl z = depth (r / radius)^2 opening to +z (cleaned side inside, normals
    up), Delaunay-triangulated at ``spacing`` metres; ``tab`` adds a ridged rim tab at +x
    that breaks the rotational symmetry (its slopes make the spin observable to point-to-plane
    ICP; a flat tab would not be)."""
    g = np.arange(-radius - 0.05, radius + 0.05 + spacing, spacing)
    X, Y = np.meshgrid(g, g)
    pts = np.stack([X.ravel(), Y.ravel()], axis=1)
    r = np.linalg.norm(pts, axis=1)
    inside = r < radius - 0.5 * spacing
    n_rim = int(np.ceil(2 * np.pi * radius / spacing))
    th = np.linspace(0.0, 2 * np.pi, n_rim, endpoint=False)
    rim = radius * np.stack([np.cos(th), np.sin(th)], axis=1)
    parts = [pts[inside], rim]
    tab_w, tab_l, tab_ridge = 0.03, 0.035, 0.01

    def in_tab(q: np.ndarray) -> np.ndarray:
        return (np.abs(q[:, 1]) <= tab_w / 2 + 1e-9) & (q[:, 0] > 0) & (
            q[:, 0] <= radius + tab_l + 1e-9) & (
            np.linalg.norm(q, axis=1) >= radius - 1e-9)

    if tab:
        tab_pts = pts[in_tab(pts) & (r > radius + 0.5 * spacing)]
        parts.append(tab_pts)
    xy = np.vstack(parts)
    tri = Delaunay(xy).simplices
    c = xy[tri].mean(axis=1)
    keep = np.linalg.norm(c, axis=1) < radius
    if tab:
        keep |= in_tab(c)
    tri = tri[keep]
    rr = np.minimum(np.linalg.norm(xy, axis=1), radius)
    z = depth * (rr / radius) ** 2
    if tab:   # a ridge along the tab: slopes whose normals point along the spin direction
        on_tab = np.linalg.norm(xy, axis=1) > radius + 1e-9
        ramp = np.clip((np.linalg.norm(xy, axis=1) - radius) / 0.01, 0.0, 1.0)
        z[on_tab] += (ramp * tab_ridge * np.clip(1 - np.abs(xy[:, 1]) / (tab_w / 2), 0, 1)
                      )[on_tab]
    V = np.column_stack([xy, z])
    # counter-clockwise seen from +z (the cleaned side)
    a, b, cc = V[tri[:, 0]], V[tri[:, 1]], V[tri[:, 2]]
    flip = np.cross(b - a, cc - a)[:, 2] < 0
    tri[flip] = tri[flip][:, ::-1]
    used = np.unique(tri)
    remap = np.full(len(V), -1)
    remap[used] = np.arange(len(used))
    return PartMesh(V[used], remap[tri], name)


def blob_stain(mesh: PartMesh, seed: int, n_blobs: int = 3, radius: float = 0.04,
               region: np.ndarray | None = None) -> np.ndarray:
    """(F,) int8 passes 0..3: ``n_blobs`` nested discs (3 at the centre, 1 at the edge) around
    random face centroids (optionally drawn from the faces in ``region``, a (F,) bool mask)."""
    rng = np.random.default_rng(seed)
    cent = mesh.face_centroids
    pool = np.flatnonzero(region) if region is not None else np.arange(mesh.n_faces)
    passes = np.zeros(mesh.n_faces, np.int8)
    for centre in cent[rng.choice(pool, n_blobs, replace=False)]:
        d = np.linalg.norm(cent - centre, axis=1) / (radius * rng.uniform(0.7, 1.3))
        level = np.select([d < 0.35, d < 0.7, d < 1.0], [3, 2, 1], 0).astype(np.int8)
        passes = np.maximum(passes, level)
    return passes


def scene_part() -> PartMesh:
    """The part the tests use: the small asymmetric bowl (fast, known geometry)."""
    return make_bowl()


def facing_pose(camera: CameraModel, position: Sequence[float], tilt_deg: float = 0.0,
                tilt_dir: float = 0.0, spin: float = 0.0) -> np.ndarray:
    """T_world_part with the part's +z (the cleaned side) pointing at the camera, tilted by
    ``tilt_deg`` about an axis at angle ``tilt_dir`` in the image plane, spun by ``spin`` (rad)
    about its own z."""
    pos = np.asarray(position, float)
    z = camera.T_world_camera[:3, 3] - pos
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = pos
    axis = np.array([np.cos(tilt_dir), np.sin(tilt_dir), 0.0])
    from scipy.spatial.transform import Rotation  # noqa: PLC0415

    R_tilt = Rotation.from_rotvec(np.radians(tilt_deg) * axis).as_matrix()
    R_spin = Rotation.from_rotvec([0.0, 0.0, spin]).as_matrix()
    T[:3, :3] = T[:3, :3] @ R_tilt @ R_spin
    return T


def random_part_pose(rng: np.random.Generator, camera: CameraModel,
                     centre: Sequence[float] = (0.0, 0.0, 0.45), spread: float = 0.08,
                     max_tilt_deg: float = 50.0) -> np.ndarray:
    """A random T_world_part in the camera's view: position within ``spread`` (m) of ``centre``,
    cleaned side toward the camera within ``max_tilt_deg``, any spin about the part's axis."""
    pos = np.asarray(centre, float) + rng.uniform(-spread, spread, 3)
    return facing_pose(camera, pos, rng.uniform(0.0, max_tilt_deg), rng.uniform(0, 2 * np.pi),
                       rng.uniform(0, 2 * np.pi))


def arm_clutter(T_world_part: np.ndarray, length: float = 0.25, radius: float = 0.045,
                offset: float = 0.09) -> list[tuple[np.ndarray, tuple[float, float, float]]]:
    """A box standing in for the holding arm's wrist: from ``offset`` behind the part origin
    (along the part's -z) back by ``length``. Returns [(T_world_box, half_extents)]."""
    T = T_world_part @ make_transform((0.0, 0.0, -offset - length / 2))
    return [(T, (radius, radius, length / 2))]


def render_scene(mesh: PartMesh, T_world_part: np.ndarray, passes: np.ndarray,
                 camera: CameraModel | None = None, noise_sigma_at_1m: float = 0.0015,
                 seed: int = 0, clutter: Sequence[tuple[np.ndarray, Sequence[float]]] = (),
                 table: bool = True, colours: np.ndarray = STAIN_COLOURS,
                 light_direction: Sequence[float] = (0.6, 0.2, 1.0),
                 rgb_noise: float = 0.0) -> Scene:
    """Render the part (per-triangle stain colours by passes), the table and clutter boxes from
    ``camera`` with ER_TINY_RENDERER; add depth noise sigma(z) = sigma_at_1m z^2 and Gaussian
    colour noise of ``rgb_noise`` (0..255 units), both seeded."""
    camera = camera if camera is not None else camera_from_config()
    passes = np.asarray(passes).astype(int)
    cid = p.connect(p.DIRECT)
    try:
        level_bodies = {}
        xyz, q = to_quat(T_world_part)
        for k in np.unique(passes):
            faces = mesh.faces[passes == k]
            both = np.vstack([faces, faces[:, ::-1]])          # visible from either side
            rgba = [*colours[k].tolist(), 1.0]
            vs = p.createVisualShape(p.GEOM_MESH, vertices=mesh.vertices.tolist(),
                                     indices=both.reshape(-1).tolist(), rgbaColor=rgba,
                                     physicsClientId=cid)
            body = p.createMultiBody(0, -1, vs, basePosition=xyz.tolist(),
                                     baseOrientation=q.tolist(), physicsClientId=cid)
            level_bodies[body] = int(k)
        if table:
            vs = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.8, 0.8, 0.025],
                                     rgbaColor=TABLE_COLOUR, physicsClientId=cid)
            p.createMultiBody(0, -1, vs, basePosition=[0, 0, -0.025], physicsClientId=cid)
        for T_box, half in clutter:
            bxyz, bq = to_quat(T_box)
            vs = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half),
                                     rgbaColor=CLUTTER_COLOUR, physicsClientId=cid)
            p.createMultiBody(0, -1, vs, basePosition=bxyz.tolist(),
                              baseOrientation=bq.tolist(), physicsClientId=cid)
        W, H = camera.width, camera.height
        _, _, rgba, zbuf, seg = p.getCameraImage(
            W, H, opengl_view_matrix(camera.T_world_camera), opengl_projection_matrix(camera),
            lightDirection=list(light_direction), shadow=0, renderer=p.ER_TINY_RENDERER,
            physicsClientId=cid)
    finally:
        p.disconnect(cid)
    rgb = np.reshape(np.asarray(rgba, np.uint8), (H, W, 4))[..., :3].copy()
    depth = depth_from_zbuffer(np.reshape(zbuf, (H, W)), camera.near, camera.far)
    seg = np.reshape(np.asarray(seg), (H, W))
    pixel_passes = np.full((H, W), -1, np.int8)
    for body, k in level_bodies.items():
        pixel_passes[seg == body] = k
    rng = np.random.default_rng(seed)
    depth = depth + rng.standard_normal(depth.shape) * noise_sigma_at_1m * depth ** 2
    if rgb_noise > 0:
        rgb = np.clip(np.rint(rgb + rng.normal(0.0, rgb_noise, rgb.shape)), 0, 255).astype(
            np.uint8)
    cloud = backproject(camera, depth).astype(np.float32)
    return Scene(camera, rgb, depth, cloud, np.asarray(T_world_part, float),
                 invert(camera.T_world_camera) @ T_world_part, passes.astype(np.int8),
                 pixel_passes)
