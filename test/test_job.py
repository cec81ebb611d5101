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
    out = tmp_path / 'report'
    # the single-setup bowl: its stain is all inside, in the camera's view (the default demo's
    # outside spots are not seen from the observation pose)
    res = subprocess.run([sys.executable, '-m', 'cleaning_cell.job', '--part', 'demo_bowl_single',
                          '--rounds', '1', '--out', str(out)], cwd=ROOT, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    summary = json.loads((out / 'summary.json').read_text())
    first = summary['rounds'][0]
    # perception (camera only) within 10 % of the ground-truth stained area
    assert first['stained_area_true_cm2'] > 50
    assert abs(first['stained_area_estimated_cm2'] - first['stained_area_true_cm2']) \
        <= 0.1 * first['stained_area_true_cm2']
    assert first['pose_error_mm'] < 2.0 and first['pose_error_deg'] < 0.5
    assert summary['passes'], 'no pass was executed'
    assert summary['contact_time_s'] > 0
    # the stain under the executed passes came off (ground truth, evaluation only)
    assert summary['final_ground_truth']['paint_volume_left'] < 0.9
    assert summary['true_stained_area_removed_fraction'] > 0.3
    report = (out / 'report.md').read_text()
    assert report.startswith('# Cleaning job report: demo_bowl')
    assert (out / 'camera.png').stat().st_size > 10_000
    assert (out / 'stain_area.png').is_file()


def test_job_rejects_an_unknown_part(tmp_path):
    res = subprocess.run([sys.executable, '-m', 'cleaning_cell.job', '--part', 'no_such_part',
                          '--out', str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2
    assert 'no_such_part' in res.stderr and 'Traceback' not in res.stderr
