"""A user's own mesh runs the main job (issue 17): `run_job.sh --mesh FILE --scale S` prepares
an STL written in millimetres with prepare_part's checks and runs the graph on it, every node
loading the prepared folder."""
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cleaning_cell.core.geometry.mesh import PartMesh, save_mesh

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.graph, pytest.mark.slow]


def skew_dome_mm(a: float = 150.0, b: float = 110.0, h: float = 75.0, skew: float = 0.2,
                 rings: int = 24, sectors: int = 72) -> PartMesh:
    """An open dome z = h (1 - r^2)(1 + skew x / a), in millimetres, normals up and out; the
    skew keeps its yaw observable to ICP."""
    verts = [[0.0, 0.0, h]]
    for i in range(1, rings + 1):
        r = i / rings
        for j in range(sectors):
            t = 2 * np.pi * j / sectors
            x, y = a * r * np.cos(t), b * r * np.sin(t)
            verts.append([x, y, h * (1 - r * r) * (1 + skew * x / a)])

    def ring(i: int, j: int) -> int:
        return 1 + (i - 1) * sectors + j % sectors
    faces = [[0, ring(1, j), ring(1, j + 1)] for j in range(sectors)]
    for i in range(1, rings):
        for j in range(sectors):
            p, q, r_, s = ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1)
            faces += [[p, r_, s], [p, s, q]]
    return PartMesh(np.array(verts), np.array(faces), 'skew_dome')


def test_run_job_on_a_users_stl_in_millimetres(tmp_path):
    stl = tmp_path / 'skew_dome.stl'
    save_mesh(skew_dome_mm(), stl)
    out = tmp_path / 'report'
    res = subprocess.run(['bash', 'scripts/run_job.sh', '--mesh', str(stl), '--scale', '0.001',
                          '--rounds', '1', '--out', str(out), '--timeout', '600'], cwd=ROOT,
                         capture_output=True, text=True, timeout=900)
    log = res.stdout + res.stderr
    assert res.returncode in (0, 1), log[-4000:]         # clean, or stopped with the reason
    assert 'skew_dome: the cell holds it; the cleaning arm reaches' in res.stderr
    folder = out / 'part' / 'skew_dome'
    assert {'mesh.ply', 'stain.npy', 'part.json'} <= {p.name for p in folder.iterdir()}
    info = json.loads((folder / 'part.json').read_text())
    assert info['source']['scale'] == 0.001
    assert np.allclose(np.ptp(np.array(info['bounds']), axis=0)[:2], [0.3, 0.22], atol=1e-3)
    for name in ('sim_driver', 'perception', 'setup_planner', 'trajectory_generator'):
        text = (out / 'logs' / f'{name}.log').read_text()
        assert 'Traceback' not in text, (name, text[-2000:])
    assert "part 'skew_dome'" in (out / 'logs' / 'setup_planner.log').read_text()
    assert (out / 'summary.json').is_file(), log[-4000:]
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['part'] == 'skew_dome'
    assert summary['true_stained_area_removed_fraction'] > 0.5, summary
    assert (out / 'report.md').read_text().startswith('# Cleaning job report: skew_dome')
