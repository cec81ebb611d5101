"""The built-in demo parts of config/parts.yaml: the multi-setup demo bowl (the main job's
default), its 3-setup splatter and rim variants, its single-setup variant and two more
cell-sized parts, planned by the cell's setup planner with config/planner.yaml defaults (as the
job does)."""
from __future__ import annotations

import time

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from cleaning_cell.config import load_config
from cleaning_cell.configured import build_part, demo_part_name, setup_planner
from cleaning_cell.core.geometry.mesh import validate_mesh
from cleaning_cell.core.geometry.stain import generate_stain, generate_stain_blobs, stain_stats
from cleaning_cell.core.setups.setup_planning import part_from_stain

MULTI, SPLATTER, SINGLE, RIM = ('demo_bowl', 'demo_bowl_splatter', 'demo_bowl_single',
                                'demo_bowl_rim')
NEW = ('saddle_panel', 'elliptic_dome')


@pytest.fixture(scope='module')
def parts():
    return {}


def get(parts, name):
    if name not in parts:
        parts[name] = build_part(name)
    return parts[name]


def plan(prepared):
    planner = setup_planner(
        load_config('planner.yaml').section('setup_planner.ros__parameters'),
        load_config('cell.yaml'))
    t0 = time.perf_counter()
    result = planner.plan(part_from_stain(prepared.mesh, prepared.stain))
    return planner, result, time.perf_counter() - t0


def test_the_job_runs_the_three_setup_rim_demo():
    assert demo_part_name() == RIM


def test_multi_demo_stain_size_passes_and_seed(parts):
    p = get(parts, MULTI)
    st = load_config('parts.yaml').section(f'parts.{MULTI}.stain')
    assert (st.get('n_faces'), st.get('n_blobs'), st.get('max_passes'), st.get('seed')) == \
        (1000, 20, 3, 0)
    stats = stain_stats(p.mesh, p.stain)
    assert stats['n_faces'] == 1000
    assert set(stats['faces_per_pass']) == {1, 2, 3}
    inner = build_part(SINGLE).mesh.n_faces
    stained = np.flatnonzero(p.stain)
    assert 0.2 < (stained < inner).mean() < 0.8         # inside and outside
    assert_array_equal(generate_stain(p.mesh, 1000, 0, 20, 3), p.stain)   # its seed
    assert load_config('parts.yaml').get_int(f'parts.{MULTI}.observation_views') == 4


def test_splatter_stain_size_passes_and_seed(parts):
    p = get(parts, SPLATTER)
    st = load_config('parts.yaml').section(f'parts.{SPLATTER}.stain')
    assert (st.get('n_faces'), st.get('n_blobs'), st.get('max_passes'), st.get('seed')) == \
        (1000, 300, 3, 3)
    stats = stain_stats(p.mesh, p.stain)
    assert stats['n_faces'] == 1000
    assert stats['n_components'] >= 250                  # a splatter of spots, not blobs
    again = generate_stain(p.mesh, 1000, 3, 300, 3)      # deterministic for its seed
    assert_array_equal(again, p.stain)
    assert (generate_stain(p.mesh, 1000, 4, 300, 3) != p.stain).any()


def test_multi_demo_inside_is_the_single_bowl(parts):
    shell, single = get(parts, MULTI).mesh, get(parts, SINGLE).mesh
    assert_array_equal(shell.faces[:single.n_faces], single.faces)
    assert_array_equal(shell.vertices[:single.n_vertices], single.vertices)
    assert (shell.edge_face_counts == 2).all()
    assert shell.face_areas.max() <= 1e-5


def test_rim_variant_places_its_spots_where_they_say(parts):
    p = get(parts, RIM)
    assert_array_equal(p.mesh.faces, get(parts, MULTI).mesh.faces)     # the same shell
    centres = np.asarray(load_config('parts.yaml').get(f'parts.{RIM}.stain.centres'), float)
    assert centres.shape == (20, 3)
    _, blob = generate_stain_blobs(p.mesh, 1000, 0, 20, 3, centres)
    assert_array_equal(blob >= 0, p.stain > 0)
    for k, c in enumerate(centres):        # blob k holds the face nearest its centre
        nearest = int(np.argmin(np.linalg.norm(p.mesh.face_centroids - c, axis=1)))
        assert blob[nearest] == k
    assert (np.bincount(blob[blob >= 0]) == 50).all()      # placed spots: one size
    assert p.info['stain']['centres'] == centres.tolist()


def test_single_variant_is_todays_demo_bowl(parts):
    p = get(parts, SINGLE)
    assert p.mesh.n_faces == 15728
    assert_array_equal(p.stain, generate_stain(p.mesh, 1000, 1, 3, 3))


@pytest.mark.parametrize('name', NEW)
def test_new_parts_build_validate_and_fit_the_cell(parts, name):
    p = get(parts, name)
    validate_mesh(p.mesh, name)
    size = p.mesh.bounds[1] - p.mesh.bounds[0]
    assert 0.3 <= size[:2].max() <= 0.45 and size[2] < 0.15
    assert p.mesh.face_areas.max() <= 1e-5
    n = int((p.stain > 0).sum())
    assert 300 <= n <= 1000 and set(np.unique(p.stain[p.stain > 0])) == {1, 2, 3}


@pytest.mark.slow
@pytest.mark.parametrize('name,at_least', [(MULTI, 2), (SPLATTER, 3), (RIM, 3)])
def test_shell_demos_need_several_setups_the_holder_can_present(parts, name, at_least):
    planner, result, seconds = plan(get(parts, name))
    assert result.n_setups >= at_least, result.summary()
    assert result.uncoverable.size == 0 and result.proved, result.summary()
    assert seconds < 60.0
    for pose in result.poses:
        assert planner.holder_ok(pose)
    assert (result.assignment >= 0).all()


@pytest.mark.slow
@pytest.mark.parametrize('name,setups', [(SINGLE, 1), *((n, None) for n in NEW)])
def test_other_parts_plan_with_nothing_unreachable(parts, name, setups):
    _, result, _ = plan(get(parts, name))
    assert result.uncoverable.size == 0, result.summary()
    if setups is not None:
        assert result.n_setups == setups, result.summary()
