"""Reachability: the analytic iiwa / Puma tests against exact IK, the cone, reachable_patches."""
from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from cleaning_cell.config import Config, load_config
from cleaning_cell.configured import load_robot
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.kinematics.ik import fk_tcp, solve_tool_ik
from cleaning_cell.core.kinematics.reach_iiwa import IiwaReachability, iiwa_geometry
from cleaning_cell.core.kinematics.reach_puma import PumaReachability, puma_geometry
from cleaning_cell.core.kinematics.reachability import (
    ExactReachability,
    Reachability,
    cone_basis,
    reachable_patches,
)
from cleaning_cell.core.kinematics.registry import make_reachability
from cleaning_cell.settings.kinematics import reachability_from_config

TOL = 10.0


@pytest.fixture(scope='module')
def iiwa():
    return load_robot('cleaner')


@pytest.fixture(scope='module')
def puma():
    return load_robot('puma560')


@pytest.fixture(scope='module', params=['cleaner', 'puma560'])
def robot(request):
    return load_robot(request.param)


def sine_grid(n: int = 25, size: float = 1.6):
    """z = 0.125 (sin(2 pi x / 0.8) + sin(2 pi y / 0.8)) on a size x size grid: V, F, N (up)."""
    x = np.linspace(-size / 2, size / 2, n)
    X, Y = np.meshgrid(x, x, indexing='ij')
    Z = 0.125 * (np.sin(2 * np.pi * X / 0.8) + np.sin(2 * np.pi * Y / 0.8))
    V = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    i = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]).ravel()
    F = np.concatenate([np.stack([i, i + n, i + 1], 1), np.stack([i + 1, i + n, i + n + 1], 1)])
    N = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    N /= np.linalg.norm(N, axis=1)[:, None]
    N[N[:, 2] < 0] *= -1
    return V, F, N


def tilted(axes: np.ndarray, angles: np.ndarray, rng) -> np.ndarray:
    """Each unit axis (N, 3) turned by angles (N,) rad in a random direction."""
    e1, e2 = cone_basis(axes)
    ph = rng.uniform(0, 2 * np.pi, len(axes))
    return (np.cos(angles)[:, None] * axes
            + np.sin(angles)[:, None] * (np.cos(ph)[:, None] * e1 + np.sin(ph)[:, None] * e2))


def fk_targets(robot, n: int, rng):
    Q = rng.uniform(robot.lower, robot.upper, size=(n, robot.nq))
    T = np.array([fk_tcp(robot, q) for q in Q])
    return T[:, :3, 3], T[:, :3, 2], Q


def near_workspace(robot, reach, n: int, rng):
    """Points around the workspace boundary: FK targets pushed by up to 15 cm, axes tilted."""
    P, Z, _ = fk_targets(robot, n, rng)
    P = P + rng.normal(0.0, 0.07, P.shape)
    A = tilted(Z, rng.uniform(0, 2.0 * reach.tol, n), rng)
    return P, A


# --- the interface -------------------------------------------------------------------------

def test_make_reachability_dispatches_by_robot_kind(iiwa, puma):
    fast = make_reachability(iiwa, 'fast', TOL)
    assert isinstance(fast, IiwaReachability) and isinstance(fast, Reachability)
    assert isinstance(make_reachability(puma), PumaReachability)
    assert isinstance(make_reachability(iiwa, 'exact', 5.0), ExactReachability)
    with pytest.raises(ValueError, match=r"one of \['fast', 'exact'\], got 'magic'"):
        make_reachability(iiwa, 'magic')
    with pytest.raises(ValueError, match=r'tilt_tolerance_deg must be in \[0, 90\), got 95'):
        make_reachability(iiwa, 'fast', 95)


def test_structure_checks_reject_the_other_robot(iiwa, puma):
    with pytest.raises(ValueError, match='not an iiwa-like arm'):
        iiwa_geometry(puma)
    with pytest.raises(ValueError, match='not a Puma-like arm'):
        puma_geometry(iiwa)
    g = iiwa_geometry(iiwa)
    assert_allclose([*g.S, g.a, g.b, g.L], [0, 0, 0.36, 0.42, 0.40, 0.081 + 0.145], atol=1e-9)
    assert g.r_min == pytest.approx(np.sqrt(0.42 ** 2 + 0.40 ** 2 - 0.42 * 0.40))
    p = puma_geometry(puma)
    assert_allclose([p.a2, p.a3, p.d3, p.d4, p.L], [0.4318, 0.0203, 0.15005, 0.4318, 0.145])


def test_from_config_reads_method_and_tolerance(iiwa):
    cfg = load_config('cell.yaml')
    reach = reachability_from_config(iiwa, cfg)
    assert isinstance(reach, IiwaReachability)
    assert reach.tilt_tolerance_deg == cfg.get_float('tool.tilt_tolerance_deg')
    exact = reachability_from_config(iiwa, cfg, method='exact')
    assert exact.seeds == cfg.get_int('reachability.exact_seeds')
    assert exact.rng_seed == cfg.get_int('reachability.exact_seed')
    data = {'tool': {'tilt_tolerance_deg': 5.0}, 'reachability': {'method': 'bogus'}}
    with pytest.raises(ValueError, match="reachability.method.*'bogus'"):
        reachability_from_config(iiwa, Config(data, 'x.yaml'))


def test_invalid_inputs_name_the_shape(robot):
    reach = make_reachability(robot)
    with pytest.raises(ValueError, match=r'points must have shape \(N, 3\), got \(5, 2\)'):
        reach.check(np.zeros((5, 2)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r'axes must have shape \(N, 3\), got \(4, 3, 1\)'):
        reach.check(np.zeros((4, 3)), np.zeros((4, 3, 1)))
    with pytest.raises(ValueError, match=r'same N'):
        reach.check(np.zeros((4, 3)), np.ones((3, 3)))
    with pytest.raises(ValueError, match='axes must be non-zero; row 1'):
        reach.check(np.ones((2, 3)), [[0, 0, 1], [0, 0, 0]])
    with pytest.raises(ValueError, match=r'non-finite values \(row 0\)'):
        reach.check([[np.nan, 0, 0]], [[0, 0, 1]])


def test_axes_are_normalised_and_checks_counted(robot):
    reach = make_reachability(robot)
    rng = np.random.default_rng(3)
    P, A = near_workspace(robot, reach, 300, rng)
    ok = reach.check(P, A)
    assert 0.1 < ok.mean() < 0.95                      # a mix: the comparison means something
    assert_array_equal(reach.check(P, 3.7 * A), ok)      # non-unit axes are normalised
    assert reach.n_vertex_checks == 600
    assert reach.check(np.zeros((0, 3)), np.zeros((0, 3))).shape == (0,)


# --- the analytic tests are exact for one tool direction -----------------------------------

def test_fk_targets_are_always_reachable_and_witnessed(robot):
    """Every pose the arm can take is reachable at tolerance 0, and the witness q is confirmed
    by FK: the analytic reduction loses nothing and invents nothing."""
    reach = make_reachability(robot, 'fast', 0.0)
    P, Z, _ = fk_targets(robot, 600, np.random.default_rng(21))
    assert reach.check(P, Z).all()
    ok, Q = reach.witness(P[:150], Z[:150])
    assert ok.all()
    for p, z, q in zip(P[:150], Z[:150], Q, strict=True):
        T = fk_tcp(robot, q)
        assert np.linalg.norm(T[:3, 3] - p) < 1e-6 and T[:3, 2] @ z > 1 - 1e-9


def test_iiwa_wrist_straight_above_the_shoulder(iiwa):
    """Degenerate swivel circle axis (S-W vertical): still decided and witnessed."""
    reach = make_reachability(iiwa, 'fast', 0.0)
    for d in ([1.0, 0.0, 0.0], [0.6, 0.0, 0.8], [0.0, 0.0, 1.0]):
        d = np.asarray(d)
        p = reach.shoulder + [0.0, 0.0, 0.6] + reach.geometry.L * d
        ok, Q = reach.witness(p, d)
        assert ok[0]
        assert_allclose(fk_tcp(iiwa, Q[0])[:3, 3], p, atol=1e-6)


def test_single_direction_test_agrees_with_exact_ik(robot):
    """Tolerance 0: fast and exact IK give the same answer on points around the workspace."""
    rng = np.random.default_rng(5)
    fast = make_reachability(robot, 'fast', 0.0)
    P, A = near_workspace(robot, fast, 60, rng)
    ok_fast = fast.check(P, A)
    exact = make_reachability(robot, 'exact', 0.0, seeds=12, witness=fast)
    ok_exact = exact.check(P, A)
    assert 0.2 < ok_fast.mean() < 0.9
    assert_array_equal(ok_fast, ok_exact)


def test_iiwa_joint_gaps_never_block_a_goal(iiwa):
    """q1, q3, q5 limits are +-170 deg; FK of a pose with one of them at 180 deg (inside the
    gap) is still reachable within the limits, as the flip argument says; exact IK finds it."""
    rng = np.random.default_rng(9)
    fast = make_reachability(iiwa, 'fast', 0.0)
    # the flip identities themselves
    for j in (0, 2, 4):
        q = rng.uniform(iiwa.lower, iiwa.upper)
        f = q.copy()
        f[j] += np.pi
        f[j + 1] *= -1
        f[j + 2] += np.pi
        assert_allclose(iiwa.fk_flange(f), iiwa.fk_flange(q), atol=1e-12)
    for j in (0, 2, 4):
        for _ in range(3):
            q = rng.uniform(iiwa.lower * 0.8, iiwa.upper * 0.8)
            q[j] = np.pi
            T = fk_tcp(iiwa, q)
            assert fast.check(T[:3, 3], T[:3, 2])[0]
            res = solve_tool_ik(iiwa, T[:3, 3], T[:3, 2], 0.0, seeds=12)
            assert res.success and iiwa.within_limits(res.q, tol=0.0)


# --- the cone ------------------------------------------------------------------------------

def test_fast_agrees_with_exact_on_random_points(robot):
    """~200 (iiwa) / 120 (Puma) points around the workspace at 10 degrees: every fast positive
    has a confirmed witness (no false positive) and exact IK finds nothing fast rejected."""
    n = 200 if robot.kind == 'iiwa' else 120
    rng = np.random.default_rng(12)
    fast = make_reachability(robot, 'fast', TOL)
    P, A = near_workspace(robot, fast, n, rng)
    ok_fast = fast.check(P, A)
    ok_w, _ = fast.witness(P, A)
    assert_array_equal(ok_w, ok_fast)
    exact = make_reachability(robot, 'exact', TOL, seeds=6)
    ok_exact = exact.check(P, A)
    assert 0.3 < ok_fast.mean() < 0.9
    assert not np.any(ok_exact & ~ok_fast)               # fast false negatives
    assert np.mean(ok_fast == ok_exact) >= 0.97          # exact misses count against fast


def test_far_point_false_front_point_true(iiwa, puma):
    down = [0.0, 0.0, -1.0]
    for robot, front in ((iiwa, [0.6, 0.0, 0.3]), (puma, [0.6, 0.0, 0.5])):
        reach = make_reachability(robot, 'fast', TOL)
        assert_array_equal(reach.check([[3.0, 0.0, 0.3], front], [down, down]), [False, True])


def test_tilt_tolerance_changes_a_reach_limited_case(iiwa):
    """Axis down, wrist centre 1 cm beyond r_max when the tool is vertical: unreachable with
    tolerance 0, reachable when the tool may lean 10 degrees toward the robot."""
    g = iiwa_geometry(iiwa)
    p = np.array([g.r_max + 0.01, 0.0, g.S[2] - g.L])
    down = np.array([0.0, 0.0, -1.0])
    assert not make_reachability(iiwa, 'fast', 0.0).check(p, down)[0]
    assert not solve_tool_ik(iiwa, p, down, 0.0).success
    assert make_reachability(iiwa, 'fast', 10.0).check(p, down)[0]
    res = solve_tool_ik(iiwa, p, down, np.radians(10))
    assert res.success and res.tilt > np.radians(5)


def test_directions_stay_in_the_cone(robot):
    reach = make_reachability(robot, 'fast', TOL)
    P, A = near_workspace(robot, reach, 400, np.random.default_rng(17))
    ok, D = reach.directions(P, A)
    cosang = np.einsum('ij,ij->i', D[ok], A[ok] / np.linalg.norm(A[ok], axis=1)[:, None])
    assert np.all(cosang >= np.cos(reach.tol) - 1e-12)
    assert np.isnan(D[~ok]).all()
    assert ok.sum() > 100


# --- reachable_patches ---------------------------------------------------------------------

def test_reachable_patches_all_three_vertices(iiwa):
    reach = make_reachability(iiwa, 'fast', TOL)
    V = np.array([[0.55, -0.05, 0.2], [0.65, -0.05, 0.2], [0.6, 0.05, 0.2], [3.0, 0.0, 0.2]])
    F = np.array([[0, 1, 2], [0, 1, 3]])
    N = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    assert_array_equal(reachable_patches(reach, np.eye(4), V, F, N), [True, False])
    assert_array_equal(reachable_patches(reach, np.eye(4), V, F, N, patch_ids=[1]), [False])
    # the part 3 m away: nothing reachable
    assert not reachable_patches(reach, make_transform((3, 0, 0)), V, F, N).any()
    assert reach.n_vertex_checks == 6 + 3 + 6


def test_reachable_patches_matches_vertex_checks_on_a_sine_part(robot):
    reach = make_reachability(robot, 'fast', TOL)
    V, F, N = sine_grid(25)
    T = make_transform((0.7, 0.1, 0.2 if robot.kind == 'iiwa' else 0.45), (0, 0, 0.4))
    got = reachable_patches(reach, T, V, F, N)
    assert got.shape == (len(F),) and got.dtype == bool
    P = V[F.reshape(-1)] @ T[:3, :3].T + T[:3, 3]
    A = np.repeat(-(N @ T[:3, :3].T), 3, axis=0)
    per_vertex = make_reachability(robot, 'fast', TOL).check(P, A).reshape(-1, 3)
    assert_array_equal(got, per_vertex.all(axis=1))
    assert 0.05 < got.mean() < 0.95
    ids = np.flatnonzero(got)[:5].tolist() + np.flatnonzero(~got)[:5].tolist()
    assert_array_equal(reachable_patches(reach, T, V, F, N, patch_ids=ids), got[ids])


def test_reachable_patches_rejects_bad_meshes(iiwa):
    reach = make_reachability(iiwa)
    V, F, N = sine_grid(5)
    with pytest.raises(ValueError, match=r'T_base_part must have shape \(4, 4\), got \(3, 3\)'):
        reachable_patches(reach, np.eye(3), V, F, N)
    with pytest.raises(ValueError, match=r'vertices must have shape \(V, 3\), got \(25, 2\)'):
        reachable_patches(reach, np.eye(4), V[:, :2], F, N)
    with pytest.raises(ValueError, match=r'normals must have shape \(32, 3\)'):
        reachable_patches(reach, np.eye(4), V, F, N[:3])
    with pytest.raises(ValueError, match=r'patch_ids must be integer face indices in \[0, 32\)'):
        reachable_patches(reach, np.eye(4), V, F, N, patch_ids=[40])
    with pytest.raises(ValueError, match=r'faces index vertices outside \[0, 25\)'):
        reachable_patches(reach, np.eye(4), V, F + 20, N)


# --- joint-limit margin --------------------------------------------------------------------

MARGIN = np.radians(5.0)


def clearance(robot, Q):
    """(K,) rad: each row's smallest distance to a joint limit."""
    Q = np.atleast_2d(Q)
    return np.min(np.minimum(Q - robot.lower, robot.upper - Q), axis=1)


def test_margin_witnesses_stay_the_margin_inside_every_limit(robot):
    fast = make_reachability(robot, 'fast', TOL, joint_margin=MARGIN)
    rng = np.random.default_rng(11)
    P, Z, _ = fk_targets(robot, 400, rng)
    A = tilted(Z, rng.uniform(0, fast.tol, len(P)), rng)
    ok, Q = fast.witness(P, A)
    assert ok.mean() > 0.9
    assert clearance(robot, Q[ok]).min() >= MARGIN - 1e-9
    assert np.isnan(Q[~ok]).all()
    # the margin only removes points: everything reachable with it is reachable without
    assert not (fast.check(P, A) & ~make_reachability(robot, 'fast', TOL).check(P, A)).any()


def test_iiwa_joints_1_3_5_near_their_limits_still_never_block(iiwa):
    """q1, q3, q5 at 167 deg (inside the 5-degree margin band of 170): the flips q + pi land
    inside [lo + m, hi - m], so the pose stays reachable and the witness is clear of it."""
    fast = make_reachability(iiwa, 'fast', 0.0, joint_margin=MARGIN)
    rng = np.random.default_rng(2)
    Q = rng.uniform(iiwa.lower + 0.2, iiwa.upper - 0.2, size=(60, 7))
    Q[:, 1] = rng.uniform(0.3, 1.5, 60)
    Q[:, 3] = rng.uniform(0.5, 1.5, 60)
    Q[:, 5] = rng.uniform(0.3, 1.5, 60)
    for j in (0, 2, 4):
        Q[:, j] = np.radians(167.0) * np.sign(rng.uniform(-1, 1, 60))
    T = np.array([iiwa.fk(q) for q in Q])
    ok, W = fast.witness(T[:, :3, 3], T[:, :3, 2])
    assert ok.all()
    assert clearance(iiwa, W).min() >= MARGIN - 1e-9


def iiwa_pose_near_q4_limit(iiwa, within_deg):
    q = iiwa.home.copy()
    q[3] = -(iiwa.upper[3] - np.radians(within_deg))     # |q4| fixed by |W - S|: no swivel
    T = iiwa.fk(q)
    return T[:3, 3], T[:3, 2]


def test_a_pose_only_within_3_deg_of_a_limit_needs_margin_0(iiwa):
    p, z = iiwa_pose_near_q4_limit(iiwa, 1.5)
    for kw in ({}, dict(seeds=4)):
        method = 'exact' if kw else 'fast'
        assert make_reachability(iiwa, method, 0.0, joint_margin=0.0, **kw).check(p, z)[0]
        assert not make_reachability(iiwa, method, 0.0, joint_margin=MARGIN, **kw).check(p, z)[0]
    # 8 deg inside the limit: reachable with the margin, and the witness keeps it
    p, z = iiwa_pose_near_q4_limit(iiwa, 8.0)
    ok, Q = make_reachability(iiwa, 'fast', 0.0, joint_margin=MARGIN).witness(p, z)
    assert ok[0] and clearance(iiwa, Q)[0] >= MARGIN - 1e-9


def test_iiwa_geometry_with_margin(iiwa):
    g0, g5 = iiwa_geometry(iiwa), iiwa_geometry(iiwa, MARGIN)
    assert_allclose([g5.q2max, g5.q4max, g5.q6max],
                    np.array([g0.q2max, g0.q4max, g0.q6max]) - MARGIN)
    assert g5.r_min > g0.r_min and g5.r_max == g0.r_max
    with pytest.raises(ValueError, match='must span at least pi'):
        iiwa_geometry(iiwa, np.radians(80.0))
    with pytest.raises(ValueError, match='joint_margin must be'):
        make_reachability(iiwa, 'fast', TOL, joint_margin=-0.1)


def test_swivel_is_the_middle_of_the_feasible_arc():
    from cleaning_cell.core.kinematics.reach_iiwa import arc_middle

    assert arc_middle(0.0, 1.0, 0.5, 1.0) == pytest.approx(0.25)
    # one arc is the whole circle: the other's middle, also across +-pi
    assert arc_middle(0.0, np.pi, 3.0, 0.5) == pytest.approx(3.0)
    assert arc_middle(3.0, 0.5, -3.0, 0.5) % (2 * np.pi) == pytest.approx(np.pi)
    assert arc_middle(0.0, 0.2, 2.0, 0.2) is None


def test_margin_is_read_from_cell_yaml(iiwa, puma):
    cfg = load_config('cell.yaml')
    m = np.radians(cfg.get_float('reachability.joint_margin_deg'))
    assert m == pytest.approx(MARGIN)
    assert reachability_from_config(iiwa, cfg).joint_margin == pytest.approx(m)
    assert reachability_from_config(puma, cfg).joint_margin == pytest.approx(m)
    assert reachability_from_config(iiwa, cfg, method='exact').joint_margin == pytest.approx(m)
    data = {'tool': {'tilt_tolerance_deg': 5.0},
            'reachability': {'method': 'fast', 'joint_margin_deg': 2.0}}
    assert reachability_from_config(iiwa, Config(data, 'x.yaml')).joint_margin == \
        pytest.approx(np.radians(2.0))
