"""Process parameters (§VIII) and the oscillation overlay pattern (Fig. 3b)."""
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from processes import process

from cleaning_cell.config import Config, ConfigError, load_config
from cleaning_cell.core.paths.oscillation import (
    CHOICES,
    LIMITS,
    PROCESS_LIMITS,
    ProcessParameters,
    driver_parameters,
    overlay_pattern,
)
from cleaning_cell.settings.paths import process_from_config


def straight_path(n=11, length=0.1, speed=0.05):
    """Tool frames along x at z = 0 (tool z down, x along travel), times at ``speed``."""
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:, 0, 3] = np.linspace(0.0, length, n)
    return np.linspace(0.0, length / speed, n), T


def test_defaults_come_from_config_and_validate():
    p = process_from_config(load_config('process.yaml'))
    assert p.oscillation in CHOICES['oscillation'] and p.plane in CHOICES['plane']
    for name, (lo, hi) in LIMITS.items():
        assert lo <= getattr(p, name) <= hi
    assert p.speed > 0 and p.normal_force > 0


def test_bad_values_are_named():
    with pytest.raises(ValueError, match=r"stiffness_x = 6000.0 N/m outside \[0.0, 5000.0\] N/m"):
        process(stiffness_x=6000.0)
    with pytest.raises(ValueError, match="oscillation 'square' not one of"):
        process(oscillation='square')
    with pytest.raises(ValueError, match="speed must be a number"):
        process(speed='fast')
    bad = Config({'process': {'frequency_x': 99.0}}, '/tmp/process.yaml')
    with pytest.raises(ConfigError, match=r"/tmp/process.yaml: section 'process': .*frequency_x"):
        process_from_config(bad)
    unknown = Config({'process': {'sped': 0.1}}, '/tmp/process.yaml')
    with pytest.raises(ConfigError, match=r"unknown process parameter\(s\) \['sped'\]"):
        process_from_config(unknown)


def test_driver_parameters_match_the_driver_contract():
    names = driver_parameters(process())
    assert all(k.startswith('process.') for k in names)
    contract = set(PROCESS_LIMITS) | {'oscillation', 'plane'}
    assert {k.split('.', 1)[1] for k in names} == contract
    for name, (lo, hi, _, _) in PROCESS_LIMITS.items():
        assert LIMITS[name] == (lo, hi), name
    assert isinstance(names['process.speed'], float)
    assert names['process.oscillation'] == 'sine'


def test_sine_overlay_oscillates_along_tool_x_with_amplitude_f_over_s():
    t, T = straight_path()
    p = process(oscillation='sine', frequency_x=5.0, amplitude_x=20.0,
                          stiffness_x=4000.0)
    ov = overlay_pattern(t, T, p, samples_per_period=40)
    assert ov.times[0] == 0.0 and ov.times[-1] == pytest.approx(t[-1])
    assert len(ov.times) == math.ceil(t[-1] * 5.0 * 40) + 1
    amp = 20.0 / 4000.0
    assert_allclose(ov.offsets[:, 0], amp * np.sin(2 * np.pi * 5.0 * ov.times), atol=1e-15)
    assert_allclose(ov.offsets[:, 1], 0.0)
    base_x = 0.05 * ov.times                                   # the path at 0.05 m/s
    assert_allclose(ov.points[:, 0] - base_x, ov.offsets[:, 0], atol=1e-12)
    assert_allclose(ov.points[:, 1:], 0.0, atol=1e-15)
    assert np.abs(ov.offsets[:, 0]).max() == pytest.approx(amp, rel=1e-3)


def test_lissajous_overlay_uses_both_axes_quarter_period_apart():
    t, T = straight_path()
    p = process(oscillation='lissajous', frequency_x=7.0, frequency_y=2.8,
                          amplitude_x=30.0, amplitude_y=15.0, stiffness_x=5000.0,
                          stiffness_y=3000.0)
    ov = overlay_pattern(t, T, p)
    ax, ay = 30.0 / 5000.0, 15.0 / 3000.0
    assert_allclose(ov.offsets[0], [0.0, ay], atol=1e-15)    # y starts a quarter period ahead
    assert_allclose(ov.offsets[:, 1], ay * np.cos(2 * np.pi * 2.8 * ov.times), atol=1e-15)
    # tool y = -world y for these frames
    assert_allclose(ov.points[:, 1], -ov.offsets[:, 1], atol=1e-15)
    assert np.abs(ov.offsets[:, 0]).max() == pytest.approx(ax, rel=1e-2)


def test_no_oscillation_returns_the_path_and_z_axis_is_not_drawn():
    t, T = straight_path()
    ov = overlay_pattern(t, T, process(oscillation='none'))
    assert_allclose(ov.points, T[:, :3, 3])
    assert_allclose(ov.times, t)
    xz = overlay_pattern(t, T, process(oscillation='lissajous', plane='xz'))
    assert_allclose(xz.offsets[:, 1], 0.0)                    # z: a force, not a displacement
    assert np.abs(xz.offsets[:, 0]).max() > 0
    with pytest.raises(ValueError, match='same N'):
        overlay_pattern(t[:-1], T, process())


def test_process_yaml_is_the_one_source_of_the_defaults():
    # no field has a default in code: a section without one is refused, naming it
    partial = Config({'process': {'speed': 0.02}}, '/tmp/process.yaml')
    with pytest.raises(ConfigError, match=r"/tmp/process.yaml: section 'process': process "
                       r"parameter\(s\) \['normal_force', .*'amplitude_y'\] missing"):
        process_from_config(partial)
    with pytest.raises(TypeError):
        ProcessParameters()          # the defaults are process.yaml's, not the class's
