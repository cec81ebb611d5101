"""The §III cost model and the covering problem built from it (elements, options, required)."""
import itertools

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from cleaning_cell.config import Config, ConfigError, load_config
from cleaning_cell.core.setups.cost_model import (
    CostModel,
    build_cover_problem,
    first_cover,
    sequence_time,
)
from cleaning_cell.settings.setups import cost_model_from_config

COST = CostModel(setup_time=30.0, tool_width=0.02, tool_speed=0.05, reposition_time=10.0)
RATE = 0.02 * 0.05                     # m^2/s


def test_pass_areas_contact_and_execution_time():
    areas = [1e-4, 2e-4, 3e-4, 4e-4]
    passes = [1, 3, 0, 2]
    assert_allclose(COST.pass_areas(areas, passes), [7e-4, 6e-4, 2e-4])
    # contact = sum over passes of the area needing at least that pass / (w v)
    assert COST.contact_time(areas, passes) == pytest.approx((7e-4 + 6e-4 + 2e-4) / RATE)
    assert COST.execution_time(areas, passes) == pytest.approx(1.5e-3 / RATE + 3 * 10.0)
    assert COST.execution_time([1e-4], [0]) == 0.0
    rate = COST.cleaning_rate(areas, passes)
    assert rate == pytest.approx(7e-4 / (1.5e-3 / RATE + 30.0 + 30.0))
    assert COST.cleaning_rate(areas, passes, setup_time=0.0) == pytest.approx(
        7e-4 / (1.5e-3 / RATE + 30.0))


def test_cost_model_rejects_bad_values():
    with pytest.raises(ValueError, match='tool_speed'):
        CostModel(30.0, 0.02, 0.0, 10.0)
    with pytest.raises(ValueError, match='setup_time'):
        CostModel(-1.0, 0.02, 0.05, 10.0)
    with pytest.raises(ValueError, match='same shape'):
        COST.contact_time([1e-4, 1e-4], [1])


def test_cost_model_from_the_planner_and_cell_config():
    planner = load_config('planner.yaml').section('setup_planner.ros__parameters')
    cell = load_config('cell.yaml')
    process = load_config('process.yaml')
    cm = cost_model_from_config(planner, cell, process.get('process.speed'))
    assert cm.setup_time == planner.get('cost.setup_time')
    # the contact speed is the process parameters' (one source): the planner file has none
    assert not planner.has('cost.tool_speed')
    assert cm.tool_speed == process.get('process.speed') == 0.02
    assert cm.tool_width == pytest.approx(cell.get('tool.tip_diameter')
                                          * (1 - planner.get('cost.overlap')))


def test_cost_config_errors_name_file_field_and_value():
    cfg = Config({'cost': {'setup_time': 30.0, 'overlap': 1.2, 'reposition_time': 10.0,
                           'tip_diameter': 0.04}}, 'mine.yaml')
    with pytest.raises(ConfigError, match=r"mine.yaml: field 'cost.overlap'.*1.2"):
        cost_model_from_config(cfg, None, 0.02)
    cfg.data['cost']['overlap'] = 0.2
    with pytest.raises(ValueError, match='tool_speed'):
        cost_model_from_config(cfg, None, -2.0)
    del cfg.data['cost']['tip_diameter']
    with pytest.raises(ConfigError, match='tip_diameter'):
        cost_model_from_config(cfg, None, 0.02)


def test_first_cover_and_sequence_time_follow_the_assignment_rule():
    cover = np.array([[1, 1, 0, 0],
                      [0, 1, 1, 0],
                      [0, 0, 1, 1]], dtype=bool)
    areas = np.array([1e-4, 2e-4, 3e-4, 4e-4])
    passes = np.array([1, 3, 2, 1])
    assert_array_equal(first_cover([1, 0, 2], cover), [1, 0, 0, 2])
    # order (1, 0, 2): setup 1 cleans patches 1, 2 (3 passes), 0 cleans 0, 2 cleans 3
    want = (3 * 30.0 + (2e-4 * 3 + 3e-4 * 2) / RATE + 10 * 3
            + 1e-4 / RATE + 10 * 1 + 4e-4 / RATE + 10 * 1)
    assert sequence_time([1, 0, 2], cover, areas, passes, COST) == pytest.approx(want)
    assert sequence_time([0, 1], cover, areas, passes, COST) == np.inf
    # a setup left with nothing to clean still pays its setup time
    t = sequence_time([0, 2, 1], cover, areas, passes, COST)
    assert t == pytest.approx(sequence_time([0, 2], cover, areas, passes, COST) + 30.0)


def test_elements_merge_patches_with_the_same_setups_and_passes():
    cover = np.array([[1, 1, 1, 0, 0],
                      [0, 1, 1, 1, 0]], dtype=bool)
    areas = np.array([1e-4, 2e-4, 3e-4, 4e-4, 5e-4])
    passes = np.array([2, 1, 1, 1, 3])          # patch 4: no setup reaches it
    pb = build_cover_problem(cover, areas, passes, COST)
    assert_array_equal(pb.uncoverable, [4])
    assert_array_equal(pb.patches, [0, 1, 2, 3])
    assert_array_equal(pb.element_of, [0, 1, 1, 2])       # patches 1 and 2 merged
    assert_allclose(pb.element_area, [1e-4, 5e-4, 4e-4])
    assert_allclose(pb.element_contact, [2e-4 / RATE, 5e-4 / RATE, 4e-4 / RATE])
    assert_array_equal(pb.element_passes, [2, 1, 1])
    assert pb.contact_total == pytest.approx(1.1e-3 / RATE)
    # options: pose 0 at 1 pass (elements 1) and 2 passes (0, 1); pose 1 at 1 pass (1, 2)
    got = sorted(zip(pb.option_pose.tolist(), pb.option_level.tolist(),
                     map(tuple, pb.option_cover.astype(int).tolist()), pb.option_cost.tolist(),
                     strict=True))
    assert got == [(0, 2, (1, 1, 0), 50.0), (1, 1, (0, 1, 1), 40.0)]   # (0, 1) dominated
    # every element needing coverage is covered by covering the required ones
    assert pb.required.tolist() == [True, False, True]


def test_setup_times_per_pose_enter_the_option_costs():
    cover = np.array([[1, 1], [1, 1]], dtype=bool)
    pb = build_cover_problem(cover, [1e-4, 1e-4], [1, 1], COST, setup_times=[30.0, 0.0])
    assert pb.option_pose.tolist() == [1] and pb.option_cost.tolist() == [10.0]
    with pytest.raises(ValueError, match='setup_times'):
        build_cover_problem(cover, [1e-4, 1e-4], [1, 1], COST, setup_times=[1.0])


def test_required_elements_imply_the_rest_on_random_instances():
    rng = np.random.default_rng(5)
    for _ in range(60):
        M, P = rng.integers(2, 7), rng.integers(3, 20)
        cover = rng.random((M, P)) < 0.5
        passes = rng.integers(0, 4, P)
        pb = build_cover_problem(cover, rng.uniform(1e-4, 2e-4, P), passes, COST)
        req = pb.option_cover[:, pb.required]
        for k in range(1, pb.n_options + 1):
            for opts in itertools.combinations(range(pb.n_options), k):
                if req[list(opts)].any(axis=0).all():
                    assert pb.option_cover[list(opts)].any(axis=0).all()


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match=r'\(M, P\)'):
        build_cover_problem(np.ones(3, bool), [1e-4] * 3, [1] * 3, COST)
    with pytest.raises(ValueError, match='areas'):
        build_cover_problem(np.ones((2, 3), bool), [1e-4] * 2, [1] * 3, COST)
    with pytest.raises(ValueError, match='non-negative integers'):
        build_cover_problem(np.ones((2, 3), bool), [1e-4] * 3, [1.5] * 3, COST)
