"""The KUKA bridge's ROS-free parts (cleaning_cell/bridge/contact.py) and the fake robot's drive
model (tools/fake_lbr.py FakeArm): the estimator's dead band added back, the wrench from
external joint torques, the contact stream's admittance loop on a spring with the fake drive,
the overlay x = F / S, and the fake arm within its velocity and acceleration limits."""
from __future__ import annotations

import math

import numpy as np
import pytest
from processes import process

from cleaning_cell.bridge.contact import (
    STACKS,
    AdmittanceSettings,
    ContactStream,
    linear_reference,
    pressing_force,
    wrench_from_external_torques,
)
from cleaning_cell.config import load_config
from cleaning_cell.configured import load_robot


def test_pressing_force_adds_the_dead_band_back():
    assert pressing_force(-10.0, -1.0, 2.0) == pytest.approx(12.0)   # on the robot: -z
    assert pressing_force(0.0, -1.0, 2.0) == 0.0                     # below the threshold
    assert pressing_force(3.0, -1.0, 2.0) == pytest.approx(-5.0)     # pulled off
    assert pressing_force(-10.0, -1.0, 0.0) == pytest.approx(10.0)


def test_stacks_name_the_real_topics():
    lbr, kuka = STACKS['lbr_fri_ros2_stack'], STACKS['kuka_drivers']
    assert lbr['trajectory_topic'] == kuka['trajectory_topic'] == \
        'joint_trajectory_controller/joint_trajectory'
    assert lbr['wrench_topic'] == 'force_torque_broadcaster/wrench'
    assert kuka['wrench_topic'] == 'external_torque_broadcaster/joint_states'
    assert lbr['joint_prefix'].format(ns='lbr') + '1' == 'lbr_A1'
    assert kuka['lifecycle'] and not lbr['lifecycle']


def test_wrench_from_external_torques_inverts_j_transpose():
    r = load_robot('cleaner')
    q = r.home
    J = r.jacobian(q)
    R = r.fk(q)[:3, :3]
    w_ee = np.array([1.0, -2.0, -12.0, 0.1, 0.0, -0.2])
    w_base = np.concatenate([R @ w_ee[:3], R @ w_ee[3:]])
    tau = J.T @ w_base
    got = wrench_from_external_torques(J, tau, R, damping=1e-4)
    np.testing.assert_allclose(got, w_ee, atol=1e-3)


def _stream(force=12.0, oscillation='none', k=2500.0, bw=15.0, n=50, duration=3.0):
    t = np.linspace(0.0, duration, n)
    q = np.zeros((n, 7))
    poses = np.tile(np.eye(4), (n, 1, 1))
    jp = np.zeros((n, 7, 3))
    jp[:, 0, 2] = 1.0          # joint 1 moves the tool along its z (the normal)
    jp[:, 1, 0] = 1.0          # joint 2 along x (the overlay)
    proc = process(normal_force=force, oscillation=oscillation, frequency_x=6.0,
                             amplitude_x=15.0, stiffness_x=5000.0)
    return ContactStream(t, q, poses, jp, proc, AdmittanceSettings(k, bw, 0.01))


@pytest.mark.parametrize('k_true', [1500.0, 2500.0, 5000.0])
def test_admittance_holds_the_force_on_a_spring_of_unknown_stiffness(k_true):
    """The spring is not the expected 2500 N/m: the integral still finds the set force;
    the measurement is delayed two periods and filtered at 10 Hz, as the estimator."""
    st = _stream()
    dt, x, f_filt = 0.01, 0.0, 0.0
    meas = [0.0, 0.0]
    forces = []
    for i in range(300):
        q = st.step(i * dt, dt, meas[-2])
        x += (q[0] - x) * (1 - math.exp(-dt / 0.01))          # the drive's lag
        f = k_true * max(x, 0.0)
        f_filt += (1 - math.exp(-2 * math.pi * 10 * dt)) * (f - f_filt)
        meas.append(f_filt)
        forces.append(f)
    assert abs(np.median(forces[150:]) - 12.0) < 0.1
    # the feed-forward F / k overshoots by the stiffness ratio on a stiffer spring (hence:
    # set admittance.stiffness to the tool's stiffness, or lower)
    assert max(forces) < 12.0 * max(1.5, 1.1 * k_true / 2500.0)


def test_overlay_is_force_over_stiffness():
    st = _stream(oscillation='sine')
    amp = max(abs(st.overlay(t)[0]) for t in np.linspace(0, 1, 601))
    assert amp == pytest.approx(15.0 / 5000.0, rel=1e-3)        # x = F / S
    assert np.allclose([st.overlay(t)[1:] for t in (0.1, 0.2)], 0.0)


def test_linear_reference_ends_at_the_target():
    a, b = np.zeros(7), np.ones(7)
    np.testing.assert_allclose(linear_reference(a, b, 2.0, 1.0), 0.5 * b)
    np.testing.assert_allclose(linear_reference(a, b, 2.0, 5.0), b)


def test_fake_arm_keeps_its_velocity_and_acceleration_limits():
    from cleaning_cell.tools.fake_lbr import FakeArm  # noqa: PLC0415

    cell = load_config('cell.yaml')
    r = load_robot('holder', cell)
    arm = FakeArm('lbr', [f'lbr_A{i}' for i in range(1, 8)], r, np.full(7, 10.0), 0.01,
                  r.home)
    target = r.home.copy()
    target[0] += 1.0
    # a step: the controller asked to be there at once
    assert arm.command(0.0, arm.names, np.array([0.01]), target[None]) == ''
    dt, v_prev, vmax_seen, amax_seen = 0.002, np.zeros(7), 0.0, 0.0
    for i in range(1, 2001):
        arm.step(i * dt, dt)
        v = arm.qd
        vmax_seen = max(vmax_seen, float(np.abs(v[0])))
        amax_seen = max(amax_seen, float(np.abs(v[0] - v_prev[0]) / dt))
        v_prev = v.copy()
    assert vmax_seen <= r.velocity_limits[0] + 1e-9
    assert amax_seen <= 10.0 + 1e-6
    assert abs(arm.q[0] - target[0]) < 1e-3                    # and it gets there
    assert arm.command(0.0, ['x'] * 7, np.array([1.0]), target[None])   # wrong names
