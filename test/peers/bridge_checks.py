"""Measurements of the KUKA bridge on the fake robots (test/peers/kuka_rig.py), shared by
test/test_kuka_bridge.py and bench/bridge.py: force tracking over a contact pass (the fake's
true spring force against the set point), stop latency, state-loss detection (the fake robot
process frozen with SIGSTOP: no joint states, as when the FRI link drops)."""
from __future__ import annotations

import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))                 # graph_utils
sys.path.insert(0, str(HERE.parent / 'contract'))    # driver_probe, the contract's path helper

from geometry_msgs.msg import WrenchStamped  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from cleaning_cell import conversions as cv  # noqa: E402
from cleaning_cell.qos import SENSOR  # noqa: E402

RIG = HERE / 'kuka_rig.py'


def child_pids(pid: int) -> list[int]:
    """Direct children of a process (from /proc)."""
    out = []
    for task in Path(f'/proc/{pid}/task').iterdir():
        try:
            out += [int(x) for x in (task / 'children').read_text().split()]
        except OSError:
            pass
    return out


def fake_pid(rig_pid: int) -> int:
    """The pid of the rig's fake_lbr process."""
    for c in child_pids(rig_pid):
        try:
            cmd = Path(f'/proc/{c}/cmdline').read_bytes().replace(b'\0', b' ').decode()
        except OSError:
            continue
        if 'cleaning_cell.tools.fake_lbr' in cmd:
            return c
    raise AssertionError(f'no fake_lbr child of {rig_pid}')


@dataclass
class Recorder:
    """Arrival-stamped samples: the fake's true force and the robot's joint states."""

    true_force: list[tuple[float, float]] = field(default_factory=list)    # (t, N)
    holder_states: list[tuple[float, float, np.ndarray]] = field(default_factory=list)

    def attach(self, node) -> None:
        node.create_subscription(
            WrenchStamped, '/fake_lbr/cleaner/true_force',
            lambda m: self.true_force.append((time.time(), -m.wrench.force.z)), SENSOR)
        node.create_subscription(
            JointState, '/lbr_holder/joint_states',
            lambda m: self.holder_states.append(
                (cv.seconds_from_stamp(m.header.stamp), time.time(), np.array(m.velocity))),
            SENSOR)


def contact_pass(probe, rec: Recorder, force: float = 12.0, speed: float = 0.04,
                 x_range=(0.03, 0.09)) -> dict[str, float]:
    """One contact pass as the contract suite runs it (sine 6 Hz, 15 N, on the demo part);
    returns the bridge's result values and the force statistics of the fake's true force while
    in contact (after 0.3 s of ramp-in)."""
    from test_driver_contract import contact_path_on_part  # noqa: PLC0415

    ok = probe.set_params(normal_force=force, oscillation='sine', frequency_x=6.0,
                          amplitude_x=15.0, speed=speed)
    assert all(r.successful for r in ok), [r.reason for r in ok]
    poses = contact_path_on_part(probe, x_range=x_range)
    length = float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())
    times = np.linspace(0.0, length / speed, len(poses))
    rec.true_force.clear()
    t0 = time.time()
    res = probe.send_path(times, poses)
    samples = np.array([f for t, f in rec.true_force if t >= t0]) if rec.true_force else \
        np.zeros(0)
    stamps = np.array([t for t, f in rec.true_force if t >= t0])
    out = {k: res[k] for k in res}
    on = np.flatnonzero(samples > 1.0)
    if on.size:
        start = stamps[on[0]] + 0.3
        stop = stamps[on[-1]]
        win = samples[(stamps >= start) & (stamps <= stop)]
    else:
        win = np.zeros(0)
    out.update(set_force=force, speed=speed, n_samples=int(win.size),
               median=float(np.median(win)) if win.size else float('nan'),
               p5=float(np.percentile(win, 5)) if win.size else float('nan'),
               p95=float(np.percentile(win, 95)) if win.size else float('nan'),
               rms_error=float(np.sqrt(np.mean((win - force) ** 2))) if win.size
               else float('nan'),
               true_peak=float(samples.max()) if samples.size else 0.0,
               contact_time=float(times[-1]))
    return out


def stop_latency(probe, rec: Recorder, seconds: float = 20.0) -> dict[str, float]:
    """Stop a slow holder move once it runs: s from the request to the service reply, to the
    aborted result, the bridge's hold command (its own clock), and the robot's joint velocity
    below 5 % of its value before (the fake's joint-state stamps)."""
    arm = 'holder'
    names = probe.names(arm)
    q0 = probe.settle(arm)
    target = q0.copy()
    target[6] += 0.3 if q0[6] < 2.5 else -0.3
    stamp = probe.stamp()
    probe.pub_traj[arm].publish(cv.joint_trajectory_from_arrays(
        names, np.array([seconds]), target[None], stamp=stamp))
    probe.wait(lambda: np.abs(probe.positions(arm) - q0).max() > 0.003, 30, 'the arm to move')
    time.sleep(0.2)
    rec.holder_states.clear()
    probe.wait(lambda: len(rec.holder_states) > 3, 10, 'joint states')
    v_before = float(np.abs(rec.holder_states[-1][2]).max())
    t_req = time.time()
    reply = probe.call(probe.stop_client)
    t_reply = time.time()
    res = probe.result_for(cv.stamp_id(stamp), 30)
    t_res = time.time()
    probe.wait(lambda: any(t > t_req + 0.2 for t, _, _ in rec.holder_states), 10,
               'joint states after the stop')
    stopped = [t for t, _, v in rec.holder_states
               if t > t_req and np.abs(v).max() < 0.05 * v_before]
    back = probe.send_trajectory(arm, names, [1.0], [q0])
    assert back['outcome'] == 'succeeded', back
    return {'reply': t_reply - t_req, 'result': t_res - t_req,
            'hold_command': float(res.get('hold_latency', 'nan')),
            'arm_stopped': (stopped[0] - t_req) if stopped else float('nan'),
            'velocity_before': v_before, 'outcome': res['outcome'], 'reason': res['reason'],
            'reply_message': reply.message}


def state_loss(probe, rig_pid: int, freeze: float = 1.5,
               state_timeout: float | None = None,
               restore_timeout: float = 2.0) -> dict[str, object]:
    """Freeze the fake robots (SIGSTOP) while the holder moves: s until the bridge aborts the
    motion, the refusal of a new command while frozen, and a command that succeeds after the
    stream is back (SIGCONT). ``state_timeout`` (s): set on the driver once the arm moves (set
    before, a short one can refuse the motion itself when a loaded machine delays one joint
    state message), and ``restore_timeout`` set again once the stream is back."""
    arm = 'holder'
    names = probe.names(arm)
    q0 = probe.settle(arm)
    target = q0.copy()
    target[6] += 0.2 if q0[6] < 2.5 else -0.2
    stamp = probe.stamp()
    probe.pub_traj[arm].publish(cv.joint_trajectory_from_arrays(
        names, np.array([6.0]), target[None], stamp=stamp))
    probe.wait(lambda: np.abs(probe.positions(arm) - q0).max() > 0.003, 30, 'the arm to move')
    if state_timeout is not None:
        ok = probe.set_driver_params({'state_timeout': state_timeout})
        assert ok[0].successful, ok
    pid = fake_pid(rig_pid)
    t_freeze = time.time()
    os.kill(pid, signal.SIGSTOP)
    try:
        res = probe.result_for(cv.stamp_id(stamp), 10)
        t_abort = time.time()
        refused = probe.send_trajectory(arm, names, [1.0], [q0], timeout=10)
        remaining = freeze - (time.time() - t_freeze)
        if remaining > 0:
            time.sleep(remaining)
    finally:
        os.kill(pid, signal.SIGCONT)
    t_cont = time.time()
    if state_timeout is not None:
        probe.set_driver_params({'state_timeout': restore_timeout})

    def fresh():
        s = probe.status
        return s is not None and all(v.message == 'ok' or 'lost' not in v.message
                                     for v in s.status)
    probe.joint_states[arm] = None
    probe.positions(arm)
    time.sleep(0.5)
    q_now = probe.settle(arm)
    after = probe.send_trajectory(arm, names, [1.5], [q0])
    return {'aborted': res, 'detect': t_abort - t_freeze, 'refused': refused,
            'after': after, 'back_after': time.time() - t_cont, 'q_frozen_move': q_now,
            'fresh': fresh()}
