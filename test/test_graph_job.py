"""The main job as a user runs it: `bash scripts/run_job.sh` starts every node as its own
process over DDS, the job runs to its end, every process stops cleanly, and the report is
written from what the graph published (ground truth only in its evaluation columns)."""
import json
import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.graph, pytest.mark.slow]


def test_run_job_runs_the_graph_and_cleans_the_part(tmp_path):
    out = tmp_path / 'report'
    env = dict(os.environ)
    res = subprocess.run(['bash', 'scripts/run_job.sh', '--part', 'demo_bowl_single',
                          '--rounds', '3', '--out', str(out), '--timeout', '400'],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    log = res.stdout + res.stderr
    assert res.returncode == 0, log[-4000:]
    # five node processes, each with its own log, all stopped cleanly (run_job names any other)
    logs = sorted(p.name for p in (out / 'logs').glob('*.log')
                  if not p.name.startswith('py') and p.name != 'recorder.log')
    assert logs == ['cell_manager.log', 'perception.log', 'setup_planner.log',
                    'sim_driver.log', 'trajectory_generator.log']
    assert 'exited' not in res.stderr and 'Traceback' not in log, log[-4000:]
    for name in logs:
        assert 'Traceback' not in (out / 'logs' / name).read_text(), name
    # progress came from cell/status
    assert 'cell/status: cleaning: round 0, setup 1/1, pass 1' in res.stdout
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['mode'] == 'graph' and summary['clean'] is True
    assert summary['true_stained_area_removed_fraction'] >= 0.99, summary
    assert summary['stops_by_reason'] == {}, summary      # no motion stopped by the driver
    state = json.loads((out / 'job' / 'state.json').read_text())
    done = [(p['round'], p['setup_index'], p['pass_number']) for p in state['passes']]
    planned = [(p['round'], k, i) for p in state['plans'] for k, n in enumerate(p['passes'])
               for i in range(1, n + 1)]
    assert done == planned                              # every planned pass once, in order
    report = (out / 'report.md').read_text()
    assert report.startswith('# Cleaning job report: demo_bowl_single')
    assert '## Passes' in report and (out / 'camera.png').stat().st_size > 10_000
    # the process parameters every contact path ran with (cell_manager's process_file)
    proc = report.split('## Process parameters', 1)[1].split('##', 1)[0]
    assert 'From `process.yaml`' in proc and '| speed | normal_force |' in proc, proc
    assert '| 0.02 | 10 |' in proc, proc
    # the evaluation columns from ground_truth/*: the observed pose against the true one
    rows = [ln for ln in report.splitlines() if ln.startswith('| 0 | 0 |')]
    err_mm, err_deg = (float(v) for v in rows[0].split('|')[-2].split('/'))
    assert 0.0 <= err_mm < 10.0 and 0.0 <= err_deg < 5.0, rows[0]
