"""Stain segmentation (§VII): the part's pixels quantised by k-means in RGB into N_c clusters;
a cluster's passes follow its distance from black (farthest: 0 passes, nearest: N_c - 1).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray


class SegmentationError(ValueError):
    """The image cannot be segmented (no part pixels, all black, ...); the message says why."""


@dataclass(frozen=True)
class SegmentationParams:
    """k-means settings: ``n_clusters`` (N_c), ``seed`` (cv2.setRNGSeed), ``attempts``;
    two clusters are merged (one colour split in two by shading or noise) when their centres
    are closer than ``min_separation`` (RGB units, 0..255) or than ``min_gap_ratio`` times
    their members' spread along the line between them; parts darker than ``min_brightness``
    (the brightest pixel's RGB norm) are refused as unlit / a dead camera.
    ``shading_correction``: divide out the lighting before clustering (:func:`remove_shading`).
    ``colour_space``: 'rgb' clusters the RGB values as §VII does; 'log_rgb' clusters
    log(1 + RGB): each paint layer multiplies the colour by a constant (Beer-Lambert), so
    layers are equally spaced there and the few darkest pixels are not swallowed by the next
    level (centres and the distance-from-black ranking stay in RGB either way).
    """

    n_clusters: int = 4
    seed: int = 5
    attempts: int = 3
    min_separation: float = 10.0
    min_gap_ratio: float = 2.5
    min_brightness: float = 40.0
    max_pixels: int = 60000
    shading_correction: bool = True
    colour_space: str = 'log_rgb'

@dataclass
class Segmentation:
    """labels (H, W) int16: passes per part pixel, -1 elsewhere; centres (k, 3) float RGB of
    the clusters kept (k <= N_c); passes (k,) int of each cluster; counts (k,) pixels."""

    labels: NDArray[np.int16]
    centres: NDArray[np.float64]
    passes: NDArray[np.int64]
    counts: NDArray[np.int64]


def passes_from_centres(centres: ArrayLike) -> NDArray[np.int64]:
    """(k,) passes of cluster centres (k, 3) RGB by their distance from black: the farthest
    gets 0, the next 1, ..., the nearest k - 1 (§VII, Fig. 4)."""
    C = np.asarray(centres, float).reshape(-1, 3)
    order = np.argsort(-np.linalg.norm(C, axis=1), kind='stable')
    passes = np.empty(len(C), np.int64)
    passes[order] = np.arange(len(C))
    return passes


def _sh_basis(n: np.ndarray) -> np.ndarray:
    """(N, 9) second-order spherical-harmonic basis of unit normals (N, 3)."""
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    return np.stack([np.ones_like(x), x, y, z, x * y, x * z, y * z, x * x - y * y,
                     3 * z * z - 1], axis=1)


def remove_shading(colours: ArrayLike, normals: ArrayLike, f_scale: float = 0.04,
                   iterations: int = 15) -> NDArray[np.float64]:
    """Colours (N, 3) RGB with the lighting divided out, given each pixel's unit surface
    normal (N, 3) (camera frame, facing the camera).

    Distant-light Lambertian shading is smooth in the normal: a 9-term spherical-harmonic
    model (Ramamoorthi & Hanrahan 2001) of the log brightness is fitted with a Cauchy-robust
    loss (iteratively reweighted least squares, scale ``f_scale`` in log units), so the darker
    stain and highlights are outliers and the fit follows the one material that covers most of the
    part. Each colour is then scaled by median shading / its shading.
    """
    X = np.asarray(colours, float)
    N = np.asarray(normals, float)
    Y = np.log(np.maximum(X.mean(axis=1), 1.0))
    A = _sh_basis(N)
    top = Y >= np.median(Y)                      # start from the brighter half
    coef, *_ = np.linalg.lstsq(A[top], Y[top], rcond=None)
    for _ in range(iterations):                  # IRLS with Cauchy weights
        r = (A @ coef - Y) / f_scale
        w = 1.0 / (1.0 + r * r)
        Aw = A * w[:, None]
        coef = np.linalg.solve(A.T @ Aw + 1e-9 * np.eye(A.shape[1]), Aw.T @ Y)
    log_shade = A @ coef
    log_shade -= np.median(log_shade)
    out = X * np.exp(-np.clip(log_shade, -1.5, 1.5))[:, None]
    # highlights: nothing is brighter than the clean material (the majority), so scale the
    # few pixels above its 90th brightness percentile down to it
    b = out.mean(axis=1)
    cap = np.percentile(b, 90)
    over = b > cap
    out[over] *= (cap / b[over])[:, None]
    return out


def segment_stain(rgb: ArrayLike, mask: ArrayLike,
                  params: SegmentationParams = SegmentationParams(),
                  normals: ArrayLike | None = None,
                  palette: Segmentation | None = None) -> Segmentation:
    """k-means (OpenCV, seeded) of the RGB values of the ``mask`` pixels ((H, W, 3) uint8 and
    (H, W) bool) into N_c clusters, near-duplicate clusters merged, passes by distance from
    black. With per-pixel surface normals (H, W, 3) (camera frame) and
    ``params.shading_correction``, the lighting is divided out first (:func:`remove_shading`).

    With a ``palette`` (the Segmentation of an earlier view of the same stain), no k-means is
    run: each pixel takes the passes of the nearest palette centre (in the clustering space).
    After a cleaning pass the stain is a continuum of partly removed paint, which a fresh,
    relative k-means would merge into the clean colour; the first view's levels do not move.

    Raises:
        SegmentationError: no pixels in the mask, or the part is (nearly) all black.
    """
    img = np.asarray(rgb)
    m = np.asarray(mask, bool)
    if img.ndim != 3 or img.shape[2] != 3 or img.shape[:2] != m.shape:
        raise SegmentationError(f'rgb {img.shape} and mask {m.shape} do not match: expected '
                                '(H, W, 3) and (H, W)')
    X = img[m].astype(np.float32)
    if len(X) == 0:
        raise SegmentationError('no part pixels to segment: the part is not visible')
    if np.linalg.norm(X, axis=1).max() < params.min_brightness:
        raise SegmentationError(
            f'the part looks black: brightest pixel {X.max(axis=0).astype(int).tolist()} '
            f'(RGB norm under {params.min_brightness:g}): no light, or a dead camera')
    if normals is not None and params.shading_correction:
        nrm = np.asarray(normals, float)
        if nrm.shape != m.shape + (3,):
            raise SegmentationError(f'normals {nrm.shape} do not match the mask {m.shape}')
        X = remove_shading(X, nrm[m]).astype(np.float32)
    F = np.log1p(X) if params.colour_space == 'log_rgb' else X
    if palette is not None:
        P = np.asarray(palette.centres, float)
        PF = np.log1p(P) if params.colour_space == 'log_rgb' else P
        lab = _nearest(F, PF)
        labels = np.full(m.shape, -1, np.int16)
        labels[m] = np.asarray(palette.passes)[lab]
        return Segmentation(labels, P, np.asarray(palette.passes, np.int64),
                            np.bincount(lab, minlength=len(P)))
    if len(X) > params.max_pixels:                      # k-means on a fixed subsample
        rng = np.random.default_rng(params.seed)
        pick = rng.choice(len(X), params.max_pixels, replace=False)
        fit_F, fit_X = F[pick], X[pick]
    else:
        fit_F, fit_X = F, X
    k = int(min(params.n_clusters, len(np.unique(fit_F, axis=0))))
    cv2.setRNGSeed(params.seed)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    _, _, centres = cv2.kmeans(np.ascontiguousarray(fit_F, np.float32), k, None, crit,
                               params.attempts, cv2.KMEANS_PP_CENTERS)
    centres_f = _merge_close(centres.astype(float), fit_F, fit_X, params.min_separation,
                             params.min_gap_ratio)
    lab = _nearest(F, centres_f)
    centres = np.array([X[lab == c].mean(axis=0) if (lab == c).any() else np.expm1(centres_f[c])
                        for c in range(len(centres_f))])
    passes = passes_from_centres(centres)
    labels = np.full(m.shape, -1, np.int16)
    labels[m] = passes[lab]
    counts = np.bincount(lab, minlength=len(centres))
    return Segmentation(labels, centres, passes, counts)


def _nearest(X: np.ndarray, centres: np.ndarray) -> np.ndarray:
    d = ((X[:, None, :] - centres[None].astype(np.float32)) ** 2).sum(axis=2)
    return np.argmin(d, axis=1)


def _merge_close(centres: np.ndarray, F: np.ndarray, X: np.ndarray, min_sep: float,
                 min_ratio: float) -> np.ndarray:
    """Merge clusters that are one colour split in two: the pair with the smallest gap / spread
    ratio in the clustering space ``F`` (centre distance over the sum of the members' spreads
    along the line joining the centres) while it is under ``min_ratio``, or whose members' mean
    RGB (``X``) are closer than ``min_sep``. Returns centres in the clustering space."""
    C = centres.copy()
    while len(C) > 1:
        lab = _nearest(F, C)
        rgb = [X[lab == c].mean(axis=0) if (lab == c).any() else None for c in range(len(C))]
        best = (np.inf, -1, -1)
        for i in range(len(C)):
            for j in range(i + 1, len(C)):
                d = float(np.linalg.norm(C[i] - C[j]))
                u = (C[i] - C[j]) / max(d, 1e-12)
                si = np.std(F[lab == i] @ u) if (lab == i).sum() > 1 else 0.0
                sj = np.std(F[lab == j] @ u) if (lab == j).sum() > 1 else 0.0
                ratio = d / max(si + sj, 1e-12)
                if rgb[i] is None or rgb[j] is None or np.linalg.norm(rgb[i] - rgb[j]) < min_sep:
                    ratio = 0.0
                if ratio < best[0]:
                    best = (ratio, i, j)
        ratio, i, j = best
        if ratio >= min_ratio:
            break
        both = (lab == i) | (lab == j)
        merged = F[both].mean(axis=0) if both.any() else C[i]
        C = np.vstack([np.delete(C, [i, j], axis=0), merged])
    lab = _nearest(F, C)
    return np.array([F[lab == c].mean(axis=0) if (lab == c).any() else C[c]
                     for c in range(len(C))])


def overlay(rgb: ArrayLike, labels: ArrayLike, alpha: float = 0.55) -> NDArray[np.uint8]:
    """Debug image (H, W, 3) uint8: part pixels tinted by passes (0 green, 1 yellow, 2 orange,
    3+ red), the rest as in ``rgb``."""
    palette = np.array([[40, 200, 60], [240, 220, 40], [250, 140, 20], [230, 30, 30]], float)
    out = np.asarray(rgb, float).copy()
    lab = np.asarray(labels)
    on = lab >= 0
    tint = palette[np.clip(lab[on], 0, len(palette) - 1)]
    out[on] = (1 - alpha) * out[on] + alpha * tint
    return np.clip(out, 0, 255).astype(np.uint8)
