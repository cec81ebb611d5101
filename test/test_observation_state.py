"""The observer's memory on disk (perception's ``state_file``): what the next observation needs
from the earlier ones survives a save and a load into a fresh observer; a file written for
another part is refused naming the file. ROS-free."""
import numpy as np
import pytest
from meshes import flat_grid

from cleaning_cell.config import load_config
from cleaning_cell.core.perception.observation import ObserverStateError
from cleaning_cell.core.perception.stain_segmentation import Segmentation
from cleaning_cell.settings.perception import stain_observer


def observer(mesh):
    return stain_observer(mesh, load_config('perception.yaml'),
                                     load_config('cell.yaml'))


def test_memory_survives_save_and_load(tmp_path):
    mesh = flat_grid()
    a = observer(mesh)
    rng = np.random.default_rng(3)
    a.passes = rng.integers(0, 4, mesh.n_faces).astype(np.int64)
    a.observed = rng.random(mesh.n_faces) > 0.3
    a.palette = Segmentation(np.zeros((4, 4), np.int16),
                             np.array([[200.0, 190, 180], [150, 90, 60], [90, 50, 30],
                                       [40, 20, 10]]), np.arange(4), np.array([10, 5, 3, 2]))
    path = tmp_path / 'sub' / 'perception_state.npz'
    a.save_state(str(path), 'grid')
    assert path.is_file() and not list(path.parent.glob('.observer.*'))   # no temp file left
    b = observer(mesh)
    assert b.passes is None and b.palette is None
    b.load_state(str(path), 'grid')
    assert b.passes.dtype == np.int64 and np.array_equal(b.passes, a.passes)
    assert np.array_equal(b.observed, a.observed) and b.observed.dtype == bool
    assert np.array_equal(b.palette.centres, a.palette.centres)
    assert np.array_equal(b.palette.passes, a.palette.passes)
    assert np.array_equal(b.palette.counts, a.palette.counts)


def test_nothing_observed_yet_round_trips(tmp_path):
    mesh = flat_grid()
    path = tmp_path / 'state.npz'
    observer(mesh).save_state(str(path), 'grid')
    b = observer(mesh)
    b.load_state(str(path), 'grid')
    assert b.passes is None and b.palette is None and not b.observed.any()


def test_another_part_or_a_broken_file_is_refused_naming_the_file(tmp_path):
    path = tmp_path / 'perception_state.npz'
    a = observer(flat_grid())
    a.passes = np.ones(a.mesh.n_faces, np.int64)
    a.save_state(str(path), 'grid')
    b = observer(flat_grid())
    with pytest.raises(ObserverStateError, match=f"{path}: written for part 'grid'"):
        b.load_state(str(path), 'other')
    c = observer(flat_grid(10, 10))                     # same name, other triangle count
    with pytest.raises(ObserverStateError, match=str(path)):
        c.load_state(str(path), 'grid')
    assert c.passes is None                             # unchanged
    path.write_bytes(b'not an npz')
    with pytest.raises(ObserverStateError, match='not a readable observer state'):
        b.load_state(str(path), 'grid')
