"""SimCell: the simulated cleaning cell behind one facade (world, camera, stain, motion), safe to
call from several threads; what the sim_driver node and the tests use."""
from __future__ import annotations

import hashlib
import os
import threading
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.kinematics.robots import RobotModel
from cleaning_cell.files import atomic_write
from cleaning_cell.sim.abrasion import AbrasionConstants, AbrasionModel, ProcessParams, StainState
from cleaning_cell.sim.camera import Camera, Frame
from cleaning_cell.sim.motion import (
    MotionResult,
    MotionSettings,
    RefusedError,
    Runner,
    StopFlag,
    SurfaceQuery,
    canonical_trajectory,
    plan_contact,
    run_contact,
)
from cleaning_cell.sim.world import ARMS, SimWorld, WorldSpec

if TYPE_CHECKING:
    from cleaning_cell.core.paths.joint_path import TrackSettings

STATE_VERSION = 1   # of the state files written by SimCell.save_state


class StateFileError(ValueError):
    """A state file that cannot be loaded; the message names the file and the problem."""


def _never() -> bool:
    return False


def mesh_hash(vertices: ArrayLike, faces: ArrayLike) -> str:
    """SHA-256 (hex) of a triangle mesh: its faces (int64) and vertices (float32, so a mesh
    rebuilt with last-bit float differences still matches)."""
    h = hashlib.sha256()
    F = np.ascontiguousarray(np.asarray(faces, np.int64))
    V = np.ascontiguousarray(np.asarray(vertices, float).astype(np.float32))
    h.update(np.array(F.shape + V.shape, np.int64).tobytes())
    h.update(F.tobytes())
    h.update(V.tobytes())
    return h.hexdigest()


def face_geometry(vertices: ArrayLike, faces: ArrayLike
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(centroids (F, 3) m, unit normals (F, 3), areas (F,) m^2) of a triangle mesh."""
    V = np.asarray(vertices, float)
    F = np.asarray(faces, np.int64)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    cross = np.cross(b - a, c - a)
    norm = np.linalg.norm(cross, axis=1)
    if (norm <= 0).any():
        raise ValueError(f'mesh has {int((norm <= 0).sum())} degenerate faces')
    return (a + b + c) / 3.0, cross / norm[:, None], 0.5 * norm


@dataclass(frozen=True)
class SimSpec:
    """Everything a SimCell is built of (cell.yaml, sim.yaml and trajectory.yaml:
    ``settings.sim.sim_spec``): the world, the motion settings (the contact path's
    approach/retract along the tool axis among them), both arms' kinematic models, the path
    IK's tracking settings (None: the contact path by pose IK), the camera, the abrasion
    constants, the tool face band (m) and the arms' start configurations (None: home)."""

    world: WorldSpec
    motion: MotionSettings
    robots: dict[str, RobotModel]
    track: TrackSettings | None
    camera: Camera
    abrasion: AbrasionConstants
    face_band: float
    start: dict[str, NDArray[np.float64] | None] = field(default_factory=dict)


class SimCell:
    """The simulated cell. Poses (4, 4) in world, metres; joint arrays (7,) rad in joint order
    1..7; thickness (F,) metres per triangle (triangle index = patch id).

    Args:
        vertices: (V, 3) part mesh in the part frame, metres.
        faces: (F, 3) vertex indices.
        thickness: (F,) initial stain thickness, metres (e.g. passes * part.layer_thickness).
        spec: what the cell is built of (:class:`SimSpec`; ``cleaning_cell.configured.sim_cell``
            reads it from cell.yaml, sim.yaml and trajectory.yaml).
    """

    def __init__(self, vertices: ArrayLike, faces: ArrayLike, thickness: ArrayLike,
                 spec: SimSpec):
        self.spec = spec
        self.lock = threading.RLock()
        self.part_hash = mesh_hash(vertices, faces)
        self.world = SimWorld(spec.world, vertices, faces, thickness)
        try:
            self._setup(vertices, faces, thickness)
        except Exception:
            self.world.close()
            raise

    @classmethod
    def from_passes(cls, vertices: ArrayLike, faces: ArrayLike, passes: ArrayLike,
                    spec: SimSpec) -> SimCell:
        """A cell whose stain is ``passes`` (F,) paint layers per triangle (layer thickness from
        sim.yaml ``part.layer_thickness``)."""
        layer = spec.world.layer_thickness
        return cls(vertices, faces, np.asarray(passes, float) * layer, spec)

    @property
    def layer_thickness(self) -> float:
        """Metres of stain per paint layer (one pass of the stain map)."""
        return self.world.texture.layer_thickness

    def set_joint_prefix(self, arm: str, prefix: str) -> None:
        """Rename an arm's joints to ``<prefix>1..7`` (real stacks disagree on names)."""
        if not prefix:
            raise ValueError(f'{arm}: joint prefix must not be empty')
        self.world.arms[arm].joint_names = [f'{prefix}{i}' for i in range(1, 8)]

    def _setup(self, vertices: ArrayLike, faces: ArrayLike, thickness: ArrayLike) -> None:
        spec = self.spec
        self.settings = spec.motion
        self.robots: dict[str, RobotModel] = dict(spec.robots)
        self.runner = Runner(self.world, self.settings, guard=lambda: self.lock)
        # the controller follows a contact path with the cell's own path IK (the settings the
        # planner tracks paths with), so the arm's redundancy is resolved as planned
        self.path_ik = None
        if spec.track is not None:
            from cleaning_cell.core.paths.joint_path import PathIk  # noqa: PLC0415

            self.path_ik = PathIk(self.robots['cleaner'], spec.track)
        self.camera = spec.camera
        centroids, normals, self.face_areas = face_geometry(vertices, faces)
        self.abrasion = AbrasionModel(spec.abrasion)
        self.stain = StainState(centroids, normals, thickness, self.abrasion, spec.face_band)
        self._shown_version = self.stain.version
        self._frame: tuple[tuple, Frame] | None = None     # (scene key, its frame)
        self.surface = SurfaceQuery(vertices, faces, self.world.part_pose)
        self.force = 0.0
        for arm in ARMS:
            start = spec.start.get(arm)
            q = np.array(start, float) if start is not None else self.world.arms[arm].home
            self.set_joints(arm, q)
        hits = self.world.collisions(False, self.settings.face_band)
        if hits:
            raise ValueError(f'the start configuration is in collision: {"; ".join(hits)}')

    # ------------------------------------------------------------------ state (thread-safe)
    @property
    def time(self) -> float:
        """Simulated seconds since the cell was built."""
        return self.runner.time

    def joint_names(self, arm: str) -> list[str]:
        """ROS joint names of an arm (``<prefix>1..7``)."""
        return list(self.world.arms[arm].joint_names)

    def joint_positions(self, arm: str) -> NDArray[np.float64]:
        with self.lock:
            return self.world.joint_positions(arm)

    def joint_velocities(self, arm: str) -> NDArray[np.float64]:
        with self.lock:
            return self.world.joint_velocities(arm)

    def tcp_pose(self, arm: str) -> NDArray[np.float64]:
        """(4, 4) world pose of the cleaner's TCP (tool face, z out of the tool) or the holder's
        flange."""
        with self.lock:
            return self.world.tcp_pose() if arm == 'cleaner' else self.world.flange_pose(arm)

    def part_pose(self) -> NDArray[np.float64]:
        """Ground truth (evaluation only): (4, 4) T_world_part."""
        with self.lock:
            return self.world.part_pose()

    def thickness(self) -> NDArray[np.float64]:
        """Ground truth (evaluation only): (F,) stain thickness per triangle, metres."""
        with self.lock:
            return self.stain.thickness.copy()

    def tracking_error(self, arm: str) -> float:
        """Largest |commanded - actual| joint angle of the arm's last step, rad."""
        return self.runner.tracking_error[arm]

    def set_joints(self, arm: str, q: ArrayLike) -> None:
        """Teleport an arm (setup and tests; no collision check). Raises ValueError outside
        the joint limits."""
        a = self.world.arms[arm]
        q = np.asarray(q, float).reshape(-1)
        if q.shape != (7,) or not np.isfinite(q).all():
            raise ValueError(f'{arm}: q must be 7 finite angles, got {q.tolist()}')
        if ((q < a.lower) | (q > a.upper)).any():
            raise ValueError(f'{arm}: q {np.round(q, 4).tolist()} outside the joint limits')
        with self.lock:
            self.world.set_joints(arm, q)
            self.world.sync_attached()
            for other in ARMS:
                self.runner.hold(other)

    # ------------------------------------------------------------------ commands
    def move_joints(self, arm: str, names: Sequence[str], times: ArrayLike,
                    positions: ArrayLike, stop: StopFlag = _never) -> MotionResult:
        """Run a joint trajectory (names (n,), times from start (K,) s, positions (K, n) rad)
        on one arm; linear interpolation between points (a first point at t > 0 is reached
        from the current position). Refused before motion on any bad input."""
        if arm not in ARMS:
            return MotionResult('refused', f'unknown arm {arm!r}; expected one of {list(ARMS)}')
        a = self.world.arms[arm]
        try:
            with self.lock:
                t, Q = canonical_trajectory(names, times, positions, a.joint_names,
                                            self.world.joint_positions(arm), a.lower, a.upper,
                                            a.velocity, self.settings)
        except RefusedError as exc:
            return MotionResult('refused', str(exc))
        t0 = self.time
        reason, _ = self.runner.follow(arm, t, Q, stop)
        with self.lock:
            self.runner.hold(arm, None if reason else Q[-1])
        if reason:
            return MotionResult('aborted', reason, self.time - t0)
        return MotionResult('succeeded', '', self.time - t0,
                            values={'tracking_error': self.tracking_error(arm)})

    def run_contact_path(self, times: ArrayLike, poses: ArrayLike, process: ProcessParams,
                         stop: StopFlag = _never) -> MotionResult:
        """Approach, clean along timed TCP poses (times (K,) s, poses (K, 4, 4) world; all
        times equal = untimed: timed at process.speed), retract. Refused before motion if a
        pose is off the part or unreachable, too fast, or the force above the part's limit."""
        a = self.world.arms['cleaner']
        try:
            with self.lock:
                plan = plan_contact(self.robots['cleaner'], self.world, self.surface, times,
                                    poses, process, self.world.joint_positions('cleaner'),
                                    a.velocity, self.settings, self.path_ik)
        except RefusedError as exc:
            return MotionResult('refused', str(exc))
        res = run_contact(self.runner, self.robots['cleaner'], plan, self.stain,
                          self.abrasion, self.surface, stop, on_force=self._on_force)
        with self.lock:
            self.runner.hold('cleaner')
        self.force = 0.0
        return res

    # ------------------------------------------------------------------ persistence
    def save_state(self, path: str | os.PathLike) -> None:
        """Write the cell's physical state atomically to ``path`` (.npz): stain thickness (F,),
        both arms' joints (7,), the simulated clock, the part's mesh hash and the format
        version. Written to a temp file in the same folder, fsynced, then os.replace'd: a
        crash leaves the old file or the new one, never a torn one. Raises OSError."""
        with self.lock:
            state = {'version': np.int64(STATE_VERSION),
                     'part_hash': np.str_(self.part_hash),
                     'thickness': self.stain.thickness.copy(),
                     'q_holder': self.world.joint_positions('holder'),
                     'q_cleaner': self.world.joint_positions('cleaner'),
                     'sim_time': np.float64(self.time)}
        path = Path(path)
        atomic_write(path, lambda f: np.savez(f, **state))

    def load_state(self, path: str | os.PathLike) -> dict[str, float]:
        """Restore a state written by :meth:`save_state`: thickness, joints, clock. Raises
        StateFileError (naming the file and the problem) if the file is unreadable, of another
        version, of another part, or holds bad values; nothing changes then. Returns a
        summary (sim_time, stained triangle count)."""
        name = str(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise StateFileError(f'state file {name}: not found') from None
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise StateFileError(f'state file {name}: not a readable .npz state file '
                                 f'({exc})') from None
        need = ('version', 'part_hash', 'thickness', 'q_holder', 'q_cleaner', 'sim_time')
        missing = [k for k in need if k not in data]
        if missing:
            raise StateFileError(f'state file {name}: missing {missing}')
        try:
            version = int(data['version'])
            part_hash = str(data['part_hash'])
            sim_time = float(data['sim_time'])
        except (TypeError, ValueError) as exc:
            raise StateFileError(f'state file {name}: bad header ({exc})') from None
        if version != STATE_VERSION:
            raise StateFileError(f'state file {name}: version {version}, this driver reads '
                                 f'version {STATE_VERSION}')
        h = np.asarray(data['thickness'], float).reshape(-1)
        n = len(self.stain.thickness)
        if len(h) != n:
            raise StateFileError(f'state file {name}: for a part of {len(h)} triangles, this '
                                 f'part has {n}')
        if part_hash != self.part_hash:
            raise StateFileError(f'state file {name}: for another part (mesh hash '
                                 f'{part_hash[:12]}..., this part {self.part_hash[:12]}...)')
        if not (np.isfinite(h).all() and (h >= 0).all()):
            raise StateFileError(f'state file {name}: thickness not finite and >= 0')
        if not (np.isfinite(sim_time) and sim_time >= 0):
            raise StateFileError(f'state file {name}: sim_time {sim_time!r} not >= 0')
        qs = {}
        for arm in ARMS:
            q = np.asarray(data[f'q_{arm}'], float).reshape(-1)
            a = self.world.arms[arm]
            if q.shape != (7,) or not np.isfinite(q).all():
                raise StateFileError(f'state file {name}: q_{arm} must be 7 finite angles')
            if ((q < a.lower - 1e-6) | (q > a.upper + 1e-6)).any():
                raise StateFileError(f'state file {name}: q_{arm} {np.round(q, 4).tolist()} '
                                     f'outside the joint limits')
            qs[arm] = np.clip(q, a.lower, a.upper)
        with self.lock:
            self.stain.thickness[:] = h
            self.stain.version += 1
            for arm in ARMS:
                self.world.set_joints(arm, qs[arm])
            self.world.sync_attached()
            for arm in ARMS:
                self.runner.hold(arm)
            self.runner.time = sim_time
        return {'sim_time': sim_time, 'stained': int((h > 0).sum())}

    def _on_force(self, force: float) -> None:
        self.force = force

    def capture(self) -> Frame:
        """The RGB-D frame of the cell now (the stain texture shows the current thickness).
        Rendered again only when the scene changed (sim time, stain, joint positions): the
        frame of an unchanged scene is the same frame (its noise is seeded by the sim time)."""
        with self.lock:
            key = (self.time, self.stain.version,
                   *(self.world.joint_positions(a).tobytes() for a in ARMS))
            if self._frame is not None and self._frame[0] == key:
                return self._frame[1]
            if self.stain.version != self._shown_version:
                self.world.texture.update(self.stain.thickness)
                self._shown_version = self.stain.version
            frame = self.camera.capture(self.world.client, self.time)
            self._frame = (key, frame)
            return frame

    def close(self) -> None:
        with self.lock:
            self.world.close()

    def __enter__(self) -> SimCell:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
