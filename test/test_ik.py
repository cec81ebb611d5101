"""Exact numerical IK: tool IK (position + axis cone) and full pose IK, checked by FK."""
from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from cleaning_cell.configured import load_robot
from cleaning_cell.core.geometry.transforms import make_transform, rotation_angle
from cleaning_cell.core.kinematics.ik import (
    fk_tcp,
    seed_configurations,
    solve_pose_ik,
    solve_tool_ik,
)


@pytest.fixture(scope='module', params=['cleaner', 'puma560'])
def robot(request):
    return load_robot(request.param)


def tilt(robot, q, axis):
    return np.arccos(np.clip(fk_tcp(robot, q)[:3, 2] @ axis / np.linalg.norm(axis), -1, 1))


def test_tool_ik_reaches_fk_targets(robot):
    rng = np.random.default_rng(4)
    tol = np.radians(10)
    for _ in range(12):
        q_true = rng.uniform(robot.lower, robot.upper)
        T = fk_tcp(robot, q_true)
        # an axis 8 degrees off the achievable one: still inside the 10 degree cone
        e = np.cross(T[:3, 2], rng.normal(size=3))
        axis = np.cos(np.radians(8)) * T[:3, 2] + np.sin(np.radians(8)) * e / np.linalg.norm(e)
        res = solve_tool_ik(robot, T[:3, 3], axis, tol)
        assert res.success, res
        assert robot.within_limits(res.q, tol=0.0)
        assert np.linalg.norm(fk_tcp(robot, res.q)[:3, 3] - T[:3, 3]) <= 1e-4
        assert res.position_error == pytest.approx(
            np.linalg.norm(fk_tcp(robot, res.q)[:3, 3] - T[:3, 3]), abs=1e-12)
        assert tilt(robot, res.q, axis) <= tol + 1e-6
        assert res.tilt == pytest.approx(tilt(robot, res.q, axis), abs=1e-9)


def test_tool_ik_zero_tolerance_aligns_the_axis(robot):
    rng = np.random.default_rng(8)
    q_true = rng.uniform(robot.lower, robot.upper)
    T = fk_tcp(robot, q_true)
    res = solve_tool_ik(robot, T[:3, 3], T[:3, 2], 0.0)
    assert res.success
    assert tilt(robot, res.q, T[:3, 2]) <= 1e-6


def test_tool_ik_fails_out_of_reach(robot):
    res = solve_tool_ik(robot, [3.0, 0.0, 0.5], [0.0, 0.0, -1.0], np.radians(10), seeds=2)
    assert not res.success
    assert res.position_error > 1.5
    assert res.seeds_tried == 2 + 1          # home + 2 random
    assert robot.within_limits(res.q, tol=0.0)


def test_seed_first_when_it_is_a_solution(robot):
    rng = np.random.default_rng(1)
    q_true = rng.uniform(robot.lower * 0.9, robot.upper * 0.9)
    T = fk_tcp(robot, q_true)
    res = solve_tool_ik(robot, T[:3, 3], T[:3, 2], np.radians(5), q_seed=q_true)
    assert res.success and res.seeds_tried == 1
    assert_allclose(res.q, q_true, atol=1e-6)


def test_seed_configurations_are_inside_limits_and_deterministic(robot):
    A = seed_configurations(robot, 5, 3, q_seed=robot.upper)
    B = seed_configurations(robot, 5, 3, q_seed=robot.upper)
    assert A.shape == (7, robot.nq)
    assert_allclose(A, B)
    assert np.all(A > robot.lower) and np.all(A < robot.upper)
    assert_allclose(A[1], np.clip(robot.home, robot.lower + 1e-7, robot.upper - 1e-7))
    assert not np.allclose(seed_configurations(robot, 5, 4)[1:], A[2:])


def test_pose_ik_reaches_fk_flange_poses(robot):
    rng = np.random.default_rng(6)
    for _ in range(8):
        q_true = rng.uniform(robot.lower, robot.upper)
        T = robot.fk_flange(q_true)
        res = solve_pose_ik(robot, T)
        assert res.success, res
        T_got = robot.fk_flange(res.q)
        assert np.linalg.norm(T_got[:3, 3] - T[:3, 3]) <= 1e-4
        assert rotation_angle(T_got[:3, :3], T[:3, :3]) <= 1e-3
        assert robot.within_limits(res.q, tol=0.0)


def test_pose_ik_fails_for_an_unreachable_pose(robot):
    res = solve_pose_ik(robot, make_transform((2.5, 0, 0.4)), seeds=2)
    assert not res.success and res.position_error > 1.0


def test_invalid_inputs_raise_value_error(robot):
    with pytest.raises(ValueError, match=r'point must be a finite 3-vector, got shape \(2,\)'):
        solve_tool_ik(robot, [0.5, 0.0], [0, 0, -1], 0.1)
    with pytest.raises(ValueError, match='axis must be non-zero'):
        solve_tool_ik(robot, [0.5, 0.0, 0.3], [0, 0, 0], 0.1)
    with pytest.raises(ValueError, match='tol must be >= 0'):
        solve_tool_ik(robot, [0.5, 0.0, 0.3], [0, 0, -1], -0.1)
    with pytest.raises(ValueError, match=r'\(4, 4\) matrix, got \(3, 3\)'):
        solve_pose_ik(robot, np.eye(3))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match='not a rotation matrix'):
        solve_pose_ik(robot, bad)


def test_tool_ik_with_a_margin_stays_inside_it(robot):
    m = np.radians(5.0)
    rng = np.random.default_rng(9)
    lo, hi = robot.lower + m, robot.upper - m
    for _ in range(6):
        q_true = rng.uniform(lo + 0.1, hi - 0.1)
        T = fk_tcp(robot, q_true)
        res = solve_tool_ik(robot, T[:3, 3], T[:3, 2], np.radians(10), margin=m)
        assert res.success, res
        assert np.all(res.q >= lo) and np.all(res.q <= hi)
    S = seed_configurations(robot, 20, 3, q_seed=robot.upper, margin=m)
    assert np.all(S > lo) and np.all(S < hi)
    with pytest.raises(ValueError, match='margin must be'):
        solve_tool_ik(robot, T[:3, 3], T[:3, 2], 0.1, margin=-1.0)


def test_tool_ik_margin_rejects_a_pose_reachable_only_near_a_limit():
    """iiwa q4 fixes the shoulder-wrist distance: 1.5 deg from its limit needs margin < 1.5."""
    iiwa = load_robot('cleaner')
    q = iiwa.home.copy()
    q[3] = -(iiwa.upper[3] - np.radians(1.5))
    T = fk_tcp(iiwa, q)
    assert solve_tool_ik(iiwa, T[:3, 3], T[:3, 2], 0.0, q_seed=q, seeds=2).success
    res = solve_tool_ik(iiwa, T[:3, 3], T[:3, 2], 0.0, q_seed=q, seeds=2,
                        margin=np.radians(5.0))
    assert not res.success
    assert np.all(np.abs(res.q[3]) <= iiwa.upper[3] - np.radians(5.0) + 1e-12)
