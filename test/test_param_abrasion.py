"""The sim's abrasion model as parameter learning sees it (§VIII): every learned parameter
matters, optima inside the bounds, a damage region, seeded run-to-run noise, and the default
process.yaml parameters removing at least what they removed before these effects existed."""
import math
from dataclasses import replace

import numpy as np
import pytest

from cleaning_cell.config import load_config
from cleaning_cell.settings.paths import process_from_config
from cleaning_cell.settings.sim import abrasion_constants
from cleaning_cell.sim.abrasion import AbrasionModel, StainState

SIM = abrasion_constants(load_config('sim.yaml'), 0.02)
#: the model before parameter learning: Preston with the speed efficiency only
BEFORE = replace(SIM, preston_k=3.2e-8, critical_speed=0.15, force_bandwidth=math.inf,
                 friction=0.0, chatter_deflection=math.inf, loading_speed=0.0,
                 damage_impulse=math.inf, noise=0.0)
DEFAULT = process_from_config(load_config('process.yaml'))
#: near the optimum of bench/parameter_learning.py (a stroke's C_p on the coupon)
GOOD = DEFAULT.with_values(speed=0.0197, normal_force=15.2, stiffness_x=4200.0,
                           stiffness_y=4200.0, frequency_x=3.4, amplitude_x=38.6,
                           amplitude_y=38.6)


def depth(model, p):
    """Paint depth (m) one stroke removes under the tool's centre line."""
    return float(model.stroke_depth(p, [0.0])[0])


def test_the_default_parameters_remove_at_least_as_much_as_before():
    new, old = AbrasionModel(SIM), AbrasionModel(BEFORE)
    ratio = new.mean_removal_rate(DEFAULT) / old.mean_removal_rate(DEFAULT)
    assert ratio * (1.0 - 2.0 * SIM.noise) >= 1.0, ratio     # even at the worst noise draw
    assert ratio == pytest.approx(1.3, abs=0.01)               # the calibration in sim.yaml


def test_without_the_new_constants_nothing_changes():
    m = AbrasionModel(BEFORE)
    assert m.process_efficiency(GOOD) == 1.0 and m.start_contact(GOOD) == 1.0
    assert m.oscillation_amplitude(20.0, 7.0, 5000.0, 0.7) == pytest.approx(
        AbrasionModel(replace(BEFORE, force_bandwidth=1e12)).oscillation_amplitude(
            20.0, 7.0, 5000.0, 0.7))


@pytest.mark.parametrize('name,lo,hi', [('speed', 0.005, 0.08), ('normal_force', 2.0, 30.0),
                                        ('frequency_x', 1.0, 15.0)])
def test_an_optimum_inside_the_bounds(name, lo, hi):
    m = AbrasionModel(SIM)
    xs = np.linspace(lo, hi, 41)
    d = [depth(m, GOOD.with_values(**{name: float(x)})) for x in xs]
    k = int(np.argmax(d))
    assert 0 < k < len(xs) - 1, (name, xs[k])
    assert d[k] > 1.2 * d[0] and d[k] > 1.2 * d[-1]


def test_every_learned_parameter_matters():
    m = AbrasionModel(SIM)
    base = depth(m, GOOD)
    for name, value in (('speed', 0.04), ('normal_force', 5.0), ('stiffness_x', 1000.0),
                        ('frequency_x', 10.0), ('amplitude_x', 10.0)):
        changes = {name: value}
        if name == 'stiffness_x':
            changes['stiffness_y'] = value
        assert abs(depth(m, GOOD.with_values(**changes)) - base) > 0.1 * base, name


def test_too_much_force_at_low_speed_burns_instead_of_cleaning():
    m = AbrasionModel(SIM)
    slow = GOOD.with_values(speed=0.005)
    burn = slow.with_values(normal_force=30.0)
    assert m.damage_index(burn) > 1.0 > m.damage_index(GOOD)
    assert depth(m, burn) < 0.5 * depth(m, slow.with_values(normal_force=6.0))
    g = np.stack(np.meshgrid(np.linspace(-0.05, 0.05, 21), np.linspace(-0.05, 0.05, 21)), -1)
    c = np.column_stack([g.reshape(-1, 2), np.zeros(441)])
    st = StainState(c, np.tile([0.0, 0.0, 1.0], (441, 1)), np.full(441, 2e-5), m, 0.003)
    m.start_contact(GOOD)
    st.abrade([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], 15.0, 0.1, 0.1)
    assert not st.damaged.any()
    m.start_contact(burn)
    touched = st.abrade([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], 30.0, 0.1, 0.1)
    assert st.damaged.sum() == touched > 0


def test_run_to_run_noise_is_seeded_and_bounded():
    a, b = AbrasionModel(SIM), AbrasionModel(SIM)
    fa = [a.start_contact(GOOD) for _ in range(50)]
    fb = [b.start_contact(GOOD) for _ in range(50)]
    assert fa == fb and len(set(fa)) > 40
    eff = a.process_efficiency(GOOD)
    assert all(abs(f / eff - 1.0) <= 2 * SIM.noise + 1e-12 for f in fa)
    other = AbrasionModel(replace(SIM, noise_seed=SIM.noise_seed + 1))
    assert [other.start_contact(GOOD) for _ in range(5)] != fa[:5]
    before = a.contacts
    a.mean_removal_rate(GOOD)              # evaluation draws nothing
    assert a.contacts == before and a.start_contact(GOOD) == b.start_contact(GOOD)
