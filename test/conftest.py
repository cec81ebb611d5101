"""Test session isolation: a random ROS domain, localhost-only discovery, logs in a temp folder.

Set before anything imports rclpy, so every node process a test starts inherits them.
"""
from __future__ import annotations

import os
import random
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for path in (ROOT, ROOT / 'test'):  # the package, and test helpers (`from graph_utils import`)
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


def _free_domain() -> str:
    """A domain no other graph on this machine uses (cleaning_cell.tools.free_domain, in its own
    process: this one must not init rclpy before the tests do); a random one if that fails."""
    try:
        out = subprocess.run([sys.executable, '-m', 'cleaning_cell.tools.free_domain'],
                             cwd=ROOT, capture_output=True, text=True, timeout=60).stdout
        return str(int(out.split()[-1]))
    except (OSError, subprocess.SubprocessError, ValueError, IndexError):
        return str(random.SystemRandom().randint(1, 200))


os.environ['ROS_DOMAIN_ID'] = os.environ.get('CLEANING_CELL_TEST_DOMAIN') or _free_domain()
os.environ['ROS_LOG_DIR'] = tempfile.mkdtemp(prefix='cleaning_cell_roslog_')
os.environ.setdefault('PYTHONUNBUFFERED', '1')
