"""trajectory_generator over DDS: one pass of a small plan executed by the real sim_driver (every
command gets a result, the reported outcome matches), and against a fake driver (this file run
as a script) the refusal and abort paths.

Run as ``python test_trajectory_node.py fake_driver [refuse_index]``: a test-only driver that
answers every command with a driver/result (refusing the command number ``refuse_index``).
"""
import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseArray  # noqa: E402
from nav_msgs.msg import Path as PathMsg  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from cleaning_cell import conversions as cv  # noqa: E402
from cleaning_cell.configured import pass_planner  # noqa: E402
from cleaning_cell.qos import COMMAND, LATCHED  # noqa: E402

pytestmark = pytest.mark.graph
HERE = str(Path(__file__).resolve())
PART = 'demo_bowl_single'   # the single-setup bowl: one small plan in one pose
SETUP = ((0.0, -0.05, 0.40), (-0.3, 0.0, 0.0))   # part pose of the small plan: tilted to the
# cleaner, high enough for the holder's wrist to clear the table


# --------------------------------------------------------------------------- the fake driver

def fake_driver(refuse_index: int = -1) -> None:
    """A driver that answers every command at once (succeeded, or refused for one of them)."""
    from rclpy.node import Node  # noqa: PLC0415

    rclpy.init()
    node = Node('fake_driver', allow_undeclared_parameters=True,
                automatically_declare_parameters_from_overrides=True)
    pub = node.create_publisher(DiagnosticStatus, 'driver/result', COMMAND)
    count, queue = [0], []
    from sensor_msgs.msg import JointState  # noqa: PLC0415

    from cleaning_cell.config import load_config  # noqa: PLC0415
    from cleaning_cell.qos import SENSOR  # noqa: PLC0415

    cell = load_config('cell.yaml')
    q = {a: list(cell.get_vector(f'robots.{a}.home', 7)) for a in ('holder', 'cleaner')}
    names = {a: [f'{cell.get_str(f"robots.{a}.joint_prefix")}{i}' for i in range(1, 8)]
             for a in q}
    pub_js = {a: node.create_publisher(JointState, f'{a}/joint_states', SENSOR) for a in q}

    def states() -> None:          # the arms are where the last trajectory ended
        for a, pub_a in pub_js.items():
            pub_a.publish(cv.joint_state(names[a], np.array(q[a]), np.zeros(7)))

    node.create_timer(0.05, states)

    def answer(topic: str, msg) -> None:
        n, count[0] = count[0], count[0] + 1
        refused = n == refuse_index
        if topic.endswith('joint_trajectory') and not refused and msg.points:
            q[topic.split('/')[0]] = list(msg.points[-1].positions)
        queue.append({'command_id': cv.stamp_id(msg.header.stamp), 'command': topic,
                      'outcome': 'refused' if refused else 'succeeded', 'duration': 0.5,
                      'peak_force': 9.5 if topic.endswith('contact_path') else 0.0,
                      'reason': 'refused by the fake driver' if refused else ''})

    def flush() -> None:       # results wait until the generator (and the probe) listen
        while queue and pub.get_subscription_count() >= 2:
            values = queue.pop(0)
            pub.publish(cv.diagnostic_status('fake_driver/result', 'ok', values['outcome'],
                                             values))
            print(f'fake driver: {values["command"]} {values["command_id"]} '
                  f'{values["outcome"]}', flush=True)

    node.create_timer(0.02, flush)

    for topic, typ in (('holder/joint_trajectory', JointTrajectory),
                       ('cleaner/joint_trajectory', JointTrajectory),
                       ('cleaner/contact_path', PathMsg)):
        node.create_subscription(typ, topic, lambda m, t=topic: answer(t, m), COMMAND)
    print('fake driver ready', flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    if len(sys.argv) > 1 and sys.argv[1] == 'fake_driver':
        fake_driver(int(sys.argv[2]) if len(sys.argv) > 2 else -1)
    sys.exit(0)


# --------------------------------------------------------------------------- helpers

from graph_utils import NodeProcess, wait_for  # noqa: E402

from cleaning_cell.configured import build_part, load_robot  # noqa: E402
from cleaning_cell.core.geometry.transforms import make_transform  # noqa: E402


@pytest.fixture(scope='module')
def small_plan():
    """One setup; the stained triangles within 25 mm of a blob core of the demo part, 1 pass."""
    part = build_part(PART)
    mesh, stain = part.mesh, part.stain
    c = mesh.face_centroids
    T = make_transform(*SETUP)
    planner = pass_planner(mesh, load_robot('cleaner'))
    for f in np.flatnonzero(stain == stain.max()):        # a blob core the cleaner reaches
        ids = np.flatnonzero((np.linalg.norm(c - c[f], axis=1) < 0.025) & (stain > 0))
        expected = planner.plan_pass(T, ids, 1, holder=None)
        if expected.ok and expected.n_segments == 1:
            return mesh, T, ids, expected
    raise AssertionError('no blob core of the demo part is reachable in the test setup')


def plan_messages(mesh, T, ids, passes=1):
    setups = cv.pose_array_from_matrices([T], 'world')
    c = mesh.face_centroids[ids].astype(np.float32)
    fields = {'x': c[:, 0], 'y': c[:, 1], 'z': c[:, 2],
              'triangle_id': ids.astype(np.uint32),
              'setup_index': np.zeros(len(ids), np.int32),
              'passes': np.full(len(ids), passes, np.uint8)}
    return setups, cv.pointcloud2_from_fields(fields, 'part')


class Probe:
    """The test's node: publishes the plan and requests, records results and commands."""

    def __init__(self):
        self.node = rclpy.create_node('trajectory_test_probe')
        n = self.node
        self.pub_setups = n.create_publisher(PoseArray, 'plan/setups', LATCHED)
        self.pub_assign = n.create_publisher(PointCloud2, 'plan/assignment', LATCHED)
        self.pub_req = n.create_publisher(String, 'trajectory/execute', COMMAND)
        self.results, self.driver, self.commands, self.markers = [], [], [], []
        self.sub_result = n.create_subscription(
            String, 'trajectory/result', lambda m: self.results.append(json.loads(m.data)),
            COMMAND)
        n.create_subscription(DiagnosticStatus, 'driver/result',
                              lambda m: self.driver.append(cv.values_from_diagnostic(m)),
                              COMMAND)
        for topic, typ in (('holder/joint_trajectory', JointTrajectory),
                           ('cleaner/joint_trajectory', JointTrajectory),
                           ('cleaner/contact_path', PathMsg)):
            n.create_subscription(typ, topic, lambda m, t=topic: self.commands.append(
                (t, cv.stamp_id(m.header.stamp))), COMMAND)
        n.create_subscription(MarkerArray, 'trajectory/markers', self.markers.append, LATCHED)

    def spin(self):
        rclpy.spin_once(self.node, timeout_sec=0.05)

    def wait(self, cond, timeout, what):
        wait_for(cond, timeout, what, spin=self.spin)

    def request(self, timeout=60.0, **doc):
        doc.setdefault('schema', 'cleaning_cell/trajectory_request')
        doc.setdefault('version', 1)
        rid = doc.setdefault('request_id', f'r{len(self.results)}')
        self.pub_req.publish(String(data=json.dumps(doc)))

        def final():
            return [r for r in self.results
                    if r['request_id'] == rid and r['outcome'] != 'accepted']
        self.wait(lambda: final(), timeout, f'the result of request {rid}')
        return final()[-1]


@pytest.fixture
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


def start_generator(driver='sim_driver', *extra):
    return NodeProcess('cleaning_cell.nodes.trajectory_generator',
                       ['--ros-args', '-p', f'driver_node:={driver}', '-p', f'part:={PART}',
                        '-p', 'process.speed:=0.05', *extra]).start()


def joined(probe, timeout=60.0):
    """The generator and the driver are up: 2 subscribers (driver, probe) per command topic."""
    probe.wait(lambda: probe.pub_req.get_subscription_count() >= 1
               and probe.sub_result.get_publisher_count() >= 1, timeout,
               'the trajectory generator to join the graph')
    probe.wait(lambda: all(probe.node.count_subscribers(t) >= 2 for t in (
        'holder/joint_trajectory', 'cleaner/joint_trajectory', 'cleaner/contact_path',
        'driver/result')) and probe.node.count_publishers('driver/result') >= 1,
        timeout, 'the driver to join the graph')


# --------------------------------------------------------------------------- tests

@pytest.mark.slow
def test_one_pass_of_a_small_plan_on_the_sim_driver(ros, small_plan):
    mesh, T, ids, expected = small_plan
    drv = NodeProcess('cleaning_cell.nodes.sim_driver', ['--ros-args', '-p', 'camera_rate:=0.0',
                                                         '-p', 'state_rate:=20.0',
                                                         '-p', f'part:={PART}']).start()
    gen = start_generator('sim_driver')
    probe = Probe()
    try:
        joined(probe, 90)
        setups, assignment = plan_messages(mesh, T, ids)
        probe.pub_setups.publish(setups)
        probe.pub_assign.publish(assignment)
        # the latched plan can reach a starting generator after the request does (CI, loaded):
        # it refuses with 'no plan yet'; ask again once it has had time to arrive
        for _ in range(10):
            res = probe.request(timeout=240.0, setup_index=0, **{'pass': 1})
            if not res['reason'].startswith('no plan yet'):
                break
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                probe.spin()
        assert res['outcome'] == 'succeeded', (res['reason'], gen.output()[-3000:])
        assert res['schema'] == 'cleaning_cell/trajectory_result' and res['version'] == 1
        assert any(r['request_id'] == res['request_id'] and r['outcome'] == 'accepted'
                   for r in probe.results)                     # acknowledged first
        assert res['holder_moved'] is True
        kinds = [c['kind'] for c in res['commands']]
        assert 'holder' in kinds and kinds.index('holder') < kinds.index('contact')
        assert kinds[-1] == 'retreat'
        # every command got a result, and the report quotes the driver's results
        probe.wait(lambda: len(probe.driver) >= len(probe.commands), 30, 'all driver results')
        assert len(probe.commands) == len(res['commands'])
        by_id = {d['command_id']: d for d in probe.driver}
        sent_ids = [c[1] for c in probe.commands]
        for (topic, cid), c in zip(probe.commands, res['commands'], strict=True):
            d = by_id[cid]
            assert d['outcome'] == c['outcome'] == 'succeeded'
            assert d['command'] == c['command'] == topic
            assert float(d['duration']) == pytest.approx(c['duration'])
        assert len(set(sent_ids)) == len(sent_ids)
        contacts = [c for c in res['commands'] if c['kind'] == 'contact']
        assert all(c['peak_force'] > 0 for c in contacts)          # the tool pressed
        # the reported plan is the core planner's (on the part where the holder holds it)
        plan = res['plan']
        assert plan['contact_segments'] == expected.n_segments == len(contacts)
        assert plan['target_patches'] == len(ids)
        assert plan['unreachable_patch_ids'] == []
        probe.wait(lambda: probe.markers and any(
            m.ns.endswith('/contact') for m in probe.markers[-1].markers), 10, 'markers')
        # the same setup again: the holder already presents the part, only the cleaner moves
        again = probe.request(timeout=240.0, request_id='again', setup_index=0, **{'pass': 1})
        assert again['outcome'] == 'succeeded', again['reason']
        assert again['holder_moved'] is False
        assert 'holder' not in [c['kind'] for c in again['commands']]
        # a re-sent request is answered again, not executed again
        n = len(probe.commands)
        same = probe.request(timeout=30.0, request_id='again', setup_index=0, **{'pass': 1})
        assert same == again and len(probe.commands) == n
    finally:
        probe.node.destroy_node()
        codes = [gen.stop(), drv.stop()]
    assert codes == [0, 0], gen.output()[-2000:] + drv.output()[-2000:]


def test_requests_refused_with_reasons_and_a_refused_command_recovered_from(ros, small_plan):
    mesh, T, ids, expected = small_plan
    drv = NodeProcess('fake_driver', ['fake_driver', '3'],
                      executable=[sys.executable, HERE]).start()
    gen = start_generator('fake_driver', '-p', 'prefetch:=false')
    probe = Probe()
    try:
        joined(probe)
        r = probe.request(setup_index=0, **{'pass': 1})
        assert r['outcome'] == 'refused' and r['reason'].startswith('no plan yet')
        setups, assignment = plan_messages(mesh, T, ids, passes=2)
        probe.pub_setups.publish(setups)
        probe.pub_assign.publish(assignment)
        assert 'outside the plan' in probe.request(setup_index=3, **{'pass': 1})['reason']
        assert probe.request(setup_index=0, **{'pass': 3})['reason'] == (
            'setup 0 needs 2 passes: no pass 3')
        assert 'must be an integer' in probe.request(setup_index='0', **{'pass': 1})['reason']
        assert 'version' in probe.request(version=2, setup_index=0, **{'pass': 1})['reason']
        assert "action 'dance'" in probe.request(action='dance')['reason']
        # the fake driver refuses its 4th command: the pass goes on after it, 'partial'
        r = probe.request(setup_index=0, **{'pass': 1})
        assert r['outcome'] == 'partial', r
        outcomes = [c['outcome'] for c in r['commands']]
        assert outcomes.count('refused') == 1 and outcomes[3] == 'refused'
        assert all(o == 'succeeded' for o in outcomes[4:])
        assert 'refused by the fake driver' in r['reason']
        assert r['commands'][-1]['kind'] == 'retreat'
        assert r['plan']['contact_segments'] == expected.n_segments
        # the next request runs; parking brings both arms home
        r2 = probe.request(setup_index=0, **{'pass': 2})
        assert r2['outcome'] == 'succeeded', r2
        park = probe.request(action='park')
        assert park['outcome'] == 'succeeded', park
        assert {c['kind'] for c in park['commands']} <= {'park'}
        # a pressing force over the part's damage limit: refused with the limit's source
        from rclpy.parameter import Parameter  # noqa: PLC0415
        from rclpy.parameter_client import AsyncParameterClient  # noqa: PLC0415

        params = AsyncParameterClient(probe.node, 'trajectory_generator')
        probe.wait(params.services_are_ready, 30, 'the generator parameter services')
        fut = params.set_parameters([Parameter('process.normal_force', value=95.0)])
        probe.wait(fut.done, 30, 'set_parameters')
        res = fut.result().results[0]
        assert not res.successful and res.reason.startswith(
            "process.normal_force 95 N is over the part's force limit 40 N ("), res.reason
        # a setup pose outside the cell: rejected with its value, the previous plan stays
        far = cv.pose_array_from_matrices([make_transform((1e300, 0.0, 0.4))], 'world')
        probe.pub_setups.publish(far)
        wait_for(lambda: 'plan/setups rejected: setup 0 at [1e+300, 0.0, 0.4] m is outside '
                         'the cell' in gen.output(), 20.0, 'the far setup refused')
        assert probe.request(setup_index=0, **{'pass': 3})['reason'] == (
            'setup 0 needs 2 passes: no pass 3')
        # an empty assignment (a clean part) is a plan with nothing in it, not "no plan yet"
        probe.pub_setups.publish(setups)
        probe.pub_assign.publish(plan_messages(mesh, T, np.zeros(0, np.int64))[1])
        wait_for(lambda: 'assignment: 0 patches in 0 setups' in gen.output(), 20.0,
                 'the empty assignment')
        r = probe.request(setup_index=0, **{'pass': 1})
        assert r['outcome'] == 'refused' and r['reason'] == (
            'the plan has nothing to clean (0 patches uncoverable, none assigned to a setup): '
            'no pass 1 in setup 0'), r
    finally:
        probe.node.destroy_node()
        codes = [gen.stop(), drv.stop()]
    assert codes == [0, 0], gen.output()[-2000:] + drv.output()[-2000:]


def test_a_start_up_force_over_the_parts_limit_is_one_line_exit_2():
    import subprocess  # noqa: PLC0415

    run = subprocess.run([sys.executable, '-m', 'cleaning_cell.nodes.trajectory_generator',
                          '--ros-args', '-p', 'process.normal_force:=95.0'],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2, run.stderr
    errors = [ln for ln in run.stderr.splitlines() if ln and not ln.startswith('[INFO]')]
    assert errors == [
        "trajectory_generator: parameter process.normal_force = 95 N is over the part's force "
        f"limit 40 N ({Path(__file__).resolve().parents[1] / 'config' / 'process.yaml'} "
        "part.force_limit)"], run.stderr
