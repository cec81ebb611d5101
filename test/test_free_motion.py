"""Free-space moves: straight when clear, around the part with OMPL otherwise, within the
joint velocity and acceleration limits, deterministic, checked in CellCollision and the sim."""
import copy

import numpy as np
import pytest
from test_collision import CELL, Q_CLEANER, Q_HOLDER, dish, tool_on_part

from cleaning_cell.config import Config, ConfigError, load_config
from cleaning_cell.configured import sim_cell_from_passes
from cleaning_cell.core.motion.free_motion import FreeMotionPlanner
from cleaning_cell.core.motion.timing import check_limits, time_parameterise
from cleaning_cell.settings.motion import cell_collision, free_motion_planner, free_motion_settings
from cleaning_cell.settings.sim import sim_world

#: a cleaner goal under the dish whose straight joint line from home sweeps link 5 through it
Q_BEHIND = np.array([1.07988812, 0.98843945, -0.08323133, -0.69539486, 1.07976272,
                     1.18002324, 0.73181648])


@pytest.fixture(scope='module')
def mesh():
    return dish()


@pytest.fixture(scope='module')
def cc(mesh):
    return cell_collision(CELL, mesh.vertices, mesh.faces)


@pytest.fixture(scope='module')
def planner(cc):
    return free_motion_planner(CELL, cc)


@pytest.fixture(scope='module')
def around(planner):
    return planner.plan('cleaner', Q_CLEANER, Q_BEHIND, Q_HOLDER)


def test_settings_from_config():
    s = free_motion_settings(CELL)
    assert s.planner == 'RRTConnect' and s.max_step <= 0.01 and s.seed == 11
    assert np.allclose(s.velocity_limits['cleaner'][0], np.radians(85.0))
    assert np.allclose(s.acceleration_limits['holder'], np.radians(300.0))
    assert np.isclose(s.joint_margin, np.radians(5.0))
    for field, value, needle in (('max_step', 0.05, 'max_step'), ('planner', 'PRMx', 'planner'),
                                 ('time_limit', -1.0, 'time_limit'), ('seed', 0, 'seed'),
                                 ('velocity_scale', 1.5, 'velocity_scale')):
        data = copy.deepcopy(CELL.data)
        data['motion_planning'][field] = value
        with pytest.raises(ConfigError, match=needle) as err:
            free_motion_settings(Config(data, 'cell.yaml'))
        assert 'cell.yaml' in str(err.value) and str(value) in str(err.value)
    data = copy.deepcopy(CELL.data)
    data['robots']['holder']['acceleration_limits_deg_s2'] = [300.0] * 6 + [-1.0]
    with pytest.raises(ConfigError, match='acceleration_limits_deg_s2'):
        free_motion_settings(Config(data, 'cell.yaml'))


def test_straight_when_clear(planner, cc):
    goal = Q_CLEANER + np.array([0.2, -0.1, 0.0, 0.1, 0.0, 0.0, 0.3])
    r = planner.plan('cleaner', Q_CLEANER, goal, Q_HOLDER)
    assert r.ok and r.method == 'straight', r.reason
    assert len(r.waypoints) == 2 and np.allclose(r.q[0], Q_CLEANER) and np.allclose(r.q[-1], goal)
    assert r.times[0] == 0.0 and np.all(np.diff(r.times) > 0)


def test_around_the_part(around, cc, planner):
    ok, _, why = cc.path_valid('cleaner', np.array([Q_CLEANER, Q_BEHIND]), Q_HOLDER)
    assert not ok and 'part' in why  # the straight line goes through the dish
    r = around
    assert r.ok and r.method == 'rrtconnect', r.reason
    assert r.planning_time < planner.settings.time_limit
    assert np.allclose(r.q[0], Q_CLEANER) and np.allclose(r.q[-1], Q_BEHIND)
    ok, i, why = cc.path_valid('cleaner', r.q, Q_HOLDER, max_step=0.01)
    assert ok, why
    ok, i, why = cc.path_valid('cleaner', r.q, Q_HOLDER, max_step=0.01,
                               margin=planner.settings.collision_margin)
    assert ok, why


def test_around_the_part_in_the_sim(around, mesh, cc):

    world = sim_world(CELL, load_config('sim.yaml'), mesh.vertices, mesh.faces,
                     np.zeros(len(mesh.faces)))
    try:
        world.set_joints('holder', Q_HOLDER)
        samples, _, _ = cc.sample_path('cleaner', around.q, 0.01)
        for q in samples:
            world.set_joints('cleaner', q)
            world.sync_attached()
            assert world.collisions(False, 0.006) == [], q
    finally:
        world.close()


def test_limits(around, planner):
    vel, acc = planner.settings.limits('cleaner')
    v, a = check_limits(around.times, around.q, vel, acc)
    assert v <= 1.0 and a <= 1.0, (v, a)
    assert v > 0.5  # and it does move at speed
    assert np.diff(around.times).max() <= planner.settings.sample_dt + 1e-12
    # the sim's own check: joint speed between consecutive points <= velocity_scale x limit
    speed = np.abs(np.diff(around.q, axis=0)) / np.diff(around.times)[:, None]
    assert (speed <= planner.settings.velocity_scale
            * planner.settings.velocity_limits['cleaner'] + 1e-9).all()


def test_timing_profile():
    W = np.array([[0.0, 0.0], [1.0, 0.2], [1.0, -1.0], [1.001, -1.0], [1.001, -1.0]])
    for vel, acc in (([0.7, 1.0], [5.0, 5.0]), ([0.7, 1.0], [0.5, 0.5]), ([3.0, 3.0], [0.2, 9])):
        t, q = time_parameterise(W, vel, acc, 0.03)
        v, a = check_limits(t, q, vel, acc)
        assert v <= 1.0 and a <= 1.0
        assert np.diff(t).max() <= 0.03 + 1e-12
        for w in W:  # every corner is a sample (stop there)
            assert np.min(np.linalg.norm(q - w, axis=1)) < 1e-12
    t, q = time_parameterise(W[:1], [1.0, 1.0], [1.0, 1.0])
    assert t.shape == (1,) and q.shape == (1, 2)


def test_deterministic(cc):
    a = free_motion_planner(CELL, cc).plan('cleaner', Q_CLEANER, Q_BEHIND, Q_HOLDER)
    b = free_motion_planner(CELL, cc).plan('cleaner', Q_CLEANER, Q_BEHIND, Q_HOLDER)
    assert a.method == b.method == 'rrtconnect'
    assert np.array_equal(a.waypoints, b.waypoints) and np.array_equal(a.q, b.q)
    assert np.array_equal(a.times, b.times)


def test_goal_in_collision(planner, cc, mesh):
    goal = tool_on_part(cc, mesh, 0.01)
    r = planner.plan('cleaner', Q_CLEANER, goal, Q_HOLDER)
    assert not r.ok and 'goal in collision' in r.reason and 'part' in r.reason
    r = planner.plan('cleaner', Q_CLEANER, tool_on_part(cc, mesh, -0.002), Q_HOLDER)
    assert not r.ok and 'closer than the collision margin (5 mm)' in r.reason
    assert r.planning_time < planner.settings.time_limit
    assert r.q.shape == (0, 7)
    out = Q_CLEANER.copy()
    out[3] = -2.5  # beyond joint 4's limit (2.09 rad)
    r = planner.plan('cleaner', Q_CLEANER, out, Q_HOLDER)
    assert not r.ok and 'joint limits' in r.reason
    at_limit = Q_CLEANER.copy()
    at_limit[5] = cc.upper['cleaner'][5] + 1e-4  # a measured start overshooting a limit
    r = planner.plan('cleaner', at_limit, Q_CLEANER, Q_HOLDER)
    assert r.ok and np.isclose(r.q[0, 5], cc.upper['cleaner'][5]), r.reason


def test_time_limit(cc):
    import dataclasses

    s = dataclasses.replace(free_motion_settings(CELL), time_limit=0.05)
    r = FreeMotionPlanner(cc, s).plan('cleaner', Q_CLEANER, Q_BEHIND, Q_HOLDER)
    if not r.ok:  # RRTConnect may be that quick; if not, it says why, in time
        assert 'no path' in r.reason and r.method == 'rrtconnect', r.reason
    assert r.planning_time < 0.05 + 0.1


def test_escape_from_contact(planner, cc, mesh):
    start = tool_on_part(cc, mesh, 0.002)
    r = planner.plan('cleaner', start, Q_CLEANER, Q_HOLDER)
    assert not r.ok and 'start in collision' in r.reason and 'tool tip' in r.reason
    r = planner.plan('cleaner', start, Q_CLEANER, Q_HOLDER, tool_contact_first=0.05)
    assert r.ok, r.reason
    ok, _, why = cc.path_valid('cleaner', r.q, Q_HOLDER, tool_contact_first=0.05)
    assert ok, why


def test_job_port(planner, cc, mesh):
    """The FreeMotions port of core/job: path_valid(arm, Q, q_other, tool_contact_first) and
    set_grasp."""
    start = tool_on_part(cc, mesh, 0.002)
    Q = np.array([start, Q_CLEANER])
    assert not planner.path_valid('cleaner', Q, Q_HOLDER)[0]
    assert planner.path_valid('cleaner', Q, Q_HOLDER, 0.05)[0]
    grasp = cc.T_flange_part
    try:
        planner.set_grasp(grasp @ np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, -0.05],
                                            [0, 0, 0, 1]]))
        assert cc.is_valid(Q_HOLDER, start)  # the part moved away from the tool
    finally:
        planner.set_grasp(grasp)
    assert not cc.is_valid(Q_HOLDER, start)


def test_holder_setup_change(planner, cc):
    goal = Q_HOLDER + np.array([0.3, 0.1, -0.2, 0.2, 0.4, -0.3, 1.0])
    assert cc.is_valid(goal, Q_CLEANER, margin=0.005)
    r = planner.plan_holder(Q_HOLDER, goal, Q_CLEANER)
    assert r.ok and r.arm == 'holder', r.reason
    ok, _, why = cc.path_valid('holder', r.q, Q_CLEANER)
    assert ok, why
    vel, acc = planner.settings.limits('holder')
    assert max(check_limits(r.times, r.q, vel, acc)) <= 1.0


def test_executes_in_the_sim_cell(planner, mesh):
    """The SimCell runs the planned trajectories of both arms (its velocity and collision
    checks), and refuses the straight line through the dish."""

    sim = sim_cell_from_passes(mesh.vertices, mesh.faces, np.zeros(len(mesh.faces)))
    try:
        names = sim.world.arms['cleaner'].joint_names
        q_holder = sim.world.joint_positions('holder')
        for goal in (Q_BEHIND, Q_CLEANER):
            r = planner.plan('cleaner', sim.world.joint_positions('cleaner'), goal, q_holder)
            assert r.ok and r.method == 'rrtconnect', r.reason
            res = sim.move_joints('cleaner', names, r.times[1:], r.q[1:])
            assert res.outcome == 'succeeded', res.reason
            assert np.allclose(sim.world.joint_positions('cleaner'), goal, atol=1e-3)
        # a setup change: the holder moves the part while the cleaner waits at home
        goal = Q_HOLDER + np.array([0.3, 0.1, -0.2, 0.2, 0.4, -0.3, 1.0])
        r = planner.plan_holder(sim.world.joint_positions('holder'), goal,
                                sim.world.joint_positions('cleaner'))
        assert r.ok, r.reason
        res = sim.move_joints('holder', sim.world.arms['holder'].joint_names, r.times[1:],
                              r.q[1:])
        assert res.outcome == 'succeeded', res.reason
        r = planner.plan_holder(goal, Q_HOLDER, Q_CLEANER)
        res = sim.move_joints('holder', sim.world.arms['holder'].joint_names, r.times[1:],
                              r.q[1:])
        assert res.outcome == 'succeeded', res.reason
        t, q = time_parameterise(np.array([Q_CLEANER, Q_BEHIND]),
                                 *planner.settings.limits('cleaner'), 0.04)
        res = sim.move_joints('cleaner', names, t[1:], q[1:])
        assert res.outcome == 'aborted' and 'part' in res.reason
    finally:
        sim.close()
