"""Rigid transforms: round trips, and apply / invert refuse shapes they would misread."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from cleaning_cell.core.geometry.transforms import (
    apply,
    from_quat,
    invert,
    make_transform,
    rotate,
    rotation_angle,
    to_quat,
)

T = make_transform((0.1, -0.2, 0.3), (0.4, -0.5, 0.6))


def test_invert_and_apply_round_trip():
    P = np.random.default_rng(0).normal(size=(7, 3))
    assert_allclose(invert(T) @ T, np.eye(4), atol=1e-12)
    assert_allclose(apply(invert(T), apply(T, P)), P, atol=1e-12)
    assert_allclose(apply(T, P) - T[:3, 3], rotate(T, P), atol=1e-12)
    assert apply(T, np.zeros((0, 3))).shape == (0, 3)
    assert_allclose(apply(T, [[0.0, 0.0, 0.0]]), T[None, :3, 3])      # one point: (1, 3)
    xyz, q = to_quat(T)
    assert_allclose(from_quat(xyz, q), T, atol=1e-12)


@pytest.mark.parametrize('points, shape', [
    (np.zeros(3), '(3,)'),              # one point without its row axis
    (np.zeros((3, 5)), '(3, 5)'),       # points as columns
    (np.zeros((5, 4)), '(5, 4)'),       # homogeneous points
    (np.zeros((2, 5, 3)), '(2, 5, 3)'),
    (np.float64(1.0), '()'),
])
def test_apply_refuses_points_that_are_not_n_by_3(points, shape):
    with pytest.raises(ValueError, match=r'points must have shape \(N, 3\), got ' +
                       shape.replace('(', r'\(').replace(')', r'\)')):
        apply(T, points)


@pytest.mark.parametrize('bad', [np.eye(3), np.eye(4)[:3], np.eye(4)[None], np.zeros(16)])
def test_apply_and_invert_refuse_a_transform_that_is_not_4_by_4(bad):
    shape = str(np.shape(bad)).replace('(', r'\(').replace(')', r'\)')
    with pytest.raises(ValueError, match=r'T must be a \(4, 4\) transform, got shape ' + shape):
        invert(bad)
    with pytest.raises(ValueError, match=r'got shape ' + shape):
        apply(bad, np.zeros((2, 3)))


@pytest.mark.parametrize('vectors, shape', [
    (np.zeros(3), '(3,)'), (np.zeros((3, 5)), '(3, 5)'), (np.zeros((2, 5, 3)), '(2, 5, 3)'),
])
def test_rotate_refuses_vectors_that_are_not_n_by_3(vectors, shape):
    # a (3,) normal used to broadcast as a row (silently right) and a (3, N) one to be taken
    # for three vectors of N components (silently wrong)
    with pytest.raises(ValueError, match=r'vectors must have shape \(N, 3\), got ' +
                       shape.replace('(', r'\(').replace(')', r'\)')):
        rotate(T, vectors)
    with pytest.raises(ValueError, match=r'T must be a \(4, 4\) transform, got shape \(3, 3\)'):
        rotate(np.eye(3), np.zeros((2, 3)))


def test_building_and_splitting_check_the_shapes():
    with pytest.raises(ValueError, match=r'xyz must have shape \(3,\), got \(\)'):
        make_transform(0.5)                          # a scalar broadcast into x, y and z
    with pytest.raises(ValueError, match=r'rpy must have shape \(3,\), got \(2,\)'):
        make_transform((0, 0, 0), (0.1, 0.2))
    with pytest.raises(ValueError, match=r'quat_xyzw must have shape \(4,\), got \(2, 4\)'):
        from_quat((0, 0, 0), np.tile([0, 0, 0, 1.0], (2, 1)))
    with pytest.raises(ValueError, match=r'T must be a \(4, 4\) transform, got shape \(3, 4\)'):
        to_quat(np.eye(4)[:3])
    with pytest.raises(ValueError, match=r'R_b must be a \(3, 3\) rotation, got shape \(4, 4\)'):
        rotation_angle(np.eye(3), np.eye(4))
    assert rotation_angle(np.eye(3), make_transform(rpy=(0.0, 0.0, 0.3))[:3, :3]) == \
        pytest.approx(0.3)
