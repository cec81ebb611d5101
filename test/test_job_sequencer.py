"""The job sequencer on a fake cell: the order of the loop, its stop criteria, its state file and
resuming after a crash with no pass done twice and none skipped."""
import json

import pytest

from cleaning_cell.core.job.sequencer import (
    JobError,
    JobSequencer,
    JobSettings,
    JobStore,
    PlanSummary,
    Seen,
)


class CrashError(Exception):
    """Stands for the coordinator process dying."""


class FakeCell:
    """Stain area halves with every pass; a plan of two setups (2 passes, 1 pass)."""

    def __init__(self, area=10e-4, crash_at=None, refuse_observation_at=None, uncoverable=False):
        self.area = area
        self.calls = []
        self.crash_at = crash_at
        self.refuse_at = refuse_observation_at
        self.uncoverable = uncoverable
        self.n_obs = 0

    def park(self, rid, view=0):
        self.calls.append('park')
        return [{'kind': 'park', 'outcome': 'succeeded', 'reason': ''}]

    def observe(self):
        self.calls.append('observe')
        self.n_obs += 1
        if self.refuse_at is not None and self.n_obs == self.refuse_at:
            raise JobError('poor fit: a different part in view?')
        n = int(round(self.area / 1e-5))
        return Seen(n, self.area if n else 0.0, 0.1, [[1.0, 0, 0, 0], [0, 1.0, 0, 0],
                                                      [0, 0, 1.0, 0], [0, 0, 0, 1.0]])

    def plan(self, executed):
        self.calls.append(('plan', tuple(executed)))
        if self.uncoverable:
            return PlanSummary([], [], uncoverable=12, uncoverable_area_m2=1e-4, summary='none')
        return PlanSummary([2, 1], [30, 10], summary='2 setups')

    def present(self, k, rid):
        self.calls.append(('present', k))
        return [{'kind': 'holder', 'outcome': 'succeeded', 'reason': ''}]

    def run_pass(self, k, i, rid):
        self.calls.append(('pass', k, i))
        if self.crash_at is not None and self.calls.count(('pass', k, i)) == 1 \
                and (k, i) == self.crash_at:
            self.crash_at = None
            raise CrashError()
        self.area *= 0.5 if k == 0 else 0.2
        return {'setup_index': k, 'pass_number': i, 'outcome': 'succeeded', 'reason': '',
                'contact_time': 1.0, 'commands': []}


def run(cell, tmp_path=None, **settings):
    store = JobStore(tmp_path) if tmp_path is not None else None
    seq = JobSequencer(cell, JobSettings('fake', **settings), store, log=lambda s: None)
    return seq.run()


def test_the_loop_observes_plans_presents_and_cleans_until_clean():
    cell = FakeCell(area=1e-3)
    state = run(cell, rounds=5)
    assert state['finished'] and state['clean']
    assert state['end_reason'].startswith('clean')
    assert cell.calls[:8] == ['park', 'observe', ('plan', ()), ('present', 0), ('pass', 0, 1),
                              ('pass', 0, 2), ('present', 1), ('pass', 1, 1)]
    # round 2 is told which setups were executed (the holder still holds the last one)
    assert cell.calls[8:11] == ['park', 'observe', ('plan', (0, 1))]
    assert [(p['round'], p['setup_index'], p['pass_number']) for p in state['passes']][:3] == \
        [(0, 0, 1), (0, 0, 2), (0, 1, 1)]


def test_round_budget_ends_the_job_not_clean_with_the_reason():
    state = run(FakeCell(area=1.0), rounds=1)
    assert state['finished'] and not state['clean']
    assert 'round budget spent (1 rounds)' in state['end_reason']
    assert len(state['observations']) == 2 and len(state['passes']) == 3


def test_every_patch_uncoverable_ends_the_job():
    state = run(FakeCell(uncoverable=True))
    assert not state['clean']
    assert state['end_reason'] == ('every remaining patch is uncoverable (12 patches, '
                                   '1.00 cm^2)')


def test_a_refused_observation_ends_the_job_with_the_reason():
    state = run(FakeCell(area=1.0, refuse_observation_at=2), rounds=3)
    assert not state['clean']
    assert state['end_reason'] == ('observation refused (view 0): poor fit: a different part in '
                                  'view?')


def test_state_is_saved_and_a_crash_resumes_with_nothing_lost(tmp_path):
    cell = FakeCell(area=1e-4, crash_at=(0, 2))
    with pytest.raises(CrashError):
        run(cell, tmp_path, rounds=5)
    saved = json.loads((tmp_path / 'state.json').read_text())
    assert saved['phase'] == 'execute' and saved['todo'] == [[0, 2], [1, 1]]
    assert [(p['setup_index'], p['pass_number']) for p in saved['passes']] == [(0, 1)]
    cell.calls.clear()
    state = run(cell, tmp_path, rounds=5)            # the coordinator restarted
    assert state['restarts'] == 1 and state['clean']
    # it re-observes first, then goes on with the pass that was running: no re-plan
    assert cell.calls[:3] == ['park', 'observe', ('pass', 0, 2)]
    assert state['observations'][1]['resumed'] is True
    done = [(p['round'], p['setup_index'], p['pass_number']) for p in state['passes']]
    assert done[:3] == [(0, 0, 1), (0, 0, 2), (0, 1, 1)]
    assert len(done) == len(set(done))                # no pass done twice


def test_a_finished_job_is_not_run_again_and_a_corrupt_state_is_named(tmp_path):
    run(FakeCell(area=1e-4), tmp_path, rounds=5)
    cell = FakeCell(area=1e-4)
    state = run(cell, tmp_path, rounds=5)
    assert state['finished'] and cell.calls == []
    (tmp_path / 'state.json').write_text('{not json')
    with pytest.raises(JobError, match='state.json: not a readable job state'):
        run(FakeCell(), tmp_path)


def test_status_is_reported_at_every_step():
    seen = []
    seq = JobSequencer(FakeCell(area=1e-4), JobSettings('fake', rounds=5), None,
                       on_status=seen.append, log=lambda s: None)
    seq.run()
    phases = [s['phase'] for s in seen]
    assert phases[:5] == ['parking', 'observing', 'planning', 'presenting', 'cleaning']
    cleaning = [s for s in seen if s['phase'] == 'cleaning']
    assert cleaning[0]['setup'] == '1/2' and cleaning[0]['pass'] == 1
    assert cleaning[2]['setup'] == '2/2' and cleaning[2]['passes_left'] == 1
    assert seen[-1]['end_reason'].startswith('clean')


def test_every_observation_shows_the_part_in_each_view():
    class ViewCell(FakeCell):
        def park(self, rid, view=0):
            self.calls.append(('park', view, rid.split('-', 1)[1]))
            return []

    cell = ViewCell(area=1e-3)
    state = run(cell, rounds=5, views=2)
    assert cell.calls[:5] == [('park', 0, 'o0-park0'), 'observe', ('park', 1, 'o0-park1'),
                              'observe', ('plan', ())]
    assert [v['view'] for v in state['observations'][0]['views']] == [0, 1]
