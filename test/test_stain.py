"""Seeded stains: exact size, determinism, pass levels, connected blobs, config defaults."""
from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from cleaning_cell.config import load_config
from cleaning_cell.configured import stain_for
from cleaning_cell.core.geometry.mesh import PartMesh
from cleaning_cell.core.geometry.stain import (
    count_components,
    generate_stain,
    generate_stain_blobs,
    stain_stats,
)
from cleaning_cell.core.geometry.surfaces import demo_bowl, schwefel_surface


@pytest.fixture(scope='module')
def bowl() -> PartMesh:
    return demo_bowl()


@pytest.fixture(scope='module')
def schwefel() -> PartMesh:
    return schwefel_surface()


def two_squares(n: int = 10) -> PartMesh:
    """Two disjoint flat n x n grids 1 m apart (two components of 2 n^2 faces each)."""
    t = np.linspace(0, 0.2, n + 1)
    X, Y = np.meshgrid(t, t)
    v = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    idx = np.arange(X.size).reshape(X.shape)
    a, b, c, d = (idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(),
                  idx[1:, :-1].ravel())
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return PartMesh(np.vstack([v, v + [1.0, 0, 0]]), np.vstack([f, f + len(v)]), 'squares')


@pytest.mark.parametrize('n_faces', [1, 3, 250, 1000, 4321])
def test_exact_count_and_levels(bowl, n_faces):
    s = generate_stain(bowl, n_faces, seed=5)
    assert s.shape == (bowl.n_faces,) and s.dtype == np.int8
    assert (s > 0).sum() == n_faces
    assert s.min() == 0 and s.max() <= 3
    if n_faces >= 250:
        assert set(np.unique(s[s > 0])) == {1, 2, 3}


def test_deterministic_per_seed_and_seeds_differ(bowl):
    a = generate_stain(bowl, 1000, seed=1)
    assert_array_equal(a, generate_stain(bowl, 1000, seed=1))
    b = generate_stain(bowl, 1000, seed=2)
    assert (a > 0).sum() == (b > 0).sum() == 1000
    overlap = ((a > 0) & (b > 0)).sum()
    assert overlap < 500                    # different centres, not a shifted copy


@pytest.mark.parametrize('seed', [0, 1, 7])
def test_blobs_connected_disjoint_and_sized(schwefel, seed):
    passes, blob = generate_stain_blobs(schwefel, 4500, seed=seed, n_blobs=3)
    assert_array_equal(passes > 0, blob >= 0)
    ids = np.unique(blob[blob >= 0])
    assert len(ids) >= 3
    for k in ids:
        assert count_components(schwefel, blob == k) == 1, k


@pytest.mark.parametrize('max_passes', [1, 3, 5])
def test_passes_fall_from_core_to_rim(bowl, max_passes):
    passes, blob = generate_stain_blobs(bowl, 1200, seed=3, n_blobs=3, max_passes=max_passes)
    assert set(np.unique(passes[passes > 0])) == set(range(1, max_passes + 1))
    c = bowl.face_centroids
    for k in np.unique(blob[blob >= 0]):
        ids = np.flatnonzero(blob == k)
        core = ids[passes[ids] == passes[ids].max()]
        centre = c[core].mean(axis=0)
        mean_dist = [np.linalg.norm(c[ids[passes[ids] == p]] - centre, axis=1).mean()
                     for p in range(max_passes, 0, -1)]
        assert np.argmin(mean_dist) == 0, (k, mean_dist)        # the core is the innermost
        if max_passes > 1:
            assert mean_dist[-1] > 2 * mean_dist[0]
        if max_passes == 3:                                     # 3 rings: strictly outward
            assert np.all(np.diff(mean_dist) > 0), (k, mean_dist)
        # rank rule: about 1/9, 3/9, 5/9 of a blob at 3, 2, 1 passes
        if max_passes == 3:
            frac = [(passes[ids] == p).mean() for p in (3, 2, 1)]
            np.testing.assert_allclose(frac, [1 / 9, 3 / 9, 5 / 9], atol=0.01)


def test_full_component_is_used_then_blob_moves_on():
    m = two_squares(10)                      # 200 faces per component
    passes, blob = generate_stain_blobs(m, 300, seed=0, n_blobs=1)
    assert (passes > 0).sum() == 300
    for k in np.unique(blob[blob >= 0]):
        assert count_components(m, blob == k) == 1
    assert count_components(m, passes > 0) == 2
    everything = generate_stain(m, m.n_faces, seed=0, n_blobs=2)
    assert (everything > 0).all()


def test_zero_faces(bowl):
    s = generate_stain(bowl, 0, seed=0)
    assert not s.any()


@pytest.mark.parametrize('kwargs,msg', [
    ({'n_faces': 10 ** 6}, r'demo_bowl: stain n_faces = 1000000 outside \[0, '),
    ({'n_faces': -1}, 'stain n_faces = -1 outside'),
    ({'n_faces': 2.5}, 'stain n_faces must be an integer, got 2.5'),
    ({'seed': -3}, 'stain seed = -3 outside'),
    ({'n_blobs': 0}, 'stain n_blobs = 0 outside'),
    ({'max_passes': 0}, r'stain max_passes = 0 outside \[1, 127\]'),
])
def test_bad_arguments(bowl, kwargs, msg):
    args = {'n_faces': 100, 'seed': 1} | kwargs
    with pytest.raises(ValueError, match=msg):
        generate_stain(bowl, **args)


def test_stain_for_uses_parts_yaml(bowl):
    st = load_config('parts.yaml').section('parts.demo_bowl.stain')
    s = stain_for('demo_bowl', bowl)
    assert_array_equal(s, generate_stain(bowl, st.get('n_faces'), st.get('seed'),
                                         st.get('n_blobs'), st.get('max_passes')))
    assert (s > 0).sum() == 1000
    with pytest.raises(ValueError, match="no part 'teapot'"):
        stain_for('teapot', bowl)


def test_stain_stats(bowl):
    s = generate_stain(bowl, 900, seed=4)
    st = stain_stats(bowl, s)
    assert st['n_faces'] == 900
    assert st['area'] == pytest.approx(bowl.face_areas[s > 0].sum())
    assert sum(st['faces_per_pass'].values()) == 900
    assert st['n_components'] == count_components(bowl, s > 0) >= 1


def test_demo_and_synthetic_stain_sizes(bowl, schwefel):
    """The paper's sizes: ~1000 faces on the bowl, 4000-5000 on the synthetic parts."""
    cfg = load_config('parts.yaml')
    for name in ('sine', 'schwefel', 'concave_bowl', 'hyperboloid'):
        assert 4000 <= cfg.get_int(f'parts.{name}.stain.n_faces') <= 5000
    assert cfg.get_int('parts.demo_bowl.stain.n_faces') == 1000
    s = stain_for('schwefel', schwefel)
    assert (s > 0).sum() == cfg.get_int('parts.schwefel.stain.n_faces')


def test_placed_centres_grow_the_first_blobs_there(bowl):
    centres = bowl.face_centroids[[100, 9000]] + [0.0, 0.0, 0.002]
    passes, blob = generate_stain_blobs(bowl, 300, 7, 3, 3, centres)
    assert (passes > 0).sum() == 300 and (np.bincount(blob[blob >= 0]) == 100).all()
    assert blob[100] == 0 and blob[9000] == 1           # the faces nearest the points
    again, _ = generate_stain_blobs(bowl, 300, 7, 3, 3, centres)
    assert_array_equal(again, passes)
    # without centres the same seed places its blobs elsewhere
    assert (generate_stain_blobs(bowl, 300, 7, 3, 3)[0] != passes).any()


@pytest.mark.parametrize('centres,msg', [
    ([[0.0, 0.0]], r'list of \[x, y, z\] points'),
    ([[0.0, 0.0, 0.0]] * 4, r'4 stain centres for n_blobs = 3'),
    ([[0.0, 0.0, 5.0]], r'stain centre 0 = \[0.0, 0.0, 5.0\] is more than 1 cm outside'),
])
def test_bad_centres_are_named(bowl, centres, msg):
    with pytest.raises(ValueError, match=msg):
        generate_stain_blobs(bowl, 300, 7, 3, 3, centres)


def test_bad_centres_in_parts_yaml_name_file_and_field(tmp_path):
    from cleaning_cell.config import ConfigError, load_config
    from cleaning_cell.settings.geometry import stain_centres

    f = tmp_path / 'parts.yaml'
    f.write_text('parts:\n  p:\n    stain: {n_faces: 10, seed: 0, centres: [[0.1, 0.2]]}\n')
    with pytest.raises(ConfigError, match=r"parts.yaml.*field 'centres'.*\[\[0.1, 0.2\]\]"):
        stain_centres(load_config(f).section('parts.p.stain'))

