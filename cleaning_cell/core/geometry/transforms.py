"""Rigid transforms as 4x4 homogeneous matrices (metres, radians), built on scipy's Rotation.

Conventions: ``T_a_b`` maps points in frame b to frame a (``p_a = T_a_b @ p_b``). rpy is extrinsic
x-y-z (roll about x, then pitch about y, then yaw about z, all about fixed axes), as in URDF.
Quaternions are (x, y, z, w), as in geometry_msgs.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

Mat4 = NDArray[np.float64]  # (4, 4)


def _vector(v: ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    """``v`` as a float (n,) array; ValueError naming its shape otherwise (a scalar would
    broadcast into every component)."""
    a = np.asarray(v, float)
    if a.shape != (n,):
        raise ValueError(f'{name} must have shape ({n},), got {a.shape}')
    return a


def make_transform(xyz: ArrayLike = (0.0, 0.0, 0.0), rpy: ArrayLike = (0.0, 0.0, 0.0)) -> Mat4:
    """(4, 4) transform from a translation (3,), metres, and URDF roll-pitch-yaw (3,), radians.

    Raises:
        ValueError: ``xyz`` or ``rpy`` is not (3,) (the message gives the shape).
    """
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler('xyz', _vector(rpy, 3, 'rpy')).as_matrix()
    T[:3, 3] = _vector(xyz, 3, 'xyz')
    return T


def from_quat(xyz: ArrayLike, quat_xyzw: ArrayLike) -> Mat4:
    """(4, 4) transform from a translation (3,) and a quaternion (x, y, z, w) (4,).

    Raises:
        ValueError: ``xyz`` not (3,) or the quaternion not (4,) (the message gives the shape).
    """
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(_vector(quat_xyzw, 4, 'quat_xyzw')).as_matrix()
    T[:3, 3] = _vector(xyz, 3, 'xyz')
    return T


def to_quat(T: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Split a (4, 4) transform into translation (3,) and quaternion (x, y, z, w) (4,).

    Raises:
        ValueError: ``T`` is not (4, 4).
    """
    T = _transform(T)
    return T[:3, 3].copy(), Rotation.from_matrix(T[:3, :3]).as_quat()


def planar_pose(x: float, y: float, alpha: float, z: float = 0.0) -> Mat4:
    """(4, 4) pose at (x, y, z) turned by alpha (rad) about world z: a part resting on a plane."""
    return make_transform((x, y, z), (0.0, 0.0, alpha))


def _transform(T: ArrayLike, name: str = 'T') -> Mat4:
    """``T`` as a float (4, 4) array; ValueError naming its shape otherwise."""
    T = np.asarray(T, float)
    if T.shape != (4, 4):
        raise ValueError(f'{name} must be a (4, 4) transform, got shape {T.shape}')
    return T


def invert(T: ArrayLike) -> Mat4:
    """Inverse of a rigid (4, 4) transform.

    Raises:
        ValueError: ``T`` is not (4, 4) (the message gives its shape).
    """
    T = _transform(T)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def apply(T: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
    """Transform points (N, 3), metres, by a (4, 4) transform; returns (N, 3).

    A single point is (1, 3) (``p[None]``), not (3,): a (3,) array would broadcast as a row and
    a (3, N) array would be taken for points, so both are refused.

    Raises:
        ValueError: ``T`` is not (4, 4) or ``points`` not (N, 3) (the message gives the shape).
    """
    T = _transform(T)
    return _points(points, 'points') @ T[:3, :3].T + T[:3, 3]


def _points(points: ArrayLike, name: str) -> NDArray[np.float64]:
    P = np.asarray(points, float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f'{name} must have shape (N, 3), got {P.shape}')
    return P


def rotate(T: ArrayLike, vectors: ArrayLike) -> NDArray[np.float64]:
    """Rotate direction vectors (N, 3) by the rotation of a (4, 4) transform; returns (N, 3).

    A single vector is (1, 3), not (3,) (as for :func:`apply`).

    Raises:
        ValueError: ``T`` is not (4, 4) or ``vectors`` not (N, 3) (the message gives the shape).
    """
    return _points(vectors, 'vectors') @ _transform(T)[:3, :3].T


def rotation_angle(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """Angle (radians) of the rotation taking R_a to R_b; both (3, 3).

    Raises:
        ValueError: either is not (3, 3).
    """
    Ra, Rb = np.asarray(R_a, float), np.asarray(R_b, float)
    for name, R in (('R_a', Ra), ('R_b', Rb)):
        if R.shape != (3, 3):
            raise ValueError(f'{name} must be a (3, 3) rotation, got shape {R.shape}')
    R = Ra.T @ Rb
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
