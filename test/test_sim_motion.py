"""Sim motion: bad joint trajectories and contact paths are refused with a named reason before
anything moves; collisions, the damage force and a stop abort a running motion."""
import numpy as np
import pytest
from processes import process

from cleaning_cell.config import load_config
from cleaning_cell.configured import sim_cell_from_passes
from cleaning_cell.core.geometry.surfaces import make_surface
from cleaning_cell.settings.sim import motion_settings
from cleaning_cell.sim.motion import RefusedError, canonical_trajectory

pytestmark = pytest.mark.slow

NAMES = [f'a{i}' for i in range(1, 8)]
LO, HI, VMAX = -np.full(7, 2.0), np.full(7, 2.0), np.full(7, 1.0)


@pytest.fixture(scope='module')
def mesh():
    return make_surface('demo_bowl')


@pytest.fixture(scope='module')
def cell(mesh):
    c = mesh.face_centroids
    passes = np.where(np.linalg.norm(c[:, :2] - [0.08, 0.0], axis=1) < 0.04, 1, 0)
    cell = sim_cell_from_passes(mesh.vertices, mesh.faces, passes)
    yield cell
    cell.close()


@pytest.fixture
def settings():
    return motion_settings(load_config('sim.yaml'), load_config('trajectory.yaml'))


def check(settings, names, times, positions):
    return canonical_trajectory(names, times, positions, NAMES, np.zeros(7), LO, HI, VMAX,
                                settings)


def test_trajectory_is_reordered_and_starts_at_the_current_position(settings):
    order = [6, 5, 4, 3, 2, 1, 0]
    target = np.linspace(0.1, 0.7, 7)
    t, Q = check(settings, [NAMES[i] for i in order], [1.0], [target[order]])
    np.testing.assert_array_equal(t, [0.0, 1.0])
    np.testing.assert_allclose(Q, [np.zeros(7), target])


@pytest.mark.parametrize('names,times,positions,message', [
    (['x1'] + NAMES[1:], [1.0], [np.zeros(7)], "unknown joint names ['x1']"),
    (NAMES[:6] + ['a1'], [1.0], [np.zeros(7)], "duplicate joint names ['a1']"),
    (NAMES[:6], [1.0], [np.zeros(6)], "missing joints ['a7']"),
    (NAMES, [1.0], [[0, 0, np.nan, 0, 0, 0, 0]], 'point 0 joint a3 is nan (NaN or inf)'),
    (NAMES, [1.0, 1.0], [np.zeros(7)] * 2, 'strictly increasing'),
    (NAMES, [], np.zeros((0, 7)), 'no points'),
    (NAMES, [2.0], [[0, 0, 0, 2.5, 0, 0, 0]],
     'joint limit exceeded: point 0 a4 = 2.5000 rad outside [-2.0000, 2.0000]'),
    (NAMES, [0.5], [[0, 0, 0, 0, 0, 1.0, 0]],
     'velocity limit exceeded: segment 0->1 needs a6 at 2.000 rad/s > limit 1.000 rad/s'),
    (NAMES, [0.0, 1.0], [[0.5] + [0] * 6, [0.5] + [0] * 6],
     'first point at t = 0 is 0.5000 rad from the current a1 position'),
])
def test_bad_trajectories_are_refused_with_the_reason(settings, names, times, positions,
                                                      message):
    with pytest.raises(RefusedError) as err:
        check(settings, names, times, positions)
    assert message in str(err.value)


def test_refused_commands_move_nothing(cell):
    q = {a: cell.joint_positions(a) for a in ('holder', 'cleaner')}
    names = cell.joint_names('holder')
    res = cell.move_joints('holder', names, [0.05], [q['holder'] + 0.5])
    assert res.outcome == 'refused' and 'velocity limit' in res.reason
    res = cell.move_joints('gripper', names, [1.0], [q['holder']])
    assert res.outcome == 'refused' and "unknown arm 'gripper'" in res.reason
    for a in q:
        np.testing.assert_array_equal(cell.joint_positions(a), q[a])


def go_home(cell, arm, q0):
    """Lift the cleaner's tool 10 cm along its axis, then joint-move to q0."""
    from cleaning_cell.core.geometry.transforms import make_transform  # noqa: PLC0415
    from cleaning_cell.sim.motion import solve_tcp_ik  # noqa: PLC0415

    names = cell.joint_names(arm)
    if arm == 'cleaner':
        q_up, ok = solve_tcp_ik(cell.robots[arm], cell.tcp_pose(arm) @ make_transform(
            (0.0, 0.0, -0.1)), cell.joint_positions(arm))
        assert ok
        res = cell.move_joints(arm, names, [1.0], [q_up])
        assert res.ok, res
    res = cell.move_joints(arm, names, [2.0], [q0])
    assert res.ok, res


def contact_poses(cell, mesh, lift=0.0, n=21):
    from test_sim_cell import path_on_part  # noqa: PLC0415

    poses, _ = path_on_part(mesh, cell.part_pose(), np.linspace(0.05, 0.11, n), 0.0)
    out = poses.copy()
    out[:, :3, 3] -= lift * out[:, :3, 2]
    return out


def test_contact_refusals_name_the_problem(cell, mesh):
    q = cell.joint_positions('cleaner')
    poses = contact_poses(cell, mesh)
    t = np.linspace(0, 3, len(poses))
    cases = [
        (t, poses, process(normal_force=45.0),
         "normal_force 45 N above the part's damage limit 40 N"),
        (t, contact_poses(cell, mesh, lift=0.03), process(), 'pose 0 is off the part'),
        (np.linspace(0, 0.01, len(poses)), poses, process(), 'm/s > 0.5 m/s'),
        (t[::-1], poses, process(), 'stamps must increase'),
        (t[:1], poses[:1], process(), 'at least 2 poses'),
    ]
    tilted = poses.copy()
    R = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)   # tool axis turned 90 deg
    tilted[:, :3, :3] = tilted[:, :3, :3] @ R
    cases.append((t, tilted, process(), 'deg from the surface normal'))
    for times, P, proc, message in cases:
        res = cell.run_contact_path(times, P, proc)
        assert res.outcome == 'refused', (message, res)
        assert message in res.reason, (message, res.reason)
        np.testing.assert_array_equal(cell.joint_positions('cleaner'), q)


def test_untimed_path_is_timed_at_the_process_speed(cell, mesh):
    q0 = cell.joint_positions('cleaner')
    poses = contact_poses(cell, mesh)
    length = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum()
    res = cell.run_contact_path(np.zeros(len(poses)), poses,
                                process(speed=0.05, oscillation='none'))
    assert res.ok, res
    assert res.values['contact_time'] == pytest.approx(length / 0.05, abs=0.02)
    assert res.peak_force == pytest.approx(10.0, abs=1.5)
    assert res.values['mean_force'] == pytest.approx(10.0, abs=1.0)
    go_home(cell, 'cleaner', q0)


def test_pressing_through_the_part_is_aborted_at_the_damage_limit(cell, mesh):
    q0 = cell.joint_positions('cleaner')
    poses = contact_poses(cell, mesh, lift=-0.004)        # 4 mm into the part
    res = cell.run_contact_path(np.zeros(len(poses)), poses,
                                process(normal_force=30.0, stiffness_z=5000.0))
    assert res.outcome == 'aborted' and 'damage limit 40 N' in res.reason, res
    assert res.peak_force > 40.0
    go_home(cell, 'cleaner', q0)


def test_collision_with_the_table_stops_the_motion(cell):
    q0 = cell.joint_positions('holder')
    names = cell.joint_names('holder')
    down = q0.copy()
    down[1] = -2.09 if q0[1] < 0 else 2.09     # fold the shoulder towards the table
    down[3] = 0.0
    res = cell.move_joints('holder', names, [4.0], [down])
    assert res.outcome == 'aborted' and res.reason.startswith('collision:'), res
    assert 'table' in res.reason
    assert res.duration < 4.0
    back = cell.move_joints('holder', names, [4.0], [q0])
    assert back.ok, back


def test_stop_aborts(cell):
    q0 = cell.joint_positions('holder')
    names = cell.joint_names('holder')
    target = q0.copy()
    target[6] += 0.2
    calls = []

    def stop():
        calls.append(1)
        return len(calls) > 30
    res = cell.move_joints('holder', names, [2.0], [target], stop=stop)
    assert res.outcome == 'aborted' and res.reason == 'stopped by driver/stop'
    moved = cell.joint_positions('holder')
    assert 0.0 < abs(moved[6] - q0[6]) < 0.2
    assert cell.move_joints('holder', names, [1.0], [q0]).ok


# ------------------------------------------------------------------ leaving a contact (issue 11)

def arm_in_part(cell):
    """(q0, q_in, q_far): the cleaner's free start q0, q_in a few mm into the part along the
    joint segment q0 -> q_far on which an arm link (not the tool) first touches the part."""
    w = cell.world
    a = w.arms['cleaner']
    q0 = cell.joint_positions('cleaner')
    rng = np.random.default_rng(3)
    try:
        for _ in range(2000):
            q_far = rng.uniform(a.lower * 0.9, a.upper * 0.9)
            for s in np.linspace(0.0, 1.0, 201)[1:]:
                cell.set_joints('cleaner', q0 + s * (q_far - q0))
                hits = w.contacts(False, cell.settings.face_band, 'cleaner')
                if hits:
                    break
            if not hits or not all(h.startswith('part touches cleaner arm') for h in hits):
                continue
            # a few steps further in: a real penetration, still only arm links in the part
            q_in = q0 + min(s + 0.01, 1.0) * (q_far - q0)
            cell.set_joints('cleaner', q_in)
            hits = w.contacts(False, cell.settings.face_band, 'cleaner')
            if hits and all(h.startswith('part touches cleaner arm') for h in hits) \
                    and min(hits.values()) < -0.002:
                return q0, q_in, q_far
    finally:
        cell.set_joints('cleaner', q0)
    raise AssertionError('no arm-part contact found')


def test_motion_starting_in_arm_part_contact_may_back_out(cell):
    q0, q_in, q_far = arm_in_part(cell)
    names = cell.joint_names('cleaner')
    try:
        cell.set_joints('cleaner', q_in)
        assert cell.world.collisions(False, cell.settings.face_band)
        res = cell.move_joints('cleaner', names, [2.0], [q0])          # back the way it came
        assert res.ok, res
        np.testing.assert_allclose(cell.joint_positions('cleaner'), q0, atol=1e-3)
        assert not cell.world.collisions(False, cell.settings.face_band)
    finally:
        cell.set_joints('cleaner', q0)


def test_motion_starting_in_contact_that_goes_deeper_is_aborted(cell):
    q0, q_in, q_far = arm_in_part(cell)
    names = cell.joint_names('cleaner')
    try:
        cell.set_joints('cleaner', q_in)
        deeper = q_in + 0.1 * (q_far - q0)
        res = cell.move_joints('cleaner', names, [2.0], [deeper])
        assert res.outcome == 'aborted' and res.reason.startswith('collision:'), res
        assert 'part touches cleaner arm' in res.reason, res
        assert res.duration < 1.0, res
    finally:
        cell.set_joints('cleaner', q0)


def test_motion_that_leaves_a_contact_then_hits_again_is_aborted(cell):
    q0, q_in, q_far = arm_in_part(cell)
    names = cell.joint_names('cleaner')
    try:
        cell.set_joints('cleaner', q_in)
        res = cell.move_joints('cleaner', names, [2.0, 4.0], [q0, q_in])   # out, then back in
        assert res.outcome == 'aborted' and res.reason.startswith('collision:'), res
        assert 'part touches cleaner arm' in res.reason, res
        assert 2.0 < res.duration < 4.0
    finally:
        cell.set_joints('cleaner', q0)


def test_tool_pressed_into_the_part_may_lift_off_but_not_press_deeper(cell, mesh):
    from cleaning_cell.core.geometry.transforms import make_transform  # noqa: PLC0415
    from cleaning_cell.sim.motion import solve_tcp_ik  # noqa: PLC0415

    q0 = cell.joint_positions('cleaner')
    names = cell.joint_names('cleaner')
    P = contact_poses(cell, mesh)[10]
    robot = cell.robots['cleaner']

    def at(depth):
        q, ok = solve_tcp_ik(robot, P @ make_transform((0.0, 0.0, depth)), q0)
        assert ok
        return q
    q_in, q_deep, q_up = at(0.004), at(0.015), at(-0.04)
    try:
        cell.set_joints('cleaner', q_in)
        assert 'tool touches part outside a contact path' in cell.world.collisions(
            False, cell.settings.face_band)
        res = cell.move_joints('cleaner', names, [1.0], [q_deep])
        assert res.outcome == 'aborted' and 'deeper than at the start' in res.reason, res
        cell.set_joints('cleaner', q_in)
        res = cell.move_joints('cleaner', names, [1.0], [q_up])
        assert res.ok, res
        go_home(cell, 'cleaner', q0)
    finally:
        cell.set_joints('cleaner', q0)


def test_holder_moves_while_the_cleaner_touches_the_part(cell):
    """The issue's freeze: the cleaner's arm in the part stopped every command of either arm."""
    q0, q_in, _ = arm_in_part(cell)
    h0 = cell.joint_positions('holder')
    names = cell.joint_names('cleaner')
    try:
        cell.set_joints('cleaner', q_in)
        res = cell.move_joints('holder', cell.joint_names('holder'), [1.0], [h0])  # "home"
        assert res.ok, res
        res = cell.move_joints('cleaner', names, [2.0], [q0])
        assert res.ok, res
    finally:
        cell.set_joints('cleaner', q0)
