"""Passes per triangle: projection (checked against PyBullet's renderer), visibility, votes,
fusion of several views, and detection quality on rendered scenes."""
from __future__ import annotations

import numpy as np
import pytest
from render_scene import arm_clutter, blob_stain, facing_pose, make_bowl, render_scene

from cleaning_cell.configured import camera_from_config
from cleaning_cell.core.geometry.transforms import apply, invert, make_transform
from cleaning_cell.core.perception.camera_model import camera_pose_from_eye_target, project
from cleaning_cell.core.perception.localisation import localise, part_model
from cleaning_cell.core.perception.triangle_passes import (
    MeshProjector,
    TriangleObservation,
    VisibilityParams,
    fuse_observations,
    observe_triangles,
    stain_from_frame,
    update_passes,
    view_part,
)


@pytest.fixture(scope='module')
def camera():
    return camera_from_config()


@pytest.fixture(scope='module')
def bowl():
    return make_bowl()


@pytest.fixture(scope='module')
def projector(bowl):
    return MeshProjector(bowl)


def test_camera_pose_from_eye_target(camera):
    T = camera_pose_from_eye_target([1.1, 0.0, 1.1], [0.0, 0.0, 0.45])
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    z = np.array([-1.1, 0.0, -0.65]) / np.linalg.norm([-1.1, 0.0, -0.65])
    np.testing.assert_allclose(R[:, 2], z, atol=1e-12)           # looks at the target
    np.testing.assert_allclose(R[:, 0], [0.0, 1.0, 0.0], atol=1e-12)  # x right (world +y)
    assert R[2, 1] < 0                                           # image y down = world -z
    uv, d = project(camera, apply(invert(camera.T_world_camera), [[0.0, 0.0, 0.45]]))
    np.testing.assert_allclose(uv[0], [camera.cx, camera.cy], atol=1e-9)
    assert d[0] == pytest.approx(np.linalg.norm([1.1, 0.0, 0.65]))
    with pytest.raises(ValueError, match='equals target'):
        camera_pose_from_eye_target([1, 2, 3], [1, 2, 3])
    with pytest.raises(ValueError, match='parallel to up'):
        camera_pose_from_eye_target([0, 0, 2], [0, 0, 0])


def test_projection_matches_pybullet_tiny_renderer(bowl, camera, projector):
    T = facing_pose(camera, (0.03, 0.02, 0.44), 35.0, 1.0, 0.3)
    s = render_scene(bowl, T, np.zeros(bowl.n_faces, np.int8), camera, noise_sigma_at_1m=0.0,
                     table=False)
    depth, ids = projector.render(s.T_camera_part, camera)
    both = np.isfinite(s.depth) & np.isfinite(depth)
    assert both.sum() > 3000
    assert (np.isfinite(s.depth) != np.isfinite(depth)).sum() < 0.002 * both.sum()
    np.testing.assert_allclose(depth[both], s.depth[both], atol=2e-5)
    assert ((ids >= 0) == np.isfinite(depth)).all()


def test_occluded_and_grazing_pixels_are_not_visible(bowl, camera, projector):
    T = facing_pose(camera, (0.0, 0.0, 0.45), 0.0)
    cam_pos = camera.T_world_camera[:3, 3]
    # a box between the camera and the bowl's centre
    box = make_transform(0.8 * T[:3, 3] + 0.2 * cam_pos)
    box[:3, :3] = T[:3, :3]
    s = render_scene(bowl, T, np.zeros(bowl.n_faces, np.int8), camera,
                     clutter=[(box, (0.03, 0.03, 0.01))], noise_sigma_at_1m=0.0)
    view = view_part(MeshProjector(bowl), s.T_camera_part, camera, s.depth)
    on = view.triangle_ids >= 0
    hidden = on & (s.pixel_passes < 0)            # the renderer shows the box there
    assert hidden.sum() > 200
    assert not view.visible[hidden].any()
    assert view.visible[on & ~hidden].mean() > 0.95
    strict = view_part(MeshProjector(bowl), s.T_camera_part, camera, s.depth,
                       VisibilityParams(max_view_angle_deg=20.0))
    assert strict.visible.sum() < view.visible.sum()
    assert (strict.cos_view[strict.visible] >= np.cos(np.radians(20.0)) - 1e-12).all()
    # normals are turned to face the camera: against the view ray
    v, u = np.nonzero(on)
    rays = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy,
                     np.ones(len(u))], axis=1)
    assert (np.einsum('ij,ij->i', rays, view.normals[on]) <= 1e-9).all()
    np.testing.assert_allclose(np.linalg.norm(view.normals[on], axis=1), 1.0, atol=1e-9)


def test_votes_majority_and_previous_estimate():
    ids = np.array([[0, 0, 0, 1], [1, 1, 2, -1]])
    labels = np.array([[2, 2, 1, 0], [1, 0, 3, -1]])
    from cleaning_cell.core.perception.triangle_passes import PartView
    view = PartView(ids, np.ones(ids.shape), ids >= 0, np.ones(ids.shape),
                    np.zeros(ids.shape + (3,)))
    view.visible[1, 2] = False                    # triangle 2 occluded
    obs = observe_triangles(view, labels, n_faces=4, n_levels=4)
    np.testing.assert_array_equal(obs.votes, [[0, 1, 2, 0], [2, 1, 0, 0], [0, 0, 0, 0],
                                              [0, 0, 0, 0]])
    np.testing.assert_array_equal(obs.observed, [True, True, False, False])
    est = update_passes(np.array([3, 3, 1, 2]), obs)
    np.testing.assert_array_equal(est.passes, [2, 0, 1, 2])   # 2, 3 keep previous values
    np.testing.assert_array_equal(est.observed, [True, True, False, False])
    est0 = update_passes(None, obs)
    np.testing.assert_array_equal(est0.passes, [2, 0, 0, 0])
    with pytest.raises(ValueError, match='previous passes'):
        update_passes(np.zeros(3), obs)


def test_fusion_adds_votes_and_observed_sets():
    a = TriangleObservation(np.array([[1.0, 0.0], [0.0, 0.0], [2.0, 0.0]]),
                            np.array([True, False, True]))
    b = TriangleObservation(np.array([[0.0, 3.0], [0.0, 1.0], [0.0, 1.0]]),
                            np.array([True, True, True]))
    f = fuse_observations([a, b])
    np.testing.assert_array_equal(f.votes, [[1, 3], [0, 1], [2, 1]])
    np.testing.assert_array_equal(update_passes(None, f).passes, [1, 1, 0])
    with pytest.raises(ValueError, match='differ in shape'):
        fuse_observations([a, TriangleObservation(np.zeros((2, 2)), np.zeros(2, bool))])
    with pytest.raises(ValueError, match='no observations'):
        fuse_observations([])


def _scores(est, truth):
    vis = est.observed
    det, gt = (est.passes > 0) & vis, (truth > 0) & vis
    tp = (det & gt).sum()
    return tp / det.sum(), tp / gt.sum(), np.mean(est.passes[gt] == truth[gt])


def test_stained_triangles_found_on_a_rendered_scene(bowl, camera):
    model = part_model(bowl)
    rng = np.random.default_rng(8)
    for k in range(2):
        T = facing_pose(camera, rng.uniform(-0.05, 0.05, 3) + [0, 0, 0.45],
                        rng.uniform(0, 40), rng.uniform(0, 6.3), rng.uniform(0, 6.3))
        truth = blob_stain(bowl, 40 + k)
        s = render_scene(bowl, T, truth, camera, clutter=arm_clutter(T), seed=k)
        loc = localise(s.cloud, camera, model, prior_T_world_part=T @ make_transform(
            (0.01, 0.0, -0.005), (0.02, 0.0, 0.03)))
        frame = stain_from_frame(model.projector, loc.T_camera_part, camera, s.rgb, s.depth)
        precision, recall, passes_ok = _scores(frame.estimate, truth)
        assert precision >= 0.95 and recall >= 0.95 and passes_ok >= 0.9, (
            precision, recall, passes_ok)
        assert frame.estimate.observed.mean() > 0.7


def test_views_from_two_sides_fuse(bowl, camera):
    model = part_model(bowl)
    truth = blob_stain(bowl, 7)
    observations, seen = [], []
    for tilt_dir in (0.0, np.pi):             # the holder shows the part tilted both ways
        T = facing_pose(camera, (0.0, 0.0, 0.45), 70.0, tilt_dir, 0.2)
        s = render_scene(bowl, T, truth, camera, seed=int(tilt_dir))
        frame = stain_from_frame(model.projector, invert(camera.T_world_camera) @ T, camera,
                                 s.rgb, s.depth)
        observations.append(frame.observation)
        seen.append(frame.estimate.observed)
    fused = update_passes(None, fuse_observations(observations))
    assert fused.observed.sum() > max(s.sum() for s in seen) + 100
    np.testing.assert_array_equal(fused.observed, seen[0] | seen[1])
    precision, recall, passes_ok = _scores(fused, truth)
    assert precision >= 0.95 and recall >= 0.95 and passes_ok >= 0.9
