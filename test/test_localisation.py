"""Part localisation: accuracy with and without a prior, refusals with reasons, symmetry."""
from __future__ import annotations

import numpy as np
import pytest
from render_scene import arm_clutter, blob_stain, make_bowl, random_part_pose, render_scene

from cleaning_cell.config import Config, ConfigError
from cleaning_cell.configured import camera_from_config
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.perception.localisation import (
    LocalisationError,
    LocalisationParams,
    arm_capsules,
    find_symmetry,
    localise,
    part_model,
    pose_error,
    preprocess_cloud,
)
from cleaning_cell.settings.perception import localisation_from_config

PARAMS = LocalisationParams()


@pytest.fixture(scope='module')
def camera():
    return camera_from_config()


@pytest.fixture(scope='module')
def bowl():
    return make_bowl()


@pytest.fixture(scope='module')
def model(bowl):
    return part_model(bowl, PARAMS)


@pytest.fixture(scope='module')
def scenes(bowl, camera):
    rng = np.random.default_rng(21)
    out = []
    for i in range(3):
        T = random_part_pose(rng, camera)
        out.append(render_scene(bowl, T, blob_stain(bowl, i), camera, clutter=arm_clutter(T),
                                seed=i))
    return out


def test_global_registration_finds_the_pose_without_a_prior(scenes, camera, model):
    for s in scenes:
        r = localise(s.cloud, camera, model, PARAMS)
        et, er = pose_error(r.T_world_part, s.T_world_part)
        assert et < 0.002 and np.degrees(er) < 0.8, (et, np.degrees(er))
        assert not r.used_prior and 'global' in r.timings
        assert r.fitness > 0.9 and r.inlier_rmse < 0.003 and r.contradiction < 0.05
        np.testing.assert_allclose(camera.T_world_camera @ r.T_camera_part, r.T_world_part,
                                   atol=1e-12)


def test_a_good_prior_skips_global_registration(scenes, camera, model):
    s = scenes[0]
    prior = s.T_world_part @ make_transform((0.012, -0.008, 0.006), np.radians([2.0, -2.5, 3]))
    r = localise(s.cloud, camera, model, PARAMS, prior_T_world_part=prior)
    assert r.used_prior and 'global' not in r.timings
    et, er = pose_error(r.T_world_part, s.T_world_part)
    assert et < 0.002 and np.degrees(er) < 0.8


@pytest.mark.parametrize('xyz, rpy_deg', [((0.0, 0.0, 0.0), (0.0, 0.0, 60.0)),   # spin
                                           ((0.07, 0.0, 0.03), (0.0, 0.0, 0.0)),
                                           ((0.0, 0.9, 0.0), (0.0, 0.0, 0.0))])   # nothing there
def test_a_wrong_prior_falls_back_to_global_registration(scenes, camera, model, xyz, rpy_deg):
    s = scenes[1]
    prior = s.T_world_part @ make_transform(xyz, np.radians(rpy_deg))
    r = localise(s.cloud, camera, model, PARAMS, prior_T_world_part=prior)
    assert not r.used_prior
    et, er = pose_error(r.T_world_part, s.T_world_part)
    assert et < 0.002 and np.degrees(er) < 0.8


def test_empty_cloud_is_refused(camera, model):
    cloud = np.full((camera.height, camera.width, 3), np.nan)
    with pytest.raises(LocalisationError, match='empty cloud'):
        localise(cloud, camera, model, PARAMS)
    with pytest.raises(LocalisationError, match='empty cloud'):
        localise(np.zeros((0, 3)), camera, model, PARAMS)


def test_nothing_in_the_work_volume_is_refused(scenes, camera, model):
    far = LocalisationParams(work_volume_min=(2.0, 2.0, 2.0), work_volume_max=(3.0, 3.0, 3.0))
    with pytest.raises(LocalisationError, match='work volume'):
        localise(scenes[0].cloud, camera, model, far)


def test_a_different_part_is_refused_not_misplaced(scenes, camera, model):
    wrong = make_bowl(radius=0.09, depth=0.09, tab=False)
    s = scenes[0]
    w = render_scene(wrong, s.T_world_part, np.zeros(wrong.n_faces, np.int8), camera, seed=3)
    with pytest.raises(LocalisationError, match='poor fit'):
        localise(w.cloud, camera, model, PARAMS)
    with pytest.raises(LocalisationError, match='poor fit'):
        localise(w.cloud, camera, model, PARAMS, prior_T_world_part=s.T_world_part)


def test_prior_must_be_a_transform(scenes, camera, model):
    with pytest.raises(LocalisationError, match='prior pose'):
        localise(scenes[0].cloud, camera, model, PARAMS, prior_T_world_part=np.eye(3))


def test_symmetry_detection(bowl):
    sym = find_symmetry(part_model(bowl, PARAMS).points, PARAMS.model_spacing)
    assert sym is not None and not sym.exact          # the ridged tab breaks it
    assert abs(sym.direction[2]) > 0.9999
    np.testing.assert_allclose(sym.point[:2], 0.0, atol=1e-3)
    round_bowl = part_model(make_bowl(tab=False), PARAMS)
    assert round_bowl.symmetry is not None and round_bowl.symmetry.exact
    rng = np.random.default_rng(0)
    assert find_symmetry(rng.uniform(-0.1, 0.1, (3000, 3)) * [1, 2, 3], 0.002) is None


def test_exactly_symmetric_part_spin_comes_from_the_prior(camera):
    mesh = make_bowl(tab=False)
    model = part_model(mesh, PARAMS)
    rng = np.random.default_rng(4)
    T = random_part_pose(rng, camera)
    s = render_scene(mesh, T, np.zeros(mesh.n_faces, np.int8), camera, seed=9)
    r = localise(s.cloud, camera, model, PARAMS)
    assert 'unobservable' in r.note
    et, er = pose_error(r.T_world_part, T, model.symmetry)   # modulo the spin
    assert et < 0.002 and np.degrees(er) < 0.8
    spin = make_transform(rpy=(0.0, 0.0, np.radians(4.0)))
    prior = T @ spin
    r = localise(s.cloud, camera, model, PARAMS, prior_T_world_part=prior)
    assert r.used_prior and 'prior' in r.note
    # the unobservable spin is the prior's, the rest is measured
    et, er = pose_error(r.T_world_part, prior)
    assert et < 0.002 and np.degrees(er) < 0.8


def test_params_from_config_name_the_bad_field():
    cfg = Config({'localisation': {'voxel_size': -1.0}}, 'perception.yaml')
    with pytest.raises(ConfigError, match="perception.yaml: field 'localisation.voxel_size'"):
        localisation_from_config(cfg)
    cfg = Config({'localisation': {'icp_iterations': 7, 'work_volume_min': [0, 0, 0.1]}}, 'x')
    p = localisation_from_config(cfg)
    assert p.icp_iterations == 7 and p.work_volume_min == (0.0, 0.0, 0.1)
    assert p.voxel_size == PARAMS.voxel_size


def test_arm_capsules_drop_the_points_near_the_links():
    caps = arm_capsules([[0.0, 0.0, 0.3], [0.0, 0.0, 0.6], [0.2, 0.0, 0.6]], 0.05, 0.02)
    assert [c.radius for c in caps] == [0.05, 0.02]
    rng = np.random.default_rng(3)
    P = rng.uniform([-0.3, -0.3, 0.2], [0.3, 0.3, 0.8], (20000, 3))   # world = camera frame
    params = LocalisationParams(cluster_eps=0.06, min_points=10)
    kept = preprocess_cloud(P, np.eye(4), params, exclude=caps)
    d1 = np.linalg.norm(kept[:, :2], axis=1)                           # to the vertical link
    inside1 = (kept[:, 2] >= 0.3) & (kept[:, 2] <= 0.6) & (d1 <= 0.05)
    inside2 = (kept[:, 0] >= 0) & (kept[:, 0] <= 0.2) & (
        np.linalg.norm(kept[:, 1:] - [0.0, 0.6], axis=1) <= 0.02)
    assert not inside1.any() and not inside2.any()
    expected = np.ones(len(P), bool)
    for c in caps:
        ab = c.end - c.start
        t = np.clip((P - c.start) @ ab / (ab @ ab), 0, 1)
        expected &= np.linalg.norm(P - (c.start + t[:, None] * ab), axis=1) > c.radius
    assert len(kept) == expected.sum() < len(P)
