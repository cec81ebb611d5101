"""One observation of the part (§VII) end to end: localise by ICP, segment the stain, update the
per-triangle passes, and measure C_p against the previous observation. ROS-free; the perception
node and the in-process job both call :class:`StainObserver`.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.geometry.mesh import PartMesh
from cleaning_cell.core.geometry.transforms import apply, invert
from cleaning_cell.core.kinematics.robots import RobotModel
from cleaning_cell.core.perception.camera_model import CameraModel
from cleaning_cell.core.perception.cleaning_performance import (
    CleaningPerformance,
    cleaning_performance,
    stain_image_from_triangles,
    stained_area,
)
from cleaning_cell.core.perception.grasp_fusion import GraspFusion
from cleaning_cell.core.perception.localisation import (
    LocalisationParams,
    LocalisationResult,
    arm_capsules,
    localise,
    part_model,
)
from cleaning_cell.core.perception.stain_segmentation import Segmentation, SegmentationParams
from cleaning_cell.core.perception.triangle_passes import (
    FrameStain,
    VisibilityParams,
    stain_from_frame,
)
from cleaning_cell.files import atomic_write

STATE_SCHEMA = 'cleaning_cell/observer_state'
STATE_VERSION = 1
#: request ids of counted sweeps kept (a re-sent result is recognised among them)
SWEPT_KEYS = 1000


class ObserverStateError(ValueError):
    """A saved observer state that cannot be used (unreadable, another part); says which file."""


@dataclass
class Observation:
    """The result of one observation.

    Attributes:
        localisation: pose (T_world_part, T_camera_part), fitness, RMSE, timings.
        frame: segmentation, visible triangles, the per-triangle estimate of this view.
        performance: C_p, C0, C1, Ih, Iw against the previous observation (0 on the first).
        passes: (F,) passes still needed per triangle after fusing this view (int).
        observed: (F,) bool, triangles ever observed.
        stained_area: m^2 of triangles with passes > 0.
        first: no previous observation to compare with.
        timings: s per step ('localise', 'segment', 'performance').
        reckoned: stained triangles not seen in this view whose passes were counted down by
            the tool's sweeps since the last observation (:meth:`StainObserver.add_swept`).
    """

    localisation: LocalisationResult
    frame: FrameStain
    performance: CleaningPerformance
    passes: NDArray[np.int64]
    observed: NDArray[np.bool_]
    stained_area: float
    first: bool
    timings: dict = field(default_factory=dict)
    reckoned: int = 0

    @property
    def T_world_part(self) -> NDArray[np.float64]:
        return self.localisation.T_world_part


class StainObserver:
    """Localise + segment + fuse, keeping the per-triangle passes between observations.

    Args:
        mesh: the prepared part mesh (triangle index = patch id).
        camera: intrinsics and pose of the RGB-D camera.
        robots: arms whose links are cut out of the cloud ({'holder': ..., 'cleaner': ...}).
        T_flange_part: the grasp (4, 4), for a prior from the holder's flange pose.
        arm_radius: m, capsule radius around the arm links.
        keep_palette: the first observation's k-means levels (colour per pass count) classify
            the later ones (perception.yaml ``segmentation.keep_palette``); False re-runs k-means
            on every frame as §VII does, which merges partly cleaned paint into the clean
            colour once most of the stain is gone.
        fusion: the part pose of a view is the grasp fused over the views so far
            (:class:`GraspFusion`, perception.yaml ``grasp_fusion``) times the
            holder's flange pose, when the holder's joints are given; None: the view's own ICP
            pose.
    """

    def __init__(self, mesh: PartMesh, camera: CameraModel, loc_params: LocalisationParams,
                 seg_params: SegmentationParams, vis_params: VisibilityParams,
                 robots: dict[str, RobotModel] | None = None,
                 T_flange_part: ArrayLike | None = None, arm_radius: float = 0.085,
                 keep_palette: bool = True, fusion: GraspFusion | None = None):
        self.mesh = mesh
        self.camera = camera
        self.loc_params = loc_params
        self.seg_params = seg_params
        self.vis_params = vis_params
        self.robots = robots or {}
        self.T_flange_part = (np.eye(4) if T_flange_part is None
                              else np.asarray(T_flange_part, float))
        self.arm_radius = arm_radius
        self.keep_palette = keep_palette
        #: the grasp fused over views (None: each view's own ICP pose is the part pose)
        self.fusion = fusion
        self.palette = None               # Segmentation of the first view (levels), or None
        self.model = part_model(mesh, loc_params)
        self.passes: NDArray[np.int64] | None = None
        self.observed = np.zeros(mesh.n_faces, bool)
        #: (F,) passes the tool swept over each triangle since the last observation
        self.swept = np.zeros(mesh.n_faces, np.int64)
        #: the keys (request ids) of the sweeps counted, the latest SWEPT_KEYS
        self.swept_keys: list[str] = []

    def add_swept(self, ids: ArrayLike, key: str = '') -> bool:
        """One pass of the tool over each triangle of ``ids`` (S,) int (a pass's
        ``swept_patch_ids``): at the next observation a stained triangle the camera does not
        see counts these passes off its remembered passes (dead reckoning, the planner's own
        model: a pass takes one level off), so a triangle at the edge of visibility does not
        keep a stale count for ever. ``key``: the pass's request id; a key already counted is
        not counted again (a result re-sent): False then. Raises ValueError for an id off the
        mesh."""
        if key and key in self.swept_keys:
            return False
        ids = np.unique(np.asarray(ids, np.int64).reshape(-1))
        if ids.size and (ids[0] < 0 or ids[-1] >= self.mesh.n_faces):
            raise ValueError(f'swept triangle ids must be in [0, {self.mesh.n_faces}), got '
                             f'{int(ids[0]) if ids[0] < 0 else int(ids[-1])}')
        self.swept[ids] += 1
        if key:
            self.swept_keys = [*self.swept_keys, key][-SWEPT_KEYS:]
        return True

    def prior_from_flange(self, T_world_flange: ArrayLike) -> NDArray[np.float64]:
        """Prior part pose from the holder's flange pose (4, 4) and the grasp."""
        return np.asarray(T_world_flange, float) @ self.T_flange_part

    def capsules(self, joints: dict[str, ArrayLike]) -> list:
        """Capsules around the links of each arm at joint positions ``joints[arm]`` (7,)."""
        caps = []
        for arm, q in joints.items():
            r = self.robots.get(arm)
            if r is None or self.arm_radius <= 0:
                continue
            q = np.asarray(q, float)
            pts = np.vstack([r.T_world_base[:3, 3], apply(r.T_world_base, r.joint_origins(q)),
                             r.fk_world(q)[:3, 3]])
            caps += arm_capsules(pts, self.arm_radius, 0.03 if arm == 'cleaner' else None)
        return caps

    def observe(self, rgb: ArrayLike, cloud: ArrayLike, camera: CameraModel | None = None,
                prior: ArrayLike | None = None, joints: dict[str, ArrayLike] | None = None,
                n_clusters: int | None = None) -> Observation:
        """Observe one frame: rgb (H, W, 3) uint8, cloud (H, W, 3) optical frame, m (NaN = none).

        Raises:
            LocalisationError, SegmentationError, ValueError: with the reason; the state
            (passes, observed) is unchanged then.
        """
        cam = camera or self.camera
        cloud = np.asarray(cloud, float)
        t: dict[str, float] = {}
        t0 = time.perf_counter()
        loc = localise(cloud, cam, self.model, self.loc_params, prior,
                       self.capsules(joints or {}))
        fused_before = list(self.fusion.grasps) if self.fusion is not None else []
        try:
            loc = self._fuse_grasp(loc, cam, joints or {})
            t['localise'] = time.perf_counter() - t0
            t0 = time.perf_counter()
            seg = (self.seg_params if n_clusters is None
                   else replace(self.seg_params, n_clusters=int(n_clusters)))
            remembered = (None if self.passes is None
                          else np.maximum(self.passes - self.swept, 0))
            frame = stain_from_frame(self.model.projector, loc.T_camera_part, cam, rgb,
                                     cloud[..., 2], remembered, seg, self.vis_params,
                                     palette=self.palette)
        except Exception:
            if self.fusion is not None:        # the state is unchanged on a failure
                self.fusion.grasps = fused_before
            raise
        if self.keep_palette and self.palette is None and len(frame.segmentation.centres) > 1:
            self.palette = frame.segmentation
        t['segment'] = time.perf_counter() - t0
        t0 = time.perf_counter()
        view, est = frame.view, frame.estimate
        region = view.visible
        first = self.passes is None
        # both binary images in this view, drawn from the per-triangle maps before and after,
        # so the part may have moved between observations (first observation: before = after)
        before = est.passes if first else self.passes
        perf = cleaning_performance(stain_image_from_triangles(view.triangle_ids, before) & region,
                                    stain_image_from_triangles(view.triangle_ids, est.passes)
                                    & region, region)
        reckoned = 0 if first else int(((before > 0) & (self.swept > 0)
                                         & ~np.asarray(est.observed, bool)).sum())
        self.passes = np.asarray(est.passes).astype(np.int64)
        self.observed = np.asarray(est.observed, bool)
        self.swept[:] = 0
        t['performance'] = time.perf_counter() - t0
        return Observation(loc, frame, perf, self.passes.copy(), self.observed.copy(),
                           stained_area(self.mesh, self.passes), first, t, reckoned)

    def _fuse_grasp(self, loc: LocalisationResult, cam: CameraModel,
                    joints: dict[str, ArrayLike]) -> LocalisationResult:
        """This view's pose replaced by the grasp fused over the views so far
        (:mod:`grasp_fusion`) times the holder's flange pose now, when fusion is on and the
        holder's joints are given; else the view's own pose."""
        holder = self.robots.get('holder')
        if self.fusion is None or holder is None or 'holder' not in joints:
            return loc
        T_flange = holder.fk_world(np.asarray(joints['holder'], float))
        grasp, note = self.fusion.add(invert(T_flange) @ loc.T_world_part)
        T_world = T_flange @ grasp
        notes = [n for n in (loc.note, note,
                             f'pose: grasp fused over {self.fusion.n_views} view(s)') if n]
        return replace(loc, T_world_part=T_world,
                       T_camera_part=invert(cam.T_world_camera) @ T_world,
                       note='; '.join(notes))

    # ------------------------------------------------------------------ memory on disk
    def save_state(self, path: str, part: str = '') -> None:
        """Write what the next observation needs from the earlier ones (the first view's
        palette, the per-triangle passes, observed flags, sweeps since) to ``path`` (.npz),
        atomically (temp file, fsync, rename). ``part``: the part's name, checked by
        :meth:`load_state`."""
        folder = os.path.dirname(os.path.abspath(path))
        os.makedirs(folder, exist_ok=True)
        pal = self.palette
        data = {'schema': np.array(STATE_SCHEMA), 'version': np.array(STATE_VERSION),
                'part': np.array(part), 'n_faces': np.array(self.mesh.n_faces),
                'has_passes': np.array(self.passes is not None),
                'passes': (self.passes if self.passes is not None
                           else np.zeros(self.mesh.n_faces, np.int64)),
                'observed': self.observed,
                'swept': self.swept,
                'swept_keys': np.array(self.swept_keys, dtype=str),
                'has_palette': np.array(pal is not None),
                'palette_centres': (np.asarray(pal.centres, float) if pal is not None
                                    else np.zeros((0, 3))),
                'palette_passes': (np.asarray(pal.passes, np.int64) if pal is not None
                                   else np.zeros(0, np.int64)),
                'palette_counts': (np.asarray(pal.counts, np.int64) if pal is not None
                                   else np.zeros(0, np.int64))}
        atomic_write(path, lambda f: np.savez(f, **data))

    def load_state(self, path: str, part: str = '') -> None:
        """Restore what :meth:`save_state` wrote. Raises ObserverStateError (naming the file)
        when it is unreadable or was written for another part (name or triangle count); the
        observer is unchanged then."""
        try:
            with np.load(path, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError) as exc:
            raise ObserverStateError(f'{path}: not a readable observer state: {exc}') from None
        if str(d.get('schema', '')) != STATE_SCHEMA or int(d.get('version', -1)) != STATE_VERSION:
            raise ObserverStateError(f'{path}: not an observer state of version '
                                     f'{STATE_VERSION} (schema {STATE_SCHEMA!r})')
        saved_part, n = str(d['part']), int(d['n_faces'])
        if (part and saved_part and saved_part != part) or n != self.mesh.n_faces:
            raise ObserverStateError(f'{path}: written for part {saved_part!r} with {n} '
                                     f'triangles, not part {part!r} with {self.mesh.n_faces}')
        if d['passes'].shape != (n,) or d['observed'].shape != (n,):
            raise ObserverStateError(f'{path}: per-triangle arrays do not have {n} entries')
        self.passes = d['passes'].astype(np.int64) if bool(d['has_passes']) else None
        self.observed = d['observed'].astype(bool)
        swept = d.get('swept')          # (files written before it had none: no sweeps)
        self.swept = (np.zeros(n, np.int64) if swept is None or swept.shape != (n,)
                      else swept.astype(np.int64))
        self.swept_keys = [str(k) for k in d.get('swept_keys', np.zeros(0, str))]
        self.palette = None
        if bool(d['has_palette']):
            self.palette = Segmentation(np.zeros((0, 0), np.int16),
                                        d['palette_centres'].astype(float),
                                        d['palette_passes'].astype(np.int64),
                                        d['palette_counts'].astype(np.int64))
