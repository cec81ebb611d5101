"""Synthetic surfaces and the demo bowl: dimensions, formulas, face areas, normals, asymmetry."""
from __future__ import annotations

import math

import numpy as np
import open3d as o3d
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from cleaning_cell.core.geometry.mesh import validate_mesh
from cleaning_cell.core.geometry.surfaces import (
    SCHWEFEL_G_MAX,
    SURFACES,
    concave_bowl,
    demo_bowl,
    hyperboloid,
    make_surface,
    schwefel_surface,
    sine_surface,
)

# name -> (expected bounding-box extents in metres (paper Fig. 5 / §IX-B), max face area)
EXPECTED = {
    'sine': ((1.6, 1.6, 0.5), 1.5e-4),
    'schwefel': ((0.6, 0.6, 0.35), 1.5e-4),
    'concave_bowl': ((1.2, 1.2, 0.53), 1.5e-4),
    'hyperboloid': ((1.2, 1.2, 0.412), 1.5e-4),
}


@pytest.fixture(scope='module')
def meshes():
    return {name: make_surface(name) for name in SURFACES}


@pytest.mark.parametrize('name', list(EXPECTED))
def test_synthetic_dimensions_area_and_validity(meshes, name):
    m = meshes[name]
    extents, max_area = EXPECTED[name]
    lo, hi = m.bounds
    assert_allclose(hi - lo, extents, atol=2e-4)        # grid resolution on the round rims
    assert lo[2] == pytest.approx(0.0, abs=1e-7)        # lowest point at z = 0
    assert_allclose(0.5 * (lo[:2] + hi[:2]), 0.0, atol=1e-4)   # centred in x, y
    assert m.face_areas.max() <= max_area
    # the faces are not needlessly small either: mean at least a third of the bound
    assert m.face_areas.mean() > max_area / 3
    validate_mesh(m, name)
    assert m.name == name


def test_sine_vertices_follow_formula(meshes):
    m = meshes['sine']
    x, y, z = m.vertices.T
    k = 2 * math.pi / 0.8
    assert_allclose(z, 0.125 * (np.sin(k * x) + np.sin(k * y)) + 0.25, atol=1e-12)
    assert (m.face_normals[:, 2] > 0).all()             # cleaned side up
    # period 0.8 m: peaks at x, y in {-0.6, 0.2}, troughs at x, y in {-0.2, 0.6}, both meshed
    assert z.max() == pytest.approx(0.5, abs=1e-12)
    assert z.min() == pytest.approx(0.0, abs=1e-12)
    assert_allclose(np.sort(x[z > 0.5 - 1e-12]), [-0.6, -0.6, 0.2, 0.2], atol=1e-9)


def test_schwefel_vertices_follow_formula(meshes):
    m = meshes['schwefel']
    X, Y = m.vertices[:, 0] * 1000 / 0.6, m.vertices[:, 1] * 1000 / 0.6
    f = 418.9829 * 2 - X * np.sin(np.sqrt(np.abs(X))) - Y * np.sin(np.sqrt(np.abs(Y)))
    assert_allclose(m.vertices[:, 2], 0.35 * f / (4 * SCHWEFEL_G_MAX), atol=1e-12)
    low = m.vertices[np.argmin(m.vertices[:, 2])]
    assert_allclose(low[:2], [420.9687 * 0.6e-3] * 2, atol=1e-3)   # the Schwefel minimum
    assert (m.face_normals[:, 2] > 0).all()


def test_concave_bowl_formula_and_inside_normals(meshes):
    m = meshes['concave_bowl']
    x, y, z = m.vertices.T
    assert_allclose(z, 0.53 * (x ** 2 + y ** 2) / 0.36, atol=1e-12)
    assert np.hypot(x, y).max() == pytest.approx(0.6, abs=1e-9)
    c = m.face_centroids
    inward = np.stack([-2 * 0.53 * c[:, 0] / 0.36, -2 * 0.53 * c[:, 1] / 0.36,
                       np.ones(len(c))], axis=1)
    inward /= np.linalg.norm(inward, axis=1, keepdims=True)
    assert np.einsum('ij,ij->i', m.face_normals, inward).min() > 0.98


def test_hyperboloid_formula_and_outside_normals(meshes):
    m = meshes['hyperboloid']
    a, R, h = 0.42, 0.6, 0.412
    c2 = (h / 2) ** 2 / ((R / a) ** 2 - 1)
    x, y, z = m.vertices.T
    assert_allclose((x ** 2 + y ** 2) / a ** 2 - (z - h / 2) ** 2 / c2, 1.0, atol=1e-9)
    assert_allclose(np.hypot(x, y).min(), a, atol=2e-3)          # the waist
    p = m.face_centroids
    outward = np.stack([p[:, 0] / a ** 2, p[:, 1] / a ** 2, -(p[:, 2] - h / 2) / c2], axis=1)
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    assert np.einsum('ij,ij->i', m.face_normals, outward).min() > 0.98
    # open at both ends: two boundary loops at z = 0 and z = h
    e = m.edges[m.edge_face_counts == 1]
    assert set(np.round(m.vertices[e.ravel(), 2], 9)) == {0.0, round(h, 9)}


def test_demo_bowl_matches_paper_part(meshes):
    m = meshes['demo_bowl']
    assert abs(m.n_faces - 15644) / 15644 < 0.02          # "about 15,644 triangles"
    assert m.total_area == pytest.approx(0.14728, rel=0.005)   # 1472.8 cm^2
    assert m.face_areas.max() < 1e-5                      # every face < 10 mm^2
    validate_mesh(m, 'demo_bowl')


def test_demo_bowl_frame_shape_and_inside_normals(meshes):
    m = meshes['demo_bowl']
    a, b, depth, skew = 0.2021, 0.1555, 0.1394, 0.15
    assert_array_equal(m.vertices[0], [0.0, 0.0, 0.0])    # outside bottom = part origin
    assert m.bounds[0, 2] == 0.0
    X, Y = m.vertices[:, 0] / a, m.vertices[:, 1] / b
    assert_allclose(m.vertices[:, 2], depth * (X ** 2 + Y ** 2) * (1 + skew * X), atol=1e-12)
    # the rim (boundary) lies on the plane tilted 5 deg towards azimuth 30 deg
    rim = m.vertices[np.unique(m.edges[m.edge_face_counts == 1])]
    t, phi = math.tan(math.radians(5)), math.radians(30)
    plane = depth + t * (rim[:, 0] * math.cos(phi) + rim[:, 1] * math.sin(phi))
    assert_allclose(rim[:, 2], plane, atol=1e-9)
    assert (m.face_normals[:, 2] > 0).all()               # normals into the bowl (cleaned side)
    extents = m.bounds[1] - m.bounds[0]
    assert 0.3 < extents[0] < 0.45 and extents[0] / extents[1] == pytest.approx(1.3, abs=0.05)


def _rms_distance_after(mesh, R: np.ndarray) -> float:
    """RMS distance (m) of the mesh's vertices mapped by rotation R about the origin to the
    mesh surface (open3d raycasting): ~0 if R is a symmetry of the mesh."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh.to_open3d()))
    d = scene.compute_distance(o3d.core.Tensor((mesh.vertices @ R.T).astype(np.float32)))
    return float(np.sqrt(np.mean(d.numpy() ** 2)))


def _rot_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def test_demo_bowl_has_no_rotational_symmetry(meshes):
    """No rotation about the bowl axis maps the bowl onto itself (ICP can recover its yaw)."""
    m = meshes['demo_bowl']
    assert _rms_distance_after(m, np.eye(3)) < 1e-6
    rms = {deg: _rms_distance_after(m, _rot_z(deg)) for deg in range(10, 360, 10)}
    assert min(rms.values()) > 3e-3, rms                    # > 3 mm for every yaw >= 10 deg
    assert min(rms[d] for d in (170, 180, 190)) > 8e-3      # the plain ellipse's symmetry, gone


def test_plain_elliptic_bowl_would_be_symmetric():
    """The check above detects symmetry: a plain elliptic bowl maps onto itself at 180 deg."""
    m = demo_bowl(skew=0.0, tilt_deg=0.0, mean_face_area=4e-5, max_face_area=5e-5)
    assert _rms_distance_after(m, _rot_z(180)) < 5e-4
    assert _rms_distance_after(m, _rot_z(90)) > 3e-3


def test_deterministic_and_stable_counts():
    a = schwefel_surface()
    b = schwefel_surface()
    assert_array_equal(a.vertices, b.vertices)
    assert_array_equal(a.faces, b.faces)
    # face count follows the area bound: between area/max and 2.5 area/max
    for m, max_area in ((a, 1.5e-4), (demo_bowl(), 1e-5)):
        assert m.total_area / max_area <= m.n_faces <= 2.5 * m.total_area / max_area


def test_max_face_area_override_refines():
    coarse = concave_bowl(max_face_area=6e-4)
    fine = concave_bowl(max_face_area=1.5e-4)
    assert coarse.face_areas.max() <= 6e-4
    assert coarse.total_area == pytest.approx(fine.total_area, rel=5e-3)
    assert 3 * coarse.n_faces < fine.n_faces < 5 * coarse.n_faces


def test_dimension_overrides():
    m = make_surface('sine', size=0.8, height=0.2, period=0.4, max_face_area=1e-3)
    assert_allclose(m.bounds[1] - m.bounds[0], [0.8, 0.8, 0.2], atol=1e-6)
    h = hyperboloid(diameter=1.0, height=0.3, waist_diameter=0.5, max_face_area=1e-3)
    assert_allclose(h.bounds[1] - h.bounds[0], [1.0, 1.0, 0.3], atol=1e-3)
    s = sine_surface(name='custom', max_face_area=1e-3)
    assert s.name == 'custom'


def test_make_surface_errors():
    with pytest.raises(ValueError, match="unknown surface 'torus'; known: sine, schwefel, "
                                         'concave_bowl, hyperboloid, demo_bowl'):
        make_surface('torus')
    with pytest.raises(ValueError, match=r"surface 'sine': unknown parameter\(s\) radius "
                                         r'\(accepted: size, height, period'):
        make_surface('sine', radius=1.0)
    with pytest.raises(ValueError, match="sine: size must be a positive number, got -1.0"):
        make_surface('sine', size=-1.0)
    with pytest.raises(ValueError, match='concave_bowl: max_face_area must be a positive number'):
        make_surface('concave_bowl', max_face_area=float('nan'))
    with pytest.raises(ValueError, match='hyperboloid: waist_diameter 1.5 must be less than'):
        make_surface('hyperboloid', waist_diameter=1.5)
    with pytest.raises(ValueError, match='semi_axes must be two numbers'):
        make_surface('demo_bowl', semi_axes=[0.2])
    with pytest.raises(ValueError, match='demo_bowl: tilt_deg must be in'):
        make_surface('demo_bowl', tilt_deg=60)


# --------------------------------------------------------------------------- appended generators

def test_demo_bowl_shell_is_the_bowl_with_a_closed_wall(meshes):
    s, inner = meshes['demo_bowl_shell'], meshes['demo_bowl']
    validate_mesh(s, 'demo_bowl_shell')
    f = inner.n_faces
    assert_array_equal(s.faces[:f], inner.faces)                 # inside: same faces, indices
    assert_array_equal(s.vertices[:inner.n_vertices], inner.vertices)
    assert (s.edge_face_counts == 2).all()                       # closed, no boundary
    assert s.face_areas.max() <= 1e-5
    assert s.bounds[0, 2] == pytest.approx(-0.004, abs=1e-4)     # outside bottom
    # the outside and the band: normals out of the material (away from the inside)
    out = s.face_normals[f:]
    c = s.face_centroids[f:]
    assert (out[c[:, 2] < 0.0][:, 2] < 0).all()                  # bottom faces down
    assert 1.95 < s.total_area / inner.total_area < 2.2
    # consistently oriented: every edge used once in each direction
    e = np.concatenate([s.faces[:, [0, 1]], s.faces[:, [1, 2]], s.faces[:, [2, 0]]])
    assert len(np.unique(e, axis=0)) == len(e)


def test_demo_bowl_shell_errors():
    with pytest.raises(ValueError, match='demo_bowl_shell: thickness must be a positive'):
        make_surface('demo_bowl_shell', thickness=0.0)
    with pytest.raises(ValueError, match='thickness must be at most 0.03'):
        make_surface('demo_bowl_shell', thickness=0.05)


@pytest.mark.parametrize('name,extents', [('saddle_panel', (0.36, 0.27, 0.061)),
                                          ('elliptic_dome', (0.36, 0.28, 0.09))])
def test_cell_parts_size_faces_and_normals(meshes, name, extents):
    m = meshes[name]
    validate_mesh(m, name)
    assert_allclose(m.bounds[1] - m.bounds[0], extents, atol=2e-3)
    assert m.face_areas.max() <= 1e-5
    assert 8_000 < m.n_faces < 16_000
    assert (m.face_normals[:, 2] > 0.5).all()                    # cleaned side up
    assert (m.edge_face_counts <= 2).all()


def test_cell_parts_follow_their_formulas(meshes):
    v = meshes['saddle_panel'].vertices
    X, Y = v[:, 0] / 0.18, v[:, 1] / 0.135
    assert_allclose(v[:, 2], 0.03 * X * X * (1 + 0.2 * X) - 0.025 * Y * Y, atol=1e-12)
    v = meshes['elliptic_dome'].vertices
    X, Y = v[:, 0] / 0.18, v[:, 1] / 0.14
    assert_allclose(v[:, 2], 0.09 * (1 - X * X - Y * Y) * (1 + 0.15 * X), atol=1e-9)
    with pytest.raises(ValueError, match='saddle_panel: skew must be in'):
        make_surface('saddle_panel', skew=0.9)
    with pytest.raises(ValueError, match='elliptic_dome: height must be a positive'):
        make_surface('elliptic_dome', height=-0.1)
