"""Motion in the sim: validating and executing joint trajectories and contact paths (IK per
waypoint, tool pressed in by the impedance model, oscillation overlaid), with joint-limit,
velocity-limit and collision checks that stop a motion with a clear result."""
from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.geometry.transforms import invert, make_transform
from cleaning_cell.core.job.ports import CommandResult
from cleaning_cell.core.kinematics.robots import RobotModel
from cleaning_cell.core.paths.joint_path import PathIk
from cleaning_cell.sim.abrasion import AbrasionModel, ProcessParams, StainState
from cleaning_cell.sim.world import SimWorld, describe

Guard = Callable[[], contextlib.AbstractContextManager]
StopFlag = Callable[[], bool]


class RefusedError(ValueError):
    """A command was refused before any motion; the message names the problem."""


#: Outcome of one command: outcome 'succeeded' | 'refused' | 'aborted'; reason ('' on
#: success); duration (simulated s); peak_force (N); extra values for the result message. The
#: driver contract's result, as the job's executor sees it (core/job/ports.py).
MotionResult = CommandResult


@dataclass(frozen=True)
class MotionSettings:
    """Motion constants of sim.yaml (see the file for units and meaning); the approach and
    retract of a contact path (``approach_distance`` m at ``approach_speed`` m/s along the tool
    axis) are trajectory.yaml's ``motion.clearance`` and ``motion.approach_speed``: the
    planner's lead-in and lead-out, one source for planner and driver."""

    dt: float
    drive: str
    motor_gain: float
    realtime: bool
    collision_every: int
    velocity_tolerance: float
    start_tolerance: float
    ik_position_tol: float
    ik_orientation_tol: float
    ik_max_iterations: int
    ik_damping: float
    face_band: float
    damage_force_limit: float
    surface_tolerance: float
    max_tilt: float
    max_contact_speed: float
    approach_distance: float
    approach_speed: float
    free_speed_scale: float
    contact_start_tolerance: float
    leave_distance: float = 0.05
    leave_deepen_tolerance: float = 0.001

# ---------------------------------------------------------------------------- inverse kinematics

def solve_tcp_ik(robot: RobotModel, T_world_tcp: ArrayLike, q_seed: ArrayLike,
                 pos_tol: float = 5e-4, ang_tol: float = math.radians(0.5),
                 max_iterations: int = 200, damping: float = 1e-4, step: float = 1.0,
                 axis_only: bool = False) -> tuple[NDArray[np.float64], bool]:
    """Damped least-squares IK of the robot's TCP frame to T_world_tcp (4, 4) from q_seed (7,),
    staying inside the joint limits. ``axis_only``: position and tool axis (z) only, the roll
    about the axis free (the round tool's contact: its roll does not matter, and a roll that
    follows the sweep direction would wind the wrist to its limit). Returns (q (7,) rad,
    converged)."""
    M_des = pin.SE3(invert(robot.T_world_base) @ np.asarray(T_world_tcp, float))
    model, data, fid = robot.model, robot.data, robot.tcp_id
    q = np.clip(np.asarray(q_seed, float), robot.lower, robot.upper)
    eye = np.eye(6)
    z_des = M_des.rotation[:, 2]
    for _ in range(max_iterations):
        pin.framesForwardKinematics(model, data, q)
        if axis_only:
            M = data.oMf[fid]
            z = M.rotation[:, 2]
            e_p = M_des.translation - M.translation
            e_r = np.cross(z, z_des)                          # base frame
            ang = math.atan2(np.linalg.norm(e_r), float(z @ z_des))
            if np.linalg.norm(e_p) < pos_tol and ang < ang_tol:
                return q, True
            J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
            P = np.eye(3) - np.outer(z, z)                    # no roll about the tool axis
            Jr = np.vstack([J[:3], P @ J[3:]])
            err = np.concatenate([e_p, e_r])
            v = Jr.T @ np.linalg.solve(Jr @ Jr.T + damping * eye, err)
            q = np.clip(pin.integrate(model, q, v * step), robot.lower, robot.upper)
            continue
        iMd = data.oMf[fid].actInv(M_des)
        err = pin.log6(iMd).vector
        if np.linalg.norm(err[:3]) < pos_tol and np.linalg.norm(err[3:]) < ang_tol:
            return q, True
        J = -pin.Jlog6(iMd.inverse()) @ pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
        v = -J.T @ np.linalg.solve(J @ J.T + damping * eye, err)
        q = np.clip(pin.integrate(model, q, v * step), robot.lower, robot.upper)
    return q, False


def solve_tcp_ik_restarts(robot: RobotModel, T_world_tcp: ArrayLike, seeds: Sequence[ArrayLike],
                          restarts: int = 8, rng_seed: int = 0, **kw: float
                          ) -> tuple[NDArray[np.float64], bool]:
    """:func:`solve_tcp_ik` from each seed, then from seeded random configurations."""
    rng = np.random.default_rng(rng_seed)
    starts = [np.asarray(s, float) for s in seeds]
    starts += [rng.uniform(robot.lower, robot.upper) for _ in range(restarts)]
    q = starts[0]
    for s in starts:
        q, ok = solve_tcp_ik(robot, T_world_tcp, s, **kw)
        if ok:
            return q, True
    return q, False


# ---------------------------------------------------------------------------- validation

def canonical_trajectory(names: Sequence[str], times: ArrayLike, positions: ArrayLike,
                         arm_names: Sequence[str], q_now: NDArray[np.float64],
                         lower: NDArray[np.float64], upper: NDArray[np.float64],
                         vmax: NDArray[np.float64], s: MotionSettings
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Check a joint trajectory and return it as (times (K,) s from 0, positions (K, 7)) in
    joint order 1..7, starting at the current position q_now. Raises RefusedError."""
    names = list(names)
    unknown = [n for n in names if n not in arm_names]
    if unknown:
        raise RefusedError(f'unknown joint names {unknown}; expected {list(arm_names)}')
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise RefusedError(f'duplicate joint names {dup}')
    missing = [n for n in arm_names if n not in names]
    if missing:
        raise RefusedError(f'missing joints {missing}; a trajectory must name all 7')
    t = np.asarray(times, float).reshape(-1)
    Q = np.asarray(positions, float)
    if t.size == 0:
        raise RefusedError('trajectory has no points')
    if Q.shape != (t.size, len(names)):
        raise RefusedError(f'positions have shape {Q.shape}, expected ({t.size}, '
                             f'{len(names)})')
    bad = np.argwhere(~np.isfinite(Q))
    if bad.size:
        k, j = bad[0]
        raise RefusedError(f'point {k} joint {names[j]} is {Q[k, j]} (NaN or inf)')
    if not np.isfinite(t).all():
        raise RefusedError('trajectory times contain NaN or inf')
    if (t < 0).any() or (np.diff(t) <= 0).any():
        raise RefusedError(f'trajectory times must be >= 0 and strictly increasing, got '
                             f'{np.round(t, 4).tolist()}')
    order = [names.index(n) for n in arm_names]
    Q = Q[:, order]
    for k in range(len(Q)):
        out = np.flatnonzero((Q[k] < lower - 1e-9) | (Q[k] > upper + 1e-9))
        if out.size:
            j = out[0]
            raise RefusedError(f'joint limit exceeded: point {k} {arm_names[j]} = '
                                 f'{Q[k, j]:.4f} rad outside [{lower[j]:.4f}, {upper[j]:.4f}]')
    if t[0] == 0.0:
        gap = np.abs(Q[0] - q_now)
        if gap.max() > s.start_tolerance:
            j = int(gap.argmax())
            raise RefusedError(f'first point at t = 0 is {gap[j]:.4f} rad from the current '
                                 f'{arm_names[j]} position (tolerance {s.start_tolerance} rad)')
        Q = Q.copy()
        Q[0] = q_now
    else:
        t = np.concatenate([[0.0], t])
        Q = np.vstack([q_now, Q])
    check_velocities(t, Q, vmax, s.velocity_tolerance, arm_names)
    return t, Q


def check_velocities(t: NDArray[np.float64], Q: NDArray[np.float64], vmax: NDArray[np.float64],
                     tolerance: float, names: Sequence[str], what: str = 'segment') -> None:
    """Raise RefusedError if any segment of (t (K,), Q (K, 7)) is faster than vmax (7,)."""
    if len(t) < 2:
        return
    vel = np.abs(np.diff(Q, axis=0)) / np.diff(t)[:, None]
    ratio = vel / vmax
    k, j = np.unravel_index(int(ratio.argmax()), ratio.shape)
    if ratio[k, j] > tolerance:
        raise RefusedError(f'velocity limit exceeded: {what} {k}->{k + 1} needs {names[j]} at '
                             f'{vel[k, j]:.3f} rad/s > limit {vmax[j]:.3f} rad/s')


def retime_for_limits(q_from: NDArray, q_to: NDArray, vmax: NDArray, scale: float,
                      min_duration: float = 0.2) -> float:
    """Duration (s) of a linear joint move q_from -> q_to at ``scale`` x the velocity limits."""
    return max(min_duration, float(np.max(np.abs(q_to - q_from) / (vmax * scale))))


# ---------------------------------------------------------------------------- execution

class Runner:
    """Steps the world along joint-space references, checking limits and collisions."""

    def __init__(self, world: SimWorld, settings: MotionSettings,
                 guard: Guard = contextlib.nullcontext):
        self.world = world
        self.s = settings
        self.guard = guard
        self.time = 0.0  # simulated seconds since the cell started
        self._wall0: float | None = None
        self._sim0 = 0.0
        self.tracking_error = {'holder': 0.0, 'cleaner': 0.0}

    def hold(self, arm: str, q: NDArray | None = None) -> None:
        """Command an arm's motors to stay at q (7,) rad (default: where it is)."""
        q = self.world.joint_positions(arm) if q is None else q
        if self.s.drive == 'motors':
            self.world.command_joints(arm, q, np.zeros(7), self.s.motor_gain)

    def drive(self, arm: str, q: NDArray, qd: NDArray) -> None:
        """One step with arm commanded to q (7,) at velocity qd (7,)."""
        if self.s.drive == 'motors':
            self.world.command_joints(arm, q, qd, self.s.motor_gain)
            self.world.step()
        else:
            self.world.set_joints(arm, q)
            self.world.sync_attached()
        self.time += self.s.dt
        self.tracking_error[arm] = float(np.max(np.abs(self.world.joint_positions(arm) - q)))
        self._pace()

    def _pace(self) -> None:
        if not self.s.realtime:
            return
        now = time.monotonic()
        if self._wall0 is None:
            self._wall0, self._sim0 = now, self.time
        ahead = (self.time - self._sim0) - (now - self._wall0)
        if ahead > 0:
            time.sleep(ahead)

    def collision(self, tool_face_allowed: bool, moving: str | None = None) -> str | None:
        hits = self.world.collisions(tool_face_allowed, self.s.face_band, moving)
        return 'collision: ' + '; '.join(hits) if hits else None

    def follow(self, arm: str, t: NDArray, Q: NDArray, stop: StopFlag,
               tool_face_allowed: bool | None = None) -> tuple[str, float]:
        """Track the piecewise-linear joint path (t (K,), Q (K, 7)). Returns (reason or '',
        simulated duration).

        tool_face_allowed: tool-face contact with the part is no collision (None: False).

        A motion that starts in collision (the moving arm or its tool touching the part, the
        other arm or the table) may leave it, as a real arm in contact can back away: while
        the contacts it started in persist, it goes on as long as no new pair touches, no
        pair gets deeper than at the start (by more than ``leave_deepen_tolerance``) and the
        flange has moved less than ``leave_distance``; once clear, any contact stops it.
        """
        self._wall0 = None
        face_ok = bool(tool_face_allowed)
        band = self.s.face_band
        with self.guard():
            start = self.world.contacts(face_ok, band, arm)
            p_prev = self.world.flange_pose(arm)[:3, 3]
        leaving = bool(start)
        travel = 0.0
        dt = self.s.dt
        n = max(1, int(math.ceil((t[-1] - t[0]) / dt - 1e-9)))
        seg_v = np.diff(Q, axis=0) / np.diff(t)[:, None] if len(t) > 1 else np.zeros((1, 7))
        t0 = self.time
        for i in range(1, n + 1):
            if stop():
                return 'stopped by driver/stop', self.time - t0
            tau = min(t[0] + i * dt, t[-1])
            k = min(int(np.searchsorted(t, tau, side='right')) - 1, len(t) - 2)
            k = max(k, 0)
            with self.guard():
                q = (np.array([np.interp(tau, t, Q[:, j]) for j in range(7)])
                     if len(t) > 1 else Q[0])
                last = i == n or len(t) == 1
                self.drive(arm, q, np.zeros(7) if last else seg_v[k])
                if i % self.s.collision_every != 0 and i != n:
                    continue
                if not leaving:
                    hit = self.collision(face_ok, arm)
                else:
                    p_now = self.world.flange_pose(arm)[:3, 3]
                    travel += float(np.linalg.norm(p_now - p_prev))
                    p_prev = p_now
                    now = self.world.contacts(face_ok, band, arm)
                    hit = self._leaving_problem(start, now, travel)
                    leaving = bool(now)     # clear: from now on any touch counts
                if hit:
                    self.hold(arm)
                    return hit, self.time - t0
        return '', self.time - t0

    def _leaving_problem(self, start: dict[str, float], now: dict[str, float],
                         travel: float) -> str | None:
        """Why a motion that started in the contacts ``start`` must stop with the contacts
        ``now`` after ``travel`` m of flange travel (None: it may go on)."""
        band = self.s.face_band
        new = [d for d in now if d not in start]
        if new:
            return 'collision: ' + '; '.join(describe(d, now[d], band) for d in new)
        tol = self.s.leave_deepen_tolerance
        deeper = [d for d in now if now[d] < start[d] - tol]
        if deeper:
            return 'collision: ' + '; '.join(
                f'{describe(d, now[d], band)} deeper than at the start of the motion '
                f'({-now[d] * 1000:.1f} mm > {-start[d] * 1000:.1f} mm)' for d in deeper)
        if now and travel > self.s.leave_distance:
            return 'collision: ' + '; '.join(describe(d, now[d], band) for d in now) + (
                f' (in contact since the start of the motion: not clear after '
                f'{travel * 1000:.0f} mm of flange travel, limit '
                f'{self.s.leave_distance * 1000:.0f} mm)')
        return None


@dataclass
class ContactPlan:
    """A validated contact path: times (K,) s, poses (K, 4, 4) world TCP, joint waypoints
    q (K, 7), position-Jacobian pseudo-inverses jpinv (K, 7, 3) (world axes)."""

    times: NDArray[np.float64]
    poses: NDArray[np.float64]
    q: NDArray[np.float64]
    jpinv: NDArray[np.float64]
    process: ProcessParams


def plan_contact(robot: RobotModel, world: SimWorld, surface: SurfaceQuery,
                 times: ArrayLike, poses: ArrayLike, process: ProcessParams,
                 q_now: NDArray[np.float64], vmax: NDArray[np.float64], s: MotionSettings,
                 path_ik: PathIk | None = None) -> ContactPlan:
    """Validate a contact path against the part, the force limit, IK and velocity limits;
    raises RefusedError naming the first problem. ``path_ik``: the cell's path IK (the one the
    planner follows paths with, core/paths/joint_path.py) — the controller then resolves the arm's
    redundancy along the path as the planner did; without it, pose-by-pose DLS IK."""
    t = np.asarray(times, float).reshape(-1)
    P = np.asarray(poses, float)
    if P.ndim != 3 or P.shape[1:] != (4, 4) or len(P) != len(t):
        raise RefusedError(f'contact path: expected K timed (4, 4) poses, got {P.shape}')
    if len(P) < 2:
        raise RefusedError(f'contact path needs at least 2 poses, got {len(P)}')
    if not (np.isfinite(P).all() and np.isfinite(t).all()):
        raise RefusedError('contact path has NaN or inf in its poses or stamps')
    if process.normal_force > s.damage_force_limit:
        raise RefusedError(f'normal_force {process.normal_force:g} N above the part\'s damage '
                             f'limit {s.damage_force_limit:g} N')
    if process.stiffness_z <= 0.0 or process.normal_force <= 0.0:
        raise RefusedError('contact needs normal_force > 0 and stiffness_z > 0')
    lengths = np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1)
    if np.all(t == t[0]):  # untimed: the driver times it at process.speed
        t = np.concatenate([[0.0], np.cumsum(lengths) / process.speed])
    else:
        t = t - t[0]
    if (np.diff(t) <= 0).any():
        k = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise RefusedError(f'contact path stamps must increase: pose {k + 1} at '
                             f'{t[k + 1]:.4f} s is not after pose {k} at {t[k]:.4f} s')
    speed = lengths / np.diff(t)
    if speed.max() > s.max_contact_speed:
        k = int(speed.argmax())
        raise RefusedError(f'contact path segment {k}->{k + 1} moves at {speed[k]:.3f} m/s > '
                             f'{s.max_contact_speed} m/s')
    dist, normals = surface.closest(P[:, :3, 3])
    off = np.flatnonzero(dist > s.surface_tolerance)
    if off.size:
        k = int(off[0])
        raise RefusedError(f'contact path pose {k} is off the part: {dist[k] * 1000:.1f} mm '
                             f'from its surface (tolerance {s.surface_tolerance * 1000:.1f} mm)')
    # the faces under the tool: on a thin wall or at an edge the closest face can be another
    # side of the part than the one the tool sits square to
    cos_near = surface.best_alignment(P[:, :3, 3], P[:, :3, 2], s.surface_tolerance)
    cos_tilt = np.maximum(np.abs(np.einsum('ki,ki->k', P[:, :3, 2], normals)), cos_near)
    tilted = np.flatnonzero(cos_tilt < math.cos(s.max_tilt))
    if tilted.size:
        k = int(tilted[0])
        tilt = math.degrees(math.acos(min(1.0, cos_tilt[k])))
        raise RefusedError(f'contact path pose {k}: tool axis {tilt:.1f} deg from the '
                             f'surface normal (limit {math.degrees(s.max_tilt):.1f} deg)')
    Q = None
    if path_ik is not None:
        try:
            Q = _track_contact(path_ik, robot, P, q_now)
        except RefusedError:
            Q = None         # the path IK lost the path from here: solve pose by pose instead
    if Q is None:
        Q = _solve_contact(robot, P, q_now, s)
    names = world.arms['cleaner'].joint_names
    check_velocities(t, Q, vmax, s.velocity_tolerance, names, what='contact path segment')
    R_base = robot.T_world_base[:3, :3]
    jp = np.zeros((len(P), 7, 3))
    for k, q in enumerate(Q):
        Jv = R_base @ robot.jacobian(q)[:3]
        jp[k] = np.linalg.pinv(Jv, rcond=1e-3)
    return ContactPlan(t, P, Q, jp, process)


def _solve_contact(robot: RobotModel, P: NDArray, q_now: NDArray, s: MotionSettings) -> NDArray:
    """(K, 7) joints of the contact poses P (K, 4, 4), pose by pose from q_now (DLS, the tool's
    roll free). Raises RefusedError."""
    Q = np.zeros((len(P), 7))
    seed = q_now
    for k, T in enumerate(P):
        q, ok = solve_tcp_ik(robot, T, seed, s.ik_position_tol, s.ik_orientation_tol,
                             s.ik_max_iterations if k else 4 * s.ik_max_iterations,
                             s.ik_damping, axis_only=True)
        if not ok and k == 0:
            q, ok = solve_tcp_ik_restarts(robot, T, [seed, robot.home], restarts=8,
                                          pos_tol=s.ik_position_tol,
                                          ang_tol=s.ik_orientation_tol,
                                          max_iterations=s.ik_max_iterations,
                                          damping=s.ik_damping)
        if not ok:
            raise RefusedError(f'contact path pose {k} is out of reach of the cleaner '
                                 f'(no IK solution within the joint limits)')
        Q[k] = q
        seed = q
    return Q


def _track_contact(path_ik: PathIk, robot: RobotModel, P: NDArray, q_now: NDArray) -> NDArray:
    """(K, 7) joints of the contact poses P (K, 4, 4) by the cell's path IK from q_now.
    Raises RefusedError at the first pose it cannot follow."""
    track = path_ik.track(invert(robot.T_world_base) @ P, q_now, random_restarts=False)
    bad = np.flatnonzero(~track.ok)
    if bad.size:
        raise RefusedError(f'contact path pose {int(bad[0])} is out of reach of the cleaner '
                           f'(no IK solution within the joint limits)')
    jump = np.flatnonzero(track.new_branch[1:])
    if jump.size:
        raise RefusedError(f'contact path pose {int(jump[0]) + 1}: the arm would change its IK '
                           f'branch (a joint jump) in contact')
    return track.q



class SurfaceQuery:
    """Closest-point queries on the part mesh at its current pose (open3d ray casting)."""

    def __init__(self, vertices: ArrayLike, faces: ArrayLike,
                 part_pose: Callable[[], NDArray[np.float64]]):
        import open3d as o3d  # noqa: PLC0415

        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(np.asarray(vertices, np.float32),
                                  np.asarray(faces, np.uint32))
        self._o3d = o3d
        self._pose = part_pose
        from scipy.spatial import cKDTree  # noqa: PLC0415

        V, F = np.asarray(vertices, float), np.asarray(faces, np.int64)
        a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
        n = np.cross(b - a, c - a)
        self._normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        self._tree = cKDTree((a + b + c) / 3.0)

    def closest(self, points_world: ArrayLike) -> tuple[NDArray, NDArray]:
        """(distance (N,) m, unit face normal (N, 3) world) of the closest surface point."""
        T = self._pose()
        Pw = np.asarray(points_world, float).reshape(-1, 3)
        Pp = (Pw - T[:3, 3]) @ T[:3, :3]
        ans = self._scene.compute_closest_points(
            self._o3d.core.Tensor(Pp.astype(np.float32)))
        pts = ans['points'].numpy().astype(float)
        n = ans['primitive_normals'].numpy().astype(float) @ T[:3, :3].T
        return np.linalg.norm(pts - Pp, axis=1), n

    def best_alignment(self, points_world: ArrayLike, axes_world: ArrayLike, radius: float
                       ) -> NDArray[np.float64]:
        """(N,) the largest |cos| between each axis (N, 3) world and the normals of the faces
        whose centroid lies within ``radius`` m of its point (N, 3) world (0 where none): at an
        edge or on a thin wall the tool sits square to the face under it even when another
        face is the closest."""
        T = self._pose()
        Pp = (np.asarray(points_world, float).reshape(-1, 3) - T[:3, 3]) @ T[:3, :3]
        Ap = np.asarray(axes_world, float).reshape(-1, 3) @ T[:3, :3]
        out = np.zeros(len(Pp))
        for k, ids in enumerate(self._tree.query_ball_point(Pp, radius)):
            if ids:
                out[k] = float(np.abs(self._normals[ids] @ Ap[k]).max())
        return out

    def cast(self, origin_part: ArrayLike, direction_part: ArrayLike, length: float
             ) -> float | None:
        """Distance (m) along a unit ray in the part frame to the part surface, or None if it
        does not hit within ``length``."""
        ray = np.concatenate([origin_part, direction_part]).astype(np.float32)[None]
        t = float(self._scene.cast_rays(self._o3d.core.Tensor(ray))['t_hit'].numpy()[0])
        return t if t <= length else None


def run_contact(runner: Runner, robot_ik: RobotModel, plan: ContactPlan, stain: StainState,
                model: AbrasionModel, surface: SurfaceQuery, stop: StopFlag,
                on_force: Callable[[float], None] | None = None) -> MotionResult:
    """Approach, follow the contact path with the oscillation overlaid, retract. Returns the
    result (aborted on collision, velocity limit, damage force or stop). ``robot_ik`` is the
    cleaner's kinematic model (TCP = tool face)."""
    world, s = runner.world, runner.s
    cleaner = world.arms['cleaner']
    vmax = cleaner.velocity
    t_start = runner.time
    peak = 0.0

    def result(outcome: str, reason: str = '', **values: object) -> MotionResult:
        return MotionResult(outcome, reason, runner.time - t_start, peak, dict(values))

    # approach: joint move to a pose retracted along -z, then straight in (face contact allowed)
    retract = make_transform((0.0, 0.0, -s.approach_distance))
    q_now = world.joint_positions('cleaner')
    tcp_now = world.tcp_pose()
    pre = plan.poses[0] @ retract
    if np.linalg.norm(tcp_now[:3, 3] - plan.poses[0][:3, 3]) > s.contact_start_tolerance:
        at_pre = (np.linalg.norm(tcp_now[:3, 3] - pre[:3, 3]) <= s.contact_start_tolerance
                  and tcp_now[:3, 2] @ pre[:3, 2] >= math.cos(s.ik_orientation_tol * 4))
        if at_pre:          # the commander brought the tool above pose 0: straight in from here
            q_pre = q_now
        else:
            q_pre, ok = solve_tcp_ik(robot_ik, pre, plan.q[0], s.ik_position_tol,
                                     s.ik_orientation_tol, s.ik_max_iterations, s.ik_damping,
                                     axis_only=True)
            if not ok:
                return result('refused', 'no IK solution for the approach pose above pose 0')
            d1 = retime_for_limits(q_now, q_pre, vmax, s.free_speed_scale)
            reason, _ = runner.follow('cleaner', np.array([0.0, d1]), np.vstack([q_now, q_pre]),
                                      stop)
            if reason:
                return result('aborted', f'approach: {reason}')
        d2 = max(s.approach_distance / s.approach_speed, 0.1)
        reason, _ = runner.follow('cleaner', np.array([0.0, d2]), np.vstack([q_pre, plan.q[0]]),
                                  stop, tool_face_allowed=True)
        if reason:
            return result('aborted', f'approach: {reason}')
    else:
        d = retime_for_limits(q_now, plan.q[0], vmax, s.free_speed_scale, 0.05)
        reason, _ = runner.follow('cleaner', np.array([0.0, d]), np.vstack([q_now, plan.q[0]]),
                                  stop, tool_face_allowed=True)
        if reason:
            return result('aborted', f'approach: {reason}')

    # contact
    proc = plan.process
    T_part_inv = invert(world.part_pose())
    t, Q, dt = plan.times, plan.q, s.dt
    n = max(1, int(math.ceil(t[-1] / dt - 1e-9)))
    offsets = model.oscillation_offsets(proc, np.arange(n + 1) * dt)
    ray = 0.02 + model.c.max_deviation
    prev_tcp: NDArray | None = None
    q_prev = Q[0]
    forces = []
    runner._wall0 = None
    contact_t0 = runner.time
    wall0, cpu0 = time.perf_counter(), time.thread_time()
    for i in range(1, n + 1):
        if stop():
            runner.hold('cleaner')
            return result('aborted', 'stopped by driver/stop', contact_time=runner.time -
                          contact_t0)
        tau = min(i * dt, t[-1])
        k = min(max(int(np.searchsorted(t, tau, side='right')) - 1, 0), len(t) - 2)
        w = (tau - t[k]) / (t[k + 1] - t[k])
        q_ref = (1 - w) * Q[k] + w * Q[k + 1]
        T_ref = plan.poses[k] if w < 0.5 else plan.poses[k + 1]
        jp = plan.jpinv[k] if w < 0.5 else plan.jpinv[k + 1]
        q_cmd = q_ref + jp @ (T_ref[:3, :3] @ offsets[i])
        qd = (q_cmd - q_prev) / dt
        over = np.abs(qd) / vmax
        if over.max() > s.velocity_tolerance * 1.5:
            j = int(over.argmax())
            runner.hold('cleaner')
            return result('aborted', f'velocity limit exceeded during contact: '
                          f'{cleaner.joint_names[j]} at {abs(qd[j]):.3f} rad/s > '
                          f'{vmax[j]:.3f} rad/s (oscillation too fast?)')
        if ((q_cmd < cleaner.lower) | (q_cmd > cleaner.upper)).any():
            j = int(np.argmax(np.maximum(cleaner.lower - q_cmd, q_cmd - cleaner.upper)))
            runner.hold('cleaner')
            return result('aborted', f'joint limit reached during contact: '
                          f'{cleaner.joint_names[j]} = {q_cmd[j]:.4f} rad')
        q_prev = q_cmd
        with runner.guard():
            runner.drive('cleaner', q_cmd, qd)
            T_tcp = T_part_inv @ world.tcp_pose()   # in the part frame
            z, p_tcp = T_tcp[:3, 2], T_tcp[:3, 3]
            dist = surface.cast(p_tcp - ray * z, z, 2 * ray)
            force = 0.0
            if dist is not None:
                gap = dist - ray     # > 0: the surface lies beyond the tool face
                force = float(model.normal_force(proc, gap)) + model.force_modulation(proc, tau)
                force = max(force, 0.0)
            speed = 0.0
            if prev_tcp is not None:
                v = (p_tcp - prev_tcp) / dt
                speed = float(np.linalg.norm(v - (v @ z) * z))
            prev_tcp = p_tcp
            if dist is not None and force > 0.0:
                stain.abrade(p_tcp + (dist - ray) * z, z, force, speed, dt)
            forces.append(force)
            peak = max(peak, force)
            if on_force is not None:
                on_force(force)
            if force > s.damage_force_limit:
                runner.hold('cleaner')
                return result('aborted', f'contact force {force:.1f} N exceeded the part\'s '
                              f'damage limit {s.damage_force_limit:g} N at t = {tau:.3f} s')
            if i % s.collision_every == 0 or i == n:
                hit_c = runner.collision(tool_face_allowed=True, moving='cleaner')
                if hit_c:
                    runner.hold('cleaner')
                    return result('aborted', hit_c)
    contact_time = runner.time - contact_t0
    contact_wall = time.perf_counter() - wall0
    contact_cpu = time.thread_time() - cpu0
    if on_force is not None:
        on_force(0.0)

    # retract straight back along the tool axis
    q_end = world.joint_positions('cleaner')
    q_up, ok = solve_tcp_ik(robot_ik, plan.poses[-1] @ retract, q_end, s.ik_position_tol,
                            s.ik_orientation_tol, s.ik_max_iterations, s.ik_damping,
                            axis_only=True)
    if ok:
        d = max(s.approach_distance / s.approach_speed, 0.1)
        reason, _ = runner.follow('cleaner', np.array([0.0, d]), np.vstack([q_end, q_up]), stop,
                                  tool_face_allowed=True)
        if reason:
            return result('aborted', f'retract: {reason}')
    mean = float(np.mean(forces)) if forces else 0.0
    return result('succeeded', '', contact_time=contact_time, contact_wall_time=contact_wall,
                  contact_cpu_time=contact_cpu, mean_force=mean)

