"""Passes per triangle: the mesh projected into the image (ray casting), a visibility test
against the observed depth and a viewing-angle limit, majority vote per triangle, view fusion.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.geometry.mesh import PartMesh
from cleaning_cell.core.geometry.transforms import apply, invert, rotate
from cleaning_cell.core.perception.camera_model import CameraModel, depth_noise_sigma, project
from cleaning_cell.core.perception.stain_segmentation import (
    Segmentation,
    SegmentationParams,
    segment_stain,
)

Mat4 = NDArray[np.float64]


class MeshProjector:
    """Ray casts a part mesh (open3d RaycastingScene, built once) from a pinhole camera."""

    def __init__(self, mesh: PartMesh):
        self.mesh = mesh
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.t.geometry.TriangleMesh(
            o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
            o3d.core.Tensor(np.asarray(mesh.faces, np.int32))))

    def render(self, T_camera_part: ArrayLike, camera: CameraModel, step: int = 1
               ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Depth (H', W') metres along the optical axis (inf = the part is not there) and
        triangle id (H', W') (-1 = none) at every ``step``-th pixel, part at T_camera_part."""
        h = (camera.height + step - 1) // step
        w = (camera.width + step - 1) // step
        vv, uu = np.mgrid[0:h, 0:w]
        dirs = np.stack([(uu * step - camera.cx) / camera.fx,
                         (vv * step - camera.cy) / camera.fy, np.ones(uu.shape)], axis=-1)
        T_part_cam = invert(np.asarray(T_camera_part, float))
        origin = np.broadcast_to(T_part_cam[:3, 3], dirs.shape)
        rays = np.concatenate([origin, dirs @ T_part_cam[:3, :3].T], axis=-1)
        ans = self._scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
        depth = ans['t_hit'].numpy().astype(np.float64)   # rays have z = 1: t is the depth
        ids = ans['primitive_ids'].numpy().astype(np.int64)
        miss = ~np.isfinite(depth)
        depth[miss] = np.inf
        ids[miss] = -1
        return depth, ids


@dataclass(frozen=True)
class VisibilityParams:
    """Visibility test: depth agreement within max(min_tolerance, k_sigma * sigma(z)) + margin
    (metres) and the view ray within ``max_view_angle_deg`` of the triangle normal."""

    sigma_at_1m: float = 0.0015
    k_sigma: float = 3.0
    min_tolerance: float = 0.004
    pose_margin: float = 0.003
    max_view_angle_deg: float = 75.0

@dataclass
class PartView:
    """The part as the camera sees it in one frame (all (H, W)).

    triangle_ids: int64, -1 off the part; visible: bool, pixels passing the visibility test;
    cos_view: float, cosine between the view ray and the triangle normal (either side);
    normals: (H, W, 3) unit triangle normals in the camera frame turned to face the camera
    (zero off the part).
    """

    triangle_ids: NDArray[np.int64]
    depth: NDArray[np.float64]
    visible: NDArray[np.bool_]
    cos_view: NDArray[np.float64]
    normals: NDArray[np.float64]


def view_part(projector: MeshProjector, T_camera_part: ArrayLike, camera: CameraModel,
              observed_depth: ArrayLike, params: VisibilityParams = VisibilityParams()
              ) -> PartView:
    """Project the part and test each pixel: the observed depth (H, W) (metres, NaN/inf = no
    return) must agree with the model depth (not occluded by an arm, not a pose error), and the
    surface must not be seen too obliquely."""
    T = np.asarray(T_camera_part, float)
    depth, ids = projector.render(T, camera)
    obs = np.asarray(observed_depth, float)
    if obs.shape != depth.shape:
        raise ValueError(f'observed depth: expected {depth.shape}, got {obs.shape}')
    normals_cam = rotate(T, projector.mesh.face_normals)
    v, u = np.mgrid[0:camera.height, 0:camera.width]
    ray = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy,
                    np.ones(u.shape)], axis=-1)
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
    on = ids >= 0
    cos_view = np.zeros(depth.shape)
    normals = np.zeros(depth.shape + (3,))
    n_on = normals_cam[ids[on]]
    dots = np.einsum('ij,ij->i', ray[on], n_on)
    cos_view[on] = np.abs(dots)
    normals[on] = n_on * np.where(dots > 0, -1.0, 1.0)[:, None]
    tol = np.maximum(params.min_tolerance,
                     params.k_sigma * depth_noise_sigma(np.where(on, depth, 0.0),
                                                        params.sigma_at_1m)) + params.pose_margin
    with np.errstate(invalid='ignore'):
        agree = np.abs(np.where(np.isfinite(obs), obs, np.inf) - depth) < tol
    visible = on & agree & (cos_view >= np.cos(np.radians(params.max_view_angle_deg)))
    return PartView(ids, depth, visible, cos_view, normals)


@dataclass
class TriangleObservation:
    """Per-triangle evidence from one or more views.

    votes: (F, N_c) float, pixels of each triangle labelled with each number of passes;
    observed: (F,) bool, the triangle passed the visibility test in some view.
    """

    votes: NDArray[np.float64]
    observed: NDArray[np.bool_]


def observe_triangles(view: PartView, pixel_passes: ArrayLike, n_faces: int, n_levels: int,
                      centroid_uv: ArrayLike | None = None,
                      centroid_depth: ArrayLike | None = None,
                      centroid_tolerance: float = 0.004) -> TriangleObservation:
    """Votes per triangle from a labelled image.

    Each visible pixel votes for its triangle with its label (``pixel_passes`` (H, W) int,
    0..n_levels-1, -1 = unlabelled). A triangle too small to own a pixel centre votes with the
    label of the pixel its centroid falls in, if that pixel is visible and shows the same
    surface: its model depth there is within ``centroid_tolerance`` (m) of the centroid's
    (``centroid_uv`` (F, 2) pixels, ``centroid_depth`` (F,) metres, from :func:`centroid_pixels`).
    """
    labels = np.asarray(pixel_passes)
    ids = view.triangle_ids
    use = view.visible & (labels >= 0)
    key = ids[use] * n_levels + labels[use].astype(np.int64)
    votes = np.bincount(key, minlength=n_faces * n_levels).astype(float)
    votes = votes.reshape(n_faces, n_levels)
    if centroid_uv is not None and centroid_depth is not None:
        uv = np.asarray(centroid_uv, float)
        zc = np.asarray(centroid_depth, float)
        none = votes.sum(axis=1) == 0
        ok = none & np.isfinite(uv).all(axis=1)
        ui = np.full(n_faces, -1)
        vi = np.full(n_faces, -1)
        ui[ok] = np.round(uv[ok, 0]).astype(int)
        vi[ok] = np.round(uv[ok, 1]).astype(int)
        H, W = ids.shape
        ok &= (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
        f = np.flatnonzero(ok)
        pv, pu = vi[f], ui[f]
        good = use[pv, pu] & (np.abs(view.depth[pv, pu] - zc[f]) < centroid_tolerance)
        f, pv, pu = f[good], pv[good], pu[good]
        votes[f, labels[pv, pu].astype(np.int64)] += 1.0
    return TriangleObservation(votes, votes.sum(axis=1) > 0)


def centroid_pixels(mesh: PartMesh, T_camera_part: ArrayLike, camera: CameraModel
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pixel (F, 2) and depth (F,) metres of every face centroid, part at T_camera_part."""
    return project(camera, apply(T_camera_part, mesh.face_centroids))


def fuse_observations(observations: list[TriangleObservation]) -> TriangleObservation:
    """Several views of the same stain (no cleaning in between): votes add up."""
    if not observations:
        raise ValueError('fuse_observations: no observations given')
    shapes = {o.votes.shape for o in observations}
    if len(shapes) != 1:
        raise ValueError(f'fuse_observations: vote tables differ in shape: {sorted(shapes)}')
    votes = np.sum([o.votes for o in observations], axis=0)
    observed = np.any([o.observed for o in observations], axis=0)
    return TriangleObservation(votes, observed)


@dataclass
class StainEstimate:
    """passes (F,) int8 needed per triangle; observed (F,) bool, seen in the latest
    observation (unobserved triangles keep their previous estimate)."""

    passes: NDArray[np.int8]
    observed: NDArray[np.bool_]


def update_passes(previous: ArrayLike | None, observation: TriangleObservation
                  ) -> StainEstimate:
    """New per-triangle passes: the majority label where observed, else the previous value
    (``previous`` (F,) int, or None = 0 passes)."""
    F = observation.votes.shape[0]
    prev = np.zeros(F, np.int8) if previous is None else np.asarray(previous).astype(np.int8)
    if prev.shape != (F,):
        raise ValueError(f'previous passes: expected ({F},), got {prev.shape}')
    passes = prev.copy()
    obs = observation.observed
    passes[obs] = np.argmax(observation.votes[obs], axis=1).astype(np.int8)
    return StainEstimate(passes, obs.copy())


@dataclass
class FrameStain:
    """What one frame says about the stain: the new estimate, this view's evidence, the pixel
    segmentation and the part's view (for C_p and the debug image)."""

    estimate: StainEstimate
    observation: TriangleObservation
    segmentation: Segmentation
    view: PartView


def stain_from_frame(projector: MeshProjector, T_camera_part: ArrayLike, camera: CameraModel,
                     rgb: ArrayLike, observed_depth: ArrayLike, previous: ArrayLike | None = None,
                     seg_params: SegmentationParams | None = None,
                     vis_params: VisibilityParams | None = None,
                     extra_views: tuple[TriangleObservation, ...] = (),
                     palette: Segmentation | None = None) -> FrameStain:
    """Segment one RGB-D frame of the localised part and update the per-triangle passes.

    The part's pixels are those of the mesh projected at T_camera_part that pass the
    visibility test; k-means labels them; each visible triangle takes its majority label;
    ``extra_views`` (other views of the same stain) are fused in; triangles seen in none keep
    ``previous`` (F,). ``palette``: classify by an earlier view's levels instead of k-means
    (see :func:`segment_stain`).

    Raises:
        SegmentationError: no visible part pixels, or an all-black image.
    """
    seg_params = seg_params if seg_params is not None else SegmentationParams()
    vis_params = vis_params if vis_params is not None else VisibilityParams()
    view = view_part(projector, T_camera_part, camera, observed_depth, vis_params)
    seg = segment_stain(rgb, view.visible, seg_params, normals=view.normals, palette=palette)
    uv, zc = centroid_pixels(projector.mesh, T_camera_part, camera)
    obs = observe_triangles(view, seg.labels, projector.mesh.n_faces, seg_params.n_clusters,
                            uv, zc, vis_params.min_tolerance)
    fused = fuse_observations([obs, *extra_views]) if extra_views else obs
    return FrameStain(update_passes(previous, fused), obs, seg, view)
