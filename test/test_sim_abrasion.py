"""The abrasion model: impedance force, driven oscillation, Preston removal with a finite speed
optimum, the tool footprint, and process-parameter validation."""
import math

import numpy as np
import pytest
from processes import process

from cleaning_cell.config import load_config
from cleaning_cell.core.paths.oscillation import process_value_error, validate_process
from cleaning_cell.settings.sim import abrasion_constants
from cleaning_cell.sim.abrasion import (
    AbrasionConstants,
    AbrasionModel,
    StainState,
)

C = AbrasionConstants(preston_k=3e-8, critical_speed=0.15, saturation_pressure=2e4,
                      max_deviation=0.01, max_force=150.0, effective_mass=2.6,
                      tool_radius=0.02, max_normal_angle_deg=60.0)
M = AbrasionModel(C)


def test_constants_come_from_sim_yaml():
    c = abrasion_constants(load_config('sim.yaml'), 0.02)
    assert c.preston_k > 0 and c.critical_speed > 0 and c.effective_mass > 0
    assert c.contact_area == pytest.approx(math.pi * 0.02 ** 2)


def test_normal_force_is_stiffness_times_commanded_penetration_limited():
    p = process(normal_force=10.0, stiffness_z=2000.0)
    assert M.commanded_penetration(p) == pytest.approx(0.005)
    assert M.normal_force(p, 0.0) == pytest.approx(10.0)
    assert M.normal_force(p, 0.001) == pytest.approx(8.0)     # tool 1 mm short of the surface
    assert M.normal_force(p, -0.001) == pytest.approx(12.0)   # commanded 1 mm into it
    assert M.normal_force(p, 0.01) == 0.0                     # out of contact
    soft = process(normal_force=10.0, stiffness_z=500.0)  # 20 mm needed, 10 mm allowed
    assert M.commanded_penetration(soft) == pytest.approx(C.max_deviation)
    assert M.normal_force(soft, 0.0) == pytest.approx(5.0)
    hard = process(normal_force=100.0, stiffness_z=5000.0)
    assert M.normal_force(hard, -0.05) == pytest.approx(C.max_force)


def test_oscillation_amplitude_peaks_at_resonance_and_is_capped():
    S, zeta = 5000.0, 0.7
    f_n = math.sqrt(S / C.effective_mass) / (2 * math.pi)
    a = [M.oscillation_amplitude(20.0, f, S, 0.2) for f in (0.5, f_n, 15.0)]
    assert M.oscillation_amplitude(20.0, 0.01, S, zeta) == pytest.approx(20.0 / S, rel=1e-3)
    speeds = [2 * math.pi * f * M.oscillation_amplitude(20.0, f, S, zeta)
              for f in np.linspace(0.5, 15.0, 59)]
    f_best = np.linspace(0.5, 15.0, 59)[int(np.argmax(speeds))]
    assert abs(f_best - f_n) < 0.5       # oscillation speed is largest at resonance
    assert a[1] > a[0] and a[1] > a[2]   # lightly damped: a displacement resonance too
    assert M.oscillation_amplitude(200.0, f_n, S, 0.1) == C.max_deviation
    assert M.oscillation_amplitude(0.0, 7.0, S, zeta) == 0.0


def test_oscillation_offsets_follow_the_pattern():
    t = np.linspace(0.0, 1.0, 401)
    none = M.oscillation_offsets(process(oscillation='none'), t)
    assert not none.any()
    sine = M.oscillation_offsets(process(oscillation='sine', plane='xy'), t)
    assert sine[:, 0].std() > 0 and not sine[:, 1:].any()
    lis = M.oscillation_offsets(process(oscillation='lissajous', plane='yz'), t)
    assert lis[:, 1].std() > 0 and not lis[:, [0, 2]].any()  # the z axis modulates force
    assert M.force_modulation(process(oscillation='lissajous', plane='xz',
                                            amplitude_y=5.0), 0.0) == pytest.approx(5.0)


def test_removal_follows_preston_with_a_finite_speed_optimum():
    assert M.removal_rate(0.0, 0.1) == 0.0 and M.removal_rate(10.0, 0.0) == 0.0
    slow = [M.removal_rate(10.0, v) for v in (0.001, 0.002)]
    assert slow[1] / slow[0] == pytest.approx(2.0, rel=1e-3)       # ~ speed at low speed
    low_p = [M.removal_rate(f, 0.01) for f in (0.1, 0.2)]
    assert low_p[1] / low_p[0] == pytest.approx(2.0, rel=0.02)     # ~ pressure at low pressure
    v = np.linspace(0.01, 1.0, 200)
    rate = np.array([M.removal_rate(10.0, s) for s in v])
    assert v[int(np.argmax(rate))] == pytest.approx(C.critical_speed, abs=0.01)
    assert rate[-1] < rate.max() / 2


def test_footprint_is_the_disc_under_the_tool_facing_it():
    g = np.stack(np.meshgrid(np.linspace(-0.05, 0.05, 21), np.linspace(-0.05, 0.05, 21)), -1)
    c = np.column_stack([g.reshape(-1, 2), np.zeros(441)])
    n = np.tile([0.0, 0.0, 1.0], (441, 1))
    n[0] = [1.0, 0.0, 0.0]                       # a face turned away
    ids = M.footprint(c, n, np.arange(441), [0.0, 0.0, 0.001], [0.0, 0.0, -1.0], band=0.003)
    r = np.linalg.norm(c[ids, :2], axis=1)
    assert (r <= 0.02).all() and len(ids) == int((np.linalg.norm(c[:, :2], axis=1)
                                                  <= 0.02).sum())
    assert M.footprint(c, n, np.arange(441), [0.0, 0.0, 0.01], [0.0, 0.0, -1.0], 0.003).size == 0


def test_stain_state_thins_only_under_the_tool_and_not_below_zero():
    g = np.stack(np.meshgrid(np.linspace(-0.05, 0.05, 21), np.linspace(-0.05, 0.05, 21)), -1)
    c = np.column_stack([g.reshape(-1, 2), np.zeros(441)])
    n = np.tile([0.0, 0.0, 1.0], (441, 1))
    h0 = np.full(441, 2e-5)
    st = StainState(c, n, h0, M, band=0.003)
    touched = st.abrade([0.03, 0.0, 0.0], [0.0, 0.0, -1.0], 10.0, 0.1, 0.5)
    under = np.linalg.norm(c[:, :2] - [0.03, 0.0], axis=1) <= 0.02
    assert touched == under.sum()
    rate = M.removal_rate(10.0, 0.1)
    np.testing.assert_allclose(st.thickness[under], 2e-5 - rate * 0.5)
    np.testing.assert_array_equal(st.thickness[~under], h0[~under])
    assert st.version == 1
    st.abrade([0.03, 0.0, 0.0], [0.0, 0.0, -1.0], 10.0, 0.1, 1e3)
    assert (st.thickness[under] == 0.0).all()
    with pytest.raises(ValueError, match='thickness'):
        StainState(c, n, -h0, M, 0.003)


@pytest.mark.parametrize('name,value,message', [
    ('stiffness_x', 6000.0, 'stiffness_x = 6000.0 N/m outside [0.0, 5000.0] N/m'),
    ('stiffness_rot', 301.0, 'outside [0.0, 300.0] Nm/rad'),
    ('frequency_x', math.nan, 'outside'),
    ('speed', 'fast', 'must be a number'),
    ('oscillation', 'circle', "oscillation 'circle' not one of"),
    ('plane', 'xx', "plane 'xx' not one of"),
    ('colour', 1.0, "unknown process parameter 'colour'"),
])
def test_process_values_are_validated(name, value, message):
    reason = process_value_error(name, value)
    assert reason is not None and message in reason
    with pytest.raises(ValueError, match=f'^test: .*{name}'):
        validate_process({name: value}, 'test')


def test_good_process_values_pass():
    assert process_value_error('stiffness_z', 5000) is None
    assert process(frequency_x=7.0, oscillation='lissajous').frequency_x == 7.0
