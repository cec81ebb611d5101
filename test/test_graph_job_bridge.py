"""The main job on the KUKA bridge, as a user with real arms runs it: `bash scripts/run_job.sh
--driver kuka_bridge` starts fake_lbr (two LBR iiwa on lbr_fri_ros2_stack's topics), fake_camera,
kuka_bridge, perception, setup_planner, trajectory_generator and cell_manager, each its own
process over DDS. Nothing abrades on the fakes, so the job runs its round budget; the test asserts
it gets to its end with every planned pass executed and every motion sent to the bridge run
to its end (none stopped or refused by the bridge)."""
import json
import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.graph, pytest.mark.slow]
#: the executor's own checks before a contact segment (core/job/executor.py): nothing is sent
EXECUTOR_DECLINES = ('no IK solution clearance above the segment start',
                     'no clear retract along the tool axis from the segment end')


def test_the_main_job_runs_to_its_end_on_bridge_and_fake_robots(tmp_path):
    out = tmp_path / 'report'
    # the fake's joint states can pause past the bridge's 0.2 s on a loaded CI machine; state
    # loss itself is tested at 0.2 s in test_kuka_bridge
    res = subprocess.run(['bash', 'scripts/run_job.sh', '--driver', 'kuka_bridge',
                          '--part', 'demo_bowl_single', '--rounds', '1', '--out', str(out),
                          '--timeout', '600', '--driver-param', 'state_timeout:=2.0'],
                         cwd=ROOT, env=dict(os.environ), capture_output=True, text=True,
                         timeout=900)
    log = res.stdout + res.stderr
    # exit 1: the stain stays on the fakes, so the job ends on its round budget, not clean
    assert res.returncode == 1, log[-4000:]
    assert 'round budget spent (1 rounds)' in res.stdout, log[-4000:]
    logs = sorted(p.name for p in (out / 'logs').glob('*.log')
                  if not p.name.startswith('py') and p.name != 'recorder.log')
    assert logs == ['cell_manager.log', 'fake_camera.log', 'fake_lbr.log', 'kuka_bridge.log',
                    'perception.log', 'setup_planner.log', 'trajectory_generator.log']
    assert 'exited' not in res.stderr and 'Traceback' not in log, log[-4000:]
    for name in logs:
        assert 'Traceback' not in (out / 'logs' / name).read_text(), name
    state = json.loads((out / 'job' / 'state.json').read_text())
    assert state['finished'] and state['end_reason'].startswith('round budget spent'), state
    assert len(state['observations']) == 2                  # before and after the round
    done = [(p['round'], p['setup_index'], p['pass_number']) for p in state['passes']]
    planned = [(p['round'], k, i) for p in state['plans'] for k, n in enumerate(p['passes'])
               for i in range(1, n + 1)]
    assert done == planned and len(done) >= 2, (done, planned)
    # every motion sent to the bridge ran to its end; the only motions not run are contact
    # segments the executor itself declined before sending anything (its pre-motion checks
    # use the arms' measured joint states, which differ from run to run: CI once declined 1
    # segment of 12 'no IK solution clearance above the segment start'), and few of them
    commands = [c for p in state['passes'] for c in p['commands']]
    declined = [c for c in commands if c['outcome'] != 'succeeded']
    assert all(c['outcome'] == 'refused' and c['reason'] in EXECUTOR_DECLINES
               for c in declined), declined
    contacts = [c for c in commands if c['kind'] == 'contact']
    assert len(declined) <= 0.15 * (len(contacts) + len(declined)), (declined, len(contacts))
    assert all(p['outcome'] in ('succeeded', 'partial') for p in state['passes']), \
        [(p['outcome'], p.get('reason')) for p in state['passes']]
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['mode'] == 'graph'
    assert summary['stops_by_reason'] == {}, summary
    assert summary['contact_time_s'] > 10.0, summary
    report = (out / 'report.md').read_text()
    assert report.startswith('# Cleaning job report: demo_bowl_single')
