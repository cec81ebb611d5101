"""Sim driver only (skipped for another driver), issue 17: commands with a zero stamp get
distinct ids, start-up-only parameters are read-only, a bad oscillation is refused, and
driver/stop names what it stopped and stops a running motion within 0.5 s."""
from __future__ import annotations

import os
import time

import numpy as np
import pytest

pytest.importorskip('rclpy')
from builtin_interfaces.msg import Time  # noqa: E402

from cleaning_cell import conversions as cv  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.slow,
              pytest.mark.skipif('CLEANING_CELL_DRIVER' in os.environ,
                                 reason='the sim driver\'s own behaviour')]


def test_commands_with_a_zero_stamp_get_distinct_ids(driver):
    _, probe = driver
    arm = 'holder'
    names = probe.names(arm)
    q = probe.settle(arm)
    probe.results.clear()
    for _ in range(2):
        probe.pub_traj[arm].publish(cv.joint_trajectory_from_arrays(
            names, np.array([0.2]), q[None], stamp=Time()))

    def zero_ids():
        ids = [cv.values_from_diagnostic(r).get('command_id', '') for r in probe.results]
        return [i for i in ids if i.startswith('0.000000000')]
    probe.wait(lambda: len(zero_ids()) >= 2, 30, 'two results of zero-stamp commands')
    ids = zero_ids()
    assert len(set(ids)) == len(ids) == 2, ids
    assert all(i.startswith('0.000000000#') for i in ids), ids


@pytest.mark.parametrize('name,value', [('state_rate', 10.0), ('camera_rate', 2.0),
                                        ('part', 'puma_hyperboloid'), ('part_folder', '/tmp'),
                                        ('state_file', '/tmp/x.npz')])
def test_start_up_parameters_are_read_only(driver, name, value):
    _, probe = driver
    res = probe.set_driver_params({name: value})
    assert not res[0].successful, (name, res[0])
    assert 'read-only' in res[0].reason or 'read only' in res[0].reason, res[0].reason


def test_unknown_oscillation_is_refused_with_the_allowed_values(driver):
    _, probe = driver
    res = probe.set_params(oscillation='square')
    assert not res[0].successful
    assert "'square'" in res[0].reason and "'sine'" in res[0].reason, res[0].reason


def test_stop_names_the_motion_and_stops_it_within_half_a_second(driver):
    proc, probe = driver
    for sub in list(probe.node.subscriptions):     # this probe then measures the driver, not
        if sub.topic_name.startswith('/camera'):   # its own decoding of camera frames
            probe.node.destroy_subscription(sub)
    arm = 'holder'
    names = probe.names(arm)
    q0 = probe.settle(arm)
    latencies, own = [], []
    probe.set_driver_params({'realtime': True})
    try:
        for _ in range(5):
            target = q0.copy()
            target[6] += 0.3 if q0[6] < 2.5 else -0.3
            stamp = probe.stamp()
            probe.pub_traj[arm].publish(cv.joint_trajectory_from_arrays(
                names, np.array([20.0]), target[None], stamp=stamp))
            probe.wait(lambda: np.abs(probe.positions(arm) - q0).max() > 0.002, 30,
                       'the arm to move')
            sid = cv.stamp_id(stamp)
            t0 = time.monotonic()
            reply = probe.call(probe.stop_client)
            res = probe.result_for(sid, 30)
            latencies.append(time.monotonic() - t0)
            own.append(float(res['stop_latency']))      # the driver's: request -> result
            assert reply.success
            assert reply.message.startswith(f'stopped {arm}/joint_trajectory {sid}'), \
                reply.message
            assert res['outcome'] == 'aborted' and 'stop' in res['reason'], res
            back = probe.send_trajectory(arm, names, [1.0], [q0])
            assert back['outcome'] == 'succeeded', back
    finally:
        probe.set_driver_params({'realtime': False})
    print(f'stop latency (request -> aborted result): '
          f'{", ".join(f"{x * 1000:.0f} ms" for x in latencies)}; in the driver '
          f'{", ".join(f"{x * 1000:.0f} ms" for x in own)}')
    assert max(latencies) < 0.5, latencies
    assert max(own) < 0.5, own
    reply = probe.call(probe.stop_client)
    assert reply.message.startswith('stopped nothing'), reply.message
    assert proc.alive()
