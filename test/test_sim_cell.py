"""The simulated cell end to end (no ROS): the holder presents the part in two poses, a contact
path cleans a stained region, and both the ground truth and the camera see the stain go."""
import numpy as np
import open3d as o3d
import pytest
from processes import process

from cleaning_cell.configured import sim_cell_from_passes
from cleaning_cell.core.geometry.surfaces import make_surface
from cleaning_cell.core.geometry.transforms import apply, invert, rotate
from cleaning_cell.core.perception.camera_model import project

pytestmark = pytest.mark.slow

STAIN_CENTRE = np.array([0.08, 0.0])   # part frame x, y (m)
STAIN_RADIUS = 0.04


@pytest.fixture(scope='module')
def mesh():
    return make_surface('demo_bowl')


@pytest.fixture(scope='module')
def cell(mesh):
    passes = np.where(np.linalg.norm(mesh.face_centroids[:, :2] - STAIN_CENTRE, axis=1)
                      < STAIN_RADIUS, 1, 0)
    c = sim_cell_from_passes(mesh.vertices, mesh.faces, passes)
    yield c
    c.close()


def path_on_part(mesh, T_world_part, xs, y):
    """Contact poses (K, 4, 4) world over part points (x, y) of the cleaned (+z) side, tool z
    into the surface, tool x along the path."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.uint32))
    rays = np.array([[x, y, 1.0, 0.0, 0.0, -1.0] for x in xs], np.float32)
    ans = scene.cast_rays(o3d.core.Tensor(rays))
    pts = rays[:, :3] + ans['t_hit'].numpy()[:, None] * rays[:, 3:]
    nrm = ans['primitive_normals'].numpy()
    nrm *= np.sign(nrm[:, 2:3])
    pw, nw = apply(T_world_part, pts), rotate(T_world_part, nrm)
    along = pw[-1] - pw[0]
    out = []
    for p, n in zip(pw, nw, strict=True):
        z = -n / np.linalg.norm(n)
        x = along - (along @ z) * z
        x /= np.linalg.norm(x)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        T[:3, 3] = p
        out.append(T)
    return np.array(out), pts


def dark_pixels(cell, frame, face_ids):
    """Dark part pixels over the given triangles: (count, pixel count of the region)."""
    cam = cell.camera.model
    c = apply(cell.part_pose(), cell.stain.centroids[face_ids])
    uv, _ = project(cam, apply(invert(cam.T_world_camera), c))
    uv = np.rint(uv).astype(int)
    mask = np.zeros((cam.height, cam.width), bool)
    for du in range(-2, 3):
        for dv in range(-2, 3):
            u = np.clip(uv[:, 0] + du, 0, cam.width - 1)
            v = np.clip(uv[:, 1] + dv, 0, cam.height - 1)
            mask[v, u] = True
    mask &= frame.segmentation == cell.world.part
    gray = frame.rgb.astype(float).mean(axis=2)
    part = gray[frame.segmentation == cell.world.part]
    threshold = 0.75 * np.percentile(part, 95)
    return int((gray[mask] < threshold).sum()), int(mask.sum())


def test_holder_poses_then_contact_cleans_what_the_camera_sees(cell, mesh):
    holder0 = cell.joint_positions('holder')
    cleaner0 = cell.joint_positions('cleaner')
    names = cell.joint_names('holder')
    seen = []
    for dq7, y in ((0.25, -0.008), (-0.25, 0.008)):
        target = holder0.copy()
        target[6] += dq7
        res = cell.move_joints('holder', names, [1.5], [target])
        assert res.ok, res
        np.testing.assert_allclose(cell.joint_positions('holder'), target, atol=1e-3)
        T_part = cell.part_pose()
        seen.append(T_part)
        xs = np.linspace(STAIN_CENTRE[0] - 0.035, STAIN_CENTRE[0] + 0.035, 29)
        poses, pts = path_on_part(mesh, T_part, xs, y)
        under = np.flatnonzero(
            (np.abs(cell.stain.centroids[:, 1] - y) < 0.012)
            & (np.abs(cell.stain.centroids[:, 0] - STAIN_CENTRE[0]) < 0.03)
            & (cell.thickness() > 0))
        assert under.size > 50
        far = np.flatnonzero(np.abs(cell.stain.centroids[:, 1] - y) > 0.05)
        h0 = cell.thickness()
        before = dark_pixels(cell, cell.capture(), under)
        res = cell.run_contact_path(np.zeros(len(poses)), poses,
                                    process(normal_force=15.0, speed=0.02))
        assert res.ok, res
        assert 12.0 < res.peak_force < 20.0
        from test_sim_motion import go_home  # noqa: PLC0415

        go_home(cell, 'cleaner', cleaner0)
        h1 = cell.thickness()
        assert h1[under].mean() < 0.7 * h0[under].mean()        # the ground truth thinned
        np.testing.assert_array_equal(h1[far], h0[far])          # and nowhere else
        after = dark_pixels(cell, cell.capture(), under)
        assert before[1] > 100 and after[1] > 100
        assert after[0] < 0.85 * before[0], (before, after)     # the camera sees it
    assert np.linalg.norm(seen[0][:3, :3] - seen[1][:3, :3]) > 0.3   # two different poses


def test_pybullet_and_pinocchio_kinematics_agree(cell):
    rng = np.random.default_rng(5)
    for arm in ('holder', 'cleaner'):
        robot = cell.robots[arm]
        q0 = cell.joint_positions(arm)
        try:
            for _ in range(5):
                q = rng.uniform(robot.lower, robot.upper)
                cell.set_joints(arm, q)
                T_pin = robot.T_world_base @ robot.fk_flange(q)
                np.testing.assert_allclose(cell.world.flange_pose(arm), T_pin, atol=1e-6)
            cleaner_q = cell.joint_positions('cleaner')
            np.testing.assert_allclose(cell.tcp_pose('cleaner'),
                                       cell.robots['cleaner'].fk_world(cleaner_q), atol=1e-6)
        finally:
            cell.set_joints(arm, q0)


def test_part_is_held_at_the_grasp_transform(cell):
    T = cell.world.flange_pose('holder') @ cell.world.T_flange_part
    np.testing.assert_allclose(cell.part_pose(), T, atol=1e-9)
    from cleaning_cell.config import load_config  # noqa: PLC0415
    from cleaning_cell.core.geometry.transforms import make_transform  # noqa: PLC0415

    g = load_config('cell.yaml')
    np.testing.assert_allclose(cell.world.T_flange_part,
                               make_transform(g.get_vector('grasp.xyz', 3),
                                              g.get_vector('grasp.rpy', 3)))
