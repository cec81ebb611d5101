"""The stain memory of triangles out of view (core StainObserver, ROS-free): a stained triangle the
camera does not see at the next observation keeps its count, less one pass for every pass the
tool swept over it since (dead reckoning, `add_swept`); what the camera sees is measured; a
re-sent pass result is not counted twice; the sweeps survive a save and a load."""
import numpy as np
import pytest
from render_scene import blob_stain, facing_pose, make_bowl, render_scene

from cleaning_cell.config import load_config
from cleaning_cell.configured import camera_from_config
from cleaning_cell.core.geometry.transforms import apply, make_transform
from cleaning_cell.settings.perception import stain_observer


@pytest.fixture(scope='module')
def setting():
    mesh = make_bowl()
    camera = camera_from_config()
    T = facing_pose(camera, (0.02, -0.03, 0.47), 15.0, 0.7, 0.3)
    stain = blob_stain(mesh, 5, n_blobs=2, radius=0.03)
    first = render_scene(mesh, T, stain, camera, seed=1)
    # the part cleaned, one stain blob's middle hidden behind a box between it and the camera
    centre = apply(T, mesh.face_centroids[np.argmax(stain)][None])[0]
    eye = camera.T_world_camera[:3, 3]
    box = (make_transform(eye + 0.5 * (centre - eye)), (0.012, 0.012, 0.012))
    clean = np.zeros(mesh.n_faces, np.int8)
    later = render_scene(mesh, T, clean, camera, seed=2, clutter=[box])
    return mesh, T, stain, first, later


def _observer(mesh):
    return stain_observer(mesh, load_config('perception.yaml'), load_config('cell.yaml'))


def _first(mesh, T, first):
    ob = _observer(mesh)
    o1 = ob.observe(first.rgb, first.cloud, prior=T)
    assert o1.first and (o1.passes > 0).sum() > 50
    return ob, o1


def test_out_of_view_stain_is_counted_down_by_the_passes_swept_over_it(setting):
    mesh, T, stain, first, later = setting
    # without sweeps: the hidden stained triangles keep their counts (nothing seen of them)
    ob, o1 = _first(mesh, T, first)
    o2 = ob.observe(later.rgb, later.cloud, prior=T)
    hidden = (o1.passes > 0) & ~o2.frame.estimate.observed
    assert hidden.sum() >= 5, hidden.sum()
    assert np.array_equal(o2.passes[hidden], o1.passes[hidden]) and o2.reckoned == 0
    assert not (o2.passes[o2.frame.estimate.observed] > 0).any()       # seen clean: clean
    # one pass swept over everything stained: each hidden triangle loses one level
    ob, o1 = _first(mesh, T, first)
    swept = np.flatnonzero(o1.passes > 0)
    assert ob.add_swept(swept, 'r1') and not ob.add_swept(swept, 'r1')   # re-sent: once
    o2 = ob.observe(later.rgb, later.cloud, prior=T)
    hidden = (o1.passes > 0) & ~o2.frame.estimate.observed
    assert np.array_equal(o2.passes[hidden], o1.passes[hidden] - 1)
    assert o2.reckoned == int(hidden.sum()) and not ob.swept.any()      # reset after use
    # as many passes as the deepest level: nothing is left, the part is clean
    ob, o1 = _first(mesh, T, first)
    for k in range(int(o1.passes.max())):
        ob.add_swept(swept, f'p{k}')
    o2 = ob.observe(later.rgb, later.cloud, prior=T)
    assert not (o2.passes > 0).any() and o2.stained_area == 0.0


def test_a_sweep_only_touches_what_it_swept_and_bad_ids_are_refused(setting):
    mesh, T, stain, first, later = setting
    ob, o1 = _first(mesh, T, first)
    with pytest.raises(ValueError, match=rf'swept triangle ids must be in \[0, {mesh.n_faces}\)'
                                         rf', got {mesh.n_faces}'):
        ob.add_swept([0, mesh.n_faces])
    assert not ob.swept.any()
    ob.add_swept(np.flatnonzero(o1.passes == 1))          # only the outer rings were swept
    o2 = ob.observe(later.rgb, later.cloud, prior=T)
    hidden = (o1.passes > 0) & ~o2.frame.estimate.observed
    expect = np.where(o1.passes[hidden] == 1, 0, o1.passes[hidden])
    assert np.array_equal(o2.passes[hidden], expect)


def test_sweeps_survive_save_and_load(setting, tmp_path):
    mesh, T, stain, first, later = setting
    ob, _ = _first(mesh, T, first)
    ob.add_swept([3, 4, 4, 7], 'a')
    ob.add_swept([4], 'b')
    path = str(tmp_path / 'state.npz')
    ob.save_state(path, 'bowl')
    other = _observer(mesh)
    other.load_state(path, 'bowl')
    assert other.swept[[3, 4, 7]].tolist() == [1, 2, 1] and other.swept.sum() == 4
    assert other.swept_keys == ['a', 'b'] and not other.add_swept([3], 'b')
