"""cell_inspect (the ros2 topic/service/param stand-in over rclpy's graph API) against a running
graph: a real cell_manager node (latched cell/status, parameters, Trigger services) and a test
node publishing at a known rate and serving a Trigger."""
from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import pytest
import yaml
from graph_utils import NodeProcess, wait_for

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.graph


def inspect(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    if args[0] != '--wait':
        args = ('--wait', '8', *args)          # a loaded machine discovers slowly
    return subprocess.run([sys.executable, '-m', 'cleaning_cell.tools.cell_inspect', *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope='module')
def graph(tmp_path_factory):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from cleaning_cell.qos import COMMAND

    folder = tmp_path_factory.mktemp('inspect') / 'job'
    rclpy.init()
    node = rclpy.create_node('inspect_test')
    pub = node.create_publisher(String, 'test/rate', COMMAND)
    node.create_timer(0.05, lambda: pub.publish(String(data='tick')))       # 20 Hz
    calls = []

    def ping(_req, res):
        calls.append(1)
        res.success, res.message = True, f'pong {len(calls)}'
        return res
    node.create_service(Trigger, 'test/ping', ping)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    spinner = threading.Thread(target=ex.spin, daemon=True)
    spinner.start()
    cm = NodeProcess('cleaning_cell.nodes.cell_manager', [
        '--ros-args', '-p', 'part:=demo_bowl_single', '-p', f'job_folder:={folder}']).start()
    try:
        wait_for(lambda: node.count_publishers('cell/status') >= 1 or not cm.alive(), 60,
                 'cell_manager to publish cell/status')
        assert cm.alive(), cm.output()
        yield calls
    finally:
        code = cm.stop()
        ex.shutdown()
        spinner.join(5)
        node.destroy_node()
        rclpy.try_shutdown()
        assert code == 0, cm.output()


def test_lists_the_graph(graph):
    # discovery of another process's entities can lag on a loaded machine: up to 6 looks
    for _ in range(6):
        res = inspect('topics', '-v')
        if '/test/rate [std_msgs/msg/String]' in res.stdout and '/cell/status [' in res.stdout:
            break
    assert res.returncode == 0, res.stderr
    out = res.stdout
    print(out)
    assert '/cell/status [diagnostic_msgs/msg/DiagnosticStatus]' in out
    block = out.split('/cell/status [')[1].split('\n/')[0]
    assert '/cell_manager: reliable, transient_local' in block, block
    assert '/trajectory/execute [std_msgs/msg/String]' in out
    assert '/test/rate [std_msgs/msg/String]' in out
    # discovery of another process's entities can lag on a loaded machine: up to 6 looks
    for _ in range(6):
        res = inspect('nodes')
        if {'/cell_manager', '/inspect_test'} <= set(res.stdout.split()):
            break
    assert res.returncode == 0 and {'/cell_manager', '/inspect_test'} <= set(
        res.stdout.split()), res.stdout + res.stderr
    for _ in range(6):             # discovery can lag on a loaded machine
        res = inspect('services')
        if ('/test/ping [std_srvs/srv/Trigger]' in res.stdout
                and '/cell_manager/start_job [std_srvs/srv/Trigger]' in res.stdout):
            break
    assert '/cell_manager/start_job [std_srvs/srv/Trigger]' in res.stdout, res.stdout
    assert '/test/ping [std_srvs/srv/Trigger]' in res.stdout, res.stdout


def test_echoes_cell_status_once_as_yaml(graph):
    res = inspect('echo', 'cell/status')
    assert res.returncode == 0, res.stderr
    print(res.stdout)
    docs = [d for d in yaml.safe_load_all(res.stdout) if d]
    assert len(docs) == 1
    msg = docs[0]
    assert msg['name'] == 'cell_manager' and msg['level'] == 0
    assert {'key': 'phase', 'value': 'idle'} in msg['values']
    res = inspect('--wait', '1', 'echo', 'no/such/topic', '--timeout', '1')
    assert res.returncode == 1 and 'no publisher of /no/such/topic' in res.stderr


def test_rate_service_call_and_parameters(graph):
    res = inspect('hz', 'test/rate', '--window', '3')
    assert res.returncode == 0, res.stderr
    rate = float(res.stdout.split('average rate ')[1].split()[0])
    assert 14.0 < rate < 24.0, res.stdout
    res = inspect('call', 'test/ping')
    assert res.returncode == 0, res.stderr
    assert yaml.safe_load(res.stdout) == {'success': True, 'message': 'pong 1'}
    assert graph == [1]
    res = inspect('params', 'cell_manager')
    assert res.returncode == 0, res.stderr
    assert {'part', 'rounds', 'job_folder'} <= set(res.stdout.split())
    res = inspect('param', 'cell_manager', 'part', 'rounds')
    assert res.returncode == 0, res.stderr
    assert yaml.safe_load(res.stdout) == {'part': 'demo_bowl_single', 'rounds': 3}
    res = inspect('param', 'cell_manager', 'no_such_parameter')
    assert res.returncode == 1 and 'no parameter' in res.stderr


def test_job_client_waits_for_servers_not_for_names_a_client_put_in_the_graph(graph, tmp_path):
    """cell_manager alone: its clients put perception/observe, setup_planner/plan ... in the
    graph's service names, but nothing serves them; job_client must not start the job."""
    res = subprocess.run([sys.executable, '-m', 'cleaning_cell.tools.job_client', '--out',
                          str(tmp_path / 'r'), '--startup-timeout', '6'], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stdout + res.stderr
    line = [ln for ln in res.stdout.splitlines() if 'nodes not up within 6 s' in ln]
    assert line, res.stdout
    assert 'perception (no service perception/observe)' in line[0], line[0]
    assert 'cell_manager' not in line[0] and 'start_job: ' not in res.stdout, res.stdout
