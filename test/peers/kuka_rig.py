"""The KUKA bridge on the fake robots, as one command for the driver contract suite
(``CLEANING_CELL_DRIVER=kuka_bridge``, test/contract/conftest.py): starts
``cleaning_cell.tools.fake_lbr`` (two fake LBR iiwa on lbr_fri_ros2_stack's topics),
``cleaning_cell.tools.fake_camera`` (the cell camera, its own device) and
``cleaning_cell.nodes.kuka_bridge``, each its own process in this process group; on SIGINT /
SIGTERM (sent to the group) waits for them and exits with the worst code.
Extra arguments: ``--bridge-args ...`` / ``--fake-args ...`` (ROS arguments of each);
``--no-camera``."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time


def main(argv: list[str]) -> int:
    bridge, fake, cur = [], [], None
    camera = '--no-camera' not in argv
    for a in argv:
        if a == '--no-camera':
            continue
        if a in ('--bridge-args', '--fake-args'):
            cur = bridge if a == '--bridge-args' else fake
        elif cur is not None:
            cur.append(a)
    stop = {'sig': None}

    def on_signal(signum, frame):
        stop['sig'] = signum
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    if not any(a.startswith('state_timeout:=') for a in bridge):
        # the shared 2-core CI machine stalls processes for 0.2-0.4 s at times (load 10-20),
        # and once for 1.07 s at the end of a CI run: the contract suite is not about state
        # loss and runs with a looser timeout; test_kuka_bridge checks detection at 0.2 s
        bridge += ['-p', 'state_timeout:=2.0']
    py = sys.executable
    procs = [subprocess.Popen([py, '-m', 'cleaning_cell.tools.fake_lbr', '--ros-args', *fake]),
             subprocess.Popen([py, '-m', 'cleaning_cell.nodes.kuka_bridge', '--ros-args',
                               *bridge])]
    if camera:
        procs.append(subprocess.Popen([py, '-m', 'cleaning_cell.tools.fake_camera']))
    while stop['sig'] is None and all(p.poll() is None for p in procs):
        time.sleep(0.05)
    deadline = time.monotonic() + 3.0   # a group signal reached them too: they end by then
    while stop['sig'] is not None and time.monotonic() < deadline and any(
            p.poll() is None for p in procs):
        time.sleep(0.05)
    for p in procs:                  # a lone signal (to this process only) did not reach them
        if p.poll() is None and stop['sig'] is not None:
            try:
                os.kill(p.pid, stop['sig'])
            except ProcessLookupError:
                pass
    codes = []
    for p in procs:
        try:
            codes.append(p.wait(20))
        except subprocess.TimeoutExpired:
            p.kill()
            codes.append(p.wait(5) or 1)
    if stop['sig'] is None:
        print(f'kuka_rig: a process ended on its own: exit codes {codes}', file=sys.stderr)
        return max(1, *codes)
    return max(codes)


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
