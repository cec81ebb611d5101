"""Test session isolation: a random ROS domain, localhost-only discovery, logs in a temp folder.

Set before anything imports rclpy, so every node process a test starts inherits them.
"""
from __future__ import annotations

import os
import random
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for path in (ROOT, ROOT / 'test'):  # the package, and test helpers (`from graph_utils import`)
    if str(path) not in sys.path:
        sys.path.insert(0, str(path))

os.environ['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(1, 101))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_LOG_DIR'] = tempfile.mkdtemp(prefix='cleaning_cell_roslog_')
os.environ.setdefault('PYTHONUNBUFFERED', '1')
