"""Part localisation (§VII): the depth cloud (cropped, table and arms removed) registered to the
CAD mesh by FPFH + RANSAC and point-to-plane ICP (open3d); a poor fit is refused with a reason."""
from __future__ import annotations

import hashlib
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from cleaning_cell.core.geometry.mesh import PartMesh
from cleaning_cell.core.geometry.transforms import apply, invert, rotation_angle
from cleaning_cell.core.perception.camera_model import CameraModel
from cleaning_cell.core.perception.triangle_passes import MeshProjector

reg = o3d.pipelines.registration
Mat4 = NDArray[np.float64]


class LocalisationError(ValueError):
    """The part could not be localised reliably; ``reason`` says why (no pose is returned)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class LocalisationParams:
    """Tuning of :func:`localise` (metres unless stated; see config/perception.yaml)."""

    work_volume_min: tuple[float, float, float] = (-0.7, -0.7, -0.05)
    work_volume_max: tuple[float, float, float] = (0.7, 0.7, 1.3)
    table_z: float = 0.0                  # world height of the table top
    table_tolerance: float = 0.01         # points below table_z + this are dropped
    table_max_tilt_deg: float = 10.0      # a plane this close to horizontal at the table is it
    cluster_eps: float = 0.015            # DBSCAN radius for dropping stray clusters
    voxel_size: float = 0.008             # global registration resolution
    icp_voxel_size: float = 0.0025        # scene resolution for ICP
    icp_max_points: int = 8000            # scene points kept for ICP (evenly thinned)
    model_spacing: float = 0.0015         # mean spacing of the ICP model points
    fpfh_radius: float = 0.05
    normal_radius: float = 0.016
    ransac_max_iterations: int = 20000
    global_attempts: int = 4              # RANSAC seeds tried until one fits
    ransac_confidence: float = 0.999
    spin_search_steps: int = 36           # spin hypotheses about a near-symmetry axis
    icp_max_distance: float = 0.008
    icp_iterations: int = 40
    prior_max_translation: float = 0.02   # a prior is trusted to this accuracy
    prior_max_rotation_deg: float = 5.0
    min_points: int = 200                 # fewer scene points after cropping: refuse
    min_fitness: float = 0.6              # fraction of scene points with a model match
    max_rmse: float = 0.004               # inlier RMSE
    max_contradiction: float = 0.15       # fraction of model pixels where the camera sees past
    contradiction_tolerance: float = 0.012
    seed: int = 11

@dataclass(frozen=True)
class Symmetry:
    """A rotational (near-)symmetry of a part: axis through ``point`` along ``direction``
    (part frame, metres / unit). ``exact``: rotations about it leave the shape unchanged (so the
    spin is unobservable); otherwise a small feature breaks it."""

    point: NDArray[np.float64]
    direction: NDArray[np.float64]
    exact: bool


@dataclass
class PartModel:
    """The points registration matches against, sampled once per mesh (part frame).

    points/normals (N, 3) dense for ICP; coarse/coarse_normals (M, 3) voxel-downsampled with
    ``features`` (33, M) FPFH for RANSAC; ``symmetry`` the (near-)rotational symmetry or None.
    """

    mesh: PartMesh
    points: NDArray[np.float64]
    normals: NDArray[np.float64]
    coarse: o3d.geometry.PointCloud
    features: reg.Feature
    features_flipped: reg.Feature
    target: o3d.geometry.PointCloud
    tree: cKDTree
    symmetry: Symmetry | None
    projector: MeshProjector = field(repr=False)
    radius: float = 0.0
    centre: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    axes: NDArray[np.float64] = field(default_factory=lambda: np.eye(3))


@dataclass
class LocalisationResult:
    """The estimated pose and its quality.

    T_world_part / T_camera_part (4, 4); fitness (fraction of scene points with a model point
    within ``icp_max_distance``); inlier_rmse (m); contradiction (fraction of model pixels
    where the camera sees through the estimated part); used_prior: global registration was
    skipped; note: e.g. the spin about an exact symmetry axis comes from the prior / is
    arbitrary; timings per step (s).
    """

    T_world_part: Mat4
    T_camera_part: Mat4
    fitness: float
    inlier_rmse: float
    contradiction: float
    used_prior: bool
    n_points: int
    note: str = ''
    timings: dict[str, float] = field(default_factory=dict)


_MODEL_CACHE: dict[str, PartModel] = {}


def part_model(mesh: PartMesh, params: LocalisationParams = LocalisationParams()) -> PartModel:
    """The registration model of ``mesh``, computed once and cached per mesh and parameters."""
    h = hashlib.sha1(mesh.vertices.tobytes())
    h.update(mesh.faces.tobytes())
    h.update(repr((params.model_spacing, params.voxel_size, params.fpfh_radius,
                   params.normal_radius, params.seed)).encode())
    key = h.hexdigest()
    if key not in _MODEL_CACHE:
        _MODEL_CACHE[key] = _build_model(mesh, params)
    return _MODEL_CACHE[key]


def _build_model(mesh: PartMesh, params: LocalisationParams) -> PartModel:
    if mesh.n_faces == 0:
        raise LocalisationError(f'part mesh {mesh.name!r} has no faces')
    o3d.utility.random.seed(params.seed)
    n = int(np.clip(mesh.total_area / params.model_spacing ** 2, 2000, 200000))
    sampled = mesh.to_open3d().sample_points_uniformly(n, use_triangle_normal=True)
    points = np.asarray(sampled.points)
    normals = np.asarray(sampled.normals)
    target = o3d.geometry.PointCloud(sampled)
    coarse = sampled.voxel_down_sample(params.voxel_size)
    coarse.normalize_normals()
    feats = _fpfh(coarse, params)
    flipped = o3d.geometry.PointCloud(coarse)
    flipped.normals = o3d.utility.Vector3dVector(-np.asarray(coarse.normals))
    feats_flipped = _fpfh(flipped, params)
    centre = 0.5 * (mesh.bounds[0] + mesh.bounds[1])
    radius = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]) / 2)
    _, axes = np.linalg.eigh(np.cov((points - points.mean(axis=0)).T))
    return PartModel(mesh, points, normals, coarse, feats, feats_flipped, target,
                     cKDTree(points), find_symmetry(points, params.model_spacing),
                     MeshProjector(mesh), radius, centre, axes)


def _fpfh(pcd: o3d.geometry.PointCloud, params: LocalisationParams) -> reg.Feature:
    return reg.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=params.fpfh_radius, max_nn=100))


def find_symmetry(points: ArrayLike, spacing: float) -> Symmetry | None:
    """The rotational (near-)symmetry axis of a point set (N, 3), metres, or None.

    Each principal axis through the centroid is tested by turning the points by a few angles
    and measuring how many land farther than 2 ``spacing`` from the original set: under 0.5 %
    is an exact symmetry, under 10 % a near-symmetry (a small feature breaks it).
    """
    P = np.asarray(points, float)
    c = P.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((P - c).T))
    tree = cKDTree(P)
    best: tuple[float, np.ndarray] | None = None
    sample = P[:: max(1, len(P) // 4000)]
    for axis in vecs.T:
        worst = 0.0
        for ang in (0.41, 1.3, 2.2, 3.1):
            R = Rotation.from_rotvec(axis * ang).as_matrix()
            d, _ = tree.query((sample - c) @ R.T + c)
            worst = max(worst, float(np.mean(d > 2 * spacing + 1e-4)))
        if best is None or worst < best[0]:
            best = (worst, axis)
    if best is None or best[0] >= 0.10:
        return None
    point, direction = _refine_axis(P, c, best[1], spacing)
    return Symmetry(point, direction, exact=best[0] < 0.005)


def _refine_axis(P: np.ndarray, c: np.ndarray, axis: np.ndarray, spacing: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The symmetry axis (point, unit direction) from the rigid motion that maps the set onto
    itself after a turn about the rough axis (ICP, the breaking feature as outliers)."""
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P[:: max(1, len(P) // 8000)]))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(12))
    ang = 1.3
    R = Rotation.from_rotvec(axis * ang).as_matrix()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, c - R @ c
    res = reg.registration_icp(pcd, pcd, 3 * spacing, T,
                               reg.TransformationEstimationPointToPlane(),
                               reg.ICPConvergenceCriteria(max_iteration=50))
    M = np.asarray(res.transformation)
    rv = Rotation.from_matrix(M[:3, :3]).as_rotvec()
    if np.linalg.norm(rv) < 1e-6:
        return c, axis / np.linalg.norm(axis)
    d = rv / np.linalg.norm(rv)
    # points p on the axis satisfy (I - R) p = t; least squares, then the closest to c
    p, *_ = np.linalg.lstsq(np.eye(3) - M[:3, :3], M[:3, 3], rcond=None)
    p = p + np.dot(c - p, d) * d
    return p, d * np.sign(np.dot(d, axis))


def preprocess_cloud(cloud: ArrayLike, T_world_camera: ArrayLike, params: LocalisationParams,
                     prior_T_world_part: ArrayLike | None = None,
                     model: PartModel | None = None,
                     exclude: Sequence[Capsule] = ()) -> NDArray[np.float64]:
    """The part's candidate points in world (N, 3): finite points of ``cloud`` ((H, W, 3) or
    (N, 3), camera optical frame) inside the work volume, outside the ``exclude`` capsules (the
    arms, from their joint states: :func:`arm_capsules`), above the table plane, in the cluster
    of the part (near the prior, or the biggest one).

    Raises:
        LocalisationError: no finite points, or none left after cropping.
    """
    P = np.asarray(cloud, float).reshape(-1, 3)
    P = P[np.isfinite(P).all(axis=1)]
    if len(P) == 0:
        raise LocalisationError('empty cloud: the depth image has no valid points')
    W = apply(T_world_camera, P)
    lo, hi = np.asarray(params.work_volume_min), np.asarray(params.work_volume_max)
    W = W[((W >= lo) & (W <= hi)).all(axis=1)]
    if len(W) < params.min_points:
        raise LocalisationError(f'only {len(W)} points inside the work volume {lo.tolist()} .. '
                                f'{hi.tolist()} (need {params.min_points}): nothing in view?')
    for cap in exclude:
        W = W[_segment_distance(W, cap.start, cap.end) > cap.radius]
    if prior_T_world_part is not None and model is not None:
        c = apply(prior_T_world_part, model.centre[None])[0]
        r = model.radius + params.prior_max_translation + 0.01
        W = W[np.linalg.norm(W - c, axis=1) < r]
        if c[2] - r < params.table_z + 3 * params.table_tolerance:   # the table is near
            W = _remove_table(W, params)
    else:
        W = _remove_table(W, params)
    if len(W) >= 10:
        # voxel index of every point; DBSCAN on the occupied voxels' centres
        cell = np.floor((W - W.min(axis=0)) / params.voxel_size).astype(np.int64)
        dims = cell.max(axis=0) + 1
        key = cell[:, 0] + dims[0] * (cell[:, 1] + dims[1] * cell[:, 2])
        ukey, inverse = np.unique(key, return_inverse=True)
        vox = np.stack([ukey % dims[0], (ukey // dims[0]) % dims[1],
                        ukey // (dims[0] * dims[1])], axis=1)
        centres = (vox + 0.5) * params.voxel_size
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(centres))
        labels = np.asarray(pcd.cluster_dbscan(params.cluster_eps, 5))
        if (labels >= 0).any():
            keep_lab = np.argmax(np.bincount(labels[labels >= 0],
                                             weights=np.bincount(inverse.reshape(-1))[
                                                 labels >= 0]))
            W = W[labels[inverse.reshape(-1)] == keep_lab]
    if len(W) < params.min_points:
        raise LocalisationError(f'only {len(W)} points left after removing the table and '
                                f'clutter (need {params.min_points}): is the part in view?')
    return W


@dataclass(frozen=True)
class Capsule:
    """A region to drop from the cloud: points within ``radius`` (m) of the segment
    start-end ((3,) world, metres), e.g. one link of an arm."""

    start: NDArray[np.float64]
    end: NDArray[np.float64]
    radius: float


def _segment_distance(P: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) distance of points (N, 3) to the segment a-b."""
    ab = b - a
    t = np.clip((P - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(P - (a + t[:, None] * ab), axis=1)


def arm_capsules(joint_points: ArrayLike, radius: float = 0.085,
                 end_radius: float | None = None) -> list[Capsule]:
    """Capsules along an arm's skeleton: consecutive points (K, 3) world (base, joint
    origins, flange / tool tip from forward kinematics), ``radius`` m each (the last segment
    ``end_radius``, e.g. a thin tool)."""
    P = np.asarray(joint_points, float).reshape(-1, 3)
    caps = [Capsule(P[k], P[k + 1], radius) for k in range(len(P) - 1)]
    if caps and end_radius is not None:
        caps[-1] = Capsule(caps[-1].start, caps[-1].end, end_radius)
    return caps


def _image_roi(cloud: ArrayLike, camera: CameraModel, centre_world: np.ndarray,
               radius: float) -> np.ndarray:
    """The pixels of an organised cloud (H, W, 3) around the image of a sphere (world centre,
    radius m); other clouds are returned as they are."""
    P = np.asarray(cloud, float)
    if P.shape != (camera.height, camera.width, 3):
        return P
    c = apply(invert(camera.T_world_camera), centre_world[None])[0]
    if c[2] <= radius:
        return P
    half = radius / (c[2] - radius)
    u0, v0 = camera.fx * c[0] / c[2] + camera.cx, camera.fy * c[1] / c[2] + camera.cy
    du, dv = camera.fx * half + 2, camera.fy * half + 2
    r0, r1 = int(max(0, v0 - dv)), int(min(camera.height, v0 + dv + 1))
    c0, c1 = int(max(0, u0 - du)), int(min(camera.width, u0 + du + 1))
    return P[r0:r1, c0:c1]


def _remove_table(W: np.ndarray, params: LocalisationParams) -> np.ndarray:
    """Drop points on or below a near-horizontal plane at the table height (segment_plane)."""
    W = W[W[:, 2] > params.table_z - 0.05]
    near = W[np.abs(W[:, 2] - params.table_z) < 0.03]
    if len(near) > 50:
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(near))
        o3d.utility.random.seed(params.seed)
        (a, b, c, d), inl = pcd.segment_plane(params.table_tolerance / 2, 3, 200)
        n = np.array([a, b, c])
        tilt = np.degrees(np.arccos(min(1.0, abs(c) / np.linalg.norm(n))))
        if len(inl) > 50 and tilt < params.table_max_tilt_deg:
            s = np.sign(c) if c != 0 else 1.0
            height = (W @ n + d) * s / np.linalg.norm(n)     # signed height above the plane
            return W[height > params.table_tolerance]
    return W[W[:, 2] > params.table_z + params.table_tolerance]


def localise(cloud: ArrayLike, camera: CameraModel, model: PartModel,
             params: LocalisationParams = LocalisationParams(),
             prior_T_world_part: ArrayLike | None = None,
             exclude: Sequence[Capsule] = ()) -> LocalisationResult:
    """Estimate T_world_part from a depth cloud ((H, W, 3) organised or (N, 3), camera optical
    frame, metres, NaN = no return) seen by ``camera`` (pose T_world_camera, intrinsics).

    With a prior (e.g. the holding arm's forward kinematics times the grasp), ICP starts from
    it and global registration runs only if the result moved further than the prior's stated
    accuracy or fails the thresholds. ``exclude``: capsules around the arms (joint states +
    forward kinematics, :func:`arm_capsules`) whose points are dropped first.

    Raises:
        LocalisationError: empty cloud, too few points, or the best fit fails the fitness /
            RMSE / contradiction thresholds (e.g. a different part in view).
    """
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    prior = None if prior_T_world_part is None else np.asarray(prior_T_world_part, float)
    if prior is not None and (prior.shape != (4, 4) or not np.isfinite(prior).all()):
        raise LocalisationError(f'prior pose must be a finite (4, 4) transform, got {prior}')
    try:
        W, scene = _scene(cloud, camera, model, params, prior, exclude)
        near_prior = prior is not None
    except LocalisationError:
        if prior is None:
            raise
        W, scene = _scene(cloud, camera, model, params, None, exclude)   # nothing at the prior
        near_prior = False
    obs = observed_depth(cloud, camera)
    timings['preprocess'] = time.perf_counter() - t0
    note = ''
    result = None
    if near_prior:
        t1 = time.perf_counter()
        T = _icp(scene, model, invert(prior), params)
        moved_t = np.linalg.norm(T[:3, 3] - prior[:3, 3])
        moved_r = np.degrees(rotation_angle(T[:3, :3], prior[:3, :3]))
        if model.symmetry is not None and model.symmetry.exact:
            T = _keep_prior_spin(T, prior, model.symmetry)
            note = 'spin about the symmetry axis taken from the prior'
        elif model.symmetry is not None:
            # ICP cannot tell a wrong spin about a near-symmetry axis: check it. A better spin
            # within the prior's stated accuracy is taken; one beyond it contradicts the prior
            # (the holder's kinematics): the prior is trusted then, since from a near-symmetric
            # side (a bowl's outside) the spin search can prefer a mirrored pose
            T_best = invert(_spin_search(np.asarray(scene.points), invert(T), model, params,
                                         fine=False, n_points=800))
            r_best = np.degrees(rotation_angle(T_best[:3, :3], prior[:3, :3]))
            if r_best > 1.5 * params.prior_max_rotation_deg and not _clearly_better(
                    _quality(T_best, scene, obs, camera, model, params),
                    _quality(T, scene, obs, camera, model, params)):
                note = (f'a spin {r_best:.0f} deg from the prior fits as well (near symmetry): '
                        f'kept the one near the prior')
            else:
                moved_r = max(moved_r, r_best)
        q = _quality(T, scene, obs, camera, model, params)
        timings['icp_from_prior'] = time.perf_counter() - t1
        # the estimate may differ from the prior by its error plus ours: allow 1.5x
        if (moved_t <= 1.5 * params.prior_max_translation
                and moved_r <= 1.5 * params.prior_max_rotation_deg and _passes(q, params)):
            result = (T, q, True)
        else:
            note = ''
    if result is None:
        t1 = time.perf_counter()
        if near_prior:                    # the prior was wrong: look beyond its neighbourhood
            W, scene = _scene(cloud, camera, model, params, None, exclude)
        T0 = _global(scene, camera, model, params)
        timings['global'] = time.perf_counter() - t1
        t1 = time.perf_counter()
        T = _icp(scene, model, invert(T0), params)
        q = _quality(T, scene, obs, camera, model, params)
        timings['icp'] = time.perf_counter() - t1
        if model.symmetry is not None and model.symmetry.exact:
            note = 'spin about the symmetry axis is unobservable: arbitrary without a prior'
        result = (T, q, False)
    T, (fitness, rmse, contradiction), used_prior = result
    timings['total'] = time.perf_counter() - t0
    if fitness < params.min_fitness:
        raise LocalisationError(
            f'poor fit: only {fitness:.0%} of the {len(W)} scene points match the part model '
            f'{model.mesh.name!r} (need {params.min_fitness:.0%}): a different part in view?')
    if rmse > params.max_rmse:
        raise LocalisationError(f'poor fit: inlier RMSE {rmse * 1000:.1f} mm exceeds '
                                f'{params.max_rmse * 1000:.1f} mm for part {model.mesh.name!r}')
    if contradiction > params.max_contradiction:
        raise LocalisationError(
            f'poor fit: the camera sees through {contradiction:.0%} of the estimated '
            f'{model.mesh.name!r} surface (limit {params.max_contradiction:.0%}): a different '
            'part, or part of it is missing')
    return LocalisationResult(T, invert(camera.T_world_camera) @ T, fitness, rmse,
                              contradiction, used_prior, len(W), note, timings)


def _clearly_better(q_a: tuple, q_b: tuple) -> bool:
    """Pose quality (fitness, RMSE, contradiction) a fits the scene clearly better than b."""
    return bool(q_a[0] > q_b[0] + 0.01 or q_a[1] < 0.9 * q_b[1] or q_a[2] < q_b[2] - 0.01)


def _scene(cloud: ArrayLike, camera: CameraModel, model: PartModel,
           params: LocalisationParams, prior: Mat4 | None, exclude: Sequence[Capsule]
           ) -> tuple[np.ndarray, o3d.geometry.PointCloud]:
    """The preprocessed points (N, 3) world and the ICP scene cloud (voxelised, thinned to
    ``icp_max_points``); with a prior, only the image region around it is read."""
    roi_cloud = cloud
    if prior is not None:
        roi_cloud = _image_roi(cloud, camera, apply(prior, model.centre[None])[0],
                               model.radius + params.prior_max_translation + 0.01)
    W = preprocess_cloud(roi_cloud, camera.T_world_camera, params, prior, model, exclude)
    scene = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(W))
    scene = scene.voxel_down_sample(params.icp_voxel_size)
    if len(scene.points) > params.icp_max_points:         # evenly thinned, deterministic
        keep = np.arange(0, len(scene.points), len(scene.points) / params.icp_max_points)
        scene = scene.select_by_index(keep.astype(int).tolist())
    return W, scene


def _passes(q: tuple[float, float, float], params: LocalisationParams) -> bool:
    return (q[0] >= params.min_fitness and q[1] <= params.max_rmse
            and q[2] <= params.max_contradiction)


def _icp(scene: o3d.geometry.PointCloud, model: PartModel, T_part_world: Mat4,
         params: LocalisationParams, coarse_only: bool = False) -> Mat4:
    """Coarse-to-fine point-to-plane ICP (Tukey-robust) of the scene (world) onto the model,
    from T_part_world: first against the voxelised model with a wide capture distance, then
    against the dense model; returns T_world_part."""
    T = T_part_world
    stages = [(model.coarse, 3 * params.icp_max_distance, 15)]
    if not coarse_only:
        stages.append((model.target, params.icp_max_distance, params.icp_iterations))
    for target, dist, iters in stages:
        loss = reg.TukeyLoss(k=dist)
        res = reg.registration_icp(
            scene, target, dist, T, reg.TransformationEstimationPointToPlane(loss),
            reg.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7,
                                       max_iteration=iters))
        T = np.asarray(res.transformation)
    return invert(T)


def _quality(T_world_part: Mat4, scene: o3d.geometry.PointCloud, obs: np.ndarray,
             camera: CameraModel, model: PartModel, params: LocalisationParams
             ) -> tuple[float, float, float]:
    """(fitness, inlier RMSE, contradiction) of a pose."""
    S = apply(invert(T_world_part), np.asarray(scene.points))
    d, idx = model.tree.query(S, distance_upper_bound=params.icp_max_distance)
    # point-to-plane distance for the inliers (the model is a sampled surface)
    inl = d < params.icp_max_distance
    fitness = float(inl.mean()) if len(d) else 0.0
    if inl.any():
        pl = np.abs(np.einsum('ij,ij->i', S[inl] - model.points[idx[inl]],
                              model.normals[idx[inl]]))
        rmse = float(np.sqrt(np.mean(pl ** 2)))
    else:
        rmse = float('inf')
    return fitness, rmse, contradiction(T_world_part, obs, camera, model, params)


def observed_depth(cloud: ArrayLike, camera: CameraModel) -> NDArray[np.float64]:
    """Depth image (H, W), metres, inf where no return, from a camera-frame cloud: the z of an
    organised (H, W, 3) cloud, or the nearest point per pixel of an (N, 3) one."""
    P = np.asarray(cloud, float)
    if P.shape == (camera.height, camera.width, 3):
        z = P[..., 2].copy()
        z[~np.isfinite(z) | (z <= 0)] = np.inf
        return z
    P = P.reshape(-1, 3)
    P = P[np.isfinite(P).all(axis=1) & (P[:, 2] > 0)]
    u = np.round(camera.fx * P[:, 0] / P[:, 2] + camera.cx).astype(int)
    v = np.round(camera.fy * P[:, 1] / P[:, 2] + camera.cy).astype(int)
    inside = (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    obs = np.full((camera.height, camera.width), np.inf)
    np.minimum.at(obs, (v[inside], u[inside]), P[inside, 2])
    return obs


def contradiction(T_world_part: Mat4, obs_depth: np.ndarray, camera: CameraModel,
                  model: PartModel, params: LocalisationParams, step: int = 3) -> float:
    """Fraction of the pixels (every ``step``-th) where the model at T_world_part would be seen
    but the camera measured something farther away or nothing: free space through the part.
    Pixels where something is in front of the model (an arm) do not count against it.

    ``obs_depth`` (H, W) metres, inf = no return (see :func:`observed_depth`).
    """
    t_hit, _ = model.projector.render(invert(camera.T_world_camera) @ T_world_part, camera,
                                      step)
    seen = np.isfinite(t_hit)
    if not seen.any():
        return 1.0
    obs = obs_depth[::step, ::step]
    return float(np.mean(obs[seen] > t_hit[seen] + params.contradiction_tolerance))


def _global(scene: o3d.geometry.PointCloud, camera: CameraModel, model: PartModel,
            params: LocalisationParams) -> Mat4:
    """FPFH + RANSAC (both normal orientations, up to ``global_attempts`` seeds until a coarse
    ICP from the hypothesis reaches ``min_fitness``), then a spin search about a
    near-symmetry axis; returns T_world_part (before the final ICP)."""
    down = scene.voxel_down_sample(params.voxel_size)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=params.normal_radius,
                                                               max_nn=30))
    down.orient_normals_towards_camera_location(camera.T_world_camera[:3, 3])
    feats = _fpfh(down, params)
    S = np.asarray(scene.points)
    best: tuple[float, Mat4] | None = None
    for attempt in range(params.global_attempts):
        for target_feats in (model.features, model.features_flipped):
            if best is not None and best[0] >= params.min_fitness:
                break
            o3d.utility.random.seed(params.seed + attempt)
            res = reg.registration_ransac_based_on_feature_matching(
                down, model.coarse, feats, target_feats, False, 1.5 * params.voxel_size,
                reg.TransformationEstimationPointToPoint(False), 3,
                [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                 reg.CorrespondenceCheckerBasedOnDistance(1.5 * params.voxel_size)],
                reg.RANSACConvergenceCriteria(params.ransac_max_iterations,
                                              params.ransac_confidence))
            T_part_world = invert(_icp(down, model, np.asarray(res.transformation), params,
                                       coarse_only=True))
            d, _ = model.tree.query(apply(T_part_world, S),
                                    distance_upper_bound=params.icp_max_distance)
            fit = float(np.mean(d < params.icp_max_distance))
            if best is None or fit > best[0]:
                best = (fit, T_part_world)
        if best[0] >= params.min_fitness:
            break
    T_part_world = _best_flip(down, S, best[1], model, params)
    if model.symmetry is not None and not model.symmetry.exact:
        T_part_world = _spin_search(S, T_part_world, model, params)
    return invert(T_part_world)


def _truncated_cost(S_part: np.ndarray, model: PartModel, cap: float) -> float:
    d, _ = model.tree.query(S_part, distance_upper_bound=cap)
    return float(np.sum(np.minimum(d, cap) ** 2))


def _best_flip(down: o3d.geometry.PointCloud, S_world: np.ndarray, T_part_world: Mat4,
               model: PartModel, params: LocalisationParams) -> Mat4:
    """The hypothesis or its half-turns about the model's principal axes (through its
    centroid), each refined by a coarse ICP, with the smallest truncated distance: features
    match a nearly two-fold symmetric part (an elliptic bowl) either way round."""
    S = S_world[:: max(1, len(S_world) // 1500)]
    c = model.points.mean(axis=0)
    best = (_truncated_cost(apply(T_part_world, S), model, params.icp_max_distance),
            T_part_world)
    for axis in model.axes.T:
        H = np.eye(4)
        H[:3, :3] = Rotation.from_rotvec(np.pi * axis).as_matrix()
        H[:3, 3] = c - H[:3, :3] @ c
        T = invert(_icp(down, model, H @ T_part_world, params, coarse_only=True))
        cost = _truncated_cost(apply(T, S), model, params.icp_max_distance)
        if cost < best[0]:
            best = (cost, T)
    return best[1]


def _spin_search(S_world: np.ndarray, T_part_world: Mat4, model: PartModel,
                 params: LocalisationParams, fine: bool = True, n_points: int = 1500) -> Mat4:
    """Try ``spin_search_steps`` turns about the near-symmetry axis, then finer ones around the
    best; keep the one whose truncated scene-to-model distance is smallest (the feature that
    breaks the symmetry decides)."""
    sym = model.symmetry
    S = apply(T_part_world, S_world[:: max(1, len(S_world) // n_points)])
    cap = params.icp_max_distance
    step = 2 * np.pi / params.spin_search_steps
    candidates = np.arange(params.spin_search_steps) * step
    best = (np.inf, 0.0)
    for _ in range(2 if fine else 1):
        for ang in candidates:
            d, _ = model.tree.query(apply(_turn(sym, ang), S), distance_upper_bound=cap)
            cost = float(np.sum(np.minimum(d, cap) ** 2))
            if cost < best[0]:
                best = (cost, float(ang))
        candidates = best[1] + np.linspace(-step, step, 11)
    return _turn(sym, best[1]) @ T_part_world


def _turn(sym: Symmetry, angle: float) -> Mat4:
    """(4, 4) rotation by ``angle`` (rad) about the symmetry axis (part frame)."""
    R = Rotation.from_rotvec(sym.direction * angle).as_matrix()
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = sym.point - R @ sym.point
    return T


def _keep_prior_spin(T_world_part: Mat4, prior: Mat4, sym: Symmetry) -> Mat4:
    """T_world_part turned about the part's symmetry axis so its spin equals the prior's."""
    R_rel = T_world_part[:3, :3].T @ prior[:3, :3]            # part-frame rotation to the prior
    a = sym.direction
    # swing-twist decomposition: twist of R_rel about a
    q = Rotation.from_matrix(R_rel).as_quat()                 # x, y, z, w
    proj = np.dot(q[:3], a) * a
    twist = np.array([*proj, q[3]])
    if np.linalg.norm(twist) < 1e-12:
        return T_world_part
    R_twist = Rotation.from_quat(twist / np.linalg.norm(twist)).as_matrix()
    Tk = np.eye(4)
    Tk[:3, :3] = R_twist
    Tk[:3, 3] = sym.point - R_twist @ sym.point
    return T_world_part @ Tk


def pose_error(T_est: ArrayLike, T_true: ArrayLike, symmetry: Symmetry | None = None
               ) -> tuple[float, float]:
    """(translation error m, rotation error rad) between two T_world_part; with an exact
    symmetry, the spin about its axis is not counted (translation measured on the axis)."""
    T_est, T_true = np.asarray(T_est, float), np.asarray(T_true, float)
    if symmetry is None or not symmetry.exact:
        return (float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])),
                rotation_angle(T_est[:3, :3], T_true[:3, :3]))
    T_fix = _keep_prior_spin(T_est, T_true, symmetry)
    p = symmetry.point[None]
    return (float(np.linalg.norm(apply(T_fix, p) - apply(T_true, p))),
            rotation_angle(T_fix[:3, :3], T_true[:3, :3]))
