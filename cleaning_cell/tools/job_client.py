"""job_client: start the graph's job and follow it (what scripts/run_job.sh runs after starting
the nodes). Waits until every node of the job is up, calls ``cell_manager/start_job``, prints
each ``cell/status`` change, keeps perception's debug images, and when the job ends writes the
report from the job state the coordinator saved and the evaluation-only ground truth it
recorded. Exit 0 when the part came clean, 1 when the job stopped before, 2 on a graph problem.

    python -m cleaning_cell.tools.job_client --out report [--timeout 900]
"""
from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np

#: what each node of the job offers, to know it is up: (node, kind, name)
REQUIRED = (('driver', 'service', 'driver/stop'),
            ('perception', 'service', 'perception/observe'),
            ('setup_planner', 'service', 'setup_planner/plan'),
            ('trajectory_generator', 'service', 'trajectory_generator/cancel'),
            ('cell_manager', 'service', 'cell_manager/start_job'))


def evaluation_from_gt(ev: dict, areas: np.ndarray, volume0: float) -> dict:
    """Ground-truth figures (evaluation only) from the recorded per-triangle passes left."""
    p = np.asarray(ev.get('gt_passes', []), float)
    if p.shape != areas.shape:
        return {}
    needs, trace = p >= 0.5, p > 0.05
    out = {'faces_needing_a_pass': int(needs.sum()),
           'area_needing_a_pass_cm2': float(areas[needs].sum() * 1e4),
           'area_with_traces_cm2': float(areas[trace].sum() * 1e4),
           'paint_volume_left': float((p * areas).sum()) / volume0 if volume0 > 0 else 0.0}
    out.update({k: float(ev[k]) for k in ('pose_error_mm', 'pose_error_deg') if k in ev})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='job_client', description=__doc__.split('\n')[0])
    ap.add_argument('--out', default='report', help='report folder (default: report)')
    ap.add_argument('--job-folder', default=None, help='the cell_manager job_folder '
                    '(default: OUT/job)')
    ap.add_argument('--part', default=None, help='part name (parts.yaml) for the report')
    ap.add_argument('--part-folder', default=None, help='a prepared part folder '
                    '(prepare_part) for the report, instead of --part')
    ap.add_argument('--timeout', type=float, default=900.0, help='s for the whole job')
    ap.add_argument('--startup-timeout', type=float, default=90.0,
                    help='s to wait for the nodes to come up')
    args, ros_args = ap.parse_known_args(argv)
    out = Path(args.out)
    folder = Path(args.job_folder) if args.job_folder else out / 'job'

    import rclpy  # noqa: PLC0415
    from diagnostic_msgs.msg import DiagnosticStatus  # noqa: PLC0415
    from rclpy.executors import ExternalShutdownException  # noqa: PLC0415
    from sensor_msgs.msg import Image  # noqa: PLC0415
    from std_srvs.srv import Trigger  # noqa: PLC0415

    from cleaning_cell import conversions as cv  # noqa: PLC0415
    from cleaning_cell.qos import LATCHED  # noqa: PLC0415

    t0 = time.monotonic()
    lines: list[str] = []

    def say(text: str) -> None:
        line = f'[{time.monotonic() - t0:7.1f} s] {text}'
        print(line, flush=True)
        lines.append(line)

    rclpy.init(args=ros_args or None)
    node = rclpy.create_node('job_client')
    images: list = []
    status: dict = {}
    lock = threading.Lock()

    def on_status(msg: DiagnosticStatus) -> None:
        values = cv.values_from_diagnostic(msg)
        with lock:
            if values.get('phase') != status.get('phase') or msg.message != status.get('_msg'):
                say(f'cell/status: {msg.message}')
            status.clear()
            status.update(values, _msg=msg.message)

    def on_debug(msg: Image) -> None:
        images.append((f'observation {len(images)}', cv.rgb_from_image(msg)))

    node.create_subscription(DiagnosticStatus, 'cell/status', on_status, LATCHED)
    node.create_subscription(Image, 'perception/debug_image', on_debug, LATCHED)
    code = 2
    try:
        deadline = time.monotonic() + args.startup_timeout
        missing = list(REQUIRED)
        while missing and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.2)
            # a server of each (a client, such as cell_manager's of perception/observe, also
            # puts a service's name in the graph)
            missing = [r for r in REQUIRED if node.count_services('/' + r[2]) == 0]
        if missing:
            say('nodes not up within {:g} s: {}'.format(
                args.startup_timeout, ', '.join(f'{n} (no {k} {s})' for n, k, s in missing)))
            return 2
        say('graph up: ' + ', '.join(n for n, _, _ in REQUIRED))
        client = node.create_client(Trigger, 'cell_manager/start_job')
        client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(Trigger.Request())
        rclpy.spin_until_future_complete(node, future, timeout_sec=30.0)
        if not future.done() or not future.result().success:
            say(f'start_job refused: {future.result().message if future.done() else "timeout"}')
            return 2
        say(f'start_job: {future.result().message}')
        deadline = time.monotonic() + args.timeout
        while time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.2)
            with lock:
                phase = status.get('phase')
            if phase in ('done', 'error'):
                break
        else:       # stop the robot, keep what was done: the report of a stopped job, exit 1
            say(f'the job did not end within {args.timeout:g} s: abort_job')
            abort = node.create_client(Trigger, 'cell_manager/abort_job')
            if abort.wait_for_service(timeout_sec=5.0):
                rclpy.spin_until_future_complete(node, abort.call_async(Trigger.Request()),
                                                 timeout_sec=10.0)
            end = time.monotonic() + 20.0
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.2)
                with lock:
                    if status.get('phase') in ('done', 'error'):
                        break
            write(out, folder, args.part_folder or args.part, images, lines,
                  time.monotonic() - t0, say)
            say(f'stopped: the job did not end within {args.timeout:g} s')
            return 1
        for _ in range(10):                  # the last debug image may still be on its way
            rclpy.spin_once(node, timeout_sec=0.05)
        code = write(out, folder, args.part_folder or args.part, images, lines,
                     time.monotonic() - t0, say)
    except (KeyboardInterrupt, ExternalShutdownException):
        say('interrupted')
        code = 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return code


def write(out: Path, folder: Path, part: str | None, images, lines, wall: float, say) -> int:
    """The report from the saved job state; 0 clean, 1 stopped early."""
    from cleaning_cell.configured import build_part, demo_part_name  # noqa: PLC0415
    from cleaning_cell.core.geometry.parts import load_prepared_part  # noqa: PLC0415
    from cleaning_cell.core.job.sequencer import JobStore  # noqa: PLC0415
    from cleaning_cell.report import write_report  # noqa: PLC0415

    state = JobStore(folder).load()
    if state is None:
        say(f'no job state in {folder}')
        return 2
    name = part or state['settings'].get('part') or demo_part_name()
    if (Path(name) / 'part.json').is_file():      # a prepared part folder (--part-folder)
        prepared = load_prepared_part(name)
        name = prepared.mesh.name
    else:
        prepared = build_part(name)
    areas = np.asarray(prepared.mesh.face_areas)
    volume0 = float((prepared.stain * areas).sum())
    for o in state['observations']:
        ev = evaluation_from_gt(o.get('evaluation') or {}, areas, volume0)
        o['evaluation'] = ev or None
    summary = write_report(out, state, name, wall, images, lines, {'mode': 'graph'})
    (out / 'job_state_final.json').write_text(json.dumps(
        {k: v for k, v in state.items() if k != 'observations'}, indent=1, default=float))
    say(f'report: {out / "report.md"} (stained area removed: '
        f'{summary["true_stained_area_removed_fraction"]:.1%}); {state["end_reason"]}')
    return 0 if state.get('clean') else 1


if __name__ == '__main__':
    sys.exit(main())
