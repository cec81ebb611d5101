"""Bad part input (issue 17): every case one clear error naming the file, or a warning and a
correct result; prepared folders are checked on load exactly as prepare_part checks a file."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from numpy.testing import assert_array_equal

from cleaning_cell.configured import build_part, node_part_mesh, prepare_part
from cleaning_cell.core.geometry import parts
from cleaning_cell.core.geometry.mesh import (
    MeshError,
    PartMesh,
    estimate_subdivided_faces,
    inward_components,
    load_mesh,
    save_mesh,
    subdivide_to_area,
)
from cleaning_cell.core.geometry.parts import load_prepared
from cleaning_cell.tools import prepare_part as pp
from cleaning_cell.tools.prepare_part import main


def dome(a: float = 0.15, b: float = 0.12, h: float = 0.07, rings: int = 14,
         sectors: int = 40) -> PartMesh:
    """An open elliptic dome z = h (1 - r^2), r^2 = (x/a)^2 + (y/b)^2 <= 1, metres, wound so
    the normals point up and out (the cleaned outside)."""
    verts = [[0.0, 0.0, h]]
    for i in range(1, rings + 1):
        r = i / rings
        for j in range(sectors):
            t = 2 * np.pi * j / sectors
            verts.append([a * r * np.cos(t), b * r * np.sin(t), h * (1 - r * r)])
    faces = []

    def ring(i: int, j: int) -> int:
        return 1 + (i - 1) * sectors + j % sectors
    for j in range(sectors):
        faces.append([0, ring(1, j), ring(1, j + 1)])
    for i in range(1, rings):
        for j in range(sectors):
            p, q, r_, s = ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1)
            faces += [[p, r_, s], [p, s, q]]
    return PartMesh(np.array(verts), np.array(faces), 'dome')


def sphere(radius: float = 0.08) -> PartMesh:
    """A closed sphere (open3d), normals outward."""
    m = o3d.geometry.TriangleMesh.create_sphere(radius=radius, resolution=12)
    return PartMesh(np.asarray(m.vertices), np.asarray(m.triangles), 'ball')


def folder_of(tmp_path: Path, mesh: PartMesh, name: str = 'p') -> Path:
    """A prepared folder of ``mesh`` written by prepare_part, mesh.ply then replaced by the
    test (so only the mesh is bad, part.json and stain.npy still match its face count)."""
    path = tmp_path / f'{name}.ply'
    save_mesh(mesh, path)
    return prepare_part(mesh_path=path, out=tmp_path / 'parts', max_face_area=1.0).folder


def one_line_error(args: list[str], capfd) -> str:
    code = main(args)
    out, err = capfd.readouterr()
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines                      # one line, no traceback
    assert lines[0].startswith('prepare_part: error: ')
    return lines[0]


def test_the_dome_and_sphere_helpers_are_valid_parts():
    assert parts.check_part_mesh(dome(), 'dome')[1] == []
    assert parts.check_part_mesh(sphere(), 'ball')[1] == []
    assert inward_components(sphere()) == []


# ------------------------------------------------------------------ prepared folders on load

def test_nan_vertex_in_a_prepared_folder_names_the_file(tmp_path):
    folder = folder_of(tmp_path, dome())
    mesh, _ = load_prepared(folder)
    v = np.array(mesh.vertices)
    v[7] = np.nan
    save_mesh(PartMesh(v, mesh.faces, mesh.name), folder / 'mesh.ply')
    for load in (load_prepared, lambda f: node_part_mesh(str(f))):
        with pytest.raises(MeshError, match=rf'{folder / "mesh.ply"}: vertex 7 is not finite'):
            load(folder)


def test_a_prepared_folder_in_millimetres_is_refused_with_its_extent(tmp_path):
    folder = folder_of(tmp_path, dome())
    mesh, _ = load_prepared(folder)
    save_mesh(PartMesh(mesh.vertices * 1000, mesh.faces, mesh.name), folder / 'mesh.ply')
    with pytest.raises(MeshError, match=r'mesh\.ply: bounding box \[300, 240, 70\] \(diagonal '
                                        r'.*is the mesh in millimetres'):
        load_prepared(folder)
    with pytest.raises(MeshError, match='in millimetres'):
        node_part_mesh(str(folder))


def test_a_prepared_folder_wound_inwards_is_refused(tmp_path):
    folder = folder_of(tmp_path, sphere())
    mesh, _ = load_prepared(folder)
    save_mesh(PartMesh(mesh.vertices, mesh.faces[:, ::-1], mesh.name), folder / 'mesh.ply')
    with pytest.raises(MeshError, match=r'mesh\.ply: \d+ of \d+ faces .* are wound inwards.*'
                                        r're-run prepare_part'):
        load_prepared(folder)
    with pytest.raises(MeshError, match='wound inwards'):
        node_part_mesh(str(folder))


def test_the_demo_shell_flipped_is_detected():
    m = build_part('demo_bowl').mesh
    bad = inward_components(PartMesh(m.vertices, m.faces[:, ::-1]))
    assert len(bad) == 1 and len(bad[0][0]) == m.n_faces and bad[0][1] < 0


def test_a_folder_path_that_is_not_a_folder(tmp_path):
    with pytest.raises(MeshError, match='not a prepared part folder'):
        node_part_mesh(str(tmp_path / 'nowhere'))


# ------------------------------------------------------------------ prepare_part

def test_a_mesh_wound_inwards_is_flipped_with_a_warning(tmp_path, capfd):
    s = sphere()
    save_mesh(PartMesh(s.vertices, s.faces[:, ::-1], 'ball'), tmp_path / 'ball.stl')
    code = main(['--mesh', str(tmp_path / 'ball.stl'), '--out', str(tmp_path / 'o'),
                 '--max-face-area', '1'])
    out, err = capfd.readouterr()
    assert code == 0, err
    assert 'prepare_part: warning: ' in err and 'are wound inwards' in err
    assert 'flipped them (face order and patch ids kept)' in err
    mesh, _ = load_prepared(tmp_path / 'o' / 'ball')        # and it loads as a good part
    assert inward_components(mesh) == []
    assert mesh.n_faces == s.n_faces


def test_a_quad_obj_is_triangulated(tmp_path):
    n = 6
    t = np.linspace(-0.15, 0.15, n + 1)
    X, Y = np.meshgrid(t, t)
    V = np.stack([X.ravel(), Y.ravel(), 0.3 * (X ** 2 + Y ** 2).ravel()], 1)
    idx = np.arange(X.size).reshape(X.shape) + 1
    quads = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 4)
    lines = ['# a quad mesh', *(f'v {x} {y} {z}' for x, y, z in V),
             *(f'f {a}/1/1 {b}/1/1 {c}/1/1 {d}/1/1' for a, b, c, d in quads)]
    path = tmp_path / 'quads.obj'
    path.write_text('\n'.join(lines) + '\n')
    mesh = load_mesh(path)                                  # validated
    assert mesh.n_faces == 2 * len(quads)
    assert mesh.total_area == pytest.approx(float(
        build_area(V, quads - 1)), rel=1e-12)
    p = prepare_part(mesh_path=path, out=tmp_path / 'o', max_face_area=1.0)
    assert p.mesh.n_faces == 2 * len(quads)
    bad = tmp_path / 'bad.obj'
    bad.write_text('v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 x\n')
    with pytest.raises(MeshError, match=r'bad\.obj: cannot parse OBJ file: line 5'):
        load_mesh(bad)


def build_area(V: np.ndarray, quads: np.ndarray) -> float:
    """Area of the quads split along a-c."""
    tri = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    p = V[tri]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()


def test_a_directory_named_like_a_mesh(tmp_path, capfd):
    (tmp_path / 'x.stl').mkdir()
    line = one_line_error(['--mesh', str(tmp_path / 'x.stl'), '--out', str(tmp_path / 'o')],
                          capfd)
    assert f'{tmp_path / "x.stl"}: is a directory' in line


def test_a_second_run_into_the_same_out_needs_force(tmp_path, capfd):
    save_mesh(dome(), tmp_path / 'd.ply')
    args = ['--mesh', str(tmp_path / 'd.ply'), '--out', str(tmp_path / 'o'),
            '--max-face-area', '1e-3']
    assert main(args) == 0
    capfd.readouterr()
    before = (tmp_path / 'o' / 'd' / 'mesh.ply').read_bytes()
    line = one_line_error([*args[:-1], '5e-5'], capfd)
    assert f'{tmp_path / "o" / "d"}: already exists' in line and '--force' in line
    assert (tmp_path / 'o' / 'd' / 'mesh.ply').read_bytes() == before     # untouched
    assert main([*args[:-1], '5e-5', '--force']) == 0
    assert (tmp_path / 'o' / 'd' / 'mesh.ply').read_bytes() != before


def test_a_face_count_over_the_limit_is_refused_before_the_work(tmp_path, capfd):
    save_mesh(dome(), tmp_path / 'd.ply')
    t0 = time.perf_counter()
    line = one_line_error(['--mesh', str(tmp_path / 'd.ply'), '--out', str(tmp_path / 'o'),
                           '--max-face-area', '1e-9'], capfd)
    assert time.perf_counter() - t0 < 5.0
    assert 'would make about ' in line and 'over the limit of 2,000,000' in line
    assert '--max-face-area' in line
    t0 = time.perf_counter()                 # the case: a built-in part at 1e-9 m^2
    line = one_line_error(['--part', 'elliptic_dome', '--out', str(tmp_path / 'o'),
                           '--max-face-area', '1e-9'], capfd)
    assert time.perf_counter() - t0 < 20.0
    assert 'elliptic_dome' in line and 'would make about' in line
    assert not (tmp_path / 'o').exists()
    line = one_line_error(['--mesh', str(tmp_path / 'd.ply'), '--out', str(tmp_path / 'o'),
                           '--max-face-area', '1e-5', '--max-faces', '1000'], capfd)
    assert 'over the limit of 1,000' in line


def test_the_estimate_is_close_and_long_runs_show_progress(tmp_path, monkeypatch):
    m = dome()
    for area in (1e-4, 1e-5):
        n = subdivide_to_area(m, area).n_faces
        assert 0.9 * n <= estimate_subdivided_faces(m, area) <= 1.1 * n
    rounds = []
    subdivide_to_area(m, 1e-5, progress=lambda k, n: rounds.append((k, n)))
    assert [k for k, _ in rounds] == list(range(1, len(rounds) + 1)) and len(rounds) >= 3
    monkeypatch.setattr(parts, 'PROGRESS_FACES', 100)
    save_mesh(m, tmp_path / 'd.ply')
    lines = []
    prepare_part(mesh_path=tmp_path / 'd.ply', out=tmp_path / 'o', max_face_area=1e-4,
                 progress=lines.append)
    assert lines[0].startswith(f'subdividing {tmp_path / "d.ply"}: ')
    assert any(': round 1, ' in s for s in lines)


# ------------------------------------------------------------------ parts.yaml mesh entries

def test_a_parts_yaml_entry_from_a_mesh_file(tmp_path):
    d = dome()
    save_mesh(PartMesh(d.vertices * 1000, d.faces), tmp_path / 'meshes' / 'dome_mm.stl')
    cfg = tmp_path / 'parts.yaml'
    cfg.write_text('parts:\n'
                   '  my_dome:\n'
                   '    mesh: meshes/dome_mm.stl         # relative to this file\n'
                   '    scale: 0.001\n'
                   '    max_face_area: 1.0e-4\n'
                   '    stain: {n_faces: 40, n_blobs: 2, max_passes: 2, seed: 5}\n'
                   '  no_scale:\n'
                   '    mesh: meshes/dome_mm.stl\n'
                   '  missing:\n'
                   '    mesh: meshes/nothing.stl\n'
                   '  both:\n'
                   '    mesh: meshes/dome_mm.stl\n'
                   '    generator: sine\n')
    p = build_part('my_dome', cfg)
    assert p.mesh.name == 'my_dome'
    assert p.mesh.face_areas.max() <= 1e-4
    assert (p.stain > 0).sum() == 40 and p.stain.max() <= 2
    ext = p.mesh.bounds[1] - p.mesh.bounds[0]
    assert ext == pytest.approx([0.3, 0.24, 0.07], abs=1e-3)
    assert p.info['source']['kind'] == 'file' and p.info['source']['scale'] == 0.001
    assert_array_equal(build_part('my_dome', cfg).stain, p.stain)       # deterministic
    with pytest.raises(MeshError, match=r'dome_mm\.stl: bounding box .*in millimetres'):
        build_part('no_scale', cfg)
    with pytest.raises(MeshError, match=r"\[missing\]: field 'mesh': .*nothing\.stl: mesh file "
                                        'not found'):
        build_part('missing', cfg)
    with pytest.raises(ValueError, match="either 'generator' or 'mesh'"):
        build_part('both', cfg)
    folder = prepare_part('my_dome', out=tmp_path / 'o', config=cfg).folder
    assert_array_equal(load_prepared(folder)[1], p.stain)


def test_a_node_refuses_a_bad_folder_at_start_up_in_one_line(tmp_path):
    """Every node taking part_folder, with a NaN vertex in it: one line naming the file,
    exit 2 (the same loader everywhere)."""
    folder = folder_of(tmp_path, dome())
    mesh, _ = load_prepared(folder)
    v = np.array(mesh.vertices)
    v[3, 1] = np.nan
    save_mesh(PartMesh(v, mesh.faces, mesh.name), folder / 'mesh.ply')
    for node in ('setup_planner', 'perception', 'sim_driver', 'trajectory_generator'):
        res = subprocess.run([sys.executable, '-m', f'cleaning_cell.nodes.{node}', '--ros-args',
                              '-p', f'part_folder:={folder}'], capture_output=True, text=True,
                             timeout=120)
        assert res.returncode == 2, (res.stdout, res.stderr)
        lines = [s for s in res.stderr.splitlines()        # pybullet's banner, log lines
                 if s.strip() and not s.startswith(('pybullet build time', '[INFO]'))]
        assert len(lines) == 1, lines
        assert lines[0].startswith(f'{node}: ') and f'{node}: {node}:' not in lines[0]
        assert f'{folder / "mesh.ply"}: vertex 3 is not finite' in lines[0]
        assert 'Traceback' not in res.stdout + res.stderr


# ------------------------------------------------------------------ a part the cell cannot hold

def test_a_part_the_cell_cannot_hold_is_refused_with_the_reason(tmp_path, capfd):
    assert pp.cell_fit_problems(dome()) == []
    d = dome()
    save_mesh(PartMesh(d.vertices * 4, d.faces), tmp_path / 'big.stl')    # 1.2 x 0.96 m
    line = one_line_error(['--mesh', str(tmp_path / 'big.stl'), '--out', str(tmp_path / 'o'),
                           '--max-face-area', '1', '--check-cell'], capfd)
    assert 'big: the cell cannot hold this part: at observation view 0' in line
    assert 'the part (1.200 x 0.960 x 0.280 m) touches: ' in line and 'table / part' in line
    assert not (tmp_path / 'o').exists()                    # refused before anything is written


def test_run_job_refuses_a_bad_mesh_before_any_node_starts(tmp_path):
    """run_job.sh --mesh: prepare_part's checks run first; nothing starts on a bad part."""
    d = dome()
    save_mesh(PartMesh(d.vertices * 1000, d.faces), tmp_path / 'dome_mm.stl')
    out = tmp_path / 'job'
    res = subprocess.run(['bash', 'scripts/run_job.sh', '--mesh', str(tmp_path / 'dome_mm.stl'),
                          '--out', str(out)], capture_output=True, text=True, timeout=300,
                         cwd=Path(__file__).resolve().parents[1])
    assert res.returncode == 2, res.stdout + res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert 'dome_mm.stl: bounding box [300, 240, 70]' in last and 'in millimetres' in last
    assert not list((out / 'logs').glob('*.log'))              # no node was started
    res = subprocess.run(['bash', 'scripts/run_job.sh', '--mesh', 'a.stl', '--part', 'demo_bowl',
                          '--out', str(out)], capture_output=True, text=True, timeout=300,
                         cwd=Path(__file__).resolve().parents[1])
    assert res.returncode == 2 and 'give one of --part, --mesh, --part-folder' in res.stderr


def test_the_reach_check_says_when_the_cleaner_reaches_nothing():
    import copy

    from cleaning_cell.config import Config, load_config
    reach, n = pp.cell_reach(dome(), n_faces=100, time_limit=3.0)
    assert reach > 0.5 and n > 0
    data = copy.deepcopy(load_config('planner.yaml').section('setup_planner.ros__parameters')
                         .data)
    data['space']['region_xyz'] = [5.0, 5.0, 0.0]                # out of both arms' reach
    t0 = time.perf_counter()
    reach, n = pp.cell_reach(dome(), Config(data, 'far'), n_faces=100, time_limit=2.0)
    assert reach == 0.0 and n > 0 and time.perf_counter() - t0 < 6.0
