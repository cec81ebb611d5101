"""The planning facade: plan, uncoverable patches, replanning, settings, reach functions."""
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from test_setup_search import brute_force

from cleaning_cell.config import Config, ConfigError, load_config
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.setups.cost_model import CostModel, sequence_time
from cleaning_cell.core.setups.setup_planning import (
    Part,
    PlannerSettings,
    SetupPlanner,
    check_plan,
    make_patch_reach,
    make_reach_fn,
    part_from_stain,
    plan_setups,
    replan,
    solve,
    uncoverable,
)
from cleaning_cell.core.setups.setup_sampling import Candidates
from cleaning_cell.core.setups.setup_space import default_space
from cleaning_cell.settings.setups import settings_from_config

COST = CostModel(setup_time=30.0, tool_width=0.032, tool_speed=0.02, reposition_time=10.0)
QUICK = PlannerSettings(sampler='fine_uniform', fine_step=0.25, fine_step_angle=math.pi / 2,
                        time_limit=10.0)


def candidates(cover):
    cover = np.asarray(cover, dtype=bool)
    samples = np.column_stack([np.arange(len(cover)) * 0.1, np.zeros(len(cover)),
                               np.zeros(len(cover))])
    return Candidates(samples, cover, n_rfc=len(cover))


def test_unreachable_patches_are_reported_and_the_rest_planned():
    cover = [[1, 1, 0, 0, 0],
             [0, 1, 1, 0, 0],
             [0, 0, 0, 1, 0]]
    areas = np.array([1e-4, 2e-4, 3e-4, 4e-4, 5e-4])
    passes = np.array([1, 2, 1, 3, 2])                  # patch 4: no setup reaches it
    c = candidates(cover)
    plan = plan_setups(c, areas, passes, COST, QUICK)
    assert_array_equal(uncoverable(c, passes), [4])
    assert_array_equal(plan.uncoverable, [4])
    assert plan.uncoverable_area == pytest.approx(5e-4)
    assert plan.assignment[4] == -1 and (plan.assignment[:4] >= 0).all()
    assert np.isfinite(plan.cost) and 'unreachable' in plan.summary()
    covered = np.asarray(cover, bool)[:, :4]
    assert plan.cost == pytest.approx(brute_force(covered, areas[:4], passes[:4], COST))
    # each patch is in a setup that reaches it and performs enough passes
    for i, k in enumerate(plan.assignment[:4]):
        assert c.cover[plan.rows[k], i] and plan.passes[k] >= passes[i]


def test_plan_cost_parts_add_up_and_match_the_first_cover_rule():
    rng = np.random.default_rng(0)
    cover = rng.random((6, 30)) < 0.4
    passes = rng.integers(0, 4, 30)
    areas = rng.uniform(1e-4, 3e-4, 30)
    c = candidates(cover)
    plan = plan_setups(c, areas, passes, COST, QUICK)
    reach = (passes > 0) & cover.any(axis=0)
    assert plan.cost == pytest.approx(plan.setup_time + plan.contact_time + plan.reposition_time)
    assert plan.contact_time == pytest.approx(COST.contact_time(areas[reach], passes[reach]))
    n = np.where(reach, passes, 0)
    assert check_plan(plan, c, areas, n, COST) == pytest.approx(plan.cost)
    assert plan.proved and plan.gap == 0.0


@pytest.mark.parametrize('solver', ['auto', 'milp', 'branch_and_bound'])
def test_every_solver_finds_the_optimum(solver):
    rng = np.random.default_rng(1)
    cover = rng.random((5, 14)) < 0.45
    passes = rng.integers(0, 4, 14)
    passes[~cover.any(axis=0)] = 0
    areas = rng.uniform(1e-4, 3e-4, 14)
    settings = PlannerSettings(solver=solver)
    plan = plan_setups(candidates(cover), areas, passes, COST, settings)
    assert plan.cost == pytest.approx(brute_force(cover, areas, passes, COST))
    assert plan.solver == ('milp' if solver == 'auto' else solver)
    assert set(plan.runs) == ({'milp'} if solver == 'auto' else {solver})


def test_auto_keeps_the_cheaper_plan_when_nothing_is_proved():
    from cleaning_cell.core.setups.cost_model import build_cover_problem
    rng = np.random.default_rng(2)
    cover = rng.random((40, 120)) < 0.15
    passes = rng.integers(1, 4, 120)
    passes[~cover.any(axis=0)] = 0
    pb = build_cover_problem(cover, rng.uniform(1e-4, 3e-4, 120), passes, COST)
    best, runs = solve(pb, PlannerSettings(solver='auto', time_limit=0.01))
    assert best.cost == min(r.cost for r in runs.values())
    if not runs['milp'].proved:
        assert set(runs) == {'milp', 'branch_and_bound'}


def test_replanning_waives_the_setup_time_of_the_current_setup():
    cover = [[1, 1, 1, 0],
             [1, 1, 1, 1],
             [0, 0, 0, 1]]
    areas = np.full(4, 2e-4)
    c = candidates(cover)
    first = plan_setups(c, areas, [1, 1, 1, 1], COST, QUICK)
    assert first.rows.tolist() == [1]                    # one setup reaches everything
    ts = np.array([0.0, 30.0, 30.0])                     # the part is in setup 0 now
    # only patch 0 is left (2 passes): staying costs 2 t_r, moving to setup 1 t_s + 2 t_r
    stay = replan(c, areas, [2, 0, 0, 0], COST, QUICK, executed=[2, 0])
    assert stay.rows.tolist() == [0] and stay.setup_time == 0.0
    assert stay.cost == pytest.approx(2 * 10.0 + COST.contact_time([2e-4], [2]))
    # patch 3 too: staying + setup 2 (0 + 2 t_r + t_s + t_r) loses to setup 1 (t_s + 2 t_r)
    left = np.array([2, 0, 0, 1])
    move = replan(c, areas, left, COST, QUICK, executed=[0])
    assert move.rows.tolist() == [1]
    want = brute_force(np.asarray(cover, bool), areas, left, COST, ts)
    assert move.cost == pytest.approx(want)
    assert sequence_time(move.rows.tolist(), c.cover, areas, left, COST, ts) == \
        pytest.approx(move.cost)
    with pytest.raises(ValueError, match='candidate row'):
        replan(c, areas, left, COST, QUICK, executed=[5])


def test_settings_from_the_planner_config_and_errors():
    cfg = load_config('planner.yaml').section('setup_planner.ros__parameters')
    s = settings_from_config(cfg)
    assert s.sampler == cfg.get('sampling.method') and s.descent == cfg.get('sampling.descent')
    assert s.fine_step_angle == pytest.approx(math.radians(cfg.get('sampling.fine_step_deg')))
    assert s.time_limit == cfg.get('search.time_limit')
    bad = Config({'sampling': {'method': 'grid'}}, 'p.yaml')
    with pytest.raises(ConfigError, match=r"p.yaml: field 'sampling.method'.*'grid'"):
        settings_from_config(bad)
    bad = Config({'sampling': {'coarse_counts': [3, 0, 4]}}, 'p.yaml')
    with pytest.raises(ConfigError, match='coarse_counts'):
        settings_from_config(bad)
    bad = Config({'search': {'time_limit': -1.0}}, 'p.yaml')
    with pytest.raises(ConfigError, match=r"search.time_limit.*-1.0"):
        settings_from_config(bad)
    with pytest.raises(ValueError, match='solver'):
        PlannerSettings(solver='gurobi')


# --------------------------------------------------------------------------- reach functions

class DownReach:
    """A fake Reachability: points within 0.4 m of (0.5, 0, 0) in the base frame, tool axis
    within 30 deg of straight down."""

    def __init__(self):
        self.n_vertex_checks = 0

    def check(self, points, axes):
        self.n_vertex_checks += len(points)
        p = np.asarray(points)
        a = np.asarray(axes)
        near = np.linalg.norm(p - [0.5, 0.0, 0.0], axis=1) < 0.4
        return near & (a[:, 2] < -math.cos(math.radians(30)))


class Plate:
    """A flat 2 x 1 m plate of 2 x 8 x 4 triangles, normals up."""

    def __init__(self):
        xs, ys = np.linspace(-1, 1, 9), np.linspace(-0.5, 0.5, 5)
        X, Y = np.meshgrid(xs, ys, indexing='ij')
        self.vertices = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
        faces = []
        for i in range(8):
            for j in range(4):
                a, b, c, d = i * 5 + j, (i + 1) * 5 + j, (i + 1) * 5 + j + 1, i * 5 + j + 1
                faces += [[a, b, c], [a, c, d]]
        self.faces = np.array(faces)
        self.face_normals = np.tile([0.0, 0.0, 1.0], (len(faces), 1))
        self.face_areas = np.full(len(faces), 2.0 / 64)
        self.n_faces = len(faces)


def test_patch_reach_checks_all_three_vertices_in_the_base_frame():
    plate = Plate()
    ids = np.arange(plate.n_faces)
    T_world_base = make_transform((0.0, -1.0, 0.0), (0, 0, math.pi / 2))
    pr = make_patch_reach(DownReach(), plate, ids, T_world_base)
    T_world_part = make_transform((0.0, -0.5, 0.0))
    got = pr(T_world_part)
    # brute force: every vertex of the face within 0.4 m of the base point (0.5, 0, 0)
    centre_world = T_world_base @ np.array([0.5, 0.0, 0.0, 1.0])
    want = np.array([
        all(np.linalg.norm((T_world_part @ np.append(plate.vertices[v], 1.0))[:3]
                           - centre_world[:3]) < 0.4 for v in f) for f in plate.faces])
    assert want.any() and not want.all()
    assert_array_equal(got, want)
    # upside down, no face is reachable (the tool would point up)
    assert not pr(make_transform((0.0, -0.5, 0.0), (math.pi, 0, 0))).any()


def test_patch_reach_matches_reachable_patches_for_a_real_arm():
    from cleaning_cell.configured import load_robot
    from cleaning_cell.core.geometry.surfaces import make_surface
    from cleaning_cell.core.kinematics.reachability import reachable_patches
    from cleaning_cell.core.kinematics.registry import make_reachability
    robot = load_robot('iiwa')
    reach = make_reachability(robot, 'fast', 10.0)
    mesh = make_surface('schwefel')
    ids = np.arange(0, mesh.n_faces, 7)
    pr = make_patch_reach(reach, mesh, ids, np.eye(4))
    for T in (make_transform((0.5, 0.0, -0.2)), make_transform((0.3, 0.3, 0.0), (0, 0, 1.0))):
        want = reachable_patches(reach, T, mesh.vertices, mesh.faces, mesh.face_normals, ids)
        assert want.any()
        assert_array_equal(pr(T), want)


def test_reach_fn_reaches_nothing_where_the_holder_cannot_present_the_part():
    plate = Plate()
    space = default_space(make_transform((-0.5, -0.5, 0.0)))
    pr = make_patch_reach(DownReach(), plate, np.arange(plate.n_faces), np.eye(4))
    holder_ok = lambda T: T[0, 3] < 0.0               # noqa: E731  the holder: part x < 0
    fn = make_reach_fn(space, pr, plate.n_faces, holder_ok)
    ok, refused = [0.3, 0.5, 0.0], [0.8, 0.5, 0.0]     # part at world x = -0.2 / 0.3
    assert_array_equal(fn(ok), pr(space.pose(ok)))
    assert fn(ok).any()
    assert pr(space.pose(refused)).any() and not fn(refused).any()


def test_the_pipeline_plans_and_replans_a_part():
    plate = Plate()
    space = default_space(make_transform((-0.5, -0.5, 0.0)))
    settings = PlannerSettings(sampler='hierarchical', coarse_counts=(3, 3, 4),
                               descent='CA_XY', descent_step=0.1, fine_step=0.1,
                               fine_step_angle=math.pi / 4)
    reach = DownReach()
    planner = SetupPlanner(space, COST, settings, reach, np.eye(4))
    passes = np.zeros(plate.n_faces, dtype=np.int64)
    passes[::3] = 2
    passes[1::5] = 1
    part = part_from_stain(plate, passes)
    assert_array_equal(part.patch_ids, np.flatnonzero(passes))
    plan = planner.plan(part)
    assert plan.n_setups >= 2                         # a 2 m plate, 0.8 m reach
    assert np.isfinite(plan.cost) and plan.uncoverable.size == 0
    assert plan.poses.shape == (plan.n_setups, 4, 4)
    assert_allclose(plan.poses[0], space.pose(plan.samples[0]))
    checks = reach.n_vertex_checks
    # after the first setup, its patches are clean: the rest is replanned, no new sampling,
    # also when the caller drops the clean patches (part_from_stain of the new passes)
    done = plan.assignment == 0
    left = Part(plate, part.patch_ids, np.where(done, 0, part.passes), part.areas)
    again = planner.plan(left, executed=[int(plan.rows[0])])
    fewer = planner.plan(part_from_stain(plate, np.where(np.isin(np.arange(plate.n_faces),
                                                                 part.patch_ids[done]), 0,
                                                         passes)),
                         executed=[int(plan.rows[0])])
    assert reach.n_vertex_checks == checks
    assert fewer.cost == pytest.approx(again.cost) and fewer.n_setups == again.n_setups
    assert again.n_setups == plan.n_setups - 1
    assert again.cost == pytest.approx(plan.cost - COST.setup_time
                                       - COST.execution_time(part.areas[done],
                                                             part.passes[done]))


def plate_planner() -> tuple:
    """A plate and a hierarchical-sampling SetupPlanner over it (the refutation tests)."""
    plate = Plate()
    space = default_space(make_transform((-0.5, -0.5, 0.0)))
    settings = PlannerSettings(sampler='hierarchical', coarse_counts=(3, 3, 4),
                               descent='CA_XY', descent_step=0.1, fine_step=0.1,
                               fine_step_angle=math.pi / 4)
    return plate, SetupPlanner(space, COST, settings, DownReach(), np.eye(4))


def test_refuted_patches_leave_their_setup_in_every_later_plan():
    """The pass planner found no contact path over some patches of setup 1: the next plan (a
    replan, and one after a re-sampling) never gives them to that setup again."""
    plate, planner = plate_planner()
    passes = np.zeros(plate.n_faces, dtype=np.int64)
    passes[::3] = 1
    part = part_from_stain(plate, passes)
    with pytest.raises(ValueError, match='setup 0 is not a setup of the last plan'):
        planner.refute(0, part.patch_ids[:2])
    plan = planner.plan(part)
    mine = part.patch_ids[plan.assignment == 0]
    refuted = mine[: max(1, mine.size // 2)]
    sample0 = plan.samples[0].copy()
    assert planner.refute(0, refuted) > 0
    assert planner.refute(0, refuted) == 0           # already out of its cover
    again = planner.plan(part)
    for pos, s in enumerate(again.samples):
        if np.allclose(s, sample0):
            assert not np.isin(part.patch_ids[again.assignment == pos], refuted).any()
    assert 'pairs refuted by pass planning left out' in again.summary()
    # a patch set the candidates were not sampled for: sampled again, still refuted
    more = passes.copy()
    more[1::7] = 1
    bigger = part_from_stain(plate, more)
    third = planner.plan(bigger)
    rows = [k for k, s in enumerate(third.samples) if np.allclose(s, sample0)]
    for pos in rows:
        assert not np.isin(bigger.patch_ids[third.assignment == pos], refuted).any()
    with pytest.raises(ValueError, match='setup 99 is not a setup of the last plan'):
        planner.refute(99, refuted)


def test_a_refuted_pair_survives_a_resampling_to_more_candidates():
    """Refuted on a small patch set (few candidates), then a bigger one is planned (sampled
    again, more candidates): the refuted pair is re-applied to the new samples and their view.
    (The rim demo once crashed here, 'index 10 is out of bounds for axis 0 with size 4': the
    re-application also wrote into the last plan's view, 4 rows, with the new samples' rows;
    the view is now dropped first. This small case does not reach a row past the old view.)"""
    plate, planner = plate_planner()
    small = np.zeros(plate.n_faces, dtype=np.int64)
    small[:2] = 1
    first = planner.plan(part_from_stain(plate, small))
    n_small = len(planner.candidates.samples)
    sample0 = first.samples[0].copy()
    assert planner.refute(0, [0]) == 1
    passes = np.zeros(plate.n_faces, dtype=np.int64)
    passes[::3] = 1
    passes[:2] = 1
    bigger = part_from_stain(plate, passes)
    plan = planner.plan(bigger)
    assert len(planner.candidates.samples) > n_small
    row = [k for k, s in enumerate(planner.candidates.samples) if np.allclose(s, sample0)]
    col = int(np.searchsorted(bigger.patch_ids, 0))
    assert all(not planner.candidates.cover[k, col] for k in row)
    for pos, s in enumerate(plan.samples):
        if np.allclose(s, sample0):
            assert 0 not in bigger.patch_ids[plan.assignment == pos]
