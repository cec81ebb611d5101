"""KUKA bridge on the fake LBR iiwa arms (issue 13): force tracking over contact passes (the fake's
true spring force against the set point), driver/stop latency, state-loss detection. Starts
test/peers/kuka_rig.py (fake_lbr + fake_camera + kuka_bridge, three processes over DDS on an
isolated domain). Writes section 'bridge' of BENCHMARKS.md ("KUKA bridge").

    .venv/bin/python bench/bridge.py [--passes 3] [--stops 5]
"""
from __future__ import annotations

import argparse
import os
import random
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'test'))
sys.path.insert(0, str(ROOT / 'test' / 'peers'))
sys.path.insert(0, str(ROOT / 'test' / 'contract'))
os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 101)))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ['CLEANING_CELL_DRIVER_NODE'] = 'kuka_bridge'

from bench.report import machine, markdown_table, write_section  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--passes', type=int, default=3)
    ap.add_argument('--stops', type=int, default=5)
    ap.add_argument('--losses', type=int, default=3)
    args = ap.parse_args()
    import bridge_checks as bc  # noqa: PLC0415
    import rclpy  # noqa: PLC0415
    from test_kuka_bridge import start_rig, stop_rig  # noqa: PLC0415

    load0 = os.getloadavg()
    proc, probe, rec = start_rig()
    passes, stops, losses = [], [], []
    try:
        for force, speed in [(12.0, 0.04), (20.0, 0.04), (12.0, 0.02)][:max(1, args.passes)]:
            r = bc.contact_pass(probe, rec, force=force, speed=speed)
            passes.append(r)
            print(f"pass F={force} v={speed}: {r['outcome']} median {r['median']:.2f} N")
        for _ in range(args.stops):
            stops.append(bc.stop_latency(probe, rec))
            print(f"stop: {stops[-1]['result'] * 1000:.1f} ms")
        for _ in range(args.losses):
            losses.append(bc.state_loss(probe, proc.proc.pid, state_timeout=0.2))
            print(f"loss: {losses[-1]['detect'] * 1000:.0f} ms")
    finally:
        stop_rig(proc, probe)
        if rclpy.ok():
            rclpy.try_shutdown()
    load1 = os.getloadavg()

    def ms(x: float) -> str:
        return f'{x * 1000:.1f}'
    rows = [[f"{float(r['set_force']):g}", f"{r['speed']:g}",
             r['outcome'], f"{r['median']:.2f}", f"{r['median'] - r['set_force']:+.2f}",
             f"{r['p5']:.1f} – {r['p95']:.1f}", f"{r['rms_error']:.2f}",
             f"{float(r['peak_force']):.1f}", f"{float(r.get('median_force', 'nan')):.2f}",
             r['n_samples']] for r in passes]
    force_table = markdown_table(
        ['set N', 'speed m/s', 'outcome', 'median N (true)', 'error N', 'p5 – p95 N',
         'RMS error N', 'peak N (bridge)', 'median N (bridge)', 'samples'], rows)

    def med(key: str) -> float:
        vals = [s[key] for s in stops if s[key] == s[key]]
        return statistics.median(vals) if vals else float('nan')
    stop_table = markdown_table(
        ['measure', 'median ms', 'max ms'],
        [['request → hold command to the controller (in the bridge)', ms(med('hold_command')),
          ms(max(s['hold_command'] for s in stops))],
         ['request → driver/stop reply (probe)', ms(med('reply')),
          ms(max(s['reply'] for s in stops))],
         ['request → `aborted` result (probe)', ms(med('result')),
          ms(max(s['result'] for s in stops))],
         ['request → arm at rest (< 5 % of its speed, fake joint-state stamps)',
          ms(med('arm_stopped')), ms(max(s['arm_stopped'] for s in stops))]])
    loss_table = markdown_table(
        ['run', 'freeze → motion aborted ms', 'command while frozen', 'command after'],
        [[i + 1, f"{r['detect'] * 1000:.0f}", f"{r['refused']['outcome']}",
          f"{r['after']['outcome']}"] for i, r in enumerate(losses)])
    reason = losses[0]['aborted']['reason'] if losses else ''
    body = (
        f'Machine: {machine()}. Load average {load0[0]:.1f} before, {load1[0]:.1f} after (the '
        'machine is shared: the numbers include other people\'s load).\n\n'
        '`bench/bridge.py`: `kuka_bridge` on `fake_lbr` (two fake LBR iiwa 14 on '
        'lbr_fri_ros2_stack\'s topics: joint_trajectory_controller semantics, 100 Hz joint '
        'states, first-order drive lag 10 ms, data-sheet velocity limits, 10 rad/s² '
        'acceleration, a 2500 N/m contact spring, the force estimate low-passed at 10 Hz with '
        'the stack\'s 2 N dead band and 0.3 N noise) and `fake_camera`, three processes over '
        'DDS. Contact passes: the contract suite\'s path on the demo part (6 cm, sine '
        'oscillation 6 Hz, 15 N against 5000 N/m: 3 mm overlay); "true" = the fake\'s spring '
        'force, over the pass after 0.3 s of touch-down.\n\n'
        f'### Force tracking\n\n{force_table}\n\n'
        f'### driver/stop ({len(stops)} stops of a slow holder move)\n\n{stop_table}\n\n'
        'The bridge sends the hold (the arm\'s commanded position now, one control period to '
        'get there) from the service callback; the rest of "arm at rest" is the fake\'s 10 ms '
        'drive lag (3 time constants to 5 %) and its 100 Hz state rate.\n\n'
        f'### State-stream loss ({len(losses)} runs, state_timeout 0.2 s)\n\n'
        'The fake robot process frozen with SIGSTOP while the holder moves (no joint states, '
        'as when the FRI link drops), SIGCONT after 1.5 s.\n\n'
        f'{loss_table}\n\nReason given: "{reason}".\n')
    write_section('bridge', '## KUKA bridge (`bench/bridge.py`)\n\n' + body)
    print(f'wrote section "bridge" of BENCHMARKS.md ({machine()})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
