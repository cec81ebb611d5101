"""The trajectory facade (§VI): a setup's pass -> contact segments, repositioning moves, joint
paths for both arms, coverage, and a report (contact and repositioning time, unreachable patches).

Execution order of a pass (``PassPlan.motions``): approach (joint move from the arm's start to
above the first contact, down to the clearance), contact 1, transit 1->2 (from the clearance
above contact 1's end, over the surface, to the clearance above contact 2's start), contact 2,
..., retreat (up from the clearance, joint move home). A contact command starts and ends at the
clearance: the driver approaches and retracts along the tool axis (ARCHITECTURE §3), which the
plan counts as lead time in t_r. The holding arm's joint target for the setup is
``PassPlan.holder``; moving it is the executor's job.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from cleaning_cell.core.geometry.mesh import PartMesh
from cleaning_cell.core.geometry.transforms import invert
from cleaning_cell.core.kinematics.ik import IkResult
from cleaning_cell.core.kinematics.robots import RobotModel
from cleaning_cell.core.paths.coverage import CoverageReport, coverage_report, swept_triangles
from cleaning_cell.core.paths.joint_path import (
    PathIk,
    TrackSettings,
    adapt_axes,
    holder_joint_target,
    reachability_pair,
    time_path,
)
from cleaning_cell.core.paths.oscillation import ProcessParameters
from cleaning_cell.core.paths.pass_sets import patches_for_pass
from cleaning_cell.core.paths.pass_stages import PassDraft, make_pipeline
from cleaning_cell.core.paths.raster import RasterSettings, boustrophedon, raster_pass
from cleaning_cell.core.paths.tool_path import (
    ContactSegment,
    SurfaceProjector,
    approach_poses,
    finish_segment,
    join_chain,
    retreat_poses,
    split_ranges,
    tool_frames,
    transit_poses,
)

MOTION_KINDS = ('approach', 'contact', 'transit', 'retreat')
#: rad kept inside the joint limits by the lifts into and out of contact (``clearance`` along
#: the tool axis): the contact itself keeps the planner's margin
LIFT_MARGIN = float(np.radians(1.0))
#: rad: the most any joint may differ between a contact's end joints and the lift above it.
#: The driver's contact command tracks the path from where the lift left the arm; a lift on
#: another IK branch (seen: 2.1 rad away) runs the whole contact on that branch, which the
#: planner never checked (the arm then hit the part or the holder)
LIFT_BRANCH = 0.5
#: the most of a contact piece's poses dropped from either end to find a lift
LIFT_TRIM = 0.3


@dataclass(frozen=True)
class TrajectorySettings:
    """Everything the pass planner needs besides the part, the arms and the process: every
    field from config/trajectory.yaml and cell.yaml (``settings.paths.settings_from_config``;
    no value is repeated here). Units: metres, seconds, radians; ``velocity_limits`` (7,)
    rad/s of the cleaning arm (cell.yaml ``robots.cleaner.velocity_limits_deg_s``)."""

    raster: RasterSettings
    track: TrackSettings
    refine_levels: int
    min_segment_length: float
    normal_window: int
    tilt_tolerance: float
    tilt_margin: float
    clearance: float
    approach_height: float
    approach_speed: float
    transit_speed: float
    transit_spacing: float
    velocity_limits: tuple[float, ...]
    velocity_scale: float
    min_coverage: float
    touch_up_rounds: int
    max_dabs: int
    tool_radius: float
    tool_length: float
    tool_side_depth: float
    tool_side_margin: float
    pipeline: tuple[str, ...]

    @property
    def joint_speed(self) -> NDArray[np.float64]:
        """(nq,) rad/s the planned motions may use: velocity_limits x velocity_scale."""
        return np.asarray(self.velocity_limits, float) * self.velocity_scale


@dataclass
class Motion:
    """One command of a pass for the cleaning arm.

    Attributes:
        kind: 'approach' | 'contact' | 'transit' | 'retreat'.
        q: (K, nq) joint path, rad; q[0] is where the arm starts this motion.
        times: (K,) s from the motion's start (times[0] = 0).
        T_world_tool: (K, 4, 4) TCP poses in world (a joint-only leg repeats no pose: the
            first pose of a motion that starts with a free joint move is that of q[0]).
        segment: the contact segment (part frame) for 'contact', else None.
    """

    kind: str
    q: NDArray[np.float64]
    times: NDArray[np.float64]
    T_world_tool: NDArray[np.float64]
    segment: ContactSegment | None = None

    @property
    def duration(self) -> float:
        return float(self.times[-1]) if len(self.times) else 0.0

    @property
    def length(self) -> float:
        """TCP path length, m."""
        p = self.T_world_tool[:, :3, 3]
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


@dataclass
class PassPlan:
    """Pass ``pass_number`` (1-based) of setup ``setup_index``: motions and report."""

    setup_index: int
    pass_number: int
    T_world_part: NDArray[np.float64]
    target_ids: NDArray[np.int64]
    motions: list[Motion]
    coverage: CoverageReport
    unreachable_ids: NDArray[np.int64]
    holder: IkResult | None = None
    dropped_waypoints: int = 0
    planning_time: float = 0.0
    notes: list[str] = field(default_factory=list)
    min_coverage: float = 0.99
    lead_time: float = 0.0           # s, lead-in + lead-out of one contact segment

    @property
    def contacts(self) -> list[Motion]:
        return [m for m in self.motions if m.kind == 'contact']

    @property
    def n_segments(self) -> int:
        """Number of contact segments."""
        return len(self.contacts)

    @property
    def n_repositions(self) -> int:
        """Number of transit moves between contact segments."""
        return sum(m.kind == 'transit' for m in self.motions)

    @property
    def contact_time(self) -> float:
        """t_c, s in contact."""
        return sum(m.duration for m in self.contacts)

    @property
    def reposition_time(self) -> float:
        """t_r, s out of contact (§III): approach, transits, retreat and the lead-in/out of each
        contact (straight along the tool axis over the clearance)."""
        return (sum(m.duration for m in self.motions if m.kind != 'contact')
                + self.lead_time * self.n_segments)

    @property
    def execution_time(self) -> float:
        """t_e = t_c + t_r, s."""
        return self.contact_time + self.reposition_time

    @property
    def ok(self) -> bool:
        """Coverage reached ``min_coverage`` and nothing is unreachable."""
        return (self.unreachable_ids.size == 0 and bool(self.contacts)
                and self.coverage.coverage >= self.min_coverage)


class PassPlanner:
    """Plans passes of setups on one part for the cleaning arm (and the holder's target).

    Args:
        mesh: the prepared part mesh (part frame).
        cleaner: the cleaning arm with its tool (TCP), base pose in world.
        settings: TrajectorySettings (``settings.paths.settings_from_config``).
        process: ProcessParameters (process.yaml or a learned file): the contact speed v.
        holder: the holding arm (TCP = flange), for the setup's joint target (optional).
        T_flange_part: the grasp, (4, 4) (``settings.paths.grasp_from_config``; needed with a
            holder).

    Nothing here reads a file: ``cleaning_cell.configured.pass_planner`` builds one from the
    cell's config files.
    """

    def __init__(self, mesh: PartMesh, cleaner: RobotModel, settings: TrajectorySettings,
                 process: ProcessParameters, holder: RobotModel | None = None,
                 T_flange_part: ArrayLike | None = None):
        if holder is not None and T_flange_part is None:
            raise ValueError('PassPlanner: a holder needs the grasp T_flange_part (4, 4)')
        self.mesh = mesh
        self.cleaner = cleaner
        self.settings = settings
        self.process = process
        self.holder = holder
        self.T_flange_part = (np.asarray(T_flange_part, float) if T_flange_part is not None
                              else None)
        self.projector = SurfaceProjector(mesh)
        self.ik = PathIk(cleaner, self.settings.track)
        self._lift_ik = PathIk(cleaner, replace(self.settings.track, limit_margin=LIFT_MARGIN))
        self._centroid_tree = cKDTree(mesh.face_centroids)
        self._vertex_tree = cKDTree(mesh.vertices)
        self._T_base_world = invert(cleaner.T_world_base)
        #: tilt allowed from the face normal when the smoothed normal is out of reach
        self.cone = max(0.0, self.settings.tilt_tolerance - 2.0 * self.settings.track.axis_tol)
        self._reach = reachability_pair(cleaner, self.cone)
        #: the pass stages of ``settings.pipeline``, run in order by :meth:`plan_pass`
        self.pipeline = make_pipeline(self.settings.pipeline)
        #: optional check of a contact configuration q (nq,): True when nothing but the tool
        #: face touches the part (set by the executor's owner from the cell's collision model
        #: and the holder's configuration); waypoints that fail it are split off like
        #: unreachable ones
        self.contact_valid: Callable[[NDArray[np.float64]], bool] | None = None

    # ------------------------------------------------------------------ public
    def holder_target(self, T_world_part: ArrayLike, q_seed: ArrayLike | None = None
                      ) -> IkResult | None:
        """The holding arm's joint target presenting the part at T_world_part (None: no holder)."""
        if self.holder is None:
            return None
        return holder_joint_target(self.holder, T_world_part, self.T_flange_part, q_seed)

    def plan_setup(self, T_world_part: ArrayLike, patch_ids: ArrayLike, passes: ArrayLike,
                   setup_index: int = 0, q_start: ArrayLike | None = None) -> list[PassPlan]:
        """All passes 1..N_m of a setup (pass k over the patches needing >= k passes)."""
        n = np.asarray(passes)
        holder = self.holder_target(T_world_part)
        plans = []
        for k in range(1, int(n.max()) + 1 if n.size else 1):
            ids = patches_for_pass(patch_ids, passes, k)
            plans.append(self.plan_pass(T_world_part, ids, k, setup_index, q_start, holder))
        return plans

    def plan_pass(self, T_world_part: ArrayLike, target_ids: ArrayLike, pass_number: int = 1,
                  setup_index: int = 0, q_start: ArrayLike | None = None,
                  holder: IkResult | None | bool = True) -> PassPlan:
        """Plan one pass over ``target_ids`` with the part at ``T_world_part`` (4, 4).

        Args:
            q_start: (nq,) the cleaning arm's configuration before the pass (default home).
            holder: an IkResult to reuse, True to solve the holder target, None/False to skip.
        """
        t0 = time.perf_counter()
        s = self.settings
        T_wp = np.asarray(T_world_part, float).reshape(4, 4)
        ids = np.unique(np.asarray(target_ids, dtype=np.int64).reshape(-1))
        q0 = self.cleaner.home.copy() if q_start is None else np.asarray(q_start, float)
        holder_res = self.holder_target(T_wp) if holder is True else (holder or None)
        # the stages of trajectory.yaml ``pipeline`` (core/paths/pass_stages.py): by default
        # raster, touch-up, dabs, repositioning (approach, transits, retreat)
        draft = PassDraft(ids, T_wp, q0)
        for stage in self.pipeline:
            stage.run(self, draft)
        contacts, failed, notes, motions = draft.contacts, draft.failed, draft.notes, draft.motions
        if not contacts:
            notes.append('no contact segment: nothing of the pass is reachable')
        # 4. coverage of the contact segments, unreachable patches
        cov = coverage_report(self.mesh, ids, [m.segment.points for m in contacts],
                              s.raster.footprint_radius, centroid_tree=self._centroid_tree)
        unreachable = self._unreachable(cov.uncovered_ids, failed, bool(contacts))
        if cov.coverage < s.min_coverage:
            notes.append(f'coverage {cov.coverage:.4f} below {s.min_coverage}')
        plan = PassPlan(setup_index, int(pass_number), T_wp, ids, motions, cov, unreachable,
                        holder_res, int(sum(len(f) for f in failed)),
                        time.perf_counter() - t0, notes, s.min_coverage,
                        2.0 * s.clearance / s.approach_speed)
        return plan

    # ------------------------------------------------------------------ helpers
    def _contact_motions(self, ids: NDArray, T_wp: NDArray, q0: NDArray,
                         raster: RasterSettings) -> tuple[list[Motion], list[NDArray]]:
        """Raster ``ids``, join the snakes into segments, solve the IK along them and split them
        where the arm cannot follow; the timed contact motions in order and the part-frame
        points of the waypoints not executed."""
        rasters = raster_pass(self.mesh, ids, raster, self.settings.refine_levels)
        tcp_part = (invert(T_wp) @ self.cleaner.fk_world(q0))[:3, 3]
        chains = boustrophedon(rasters, raster.link_max, tcp_part)
        island_centroids = {r.island: self.mesh.face_centroids[r.face_ids] for r in rasters}
        segments: list[ContactSegment] = []
        for chain in chains:
            segments += join_chain(chain, self.projector, island_centroids[chain[0].island],
                                   raster.footprint_radius, raster.waypoint_spacing,
                                   raster.max_clean_gap, raster.link_max)
        return self._solve_segments(segments, T_wp, q0)

    def _dab_motions(self, ids: NDArray, T_wp: NDArray, q0: NDArray
                     ) -> tuple[list[Motion], list[NDArray]]:
        """Short strokes over single uncovered patches (min_segment_length + one waypoint step,
        along one of the face's edges: the first that the arm can follow), one per
        footprint-sized cluster, at most ``max_dabs``; the tool axis of a dab is its patch's own
        normal (the setup planner's criterion)."""
        s = self.settings
        c = self.mesh.face_centroids
        half = 0.5 * (s.min_segment_length + s.raster.waypoint_spacing)
        n = max(2, int(np.ceil(2 * half / s.raster.waypoint_spacing - 1e-9)) + 1)
        todo, n_dabs = list(ids), 0
        contacts: list[Motion] = []
        failed: list[NDArray] = []
        while todo and n_dabs < s.max_dabs:
            f = todo[0]
            todo = [g for g in todo if np.linalg.norm(c[g] - c[f]) > s.raster.footprint_radius]
            n_dabs += 1
            v = self.mesh.vertices[self.mesh.faces[f]]
            normal = np.tile(self.mesh.face_normals[f], (n, 1))
            for k in range(3):
                d = (v[(k + 1) % 3] - v[k]) / np.linalg.norm(v[(k + 1) % 3] - v[k])
                p, _, fid = self.projector.project(c[f] + np.linspace(-half, half, n)[:, None]
                                                   * d)
                seg = ContactSegment(p, normal, fid, np.zeros(n, bool), d, -1, reference=normal)
                seg.frames = tool_frames(p, normal, d)
                done, miss = self._solve_segments([seg], T_wp,
                                                  contacts[-1].q[-1] if contacts else q0)
                if done:
                    contacts += done
                    break
            else:
                failed += miss
        return contacts, failed

    def _solve_segments(self, segments: list[ContactSegment], T_wp: NDArray, q0: NDArray
                        ) -> tuple[list[Motion], list[NDArray]]:
        """Tool frames, IK along each segment from q0 on, split where the arm cannot follow."""
        s = self.settings
        segments = [seg if len(seg.frames) else finish_segment(
            seg, self.mesh, s.normal_window, s.tilt_margin * s.tilt_tolerance,
            s.raster.footprint_radius, self._centroid_tree) for seg in segments if len(seg) >= 2]
        contacts: list[Motion] = []
        failed: list[NDArray] = []
        q_prev = q0
        T_to_base = self._T_base_world @ T_wp
        for seg in segments:
            skip = self._adapt_axes(seg, T_to_base)
            T_b = T_to_base @ seg.frames
            track = self.ik.track(T_b, q_prev, skip=skip)
            if seg.is_dab and (track.new_branch[1:].any() or not track.ok.all()):
                track = self.ik.track_best(T_b, skip=skip, first=track)
            track.ok &= self.tool_side_clear_along(seg.frames)
            if self.contact_valid is not None:     # the arm, not only the tool tip, is clear
                track.ok &= np.array([self.contact_valid(q) for q in track.q])
            ranges, dropped = split_ranges(track.ok, track.new_branch, seg.arc_length,
                                           s.min_segment_length)
            if dropped.size:
                failed.append(seg.points[dropped])
            for i0, j0 in ranges:
                T_piece = T_wp @ seg.frames[i0:j0]
                i, j = self.lift_range(T_piece, track.q[i0:j0])
                if j - i < 2:
                    failed.append(seg.points[i0:j0])
                    continue
                i, j = i0 + i, i0 + j
                if i > i0 or j < j0:
                    failed.append(np.concatenate([seg.points[i0:i], seg.points[j:j0]]))
                piece = seg.sub(i, j)
                q = track.q[i:j]
                T_w = T_wp @ piece.frames
                times = time_path(q, T_w[:, :3, 3], self.process.speed, s.joint_speed)
                contacts.append(Motion('contact', q, times, T_w, piece))
                q_prev = q[-1]
        return contacts, failed

    def swept_ids(self, paths: list[NDArray]) -> NDArray[np.int64]:
        """(S,) ids of the triangles the tool footprint swept along ``paths`` (each (N, 3) m,
        part frame: :attr:`PassOutcome.swept_paths`)."""
        return swept_triangles(self.mesh, paths, self.settings.raster.footprint_radius,
                               self._centroid_tree)

    def lift_joints(self, T_world_tool: NDArray, q_contact: NDArray, iterations: int = 100,
                    q_hint: NDArray | None = None, steps: int = 6) -> tuple[NDArray, bool]:
        """(q (nq,), found): the cleaner ``clearance`` back along the tool axis from the
        contact pose T_world_tool (4, 4) whose joints are q_contact (nq,), where a driver's
        contact command starts (and ends) its straight leg along the axis. Solved from
        ``q_hint`` (the plan's joints there, if given), from q_contact, then in ``steps`` equal
        steps along the axis each seeded from the last (near a joint limit the damped solver
        does not converge over the whole clearance at once). Within ``LIFT_MARGIN`` of the
        limits; a solution more than ``LIFT_BRANCH`` from q_contact in any joint (another IK
        branch) does not count."""
        to_base = self._T_base_world
        clearance = self.settings.clearance
        q_contact = np.asarray(q_contact, float)

        def lifted(frac: float) -> NDArray:
            T = np.array(T_world_tool, float)
            T[:3, 3] -= clearance * frac * T[:3, 2]
            return to_base @ T

        for seed in ([] if q_hint is None else [np.asarray(q_hint, float)]) + [q_contact]:
            q, _, _, ok = self._lift_ik.solve(lifted(1.0), seed, iterations=iterations)
            if ok and np.abs(q - q_contact).max() <= LIFT_BRANCH:
                return q, True
        q = q_contact
        for k in range(1, steps + 1):
            q, _, _, ok = self._lift_ik.solve(lifted(k / steps), q, iterations=100)
            if not ok:
                return q, False
        return q, bool(np.abs(q - q_contact).max() <= LIFT_BRANCH)

    def lift_range(self, T_world: NDArray, q: NDArray, max_trim: float = LIFT_TRIM
                   ) -> tuple[int, int]:
        """[i, j): the part of a contact piece (poses T_world (N, 4, 4), joints q (N, nq))
        with a lift above its first and its last pose (:meth:`lift_joints`, the arm clear
        there by ``contact_valid``), dropping up to ``max_trim`` of its poses from either end;
        (0, 0) when there is none."""
        n = len(q)
        trim = max(1, int(n * max_trim))

        def ok(k: int) -> bool:
            q_up, found = self.lift_joints(T_world[k], q[k])
            return found and (self.contact_valid is None or bool(self.contact_valid(q_up)))

        i = next((k for k in range(0, min(trim, n - 2) + 1) if ok(k)), None)
        if i is None:
            return 0, 0
        j = next((k for k in range(n, max(i + 2, n - trim) - 1, -1) if ok(k - 1)), None)
        return (i, j) if j is not None else (0, 0)

    def tool_side_clear(self, frames: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(N,) True where the tool body at the tool frames (N, 4, 4) (part frame, z into the
        part) stays clear of the part while it scrubs: no part vertex inside the tool cylinder
        (radius + ``tool_side_margin``) deeper than ``tool_side_depth`` behind the tool face,
        with the tool where the frame puts it and shifted by the oscillation overlay's
        quasi-static displacement (F / S, both ways along each oscillating axis). A concave
        wall or a rim next to the footprint otherwise touches the tool's side (the driver
        aborts such a path)."""
        s = self.settings
        frames = np.asarray(frames, float).reshape(-1, 4, 4)
        if not np.isfinite(s.tool_side_depth):          # the check is off
            return np.ones(len(frames), bool)
        amp = np.asarray(self.process.displacement_amplitudes(), float)
        shifts = [np.zeros(3)] + [sign * amp[a] * np.eye(3)[a] for a in range(3)
                                  if amp[a] > 0 for sign in (1.0, -1.0)]
        radius = s.tool_radius + s.tool_side_margin
        reach = float(np.hypot(s.tool_length / 2, radius)) + float(amp.max(initial=0.0))
        R, tips = frames[:, :3, :3], frames[:, :3, 3]
        axes = R[:, :, 2]
        ok = np.ones(len(frames), bool)
        for k, ids in enumerate(self._vertex_tree.query_ball_point(
                tips - axes * (s.tool_length / 2), reach)):
            if not ids:
                continue
            local = (self.mesh.vertices[ids] - tips[k]) @ R[k]      # tool frame, undisplaced
            for shift in shifts:
                d = local - shift
                r = np.hypot(d[:, 0], d[:, 1])
                if np.any((d[:, 2] < -s.tool_side_depth) & (d[:, 2] >= -s.tool_length)
                          & (r <= radius)):
                    ok[k] = False
                    break
        return ok

    def tool_side_clear_along(self, frames: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(N,) :meth:`tool_side_clear` at the waypoints and half-way between them (the tool
        passes there too; between waypoints a centimetre apart the surface under a rim or a
        wall can rise by millimetres): a waypoint is clear when it and both of its halves
        are."""
        frames = np.asarray(frames, float).reshape(-1, 4, 4)
        ok = self.tool_side_clear(frames)
        if len(frames) < 2:
            return ok
        mid = frames[:-1].copy()
        mid[:, :3, 3] = 0.5 * (frames[:-1, :3, 3] + frames[1:, :3, 3])
        z = frames[:-1, :3, 2] + frames[1:, :3, 2]
        z /= np.maximum(np.linalg.norm(z, axis=1, keepdims=True), 1e-12)
        x = frames[:-1, :3, 0] - np.einsum('ij,ij->i', frames[:-1, :3, 0], z)[:, None] * z
        x /= np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
        mid[:, :3, 0], mid[:, :3, 1], mid[:, :3, 2] = x, np.cross(z, x), z
        half = self.tool_side_clear(mid)
        ok[:-1] &= half
        ok[1:] &= half
        return ok

    def _adapt_axes(self, seg: ContactSegment, T_base_part: NDArray) -> NDArray[np.bool_] | None:
        """Tilt the segment's tool axes (inside the cone) where the fast reachability says the
        commanded axis is out of reach; returns the waypoints no axis reaches (None: no fast
        model). A tilted axis is searched within ``cone`` of the footprint normal, then of the
        face normal under the waypoint, and kept only if it is also within the tilt tolerance
        (less the IK's axis tolerance) of the other one - unless the two normals differ by more
        than the tolerance themselves (a crease under the tool: the footprint normal governs)."""
        if self._reach is None:
            return None
        R = T_base_part[:3, :3]
        T_b = T_base_part @ seg.frames
        P, A = T_b[:, :3, 3], T_b[:, :3, 2]
        ref = -(seg.reference @ R.T)
        face = ref if seg.is_dab else -(self.mesh.face_normals[seg.face_ids] @ R.T)
        s = self.settings
        cos_other = np.cos(s.tilt_tolerance - s.track.axis_tol) - 1e-12
        crease = np.einsum('nd,nd->n', ref, face) < np.cos(s.tilt_tolerance)
        axes, reachable = A.copy(), self._reach[0].check(P, A)
        for i, around in enumerate((ref, face)):
            bad = np.flatnonzero(~reachable)
            if bad.size == 0:
                break
            ax, ok = adapt_axes(*self._reach, P[bad], A[bad], around[bad], self.cone,
                                self.settings.normal_window if i == 0 else 1)
            to_ref = np.einsum('nd,nd->n', ax, ref[bad]) >= cos_other
            to_face = np.einsum('nd,nd->n', ax, face[bad]) >= cos_other
            ok &= to_ref & (to_face | crease[bad])
            axes[bad[ok]] = ax[ok]
            reachable[bad[ok]] = True
        changed = np.einsum('nd,nd->n', axes, A) < 1.0 - 1e-12
        if changed.any():
            seg.normals = -(axes @ R)             # back to the part frame, outward
            seg.frames = tool_frames(seg.points, seg.normals, seg.sweep, seg.link)
        return ~reachable

    def _unreachable(self, uncovered: NDArray, failed: list[NDArray], any_contact: bool
                     ) -> NDArray[np.int64]:
        """Uncovered target patches near waypoints the arm could not follow."""
        if uncovered.size == 0:
            return uncovered
        if not any_contact:
            return uncovered
        if not failed:
            return np.zeros(0, np.int64)
        d, _ = cKDTree(np.vstack(failed)).query(
            self.mesh.face_centroids[uncovered],
            distance_upper_bound=self.settings.raster.footprint_radius
            + self.settings.raster.waypoint_spacing)
        return uncovered[np.isfinite(d)]

    def _track_poses(self, T_part: NDArray, T_wp: NDArray, q_from: NDArray, keep_from: int
                     ) -> tuple[NDArray, NDArray]:
        """IK along part-frame poses from q_from (at T_part[0]); returns (q (K, nq), T_world
        (K, 4, 4)) of poses ``keep_from`` on, the ones the arm cannot reach dropped (the lead
        poses before ``keep_from`` are tracked for continuity only)."""
        T_w = T_wp @ T_part
        T_b = self._T_base_world @ T_w
        skip = ~self.ik.reachable(T_b)
        skip[0] = False
        track = self.ik.track(T_b, q_from, continue_from_start=True, skip=skip,
                              random_restarts=False)
        keep = track.ok.copy()
        keep[:keep_from] = False
        if not keep.any():       # the lifted poses are out of reach: start at the contact
            keep[0] = True
            track.q[0] = q_from
        return track.q[keep], T_w[keep]

    @property
    def _n_lead(self) -> int:
        """Poses on the leg between a contact pose and the pose ``clearance`` above it."""
        s = self.settings
        return max(1, int(np.ceil(s.clearance / s.transit_spacing - 1e-9)))

    def _timed(self, kind: str, q: NDArray, T_w: NDArray, speeds: NDArray) -> Motion:
        times = time_path(q, T_w[:, :3, 3], speeds, self.settings.joint_speed)
        return Motion(kind, q, times, T_w)

    def _approach(self, q0: NDArray, first: Motion, T_wp: NDArray) -> Motion:
        """Joint move from q0 to ``approach_height`` above the first contact, then down its
        axis to ``clearance`` above it (the driver's contact command does the last leg)."""
        s = self.settings
        poses = approach_poses(first.segment.frames[0], s.clearance, s.approach_height,
                               s.transit_spacing)[::-1]               # from the contact up
        q_up, T_up = self._track_poses(poses, T_wp, first.q[0], self._n_lead)
        q = np.vstack([q0[None], q_up[::-1]])
        T_w = np.concatenate([self.cleaner.fk_world(q0)[None], T_up[::-1]])
        speeds = np.full(len(q) - 1, s.approach_speed)
        speeds[0] = np.inf                                            # joint-space leg
        return self._timed('approach', q, T_w, speeds)

    def _retreat(self, last: Motion, T_wp: NDArray) -> Motion:
        """From ``clearance`` above the last contact (where the driver's contact command ends)
        up its axis to ``approach_height``, then a joint move home."""
        s = self.settings
        poses = retreat_poses(last.segment.frames[-1], s.clearance, s.approach_height,
                              s.transit_spacing)
        q_up, T_up = self._track_poses(poses, T_wp, last.q[-1], self._n_lead)
        home = self.cleaner.home
        q = np.vstack([q_up, home[None]])
        T_w = np.concatenate([T_up, self.cleaner.fk_world(home)[None]])
        speeds = np.full(len(q) - 1, s.approach_speed)
        speeds[-1] = np.inf
        return self._timed('retreat', q, T_w, speeds)

    def _transit(self, a: Motion, b: Motion, T_wp: NDArray) -> Motion:
        """From ``clearance`` above a's end to ``clearance`` above b's start, over the surface
        (the driver's contact commands retract and approach along the tool axis)."""
        s = self.settings
        poses = transit_poses(a.segment.frames[-1], b.segment.frames[0], s.clearance,
                              self.projector, s.transit_spacing)
        mid = (len(poses) - 1) // 2          # poses n .. K-1-n are off the surface
        n = self._n_lead
        q_fw, T_fw = self._track_poses(poses[:mid + 1], T_wp, a.q[-1], n)
        q_bw, T_bw = self._track_poses(poses[mid + 1:][::-1], T_wp, b.q[0], n)
        q = np.vstack([q_fw, q_bw[::-1]])
        T_w = np.concatenate([T_fw, T_bw[::-1]])
        return self._timed('transit', q, T_w, np.full(len(q) - 1, s.transit_speed))
