"""Parameter learning over DDS (§VIII): learn_parameters runs a short campaign against the real
sim_driver and perception node processes on the test coupon (sim/repaint between experiments),
writes its campaign file, learned process YAML, table and plots; a second run resumes and adds
the missing experiments only."""
import json
import sys

import pytest
import yaml
from graph_utils import NodeProcess

from cleaning_cell.config import load_config
from cleaning_cell.settings.paths import process_from_config

pytestmark = [pytest.mark.graph, pytest.mark.slow]

PART = ['-p', 'part:=test_coupon']


def _learn(out, n_explore, n_exploit, timeout=600):
    import subprocess  # noqa: PLC0415

    from graph_utils import ROOT  # noqa: PLC0415

    return subprocess.run([sys.executable, '-m', 'cleaning_cell.tools.learn_parameters',
                           '--out', str(out), '--n-explore', str(n_explore), '--n-exploit',
                           str(n_exploit), '--startup-timeout', '120'],
                          cwd=str(ROOT), capture_output=True, text=True, timeout=timeout)


def test_a_short_campaign_over_dds_writes_and_resumes(tmp_path):
    driver = NodeProcess('cleaning_cell.nodes.sim_driver',
                         ['--ros-args', '-p', 'camera_rate:=0.0', *PART]).start()
    perception = NodeProcess('cleaning_cell.nodes.perception', ['--ros-args', *PART]).start()
    try:
        res = _learn(tmp_path, 2, 0)
        assert res.returncode == 0, res.stdout + res.stderr + perception.output()
        camp = json.loads((tmp_path / 'campaign.json').read_text())
        assert [e['phase'] for e in camp['experiments']] == ['explore', 'explore']
        assert all(e['outcome'] == 'succeeded' for e in camp['experiments']), camp
        assert all(e['a0'] > 0 for e in camp['experiments'])   # fresh paint every time
        assert all('repainted' in e['extra']['repaint'] for e in camp['experiments'])
        # resume: the same campaign with one exploitation experiment more
        res = _learn(tmp_path, 2, 1)
        assert res.returncode == 0, res.stdout + res.stderr
        assert 'resuming' in res.stdout and '2 experiments done' in res.stdout
        camp = json.loads((tmp_path / 'campaign.json').read_text())
        phases = [e['phase'] for e in camp['experiments']]
        assert phases == ['explore', 'explore', 'exploit']
        assert camp['experiments'][2]['prediction']['rule']
        learned = tmp_path / 'learned_process.yaml'
        p = process_from_config(load_config(learned))
        doc = yaml.safe_load(learned.read_text())
        assert set(doc['process']) == set(load_config('process.yaml').section('process').data)
        for name, v in doc['process'].items():
            assert v == pytest.approx(getattr(p, name)) if isinstance(v, float) else True
        assert doc['learned']['experiments'] == 3
        assert set(doc['learned']['learned_parameters']) == set(camp['experiments'][0]['x'])
        for f in ('experiments.md', 'gp_slices.png', 'c_p.png'):
            assert (tmp_path / f).stat().st_size > 100
        # the learned file carries its campaign: the job runs with it and adjusts (§X)
        assert len(doc['campaign']['experiments']) == 3
        _job_adjusts(tmp_path, learned, perception)
    finally:
        assert perception.stop() == 0, perception.output()
        assert driver.stop() == 0, driver.output()


def _job_adjusts(tmp_path, learned, perception):
    """One round of the main job on the coupon over the graph with the learned file: every
    pass checked against the GP, the parameters a pass ran with reach the trajectory generator
    in its request (re-selected ones included), the report lists the checks and changes."""
    from graph_utils import wait_for  # noqa: PLC0415

    from cleaning_cell.report import _adjustment_lines  # noqa: PLC0415

    job = tmp_path / 'job'
    proc = ['-p', f'process_file:={learned}']
    nodes = [NodeProcess('cleaning_cell.nodes.setup_planner', ['--ros-args', *PART]),
             NodeProcess('cleaning_cell.nodes.trajectory_generator',
                         ['--ros-args', *PART, *proc]),
             NodeProcess('cleaning_cell.nodes.cell_manager',
                         ['--ros-args', *PART, *proc, '-p', 'rounds:=1', '-p',
                          f'job_folder:={job}', '-p', 'auto_start:=true', '-p',
                          'adjust_band_sigma:=0.05'])]
    for n in nodes:
        n.start()
    state_file = job / 'state.json'

    def finished():
        try:
            return json.loads(state_file.read_text()).get('finished', False)
        except (OSError, ValueError):
            return False
    try:
        wait_for(finished, 400, 'the job on the coupon to finish', period=0.5)
    finally:
        codes = [n.stop() for n in reversed(nodes)]
    logs = '\n'.join(n.output()[-3000:] for n in nodes)
    assert codes == [0, 0, 0], logs
    state = json.loads(state_file.read_text())
    adj = state['adjustment']
    assert adj['active'] and adj['note'].startswith('on') and '0.05 σ' in adj['note'], adj
    checks = adj['state']['checks']
    assert adj['state']['changes'], checks          # a band of 0.05 sigma: a pass is outside
    passes = state['passes']
    assert passes and len(checks) == len(passes), (state['end_reason'], logs)
    assert all(p['outcome'] in ('succeeded', 'partial') for p in passes), passes
    learned_proc = process_from_config(load_config(learned)).as_dict()
    assert passes[0]['process'] == learned_proc
    for c, p_next in zip(checks, passes[1:], strict=False):
        want = c['new'] if c['changed'] else c['x']
        assert all(p_next['process'][n] == pytest.approx(v) for n, v in want.items())
    report = '\n'.join(_adjustment_lines(state))      # report.md's section (job_client)
    assert '## Adjustment during the job (§X)' in report
    assert f'{len(checks)} passes checked' in report
    for c in adj['state']['changes']:
        assert f'| {c["pass"]} | {c["observed_c_p"]:.3f} |' in report and '->' in report
