"""record_job: record the graph's traffic into one MCAP file (what ``scripts/run_job.sh`` runs
beside the nodes; the file goes beside the report).

The recorder discovers topics with the graph API (``get_topic_names_and_types``, every
``discovery_period`` s), subscribes to each with a raw (serialized) subscription, so the CDR
bytes are written exactly as they came, and writes them with the ``ros2`` MCAP profile: one
schema per type (encoding ``ros2msg``, the complete message definition from the installed
``.msg`` files), one channel per topic (``cdr``, with rosbag2's ``offered_qos_profiles``
metadata), so ``ros2 bag info/play`` (MCAP storage plugin) and Foxglove open it. QoS follows the
publishers (transient local when a publisher is latched, best effort when every publisher is);
camera topics (``camera/``, Image and PointCloud2) are subscribed best effort, so the recorder
never slows the camera, and throttled to ``camera_rate`` Hz. SIGINT (or SIGTERM) finishes the
file (summary, index) and prints one line per topic.

    python -m cleaning_cell.tools.recorder --out report/job.mcap [--camera-rate 0.2]
        [--exclude REGEX ...] [--ros-args ...]
    python -m cleaning_cell.tools.recorder --info report/job.mcap     # what `mcap info` says
"""
from __future__ import annotations

import argparse
import re
import signal
import sys
import threading
import time
from collections import Counter
from pathlib import Path

#: topics never recorded by default (graph plumbing)
DEFAULT_EXCLUDE = (r'^/parameter_events$',)
#: types throttled on camera topics
CAMERA_TYPES = ('sensor_msgs/msg/Image', 'sensor_msgs/msg/PointCloud2',
                'sensor_msgs/msg/CompressedImage')


def is_camera(topic: str, type_name: str) -> bool:
    return type_name in CAMERA_TYPES and '/camera/' in f'/{topic.strip("/")}/'


def _qos_yaml(profiles) -> str:
    """rosbag2's ``offered_qos_profiles`` channel metadata (YAML list) from rclpy QoSProfiles."""
    def dur(d) -> str:
        ns = getattr(d, 'nanoseconds', 0)
        if ns <= 0 or ns >= 2 ** 63 - 1:
            return '    sec: 2147483647\n    nsec: 4294967295'
        return f'    sec: {ns // 10 ** 9}\n    nsec: {ns % 10 ** 9}'
    out = []
    for q in profiles:
        out.append(
            f'- history: {int(q.history)}\n  depth: {int(q.depth)}\n'
            f'  reliability: {int(q.reliability)}\n  durability: {int(q.durability)}\n'
            f'  deadline:\n{dur(q.deadline)}\n  lifespan:\n{dur(q.lifespan)}\n'
            f'  liveliness: {int(q.liveliness)}\n'
            f'  liveliness_lease_duration:\n{dur(q.liveliness_lease_duration)}\n'
            f'  avoid_ros_namespace_conventions: false')
    return '\n'.join(out) + ('\n' if out else '')


class McapSink:
    """An MCAP file being written (ros2 profile): schemas per type, channels per topic, raw CDR
    messages. Thread-safe; ``close()`` writes the summary."""

    def __init__(self, path: str | Path, chunk_size: int = 4 * 1024 * 1024):
        from mcap.well_known import MessageEncoding, Profile, SchemaEncoding  # noqa: PLC0415
        from mcap.writer import CompressionType, Writer  # noqa: PLC0415

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, 'wb')  # noqa: SIM115
        self._w = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile=Profile.ROS2, library='cleaning_cell record_job')
        self._enc = (MessageEncoding.CDR, SchemaEncoding.ROS2)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: Counter = Counter()
        self.counts: Counter = Counter()
        self.bytes: Counter = Counter()
        self._lock = threading.Lock()
        self._closed = False

    def channel(self, topic: str, type_name: str, qos_yaml: str = '') -> int:
        from cleaning_cell.tools.msgdefs import message_definition  # noqa: PLC0415

        with self._lock:
            if topic in self._channels:
                return self._channels[topic]
            if type_name not in self._schemas:
                self._schemas[type_name] = self._w.register_schema(
                    type_name, self._enc[1], message_definition(type_name).encode())
            cid = self._w.register_channel(
                topic, self._enc[0], self._schemas[type_name],
                metadata={'offered_qos_profiles': qos_yaml})
            self._channels[topic] = cid
            return cid

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int = 0) -> None:
        with self._lock:
            if self._closed:
                return
            self._seq[topic] += 1
            self._w.add_message(self._channels[topic], log_time=log_time, data=bytes(data),
                                publish_time=publish_time or log_time,
                                sequence=self._seq[topic])
            self.counts[topic] += 1
            self.bytes[topic] += len(data)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._w.finish()
            self._file.close()


def make_recorder_node(sink: McapSink, camera_rate: float = 0.2,
                       exclude: tuple[str, ...] = DEFAULT_EXCLUDE,
                       discovery_period: float = 0.5, name: str = 'recorder'):
    """An rclpy node that subscribes (raw) to every topic of the graph as it appears."""
    from rclpy.node import Node  # noqa: PLC0415
    from rclpy.qos import (  # noqa: PLC0415
        DurabilityPolicy,
        HistoryPolicy,
        QoSProfile,
        ReliabilityPolicy,
        qos_profile_sensor_data,
    )

    from cleaning_cell.tools.msgdefs import message_class  # noqa: PLC0415

    class Recorder(Node):
        def __init__(self) -> None:
            super().__init__(name)
            self.sink = sink
            self.subs: dict[str, object] = {}
            self.skipped: dict[str, str] = {}
            self.throttled: Counter = Counter()
            self._last: dict[str, int] = {}
            self._period_ns = int(1e9 / camera_rate) if camera_rate > 0 else 0
            self._exclude = [re.compile(x) for x in exclude]
            self.discover()
            self.create_timer(discovery_period, self.discover)

        def _qos(self, topic: str, type_name: str):
            pubs = self.get_publishers_info_by_topic(topic)
            offered = [p.qos_profile for p in pubs]
            if is_camera(topic, type_name):
                return qos_profile_sensor_data, offered
            latched = any(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
            best = offered and all(q.reliability == ReliabilityPolicy.BEST_EFFORT
                                   for q in offered)
            return QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=100 if not latched else 10,
                reliability=ReliabilityPolicy.BEST_EFFORT if best
                else ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                else DurabilityPolicy.VOLATILE), offered

        def discover(self) -> None:
            for topic, types in self.get_topic_names_and_types():
                if topic in self.subs or topic in self.skipped:
                    continue
                if any(x.search(topic) for x in self._exclude):
                    self.skipped[topic] = 'excluded'
                    continue
                if not self.get_publishers_info_by_topic(topic):
                    continue                      # only subscribers so far: wait for one
                type_name = types[0]
                try:
                    cls = message_class(type_name)
                    qos, offered = self._qos(topic, type_name)
                    self.sink.channel(topic, type_name, _qos_yaml(offered))
                except (ImportError, AttributeError, FileNotFoundError, ValueError) as exc:
                    self.skipped[topic] = f'{type_name}: {exc}'
                    self.get_logger().warn(f'not recording {topic}: {self.skipped[topic]}')
                    continue
                camera = is_camera(topic, type_name)
                self.subs[topic] = self.create_subscription(
                    cls, topic, lambda data, info, t=topic, c=camera: self.on_message(
                        t, c, data, info), qos, raw=True)
                self.get_logger().info(f'recording {topic} [{type_name}]'
                                       + (' (throttled)' if camera else ''))

        def on_message(self, topic: str, camera: bool, data: bytes, info) -> None:
            now = time.time_ns()
            if camera and self._period_ns:
                last = self._last.get(topic)
                if last is not None and now - last < self._period_ns:
                    self.throttled[topic] += 1
                    return
                self._last[topic] = now
            pub = 0
            if isinstance(info, dict):
                pub = int(info.get('source_timestamp') or 0)
            self.sink.write(topic, data, now, pub)

    return Recorder()


# ---------------------------------------------------------------------------- reading back
def summary(path: str | Path) -> dict:
    """{'profile', 'messages', 'start_ns', 'end_ns', 'channels': {topic: {'type', 'encoding',
    'schema_encoding', 'count'}}} from an MCAP file's summary section."""
    from mcap.reader import make_reader  # noqa: PLC0415

    with open(path, 'rb') as f:
        reader = make_reader(f)
        header = reader.get_header()
        s = reader.get_summary()
    if s is None or s.statistics is None:
        raise ValueError(f'{path}: no summary section (the recording was not finished)')
    st = s.statistics
    chans = {}
    for cid, ch in sorted(s.channels.items()):
        sch = s.schemas.get(ch.schema_id)
        chans[ch.topic] = {'type': sch.name if sch else '', 'encoding': ch.message_encoding,
                           'schema_encoding': sch.encoding if sch else '',
                           'count': int(st.channel_message_counts.get(cid, 0))}
    return {'profile': header.profile, 'library': header.library,
            'messages': int(st.message_count), 'start_ns': int(st.message_start_time),
            'end_ns': int(st.message_end_time), 'chunks': int(st.chunk_count),
            'channels': chans}


def info_text(path: str | Path) -> str:
    """What ``mcap info`` prints, roughly: profile, duration, messages, every channel."""
    s = summary(path)
    size = Path(path).stat().st_size
    dur = (s['end_ns'] - s['start_ns']) / 1e9 if s['messages'] else 0.0
    lines = [f'library:   {s["library"]}', f'profile:   {s["profile"]}',
             f'messages:  {s["messages"]}', f'duration:  {dur:.3f} s',
             f'size:      {size / 1e6:.2f} MB', f'chunks:    {s["chunks"]}',
             f'channels:  {len(s["channels"])}']
    w = max((len(t) for t in s['channels']), default=0)
    for topic, c in s['channels'].items():
        lines.append(f'  {topic:<{w}}  {c["count"]:>7} msgs  : {c["type"]} '
                     f'[{c["encoding"]}/{c["schema_encoding"]}]')
    return '\n'.join(lines)


def read_messages(path: str | Path, topics: list[str] | None = None):
    """Yield (topic, schema name, log_time ns, decoded message) from an MCAP file (ROS 2 CDR
    decoded with the file's own message definitions, by mcap-ros2-support)."""
    from mcap.reader import make_reader  # noqa: PLC0415
    from mcap_ros2.decoder import DecoderFactory  # noqa: PLC0415

    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(topics=topics):
            yield channel.topic, schema.name, message.log_time, decoded


# ---------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='record_job', description=__doc__.split('\n')[0])
    ap.add_argument('--out', default='report/job.mcap', help='the MCAP file to write '
                    '(default: report/job.mcap)')
    ap.add_argument('--camera-rate', type=float, default=0.2,
                    help='Hz: at most this many messages per second on each camera topic '
                    '(Image/PointCloud2 under camera/); 0 = every message (default 0.2)')
    ap.add_argument('--exclude', action='append', default=None,
                    help='regex of topics not to record (repeatable; default: '
                    '^/parameter_events$)')
    ap.add_argument('--info', metavar='FILE', help='print what FILE holds and exit')
    args, ros_args = ap.parse_known_args(argv)
    if args.info:
        from mcap.exceptions import McapError  # noqa: PLC0415
        try:
            print(info_text(args.info))
        except (OSError, ValueError, McapError) as exc:
            print(f'record_job: {args.info}: not a finished MCAP file: '
                  f'{type(exc).__name__} {exc}', file=sys.stderr)
            return 2
        return 0

    import rclpy  # noqa: PLC0415
    from rclpy.executors import ExternalShutdownException  # noqa: PLC0415
    from rclpy.signals import SignalHandlerOptions  # noqa: PLC0415

    import cleaning_cell.qos  # noqa: F401, PLC0415  (the cell's Fast DDS profile)

    sink = McapSink(args.out)
    # own signal handling: SIGINT/SIGTERM end the spin loop, then the file is finished
    rclpy.init(args=ros_args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = None
    try:
        node = make_recorder_node(sink, args.camera_rate,
                                  tuple(args.exclude) if args.exclude else DEFAULT_EXCLUDE)
        while not stop.is_set():
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        sink.close()
        thr = node.throttled if node is not None else Counter()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        total = sum(sink.counts.values())
        print(f'record_job: {args.out}: {total} messages on {len(sink.counts)} topics '
              f'({Path(args.out).stat().st_size / 1e6:.1f} MB)', flush=True)
        for topic in sorted(sink.counts):
            print(f'  {topic}: {sink.counts[topic]}'
                  + (f' ({thr[topic]} throttled)' if thr.get(topic) else ''), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
