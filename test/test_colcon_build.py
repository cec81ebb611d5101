"""colcon compatibility: build the package in a throwaway workspace, as on a full ROS 2 install.

Checks that colcon sees an ament_python package (not plain `(python)`, which is what happens when
catkin_pkg rejects package.xml), that every executable in setup.py lands in
install/cleaning_cell/lib/cleaning_cell/ (what `ros2 run cleaning_cell <name>` executes), that
config files are installed to share/, and that each executable starts: tools answer --help, nodes
join the ROS graph under their own name and exit 0 on SIGINT.
"""
import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from graph_utils import NodeProcess, wait_for

ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
pytestmark = [pytest.mark.graph, pytest.mark.slow]


def entry_points(kind: str) -> list[str]:
    """Executable names from the NODES or TOOLS list in setup.py."""
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and node.targets[0].id == kind:
            return [ast.literal_eval(e).split('=')[0].strip() for e in node.value.elts]
    raise AssertionError(f'setup.py has no {kind} list')


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    ws = tmp_path_factory.mktemp('colcon_ws')
    pkg = ws / 'src' / 'cleaning_cell'
    pkg.mkdir(parents=True)
    ignore = shutil.ignore_patterns('__pycache__', '*.pyc', '*.egg-info')
    for name in ['package.xml', 'setup.py', 'setup.cfg']:
        shutil.copy(ROOT / name, pkg / name)
    for name in ['resource', 'cleaning_cell', 'config']:
        shutil.copytree(ROOT / name, pkg / name, ignore=ignore)
    colcon = str(VENV_BIN / 'colcon')
    env = dict(os.environ, PATH=f'{VENV_BIN}{os.pathsep}{os.environ["PATH"]}')
    env.pop('PYTHONPATH', None)
    listing = subprocess.run([colcon, 'list'], cwd=ws, env=env, capture_output=True, text=True,
                             timeout=120)
    build = subprocess.run([colcon, 'build', '--event-handlers', 'console_direct-'], cwd=ws,
                           env=env, capture_output=True, text=True, timeout=600)
    return ws, listing, build


def installed_env(ws: Path) -> dict:
    prefix = ws / 'install' / 'cleaning_cell'
    site = prefix / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}' / \
        'site-packages'
    env = dict(os.environ, AMENT_PREFIX_PATH=str(prefix), PYTHONPATH=str(site))
    # run the installed copy, not the checkout on the venv's path
    env['PYTHONNOUSERSITE'] = '1'
    return env


def test_colcon_sees_an_ament_python_package(workspace):
    _, listing, build = workspace
    assert listing.returncode == 0, listing.stderr
    assert '(ros.ament_python)' in listing.stdout, listing.stdout
    assert build.returncode == 0, build.stdout + build.stderr


def test_every_executable_and_config_is_installed(workspace):
    ws, _, _ = workspace
    lib = ws / 'install' / 'cleaning_cell' / 'lib' / 'cleaning_cell'
    names = entry_points('NODES') + entry_points('TOOLS')
    assert names, 'setup.py lists no executables'
    for name in names:
        exe = lib / name
        assert exe.is_file() and os.access(exe, os.X_OK), f'{exe} missing or not executable'
    share = ws / 'install' / 'cleaning_cell' / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'cleaning_cell').is_file()
    assert (share / 'cleaning_cell' / 'package.xml').is_file()
    for cfg in (ROOT / 'config').glob('*.yaml'):
        assert (share / 'cleaning_cell' / 'config' / cfg.name).is_file(), cfg.name


@pytest.mark.parametrize('tool', entry_points('TOOLS'))
def test_installed_tools_start(workspace, tool):
    ws, _, _ = workspace
    exe = ws / 'install' / 'cleaning_cell' / 'lib' / 'cleaning_cell' / tool
    res = subprocess.run([str(exe), '--help'], env=installed_env(ws), capture_output=True,
                         text=True, timeout=120, cwd=ws)
    assert res.returncode == 0, res.stdout + res.stderr
    assert 'usage' in res.stdout.lower()


@pytest.mark.parametrize('node_name', entry_points('NODES'))
def test_installed_nodes_start_and_stop_cleanly(workspace, node_name):
    import rclpy
    ws, _, _ = workspace
    exe = ws / 'install' / 'cleaning_cell' / 'lib' / 'cleaning_cell' / node_name
    proc = NodeProcess(node_name, env=installed_env(ws), executable=[str(exe)]).start()
    rclpy.init()
    probe = rclpy.create_node('colcon_test_probe')
    try:
        wait_for(lambda: node_name in probe.get_node_names() or not proc.alive(), 60,
                 f'node {node_name} to join the graph',
                 spin=lambda: rclpy.spin_once(probe, timeout_sec=0.1))
        assert proc.alive(), proc.output()
    finally:
        probe.destroy_node()
        rclpy.try_shutdown()
        code = proc.stop()
    assert code == 0, proc.output()
