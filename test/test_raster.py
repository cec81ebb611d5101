"""Raster paths (§VI): plane slicing, waypoints, raster direction, boustrophedon order."""
import numpy as np
import pytest
from meshes import flat_grid
from numpy.testing import assert_allclose

from cleaning_cell.core.geometry.surfaces import make_surface
from cleaning_cell.core.paths.coverage import coverage_report
from cleaning_cell.core.paths.raster import (
    RasterSettings,
    boustrophedon,
    islands,
    raster_direction,
    raster_island,
    raster_pass,
    slice_faces,
)

SPACING, RADIUS, STEP = 0.032, 0.02, 0.01


grid = flat_grid


def settings(**kw):
    base = dict(line_spacing=SPACING, footprint_radius=RADIUS, waypoint_spacing=STEP,
                link_max=3 * SPACING)
    base.update(kw)
    return RasterSettings(**base)


@pytest.fixture(scope='module')
def flat():
    m = grid()
    c = m.face_centroids
    target = np.flatnonzero((np.abs(c[:, 0]) < 0.1) & (np.abs(c[:, 1]) < 0.06))
    return m, target


def test_fixed_direction_gives_equally_spaced_planes_and_waypoints(flat):
    m, target = flat
    s = settings(direction='fixed', fixed_direction=(1.0, 0.0, 0.0))
    r = raster_island(m, target, s, refine_levels=0)
    assert_allclose(r.sweep, [1, 0, 0], atol=1e-12)
    assert_allclose(np.abs(r.plane_normal), [0, 1, 0], atol=1e-12)
    assert r.plane_spacing == pytest.approx(SPACING)          # flat: no slope correction
    ys = sorted({round(float(ln.points[0, 1]), 9) for ln in r.lines})
    # target vertices span y in [-0.06, 0.06]: ceil(0.12 / 0.032) = 4 planes, centred
    assert_allclose(ys, [-0.048, -0.016, 0.016, 0.048], atol=1e-9)
    for ln in r.lines:
        assert_allclose(ln.points[:, 1], ln.points[0, 1], atol=1e-12)   # in its plane
        assert_allclose(ln.points[:, 2], 0.0, atol=1e-12)               # on the mesh
        steps = np.linalg.norm(np.diff(ln.points, axis=0), axis=1)
        assert steps.max() <= STEP + 1e-12
        assert np.all(np.diff(ln.points[:, 0]) > 0)                     # along +sweep
        # kept exactly while a target centroid (x in +-0.095) is within the footprint
        assert 0.115 - STEP - 1e-9 <= ln.points[-1, 0] <= 0.115 + 1e-9
        assert -0.115 - 1e-9 <= ln.points[0, 0] <= -0.115 + STEP + 1e-9
        assert np.all(np.isin(ln.face_ids, np.arange(m.n_faces)))


def test_boustrophedon_alternates_and_steps_plane_by_plane(flat):
    m, target = flat
    s = settings(direction='fixed', fixed_direction=(1.0, 0.0, 0.0))
    chains = boustrophedon(raster_pass(m, target, s, refine_levels=2), s.link_max)
    assert len(chains) == 1
    chain = chains[0]
    assert len(chain) == 4                                    # full coverage: no filler line
    planes = [ln.plane for ln in chain]
    assert np.all(np.abs(np.diff(planes)) == 4)               # one base plane (2^2 keys) a step
    dirs = [np.sign(ln.points[-1, 0] - ln.points[0, 0]) for ln in chain]
    assert all(dirs[k] == -dirs[k + 1] for k in range(3))     # snake
    for a, b in zip(chain[:-1], chain[1:], strict=True):
        assert np.linalg.norm(b.points[0] - a.points[-1]) == pytest.approx(SPACING, abs=1e-9)


def test_principal_direction_follows_a_diagonal_strip():
    m = grid(40, 40)
    c = m.face_centroids
    strip = np.flatnonzero((np.abs(c[:, 0] - c[:, 1]) < 0.03) & (np.abs(c[:, 0]) < 0.15))
    sweep, normal = raster_direction(m, strip, 'principal')
    assert abs(sweep @ np.array([1, 1, 0]) / np.sqrt(2)) == pytest.approx(1.0, abs=0.02)
    assert abs(normal[2]) < 1e-9 and abs(sweep @ normal) < 1e-12
    cross, _ = raster_direction(m, strip, 'cross')
    assert abs(cross @ sweep) < 0.05


def test_slice_points_lie_on_their_plane_and_faces():
    m = make_surface('concave_bowl')
    ids = np.flatnonzero(np.linalg.norm(m.face_centroids[:, :2] - [0.2, 0.1], axis=1) < 0.15)
    n = np.array([0.3, -0.8, 0.2])
    n /= np.linalg.norm(n)
    d = m.face_centroids[ids] @ n
    offsets = np.linspace(d.min(), d.max(), 7)
    cuts = slice_faces(m, ids, n, offsets)
    assert cuts
    for cut in cuts:
        assert_allclose(cut.points @ n, offsets[cut.plane], atol=1e-12)
        assert len(cut.faces) == len(cut.points) - 1
        assert np.all(np.isin(cut.faces, ids))
        tri = m.vertices[m.faces[cut.faces]]
        nf = m.face_normals[cut.faces]
        for end in (cut.points[:-1], cut.points[1:]):         # both ends on the segment's face
            assert_allclose(np.einsum('ij,ij->i', end - tri[:, 0], nf), 0.0, atol=1e-12)


def test_two_disjoint_islands_are_rastered_separately():
    m = make_surface('concave_bowl')
    c = m.face_centroids
    a = np.linalg.norm(c[:, :2] - [0.25, 0.0], axis=1) < 0.06
    b = np.linalg.norm(c[:, :2] - [-0.25, 0.0], axis=1) < 0.06
    comps = islands(m, np.flatnonzero(a | b))
    assert len(comps) == 2
    assert {len(x) for x in comps} == {int(a.sum()), int(b.sum())}
    s = settings()
    rasters = raster_pass(m, np.flatnonzero(a | b), s)
    assert [r.island for r in rasters] == [0, 1]
    for r in rasters:
        assert {ln.island for ln in r.lines} == {r.island}
        on = np.concatenate([ln.points for ln in r.lines])
        side = np.sign(on[:, 0])
        assert np.all(side == side[0])                        # no line jumps the gap


def test_curved_steep_patch_needs_filler_planes_for_coverage():
    m = make_surface('hyperboloid')
    c = m.face_centroids
    ids = np.flatnonzero(np.linalg.norm(c - c[int(np.argmax(c[:, 0]))], axis=1) < 0.3)
    s = settings(slope_percentile=100.0, min_spacing_factor=1.0)  # no slope correction
    cov = []
    for levels in (0, 2):
        lines = [ln for r in raster_pass(m, ids, s, refine_levels=levels) for ln in r.lines]
        cov.append(coverage_report(m, ids, [ln.points for ln in lines], RADIUS).coverage)
    assert cov[0] < 0.99 <= cov[1]


@pytest.mark.parametrize('name', ['concave_bowl', 'demo_bowl'])
def test_concave_parts_are_fully_covered_by_the_lines(name):
    m = make_surface(name)
    c = m.face_centroids
    centre = c[int(np.argmin(np.abs(c[:, 2] - 0.5 * c[:, 2].max())))]
    ids = np.flatnonzero(np.linalg.norm(c - centre, axis=1) < 0.08)
    lines = [ln for r in raster_pass(m, ids, settings()) for ln in r.lines]
    rep = coverage_report(m, ids, [ln.points for ln in lines], RADIUS)
    assert rep.coverage >= 0.99


def test_settings_validation_names_the_field():
    with pytest.raises(ValueError, match='line_spacing must be finite and > 0'):
        settings(line_spacing=0.0)
    with pytest.raises(ValueError, match="direction 'zigzag' not one of"):
        settings(direction='zigzag')
    with pytest.raises(ValueError, match='fixed_direction must be a non-zero 3-vector'):
        settings(fixed_direction=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r'face ids must be in \[0, '):
        islands(grid(), [10 ** 6])
