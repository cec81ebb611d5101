"""learn_parameters: learn the operation parameters (§VIII) on the cell by Gaussian-process
regression over exploration and exploitation experiments.

One experiment = one contact stroke with candidate parameters over freshly painted stain on the
test coupon (config/learning.yaml ``part``, held by the holder where the camera sees it): the
coupon is repainted (the sim's ``sim/repaint``; on a real cell an operator, ``--repaint
prompt``), perception observes, the stroke runs through the driver (``<driver_node>/
set_parameters`` + ``cleaner/contact_path``), perception observes again, C_p = the stroke
region's stained area before less after, over before. Every experiment is appended to the
campaign file as it finishes (atomic write); run the same command again to resume a stopped
campaign. At the end: ``OUT/learned_process.yaml`` (process.yaml's keys: give it to the job as
``process_file``), ``OUT/experiments.md`` and plots.

    python -m cleaning_cell.tools.learn_parameters --out report/learning [--n-explore 8]
        [--n-exploit 10] [--campaign FILE] [--driver-node sim_driver] [--cell dds|inprocess]

Exit 0 done, 1 stopped by an experiment's failure (the reason on the last line; the experiments
so far are kept), 2 bad input or no graph.
"""
from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

import numpy as np

from cleaning_cell.config import ConfigError, load_config
from cleaning_cell.core.job.ports import CommandResult
from cleaning_cell.core.params.campaign import Campaign, CampaignError, LearningConfig
from cleaning_cell.core.params.experiment import ExperimentError, StrokeExperiment
from cleaning_cell.core.params.space import ParameterSpaceError
from cleaning_cell.core.paths.oscillation import ProcessParameters
from cleaning_cell.settings.params import learning_from_config
from cleaning_cell.settings.paths import process_from_config
from cleaning_cell.settings.perception import stain_observer


def _joint_move_time(q0: np.ndarray, q1: np.ndarray, vmax: np.ndarray, scale: float = 0.4
                     ) -> float:
    return float(np.max(np.abs(np.asarray(q1) - np.asarray(q0)) / (scale * vmax))) + 0.5


# ---------------------------------------------------------------------- in process (sim)

class InProcessCoupon:
    """A CouponCell over an in-process SimCell and StainObserver (tests, benchmarks)."""

    def __init__(self, part: str = 'test_coupon'):
        from cleaning_cell.configured import (  # noqa: PLC0415
            build_part,
            load_robot,
            sim_cell_from_passes,
        )

        pp = build_part(part)
        self.mesh = pp.mesh
        self.sim = sim_cell_from_passes(pp.mesh.vertices, pp.mesh.faces, pp.stain)
        self._paint = self.sim.thickness()
        cell = load_config('cell.yaml')
        self.observer = stain_observer(pp.mesh, load_config('perception.yaml'), cell)
        self.holder = load_robot('holder', cell)
        self.home = np.asarray(cell.get_vector('robots.cleaner.home', 7), float)
        self.vmax = np.radians(cell.get_vector('robots.cleaner.velocity_limits_deg_s', 7))
        self.fail_observe_at: int | None = None    # tests: the n-th observe fails
        self.observations = 0

    def repaint(self) -> str:
        with self.sim.lock:
            self.sim.stain.thickness[:] = self._paint
            self.sim.stain.damaged[:] = False
            self.sim.stain.version += 1
        return 'repainted (in process)'

    def home_cleaner(self) -> CommandResult:
        q = self.sim.joint_positions('cleaner')
        if np.abs(q - self.home).max() < 1e-3:
            return CommandResult('succeeded')
        return self.sim.move_joints('cleaner', self.sim.joint_names('cleaner'),
                                    [_joint_move_time(q, self.home, self.vmax)], [self.home])

    def observe(self):
        self.observations += 1
        if self.fail_observe_at is not None and self.observations >= self.fail_observe_at:
            raise ExperimentError('perception/observe failed: camera does not answer (test)')
        f = self.sim.capture()
        joints = {a: self.sim.joint_positions(a) for a in ('holder', 'cleaner')}
        prior = self.observer.prior_from_flange(self.holder.fk_world(joints['holder']))
        try:
            o = self.observer.observe(f.rgb, f.points, prior=prior, joints=joints)
        except ValueError as exc:
            raise ExperimentError(f'perception failed: {exc}') from None
        return o.T_world_part, o.passes, float(o.performance.c_p)

    def stroke(self, times, poses, process: ProcessParameters) -> CommandResult:
        return self.sim.run_contact_path(times, poses, process)

    def close(self) -> None:
        self.sim.close()


# ---------------------------------------------------------------------- over DDS

class DdsCoupon:
    """A CouponCell over DDS: the driver contract (any driver; DriverArms), perception's
    ``perception/observe`` + ``stain/patches`` / ``part/pose`` / ``cleaning/performance``, and
    the sim's ``sim/repaint`` (or an operator, ``repaint='prompt'``; 'none' skips it)."""

    def __init__(self, node, driver_node: str, prefixes: dict[str, str], n_faces: int,
                 repaint: str = 'service', service_timeout: float = 60.0):
        from diagnostic_msgs.msg import DiagnosticStatus  # noqa: PLC0415
        from geometry_msgs.msg import PoseStamped  # noqa: PLC0415
        from sensor_msgs.msg import PointCloud2  # noqa: PLC0415
        from std_srvs.srv import Trigger  # noqa: PLC0415

        from cleaning_cell.nodes.driver_client import DriverArms  # noqa: PLC0415
        from cleaning_cell.qos import LATCHED  # noqa: PLC0415

        self.node, self.n_faces, self.repaint_mode = node, n_faces, repaint
        self.timeout = service_timeout
        self.arms = DriverArms(node, prefixes, driver_node)
        cell = load_config('cell.yaml')
        self.home = np.asarray(cell.get_vector('robots.cleaner.home', 7), float)
        self.vmax = np.radians(cell.get_vector('robots.cleaner.velocity_limits_deg_s', 7))
        self.cond = threading.Condition()
        self.latest: dict[str, tuple[int, object]] = {}
        for topic, typ in (('stain/patches', PointCloud2), ('part/pose', PoseStamped),
                           ('cleaning/performance', DiagnosticStatus)):
            node.create_subscription(typ, topic, lambda m, t=topic: self._on(t, m), LATCHED)
        self.observe_client = node.create_client(Trigger, 'perception/observe')
        self.repaint_client = node.create_client(Trigger, 'sim/repaint')
        self._Trigger = Trigger

    def _on(self, topic: str, msg) -> None:
        with self.cond:
            n = self.latest.get(topic, (0, None))[0]
            self.latest[topic] = (n + 1, msg)
            self.cond.notify_all()

    def _count(self, topic: str) -> int:
        with self.cond:
            return self.latest.get(topic, (0, None))[0]

    def _wait_after(self, topic: str, count: int, timeout: float = 10.0):
        deadline = time.monotonic() + timeout
        with self.cond:
            while self.latest.get(topic, (0, None))[0] <= count:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ExperimentError(f'no {topic} within {timeout:g} s after the call')
                self.cond.wait(left)
            return self.latest[topic][1]

    def _call(self, client, name: str):
        if not client.wait_for_service(timeout_sec=self.timeout):
            raise ExperimentError(f'{name} is not available within {self.timeout:g} s')
        done = threading.Event()
        future = client.call_async(self._Trigger.Request())
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(self.timeout):
            raise ExperimentError(f'{name} did not answer within {self.timeout:g} s')
        return future.result()

    def repaint(self) -> str:
        if self.repaint_mode == 'none':
            return 'not repainted (--repaint none)'
        if self.repaint_mode == 'prompt':
            input('Repaint the coupon (fresh stain), then press Enter ... ')
            return 'repainted by the operator'
        res = self._call(self.repaint_client, 'sim/repaint')
        if not res.success:
            raise ExperimentError(f'sim/repaint refused: {res.message}')
        return res.message

    def home_cleaner(self) -> CommandResult:
        q = self.arms.joint_positions('cleaner')
        if np.abs(q - self.home).max() < 1e-3:
            return CommandResult('succeeded')
        return self.arms.move_joints('cleaner', np.array([_joint_move_time(q, self.home,
                                                                           self.vmax)]),
                                     self.home[None])

    def observe(self):
        from cleaning_cell import conversions as cv  # noqa: PLC0415

        topics = ('stain/patches', 'part/pose', 'cleaning/performance')
        counts = {t: self._count(t) for t in topics}
        res = self._call(self.observe_client, 'perception/observe')
        if not res.success:
            raise ExperimentError(f'perception/observe failed: {res.message}')
        patches = self._wait_after('stain/patches', counts['stain/patches'])
        pose = self._wait_after('part/pose', counts['part/pose'])
        perf = self._wait_after('cleaning/performance', counts['cleaning/performance'])
        f = cv.fields_from_pointcloud2(patches, ['triangle_id', 'passes'])
        ids = np.asarray(f['triangle_id'], np.int64)
        if ids.size and ids.max() >= self.n_faces:
            raise ExperimentError(f'stain/patches names triangle {int(ids.max())}, the coupon '
                                  f'has {self.n_faces}: perception runs on another part')
        passes = np.zeros(self.n_faces, np.int64)
        passes[ids] = np.asarray(f['passes'], np.int64)
        values = cv.values_from_diagnostic(perf)
        return (cv.matrix_from_pose(pose.pose), passes,
                float(values.get('C_p', values.get('c_p', 0.0))))

    def stroke(self, times, poses, process: ProcessParameters) -> CommandResult:
        return self.arms.contact_path(times, poses, process)


# ---------------------------------------------------------------------- the tool

def load_learning(config: str, process_file: str, **overrides) -> LearningConfig:
    base = process_from_config(load_config(process_file))
    return learning_from_config(load_config(config), base, **overrides)


def print_experiment(e: dict) -> None:
    x = ', '.join(f'{k}={v:.4g}' for k, v in e['x'].items())
    p = e.get('prediction')
    why = (f"  predicted {p['mean']:.3f}±{p['std']:.3f}, P(>=Y_th) {p['probability']:.2f}"
           if p else '')
    print(f"[{e['index']:2d} {e['phase']:7s}] C_p {e['c_p']:.3f} ({e['outcome']}) "
          f"{x}{why}", flush=True)


def run_campaign(campaign: Campaign, runner, out: Path) -> int:
    """Run to the end; write the outputs. 0 done, 1 an experiment failed (kept so far)."""
    done_before = len(campaign.experiments)
    if done_before:
        print(f'resuming {campaign.path}: {done_before} experiments done', flush=True)
    try:
        campaign.run(runner, log=print_experiment)
    except ExperimentError as exc:
        n = len(campaign.experiments)
        print(f'learn_parameters: experiment {n} failed: {exc}; the {n} experiments so far are '
              f'kept in {campaign.path} (run again to resume)', flush=True)
        if n:
            try:
                from cleaning_cell.core.params.report import write_outputs  # noqa: PLC0415
                write_outputs(campaign, out)
            except (CampaignError, ValueError):
                pass
        return 1
    from cleaning_cell.core.params.report import write_outputs  # noqa: PLC0415

    files = write_outputs(campaign, out)
    learned = campaign.learned()
    print('learned: ' + ', '.join(f'{k} = {v:.4g}' for k, v in learned['x'].items())
          + f" (predicted C_p {learned['predicted_c_p']:.3f} ± "
            f"{learned['predicted_c_p_std']:.3f}); {files['learned']}", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='learn_parameters', description=__doc__.split('\n')[0])
    ap.add_argument('--out', default='report/learning', help='output folder')
    ap.add_argument('--campaign', default=None, help='campaign file (default OUT/campaign.json)')
    ap.add_argument('--config', default='learning.yaml', help='learning YAML (config/)')
    ap.add_argument('--process-file', default='process.yaml',
                    help='process parameters the unlearned fields keep (default process.yaml)')
    ap.add_argument('--n-explore', type=int, default=None)
    ap.add_argument('--n-exploit', type=int, default=None, help='N exploitation experiments')
    ap.add_argument('--y-th', type=float, default=None)
    ap.add_argument('--p-th', type=float, default=None)
    ap.add_argument('--seed', type=int, default=None)
    ap.add_argument('--objective', choices=('c_p', 'rate'), default=None)
    ap.add_argument('--cell', choices=('dds', 'inprocess'), default='dds',
                    help='dds: the graph (any driver); inprocess: a sim cell in this process')
    ap.add_argument('--driver-node', default='sim_driver',
                    help='node holding the driver\'s process.* parameters')
    ap.add_argument('--repaint', choices=('service', 'prompt', 'none'), default='service',
                    help='fresh paint per experiment: sim/repaint, an operator, or none')
    ap.add_argument('--startup-timeout', type=float, default=60.0)
    args, ros_args = ap.parse_known_args(argv)
    out = Path(args.out)
    campaign_file = Path(args.campaign) if args.campaign else out / 'campaign.json'
    try:
        lc = load_learning(args.config, args.process_file, n_explore=args.n_explore,
                           n_exploit=args.n_exploit, y_th=args.y_th, p_th=args.p_th,
                           seed=args.seed, objective=args.objective)
        campaign = Campaign.open(campaign_file, lc.space, lc.settings, lc.stroke, lc.part)
    except (ConfigError, ParameterSpaceError, CampaignError, TypeError) as exc:
        print(f'learn_parameters: {exc}', file=sys.stderr)
        return 2
    from cleaning_cell.configured import build_part  # noqa: PLC0415

    mesh = build_part(lc.part).mesh
    if args.cell == 'inprocess':
        cell = InProcessCoupon(lc.part)
        try:
            return run_campaign(campaign, StrokeExperiment(cell, mesh.vertices, mesh.faces,
                                                           lc.stroke), out)
        finally:
            cell.close()

    import rclpy  # noqa: PLC0415
    from rclpy.executors import MultiThreadedExecutor  # noqa: PLC0415

    import cleaning_cell.qos  # noqa: F401, PLC0415 - the Fast DDS profile before init

    rclpy.init(args=ros_args or None)
    node = rclpy.create_node('learn_parameters')
    cfg = load_config('cell.yaml')
    prefixes = {a: cfg.get_str(f'robots.{a}.joint_prefix') for a in ('holder', 'cleaner')}
    cell = DdsCoupon(node, args.driver_node, prefixes, mesh.n_faces, args.repaint)
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    try:
        deadline = time.monotonic() + args.startup_timeout
        while not (cell.arms.has_state('cleaner') and cell.observe_client.service_is_ready()):
            if time.monotonic() > deadline:
                print(f'learn_parameters: no driver joint states or perception/observe within '
                      f'{args.startup_timeout:g} s', file=sys.stderr)
                return 2
            time.sleep(0.1)
        return run_campaign(campaign, StrokeExperiment(cell, mesh.vertices, mesh.faces,
                                                       lc.stroke), out)
    except KeyboardInterrupt:
        print(f'learn_parameters: interrupted; {len(campaign.experiments)} experiments kept in '
              f'{campaign.path}', flush=True)
        return 1
    finally:
        executor.shutdown(timeout_sec=2.0)
        spin.join(2.0)
        rclpy.try_shutdown()
        node.destroy_node()


if __name__ == '__main__':
    sys.exit(main())
