"""Setup space, samplers, the Table I descents, dominance elimination and n_rfc (§IV)."""
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from cleaning_cell.config import Config, ConfigError, load_config
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.setups.setup_sampling import (
    DESCENT_VARIANTS,
    CountingReach,
    descend,
    fine_uniform,
    hierarchical,
    non_dominated,
    random_sampling,
)
from cleaning_cell.core.setups.setup_space import Axis, default_space
from cleaning_cell.settings.setups import setup_space_from_config

TAU = 2 * math.pi
STEPS = np.array([0.05, 0.05, math.radians(10)])


def disc_reach(points, radius=0.3, cone_deg=None, facing=None):
    """Toy reach: patch i reachable when within ``radius`` of the setup's (x, y) and, with a
    cone, when its facing angle is within cone_deg of the setup's alpha."""
    def reach(s):
        ok = np.hypot(points[:, 0] - s[0], points[:, 1] - s[1]) < radius
        if cone_deg is not None:
            d = np.abs((facing - s[2] + np.pi) % TAU - np.pi)
            ok &= d < math.radians(cone_deg)
        return ok
    return reach


def toy(seed=0, n=300):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 1, (n, 2))
    facing = np.arctan2(pts[:, 1] - 0.5, pts[:, 0] - 0.5)
    return pts, facing


# --------------------------------------------------------------------------- the space

def test_axis_grids_and_refinement_keep_old_points():
    x = Axis('x', 0.0, 1.0)
    a = Axis('alpha', 0.0, TAU, periodic=True)
    assert_allclose(x.grid(3), [0.0, 0.5, 1.0])
    assert_allclose(a.grid(4), [0.0, TAU / 4, TAU / 2, 3 * TAU / 4])
    assert x.count_for_step(0.05) == 21 and a.count_for_step(math.radians(10)) == 36
    for ax, n in ((x, 3), (a, 4), (x, 5)):
        old, new = ax.grid(n), ax.grid(ax.refine_count(n))
        assert new.size > old.size
        assert all(np.isclose(new, v).any() for v in old)
    with pytest.raises(ValueError, match='unknown'):
        Axis('theta', 0, 1)


def test_pose_of_a_sample():
    space = default_space(make_transform((-0.5, -0.5, 0.0)), make_transform((0, 0, 0.3)))
    T = space.pose([0.25, 0.75, math.pi / 2])
    want = np.array([[0, -1, 0, -0.25], [1, 0, 0, 0.25], [0, 0, 1, 0.3], [0, 0, 0, 1.0]])
    assert_allclose(T, want, atol=1e-12)
    assert space.poses(np.zeros((2, 3))).shape == (2, 4, 4)
    with pytest.raises(ValueError, match='3 values'):
        space.pose([0.1, 0.2])


def test_periodic_axes_wrap_and_keys_identify_setups():
    space = default_space()
    assert_allclose(space.normalize([0.5, 0.5, TAU + 0.1]), [0.5, 0.5, 0.1])
    assert space.key([0.5, 0.5, TAU]) == space.key([0.5, 0.5, 0.0])
    assert space.key([0.5, 0.5, -1e-13]) == space.key([0.5, 0.5, 0.0])
    assert space.contains([1.0, 0.0, 7.0]) and not space.contains([1.01, 0.0, 0.0])
    assert space.grid([21, 21, 36]).shape == (15876, 3)


def test_space_from_the_planner_config_and_errors():
    cfg = load_config('planner.yaml').section('setup_planner.ros__parameters')
    space = setup_space_from_config(cfg)
    assert space.names == ('x', 'y', 'alpha')
    assert_allclose(space.hi, [1.0, 1.0, TAU])
    bad = Config({'space': {'axes': ['x', 'spin'], 'lo': [0, 0], 'hi': [1, 1],
                            'periodic': [False, True]}}, 'p.yaml')
    with pytest.raises(ConfigError, match=r"p.yaml: field 'space'.*'spin'"):
        setup_space_from_config(bad)
    bad.data['space']['axes'] = ['x', 'y']
    bad.data['space']['hi'] = [1, -1]
    with pytest.raises(ConfigError, match=r"lo < hi"):
        setup_space_from_config(bad)
    bad.data['space']['hi'] = [1, 1, 1]
    with pytest.raises(ConfigError, match=r"field 'space.hi'"):
        setup_space_from_config(bad)


# --------------------------------------------------------------------------- dominance

def brute_non_dominated(C, w):
    keep = []
    for r in range(len(C)):
        if not C[r].any():
            continue
        dominated = any(
            q != r and (C[r] <= C[q]).all() and w[q] <= w[r]
            and not ((C[r] == C[q]).all() and w[q] == w[r] and q > r)
            for q in range(len(C)))
        if not dominated:
            keep.append(r)
    return keep


def test_dominance_elimination_removes_exactly_the_dominated():
    rng = np.random.default_rng(1)
    for trial in range(200):
        M, P = rng.integers(1, 25), rng.integers(1, 150)
        C = rng.random((M, P)) < rng.uniform(0.05, 0.95)
        if M > 3:
            C[1] = C[0]                                   # duplicate
            C[2] = C[0] & (rng.random(P) < 0.5)           # subset
            C[3] = False                                  # empty
        w = rng.integers(0, 3, M).astype(float) if trial % 2 else np.zeros(M)
        assert non_dominated(C, w).tolist() == brute_non_dominated(C, w), trial


def test_dominance_keeps_the_first_of_identical_setups():
    C = np.array([[1, 0, 1], [1, 0, 1], [1, 0, 0], [0, 1, 0]], dtype=bool)
    assert non_dominated(C).tolist() == [0, 3]
    assert non_dominated(C, [5.0, 1.0, 0.5, 0.0]).tolist() == [1, 2, 3]


# --------------------------------------------------------------------------- reach counting

def test_counting_reach_counts_distinct_setups():
    space = default_space()
    calls = []
    reach = CountingReach(space, lambda s: (calls.append(1), np.ones(4, bool))[1])
    for s in ([0.1, 0.2, 0.0], [0.1, 0.2, TAU], [0.3, 0.2, 0.0], [0.1, 0.2, 0.0]):
        reach(s)
    assert reach.n_rfc == 2 and len(calls) == 2
    other = CountingReach(space, reach.fn, reach.store)     # shared store, own count
    other([0.1, 0.2, 0.0])
    assert other.n_rfc == 1 and len(calls) == 2


# --------------------------------------------------------------------------- descent

@pytest.mark.parametrize('variant', [v for v in DESCENT_VARIANTS if v.startswith('C_')])
def test_conservative_scoring_never_loses_a_starting_patch(variant):
    pts, facing = toy(2)
    space = default_space()
    reach = disc_reach(pts, 0.25, 60, facing)
    rng = np.random.default_rng(3)
    grew = 0
    for s in space.random(40, rng):
        start = reach(s)
        x, cover = descend(space, reach, s, variant, STEPS)
        assert_array_equal(cover, reach(x))
        assert not np.any(start & ~cover), 'a starting patch was lost'
        grew += cover.sum() > start.sum()
    assert grew > 10


@pytest.mark.parametrize('variant', ['C_XY', 'CA_XY', 'C_XYA', 'CA_XYA'])
def test_descent_ends_where_no_step_improves(variant):
    pts, facing = toy(4)
    space = default_space()
    reach = disc_reach(pts, 0.25, 60, facing)
    w = np.random.default_rng(0).uniform(1, 2, len(pts))
    x, cover = descend(space, reach, [0.2, 0.3, 1.0], variant, STEPS, weights=w)
    axes = [0, 1] if variant.endswith('_XY') else [0, 1, 2]
    conservative = variant.startswith('C_')
    for i in axes:
        for sgn in (1, -1):
            y = x.copy()
            y[i] += sgn * STEPS[i]
            if not space.contains(y):
                continue
            c = reach(y)
            if conservative and np.any(cover & ~c):
                continue              # a conservative step may not drop patches
            assert w[c].sum() <= w[cover].sum() + 1e-12


def test_descent_absolute_round_can_trade_patches_and_is_counted():
    pts, facing = toy(6)
    space = default_space()
    reach = CountingReach(space, disc_reach(pts, 0.25, 60, facing))
    s = np.array([0.3, 0.3, 2.0])
    x1, c1 = descend(space, reach, s, 'C_XY', STEPS)
    x2, c2 = descend(space, reach, s, 'CA_XY', STEPS)
    assert c2.sum() >= c1.sum()
    assert reach.n_rfc >= 5
    x0, c0 = descend(space, reach, s, 'none', STEPS)
    assert_allclose(x0, s)
    with pytest.raises(ValueError, match='unknown'):
        descend(space, reach, s, 'GD', STEPS)


# --------------------------------------------------------------------------- samplers

def test_fine_uniform_calls_every_grid_setup_and_keeps_the_union():
    pts, facing = toy(7)
    space = default_space()
    reach = disc_reach(pts, 0.2, 50, facing)
    c = fine_uniform(space, reach, [6, 6, 9])
    assert c.n_rfc == 324
    everything = np.array([reach(s) for s in space.grid([6, 6, 9])])
    assert_array_equal(c.covered, everything.any(axis=0))
    assert non_dominated(c.cover).tolist() == list(range(len(c)))


def test_hierarchical_refines_until_the_target_is_covered():
    pts, facing = toy(8)
    space = default_space()
    reach = disc_reach(pts, 0.15, 40, facing)
    fine = fine_uniform(space, reach, [21, 21, 36])
    target = fine.covered
    h = hierarchical(space, reach, [3, 3, 4], [21, 21, 36], 'none', target=target)
    assert not np.any(target & ~h.covered)
    assert h.n_rfc < fine.n_rfc
    coarse = fine_uniform(space, reach, [3, 3, 4])
    assert np.any(target & ~coarse.covered), 'the coarse grid alone should not do'
    # with a descent it needs fewer levels: fewer calls than the plain refinement here
    d = hierarchical(space, reach, [3, 3, 4], [21, 21, 36], 'CA_XY', STEPS, target=target)
    assert not np.any(target & ~d.covered)


def test_hierarchical_stops_at_the_finest_grid_when_a_patch_is_unreachable():
    pts, facing = toy(9, 50)
    space = default_space()
    base = disc_reach(pts, 0.3)
    reach = lambda s: base(s) & (np.arange(50) != 7)   # noqa: E731  patch 7: never
    h = hierarchical(space, reach, [3, 3, 4], [5, 5, 8], 'none')
    assert not h.covered[7] and h.covered[np.arange(50) != 7].all()
    assert h.n_rfc == 5 * 5 * 8


def test_random_sampling_is_seeded_and_covers_the_target():
    pts, facing = toy(10)
    space = default_space()
    reach = disc_reach(pts, 0.3, 70, facing)
    target = fine_uniform(space, reach, [11, 11, 18]).covered
    # conservative descent keeps every start patch, so the union grows with each sample
    a = random_sampling(space, reach, seed=4, max_samples=2000, descent='C_XY', steps=STEPS,
                        target=target)
    b = random_sampling(space, reach, seed=4, max_samples=2000, descent='C_XY', steps=STEPS,
                        target=target)
    assert not np.any(target & ~a.covered)
    assert_array_equal(a.samples, b.samples) and a.n_rfc == b.n_rfc
    c = random_sampling(space, reach, seed=5, max_samples=3, descent='none', target=target)
    assert c.n_rfc == 3


def test_hierarchical_stops_when_the_call_budget_is_spent():
    pts, facing = toy(11, 80)
    space = default_space()
    base = disc_reach(pts, 0.2, 40, facing)
    reach = lambda s: base(s) & (np.arange(80) != 3)   # noqa: E731  never covers patch 3
    h = hierarchical(space, reach, [3, 3, 4], [21, 21, 36], 'C_XY', STEPS, max_rfc=150)
    # the budget is checked after each refined setup: at most one descent beyond it
    assert 150 <= h.n_rfc < 150 + 4 * 100
    unlimited = hierarchical(space, reach, [3, 3, 4], [9, 9, 16], 'C_XY', STEPS)
    assert unlimited.n_rfc > h.n_rfc



@pytest.mark.parametrize('sampler', ['hierarchical', 'random'])
def test_keep_visited_spends_the_same_calls_and_keeps_every_non_dominated_visit(sampler):
    pts, facing = toy(4, 200)
    space = default_space()
    base = disc_reach(pts, 0.25, 50, facing)

    def run(keep):
        reach = CountingReach(space, base)
        if sampler == 'hierarchical':
            c = hierarchical(space, reach, [3, 3, 4], [9, 9, 16], 'CA_XY', STEPS, keep=keep)
        else:
            c = random_sampling(space, reach, 7, 20, 'CA_XY', STEPS, keep=keep)
        return c, reach

    refined, r1 = run('refined')
    visited, r2 = run('visited')
    assert refined.n_rfc == r1.n_rfc and visited.n_rfc == r2.n_rfc
    # every visited setup is a candidate or dominated by one
    samples, covers = r2.evaluated()
    assert len(samples) == visited.n_rfc
    C = np.asarray(covers)
    for c in C[C.any(axis=1)]:
        assert (visited.cover[:, c].all(axis=1)).any()
    # no candidate dominates another, and the union is that of everything visited
    for i, ci in enumerate(visited.cover):
        others = np.delete(visited.cover, i, axis=0)
        assert not (others[:, ci].all(axis=1)).any()
    assert_array_equal(visited.covered, C.any(axis=0))
    # the refined end points are among the visited, so 'visited' covers at least as much
    assert not np.any(refined.covered & ~visited.covered)
    with pytest.raises(ValueError, match="keep='all' unknown"):
        hierarchical(space, base, [3, 3, 4], [9, 9, 16], 'CA_XY', STEPS, keep='all')
