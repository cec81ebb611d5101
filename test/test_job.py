"""The main job end to end on the demo part (one round): perception agrees with the sim's ground
truth, the plan is executed, stain comes off, and the report and summary are written."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def test_job_one_round_cleans_and_reports(tmp_path):
    """The in-process job (the graph's sequencer on in-process ports), one round: exit 1 since
    one round does not finish the part, and says why on its last line."""
    out = tmp_path / 'report'
    res = subprocess.run([sys.executable, '-m', 'cleaning_cell.job', '--part', 'demo_bowl_single',
                          '--rounds', '1', '--out', str(out)], cwd=ROOT, capture_output=True,
                         text=True, timeout=600)
    state = json.loads((out / 'job' / 'state.json').read_text())
    if state['clean']:
        assert res.returncode == 0, res.stdout + res.stderr
    else:
        assert res.returncode == 1, res.stdout + res.stderr
        assert res.stderr.strip().splitlines()[-1].startswith(
            'cleaning_cell.job: stopped before the part was clean: round budget spent')
    summary = json.loads((out / 'summary.json').read_text())
    first = state['observations'][0]
    truth = first['evaluation']
    # perception (camera only) within 10 % of the ground-truth stained area
    assert truth['area_needing_a_pass_cm2'] > 50
    assert abs(first['stained_area_m2'] * 1e4 - truth['area_needing_a_pass_cm2']) \
        <= 0.1 * truth['area_needing_a_pass_cm2']
    assert truth['pose_error_mm'] < 2.0 and truth['pose_error_deg'] < 0.5
    assert state['passes'], 'no pass was executed'
    assert summary['contact_time_s'] > 0
    assert summary['mode'] == 'in-process'
    # the stain under the executed passes came off (ground truth, evaluation only)
    assert state['observations'][-1]['evaluation']['paint_volume_left'] < 0.5
    assert summary['true_stained_area_removed_fraction'] > 0.8
    assert summary['stops_by_reason'] == {}, summary      # no motion stopped by the driver
    report = (out / 'report.md').read_text()
    assert report.startswith('# Cleaning job report: demo_bowl_single')
    assert (out / 'camera.png').stat().st_size > 10_000
    assert (out / 'stain_area.png').is_file()


def test_job_rejects_an_unknown_part(tmp_path):
    res = subprocess.run([sys.executable, '-m', 'cleaning_cell.job', '--part', 'no_such_part',
                          '--out', str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2
    assert 'no_such_part' in res.stderr and 'Traceback' not in res.stderr
