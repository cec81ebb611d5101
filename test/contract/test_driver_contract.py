"""The driver contract of ARCHITECTURE §3, end to end over DDS: any driver that passes this suite
(the sim driver, a KUKA bridge) can run the cell. Start it with $CLEANING_CELL_DRIVER."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

pytest.importorskip('rclpy')
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from cleaning_cell import conversions as cv  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow]

ARMS = ('holder', 'cleaner')


def part_mesh():
    """The part the driver holds: $CLEANING_CELL_PART_FOLDER (prepared) or the demo part."""
    from cleaning_cell.configured import build_part, demo_part_name  # noqa: PLC0415
    from cleaning_cell.core.geometry.parts import load_prepared  # noqa: PLC0415

    folder = os.environ.get('CLEANING_CELL_PART_FOLDER')
    if folder:
        return load_prepared(folder)[0]
    return build_part(demo_part_name()).mesh


def contact_path_on_part(probe, x_range=(0.03, 0.09), n=31, lift=0.0):
    """Timed-less TCP poses (n, 4, 4) in world on the part's cleaned side along part x, tool z
    into the surface; ``lift`` m off the surface along the normal."""
    import open3d as o3d  # noqa: PLC0415

    mesh = part_mesh()
    probe.wait(lambda: probe.part_pose is not None, 30, 'the part pose')
    T = cv.matrix_from_pose(probe.part_pose.pose)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(np.asarray(mesh.vertices, np.float32),
                        np.asarray(mesh.faces, np.uint32))
    xs = np.linspace(*x_range, n)
    rays = np.array([[x, 0.0, 1.0, 0.0, 0.0, -1.0] for x in xs], np.float32)
    ans = scene.cast_rays(o3d.core.Tensor(rays))
    t_hit = ans['t_hit'].numpy()
    assert np.isfinite(t_hit).all(), 'the test path misses the part'
    pts = rays[:, :3] + t_hit[:, None] * rays[:, 3:]
    normals = ans['primitive_normals'].numpy()
    normals *= np.sign(normals[:, 2:3])           # the cleaned side faces part +z
    pw = pts @ T[:3, :3].T + T[:3, 3]
    nw = normals @ T[:3, :3].T
    pw = pw + lift * nw
    along = pw[-1] - pw[0]
    poses = []
    for p, nrm in zip(pw, nw, strict=True):
        z = -nrm / np.linalg.norm(nrm)
        x = along - (along @ z) * z
        x /= np.linalg.norm(x)
        P = np.eye(4)
        P[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        P[:3, 3] = p
        poses.append(P)
    return np.array(poses)


def assert_nothing_moved(probe, before):
    for arm in ARMS:
        now = probe.settle(arm, 0.2)
        np.testing.assert_allclose(now, before[arm], atol=1e-3, err_msg=f'{arm} moved')


def snapshot(probe):
    return {arm: probe.settle(arm, 0.2) for arm in ARMS}


def test_both_arms_report_joint_states_and_tcp_poses(driver):
    _, probe = driver
    for arm in ARMS:
        q = probe.positions(arm)
        names = probe.names(arm)
        assert len(names) == 7 and len(set(names)) == 7
        assert names == sorted(names, key=lambda s: int(s[-1]))  # <prefix>1..7
        assert np.isfinite(q).all()
        probe.wait(lambda a=arm: probe.tcp[a] is not None, 20, f'{arm}/tcp_pose')
        assert probe.tcp[arm].header.frame_id == 'world'
    probe.wait(lambda: probe.status is not None, 20, 'driver/status')
    reported = {s.name.split('/')[-1] for s in probe.status.status}
    assert set(ARMS) <= reported


@pytest.mark.parametrize('arm', ARMS)
def test_arm_follows_a_joint_trajectory(driver, arm):
    _, probe = driver
    q0 = probe.settle(arm)
    names = probe.names(arm)
    target = q0.copy()
    target[6] += 0.25 if q0[6] < 2.5 else -0.25
    res = probe.send_trajectory(arm, names, [0.6, 1.2], [q0 + (target - q0) / 2, target])
    assert res['outcome'] == 'succeeded', res
    assert res['command'].endswith(f'{arm}/joint_trajectory')
    assert float(res['duration']) == pytest.approx(1.2, abs=0.1)
    np.testing.assert_allclose(probe.settle(arm), target, atol=0.01)
    # and back, with the joints named in another order
    order = list(reversed(range(7)))
    res = probe.send_trajectory(arm, [names[i] for i in order], [1.0], [q0[order]])
    assert res['outcome'] == 'succeeded', res
    np.testing.assert_allclose(probe.settle(arm), q0, atol=0.01)


def test_contact_path_executes_and_reports_peak_force(driver):
    _, probe = driver
    force = 12.0
    ok = probe.set_params(normal_force=force, oscillation='sine', frequency_x=6.0,
                          amplitude_x=15.0, speed=0.04)
    assert all(r.successful for r in ok), [r.reason for r in ok]
    poses = contact_path_on_part(probe)
    length = float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())
    times = np.linspace(0.0, length / 0.04, len(poses))
    probe.wrenches.clear()
    res = probe.send_path(times, poses)
    assert res['outcome'] == 'succeeded', res
    assert res['command'].endswith('cleaner/contact_path')
    peak = float(res['peak_force'])
    # the peak is one sample: the fake LBR under CI load once overshot to 18.2 N (1.52 F), so
    # the contract bounds it at 2 F and checks the tracking on the median of the contact samples
    assert 0.7 * force < peak < 2.0 * force, res
    assert float(res['duration']) >= times[-1]
    fz = np.array([w.wrench.force.z for w in probe.wrenches])
    assert fz.max() > 0.5 * force
    in_contact = fz[fz > 0.3 * force]
    print(f'contact force: peak {peak:.2f} N, samples 5/50/95 % '
          f'{np.round(np.percentile(in_contact, [5, 50, 95]), 2).tolist()} N')
    assert 0.7 * force < float(np.median(in_contact)) < 1.3 * force, np.percentile(
        in_contact, [5, 50, 95])


def test_camera_capture_delivers_a_consistent_frame(driver):
    _, probe = driver
    probe.images.clear()
    probe.clouds.clear()
    probe.infos.clear()
    reply = probe.call(probe.capture_client)
    assert reply.success, reply.message

    def of_one_stamp():
        # a frame is image + info + cloud with one stamp; other (periodic) frames may interleave
        for img in reversed(probe.images):
            sid = cv.stamp_id(img.header.stamp)
            cloud = [c for c in probe.clouds if cv.stamp_id(c.header.stamp) == sid]
            info = [i for i in probe.infos if cv.stamp_id(i.header.stamp) == sid]
            if cloud and info:
                return img, cloud[0], info[0]
        return None
    probe.wait(lambda: of_one_stamp() is not None, 30, 'a captured frame')
    img, cloud, info = of_one_stamp()
    rgb = cv.rgb_from_image(img)
    xyz = cv.xyz_from_pointcloud2(cloud)
    K, w, h = cv.intrinsics_from_camera_info(info)
    assert rgb.shape == (h, w, 3) and xyz.shape == (h, w, 3)
    assert img.header.frame_id == cloud.header.frame_id == info.header.frame_id
    assert cloud.header.frame_id.endswith('optical_frame')
    valid = np.isfinite(xyz).all(axis=2)
    assert valid.mean() > 0.3
    v, u = np.nonzero(valid)
    p = xyz[valid].astype(float)
    assert (p[:, 2] > 0).all()
    np.testing.assert_allclose(K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2], u, atol=0.05)
    np.testing.assert_allclose(K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2], v, atol=0.05)
    assert rgb[valid].std() > 5.0  # an image of something, not a blank


def _bad_trajectories(probe, arm):
    names = probe.names(arm)
    q = probe.settle(arm)
    nan = q.copy()
    nan[2] = math.nan
    over = q.copy()
    over[3] = 3.5                      # beyond every iiwa axis 4 limit (+-2.09 rad)
    fast = q.copy()
    fast[0] += 1.5 if q[0] < 0 else -1.5  # 1.5 rad in 0.1 s = 15 rad/s, inside the limits
    return {
        'unknown joint': (['joint_a1'] + names[1:], [1.0], [q]),
        'NaN': (names, [1.0], [nan]),
        'joint limit': (names, [2.0], [over]),
        'velocity limit': (names, [0.1], [fast]),
    }


@pytest.mark.parametrize('problem', ['unknown joint', 'NaN', 'joint limit', 'velocity limit'])
@pytest.mark.parametrize('arm', ARMS)
def test_bad_trajectory_is_refused_and_nothing_moves(driver, arm, problem):
    proc, probe = driver
    before = snapshot(probe)
    names, times, positions = _bad_trajectories(probe, arm)[problem]
    res = probe.send_trajectory(arm, names, times, positions)
    assert res['outcome'] == 'refused', res
    assert problem.lower() in res['reason'].lower(), res
    assert_nothing_moved(probe, before)
    assert proc.alive()


def test_trajectory_with_wrong_point_size_is_refused(driver):
    proc, probe = driver
    msg = JointTrajectory(joint_names=probe.names('holder'))
    msg.points.append(JointTrajectoryPoint(positions=[0.0, 0.1]))
    res = probe.send_raw_trajectory('holder', msg)
    assert res['outcome'] == 'refused' and '2 positions' in res['reason'], res
    assert proc.alive()


def test_force_above_the_part_limit_is_refused(driver):
    proc, probe = driver
    poses = contact_path_on_part(probe)
    ok = probe.set_params(normal_force=95.0)
    assert all(r.successful for r in ok)
    try:
        before = snapshot(probe)
        res = probe.send_path(np.linspace(0.0, 2.0, len(poses)), poses)
    finally:
        probe.set_params(normal_force=10.0)
    assert res['outcome'] == 'refused', res
    assert 'damage limit' in res['reason'], res
    assert_nothing_moved(probe, before)
    assert proc.alive()


def test_contact_path_off_the_part_is_refused(driver):
    proc, probe = driver
    poses = contact_path_on_part(probe, lift=0.05)
    before = snapshot(probe)
    res = probe.send_path(np.linspace(0.0, 2.0, len(poses)), poses)
    assert res['outcome'] == 'refused', res
    assert 'off the part' in res['reason'], res
    assert_nothing_moved(probe, before)
    assert proc.alive()


@pytest.mark.parametrize('name,value', [('stiffness_x', 6000.0), ('stiffness_rot', 400.0),
                                        ('damping', 0.0), ('oscillation', 'circle'),
                                        ('frequency_x', -1.0)])
def test_process_parameters_are_validated(driver, name, value):
    proc, probe = driver
    results = probe.set_params(**{name: value})
    assert not results[0].successful
    assert results[0].reason
    assert proc.alive()


def test_stop_aborts_a_running_motion(driver):
    proc, probe = driver
    arm = 'holder'
    names = probe.names(arm)
    q0 = probe.settle(arm)
    target = q0.copy()
    target[6] += 0.3 if q0[6] < 2.5 else -0.3
    probe.set_driver_params({'realtime': True})   # a sim only; a real arm always is
    stamp = probe.stamp()
    probe.pub_traj[arm].publish(cv.joint_trajectory_from_arrays(
        names, np.array([20.0]), target[None], stamp=stamp))
    probe.wait(lambda: np.abs(probe.positions(arm) - q0).max() > 0.002, 30, 'the arm to move')
    reply = probe.call(probe.stop_client)
    probe.set_driver_params({'realtime': False})
    assert reply.success
    res = probe.result_for(cv.stamp_id(stamp), 30)
    assert res['outcome'] == 'aborted' and 'stop' in res['reason'], res
    q_stop = probe.settle(arm)
    assert np.abs(q_stop - target).max() > 0.05      # it did not finish
    np.testing.assert_allclose(probe.settle(arm), q_stop, atol=1e-3)  # and stays put
    assert proc.alive()
    back = probe.send_trajectory(arm, names, [1.0], [q0])
    assert back['outcome'] == 'succeeded', back
