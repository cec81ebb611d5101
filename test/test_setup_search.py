"""Branch-and-bound (Alg. 1-2) against brute force over ordered plans, its switches and counts,
the strong bound, and row generation."""
import itertools
import math

import numpy as np
import pytest

from cleaning_cell.core.setups.cost_model import CostModel, build_cover_problem, sequence_time
from cleaning_cell.core.setups.setup_search import (
    _cost_step,
    _Search,
    branch_and_bound,
    row_generation,
)

COST = CostModel(setup_time=20.0, tool_width=0.02, tool_speed=0.05, reposition_time=15.0)
SETTINGS = [dict(bound=b, branching=br, guiding=g, pruning=p, forced_move=f)
            for b in ('paper', 'strong') for br in ('all', 'element')
            for g in (True, False) for p in (True, False) for f in (True, False)]


def brute_force(cover, areas, passes, cost=COST, setup_times=None):
    """Cheapest ordered sequence of distinct setups under the first-cover rule (the empty plan
    too: it is complete when nothing needs passes)."""
    best = math.inf
    for k in range(0, cover.shape[0] + 1):
        for order in itertools.permutations(range(cover.shape[0]), k):
            best = min(best, sequence_time(order, cover, areas, passes, cost, setup_times))
    return best


def random_instance(rng, max_m=5, max_p=12):
    M, P = int(rng.integers(2, max_m + 1)), int(rng.integers(3, max_p + 1))
    cover = rng.random((M, P)) < 0.45
    areas = rng.uniform(1e-4, 5e-4, P)
    passes = rng.integers(0, 4, P)
    passes[~cover.any(axis=0)] = 0
    return cover, areas, passes


def test_branch_and_bound_equals_brute_force_on_random_instances():
    rng = np.random.default_rng(0)
    for trial in range(40):
        cover, areas, passes = random_instance(rng)
        want = brute_force(cover, areas, passes)
        pb = build_cover_problem(cover, areas, passes, COST)
        for s in SETTINGS:
            r = branch_and_bound(pb, 10.0, **s)
            assert r.proved and r.status == 'optimal', (trial, s)
            assert r.cost == pytest.approx(want, rel=1e-12), (trial, s)
            # the plan in its execution order costs what the search says under first cover
            order = [int(pb.option_pose[v]) for v in r.options]
            assert sequence_time(order, cover, areas, passes, COST) == pytest.approx(r.cost)


def test_replanning_setup_times_match_brute_force():
    rng = np.random.default_rng(1)
    for _ in range(20):
        cover, areas, passes = random_instance(rng)
        ts = np.full(cover.shape[0], COST.setup_time)
        ts[0] = 0.0                                       # the pose the part is in now
        want = brute_force(cover, areas, passes, setup_times=ts)
        pb = build_cover_problem(cover, areas, passes, COST, setup_times=ts)
        assert branch_and_bound(pb, 10.0).cost == pytest.approx(want, rel=1e-12)


def test_lazy_rows_give_the_same_optimum():
    rng = np.random.default_rng(2)
    for _ in range(20):
        cover, areas, passes = random_instance(rng, 7, 30)
        pb = build_cover_problem(cover, areas, passes, COST)
        full = branch_and_bound(pb, 10.0)
        lazy = branch_and_bound(pb, 10.0, lazy_rows=True)
        assert lazy.proved and lazy.cost == pytest.approx(full.cost, rel=1e-12)


def test_the_bounds_are_admissible_at_the_root():
    rng = np.random.default_rng(3)
    for _ in range(30):
        cover, areas, passes = random_instance(rng, 6, 16)
        pb = build_cover_problem(cover, areas, passes, COST)
        opt = branch_and_bound(pb, 10.0).cost
        for bound in ('paper', 'strong'):
            s = _Search(pb, 10.0, True, True, True, bound, 'element', None)
            assert s.lower_bound() <= opt + 1e-9, bound     # at the root: all still to pay


def test_pruning_and_element_branching_expand_fewer_nodes():
    rng = np.random.default_rng(4)
    cover = rng.random((9, 40)) < 0.35
    passes = rng.integers(1, 4, 40)
    passes[~cover.any(axis=0)] = 0
    pb = build_cover_problem(cover, rng.uniform(1e-4, 3e-4, 40), passes, COST)
    runs = {(g, p): branch_and_bound(pb, 20.0, guiding=g, pruning=p, bound='paper',
                                     branching='all')
            for g in (True, False) for p in (True, False)}
    costs = {r.cost for r in runs.values()}
    assert len(costs) == 1
    assert runs[(True, True)].n_expansions < runs[(True, False)].n_expansions
    assert runs[(False, True)].n_expansions < runs[(False, False)].n_expansions
    strong = branch_and_bound(pb, 20.0, bound='strong', branching='element')
    assert strong.cost == costs.pop()
    assert strong.n_expansions < runs[(True, True)].n_expansions
    for r in runs.values():
        assert 1 <= r.n_expansions_to_best <= r.n_expansions


def test_time_and_node_limits_return_the_best_so_far_with_a_gap():
    rng = np.random.default_rng(5)
    cover = rng.random((12, 60)) < 0.3
    passes = rng.integers(1, 4, 60)
    passes[~cover.any(axis=0)] = 0
    pb = build_cover_problem(cover, rng.uniform(1e-4, 3e-4, 60), passes, COST)
    opt = branch_and_bound(pb, 30.0)
    r = branch_and_bound(pb, 30.0, pruning=False, bound='paper', branching='all',
                         max_expansions=50)
    assert r.status == 'node_limit' and not r.proved
    assert r.cost >= opt.cost - 1e-9 and 0.0 <= r.gap <= 1.0
    assert r.lower_bound <= opt.cost + 1e-9
    assert r.n_expansions == 51


def test_row_generation_stops_when_the_time_is_spent():
    rng = np.random.default_rng(6)
    cover, areas, passes = random_instance(rng, 6, 20)
    pb = build_cover_problem(cover, areas, passes, COST)

    def never(sub, left):
        # the paper's bound: the strong one's root heuristics could prove the optimum at once
        return branch_and_bound(sub, left, max_expansions=0, bound='paper')
    r = row_generation(pb, never, 5.0, 'test')
    assert not r.proved


def test_empty_problem_and_bad_arguments():
    pb = build_cover_problem(np.zeros((2, 3), bool), [1e-4] * 3, [0, 0, 0], COST)
    r = branch_and_bound(pb, 1.0)
    assert r.proved and r.cost == 0.0 and r.options == []
    with pytest.raises(ValueError, match='bound'):
        branch_and_bound(pb, 1.0, bound='lp')
    with pytest.raises(ValueError, match='branching'):
        branch_and_bound(pb, 1.0, branching='best')
    with pytest.raises(ValueError, match='time_limit'):
        branch_and_bound(pb, 0.0)


def test_floor_stops_the_search_at_an_optimal_plan():
    rng = np.random.default_rng(7)
    fewer = 0
    for _ in range(15):
        cover, areas, passes = random_instance(rng, 7, 30)
        pb = build_cover_problem(cover, areas, passes, COST)
        plain = branch_and_bound(pb, 10.0)
        floor = plain.cost - pb.contact_total              # the optimum's option costs
        r = branch_and_bound(pb, 10.0, floor=floor)
        assert r.proved and r.cost == pytest.approx(plain.cost, rel=1e-12)
        assert r.n_expansions <= plain.n_expansions
        fewer += r.n_expansions < plain.n_expansions
        # a floor below the optimum changes nothing but the work
        low = branch_and_bound(pb, 10.0, floor=floor - 1.0)
        assert low.proved and low.cost == pytest.approx(plain.cost, rel=1e-12)
    assert fewer > 0


def test_incumbents_and_lagrangian_bound_keep_the_search_exact():
    rng = np.random.default_rng(8)
    for _ in range(20):
        cover, areas, passes = random_instance(rng, 6, 16)
        want = brute_force(cover, areas, passes)
        pb = build_cover_problem(cover, areas, passes, COST)
        if pb.n_elements == 0:
            continue
        s = _Search(pb, 10.0, True, True, True, 'strong', 'element', None)
        s.set_multipliers(math.inf)
        assert s.bounds.multipliers is not None and (s.bounds.multipliers >= 0).all()
        assert s.lower_bound() <= want + 1e-9                    # admissible at the root
        # a bad start (every option: poses repeated) is repaired or ignored, never trusted
        r = branch_and_bound(pb, 10.0, incumbent=list(range(pb.n_options)))
        assert r.proved and r.cost == pytest.approx(want, rel=1e-12)
        assert pb.plan_cost(r.options) == pytest.approx(want, rel=1e-12)
        poses = pb.option_pose[r.options]
        assert np.unique(poses).size == poses.size


def test_cost_step():
    assert _cost_step(np.array([40.0, 50.0, 60.0])) == pytest.approx(10.0)
    assert _cost_step(np.array([35.0, 50.0, 65.0])) == pytest.approx(5.0)
    assert _cost_step(np.array([0.25, 0.5])) == pytest.approx(0.25)
    step = _cost_step(np.array([math.pi, 1.0]))          # any step found must be valid
    if step:
        q = np.array([math.pi, 1.0]) / step
        assert np.allclose(q, np.rint(q), rtol=1e-9)
    assert _cost_step(np.array([])) == 0.0
