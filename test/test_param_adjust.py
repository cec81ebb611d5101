"""Adjusting the parameters during the job (§X): the learned file carries its campaign; a pass
whose C_p is far off the GP's prediction re-selects the next pass's parameters within the
bounds, one inside the band does not; plain process.yaml: off; the report lists each change;
the sequencer sends the re-selected parameters with the next pass."""
import numpy as np
import pytest

from cleaning_cell.config import load_config
from cleaning_cell.core.job.sequencer import JobSequencer, JobSettings, PlanSummary, Seen
from cleaning_cell.core.params.adjust import pass_c_p
from cleaning_cell.core.params.campaign import Campaign, CampaignSettings
from cleaning_cell.core.params.experiment import ExperimentResult
from cleaning_cell.core.params.report import learned_yaml
from cleaning_cell.core.paths.oscillation import LIMITS, validate_process
from cleaning_cell.report import _adjustment_lines
from cleaning_cell.settings.params import adjuster_from_config, learning_from_config
from cleaning_cell.settings.paths import process_from_config


def _c_p(u):
    """A smooth C_p with its optimum inside the unit cube."""
    return float(np.clip(0.9 - 1.2 * np.sum((np.asarray(u) - 0.6) ** 2), 0.0, 1.0))


@pytest.fixture(scope='module')
def learned_file(tmp_path_factory):
    base = process_from_config(load_config('process.yaml'))
    lc = learning_from_config(load_config('learning.yaml'), base)
    camp = Campaign(None, lc.space, CampaignSettings(n_explore=10, n_exploit=2, seed=3,
                                                     n_candidates=500), lc.stroke, lc.part)

    class Runner:
        def run(self, process):
            x = np.array([getattr(process, n) for n in lc.space.names])
            c = _c_p(lc.space.to_unit(x))
            return ExperimentResult(c, 'succeeded', '', 5.0, 1e-3, 1e-3 * (1 - c))

    camp.run(Runner())
    path = tmp_path_factory.mktemp('learned') / 'learned_process.yaml'
    path.write_text(learned_yaml(camp, camp.learned()))
    return path


def test_plain_process_yaml_turns_adjustment_off():
    ad, note = adjuster_from_config(load_config('process.yaml'))
    assert ad is None and note.startswith('off') and 'no learned campaign' in note


def test_a_pass_far_off_the_prediction_reselects_in_bounds_one_inside_does_not(learned_file):
    cfg = load_config(learned_file)
    ad, note = adjuster_from_config(cfg)
    assert ad is not None and note.startswith('on') and '2 σ' in note
    # the job's starting point is the learned file's process
    assert ad.process() == process_from_config(cfg)
    mean, std = ad.predict()
    n0 = len(ad.campaign.experiments)
    rec = ad.after_pass('round 0 setup 1 pass 1', mean + 0.5 * std)
    assert rec['inside'] and not rec['changed'] and ad.process() == process_from_config(cfg)
    assert len(ad.campaign.experiments) == n0 and not ad.changes
    rec = ad.after_pass('round 0 setup 1 pass 2', max(0.0, mean - 6 * std - 0.3))
    assert rec['changed'] and not rec['inside']
    assert len(ad.campaign.experiments) == n0 + 1
    assert ad.campaign.experiments[-1]['phase'] == 'job'
    assert rec['new'] != rec['old']
    p = ad.process()
    validate_process(p.as_dict(), 'test')                     # the driver would accept it
    assert p.normal_force <= ad.space.force_limit <= cfg.get_float('part.force_limit')
    for s in ad.space.specs:
        assert s.lo <= getattr(p, s.name) <= s.hi
        assert LIMITS[s.name][0] <= getattr(p, s.name) <= LIMITS[s.name][1]
        for t in s.tied:
            assert getattr(p, t) == getattr(p, s.name)
    md = '\n'.join(_adjustment_lines({'adjustment': {'active': True, 'note': note,
                                                     'state': ad.state()}}))
    assert '2 passes checked, 1 changes' in md and 'round 0 setup 1 pass 2' in md
    assert '->' in md and 'inside: kept' in md
    # a resumed job restores the added experiment and the current parameters
    ad2, _ = adjuster_from_config(cfg)
    ad2.restore(ad.state())
    assert ad2.process() == p and len(ad2.campaign.experiments) == n0 + 1


def test_a_band_of_the_file_and_a_disabled_file(tmp_path, learned_file):
    text = learned_file.read_text()
    wide = tmp_path / 'wide.yaml'
    wide.write_text(text.replace('band_sigma: 2.0', 'band_sigma: 50.0'))
    ad, note = adjuster_from_config(load_config(wide))
    assert '50 σ' in note
    mean, std = ad.predict()
    assert not ad.after_pass('p', mean - 10 * std)['changed']
    off = tmp_path / 'off.yaml'
    off.write_text(text.replace('enabled: true', 'enabled: false'))
    assert adjuster_from_config(load_config(off))[0] is None


def test_pass_c_p_counts_the_region_triangles_that_lost_a_layer():
    before = {1: 2, 2: 1, 3: 1, 9: 3}
    after = {1: 1, 3: 1, 9: 3}
    areas = {1: 1.0, 2: 1.0, 3: 2.0, 4: 5.0, 9: 7.0}
    c, a0 = pass_c_p(before, after, [1, 2, 3, 4], areas)
    assert a0 == 4.0 and c == pytest.approx(0.5)
    assert np.isnan(pass_c_p({}, {}, [4], areas)[0])


class AdjustingCell:
    """One setup of two passes; the passes clean nothing (C_p 0: far below any prediction)."""

    def __init__(self):
        self.processes = []
        self.calls = []
        self.n_obs = 0

    def park(self, rid, view=0):
        self.calls.append('park')
        return [{'kind': 'park', 'outcome': 'succeeded', 'reason': ''}]

    def observe(self):
        self.calls.append('observe')
        self.n_obs += 1
        return Seen(3, 3e-5, 0.0, np.eye(4).tolist())

    def plan(self, executed):
        return PlanSummary([2], [3], summary='1 setup')

    def present(self, k, rid):
        self.calls.append(('present', k))
        return [{'kind': 'holder', 'outcome': 'succeeded', 'reason': ''}]

    def run_pass(self, k, i, rid, process=None):
        self.calls.append(('pass', k, i))
        self.processes.append(process)
        return {'setup_index': k, 'pass_number': i, 'outcome': 'succeeded', 'reason': '',
                'contact_time': 2.0, 'commands': []}

    def stain_map(self):
        return {0: 2, 1: 2, 2: 1}, {0: 1e-5, 1: 1e-5, 2: 1e-5}

    def pass_region(self, k, i):
        return np.array([0, 1, 2] if i == 1 else [0, 1])


def test_the_sequencer_sends_the_reselected_parameters_with_the_next_pass(learned_file):
    ad, note = adjuster_from_config(load_config(learned_file))
    first = ad.process().as_dict()
    cell = AdjustingCell()
    seq = JobSequencer(cell, JobSettings('fake', rounds=1), None, log=lambda s: None,
                       adjuster=ad, adjustment_note=note)
    state = seq.run()
    assert cell.processes[0] == first
    assert cell.processes[1] != first                    # re-selected after pass 1
    changes = state['adjustment']['state']['changes']
    assert len(changes) >= 1 and changes[0]['observed_c_p'] == 0.0
    assert len(state['adjustment']['state']['checks']) == 2
    assert cell.processes[1] == {**first, **ad.space.process(
        [changes[0]['new'][n] for n in ad.space.names]).as_dict()}
    # observe after each pass, and the setup presented again before the next one
    assert cell.calls[:9] == ['park', 'observe', ('present', 0), ('pass', 0, 1), 'park',
                              'observe', ('present', 0), ('pass', 0, 2), 'park']
    assert [p['process'] for p in state['passes']] == cell.processes


@pytest.mark.slow
def test_the_in_process_job_on_the_coupon_adjusts_with_a_learned_file(learned_file, tmp_path):
    """The in-process job (one round on the coupon) with the learned file: every pass checked,
    each ran with the parameters the adjuster held then; with plain process.yaml the state
    says adjustment is off (that path's passes carry no process of their own)."""
    from cleaning_cell.job import Log, run  # noqa: PLC0415

    state, _ = run('test_coupon', tmp_path / 'a', 1, Log(), process_file=str(learned_file),
                   band_sigma=0.05)
    adj = state['adjustment']
    assert adj['active'] and '0.05 σ' in adj['note']
    checks, passes = adj['state']['checks'], state['passes']
    assert passes and len(checks) == len(passes)
    assert passes[0]['process'] == process_from_config(load_config(learned_file)).as_dict()
    assert adj['state']['changes']
    for c, nxt in zip(checks, passes[1:], strict=False):
        want = c['new'] if c['changed'] else c['x']
        assert all(nxt['process'][n] == pytest.approx(v) for n, v in want.items())
    report = (tmp_path / 'a' / 'report.md').read_text()
    assert 'Adjustment on: GP of 12 campaign experiments' in report and '->' in report
    state, _ = run('test_coupon', tmp_path / 'b', 1, Log())
    assert not state['adjustment']['active'] and 'process' not in state['passes'][0]
    assert 'Adjustment off:' in (tmp_path / 'b' / 'report.md').read_text()
