"""Part meshes: derived geometry, STL/OBJ/PLY I/O, validation errors, subdivision."""
from __future__ import annotations

import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from cleaning_cell.core.geometry.mesh import (
    MeshError,
    PartMesh,
    load_mesh,
    save_mesh,
    subdivide_to_area,
    validate_mesh,
)

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- mesh makers

def grid(n: int = 4, size: float = 0.2, bump: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """An n x n cell height-field grid, CCW from +z: (V, 3) metres, (F, 3)."""
    t = np.linspace(-size / 2, size / 2, n + 1)
    X, Y = np.meshgrid(t, t)
    Z = bump * np.cos(np.pi * X / size) * np.cos(np.pi * Y / size)
    v = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    f = np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], axis=1).reshape(-1, 3)
    return v, f


def write_obj(path: Path, v, f) -> Path:
    lines = [f'v {x!r} {y!r} {z!r}' for x, y, z in np.asarray(v, float).tolist()]
    lines += [f'f {a + 1} {b + 1} {c + 1}' for a, b, c in np.asarray(f).tolist()]
    path.write_text('\n'.join(lines) + '\n')
    return path


def write_ply(path: Path, v, f) -> Path:
    v, f = np.asarray(v, float), np.asarray(f)
    head = ['ply', 'format ascii 1.0', f'element vertex {len(v)}', 'property double x',
            'property double y', 'property double z', f'element face {len(f)}',
            'property list uchar int vertex_indices', 'end_header']
    body = [' '.join(repr(c) for c in row) for row in v.tolist()]
    body += ['3 ' + ' '.join(str(i) for i in row) for row in f.tolist()]
    path.write_text('\n'.join(head + body) + '\n')
    return path


def write_stl(path: Path, v, f) -> Path:
    """Binary STL (a triangle soup, float32)."""
    v, f = np.asarray(v, float), np.asarray(f)
    out = [b'\0' * 80, struct.pack('<I', len(f))]
    for tri in v[f]:
        out.append(struct.pack('<12fH', 0, 0, 0, *tri.ravel().tolist(), 0))
    path.write_bytes(b''.join(out))
    return path


def write_ply_binary(path: Path, v, f) -> Path:
    v, f = np.asarray(v, '<f8'), np.asarray(f)
    head = ('ply\nformat binary_little_endian 1.0\n'
            f'element vertex {len(v)}\nproperty double x\nproperty double y\nproperty double z\n'
            f'element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n')
    body = v.tobytes() + b''.join(struct.pack('<B3i', 3, *map(int, row)) for row in f)
    path.write_bytes(head.encode() + body)
    return path


WRITERS = {'obj': write_obj, 'ply': write_ply, 'stl': write_stl, 'plyb': write_ply_binary}


# --------------------------------------------------------------------------- derived geometry

def test_single_triangle_geometry():
    m = PartMesh([[0, 0, 0], [0.2, 0, 0], [0, 0.1, 0]], [[0, 1, 2]], 'tri')
    assert_allclose(m.face_areas, [0.01])
    assert_allclose(m.face_normals, [[0, 0, 1]])
    assert_allclose(m.face_centroids, [[0.2 / 3, 0.1 / 3, 0]])
    assert_allclose(m.vertex_normals, [[0, 0, 1]] * 3)
    assert_array_equal(m.edges, [[0, 1], [0, 2], [1, 2]])
    assert m.face_adjacency.shape == (0, 2)
    assert_allclose(m.bounds, [[0, 0, 0], [0.2, 0.1, 0]])
    assert m.total_area == pytest.approx(0.01)
    # clockwise from +z: the normal flips
    flipped = PartMesh(m.vertices, [[0, 2, 1]])
    assert_allclose(flipped.face_normals, [[0, 0, -1]])


def test_adjacency_neighbours_and_vertex_normals():
    # a folded square: two faces meeting at a ridge along the diagonal 0-2
    v = [[0, 0, 0], [0.1, 0, 0.05], [0.1, 0.1, 0], [0, 0.1, 0.05]]
    m = PartMesh(v, [[0, 1, 2], [0, 2, 3]])
    assert_array_equal(m.face_adjacency, [[0, 1]])
    assert [n.tolist() for n in m.face_neighbors] == [[1], [0]]
    assert m.face_adjacency_matrix.toarray().tolist() == [[0, 1], [1, 0]]
    assert len(m.edges) == 5
    assert_array_equal(m.edge_face_counts[m.face_edges[0]], [1, 1, 2])
    assert_allclose(np.linalg.norm(m.vertex_normals, axis=1), 1.0)
    # the shared vertices 0 and 2 get the (equal-area) mean of both face normals
    mean = m.face_normals.sum(axis=0)
    assert_allclose(m.vertex_normals[0], mean / np.linalg.norm(mean))
    assert_allclose(m.vertex_normals[1], m.face_normals[0])


def test_grid_adjacency_counts():
    v, f = grid(5)
    m = PartMesh(v, f)
    n = 5
    # interior edges: horizontal + vertical interior lines + one diagonal per cell
    interior = 2 * n * (n - 1) + n * n
    assert len(m.face_adjacency) == interior
    assert (m.face_adjacency[:, 0] < m.face_adjacency[:, 1]).all()
    assert sum(len(x) for x in m.face_neighbors) == 2 * interior
    assert (m.edge_face_counts == 1).sum() == 4 * n


def test_arrays_are_read_only_copies():
    v, f = grid(2)
    m = PartMesh(v, f)
    v[0, 0] = 99.0
    assert m.vertices[0, 0] != 99.0
    with pytest.raises(ValueError):
        m.vertices[0, 0] = 1.0
    with pytest.raises(ValueError):
        m.face_areas[0] = 1.0


def test_bad_shapes():
    with pytest.raises(ValueError, match=r'p: vertices must have shape \(V, 3\), got \(4, 2\)'):
        PartMesh(np.zeros((4, 2)), [[0, 1, 2]], 'p')
    with pytest.raises(ValueError, match=r'faces must have shape \(F, 3\), got \(4,\)'):
        PartMesh(np.zeros((4, 3)), [0, 1, 2, 3])
    with pytest.raises(ValueError, match='faces must be integer vertex indices'):
        PartMesh(np.zeros((4, 3)), [[0, 1, 2.5]])
    empty = PartMesh([], [])
    assert empty.vertices.shape == (0, 3) and empty.faces.shape == (0, 3)
    with pytest.raises(MeshError, match=r'^e: empty mesh \(0 vertices, 0 triangles\)$'):
        validate_mesh(empty, 'e')


def test_submesh_and_transformed():
    v, f = grid(3)
    m = PartMesh(v, f, 'g')
    sub = m.submesh([5, 2])
    assert sub.n_faces == 2 and sub.name == 'g'
    assert_allclose(sub.vertices[sub.faces], m.vertices[m.faces[[5, 2]]])
    assert sub.n_vertices == len(np.unique(m.faces[[5, 2]]))
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T[:3, 3] = [1, 2, 3]
    moved = m.transformed(T)
    assert_allclose(moved.face_normals, m.face_normals @ T[:3, :3].T, atol=1e-12)
    assert_allclose(moved.face_areas, m.face_areas)


def test_to_open3d_keeps_order():
    v, f = grid(3)
    o = PartMesh(v, f).to_open3d()
    assert_array_equal(np.asarray(o.vertices), v)
    assert_array_equal(np.asarray(o.triangles), f)


# --------------------------------------------------------------------------- I/O

def test_ply_round_trip_keeps_exact_order(tmp_path):
    v, f = grid(6)
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(v))            # a vertex order no reader would pick itself
    inv = np.argsort(perm)
    v, f = v[perm], inv[f][rng.permutation(len(f))]
    m = PartMesh(v + rng.normal(0, 1e-4, v.shape), f, 'shuffled')
    save_mesh(m, tmp_path / 'part.ply')
    back = load_mesh(tmp_path / 'part.ply')
    assert_array_equal(back.vertices, m.vertices)           # bit-exact float64
    assert_array_equal(back.faces, m.faces)
    assert back.name == 'part'
    assert load_mesh(tmp_path / 'part.ply', name='x').name == 'x'


def test_save_without_extension_writes_ply(tmp_path):
    v, f = grid(2)
    save_mesh(PartMesh(v, f), tmp_path / 'sub' / 'part')
    assert (tmp_path / 'sub' / 'part.ply').is_file()


@pytest.mark.parametrize('ext', ['obj', 'ply', 'stl'])
def test_load_each_format(tmp_path, ext):
    v, f = grid(4)
    path = WRITERS[ext](tmp_path / f'part.{ext}', v, f)
    m = load_mesh(path)
    assert m.n_faces == len(f)
    assert m.n_vertices == len(v)          # STL triangle soup merged back
    assert m.total_area == pytest.approx(PartMesh(v, f).total_area, rel=1e-6)
    assert (m.face_normals[:, 2] > 0).all()
    assert_allclose(m.vertices[m.faces], v[f], atol=1e-7)    # same triangles, same order
    if ext == 'ply':
        assert_array_equal(m.faces, f)


@pytest.mark.parametrize('ext', ['obj', 'stl'])
def test_save_other_formats(tmp_path, ext):
    v, f = grid(3)
    save_mesh(PartMesh(v, f), tmp_path / f'p.{ext}')
    back = load_mesh(tmp_path / f'p.{ext}')
    assert back.n_faces == len(f)
    assert back.total_area == pytest.approx(PartMesh(v, f).total_area, rel=1e-5)


# --------------------------------------------------------------------------- bad files

def test_missing_file(tmp_path):
    path = tmp_path / 'nope.stl'
    with pytest.raises(MeshError, match=r'^.*nope\.stl: mesh file not found$'):
        load_mesh(path)


def test_unknown_extension(tmp_path):
    path = tmp_path / 'part.xyz'
    path.write_text('1 2 3\n')
    with pytest.raises(MeshError, match=r"part\.xyz: unknown mesh file extension '\.xyz'"):
        load_mesh(path)
    with pytest.raises(MeshError, match='unknown mesh file extension'):
        save_mesh(PartMesh(*grid(2)), tmp_path / 'out.xyz')


@pytest.mark.parametrize('ext', ['obj', 'ply', 'stl'])
def test_unparseable_file_is_a_mesh_error_and_silent(tmp_path, capfd, ext):
    path = tmp_path / f'garbage.{ext}'
    path.write_text('this is not a mesh\n')
    expected = ("cannot parse PLY file: it does not start with 'ply'" if ext == 'ply' else
                f'no vertices or triangles read: empty mesh, or not a valid {ext.upper()} file')
    with pytest.raises(MeshError) as info:
        load_mesh(path)
    assert str(info.value) == f'{path}: {expected}'
    out, err = capfd.readouterr()
    assert out == '' and err == ''         # open3d / RPly prints are suppressed at fd level


def test_zero_byte_file(tmp_path):
    path = tmp_path / 'empty.ply'
    path.write_bytes(b'')
    with pytest.raises(MeshError, match=r'empty\.ply: mesh file is empty \(0 bytes\)'):
        load_mesh(path)


def test_empty_mesh_ply(tmp_path):
    v, _ = grid(2)
    path = write_ply(tmp_path / 'novfaces.ply', v, np.zeros((0, 3), int))
    with pytest.raises(MeshError, match=r'novfaces\.ply: empty mesh \(9 vertices, 0 triangles\)'):
        load_mesh(path)


def test_empty_mesh_obj(tmp_path):
    v, _ = grid(2)
    path = write_obj(tmp_path / 'novfaces.obj', v, np.zeros((0, 3), int))
    with pytest.raises(MeshError, match=r'novfaces\.obj: no vertices or triangles read: empty '
                                        'mesh, or not a valid OBJ file'):
        load_mesh(path)


def test_truncated_ply(tmp_path):
    v, f = grid(3)
    path = write_ply_binary(tmp_path / 'cut.ply', v, f)
    path.write_bytes(path.read_bytes()[:-40])
    with pytest.raises(MeshError, match=r'cut\.ply: cannot parse PLY file: header declares 18 '
                                        'face elements, read'):
        load_mesh(path)


@pytest.mark.parametrize('ext,bad', [('obj', 'nan'), ('ply', 'nan'), ('plyb', 'inf'),
                                     ('stl', 'nan')])
def test_non_finite_vertex(tmp_path, ext, bad):
    v, f = grid(3)
    v[7, 1] = float(bad)
    path = WRITERS[ext](tmp_path / f'nan.{ext[:3]}', v, f)
    with pytest.raises(MeshError) as info:
        load_mesh(path)
    msg = str(info.value)
    assert msg.endswith('; 1 non-finite (NaN/inf) vertices')
    # the index named is the loaded mesh's (= the file's for PLY; STL/OBJ number by first use)
    index = int(msg.split(': vertex ')[1].split(' ')[0])
    loaded = load_mesh(path, validate=False)
    assert not np.isfinite(loaded.vertices[index]).all()
    assert msg.startswith(f'{path}: vertex {index} is not finite ([')
    if ext.startswith('ply'):
        assert index == 7


def test_face_index_out_of_range(tmp_path):
    v, f = grid(2)
    f[3] = [0, 1, 42]
    path = write_ply(tmp_path / 'range.ply', v, f)
    with pytest.raises(MeshError, match=r'range\.ply: face 3 indexes a vertex out of range'):
        load_mesh(path)


def test_degenerate_repeated_index(tmp_path):
    v, f = grid(3)
    f[4] = [f[4, 0], f[4, 0], f[4, 1]]
    f[9] = [f[9, 2], f[9, 1], f[9, 2]]
    path = write_ply(tmp_path / 'rep.ply', v, f)
    with pytest.raises(MeshError, match=r'rep\.ply: 2 degenerate faces; face 4 .* repeats a '
                                        'vertex'):
        load_mesh(path)


@pytest.mark.parametrize('ext', ['obj', 'stl'])
def test_degenerate_zero_area(tmp_path, ext):
    v, f = grid(3)
    v = np.vstack([v, [[0.3, 0.0, 0.0], [0.35, 0.0, 0.0], [0.4, 0.0, 0.0]]])   # collinear
    f = np.vstack([f, [[16, 17, 18]]])
    path = WRITERS[ext](tmp_path / f'flat.{ext}', v, f)
    with pytest.raises(MeshError, match=rf'flat\.{ext}: 1 degenerate faces; face 18 .* has zero '
                                        'area'):
        load_mesh(path)


@pytest.mark.parametrize('ext', ['ply', 'obj'])
def test_non_manifold_edge(tmp_path, ext):
    v = [[0, 0, 0], [0.1, 0, 0], [0.05, 0.1, 0], [0.05, -0.1, 0], [0.05, 0, 0.1]]
    f = [[0, 1, 2], [1, 0, 3], [0, 1, 4]]       # edge (0, 1) used three times
    path = WRITERS[ext](tmp_path / f'fin.{ext}', v, f)
    with pytest.raises(MeshError, match=rf'fin\.{ext}: 1 non-manifold edges; edge \(0, 1\) is '
                                        'shared by 3 faces'):
        load_mesh(path)


@pytest.mark.parametrize('ext', ['ply', 'obj', 'stl'])
def test_inconsistent_winding(tmp_path, ext):
    v, f = grid(3)
    f[5] = f[5, ::-1]                           # one face flipped
    path = WRITERS[ext](tmp_path / f'flip.{ext}', v, f)
    with pytest.raises(MeshError) as info:
        load_mesh(path)
    msg = str(info.value)
    assert msg.startswith(f'{path}: inconsistent winding: faces ')
    assert 'in the same direction' in msg
    faces = [int(x) for x in msg.split('faces ')[1].split(' both')[0].split(' and ')]
    assert 5 in faces                          # the flipped face is named (face order is kept)
    other = faces[1] if faces[0] == 5 else faces[0]
    assert PartMesh(v, f).face_adjacency.tolist().count(sorted([5, other])) == 1


@pytest.mark.parametrize('ext', ['stl', 'ply'])
def test_scale_millimetres(tmp_path, ext):
    v, f = grid(3, size=300.0, bump=20.0)       # a 300 mm part written in millimetres
    path = WRITERS[ext](tmp_path / f'mm.{ext}', v, f)
    with pytest.raises(MeshError, match=rf'mm\.{ext}: bounding box .* is over 5 m: is the mesh '
                                        r'in millimetres\?'):
        load_mesh(path)


def test_scale_too_small(tmp_path):
    v, f = grid(3, size=0.005, bump=0.0005)     # 5 mm: a mesh in decimetres or so
    path = write_obj(tmp_path / 'tiny.obj', v, f)
    with pytest.raises(MeshError, match=r'tiny\.obj: bounding box .* under 1 cm in every '
                                        'direction: metres expected'):
        load_mesh(path)


def test_validate_off_loads_bad_mesh(tmp_path):
    v, f = grid(3)
    f[5] = f[5, ::-1]
    m = load_mesh(write_ply(tmp_path / 'flip.ply', v, f), validate=False)
    assert m.n_faces == len(f)
    with pytest.raises(MeshError, match='^my source: inconsistent winding'):
        validate_mesh(m, 'my source')


def test_bad_file_from_command_line_has_no_traceback(tmp_path):
    path = tmp_path / 'garbage.stl'
    path.write_bytes(b'\x00\x01 not an stl')
    code = ('import sys\nfrom cleaning_cell.core.geometry.mesh import load_mesh, MeshError\n'
            'try:\n    load_mesh(sys.argv[1])\nexcept MeshError as e:\n'
            '    print(e, file=sys.stderr); sys.exit(2)\n')
    res = subprocess.run([sys.executable, '-c', code, str(path)], capture_output=True,
                         text=True, cwd=ROOT, timeout=60)
    assert res.returncode == 2
    assert res.stdout == ''
    assert res.stderr.strip().splitlines() == [f'{path}: no vertices or triangles read: empty '
                                               'mesh, or not a valid STL file']


# --------------------------------------------------------------------------- subdivision

def _boundary_length(m: PartMesh) -> float:
    e = m.edges[m.edge_face_counts == 1]
    return float(np.linalg.norm(m.vertices[e[:, 0]] - m.vertices[e[:, 1]], axis=1).sum())


def test_subdivide_bounds_area_keeps_surface_and_conforms():
    v, f = grid(6, bump=0.05)
    m = PartMesh(v, f, 'g')
    max_area = m.face_areas.max() / 7.3
    s = subdivide_to_area(m, max_area)
    assert s.face_areas.max() <= max_area
    assert s.total_area == pytest.approx(m.total_area, rel=1e-12)   # midpoints stay on edges
    validate_mesh(s, 'subdivided')                 # manifold, consistent winding
    # conforming: no T-junction opens a crack, so the boundary is exactly the old one
    assert _boundary_length(s) == pytest.approx(_boundary_length(m), rel=1e-12)
    assert (s.edge_face_counts <= 2).all()
    assert s.name == 'g'
    assert_array_equal(s.vertices[:m.n_vertices], m.vertices)     # old vertices kept in order


def test_subdivide_preserves_winding_per_parent_plane():
    # a four-sided pyramid roof: four planes with distinct normals
    v = [[0, 0, 0.05], [-0.1, -0.1, 0], [0.1, -0.1, 0], [0.1, 0.1, 0], [-0.1, 0.1, 0]]
    f = [[1, 2, 0], [2, 3, 0], [3, 4, 0], [4, 1, 0]]
    m = PartMesh(v, f)
    s = subdivide_to_area(m, m.face_areas.max() / 20)
    match = s.face_normals @ m.face_normals.T          # (F_new, 4)
    parent = np.argmax(match, axis=1)
    assert_allclose(match.max(axis=1), 1.0, atol=1e-12)  # every child lies in a parent plane
    for k in range(4):                                   # ...same side up, area conserved
        assert s.face_areas[parent == k].sum() == pytest.approx(m.face_areas[k], rel=1e-12)


def test_subdivide_is_deterministic_and_noop_when_small():
    v, f = grid(8)
    m = PartMesh(v, f)
    a = subdivide_to_area(m, 2e-5)
    b = subdivide_to_area(PartMesh(v.copy(), f.copy()), 2e-5)
    assert_array_equal(a.vertices, b.vertices)
    assert_array_equal(a.faces, b.faces)
    same = subdivide_to_area(m, 1.0)
    assert_array_equal(same.faces, m.faces)


def test_subdivide_with_projection():
    v, f = grid(4, bump=0.0)
    m = PartMesh(v, f)

    def onto_sphere_cap(p):
        p = p.copy()
        p[:, 2] = 0.01 * np.cos(p[:, 0] * 10)
        return p

    s = subdivide_to_area(m, m.face_areas.max() / 4.5, project=onto_sphere_cap)
    new = s.vertices[m.n_vertices:]
    assert len(new) > 0
    assert_allclose(new[:, 2], 0.01 * np.cos(new[:, 0] * 10))
    validate_mesh(s, 'projected')


@pytest.mark.parametrize('bad', [0.0, -1e-4, float('nan'), float('inf')])
def test_subdivide_bad_area(bad):
    with pytest.raises(ValueError, match='g: max_area must be a positive number'):
        subdivide_to_area(PartMesh(*grid(2), name='g'), bad)


def test_subdivide_large_mesh_counts():
    v, f = grid(100, size=1.0, bump=0.1)          # 20k faces
    m = PartMesh(v, f)
    s = subdivide_to_area(m, m.face_areas.max() / 2.2)
    assert s.face_areas.max() <= m.face_areas.max() / 2.2
    assert 2 * m.n_faces <= s.n_faces <= 4 * m.n_faces
    assert (s.edge_face_counts <= 2).all()


def test_core_modules_import_no_ros():
    code = ('import sys\nimport cleaning_cell.core.geometry.mesh, '
            'cleaning_cell.core.geometry.surfaces, cleaning_cell.core.geometry.stain, '
            'cleaning_cell.core.geometry.parts, cleaning_cell.tools.prepare_part\n'
            "bad = [m for m in sys.modules if m.startswith('rclpy') or m.endswith('_msgs')"
            " or m.startswith('std_srvs')]\nprint(bad)\n")
    res = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, cwd=ROOT,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == '[]'
