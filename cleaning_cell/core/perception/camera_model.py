"""Pinhole camera (optical frame z forward, x right, y down): intrinsics, pose from eye/target,
projection, back-projection, and the OpenGL matrices that make PyBullet draw this camera."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.geometry.transforms import invert

Mat4 = NDArray[np.float64]


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera: image size (pixels), focal lengths and principal point (pixels),
    clipping range (metres) and its pose ``T_world_camera`` (optical frame, (4, 4))."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    near: float = 0.2
    far: float = 3.0
    T_world_camera: Mat4 = field(default_factory=lambda: np.eye(4))

    @property
    def K(self) -> NDArray[np.float64]:
        """(3, 3) intrinsic matrix, pixels."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def with_pose(self, T_world_camera: ArrayLike) -> CameraModel:
        """The same intrinsics at another pose (4, 4)."""
        return CameraModel(self.width, self.height, self.fx, self.fy, self.cx, self.cy,
                           self.near, self.far, np.asarray(T_world_camera, float).copy())

    def with_intrinsics(self, K: ArrayLike, width: int, height: int) -> CameraModel:
        """The same pose with intrinsics from a (3, 3) K (e.g. from a CameraInfo)."""
        K = np.asarray(K, float)
        if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f'K: expected a (3, 3) intrinsic matrix with fx, fy > 0, got {K}')
        if width <= 0 or height <= 0:
            raise ValueError(f'image size must be positive, got {width}x{height}')
        return CameraModel(int(width), int(height), float(K[0, 0]), float(K[1, 1]),
                           float(K[0, 2]), float(K[1, 2]), self.near, self.far,
                           self.T_world_camera)


def camera_pose_from_eye_target(eye: ArrayLike, target: ArrayLike,
                                up: ArrayLike = (0.0, 0.0, 1.0)) -> Mat4:
    """T_world_camera (4, 4) of an optical frame at ``eye`` looking at ``target`` (both (3,),
    metres, world) with image up along ``up``: z = view direction, x = right, y = down.

    Raises:
        ValueError: eye == target, or the view direction is parallel to ``up``.
    """
    eye = np.asarray(eye, float).reshape(3)
    target = np.asarray(target, float).reshape(3)
    up = np.asarray(up, float).reshape(3)
    z = target - eye
    if np.linalg.norm(z) < 1e-9:
        raise ValueError(f'camera eye {eye.tolist()} equals target {target.tolist()}')
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        raise ValueError(f'camera view direction {z.tolist()} is parallel to up {up.tolist()}')
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def project(camera: CameraModel, points_camera: ArrayLike
            ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pixel coordinates (N, 2) (u right, v down; pixel centres at integers) and depth (N,)
    metres of points (N, 3) in the optical frame. Points with z <= 0 get NaN pixels."""
    P = np.asarray(points_camera, float).reshape(-1, 3)
    z = P[:, 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        u = np.where(z > 0, camera.fx * P[:, 0] / z + camera.cx, np.nan)
        v = np.where(z > 0, camera.fy * P[:, 1] / z + camera.cy, np.nan)
    return np.stack([u, v], axis=1), z.copy()


def backproject(camera: CameraModel, depth: ArrayLike) -> NDArray[np.float64]:
    """Organised cloud (H, W, 3) in the optical frame from a depth image (H, W), metres along
    the optical axis (NaN = no return)."""
    d = np.asarray(depth, float)
    if d.shape != (camera.height, camera.width):
        raise ValueError(f'depth: expected ({camera.height}, {camera.width}), got {d.shape}')
    v, u = np.mgrid[0:camera.height, 0:camera.width]
    x = (u - camera.cx) / camera.fx * d
    y = (v - camera.cy) / camera.fy * d
    return np.stack([x, y, d], axis=-1)


def pixel_rays(camera: CameraModel, step: int = 1) -> NDArray[np.float64]:
    """Ray directions (H', W', 3) in the optical frame with z = 1, one per ``step``-th pixel."""
    v, u = np.mgrid[0:camera.height:step, 0:camera.width:step]
    return np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy,
                     np.ones(u.shape)], axis=-1)


def opengl_view_matrix(T_world_camera: ArrayLike) -> list[float]:
    """Column-major 16-list OpenGL view matrix (eye looks down -z, y up) of an optical frame."""
    T_gl_optical = np.diag([1.0, -1.0, -1.0, 1.0])
    V = T_gl_optical @ invert(T_world_camera)
    return V.T.reshape(-1).tolist()


def opengl_projection_matrix(camera: CameraModel) -> list[float]:
    """Column-major 16-list OpenGL projection matrix that makes PyBullet's ``ER_TINY_RENDERER``
    draw exactly this camera: image size, K (off-centre principal point allowed), near/far.

    TinyRenderer samples image pixel (u, v) (v from the top) at viewport (u, H - 1 - v), integer
    coordinates, so pixel (u, v) of its output shows the ray through (u, v) under K (checked
    against open3d ray casting in test_triangle_passes.py).
    """
    W, H, n, f = camera.width, camera.height, camera.near, camera.far
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * camera.fx / W
    P[0, 2] = 1.0 - 2.0 * camera.cx / W
    P[1, 1] = 2.0 * camera.fy / H
    P[1, 2] = 2.0 * (camera.cy + 1.0) / H - 1.0
    P[2, 2] = -(f + n) / (f - n)
    P[2, 3] = -2.0 * f * n / (f - n)
    P[3, 2] = -1.0
    return P.T.reshape(-1).tolist()


def depth_from_zbuffer(zbuffer: ArrayLike, near: float, far: float) -> NDArray[np.float64]:
    """Metric depth along the optical axis (H, W), metres, from an OpenGL depth buffer in
    [0, 1]; the far plane (1.0) becomes NaN (no return)."""
    zb = np.asarray(zbuffer, float)
    depth = far * near / (far - (far - near) * zb)
    depth[zb >= 1.0 - 1e-7] = np.nan
    return depth


def depth_noise_sigma(depth: ArrayLike, sigma_at_1m: float) -> NDArray[np.float64]:
    """Structured-light depth noise sigma(z) = sigma_at_1m * z^2 (metres), same shape."""
    z = np.asarray(depth, float)
    return sigma_at_1m * z * z
