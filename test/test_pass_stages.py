"""Pass planning as a chain of stages named in trajectory.yaml ``pipeline``
(core/paths/pass_stages.py): the default chain plans exactly what the fixed sequence planned
before it (figures recorded from that code), each stage can be left out or replaced by the
no-op, and a bad name is refused naming file, field and value."""
import dataclasses

import numpy as np
import pytest

from cleaning_cell.config import Config, ConfigError, load_config
from cleaning_cell.configured import load_robot, pass_planner, settings_from_config, stain_for
from cleaning_cell.core.geometry.surfaces import make_surface
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.paths.pass_sets import pass_patch_sets
from cleaning_cell.core.paths.pass_stages import DEFAULT_PIPELINE, STAGES, make_pipeline

T_BOWL = make_transform((0.0, -0.05, 0.25))


@pytest.fixture(scope='module')
def bowl():
    mesh = make_surface('demo_bowl')
    stain = stain_for('demo_bowl', mesh)
    ids = np.flatnonzero(stain > 0)
    return mesh, pass_patch_sets(ids, stain[ids])[1], load_robot('cleaner')     # pass 2


def plan(bowl, pipeline):
    mesh, target, cleaner = bowl
    settings = dataclasses.replace(settings_from_config(), pipeline=tuple(pipeline))
    return pass_planner(mesh, cleaner, settings).plan_pass(T_BOWL, target, 2, holder=None)


def test_the_default_chain_is_the_files_and_plans_as_the_fixed_sequence_did(bowl):
    assert settings_from_config().pipeline == DEFAULT_PIPELINE
    p = plan(bowl, DEFAULT_PIPELINE)
    # recorded from the planner before the stages (commit 3b820e0): same segments, same path
    assert p.n_segments == 20 and len(p.motions) == 41
    assert sum(m.length for m in p.contacts) == 0.8446945033752509
    assert int((p.coverage.visits[bowl[1]] > 0).sum()) == 444 == bowl[1].size
    assert p.execution_time == 95.9347062965924
    assert p.notes == ['touch-up (cross): 1 segment(s) over 16 uncovered patches']
    kinds = [m.kind for m in p.motions]
    assert kinds[0] == 'approach' and kinds[-1] == 'retreat'
    assert kinds[1:-1] == ['contact', 'transit'] * 19 + ['contact']


def test_stages_left_out_or_replaced_by_the_no_op(bowl):
    # without the touch-up the dabs close the gap instead
    dabs = plan(bowl, ['raster', 'none', 'dabs', 'repositioning'])
    assert dabs.n_segments == 20
    assert dabs.notes == ['touch-up: 1 dab(s) over 16 uncovered patches']
    raster_only = plan(bowl, ['raster', 'none', 'none', 'repositioning'])
    assert raster_only.n_segments == 19            # the touch-up's segment is missing
    assert raster_only.notes == [f'coverage {raster_only.coverage.coverage:.4f} below 0.99']
    contacts_only = plan(bowl, ['raster', 'touch_up', 'dabs'])
    assert contacts_only.motions == []               # nothing repositioned
    nothing = plan(bowl, ['none'])
    assert nothing.contacts == [] and nothing.coverage.coverage == 0.0
    assert 'no contact segment: nothing of the pass is reachable' in nothing.notes


def test_a_stage_can_be_swapped_by_name(bowl, monkeypatch):
    seen = []

    class Probe:
        def run(self, planner, draft):
            seen.append((draft.ids.size, len(draft.contacts)))

    monkeypatch.setitem(STAGES, 'probe', Probe)
    plan(bowl, ['raster', 'probe', 'repositioning'])
    assert seen == [(444, 19)]


def test_bad_pipelines_are_refused_naming_the_field():
    traj = load_config('trajectory.yaml')
    for bad in (['raster', 'polish'], [], 'raster', None):
        data = dict(traj.data, pipeline=bad)
        with pytest.raises(ConfigError, match=r"mine.yaml: field 'pipeline': must be a list of "
                                              r"pass stages .*got"):
            settings_from_config(Config(data, 'mine.yaml'), load_config('cell.yaml'))
    with pytest.raises(ValueError, match=r"unknown pass stage\(s\) \['polish'\]"):
        make_pipeline(['polish'])


def test_touch_ups_and_dabs_run_when_the_raster_planned_nothing(bowl):
    # a pass whose patches are all too small for a raster line (min_segment_length) gets no
    # raster contact; its touch-ups and dabs start from the arm's start (they used to need a
    # raster contact first: 'nothing of the pass is reachable', and the job lost a round: the
    # rim demo's last round, 10 rim triangles, so). The raster left out stands for it here.
    mesh, target, cleaner = bowl
    picks = target[::40]
    settings = settings_from_config()
    no_raster = dataclasses.replace(settings, pipeline=('none', 'touch_up', 'dabs',
                                                        'repositioning'))
    p = pass_planner(mesh, cleaner, no_raster).plan_pass(T_BOWL, picks, 1, holder=None)
    assert p.contacts and p.coverage.coverage >= 0.99, p.notes
    assert p.notes[0].startswith('touch-up (cross): ') and p.notes[0].endswith(
        f' over {picks.size} uncovered patches'), p.notes
    only_dabs = dataclasses.replace(settings, pipeline=('none', 'none', 'dabs',
                                                        'repositioning'))
    d = pass_planner(mesh, cleaner, only_dabs).plan_pass(T_BOWL, picks, 1, holder=None)
    assert d.contacts and all(m.segment.is_dab for m in d.contacts), d.notes
    assert d.notes[0] == f'touch-up: {len(d.contacts)} dab(s) over {picks.size} uncovered ' \
        'patches', d.notes
