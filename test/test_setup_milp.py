"""The exact MILP planner (HiGHS) against brute force; gap and status at the time bound."""
import numpy as np
import pytest
from test_setup_search import COST, brute_force, random_instance

from cleaning_cell.core.setups.cost_model import build_cover_problem, sequence_time
from cleaning_cell.core.setups.setup_milp import pass_level_bound, solve_milp


@pytest.mark.parametrize('lazy', [False, True])
def test_milp_equals_brute_force_on_random_instances(lazy):
    rng = np.random.default_rng(10)
    for trial in range(40):
        cover, areas, passes = random_instance(rng)
        want = brute_force(cover, areas, passes)
        pb = build_cover_problem(cover, areas, passes, COST)
        r = solve_milp(pb, 10.0, lazy_rows=lazy)
        assert r.proved and r.gap == 0.0 and r.status == 'optimal', trial
        assert r.cost == pytest.approx(want, rel=1e-12), trial
        order = [int(pb.option_pose[v]) for v in r.options]
        assert sequence_time(order, cover, areas, passes, COST) == pytest.approx(r.cost)


def test_each_pose_is_used_once():
    # pose 0 at 1 pass and pose 0 at 3 passes would cover everything; one pose, one level
    cover = np.array([[1, 1, 0], [0, 0, 1]], dtype=bool)
    pb = build_cover_problem(cover, [1e-4] * 3, [1, 3, 1], COST, drop_dominated=False)
    r = solve_milp(pb, 10.0, lazy_rows=False)
    poses = [int(pb.option_pose[v]) for v in r.options]
    assert sorted(poses) == [0, 1] and len(set(poses)) == len(poses)
    assert r.cost == pytest.approx(brute_force(cover, np.full(3, 1e-4), np.array([1, 3, 1])))


def test_a_time_bound_reports_the_gap():
    rng = np.random.default_rng(11)
    cover = rng.random((30, 90)) < 0.2
    passes = rng.integers(1, 4, 90)
    passes[~cover.any(axis=0)] = 0
    pb = build_cover_problem(cover, rng.uniform(1e-4, 3e-4, 90), passes, COST)
    exact = solve_milp(pb, 30.0)
    quick = solve_milp(pb, 0.005, lazy_rows=False)
    assert exact.proved and exact.gap == 0.0
    assert quick.cost >= exact.cost - 1e-9
    if not quick.proved:
        assert quick.status == 'time_limit' and 0.0 <= quick.gap <= 1.0
        assert quick.lower_bound <= exact.cost + 1e-9
    none = solve_milp(pb, 1e-4, lazy_rows=False)         # no time to find any plan
    assert (none.status, none.proved, none.gap, none.cost) == ('time_limit', False, 1.0, np.inf)


def test_nothing_to_clean_and_bad_arguments():
    pb = build_cover_problem(np.ones((2, 3), bool), [1e-4] * 3, [0, 0, 0], COST)
    r = solve_milp(pb)
    assert r.proved and r.options == [] and r.cost == 0.0
    with pytest.raises(ValueError, match='time_limit'):
        solve_milp(pb, 0.0, lazy_rows=False)
    with pytest.raises(ValueError, match='mip_rel_gap'):
        solve_milp(pb, 1.0, mip_rel_gap=1.5, lazy_rows=False)


def test_pass_level_bound_is_a_lower_bound_and_tight_when_passes_stack():
    rng = np.random.default_rng(21)
    tight = 0
    for _ in range(25):
        cover, areas, passes = random_instance(rng, 6, 16)
        pb = build_cover_problem(cover, areas, passes, COST)
        if pb.n_elements == 0:
            continue
        want = brute_force(cover, areas, passes) - pb.contact_total   # fixed costs only
        lb = pass_level_bound(pb, 10.0)
        assert 0.0 <= lb <= want + 1e-9
        tight += abs(lb - want) < 1e-9
        # the MILP starting from the bound still finds the optimum, and says it used it
        r = solve_milp(pb, 10.0)
        assert r.proved and r.cost == pytest.approx(want + pb.contact_total, rel=1e-12)
        assert r.extra['pass_level_bound'] == pytest.approx(lb)
    assert tight > 0                      # the bound proves some optima outright
    # one pose reaching everything: tau_L = 1 per level, the bound is t_s + t_r N_max
    cover = np.ones((3, 5), dtype=bool)
    passes = np.array([1, 2, 3, 1, 2])
    pb = build_cover_problem(cover, np.full(5, 1e-4), passes, COST)
    assert pass_level_bound(pb) == pytest.approx(COST.setup_time + 3 * COST.reposition_time)

