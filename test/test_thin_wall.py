"""Thin walls (issue 11, the rim demo): a 4 mm shell's two sides lie within one tool footprint of
each other and meet the rim band at sharp creases. Each side keeps its own normals (corner
normals), islands and raster lines stay on one side, and the footprint's mean normal is its
own side's, not the average across the wall (which put the tool 67-80 deg off the face)."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

from cleaning_cell.core.geometry.mesh import CREASE_COS
from cleaning_cell.core.geometry.surfaces import demo_bowl, demo_bowl_shell
from cleaning_cell.core.paths.raster import RasterSettings, islands, raster_pass
from cleaning_cell.core.paths.tool_path import footprint_normals

COARSE = dict(mean_face_area=1e-4, max_face_area=1e-4)
RADIUS = 0.02                                   # the tool's footprint radius (40 mm tip)


@pytest.fixture(scope='module')
def shell():
    inside = demo_bowl(**COARSE)
    return demo_bowl_shell(**COARSE), inside.n_faces


def rim_spot(mesh, n_inside: int, radius: float = 0.015) -> np.ndarray:
    """Faces within ``radius`` of the rim point at the largest x: inner wall, band, outer."""
    c = mesh.face_centroids
    top = np.flatnonzero(c[:, 2] > c[:, 2].max() - 0.01)
    p = c[top[np.argmax(c[top, 0])]]
    return np.asarray(cKDTree(c).query_ball_point(p, radius), np.int64)


def test_corner_normals_keep_each_side_and_equal_vertex_normals_where_smooth(shell):
    mesh, _ = shell
    cn = mesh.corner_normals
    nf = mesh.face_normals
    assert cn.shape == (mesh.n_faces, 3, 3)
    assert np.allclose(np.linalg.norm(cn, axis=2), 1.0)
    # every corner normal is within 60 deg of its own face (the cone of the faces it averages)
    assert np.einsum('fkd,fd->fk', cn, nf).min() >= CREASE_COS - 1e-9
    # the plain vertex normals are not at the rim: averaged across the crease
    vn = mesh.vertex_normals[mesh.faces]
    assert np.einsum('fkd,fd->fk', vn, nf).min() < CREASE_COS
    # a smooth sheet (the inside alone): identical to the vertex normals
    inside = demo_bowl(**COARSE)
    np.testing.assert_allclose(inside.corner_normals, inside.vertex_normals[inside.faces],
                               atol=1e-12)


def test_islands_split_where_the_wall_turns_round_the_rim(shell):
    mesh, n_inside = shell
    spot = rim_spot(mesh, n_inside)
    assert (spot < n_inside).any() and (spot >= n_inside).any()      # both sides in the spot
    comps = islands(mesh, spot, gap=0.012)
    assert len(comps) >= 2
    nf = mesh.face_normals
    for ids in comps:
        mean = nf[ids].sum(0) / np.linalg.norm(nf[ids].sum(0))
        assert (nf[ids] @ mean).min() > 0.0, 'an island spans both sides of the wall'


def test_raster_lines_stay_on_their_side(shell):
    mesh, n_inside = shell
    spot = rim_spot(mesh, n_inside)
    s = RasterSettings(line_spacing=0.032, footprint_radius=RADIUS, waypoint_spacing=0.01,
                       link_max=0.096)
    lines = [ln for r in raster_pass(mesh, spot, s) for ln in r.lines]
    assert lines
    nf = mesh.face_normals
    for ln in lines:
        faces = nf[ln.face_ids]
        # the waypoint normals are their faces' side, and a line never crosses the rim
        assert np.einsum('ij,ij->i', ln.normals, faces).min() >= CREASE_COS - 1e-6
        assert (faces @ faces[0]).min() > 0.0, ln.face_ids


def test_footprint_normal_on_a_thin_wall_is_its_own_sides(shell):
    mesh, n_inside = shell
    c, nf = mesh.face_centroids, mesh.face_normals
    # outer-wall faces 3..8 mm under the rim: the inner wall is 4 mm away, inside the footprint
    outer = np.arange(n_inside, mesh.n_faces)
    z = c[outer, 2]
    band = outer[(z < z.max() - 0.003) & (z > z.max() - 0.008) & (nf[outer, 2] < -0.2)]
    assert band.size > 5
    mean_all = footprint_normals(mesh, c[band], RADIUS)
    own = footprint_normals(mesh, c[band], RADIUS, fallback=nf[band])
    tilt = np.degrees(np.arccos(np.clip(np.einsum('ij,ij->i', own, nf[band]), -1, 1)))
    tilt_all = np.degrees(np.arccos(np.clip(np.einsum('ij,ij->i', mean_all, nf[band]), -1, 1)))
    assert tilt.max() < 20.0, tilt.max()
    assert tilt_all.max() > 45.0, tilt_all.max()         # what the mean across the wall gives
