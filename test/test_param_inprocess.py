"""Parameter-learning experiments on the in-process sim cell (the coupon, perception, one
stroke): a perception failure in the middle of a campaign stops it with the reason and keeps
the experiments done; the campaign then resumes; a burning parameter set is seen as poor C_p."""
import json

import pytest

from cleaning_cell.config import load_config
from cleaning_cell.core.params.campaign import Campaign, CampaignSettings
from cleaning_cell.core.params.experiment import ExperimentError, StrokeExperiment
from cleaning_cell.settings.params import learning_from_config
from cleaning_cell.settings.paths import process_from_config
from cleaning_cell.tools.learn_parameters import InProcessCoupon

pytestmark = pytest.mark.slow


@pytest.fixture(scope='module')
def coupon():
    c = InProcessCoupon('test_coupon')
    yield c
    c.close()


def test_a_perception_failure_keeps_the_experiments_and_the_campaign_resumes(coupon, tmp_path):
    lc = learning_from_config(load_config('learning.yaml'),
                              process_from_config(load_config('process.yaml')))
    settings = CampaignSettings(n_explore=3, n_exploit=0, seed=1)
    path = tmp_path / 'campaign.json'
    runner = StrokeExperiment(coupon, coupon.mesh.vertices, coupon.mesh.faces, lc.stroke)
    camp = Campaign.open(path, lc.space, settings, lc.stroke, lc.part)
    coupon.observations, coupon.fail_observe_at = 0, 5      # the 3rd experiment's first look
    with pytest.raises(ExperimentError, match=r'camera does not answer.*\(3 attempts\)'):
        camp.run(runner)
    saved = json.loads(path.read_text())['experiments']
    assert len(saved) == 2 and all(e['a0'] > 0 for e in saved)
    coupon.fail_observe_at = None
    camp = Campaign.open(path, lc.space, settings, lc.stroke, lc.part)
    camp.run(runner)
    assert [e['index'] for e in camp.experiments] == [0, 1, 2]
    assert camp.experiments[:2] == saved


def test_a_good_set_cleans_and_a_burning_one_does_not(coupon):
    lc = learning_from_config(load_config('learning.yaml'),
                              process_from_config(load_config('process.yaml')))
    runner = StrokeExperiment(coupon, coupon.mesh.vertices, coupon.mesh.faces, lc.stroke)
    base = process_from_config(load_config('process.yaml'))
    good = base.with_values(speed=0.0197, normal_force=15.2, stiffness_x=4200.0,
                            stiffness_y=4200.0, frequency_x=3.4, amplitude_x=38.6,
                            amplitude_y=38.6)
    burn = good.with_values(speed=0.006, normal_force=30.0)
    rg = runner.run(good)
    assert rg.outcome == 'succeeded' and rg.c_p >= 0.6, rg
    assert not coupon.sim.stain.damaged.any()
    rb = runner.run(burn)
    assert rb.c_p < 0.3, rb
    assert coupon.sim.stain.damaged.any()          # ground truth: the part was burnt
