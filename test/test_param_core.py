"""Parameter learning core (§VIII): the space and its bounds, the Latin hypercube, the GP's
P_th-filtered choice, the campaign file (resume, mismatch, a failure in the middle), bad input,
the learned process YAML."""
import json

import numpy as np
import pytest
import yaml
from processes import process

from cleaning_cell.config import load_config
from cleaning_cell.core.params.campaign import Campaign, CampaignError, CampaignSettings
from cleaning_cell.core.params.experiment import (
    ExperimentError,
    ExperimentResult,
    StrokeSpec,
    region_mask,
    stroke_performance,
)
from cleaning_cell.core.params.gp import (
    MIN_LENGTH_SCALE,
    PerformanceGP,
    candidate_set,
    latin_hypercube,
    probability_at_least,
    select_next,
)
from cleaning_cell.core.params.report import learned_yaml, write_outputs
from cleaning_cell.core.params.space import ParameterSpace, ParameterSpaceError, ParamSpec
from cleaning_cell.core.paths.oscillation import LIMITS
from cleaning_cell.settings.params import learning_from_config
from cleaning_cell.settings.paths import process_from_config

BASE = process(speed=0.02)
SPECS = [ParamSpec('speed', 0.005, 0.08, scale='log'), ParamSpec('normal_force', 2.0, 30.0),
         ParamSpec('stiffness_x', 500.0, 5000.0, ('stiffness_y',)),
         ParamSpec('frequency_x', 1.0, 15.0)]


def space():
    return ParameterSpace(SPECS, BASE, force_limit=40.0)


def bump(x):
    """A smooth synthetic C_p over the space with its optimum inside (unit-cube centre-ish)."""
    u = space().to_unit(x)
    return float(0.9 * np.exp(-np.sum(((u - np.array([0.45, 0.6, 0.55, 0.3])) / 0.5) ** 2)))


class Bump:
    def __init__(self, fail_at=None):
        self.calls, self.fail_at = 0, fail_at

    def run(self, process):
        self.calls += 1
        if self.fail_at is not None and self.calls >= self.fail_at:
            raise ExperimentError('perception/observe failed: no frame (test)')
        x = [process.speed, process.normal_force, process.stiffness_x, process.frequency_x]
        assert process.stiffness_y == process.stiffness_x        # tied
        return ExperimentResult(bump(x), duration=0.16 / process.speed, a0=1e-3,
                                a1=1e-3 * (1 - bump(x)))


def test_the_space_maps_into_its_bounds_and_ties_fields():
    sp = space()
    rng = np.random.default_rng(0)
    U = rng.uniform(-0.5, 1.5, (500, sp.dim))      # also outside the cube: clipped
    X = sp.from_unit(U)
    assert (X >= sp.lo).all() and (X <= sp.hi).all()
    inside = np.clip(U, 0, 1)
    np.testing.assert_allclose(sp.to_unit(X), inside, atol=1e-12)
    assert sp.from_unit([0.5, 0, 0, 0])[0] == pytest.approx(np.sqrt(0.005 * 0.08))  # log scale
    p = sp.process(X[0])
    assert p.stiffness_y == p.stiffness_x and p.stiffness_z == BASE.stiffness_z
    with pytest.raises(ParameterSpaceError, match='outside the bounds'):
        sp.process(sp.hi + 1.0)


@pytest.mark.parametrize('specs,force_limit,message', [
    ([], 40.0, 'empty parameter set'),
    ([ParamSpec('stiffness_x', 500.0, 6000.0)], 40.0,
     r'stiffness_x: bounds \[500, 6000\] outside the controller limits \[0, 5000\]'),
    ([ParamSpec('frequency_x', 1.0, 20.0)], 40.0, 'frequency_x: .*controller limits'),
    ([ParamSpec('speed', 0.0, 0.1)], 40.0, r'speed: bounds \[0, 0.1\] outside'),
    ([ParamSpec('normal_force', 2.0, 50.0)], 40.0, "part's force limit 40 N"),
    ([ParamSpec('colour', 0.0, 1.0)], 40.0, "'colour' is not a numeric process parameter"),
    ([ParamSpec('speed', 0.05, 0.01)], 40.0, 'lo < hi'),
    ([ParamSpec('stiffness_x', 0.0, 5000.0, ('stiffness_x',))], 40.0, 'appears twice'),
])
def test_bad_spaces_are_refused_naming_the_field(specs, force_limit, message):
    with pytest.raises(ParameterSpaceError, match=message):
        ParameterSpace(specs, BASE, force_limit, 'learning.parameters')


def test_learning_yaml_is_valid_and_its_errors_name_the_field(tmp_path):
    base = process_from_config(load_config('process.yaml'))
    lc = learning_from_config(load_config('learning.yaml'), base)
    assert lc.settings.y_th == 0.60 and lc.settings.p_th == 0.10 and lc.settings.n_exploit == 10
    for s in lc.space.specs:                       # every bound inside the driver's limits
        assert LIMITS[s.name][0] <= s.lo < s.hi <= LIMITS[s.name][1]
    doc = yaml.safe_load(open(load_config('learning.yaml').source).read())
    doc['learning']['parameters'] = {}
    (tmp_path / 'l.yaml').write_text(yaml.safe_dump(doc))
    with pytest.raises(ParameterSpaceError, match=r'learning.parameters: empty parameter set'):
        learning_from_config(load_config(tmp_path / 'l.yaml'), base)
    doc['learning']['parameters'] = {'amplitude_x': [0.0, 80.0]}
    (tmp_path / 'l.yaml').write_text(yaml.safe_dump(doc))
    with pytest.raises(ParameterSpaceError, match=r'parameters.amplitude_x: bounds \[0, 80\]'):
        learning_from_config(load_config(tmp_path / 'l.yaml'), base)
    with pytest.raises(ParameterSpaceError, match='learning.p_th'):
        learning_from_config(load_config('learning.yaml'), base, p_th=1.5)


def test_latin_hypercube_is_seeded_and_stratified():
    a, b = latin_hypercube(8, 5, 3), latin_hypercube(8, 5, 3)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, latin_hypercube(8, 5, 4))
    assert ((a >= 0) & (a < 1)).all()
    for j in range(5):                               # one point per 1/8 stratum per axis
        assert sorted(np.floor(a[:, j] * 8).astype(int)) == list(range(8))
    np.testing.assert_array_equal(candidate_set(64, 3, 1), candidate_set(64, 3, 1))


def test_the_choice_keeps_p_th_and_falls_back_to_ei():
    g = np.linspace(0.0, 1.0, 5)
    U = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    y = np.exp(-np.sum((U - 0.75) ** 2, axis=1) / 0.1) * 0.8
    gp = PerformanceGP(2, seed=0).fit(U, y)
    C = candidate_set(2000, 2, 5)
    mu, sd = gp.predict(C)
    prob = probability_at_least(mu, sd, 0.6)
    sel = select_next(gp, C, 0.6, 0.1, float(gp.predict(U)[0].max()))
    assert (prob >= 0.1).any() and sel.probability >= 0.1
    assert sel.n_feasible == int((prob >= 0.1).sum())
    assert 'P(C_p >= 0.6) >= 0.1' in sel.rule
    # nothing can reach Y_th = 1.0 with 99.99 %: the filter is dropped, the max EI is run
    sel = select_next(gp, C, 1.0, 0.9999, float(gp.predict(U)[0].max()))
    assert sel.n_feasible == 0 and 'max EI of all' in sel.rule


def test_the_gp_does_not_fit_the_noise_with_a_short_length_scale():
    # 12 experiments, 40 % of them cleaning nothing, with measurement noise (the coupon's
    # landscape in miniature): maximum likelihood with a length scale allowed down to 0.03
    # takes 0.058 here; the GP keeps every length scale at or above MIN_LENGTH_SCALE
    rng = np.random.default_rng(4)
    U = rng.random((12, 5))
    y = np.where(rng.random(12) < 0.4, 0.0, 0.3 + 0.2 * U[:, 1]) + rng.normal(0, 0.03, 12)
    gp = PerformanceGP(5, seed=1).fit(U, y)
    assert MIN_LENGTH_SCALE == 0.1
    assert gp.length_scales().min() >= MIN_LENGTH_SCALE - 1e-12
    loose = PerformanceGP(5, seed=1)
    loose.gp.kernel.k1.k2.length_scale_bounds = (0.03, 20.0)
    assert loose.fit(U, y).length_scales().min() < 0.07


def test_a_campaign_stays_in_bounds_learns_and_resumes_identically(tmp_path):
    settings = CampaignSettings(n_explore=6, n_exploit=6, seed=2, n_candidates=500)
    whole = Campaign(None, space(), settings)
    whole.run(Bump())
    sp = space()
    for e in whole.experiments:
        x = np.array([e['x'][n] for n in sp.names])
        assert sp.contains(x)
        for name, (lo, hi) in LIMITS.items():
            assert lo <= e['process'][name] <= hi
    assert [e['phase'] for e in whole.experiments] == ['explore'] * 6 + ['exploit'] * 6
    assert max(e['c_p'] for e in whole.experiments[6:]) > max(
        e['c_p'] for e in whole.experiments[:6])              # exploitation improves
    # stopped after 4 by a perception failure: the 4 are kept in the file ...
    path = tmp_path / 'campaign.json'
    c = Campaign.open(path, space(), settings)
    with pytest.raises(ExperimentError, match='perception'):
        c.run(Bump(fail_at=5))
    saved = json.loads(path.read_text())
    assert len(saved['experiments']) == 4
    # ... and a resumed campaign proposes exactly what the unstopped one ran
    c2 = Campaign.open(path, space(), settings)
    assert len(c2.experiments) == 4
    c2.run(Bump())
    for a, b in zip(c2.experiments, whole.experiments, strict=True):
        assert a['x'] == pytest.approx(b['x'])
    assert c2.learned()['x'] == pytest.approx(whole.learned()['x'])


def test_a_campaign_file_of_other_settings_is_refused(tmp_path):
    path = tmp_path / 'campaign.json'
    settings = CampaignSettings(n_explore=3, n_exploit=0, seed=2)
    c = Campaign.open(path, space(), settings)
    c.run(Bump())
    with pytest.raises(CampaignError, match="'settings'"):
        Campaign.open(path, space(), CampaignSettings(n_explore=3, n_exploit=0, seed=3))
    narrower = [ParamSpec('speed', 0.01, 0.08, scale='log'), *SPECS[1:]]
    with pytest.raises(CampaignError, match="'space'"):
        Campaign.open(path, ParameterSpace(narrower, BASE, 40.0), settings)
    # more exploitation experiments on the same campaign: allowed (it grows)
    c = Campaign.open(path, space(), CampaignSettings(n_explore=3, n_exploit=2, seed=2))
    assert len(c.experiments) == 3 and c.next_point()[1] == 'exploit'
    path.write_text('{not json')
    with pytest.raises(CampaignError, match='not readable JSON'):
        Campaign.open(path, space(), settings)


def test_the_learned_file_has_process_yaml_keys_and_loads(tmp_path):
    settings = CampaignSettings(n_explore=4, n_exploit=2, seed=1, n_candidates=200)
    c = Campaign(tmp_path / 'campaign.json', space(), settings)
    c.run(Bump())
    files = write_outputs(c, tmp_path / 'out')
    doc = yaml.safe_load(open(files['learned']).read())
    assert set(doc['process']) == set(load_config('process.yaml').section('process').data)
    p = process_from_config(load_config(files['learned']))
    best = c.learned()
    assert p.speed == pytest.approx(best['x']['speed'])
    assert p.stiffness_y == p.stiffness_x
    assert doc['learned']['experiments'] == 6
    assert 'process:' in learned_yaml(c, best)
    table = open(files['table']).read()
    assert '| 0 | explore |' in table and '| 5 | exploit |' in table


def test_stroke_region_and_performance():
    spec = StrokeSpec(start=(-0.08, 0.0), end=(0.08, 0.0), half_width=0.02, margin=0.02)
    c = np.array([[0.0, 0.0, 0], [0.0, 0.019, 0], [0.0, 0.021, 0], [0.065, 0.0, 0],
                  [-0.059, 0.0, 0]])
    np.testing.assert_array_equal(region_mask(c, spec), [True, True, False, False, True])
    region = np.array([True, True, False, True])
    perf = stroke_performance(region, [1.0, 2.0, 4.0, 1.0], [1, 2, 1, 0], [0, 1, 1, 0])
    assert perf.c_p == pytest.approx(1.0 / 3.0) and perf.a0 == 3.0 and perf.a1 == 2.0
    with pytest.raises(ExperimentError, match='no stain before'):
        stroke_performance(region, [1.0] * 4, [0] * 4, [0] * 4)
    with pytest.raises(ValueError, match='margin'):
        StrokeSpec(start=(0, 0), end=(0.03, 0), margin=0.02)


def test_the_rate_objective_takes_ei_on_the_rate():
    settings = CampaignSettings(n_explore=5, n_exploit=2, seed=4, objective='rate',
                                n_candidates=300)
    c = Campaign(None, space(), settings)
    c.run(Bump())
    gp_cp, gp_rate = c.fit()
    assert gp_rate is not None
    assert all(e['rate'] > 0 for e in c.experiments)
    learned = c.learned()
    assert learned['objective'] == 'rate'
    assert learned['predicted_objective'] == pytest.approx(
        gp_rate.predict(space().to_unit([[learned['x'][n] for n in space().names]]))[0][0])


def test_the_tool_refuses_bad_input_with_one_line_and_exit_2(tmp_path, capsys):
    from cleaning_cell.tools.learn_parameters import main  # noqa: PLC0415

    doc = yaml.safe_load(open(load_config('learning.yaml').source).read())
    doc['learning']['parameters']['stiffness_x'] = {'bounds': [500.0, 8000.0],
                                                    'tied': ['stiffness_y']}
    (tmp_path / 'l.yaml').write_text(yaml.safe_dump(doc))
    assert main(['--config', str(tmp_path / 'l.yaml'), '--out', str(tmp_path / 'o')]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert 'parameters.stiffness_x: bounds [500, 8000] outside the controller limits' in err
    assert not (tmp_path / 'o').exists()                     # nothing written
