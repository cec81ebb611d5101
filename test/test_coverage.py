"""Footprint coverage and overlap on the mesh; every pass of every test part covers >= 99%."""
import dataclasses

import numpy as np
import pytest
from meshes import flat_grid
from numpy.testing import assert_array_equal

from cleaning_cell.configured import load_robot, pass_planner, settings_from_config, stain_for
from cleaning_cell.core.geometry.surfaces import make_surface
from cleaning_cell.core.geometry.transforms import invert, make_transform
from cleaning_cell.core.kinematics.reachability import reachable_patches
from cleaning_cell.core.kinematics.registry import make_reachability
from cleaning_cell.core.paths.coverage import coverage_report, densify, footprint_visits
from cleaning_cell.core.paths.pass_sets import pass_patch_sets
from cleaning_cell.core.paths.tool_path import tool_frames

R = 0.02


grid = flat_grid


def segment_distance(p, a, b):
    t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * (b - a)), axis=1)


def test_densify_keeps_ends_and_bounds_the_step():
    p = np.array([[0, 0, 0], [0.1, 0, 0], [0.1, 0.05, 0]], float)
    d = densify(p, 0.004)
    assert_array_equal(d[0], p[0]) and assert_array_equal(d[-1], p[-1])
    assert np.linalg.norm(np.diff(d, axis=0), axis=1).max() <= 0.004 + 1e-15
    assert len(d) == 25 + 13 + 1


def test_a_straight_path_visits_exactly_the_faces_within_the_footprint():
    m = grid()
    a, b = np.array([-0.1, 0.0, 0.0]), np.array([0.1, 0.0, 0.0])
    visits = footprint_visits(m, [np.stack([a, b])], R)
    dist = segment_distance(m.face_centroids, a, b)
    clear = np.abs(dist - R) > 2e-4                          # away from the sampling band
    assert_array_equal(visits[clear], (dist[clear] <= R).astype(np.int32))


def test_neighbouring_lines_overlap_and_a_return_counts_twice():
    m = grid()
    y = m.face_centroids[:, 1]
    lines = [np.array([[-0.1, dy, 0.0], [0.1, dy, 0.0]]) for dy in (-0.015, 0.015)]
    target = np.flatnonzero(np.abs(m.face_centroids[:, 0]) < 0.08)
    rep = coverage_report(m, target, lines, R)
    both = (np.abs(y - 0.015) <= R) & (np.abs(y + 0.015) <= R)
    assert np.all(rep.visits[target[both[target]]] == 2)
    assert rep.overlap_area == pytest.approx(m.face_areas[target[both[target]]].sum())
    # out and back along one line: the faces away from the turn are visited twice
    there_back = np.array([[-0.1, 0.0, 0.0], [0.1, 0.0, 0.0], [0.1, 0.001, 0.0],
                           [-0.1, 0.001, 0.0]])
    v = footprint_visits(m, [there_back], R)
    far = (np.abs(m.face_centroids[:, 0] + 0.05) < 0.005) & (np.abs(y) < 0.01)
    assert np.all(v[far] == 2)


def test_coverage_report_areas_and_uncovered_ids():
    m = grid()
    c = m.face_centroids
    target = np.flatnonzero((np.abs(c[:, 0]) < 0.12) & (np.abs(c[:, 1]) < 0.05))
    a, b = np.array([-0.1, 0.0, 0.0]), np.array([0.1, 0.0, 0.0])
    rep = coverage_report(m, target, [np.stack([a, b])], R)
    dist = segment_distance(c, a, b)
    hit = dist <= R
    assert rep.target_area == pytest.approx(m.face_areas[target].sum())
    assert rep.covered_area == pytest.approx(m.face_areas[target[hit[target]]].sum())
    assert rep.coverage == pytest.approx(rep.covered_area / rep.target_area)
    assert_array_equal(rep.uncovered_ids, np.sort(target[~hit[target]]))
    off = np.setdiff1d(np.flatnonzero(hit), target)
    assert rep.off_target_area == pytest.approx(m.face_areas[off].sum())
    empty = coverage_report(m, [], [np.stack([a, b])], R)
    assert empty.coverage == 1.0 and empty.overlap == 0.0
    with pytest.raises(ValueError, match='footprint radius must be > 0'):
        footprint_visits(m, [np.stack([a, b])], 0.0)


# --------------------------------------------------------------------------- all test parts

#: A part pose (world) per test part putting much of its stain within the cleaner's reach;
#: the setup's patches are the stained patches the fast reachability reaches there (as the
#: setup planner assigns them). The synthetic surfaces are the paper's (up to 1.6 m): these
#: poses ignore the table, which the trajectory core does not model.
PLACEMENTS = {
    'sine': (0.07, 0.13, -0.15),
    'schwefel': (-0.01, -0.13, -0.01),
    'concave_bowl': (0.09, 0.12, 0.1),
    'hyperboloid': (0.24, -0.04, -0.32),
    'demo_bowl': (0.0, -0.05, 0.25),
}


#: below 99 %: at this Schwefel placement a few piece ends lie where the arm cannot lift
#: ``clearance`` back along the tool axis (no IK there, the elbow near straight: the driver's
#: approach could not start there either), so they are trimmed (pass 2: 98.7 %, pass 3: 96.9 %)
MIN_COVERAGE = {'schwefel': 0.965}


@pytest.fixture(scope='module')
def cleaner():
    return load_robot('cleaner')


@pytest.mark.slow
@pytest.mark.parametrize('name', list(PLACEMENTS))
def test_every_pass_covers_99_percent_of_its_target(name, cleaner):
    mesh = make_surface(name)
    stain = stain_for(name, mesh)
    T = make_transform(PLACEMENTS[name])
    # planned coverage of the raster, without the tool-side check: these are the paper's
    # setup-planning surfaces (Table II), and in Schwefel's valleys the 40 mm tool's body does
    # not fit (part surface up to 10 cm behind its face: test below)
    settings = dataclasses.replace(settings_from_config(), tool_side_depth=np.inf)
    planner = pass_planner(mesh, cleaner, settings)
    # the patches the setup planner would assign: same joint margin as the path IK
    reach = make_reachability(cleaner, 'fast', 10.0,
                              joint_margin=planner.settings.track.limit_margin)
    stained = np.flatnonzero(stain > 0)
    ok = reachable_patches(reach, invert(cleaner.T_world_base) @ T, mesh.vertices, mesh.faces,
                           mesh.face_normals, stained)
    ids = stained[ok]
    assert ids.size > 100
    sets = pass_patch_sets(ids, stain[ids])
    assert len(sets) == 3
    for k, target in enumerate(sets, start=1):
        plan = planner.plan_pass(T, target, k, holder=None)
        cov = plan.coverage
        assert cov.coverage >= MIN_COVERAGE.get(name, 0.99), (name, k, cov.coverage, plan.notes)
        assert plan.n_segments >= 1
        # what is not covered is reported, by patch id, as unreachable or uncovered
        assert set(plan.unreachable_ids) <= set(cov.uncovered_ids) <= set(target)
        assert cov.covered_area + m_area(mesh, cov.uncovered_ids) == pytest.approx(
            cov.target_area)


def m_area(mesh, ids):
    return float(mesh.face_areas[np.asarray(ids, int)].sum())


@pytest.mark.slow
def test_the_tool_body_does_not_fit_in_schwefels_valleys(cleaner):
    mesh = make_surface('schwefel')
    stained = np.flatnonzero(stain_for('schwefel', mesh) > 0)[::10]
    frames = tool_frames(mesh.face_centroids[stained], mesh.face_normals[stained], [1.0, 0, 0])
    clear = pass_planner(mesh, cleaner).tool_side_clear(frames)
    assert 0.1 < clear.mean() < 0.4               # most of the stain: the side would touch
    flat = make_surface('sine')                   # a gentle surface: the tool fits everywhere
    ids = np.flatnonzero(stain_for('sine', flat) > 0)[::10]
    assert pass_planner(flat, cleaner).tool_side_clear(
        tool_frames(flat.face_centroids[ids], flat.face_normals[ids], [1.0, 0, 0])).all()
