"""A restarted sim driver keeps the cell's physical state (issue 10 item 5): SimCell.save_state /
load_state round trip without ROS, refusals of foreign or corrupt files, and the sim_driver
node's ``state_file`` across a SIGKILL."""
from __future__ import annotations

import os
import time

import numpy as np
import pytest
from processes import process

from cleaning_cell.configured import sim_cell_from_passes
from cleaning_cell.core.geometry.surfaces import make_surface
from cleaning_cell.sim.cell import StateFileError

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

    cell = sim_cell_from_passes(mesh.vertices, mesh.faces, stained(mesh))
    q_c0 = cell.joint_positions('cleaner')
    poses, _ = path_on_part(mesh, cell.part_pose(), np.linspace(0.05, 0.11, 21), 0.0)
    h0 = cell.thickness()
    res = cell.run_contact_path(np.zeros(len(poses)), poses, process(speed=0.03))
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
    fresh = sim_cell_from_passes(mesh.vertices, mesh.faces, stained(mesh))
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
    cell = sim_cell_from_passes(other, mesh.faces, stained(mesh))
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


# ------------------------------------------------------------------ the node across a SIGKILL

@pytest.fixture
def probe():
    rclpy = pytest.importorskip('rclpy')
    import sys  # noqa: PLC0415
    from pathlib import Path  # noqa: PLC0415

    sys.path.insert(0, str(Path(__file__).resolve().parent / 'contract'))
    from driver_probe import Probe  # noqa: PLC0415

    rclpy.init()
    p = Probe()
    from sensor_msgs.msg import PointCloud2  # noqa: PLC0415

    from cleaning_cell.qos import LATCHED  # noqa: PLC0415

    p.stains = []
    p.node.create_subscription(PointCloud2, 'ground_truth/stain', p.stains.append, LATCHED)
    yield p
    p.node.destroy_node()
    rclpy.try_shutdown()


def start_driver(state_file):
    from graph_utils import NodeProcess  # noqa: PLC0415

    return NodeProcess('cleaning_cell.nodes.sim_driver',
                       ['--ros-args', '-p', f'state_file:={state_file}']).start()


def forget(probe):
    probe.joint_states = dict.fromkeys(probe.joint_states)
    probe.part_pose = None
    probe.stains.clear()


def thickness(probe):
    from cleaning_cell import conversions as cv  # noqa: PLC0415

    probe.wait(lambda: probe.stains, 30, 'ground_truth/stain')
    return cv.fields_from_pointcloud2(probe.stains[-1])['thickness'].astype(float)


@pytest.mark.graph
def test_driver_restarted_after_sigkill_keeps_paint_and_joints(probe, tmp_path):
    import signal  # noqa: PLC0415

    from cleaning_cell import conversions as cv  # noqa: PLC0415
    from cleaning_cell.configured import build_part, demo_part_name  # noqa: PLC0415

    # a used cell of the driver's part, without ROS: half its paint gone, the holder turned
    state = tmp_path / 'cell_state.npz'
    part = build_part(demo_part_name())
    with sim_cell_from_passes(part.mesh.vertices, part.mesh.faces, part.stain) as cell:
        painted = np.flatnonzero(cell.stain.thickness > 0)
        assert painted.size > 10
        cell.stain.thickness[painted[::2]] *= 0.25
        q = cell.joint_positions('holder')
        q[6] += 0.2 if q[6] < 2.5 else -0.2
        cell.set_joints('holder', q)
        cell.save_state(state)
        h_used = cell.thickness()
        q_used = {a: cell.joint_positions(a) for a in ('holder', 'cleaner')}
    drv = start_driver(state)
    try:
        np.testing.assert_allclose(thickness(probe), h_used, rtol=1e-6)   # float32 on DDS
        for arm, qa in q_used.items():
            np.testing.assert_allclose(probe.settle(arm), qa, atol=1e-6, err_msg=arm)
        assert f'state restored from {state}' in drv.output()
        names = probe.names('holder')
        q = q_used['holder'].copy()
        q[5] += 0.15 if q[5] < 1.5 else -0.15
        res = probe.send_trajectory('holder', names, [1.0], [q])
        assert res['outcome'] == 'succeeded', res
        before = {a: probe.settle(a) for a in ('holder', 'cleaner')}
        np.testing.assert_allclose(before['holder'], q, atol=1e-3)
        probe.status = None
        probe.wait(lambda: probe.status is not None, 10, 'driver/status')
        write = float(cv.values_from_diagnostic(probe.status.status[0])['state_write_time'])
        print(f'state file write in the driver: {write * 1000:.1f} ms')
        assert 0.0 < write < 0.5
    finally:
        os.killpg(drv.proc.pid, signal.SIGKILL)               # no shutdown, no last write
        drv.proc.wait(10)
    forget(probe)
    drv = start_driver(state)
    try:
        for arm, qa in before.items():
            np.testing.assert_allclose(probe.settle(arm), qa, atol=1e-6, err_msg=arm)
        np.testing.assert_allclose(thickness(probe), h_used, rtol=1e-6)
        assert f'state restored from {state}' in drv.output()
    finally:
        assert drv.stop() == 0, drv.output()[-3000:]


@pytest.mark.graph
def test_missing_state_file_is_written_at_start(probe, tmp_path):
    state = tmp_path / 'new_state.npz'
    drv = start_driver(state)
    try:
        probe.positions('holder')
        assert state.exists()
        assert f'no state file {state}' in drv.output()
    finally:
        assert drv.stop() == 0, drv.output()[-3000:]


@pytest.mark.graph
def test_driver_refuses_a_corrupt_state_file(tmp_path):
    import subprocess  # noqa: PLC0415
    import sys  # noqa: PLC0415

    from graph_utils import ROOT  # noqa: PLC0415

    bad = tmp_path / 'bad.npz'
    bad.write_bytes(b'not an npz file')
    run = subprocess.run([sys.executable, '-m', 'cleaning_cell.nodes.sim_driver', '--ros-args',
                          '-p', f'state_file:={bad}'], capture_output=True, text=True,
                         timeout=120, cwd=str(ROOT), env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert run.returncode == 2, run.stderr
    assert f'sim_driver: state file {bad}: not a readable .npz state file' in run.stderr
    assert 'Traceback' not in run.stderr
    assert bad.read_bytes() == b'not an npz file'              # left as it was
