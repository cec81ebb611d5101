"""Joint-space solution: IK along paths with continuity, limits, tilt, holder target, timing."""
import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from cleaning_cell.configured import (
    grasp_from_config,
    load_robot,
    pass_planner,
    settings_from_config,
    stain_for,
)
from cleaning_cell.core.geometry.surfaces import make_surface
from cleaning_cell.core.geometry.transforms import invert, make_transform
from cleaning_cell.core.paths.joint_path import (
    PathIk,
    TrackSettings,
    adapt_axes,
    holder_flange_target,
    holder_joint_target,
    reachability_pair,
    retime_start,
    time_path,
)
from cleaning_cell.core.paths.pass_sets import pass_patch_sets
from cleaning_cell.core.paths.tool_path import SurfaceProjector


@pytest.fixture(scope='module')
def cleaner():
    return load_robot('cleaner')


def down_poses(n=30):
    """TCP poses along a 0.29 m line 0.6 m in front of the cleaner, tool pointing down."""
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:, 0, 3] = 0.6
    T[:, 1, 3] = np.linspace(-0.15, 0.14, n)
    T[:, 2, 3] = 0.25
    return T


def test_tracking_a_line_is_continuous_exact_and_inside_limits(cleaner):
    ik = PathIk(cleaner)
    T = down_poses()
    tr = ik.track(T)
    assert tr.ok.all()
    assert tr.new_branch.sum() == 1 and tr.new_branch[0]
    s = ik.settings
    for q, Tk in zip(tr.q, T, strict=True):
        F = cleaner.fk(q)
        assert np.linalg.norm(F[:3, 3] - Tk[:3, 3]) <= s.position_tol
        assert np.arccos(np.clip(F[:3, 2] @ Tk[:3, 2], -1, 1)) <= s.axis_tol
        assert np.all(q >= cleaner.lower + s.limit_margin - 1e-12)
        assert np.all(q <= cleaner.upper - s.limit_margin + 1e-12)
    assert np.abs(np.diff(tr.q, axis=0)).max() <= s.max_joint_step


def test_unreachable_poses_fail_and_are_flagged(cleaner):
    ik = PathIk(cleaner, TrackSettings(restarts=2))
    T = down_poses(6)
    T[2:4, 0, 3] = 2.5                       # 2.5 m away: out of reach
    assert list(ik.reachable(T)) == [True, True, False, False, True, True]
    tr = ik.track(T, skip=~ik.reachable(T))
    assert list(tr.ok) == [True, True, False, False, True, True]
    assert tr.new_branch[4]                  # tracking restarts after the gap
    tr2 = ik.track(T)                        # without the analytic skip: IK itself fails
    assert not tr2.ok[2] and not tr2.ok[3]


def test_time_path_speed_and_joint_limits():
    q = np.zeros((3, 7))
    q[2, 3] = 1.0
    p = np.array([[0, 0, 0], [0.1, 0, 0], [0.1, 0, 0]], float)
    t = time_path(q, p, 0.05, np.full(7, 0.5))
    assert_allclose(t, [0.0, 2.0, 4.0])      # 0.1 m at 0.05 m/s; 1 rad at 0.5 rad/s
    assert_allclose(time_path(q, None, 1.0, np.full(7, 2.0)), [0.0, 1e-3, 0.501])
    with pytest.raises(ValueError, match='velocity_limits must be'):
        time_path(q, p, 0.05, np.full(6, 0.5))


def test_retime_start_stretches_only_the_first_interval():
    q = np.array([[0.0] * 7, [0.1] * 7, [0.3] * 7])
    t = np.array([0.0, 1.0, 3.0])
    # the arm stands 0.2 rad before the planned start: 0.3 rad at 0.05 rad/s = 6 s
    assert_allclose(retime_start(np.full(7, -0.2), q, t, np.full(7, 0.05)), [6.0, 8.0])
    assert_allclose(retime_start(q[0], q, t, np.full(7, 1.0)), [1.0, 3.0])   # as planned
    with pytest.raises(ValueError, match='K >= 2'):
        retime_start(q[0], q[:1], t[:1], np.ones(7))


def test_holder_target_puts_the_part_at_the_setup_pose():
    holder = load_robot('holder')
    grasp = grasp_from_config()
    T_world_part = make_transform((0.0, -0.05, 0.25))
    res = holder_joint_target(holder, T_world_part, grasp)
    assert res.success
    assert_allclose(holder.T_world_base @ holder.fk_flange(res.q) @ grasp, T_world_part,
                    atol=2e-4)
    assert holder.within_limits(res.q)
    T = holder_flange_target(T_world_part, grasp, holder.T_world_base)
    assert_allclose(holder.T_world_base @ T @ grasp, T_world_part, atol=1e-12)
    far = holder_joint_target(holder, make_transform((0.0, -2.0, 0.25)), grasp)
    assert not far.success


def test_adapt_axes_tilts_only_where_needed_and_within_the_cone(cleaner):
    cone = np.radians(9.0)
    axis_test, cone_test = reachability_pair(cleaner, cone)
    rng = np.random.default_rng(0)
    # points near the edge of the workspace, tool pointing down: some need a tilt
    P = np.column_stack([rng.uniform(0.6, 1.05, 400), rng.uniform(-0.3, 0.3, 400),
                         rng.uniform(0.0, 0.3, 400)])
    A = np.tile([0.0, 0.0, -1.0], (400, 1))
    axes, reachable = adapt_axes(axis_test, cone_test, P, A, A, cone, window=1)
    direct = axis_test.check(P, A)
    assert direct.any() and (reachable & ~direct).any() and (~reachable).any()
    assert_allclose(axes[direct], A[direct])                         # untouched
    tilted = reachable & ~direct
    ang = np.arccos(np.clip(np.einsum('ij,ij->i', axes[tilted], A[tilted]), -1, 1))
    assert ang.max() <= cone + 1e-9
    assert axis_test.check(P[tilted], axes[tilted]).all()            # now reachable


# --------------------------------------------------------------------------- whole passes

PARTS = {'demo_bowl': (0.0, -0.05, 0.25), 'sine': (0.07, 0.13, -0.15),
         'hyperboloid': (0.24, -0.04, -0.32)}


@pytest.mark.slow
@pytest.mark.parametrize('name', list(PARTS))
def test_every_waypoint_within_tilt_limits_and_step(name, cleaner):
    mesh = make_surface(name)
    stain = stain_for(name, mesh)
    T_wp = make_transform(PARTS[name])
    planner = pass_planner(mesh, cleaner)
    s = planner.settings
    proj = SurfaceProjector(mesh)
    ids = np.flatnonzero(stain > 0)
    target = pass_patch_sets(ids, stain[ids])[1]                     # pass 2
    plan = planner.plan_pass(T_wp, target, 2, holder=None)
    assert plan.contacts
    T_part_world = invert(T_wp)
    tol = s.tilt_tolerance
    for m in plan.motions:
        assert np.all(m.q >= cleaner.lower) and np.all(m.q <= cleaner.upper)
        assert np.all(np.diff(m.times) > 0)
        vel = np.abs(np.diff(m.q, axis=0)) / np.diff(m.times)[:, None]
        assert np.all(vel <= s.joint_speed * (1 + 1e-9))
    for m in plan.contacts:
        seg = m.segment
        F = np.array([cleaner.fk_world(q) for q in m.q])
        F_part = T_part_world @ F
        # on the path and on the surface
        assert np.linalg.norm(F[:, :3, 3] - m.T_world_tool[:, :3, 3], axis=1).max() <= 2e-4
        _, _, _ = proj.project(F_part[:, :3, 3])
        assert np.abs(proj.height(F_part[:, :3, 3])).max() <= 2e-4
        # tool tilt: against the surface under the footprint, and the face itself
        z = F_part[:, :3, 2]
        tilt_ref = np.arccos(np.clip(-np.einsum('ij,ij->i', z, seg.reference), -1, 1))
        tilt_face = np.arccos(np.clip(-np.einsum('ij,ij->i', z,
                                                 mesh.face_normals[seg.face_ids]), -1, 1))
        assert tilt_ref.max() <= tol, np.degrees(tilt_ref.max())
        assert tilt_face.max() <= tol, np.degrees(tilt_face.max())
        # continuity: no joint step above the configured limit
        for k in range(1, len(m.q)):
            limit = planner.ik.step_limit(m.T_world_tool[k, :3, 2],
                                          m.T_world_tool[k - 1, :3, 2])
            assert np.abs(m.q[k] - m.q[k - 1]).max() <= limit + 1e-12
        # timing from the tool speed v (slower only where a joint limits it)
        ds = np.linalg.norm(np.diff(seg.points, axis=0), axis=1)
        assert np.all(np.diff(m.times) >= ds / planner.process.speed - 1e-12)


def test_unreachable_patches_are_reported_by_id(cleaner):
    mesh = make_surface('demo_bowl')
    # reach alone (the tool-side check off: in this tilted pose it also refuses the few
    # waypoints the arm reaches, the tool's body would touch the wall beside them)
    planner = pass_planner(mesh, cleaner, dataclasses.replace(settings_from_config(),
                                                             tool_side_depth=np.inf))
    c = mesh.face_centroids
    target = np.flatnonzero(np.linalg.norm(c[:, :2] - [0.0, -0.05], axis=1) < 0.06)
    # tilted away from the cleaner: the far side of the bowl is out of reach
    plan = planner.plan_pass(make_transform((0.0, 0.1, 0.35), (-0.6, 0.0, 0.0)), target, 1,
                             holder=None)
    un = plan.unreachable_ids
    assert un.size > 0 and not plan.ok
    assert set(un) <= set(plan.coverage.uncovered_ids) <= set(target)
    assert plan.coverage.coverage < 0.99
    assert plan.dropped_waypoints > 0
    # the reported patches lie where waypoints were dropped, the covered ones where they were
    # executed: farther from the executed paths than the footprint
    done = np.vstack([m.segment.points for m in plan.contacts])
    d_un = np.linalg.norm(c[un][:, None] - done[None], axis=2).min(axis=1)
    assert d_un.min() > planner.settings.raster.footprint_radius


# --- joint-limit margin --------------------------------------------------------------------

def clearance(robot, Q):
    """(K,) rad: each row's smallest distance to a joint limit."""
    Q = np.atleast_2d(Q)
    return np.min(np.minimum(Q - robot.lower, robot.upper - Q), axis=1)


def q4_sweep(cleaner, last_deg=-119.0, n=20):
    """FK poses of home with q4 swept from -100 deg to ``last_deg`` (limit -120 deg): |q4| is
    fixed by the shoulder-wrist distance, so the last waypoints need the margin band."""
    Q = np.tile(cleaner.home, (n, 1))
    Q[:, 3] = np.radians(np.linspace(-100.0, last_deg, n))
    return Q, np.array([cleaner.fk(q) for q in Q])


def test_path_ik_keeps_the_margin_and_stops_where_only_the_margin_band_reaches(cleaner):
    m = np.radians(5.0)
    Q, T = q4_sweep(cleaner)
    free = PathIk(cleaner, TrackSettings(limit_margin=0.0)).track(T, q_start=Q[0])
    assert free.ok.all()                                     # margin 0: all reached
    ik = PathIk(cleaner, TrackSettings(limit_margin=m))
    tr = ik.track(T, q_start=Q[0])
    assert clearance(cleaner, tr.q).min() >= m - 1e-12       # every solution, even failures
    beyond = np.degrees(Q[:, 3]) < -115.0 - 1e-9             # |q4| > 120 - 5 deg
    assert tr.ok[~beyond].all() and not tr.ok[beyond].any()
    assert not ik.reachable(T)[beyond].any()                 # the analytic test agrees


def test_path_ik_solutions_and_witness_seeds_respect_the_margin(cleaner):
    m = np.radians(5.0)
    ik = PathIk(cleaner, TrackSettings(limit_margin=m, restarts=3))
    assert ik.reach.joint_margin == m
    rng = np.random.default_rng(5)
    Q = rng.uniform(cleaner.lower + 0.05, cleaner.upper - 0.05, size=(8, 7))
    for q in Q:
        T = cleaner.fk(q)
        for w in ik._witness(T):                             # swivel mid-arc, inside margin
            assert clearance(cleaner, w)[0] >= m - 1e-9
        q_sol, _, _, ok = ik.solve_restarts(T, cleaner.home)
        assert clearance(cleaner, q_sol)[0] >= m - 1e-12
    # restarts: the most central first, deterministically
    c = ik.clearance(ik._restart_q)
    assert np.all(np.diff(c) <= 0)
    assert_allclose(PathIk(cleaner, ik.settings)._restart_q, ik._restart_q)


def test_margin_comes_from_cell_yaml(cleaner):
    from cleaning_cell.config import load_config

    m = np.radians(load_config('cell.yaml').get_float('reachability.joint_margin_deg'))
    assert settings_from_config().track.limit_margin == pytest.approx(m)
    assert TrackSettings().limit_margin == pytest.approx(np.radians(5.0))
    axis_test, cone_test = reachability_pair(cleaner, np.radians(9.0))
    assert axis_test.joint_margin == cone_test.joint_margin == TrackSettings().limit_margin
