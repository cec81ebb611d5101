"""QoS profiles of the interface contract (ARCHITECTURE §3), shared by every node.

- ``SENSOR``: camera frames and joint states (best effort, keep last 5, volatile).
- ``LATCHED``: plans, poses, stain maps (reliable, transient local, depth 1): a late subscriber
  still gets the last message.
- ``COMMAND``: commands and results (reliable, volatile, depth 10).
- ``CAMERA``: camera topics: reliable so a requested frame is not dropped, depth 2.
"""
import os
from pathlib import Path

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

# Fast DDS shared-memory segments big enough for a camera frame (cleaning_cell/data/fastdds.xml
# says why): set before any participant exists, unless the user chose a profile file.
FASTDDS_PROFILE = Path(__file__).resolve().parent / 'data' / 'fastdds.xml'
if not os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE'):
    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(FASTDDS_PROFILE)

SENSOR = qos_profile_sensor_data

LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

COMMAND = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

CAMERA = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=2,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
