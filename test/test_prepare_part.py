"""prepare_part: the executable writes mesh.ply / stain.npy / part.json; bad input exits 2."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from cleaning_cell.configured import (
    build_part,
    demo_part_name,
    node_part_mesh,
    part_names,
    prepare_part,
)
from cleaning_cell.core.geometry.mesh import MeshError, PartMesh, save_mesh
from cleaning_cell.core.geometry.parts import load_prepared, read_part_info
from cleaning_cell.core.geometry.stain import count_components
from cleaning_cell.core.geometry.surfaces import demo_bowl
from cleaning_cell.tools.prepare_part import main


def run_tool(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'cleaning_cell.tools.prepare_part', *args],
                          capture_output=True, text=True, cwd=cwd, timeout=120)


def small_grid(n: int = 6, size: float = 0.3) -> PartMesh:
    t = np.linspace(-size / 2, size / 2, n + 1)
    X, Y = np.meshgrid(t, t)
    v = np.stack([X.ravel(), Y.ravel(), 0.2 * (X ** 2 + Y ** 2).ravel()], axis=1)
    idx = np.arange(X.size).reshape(X.shape)
    a, b, c, d = (idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(),
                  idx[1:, :-1].ravel())
    return PartMesh(v, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]))


def test_demo_part_subprocess_writes_files(tmp_path):
    out = tmp_path / 'parts'
    res = run_tool('--part', 'demo_bowl_single', '--out', str(out), cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stderr == ''
    lines = res.stdout.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('demo_bowl_single: ')
    folder = out / 'demo_bowl_single'
    assert sorted(p.name for p in folder.iterdir()) == ['mesh.ply', 'part.json', 'stain.npy']
    mesh, stain = load_prepared(folder)
    # the same mesh and stain as built in memory, in the same vertex and face order
    ref = demo_bowl()
    assert_array_equal(mesh.vertices, ref.vertices)
    assert_array_equal(mesh.faces, ref.faces)
    assert stain.dtype == np.int8 and stain.shape == (mesh.n_faces,)
    assert_array_equal(stain, build_part('demo_bowl_single').stain)
    info = json.loads((folder / 'part.json').read_text())
    assert info['name'] == 'demo_bowl_single' == mesh.name
    assert info['n_faces'] == mesh.n_faces and info['n_vertices'] == mesh.n_vertices
    assert info['total_area'] == pytest.approx(mesh.total_area)
    assert info['face_area']['max'] == pytest.approx(mesh.face_areas.max())
    assert info['face_area']['max'] <= info['max_face_area'] == 1e-5
    assert np.allclose(info['bounds'], mesh.bounds)
    assert info['stain']['n_faces'] == int((stain > 0).sum()) == 1000
    assert info['stain']['seed'] == 1
    assert sum(info['stain']['faces_per_pass'].values()) == 1000
    assert info['stain']['area'] == pytest.approx(mesh.face_areas[stain > 0].sum())
    assert info['source']['kind'] == 'generator' and info['source']['generator'] == 'demo_bowl'
    assert f"{info['n_faces']} faces" in lines[0] and 'stain 1000 faces' in lines[0]


def test_mesh_file_with_options(tmp_path):
    save_mesh(small_grid(), tmp_path / 'in.stl')
    out = tmp_path / 'o'
    code = main(['--mesh', str(tmp_path / 'in.stl'), '--out', str(out), '--max-face-area',
                 '1e-4', '--stain-faces', '40', '--seed', '3', '--name', 'foo'])
    assert code == 0
    mesh, stain = load_prepared(out / 'foo')
    assert mesh.face_areas.max() <= 1e-4
    assert mesh.n_faces > small_grid().n_faces       # subdivided
    assert mesh.total_area == pytest.approx(small_grid().total_area, rel=1e-6)
    assert (stain > 0).sum() == 40
    info = read_part_info(out / 'foo')
    assert info['name'] == 'foo' and info['stain']['seed'] == 3
    assert info['source']['kind'] == 'file' and info['source']['path'].endswith('in.stl')
    assert info['max_face_area'] == 1e-4


def test_mesh_in_millimetres_needs_scale(tmp_path, capsys):
    mm = small_grid()
    save_mesh(PartMesh(mm.vertices * 1000, mm.faces), tmp_path / 'mm.ply')
    assert main(['--mesh', str(tmp_path / 'mm.ply'), '--out', str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert 'is the mesh in millimetres?' in err
    assert main(['--mesh', str(tmp_path / 'mm.ply'), '--out', str(tmp_path), '--scale', '0.001',
                 '--stain-faces', '10']) == 0
    mesh, _ = load_prepared(tmp_path / 'mm')
    assert mesh.total_area == pytest.approx(mm.total_area, rel=1e-9)


def test_defaults_for_a_mesh_file(tmp_path):
    save_mesh(small_grid(), tmp_path / 'g.ply')
    p = prepare_part(mesh_path=tmp_path / 'g.ply', out=tmp_path / 'o')
    # default max face area: the tool tip area pi d^2 / 4 (d = 0.04 m in cell.yaml)
    assert p.info['max_face_area'] == pytest.approx(np.pi * 0.04 ** 2 / 4)
    assert p.info['stain']['n_faces'] == round(0.064 * p.mesh.n_faces)
    assert p.folder == tmp_path / 'o' / 'g'


@pytest.mark.parametrize('args,expected', [
    (['--mesh', 'missing.stl'], 'missing.stl: mesh file not found'),
    (['--part', 'teapot'], "no part 'teapot' (parts: concave_bowl, demo_bowl, demo_bowl_rim, "
                           'demo_bowl_single, demo_bowl_splatter, elliptic_dome, hyperboloid, '
                           'saddle_panel, schwefel, sine, test_coupon)'),
    (['--part', 'schwefel', '--max-face-area', '-1'],
     'max_face_area must be a positive number, got -1.0'),
    (['--part', 'schwefel', '--max-face-area', 'nan'],
     'max_face_area must be a positive number, got nan'),
    (['--part', 'schwefel', '--stain-faces', '99999999'],
     'schwefel: stain of 99999999 faces does not fit a mesh of'),
    (['--part', 'schwefel', '--seed', '-2'], 'seed must be an integer in'),
    (['--mesh', 'garbage.ply'], "garbage.ply: cannot parse PLY file: it does not start with "
                                "'ply'"),
    (['--mesh', 'flipped.obj'], 'flipped.obj: inconsistent winding: faces'),
])
def test_bad_input_exits_2_with_one_line(tmp_path, monkeypatch, capfd, args, expected):
    (tmp_path / 'garbage.ply').write_text('no mesh here\n')
    g = small_grid(3)
    f = g.faces.copy()
    f[2] = f[2, ::-1]
    lines = [f'v {x} {y} {z}' for x, y, z in g.vertices] + [f'f {a + 1} {b + 1} {c + 1}'
                                                          for a, b, c in f]
    (tmp_path / 'flipped.obj').write_text('\n'.join(lines) + '\n')
    if args[1] in ('missing.stl', 'garbage.ply', 'teapot'):   # a few as a real process
        res = run_tool(*args, '--out', str(tmp_path / 'out'), cwd=tmp_path)
        code, out, err = res.returncode, res.stdout, res.stderr
    else:
        monkeypatch.chdir(tmp_path)
        code = main([*args, '--out', str(tmp_path / 'out')])
        out, err = capfd.readouterr()
    assert code == 2
    assert out == ''
    err = err.strip().splitlines()
    assert len(err) == 1, err                      # one line, no traceback
    assert err[0].startswith('prepare_part: error: ')
    assert expected in err[0]
    assert not (tmp_path / 'out').exists() or not any((tmp_path / 'out').rglob('*.npy'))


def test_argparse_errors_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        main(['--part', 'sine', '--stain-faces', 'many'])
    assert info.value.code == 2
    assert "invalid int value: 'many'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([])                                     # neither --part nor --mesh


def test_load_prepared_errors(tmp_path):
    with pytest.raises(MeshError, match=r'part\.json not found'):
        load_prepared(tmp_path)
    p = prepare_part('schwefel', out=tmp_path)
    folder = p.folder
    np.save(folder / 'stain.npy', np.zeros(5, np.int8))
    with pytest.raises(MeshError, match=r'stain has shape \(5,\) dtype int8, expected'):
        load_prepared(folder)
    (folder / 'stain.npy').unlink()
    with pytest.raises(MeshError, match='stain file not found'):
        load_prepared(folder)
    (folder / 'part.json').write_text('{not json')
    with pytest.raises(MeshError, match='cannot read part info'):
        load_prepared(folder)


def test_build_part_overrides_and_names():
    assert part_names() == ['concave_bowl', 'demo_bowl', 'demo_bowl_rim', 'demo_bowl_single',
                            'demo_bowl_splatter', 'elliptic_dome', 'hyperboloid', 'saddle_panel',
                            'schwefel', 'sine', 'test_coupon']
    assert demo_part_name() == 'demo_bowl_rim'
    p = build_part('schwefel', stain_faces=4000, seed=9, max_face_area=6e-4)
    assert p.mesh.face_areas.max() <= 6e-4
    assert (p.stain > 0).sum() == 4000
    assert p.info['stain']['seed'] == 9 and p.folder is None
    assert count_components(p.mesh, p.stain > 0) >= 1


def test_bad_parts_config(tmp_path):
    cfg = tmp_path / 'parts.yaml'
    cfg.write_text('parts:\n  blob:\n    generator: torus\n    max_face_area: 1.0e-4\n'
                   '    stain: {n_faces: 10, seed: 1}\n'
                   '  box:\n    generator: sine\n    params: {size: -2}\n'
                   '    max_face_area: 1.0e-4\n    stain: {n_faces: 10, seed: 1}\n')
    with pytest.raises(ValueError, match=r"parts\]\[blob\]: field 'generator': value 'torus' not "
                                         'one of'):
        build_part('blob', cfg)
    with pytest.raises(ValueError, match=r'\[box\]: box: size must be a positive number, got -2'):
        build_part('box', cfg)


def test_node_part_mesh_takes_the_first_source_set(tmp_path):
    built = build_part('schwefel').mesh
    assert_array_equal(node_part_mesh(part='schwefel').faces, built.faces)
    prepared = prepare_part('schwefel', out=tmp_path)
    from_folder = node_part_mesh(str(prepared.folder), 'ignored.ply', 'sine')
    assert_array_equal(from_folder.faces, built.faces)
    assert from_folder.name == prepared.folder.name
    path = tmp_path / 'part.ply'
    save_mesh(built, path)
    assert_array_equal(node_part_mesh('', str(path), 'sine').faces, built.faces)
    with pytest.raises(MeshError, match='nothing.ply'):
        node_part_mesh('', str(tmp_path / 'nothing.ply'))
    assert node_part_mesh().n_faces == build_part(demo_part_name()).mesh.n_faces
