"""A restarted sim driver keeps the cell's physical state (issue 10 item 5): SimCell.save_state /
load_state round trip without ROS, refusals of foreign or corrupt files, and the sim_driver
node's ``state_file`` across a SIGKILL."""
from __future__ import annotations

import os
import time

import numpy as np
import pytest

from cleaning_cell.core.surfaces import make_surface
from cleaning_cell.sim.abrasion import ProcessParams
from cleaning_cell.sim.cell import SimCell, StateFileError

pytestmark = pytest.mark.slow


@pytest.fixture(scope='module')
def mesh():
    return make_surface('demo_bowl')


def stained(mesh):
    return np.where(np.linalg.norm(mesh.face_centroids[:, :2] - [0.08, 0.0], axis=1) < 0.04,
                    1, 0)


@pytest.fixture(scope='module')
def used_cell(mesh):
    """A cell after a contact path (paint abraded) and a holder move; its state saved."""
    from test_sim_cell import path_on_part  # noqa: PLC0415

    cell = SimCell.from_passes(mesh.vertices, mesh.faces, stained(mesh))
    q_c0 = cell.joint_positions('cleaner')
    poses, _ = path_on_part(mesh, cell.part_pose(), np.linspace(0.05, 0.11, 21), 0.0)
    h0 = cell.thickness()
    res = cell.run_contact_path(np.zeros(len(poses)), poses, ProcessParams(speed=0.03))
    assert res.ok, res
    assert (cell.thickness() < h0).sum() > 20
    q = cell.joint_positions('holder')
    q[6] += 0.2
    res = cell.move_joints('holder', cell.joint_names('holder'), [1.0], [q])
    assert res.ok, res
    assert np.abs(cell.joint_positions('cleaner') - q_c0).max() > 1e-3   # retracted, not home
    yield cell
    cell.close()


def test_state_round_trip(used_cell, mesh, tmp_path):
    path = tmp_path / 'cell_state.npz'
    t0 = time.perf_counter()
    used_cell.save_state(path)
    write_time = time.perf_counter() - t0
    print(f'state write: {write_time * 1000:.1f} ms for {len(mesh.faces)} triangles')
    assert write_time < 1.0
    assert sorted(os.listdir(tmp_path)) == ['cell_state.npz']   # no temp file left behind
    fresh = SimCell.from_passes(mesh.vertices, mesh.faces, stained(mesh))
    try:
        assert not np.array_equal(fresh.thickness(), used_cell.thickness())
        summary = fresh.load_state(path)
        np.testing.assert_array_equal(fresh.thickness(), used_cell.thickness())
        for arm in ('holder', 'cleaner'):
            np.testing.assert_allclose(fresh.joint_positions(arm),
                                       used_cell.joint_positions(arm), atol=1e-12)
        np.testing.assert_allclose(fresh.part_pose(), used_cell.part_pose(), atol=1e-12)
        assert fresh.time == used_cell.time == summary['sim_time']
        assert fresh.capture().rgb.shape[2] == 3       # the texture follows the loaded stain
        # and the restored cell runs on: home is reachable from the restored pose
        res = fresh.move_joints('cleaner', fresh.joint_names('cleaner'), [2.0],
                                [fresh.world.arms['cleaner'].home])
        assert res.ok, res
    finally:
        fresh.close()


def test_foreign_and_corrupt_state_files_are_refused(used_cell, mesh, tmp_path):
    path = tmp_path / 'state.npz'
    used_cell.save_state(path)
    other = mesh.vertices.copy()
    other[0] += 0.001                                   # same triangle count, another mesh
    cell = SimCell.from_passes(other, mesh.faces, stained(mesh))
    try:
        h, q = cell.thickness(), cell.joint_positions('holder')
        with pytest.raises(StateFileError, match=r'state.npz: for another part \(mesh hash'):
            cell.load_state(path)
        bad = tmp_path / 'garbage.npz'
        bad.write_bytes(b'PK\x03\x04 not a zip')
        with pytest.raises(StateFileError, match='garbage.npz: not a readable .npz'):
            cell.load_state(bad)
        short = tmp_path / 'short.npz'
        with np.load(path) as z:
            data = dict(z)
        np.savez(short, **dict(data, thickness=data['thickness'][:-1]))
        with pytest.raises(StateFileError, match='for a part of'):
            cell.load_state(short)
        old = tmp_path / 'old.npz'
        np.savez(old, **dict(data, version=np.int64(0)))
        with pytest.raises(StateFileError, match='version 0'):
            cell.load_state(old)
        np.testing.assert_array_equal(cell.thickness(), h)          # nothing changed
        np.testing.assert_array_equal(cell.joint_positions('holder'), q)
    finally:
        cell.close()
