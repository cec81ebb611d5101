"""Stain segmentation: k-means in RGB, passes by distance from black, merging, shading,
refusals."""
from __future__ import annotations

import numpy as np
import pytest

from cleaning_cell.config import Config, ConfigError
from cleaning_cell.core.perception.stain_segmentation import (
    SegmentationError,
    SegmentationParams,
    overlay,
    passes_from_centres,
    remove_shading,
    segment_stain,
)
from cleaning_cell.settings.perception import segmentation_from_config

LEVELS = np.array([[226, 220, 204], [136, 114, 94], [81, 60, 43], [49, 31, 20]], float)


def _image(levels_map: np.ndarray, palette: np.ndarray = LEVELS, noise: float = 3.0,
           seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = palette[levels_map] + rng.normal(0, noise, levels_map.shape + (3,))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _levels(shape=(60, 80), seed=1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lv = np.zeros(shape, int)
    for k, r in ((1, 18), (2, 11), (3, 5)):
        c = rng.integers(20, 40, 2)
        yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
        lv[(yy - c[0]) ** 2 + (xx - c[1]) ** 2 < r * r] = k
    return lv


def test_passes_rank_clusters_by_distance_from_black():
    centres = [[10, 10, 10], [200, 200, 200], [100, 90, 80], [40, 50, 30]]
    np.testing.assert_array_equal(passes_from_centres(centres), [3, 0, 1, 2])
    np.testing.assert_array_equal(passes_from_centres([[5, 5, 5]]), [0])


def test_four_levels_are_recovered_exactly():
    lv = _levels()
    mask = np.ones(lv.shape, bool)
    mask[:, :5] = False                                   # background not segmented
    seg = segment_stain(_image(lv), mask)
    assert len(seg.centres) == 4
    np.testing.assert_array_equal(seg.labels[mask], lv[mask])
    assert (seg.labels[~mask] == -1).all()
    np.testing.assert_allclose(np.sort(np.linalg.norm(seg.centres, axis=1)),
                               np.sort(np.linalg.norm(LEVELS, axis=1)), atol=2.0)
    assert seg.counts.sum() == mask.sum()


def test_fewer_colours_than_clusters_are_merged_not_split():
    lv = np.minimum(_levels(), 2)                         # level 3 cleaned away: 3 colours
    seg = segment_stain(_image(lv, noise=6.0), np.ones(lv.shape, bool))
    assert len(seg.centres) == 3
    np.testing.assert_array_equal(seg.labels, lv)
    clean = np.zeros((40, 40), int)                       # fully clean: one colour, 0 passes
    seg = segment_stain(_image(clean, noise=8.0), np.ones(clean.shape, bool))
    assert len(seg.centres) == 1 and (seg.labels == 0).all()


def test_segmentation_is_deterministic_per_seed():
    lv = _levels(seed=3)
    img = _image(lv, noise=12.0, seed=4)
    mask = np.ones(lv.shape, bool)
    a = segment_stain(img, mask, SegmentationParams(seed=9))
    b = segment_stain(img, mask, SegmentationParams(seed=9))
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.centres, b.centres)


def test_shading_is_divided_out_before_clustering():
    rng = np.random.default_rng(2)
    n = rng.normal(size=(6000, 3))
    n[:, 2] = -np.abs(n[:, 2]) - 0.3                      # facing the camera (-z)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    light = np.array([0.5, -0.3, -1.0]) / np.linalg.norm([0.5, -0.3, -1.0])
    shade = 0.6 + 0.45 * np.clip(n @ light, 0, None)
    stain = np.arange(6000) % 5 == 0                      # 20 % stained
    albedo = np.where(stain[:, None], LEVELS[1], LEVELS[0])
    X = albedo * shade[:, None]
    C = remove_shading(X, n)
    raw_spread = np.std(X[~stain].mean(axis=1))
    fixed_spread = np.std(C[~stain].mean(axis=1))
    assert raw_spread > 15 and fixed_spread < 0.2 * raw_spread
    assert np.std(C[stain].mean(axis=1)) < 0.3 * np.std(X[stain].mean(axis=1))
    # clean and stain now separate by far more than their spreads
    gap = C[~stain].mean(axis=1).min() - C[stain].mean(axis=1).max()
    assert gap > 30


def test_black_or_empty_input_is_refused():
    black = np.zeros((30, 30, 3), np.uint8)
    with pytest.raises(SegmentationError, match='looks black'):
        segment_stain(black, np.ones((30, 30), bool))
    with pytest.raises(SegmentationError, match='no part pixels'):
        segment_stain(_image(_levels()), np.zeros((60, 80), bool))
    with pytest.raises(SegmentationError, match='do not match'):
        segment_stain(black, np.ones((10, 10), bool))


def test_overlay_tints_only_part_pixels():
    rgb = np.full((4, 4, 3), 100, np.uint8)
    labels = -np.ones((4, 4), np.int16)
    labels[1, 1], labels[2, 2] = 0, 3
    out = overlay(rgb, labels)
    assert (out[labels < 0] == 100).all()
    assert out[1, 1, 1] > out[1, 1, 0] and out[2, 2, 0] > out[2, 2, 1]


def test_params_from_config():
    p = segmentation_from_config(Config({'segmentation': {'n_clusters': 3}}, 'p.yaml'))
    assert p.n_clusters == 3 and p.seed == SegmentationParams().seed
    with pytest.raises(ConfigError, match="p.yaml: field 'segmentation.n_clusters'"):
        segmentation_from_config(Config({'segmentation': {'n_clusters': 1}}, 'p.yaml'))


def test_palette_keeps_the_first_views_levels():
    """After cleaning, paint is a continuum between the levels; a palette from the first view
    classifies it by nearest level, where a fresh relative k-means merges it into clean."""
    from cleaning_cell.core.perception.stain_segmentation import SegmentationParams, segment_stain

    clean = np.array([226.0, 220.0, 204.0])
    f = np.array([0.60, 0.52, 0.46])
    rng = np.random.default_rng(0)

    def image(layers):
        px = clean * f ** layers[:, None] + rng.normal(0, 1.5, (len(layers), 3))
        return np.clip(px, 0, 255).astype(np.uint8).reshape(1, -1, 3)

    params = SegmentationParams(shading_correction=False)
    first = np.repeat([0.0, 1.0, 2.0, 3.0], [4000, 300, 200, 100]).astype(float)
    seg0 = segment_stain(image(first), np.ones((1, first.size), bool), params)
    assert sorted(seg0.passes.tolist()) == [0, 1, 2, 3]
    # after a pass: 95 % clean, the rest spread over 0.2 .. 1.4 layers left
    later = np.concatenate([np.zeros(4000), np.linspace(0.2, 1.4, 300)])
    img = image(later)
    mask = np.ones((1, later.size), bool)
    kept = segment_stain(img, mask, params, palette=seg0).labels[0]
    want = np.rint(later).astype(int)            # nearest level in log space = rounding
    assert (kept == want).mean() > 0.97
    assert abs(int((kept[4000:] > 0).sum()) - int((want[4000:] > 0).sum())) <= 3
    fresh = segment_stain(img, mask, params).labels[0]
    assert (fresh == want).mean() < (kept == want).mean()
