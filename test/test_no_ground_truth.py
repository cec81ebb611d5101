"""No decision reads ground truth: the job's sequencer, run in-process on a sim whose
ground-truth accessors raise, plans and cleans from the camera and the joint states alone; and
no node but the sim driver and the coordinator's evaluation-only recorder names a
ground-truth topic."""
import re
from pathlib import Path

import pytest

from cleaning_cell.config import load_config
from cleaning_cell.configured import build_part, sim_cell_from_passes
from cleaning_cell.core.job.sequencer import JobSequencer, JobSettings
from cleaning_cell.inprocess import InProcessCell

ROOT = Path(__file__).resolve().parents[1]


class GroundTruthReadError(AssertionError):
    pass


def _raise(*args, **kwargs):
    raise GroundTruthReadError('a decision read the simulator\'s ground truth')


@pytest.mark.slow
def test_the_job_runs_with_ground_truth_accessors_that_raise(monkeypatch):
    prepared = build_part('demo_bowl_single')
    mesh = prepared.mesh
    sim = sim_cell_from_passes(mesh.vertices, mesh.faces, prepared.stain, load_config('cell.yaml'))
    try:
        thickness0 = sim.thickness()
        cell = InProcessCell(mesh, sim)
        for name in ('part_pose', 'thickness'):     # what the sim tells only the evaluation
            monkeypatch.setattr(sim, name, _raise)
        seq = JobSequencer(cell, JobSettings('demo_bowl_single', rounds=1), None,
                           log=lambda s: None)
        state = seq.run()
        assert state['passes'], state['end_reason']
        assert all(p['contact_time'] > 0 for p in state['passes'][:1])
        monkeypatch.undo()
        removed = (thickness0 - sim.thickness()).clip(0).sum() / thickness0.sum()
        assert removed > 0.5
    finally:
        monkeypatch.undo()
        sim.close()


def test_no_decision_node_names_a_ground_truth_topic():
    # the sources (the sim driver; the bridge tests' fake camera renders the sim's world),
    # the evaluation recorder
    allowed = {'sim_driver.py', 'fake_camera.py', 'cell_manager.py'}
    hits = []
    for f in sorted((ROOT / 'cleaning_cell').rglob('*.py')):
        if f.name in allowed or 'sim' in f.parts[-2:-1]:
            continue
        if re.search(r'ground_truth/', f.read_text()):
            hits.append(str(f.relative_to(ROOT)))
    assert hits == [], hits
