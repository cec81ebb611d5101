"""The job recorder (cleaning_cell/tools/recorder.py): a recorder process on an isolated graph
records what test publishers send, as MCAP (ros2 profile, CDR, ros2msg schemas); read back, the
file has every topic with its type and count, the CDR bytes equal what was published, and one
message of each type decodes (with the file's own definitions) equal to the published one. The
camera topic is throttled. The demo job (run_job.sh) leaves its MCAP beside the report."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from graph_utils import NodeProcess, wait_for

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.graph


def _same(published, decoded, path='msg') -> None:
    """Every field of the published message equals the decoded one (recursively)."""
    if hasattr(published, 'get_fields_and_field_types'):
        for f in published.get_fields_and_field_types():
            _same(getattr(published, f), getattr(decoded, f), f'{path}.{f}')
        return
    if isinstance(published, (list, tuple)) or hasattr(published, 'typecode') or \
            isinstance(published, np.ndarray):
        pub = list(published)
        dec = list(decoded)
        assert len(pub) == len(dec), f'{path}: {len(pub)} != {len(dec)} items'
        for j, (a, b) in enumerate(zip(pub, dec, strict=True)):
            _same(a, b, f'{path}[{j}]')
        return
    if isinstance(published, (bytes, bytearray)):
        if isinstance(decoded, int):                # a `byte` field: rclpy b'\x00', mcap 0
            decoded = bytes([decoded])
        assert bytes(published) == bytes(decoded), path
        return
    if isinstance(published, float):
        assert published == pytest.approx(decoded, rel=1e-6, abs=1e-9), path
        return
    assert published == decoded, f'{path}: {published!r} != {decoded!r}'


def _messages():
    """(topic, message, qos, how many) the test publishes, one of each type the job uses."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import Point, Pose, PoseArray, PoseStamped
    from nav_msgs.msg import Path as PathMsg
    from sensor_msgs.msg import Image, JointState
    from std_msgs.msg import ColorRGBA, String
    from visualization_msgs.msg import Marker, MarkerArray

    from cleaning_cell import conversions as conv
    from cleaning_cell.qos import CAMERA, COMMAND, LATCHED, SENSOR

    status = DiagnosticStatus(level=DiagnosticStatus.OK, name='cell', message='cleaning',
                              values=[KeyValue(key='round', value='1/3'),
                                      KeyValue(key='phase', value='cleaning')])
    pose = PoseStamped()
    pose.header.frame_id = 'world'
    pose.header.stamp.sec, pose.header.stamp.nanosec = 12, 345
    pose.pose.position.x, pose.pose.orientation.w = 0.25, 1.0
    path = PathMsg()
    path.header.frame_id = 'world'
    path.poses = [pose, pose]
    cloud = conv.pointcloud2_from_fields({
        'x': np.arange(5, dtype=np.float32), 'y': np.ones(5, np.float32),
        'z': np.zeros(5, np.float32), 'triangle_id': np.arange(5, dtype=np.uint32),
        'passes': np.array([1, 2, 3, 0, 1], np.uint8)}, 'part', pose.header.stamp)
    marker = Marker(ns='stain', id=3, type=Marker.TRIANGLE_LIST, action=Marker.ADD)
    marker.header.frame_id = 'world'
    marker.points = [Point(x=0.0, y=0.0, z=0.0), Point(x=0.1, y=0.0, z=0.0),
                     Point(x=0.0, y=0.1, z=0.0)]
    marker.colors = [ColorRGBA(r=1.0, g=0.0, b=0.0, a=1.0)] * 3
    markers = MarkerArray(markers=[Marker(action=Marker.DELETEALL), marker])
    joints = JointState(name=[f'holder_joint_{j}' for j in range(1, 8)],
                        position=[0.1 * j for j in range(7)])
    setups = PoseArray(poses=[Pose(), pose.pose])
    setups.header.frame_id = 'world'
    image = Image(height=4, width=6, encoding='rgb8', step=18, data=bytes(range(72)))
    image.header.frame_id = 'camera_color_optical_frame'
    arr = DiagnosticArray(status=[status, status])
    return [('cell/status', status, LATCHED, 3), ('part/pose', pose, LATCHED, 1),
            ('cleaner/contact_path', path, COMMAND, 4), ('stain/patches', cloud, LATCHED, 2),
            ('plan/markers', markers, LATCHED, 1), ('holder/joint_states', joints, SENSOR, 5),
            ('plan/setups', setups, LATCHED, 1), ('trajectory/execute',
                                                  String(data=json.dumps({'a': 1})), COMMAND, 3),
            ('driver/status', arr, SENSOR, 2), ('camera/color/image_raw', image, CAMERA, 20)]


def test_recorder_writes_what_was_published(tmp_path):
    import rclpy
    from rclpy.serialization import deserialize_message

    from cleaning_cell.tools.recorder import info_text, read_messages, summary

    out = tmp_path / 'job.mcap'
    msgs = _messages()
    rclpy.init()
    node = rclpy.create_node('recording_test_publisher')
    try:
        pubs = {t: node.create_publisher(type(m), t, q) for t, m, q, _ in msgs}
        with NodeProcess('cleaning_cell.tools.recorder',
                         ['--out', str(out), '--camera-rate', '2']) as rec:
            wait_for(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values())
                     or not rec.alive(), 30, 'the recorder to subscribe to every topic',
                     spin=lambda: rclpy.spin_once(node, timeout_sec=0.05))
            assert rec.alive(), rec.output()
            time.sleep(0.5)                         # reliable matching completes both ways
            t0 = time.monotonic()
            for k in range(20):
                for t, m, _q, n in msgs:
                    if k < n:
                        pubs[t].publish(m)
                time.sleep(0.05)                    # the camera at 20 Hz for 1 s
            camera_s = time.monotonic() - t0
            time.sleep(1.0)
            rec.stop()
            log = rec.output()
        assert rec.returncode == 0, log
    finally:
        node.destroy_node()
        rclpy.shutdown()
    print(log)
    info = info_text(out)
    print(info)

    s = summary(out)
    for topic in s['channels']:                     # `mcap info` (ours) lists every topic
        assert f'  {topic} ' in info, topic
    assert s['profile'] == 'ros2'
    for topic, m, _q, n in msgs:
        ch = s['channels'][f'/{topic}']
        pkg, name = type(m).__module__.split('.')[0], type(m).__name__
        assert ch['type'] == f'{pkg}/msg/{name}', ch
        assert ch['encoding'] == 'cdr' and ch['schema_encoding'] == 'ros2msg'
        if topic.startswith('camera/'):
            # throttled to 2 Hz: ~camera_s * 2 (+1 for the first), far below the 20 sent
            assert 1 <= ch['count'] <= int(camera_s * 2) + 2, (ch, camera_s)
        else:
            assert ch['count'] == n, (topic, ch)

    # the CDR bytes as published, and one decoded message of each type equal to the original
    from mcap.reader import make_reader
    with open(out, 'rb') as f:
        raw = {}
        for _sch, ch, message in make_reader(f).iter_messages():
            raw.setdefault(ch.topic, message.data)
    decoded = {}
    for topic, _type, _t, msg in read_messages(out):
        decoded.setdefault(topic, msg)
    for topic, m, _q, _n in msgs:
        # (byte equality would compare CDR padding, which a serializer may leave unset)
        assert deserialize_message(raw[f'/{topic}'], type(m)) == m, topic
        _same(m, decoded[f'/{topic}'], topic)


def test_info_cli_and_unfinished_file(tmp_path):
    from cleaning_cell.tools.recorder import McapSink

    out = tmp_path / 'x.mcap'
    sink = McapSink(out)
    sink.channel('/cell/status', 'diagnostic_msgs/msg/DiagnosticStatus')
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.serialization import serialize_message
    sink.write('/cell/status', serialize_message(DiagnosticStatus(name='x')), 1)
    sink.close()
    res = subprocess.run([sys.executable, '-m', 'cleaning_cell.tools.recorder', '--info',
                          str(out)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert '/cell/status' in res.stdout and 'diagnostic_msgs/msg/DiagnosticStatus' in res.stdout
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(out.read_bytes()[:40])
    res = subprocess.run([sys.executable, '-m', 'cleaning_cell.tools.recorder', '--info',
                          str(bad)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and 'Traceback' not in res.stderr, res.stderr


@pytest.mark.slow
def test_demo_job_recording_reads_back(tmp_path):
    """run_job.sh records the job beside the report: every topic the graph published is in the
    MCAP, and the job's cell/status, plan and markers decode."""
    out = tmp_path / 'run'
    res = subprocess.run(['bash', 'scripts/run_job.sh', '--part', 'demo_bowl_single',
                          '--rounds', '1', '--out', str(out)], cwd=ROOT, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode in (0, 1), res.stdout[-3000:] + res.stderr[-3000:]
    mcap = out / 'job.mcap'
    assert mcap.is_file(), 'run_job.sh did not record the job (see scripts/run_job.sh)'
    from cleaning_cell.tools.recorder import info_text, read_messages, summary
    info = info_text(mcap)
    print(info)
    chans = summary(mcap)['channels']
    assert all(f'  {topic} ' in info for topic in chans), info
    for topic in ('/cell/status', '/part/pose', '/stain/patches', '/plan/setups',
                  '/plan/markers', '/trajectory/markers', '/cleaner/contact_path',
                  '/holder/joint_states', '/camera/color/image_raw', '/driver/result',
                  '/trajectory/execute', '/trajectory/result'):
        assert chans.get(topic, {}).get('count', 0) > 0, (topic, sorted(chans))
    phases = [dict((kv.key, kv.value) for kv in m.values).get('phase')
              for t, _ty, _ts, m in read_messages(mcap, ['/cell/status'])]
    assert 'cleaning' in phases and 'observing' in phases, phases
    # one of each type decodes
    seen = {}
    for _t, ty, _ts, m in read_messages(mcap):
        seen.setdefault(ty, m)
    assert {'sensor_msgs/msg/PointCloud2', 'visualization_msgs/msg/MarkerArray',
            'nav_msgs/msg/Path', 'diagnostic_msgs/msg/DiagnosticStatus'} <= set(seen)
    # everything the saved RViz config shows is in the recording and placed in `world`
    import yaml
    rviz = yaml.safe_load((ROOT / 'config' / 'cleaning_cell.rviz').read_text())
    shown = {d['Topic']['Value']: d['Class'] for d in rviz['Visualization Manager']['Displays']
             if 'Topic' in d and d.get('Enabled')}
    last = {}
    for t, _ty, _ts, m in read_messages(mcap, list(shown)):
        last[t] = m
    for topic, cls in shown.items():
        assert topic in last, (topic, 'shown in config/cleaning_cell.rviz, never published')
        m = last[topic]
        if cls.endswith('/Image'):
            continue
        frames = ({mk.header.frame_id for mk in m.markers if mk.action != 3}   # 3: DELETEALL
                  if cls.endswith('MarkerArray') else {m.header.frame_id})
        assert frames == {'world'}, (topic, frames)
    # the stain as seen at each observation: triangles at first; the last one may show none
    # (demo_bowl_single comes clean in its one round)
    seen = [[mk for mk in m.markers if mk.ns == 'stain_passes' and mk.action == 0]
            for _t, _ty, _ts, m in read_messages(mcap, ['/stain/markers'])]
    assert seen and all(st and len(st[0].colors) == len(st[0].points) for st in seen), seen
    assert len(seen[0][0].points) > 0


def test_message_definitions_are_rosbag2s_ros2msg():
    """The schema text: the type's .msg, then each dependency once after 80 '=' and
    'MSG: pkg/msg/Type' (rosbag2's encoding), recursively (Marker -> Header -> Time...)."""
    from cleaning_cell.tools.msgdefs import message_definition

    text = message_definition('visualization_msgs/msg/MarkerArray')
    assert text.startswith('Marker[] markers')
    blocks = text.split('=' * 80 + '\n')
    names = [b.split('\n', 1)[0] for b in blocks[1:]]
    assert names[0] == 'MSG: visualization_msgs/msg/Marker'
    for dep in ('std_msgs/msg/Header', 'builtin_interfaces/msg/Time', 'geometry_msgs/msg/Pose',
                'geometry_msgs/msg/Point', 'std_msgs/msg/ColorRGBA',
                'builtin_interfaces/msg/Duration', 'sensor_msgs/msg/CompressedImage',
                'visualization_msgs/msg/UVCoordinate', 'visualization_msgs/msg/MeshFile'):
        assert names.count(f'MSG: {dep}') == 1, (dep, names)
    with pytest.raises(FileNotFoundError, match='no_such_msgs/msg/X.msg'):
        message_definition('no_such_msgs/msg/X')
