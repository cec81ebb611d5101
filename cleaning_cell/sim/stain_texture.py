"""The stain as a texture the renderer shows: one texel per triangle in an atlas, coloured by the
triangle's stain thickness (paint layers darken the part), updated as the stain comes off."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pybullet as p
from numpy.typing import ArrayLike, NDArray


class StainTexture:
    """Per-triangle texel atlas: triangle i is texel (row i // side, column i % side).

    Args:
        n_faces: number of triangles F.
        clean_color: (3,) RGB 0..255 of the bare part.
        layer_darkening: (3,) per-channel factor per paint layer; colour = clean * f ** layers.
        layer_thickness: metres of paint per layer.
    """

    def __init__(self, n_faces: int, clean_color: ArrayLike, layer_darkening: ArrayLike,
                 layer_thickness: float):
        if n_faces < 1:
            raise ValueError(f'StainTexture: n_faces must be >= 1, got {n_faces}')
        self.n_faces = int(n_faces)
        self.side = max(2, math.ceil(math.sqrt(n_faces)))
        self.clean = np.asarray(clean_color, float).reshape(3)
        self.darkening = np.asarray(layer_darkening, float).reshape(3)
        if not (0 < self.darkening).all() or not (self.darkening <= 1).all():
            raise ValueError(f'layer_darkening must be in (0, 1], got {self.darkening.tolist()}')
        self.layer_thickness = float(layer_thickness)
        self.texture_id: int | None = None
        self._client: int | None = None
        self._body = -1
        self._folder = Path('.')
        self._count = 0

    def face_uvs(self) -> NDArray[np.float64]:
        """(F, 2) texel-centre UV per triangle (OpenGL convention: v = 0 at the bottom row)."""
        i = np.arange(self.n_faces)
        u = (i % self.side + 0.5) / self.side
        v = 1.0 - (i // self.side + 0.5) / self.side
        return np.stack([u, v], axis=1)

    def colors(self, thickness: ArrayLike) -> NDArray[np.uint8]:
        """(F, 3) uint8 RGB of each triangle for stain thickness (F,) metres."""
        h = np.asarray(thickness, float).reshape(-1)
        if h.shape != (self.n_faces,):
            raise ValueError(f'thickness: expected ({self.n_faces},), got {h.shape}')
        layers = np.clip(h, 0.0, None)[:, None] / self.layer_thickness
        return np.clip(np.rint(self.clean * self.darkening ** layers), 0, 255).astype(np.uint8)

    def atlas(self, thickness: ArrayLike) -> NDArray[np.uint8]:
        """(side, side, 3) uint8 image, row 0 at the top; unused texels are the clean colour."""
        img = np.empty((self.side * self.side, 3), np.uint8)
        img[:] = np.rint(self.clean).astype(np.uint8)
        img[:self.n_faces] = self.colors(thickness)
        return img.reshape(self.side, self.side, 3)

    def write_obj(self, path: str | Path, vertices: ArrayLike, faces: ArrayLike) -> Path:
        """Write the part as an OBJ with per-triangle UVs (each face's corners at its texel).

        vertices (V, 3) metres in the part frame, faces (F, 3) indices; outward winding kept.
        """
        V = np.asarray(vertices, float)
        F = np.asarray(faces, np.int64)
        if F.shape != (self.n_faces, 3):
            raise ValueError(f'faces: expected ({self.n_faces}, 3), got {F.shape}')
        uv = self.face_uvs()
        path = Path(path)
        lines = ['# cleaning_cell part with a per-triangle stain atlas']
        lines += [f'v {x:.9g} {y:.9g} {z:.9g}' for x, y, z in V]
        lines += [f'vt {u:.9g} {v:.9g}' for u, v in uv]
        lines += [f'f {a + 1}/{k + 1} {b + 1}/{k + 1} {c + 1}/{k + 1}'
                  for k, (a, b, c) in enumerate(F)]
        path.write_text('\n'.join(lines) + '\n')
        return path

    def attach(self, client: int, body: int, folder: str | Path, thickness: ArrayLike) -> int:
        """Show the atlas for thickness (F,) metres as the body's texture; PNGs go to ``folder``.

        PyBullet's ``changeTexture`` does not reach TinyRenderer in DIRECT mode, so every update
        loads a fresh texture file and points the visual shape at it.
        """
        self._client, self._body, self._folder = client, body, Path(folder)
        self.update(thickness)
        return int(self.texture_id)

    def update(self, thickness: ArrayLike) -> None:
        """Recolour the part for thickness (F,) metres."""
        import cv2  # noqa: PLC0415 - PNG writing only

        if self._client is None:
            raise RuntimeError('StainTexture.update: attach() the texture first')
        self._count += 1
        png = self._folder / f'stain_{self._count:06d}.png'
        if not cv2.imwrite(str(png), self.atlas(thickness)[:, :, ::-1]):
            raise RuntimeError(f'StainTexture: could not write {png}')
        try:
            self.texture_id = p.loadTexture(str(png), physicsClientId=self._client)
            p.changeVisualShape(self._body, -1, textureUniqueId=self.texture_id,
                                rgbaColor=[1, 1, 1, 1], physicsClientId=self._client)
        finally:
            png.unlink(missing_ok=True)
