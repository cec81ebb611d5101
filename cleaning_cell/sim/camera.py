"""The fixed RGB-D camera rendered with PyBullet's TinyRenderer: RGB, metric depth with noise
growing with depth (seeded), the organised point cloud in the optical frame."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p
from numpy.typing import ArrayLike, NDArray

from cleaning_cell.core.perception.camera_model import (
    CameraModel,
    backproject,
    depth_from_zbuffer,
    depth_noise_sigma,
    opengl_projection_matrix,
    opengl_view_matrix,
)


def add_depth_noise(depth: ArrayLike, sigma_at_1m: float, rng: np.random.Generator
                    ) -> NDArray[np.float32]:
    """Depth (H, W) m plus Gaussian noise of sigma(z) = sigma_at_1m * z^2; NaN stays NaN."""
    z = np.asarray(depth, np.float64)
    noise = rng.standard_normal(z.shape) * depth_noise_sigma(np.nan_to_num(z), sigma_at_1m)
    return (z + noise).astype(np.float32)


@dataclass
class Frame:
    """One capture. rgb (H, W, 3) uint8; depth (H, W) float32 m, noisy, NaN = no return;
    points (H, W, 3) float32 in the optical frame; segmentation (H, W) int32 PyBullet body id
    per pixel (-1 = background); sim_time s when it was taken."""

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    points: NDArray[np.float32]
    segmentation: NDArray[np.int32]
    sim_time: float


class Camera:
    """Renders frames of a PyBullet client as the cell camera of cell.yaml.

    Args:
        model: intrinsics and pose (``camera_from_config``).
        sigma_at_1m: depth noise at 1 m, metres (sigma grows with z^2).
        seed: noise seed. Each frame's noise is drawn from a generator seeded by
            (seed, sim time in microseconds): the same scene at the same simulated instant
            gives the same frame however many frames were rendered before it (the driver
            also renders on a wall-clock timer, so a shared stream would make an observation
            depend on process timing).
        light_direction, ambient, diffuse, specular: TinyRenderer lighting.
    """

    def __init__(self, model: CameraModel, sigma_at_1m: float, seed: int,
                 light_direction: ArrayLike = (1.0, 0.3, 1.5), ambient: float = 0.6,
                 diffuse: float = 0.45, specular: float = 0.0):
        self.model = model
        self.sigma_at_1m = float(sigma_at_1m)
        self.seed = int(seed)
        self._proj = opengl_projection_matrix(model)
        self._view = opengl_view_matrix(model.T_world_camera)
        self._light = [float(v) for v in np.asarray(light_direction, float).reshape(3)]
        self._coeffs = (float(ambient), float(diffuse), float(specular))

    def render(self, client: int) -> tuple[NDArray[np.uint8], NDArray[np.float64],
                                           NDArray[np.int32]]:
        """(rgb (H, W, 3) uint8, noise-free depth (H, W) m, segmentation (H, W) int32)."""
        m = self.model
        _, _, rgba, zbuf, seg = p.getCameraImage(
            m.width, m.height, self._view, self._proj, renderer=p.ER_TINY_RENDERER,
            shadow=0, lightDirection=self._light, lightAmbientCoeff=self._coeffs[0],
            lightDiffuseCoeff=self._coeffs[1], lightSpecularCoeff=self._coeffs[2],
            physicsClientId=client)
        rgb = np.asarray(rgba, np.uint8).reshape(m.height, m.width, 4)[:, :, :3].copy()
        depth = depth_from_zbuffer(np.asarray(zbuf).reshape(m.height, m.width), m.near, m.far)
        return rgb, depth, np.asarray(seg, np.int32).reshape(m.height, m.width)

    def capture(self, client: int, sim_time: float = 0.0) -> Frame:
        """Render, add depth noise seeded by (seed, sim_time s), back-project to the
        organised cloud."""
        rgb, depth, seg = self.render(client)
        rng = np.random.default_rng([self.seed, int(round(float(sim_time) * 1e6))])
        noisy = add_depth_noise(depth, self.sigma_at_1m, rng)
        points = backproject(self.model, noisy).astype(np.float32)
        return Frame(rgb, noisy, points, seg, sim_time)
