"""Candidate evaluation on an executor: serial, local processes and a dask LocalCluster give
bit-identical candidates, n_rfc and plans for the same seed (fine uniform, hierarchical with
descents and a call budget, the whole planner); the settings and their config errors."""
import math

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from cleaning_cell.config import Config, ConfigError
from cleaning_cell.configured import load_robot, stain_for
from cleaning_cell.core.geometry.surfaces import make_surface
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.kinematics.registry import make_reachability
from cleaning_cell.core.setups.candidate_executor import (
    ExecutorSettings,
    make_executor,
    measure_overhead,
    unit_bounds,
)
from cleaning_cell.core.setups.cost_model import CostModel
from cleaning_cell.core.setups.parallel_sampling import ParallelReach
from cleaning_cell.core.setups.setup_planning import (
    Part,
    PlannerSettings,
    SetupPlanner,
    make_patch_reach,
    make_reach_fn,
)
from cleaning_cell.core.setups.setup_sampling import CountingReach, fine_uniform, hierarchical
from cleaning_cell.core.setups.setup_space import default_space
from cleaning_cell.settings.setups import executor_settings_from_config

COST = CostModel(setup_time=30.0, tool_width=0.032, tool_speed=0.02, reposition_time=10.0)
STEPS = (0.1, 0.1, math.radians(30.0))      # descent steps: short descents, a quick test


class Case:
    """The iiwa on the Schwefel surface of bench/setup_planning.py (its placement): a real,
    picklable reachability function over every 8th of its 4200 stained patches (525: a
    setup costs about 1 ms, so the file runs in seconds)."""

    def __init__(self):
        robot = load_robot('iiwa')
        self.reach = make_reachability(robot, 'fast', 10.0)
        self.mesh = make_surface('schwefel')
        self.stain = stain_for('schwefel', self.mesh)
        self.ids = np.flatnonzero(self.stain > 0)[::8]
        self.space = default_space(make_transform((0.0, -0.5, 0.0)),
                                   make_transform((0.0, 0.0, -0.2)))
        pr = make_patch_reach(self.reach, self.mesh, self.ids, np.eye(4))
        self.fn = make_reach_fn(self.space, pr, self.ids.size)

    def counting(self, executor=None) -> CountingReach:
        c = CountingReach(self.space, self.fn)
        if executor is not None:
            c.parallel = ParallelReach(executor, self.fn)
        return c


@pytest.fixture(scope='module')
def case():
    return Case()


@pytest.fixture(scope='module')
def executors():
    """The two pools of CI: 2 local processes and a dask LocalCluster of 2 workers; small
    units so that every job is cut into several."""
    made = {'processes': make_executor(ExecutorSettings('processes', 2, min_unit=4)),
            'dask': make_executor(ExecutorSettings('dask', 2, min_unit=4))}
    yield made
    for ex in made.values():
        ex.close()


def same(a, b):
    assert_array_equal(a.samples, b.samples)
    assert_array_equal(a.cover, b.cover)
    assert a.n_rfc == b.n_rfc


@pytest.mark.parametrize('kind', ['processes', 'dask'])
def test_fine_uniform_is_identical_to_serial(case, executors, kind):
    counts = [5, 5, 6]
    serial = fine_uniform(case.space, case.counting(), counts)
    ex = executors[kind]
    par = fine_uniform(case.space, case.counting(ex), counts)
    same(serial, par)
    assert serial.n_rfc == 150 and len(serial) >= 2
    assert len(ex.unit_times) >= 4                   # really cut into units, on the pool


@pytest.mark.parametrize('kind', ['processes', 'dask'])
@pytest.mark.parametrize('max_rfc', [None, 80])
def test_hierarchical_descents_are_identical_to_serial(case, executors, kind, max_rfc):
    """Descents run on the workers and are replayed in the serial order: the same candidates,
    the same calls counted in the same order, the same stop at the call budget."""
    args = (case.space, [3, 3, 4], [5, 3, 4], 'CA_XY', STEPS)
    kw = {'max_rfc': max_rfc, 'keep': 'visited'}
    rs, rp = case.counting(), case.counting(executors[kind])
    serial = hierarchical(args[0], rs, *args[1:], **kw)
    par = hierarchical(args[0], rp, *args[1:], **kw)
    same(serial, par)
    s_samples, s_covers = rs.evaluated()
    p_samples, p_covers = rp.evaluated()
    assert_array_equal(np.array(s_samples), np.array(p_samples))
    assert_array_equal(np.array(s_covers), np.array(p_covers))
    if max_rfc is not None:
        assert max_rfc <= serial.n_rfc < max_rfc + 40        # stopped after one descent
    else:
        assert serial.n_rfc > 36                              # the descents made calls


def test_the_planner_on_a_local_cluster_plans_what_serial_plans(case, executors):
    settings = PlannerSettings(sampler='fine_uniform', fine_step=0.25,
                               fine_step_angle=math.pi / 2, time_limit=600.0, confirm='none')
    part = Part(case.mesh, case.ids, case.stain[case.ids], case.mesh.face_areas[case.ids])
    plans = []
    for ex in (None, executors['dask']):
        planner = SetupPlanner(case.space, COST, settings, case.reach, np.eye(4))
        planner.executor = ex
        plans.append((planner.plan(part), planner.candidates))
    (p0, c0), (p1, c1) = plans
    same(c0, c1)
    assert_array_equal(p0.rows, p1.rows)
    assert_array_equal(p0.assignment, p1.assignment)
    assert p0.cost == p1.cost and p0.proved == p1.proved and p0.n_rfc == p1.n_rfc
    assert not p1.notes


def test_a_poll_that_raises_stops_the_pool_evaluation(case, executors):
    reach = case.counting()

    def poll():                       # the deadline passes once a unit came back
        if reach.store:
            raise TimeoutError('deadline')
    reach.parallel = ParallelReach(executors['processes'], case.fn, poll)
    with pytest.raises(TimeoutError, match='deadline'):
        fine_uniform(case.space, reach, [7, 7, 12])
    assert reach.n_rfc == 0 and 0 < len(reach.store) < 7 * 7 * 12


def test_per_task_overhead_is_small_against_a_unit(executors):
    # a unit of min_unit (16) setups at the 4-15 ms of one call is 64-240 ms of work
    assert measure_overhead(executors['processes'], 50) < 0.05


def test_unit_bounds_cover_the_items_in_order():
    s = ExecutorSettings('processes', 2, min_unit=16)
    units = unit_bounds(1000, 2, s)
    assert [u.start for u in units] == list(range(0, 1000, 125))     # 4 units per worker
    assert units[-1].stop == 1000
    assert [(u.start, u.stop) for u in unit_bounds(20, 2, s)] == [(0, 16), (16, 20)]
    assert len(unit_bounds(10, 2, ExecutorSettings('dask', unit_size=3))) == 4
    assert unit_bounds(0, 2, s) == []


def test_executor_config_errors_name_the_field():
    def cfg(**ex):
        return Config({'executor': ex}, 'planner.yaml')
    assert executor_settings_from_config(Config({}, 'p')) == ExecutorSettings()
    got = executor_settings_from_config(cfg(kind='dask', scheduler='tcp://h:8786', workers=3))
    assert (got.kind, got.scheduler, got.workers) == ('dask', 'tcp://h:8786', 3)
    with pytest.raises(ConfigError, match=r"planner.yaml: field 'executor.kind': value 'spark' "
                                          r"not one of \['serial', 'processes', 'dask'\]"):
        executor_settings_from_config(cfg(kind='spark'))
    with pytest.raises(ConfigError, match=r"field 'executor.scheduler': 'tcp://h:1' is only "
                                          r"used with executor.kind dask, not 'processes'"):
        executor_settings_from_config(cfg(kind='processes', scheduler='tcp://h:1'))
    with pytest.raises(ConfigError, match=r"field 'executor.scheduler': 'h:8786' is not an "
                                          r"address like tcp://host:8786"):
        executor_settings_from_config(cfg(kind='dask', scheduler='h:8786'))
    with pytest.raises(ConfigError, match=r"field 'executor.workers': value -1 outside"):
        executor_settings_from_config(cfg(kind='processes', workers=-1))
    with pytest.raises(ConfigError, match=r"field 'executor.min_unit': value 0 outside"):
        executor_settings_from_config(cfg(min_unit=0))
