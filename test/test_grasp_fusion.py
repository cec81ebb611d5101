"""The grasp fused over views (core/perception/grasp_fusion.py) and its config."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cleaning_cell.config import ConfigError, load_config
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.perception.grasp_fusion import GraspFusion
from cleaning_cell.settings.perception import grasp_fusion_from_config

TRUE = make_transform([0.0, 0.0, 0.09], [0.0, 0.0, 0.3])


def noisy(dxyz, drot_deg):
    d = np.eye(4)
    d[:3, :3] = Rotation.from_rotvec(np.radians(drot_deg)).as_matrix()
    d[:3, 3] = dxyz
    return TRUE @ d


def test_the_mean_of_views_with_opposite_errors_is_the_grasp():
    f = GraspFusion()
    views = [noisy([0.003, 0, 0], [0.5, 0, 0]), noisy([-0.003, 0, 0], [-0.5, 0, 0]),
             noisy([0, 0.002, 0], [0, 0, 1.0]), noisy([0, -0.002, 0], [0, 0, -1.0])]
    for v in views:
        g, note = f.add(v)
        assert note == ''
    assert f.n_views == 4
    assert np.allclose(g[:3, 3], TRUE[:3, 3], atol=1e-9)
    assert Rotation.from_matrix(TRUE[:3, :3].T @ g[:3, :3]).magnitude() < 1e-6
    assert np.allclose(g[3], [0, 0, 0, 1])


def test_a_view_beyond_the_slip_tolerance_restarts_the_mean():
    f = GraspFusion(slip_distance=0.01, slip_angle=math.radians(3.0))
    f.add(noisy([0.001, 0, 0], [0, 0, 0]))
    f.add(noisy([-0.001, 0, 0], [0, 0, 0]))
    moved = noisy([0.0, 0.02, 0.0], [0, 0, 0])          # 2 cm: the part slipped
    g, note = f.add(moved)
    assert 'moved in the gripper' in note and '20.0 mm' in note
    assert f.n_views == 1 and np.allclose(g, moved)
    g, note = f.add(noisy([0.0, 0.02, 0.0], [0, 0, 5.0]))   # 5 deg turn: again
    assert note and '5.0 deg' in note and f.n_views == 1


def test_no_view_and_bad_tolerances_are_refused():
    with pytest.raises(ValueError, match='no view fused yet'):
        GraspFusion().mean()
    with pytest.raises(ValueError, match='slip tolerances must be > 0'):
        GraspFusion(slip_distance=0.0)


def test_config_on_by_default_off_on_request_and_its_tolerances(tmp_path):
    fus = grasp_fusion_from_config(load_config('perception.yaml'))
    assert fus is not None and fus.slip_distance == 0.01
    assert fus.slip_angle == pytest.approx(math.radians(3.0))
    f = tmp_path / 'perception.yaml'
    f.write_text('grasp_fusion: {enabled: false}\n')
    assert grasp_fusion_from_config(load_config(f)) is None
    f.write_text('grasp_fusion: {enabled: true, slip_distance: 0.02, slip_angle_deg: 6.0}\n')
    fus = grasp_fusion_from_config(load_config(f))
    assert fus.slip_distance == 0.02 and fus.slip_angle == pytest.approx(math.radians(6.0))
    f.write_text('grasp_fusion: {enabled: true, slip_distance: -1}\n')
    with pytest.raises(ConfigError, match='slip_distance'):
        grasp_fusion_from_config(load_config(f))
