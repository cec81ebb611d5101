"""Tool paths: arc-length splines, tool frames, contact segments, splitting, repositioning."""
import numpy as np
import pytest
from meshes import flat_grid
from numpy.testing import assert_allclose, assert_array_equal
from processes import process

from cleaning_cell.configured import load_robot, pass_planner
from cleaning_cell.core.geometry.mesh import PartMesh
from cleaning_cell.core.geometry.surfaces import make_surface
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.paths.raster import RasterLine
from cleaning_cell.core.paths.tool_path import (
    SurfaceProjector,
    clamp_to_cone,
    fit_arc_length_spline,
    footprint_normals,
    join_chain,
    lift,
    smooth_normals,
    split_ranges,
    tool_frames,
    transit_poses,
    travel_tangents,
)

grid = flat_grid


def line(y, x0=-0.1, x1=0.1, n=21, plane=0):
    x = np.linspace(x0, x1, n)
    p = np.stack([x, np.full(n, y), np.zeros(n)], axis=1)
    return RasterLine(p, np.tile([0.0, 0.0, 1.0], (n, 1)), np.zeros(n, np.int64), 0, plane,
                      np.array([1.0, 0.0, 0.0]))


def test_arc_length_spline_interpolates_a_circle():
    th = np.linspace(0, np.pi / 2, 40)
    p = np.stack([0.2 * np.cos(th), 0.2 * np.sin(th), np.zeros_like(th)], axis=1)
    s, spl = fit_arc_length_spline(p)
    assert s[0] == 0.0 and np.all(np.diff(s) > 0)
    assert_allclose(spl(s), p, atol=1e-12)
    fine = spl(np.linspace(0, s[-1], 2000))
    assert np.linalg.norm(np.diff(fine, axis=0), axis=1).sum() == pytest.approx(
        0.2 * np.pi / 2, rel=1e-4)
    speed = np.linalg.norm(spl.derivative()(s[1:-1]), axis=1)   # unit speed: arc length
    assert_allclose(speed, 1.0, atol=1e-3)
    with pytest.raises(ValueError, match='two distinct points'):
        fit_arc_length_spline(np.zeros((3, 3)))


def test_smoothing_and_cone_clamp():
    rng = np.random.default_rng(1)
    n = np.tile([0.0, 0.0, 1.0], (30, 1)) + 0.3 * rng.normal(size=(30, 3))
    sm = smooth_normals(n, 5)
    assert_allclose(np.linalg.norm(sm, axis=1), 1.0)
    ref = np.tile([0.0, 0.0, 1.0], (30, 1))
    out = clamp_to_cone(sm, ref, np.radians(5))
    ang = np.degrees(np.arccos(np.clip(out @ [0, 0, 1], -1, 1)))
    assert ang.max() <= 5.0 + 1e-9
    inside = np.degrees(np.arccos(np.clip(sm @ [0, 0, 1], -1, 1))) <= 5.0
    assert_allclose(out[inside], sm[inside])


def test_tool_frames_z_into_surface_x_along_travel_sign_kept():
    ln = line(0.0)
    for pts in (ln.points, ln.points[::-1]):                  # either travel direction
        T = tool_frames(pts, ln.normals, ln.sweep)
        R = T[:, :3, :3]
        assert_allclose(np.einsum('nji,njk->nik', R, R), np.tile(np.eye(3), (len(T), 1, 1)),
                        atol=1e-12)
        assert_allclose(np.linalg.det(R), 1.0)
        assert_allclose(T[:, :3, 2], np.tile([0, 0, -1.0], (len(T), 1)), atol=1e-12)
        assert_allclose(T[:, :3, 0], np.tile([1.0, 0, 0], (len(T), 1)), atol=1e-9)
        assert_allclose(T[:, :3, 3], pts)
    # links hold the direction of the line waypoint before them
    p = np.array([[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [0.02, 0.01, 0], [0.02, 0.02, 0],
                  [0.01, 0.02, 0], [0, 0.02, 0]], float)
    link = np.array([0, 0, 0, 1, 0, 0, 0], bool)
    t = travel_tangents(p, [1.0, 0, 0], link)
    assert_allclose(t, np.tile([1.0, 0, 0], (7, 1)), atol=1e-9)


def test_footprint_normal_is_the_mean_under_the_disc():
    m = grid()
    n = footprint_normals(m, [[0.0, 0.0, 0.0], [0.05, 0.02, 0.0]], 0.02)
    assert_allclose(n, [[0, 0, 1.0], [0, 0, 1.0]], atol=1e-12)
    bowl = make_surface('concave_bowl')
    p = bowl.face_centroids[[100, 5000]]
    fn = footprint_normals(bowl, p, 0.02)
    own = bowl.face_normals[[100, 5000]]
    assert np.degrees(np.arccos(np.einsum('ij,ij->i', fn, own))).max() < 2.0


def test_join_chain_links_near_lines_and_splits_far_or_over_clean_area():
    m = grid(40, 40)
    proj = SurfaceProjector(m)
    c = m.face_centroids
    full = c[(np.abs(c[:, 0]) < 0.12) & (np.abs(c[:, 1]) < 0.12)]
    a, b = line(0.0), line(0.03, plane=1)
    b = b.reversed()
    segs = join_chain([a, b], proj, full, 0.02, 0.01, 0.02, 0.1)
    assert len(segs) == 1
    seg = segs[0]
    assert seg.link.sum() == 2                                 # 0.03 m link at 0.01 m steps
    assert_allclose(seg.points[seg.link][:, 0], 0.1)
    assert len(seg) == len(a.points) + len(b.points) + 2
    # beyond link_max: two segments
    assert len(join_chain([a, b], proj, full, 0.02, 0.01, 0.02, 0.025)) == 2
    # the link runs 0.02 m over area needing no pass (targets only at x < 0): split unless
    # max_clean_gap allows 0.02 m
    left = c[(c[:, 0] < 0.0) & (np.abs(c[:, 1]) < 0.12)]
    assert len(join_chain([a, b], proj, left, 0.02, 0.01, 0.015, 0.1)) == 2
    assert len(join_chain([a, b], proj, left, 0.02, 0.01, 0.02, 0.1)) == 1


def test_split_ranges_at_failures_jumps_and_short_pieces():
    ok = np.array([1, 1, 1, 0, 1, 1, 1, 1, 1, 1], bool)
    brk = np.zeros(10, bool)
    brk[7] = True
    s = np.arange(10) * 0.01
    ranges, dropped = split_ranges(ok, brk, s, 0.015)
    assert ranges == [(0, 3), (4, 7), (7, 10)]
    assert dropped.size == 1 and dropped[0] == 3
    ranges, dropped = split_ranges(ok, brk, s, 0.025)        # all pieces 0.02 m: dropped
    assert ranges == []
    assert_array_equal(dropped, [0, 1, 2, 3, 4, 5, 6, 7, 8, 9])


def test_projector_and_lift():
    m = grid()
    proj = SurfaceProjector(m)
    pts = np.array([[0.013, -0.021, 0.05], [0.1, 0.07, -0.01]])
    q, n, f = proj.project(pts)
    assert_allclose(q, pts * [1, 1, 0], atol=1e-6)
    assert_allclose(n, [[0, 0, 1.0]] * 2, atol=1e-9)
    assert_allclose(proj.height(pts), [0.05, -0.01], atol=1e-6)
    tri = m.vertices[m.faces[f]]
    assert np.all(tri[:, :, 0].min(1) - 1e-9 <= q[:, 0])
    assert np.all(q[:, 0] <= tri[:, :, 0].max(1) + 1e-9)
    T = tool_frames(line(0.0).points, line(0.0).normals, [1.0, 0, 0])[0]
    assert_allclose(lift(T, 0.03)[:3, 3], T[:3, 3] + [0, 0, 0.03])


def test_transit_over_a_convex_bump_keeps_clear_of_the_surface():
    m = make_surface('hyperboloid')
    proj = SurfaceProjector(m)
    c = m.face_centroids
    waist = np.abs(c[:, 2] - 0.206) < 0.01
    az = np.arctan2(c[:, 1], c[:, 0])
    i = np.flatnonzero(waist)[np.argmin(np.abs(az[waist] - 0.6))]
    j = np.flatnonzero(waist)[np.argmin(np.abs(az[waist] + 0.6))]
    frames = [tool_frames(np.stack([c[k], c[k] + [0, 0, 0.01]]),
                          np.tile(m.face_normals[k], (2, 1)), [0, 0, 1.0])[0] for k in (i, j)]
    clearance = 0.03
    P = transit_poses(frames[0], frames[1], clearance, proj, 0.02)
    assert_allclose(P[0], frames[0]) and assert_allclose(P[-1], frames[1])
    h = proj.height(P[:, :3, 3])
    d0 = np.linalg.norm(P[:, :3, 3] - P[0, :3, 3], axis=1)
    d1 = np.linalg.norm(P[:, :3, 3] - P[-1, :3, 3], axis=1)
    free = (d0 > clearance + 1e-9) & (d1 > clearance + 1e-9)
    assert free.any() and h[free].min() >= 0.5 * clearance
    # the straight move between the lifted poses would have cut through the part
    a, b = lift(frames[0], clearance)[:3, 3], lift(frames[1], clearance)[:3, 3]
    chord = a + np.linspace(0, 1, 50)[:, None] * (b - a)
    assert proj.height(chord).min() < 0.0


@pytest.fixture(scope='module')
def bowl_planner():
    mesh = make_surface('demo_bowl')
    return mesh, pass_planner(mesh, load_robot('cleaner'))


def test_two_disjoint_islands_give_two_segments_and_one_reposition(bowl_planner):
    mesh, planner = bowl_planner
    c = mesh.face_centroids
    a = np.linalg.norm(c[:, :2] - [0.05, -0.06], axis=1) < 0.03
    b = np.linalg.norm(c[:, :2] - [-0.06, -0.05], axis=1) < 0.03
    assert not np.any(a & b)
    plan = planner.plan_pass(make_transform((0.0, -0.05, 0.25)), np.flatnonzero(a | b), 1,
                             holder=None)
    kinds = [m.kind for m in plan.motions]
    assert kinds == ['approach', 'contact', 'transit', 'contact', 'retreat']
    assert plan.n_segments == 2 and plan.n_repositions == 1
    assert plan.coverage.coverage >= 0.99
    islands = [set(np.sign(m.segment.points[:, 0]).astype(int)) for m in plan.contacts]
    assert sorted(islands, key=sorted) == [{-1}, {1}]
    # the transit runs from the clearance above the first contact's end to the clearance
    # above the second's start (the driver's contact commands retract and approach)
    transit = plan.motions[2]
    c = planner.settings.clearance
    for q, T in ((transit.q[0], plan.contacts[0].T_world_tool[-1]),
                 (transit.q[-1], plan.contacts[1].T_world_tool[0])):
        assert_allclose(planner.cleaner.fk_world(q)[:3, 3], lift(T, c)[:3, 3], atol=3e-4)
    assert plan.lead_time == pytest.approx(2 * c / planner.settings.approach_speed)
    assert plan.reposition_time == pytest.approx(
        sum(m.duration for m in plan.motions if m.kind != 'contact') + 2 * plan.lead_time)
    assert transit.duration > 0


def test_plan_setup_plans_nested_passes(bowl_planner):
    mesh, planner = bowl_planner
    c = mesh.face_centroids
    ids = np.flatnonzero(np.linalg.norm(c[:, :2] - [0.05, -0.06], axis=1) < 0.03)
    passes = np.where(np.linalg.norm(c[ids, :2] - [0.05, -0.06], axis=1) < 0.015, 2, 1)
    plans = planner.plan_setup(make_transform((0.0, -0.05, 0.25)), ids, passes, setup_index=4)
    assert [p.pass_number for p in plans] == [1, 2]
    assert all(p.setup_index == 4 for p in plans)
    assert_array_equal(plans[0].target_ids, np.sort(ids))
    assert_array_equal(plans[1].target_ids, np.sort(ids[passes >= 2]))
    assert plans[1].coverage.target_area < plans[0].coverage.target_area
    assert all(p.coverage.coverage >= 0.99 for p in plans)


def _floor_and_wall() -> PartMesh:
    """The flat grid (z = 0, 0.3 x 0.2 m) and a wall standing at x = 0.10 (0.005 m grid, up to
    z = 0.05)."""
    floor = flat_grid(30, 20, 0.01)
    ys, zs = np.arange(-0.1, 0.1001, 0.005), np.arange(0.0, 0.0501, 0.005)
    Y, Z = np.meshgrid(ys, zs, indexing='ij')
    wall = np.stack([np.full(Y.size, 0.10), Y.ravel(), Z.ravel()], axis=1)
    idx = np.arange(len(wall)).reshape(len(ys), len(zs)) + len(floor.vertices)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    faces = np.concatenate([floor.faces, np.stack([a, b, c], -1).reshape(-1, 3),
                            np.stack([a, c, d], -1).reshape(-1, 3)])
    return PartMesh(np.concatenate([floor.vertices, wall]), faces, 'floor_and_wall')


def test_tool_side_check_keeps_the_tool_body_off_a_wall_beside_the_footprint():

    mesh = _floor_and_wall()
    xs = np.array([0.0, 0.07, 0.074, 0.077, 0.08, 0.09])
    frames = tool_frames(np.stack([xs, np.zeros(6), np.zeros(6)], 1), np.tile([0, 0, 1.0], (6, 1)),
                         [1.0, 0.0, 0.0])
    assert_allclose(frames[:, :3, 0], np.tile([1.0, 0, 0], (6, 1)))  # x (the overlay) at the wall
    planner = pass_planner(mesh, load_robot('cleaner'))
    s = planner.settings
    assert (s.tool_radius, s.tool_side_margin, s.tool_side_depth) == (0.02, 0.001, 0.005)
    # radius 20 mm + 1 mm margin, the tool also shifted 4 mm (20 N / 5000 N/m) along x both
    # ways: the wall is met from 25 mm off; the floor under the disc (z = 0) never counts
    assert planner.tool_side_clear(frames).tolist() == [True, True, True, False, False, False]
    turned = frames @ make_transform((0, 0, 0), (0, 0, np.pi / 2))   # the overlay along the wall
    assert planner.tool_side_clear(turned).tolist() == [True, True, True, True, False, False]
    calm = pass_planner(mesh, load_robot('cleaner'),
                       process=process(oscillation='none', amplitude_x=0.0,
                                                 amplitude_y=0.0))
    assert calm.tool_side_clear(frames).tolist() == [True, True, True, True, False, False]


def test_tool_side_check_between_waypoints_marks_both_neighbours():
    mesh = _floor_and_wall()
    planner = pass_planner(mesh, load_robot('cleaner'))
    # waypoints 1 cm apart along x towards the wall: 0.064 and 0.074 are clear themselves,
    # the point half-way (0.069 + 4 mm overlay + 21 mm = 0.094) is clear too; 0.074 -> 0.084:
    # 0.079 + 25 mm reaches past the wall at 0.10, so both 0.074 and 0.084 fail
    xs = np.array([0.054, 0.064, 0.074, 0.084])
    frames = tool_frames(np.stack([xs, np.zeros(4), np.zeros(4)], 1), np.tile([0, 0, 1.0], (4, 1)),
                         [1.0, 0.0, 0.0])
    assert planner.tool_side_clear(frames).tolist() == [True, True, True, False]
    assert planner.tool_side_clear_along(frames).tolist() == [True, True, False, False]
