"""Two real node processes on an isolated domain: a 100,000-point PointCloud2 and service calls
cross process boundaries over DDS, then both processes stop cleanly on SIGINT."""
import sys
from pathlib import Path

import numpy as np
import pytest
from graph_utils import NodeProcess, wait_for

rclpy = pytest.importorskip('rclpy')
from sensor_msgs.msg import PointCloud2  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from cleaning_cell.conversions import fields_from_pointcloud2  # noqa: E402
from cleaning_cell.qos import COMMAND  # noqa: E402

PEERS = str(Path(__file__).parent / 'peers' / 'cloud_peers.py')
sys.path.insert(0, str(Path(__file__).parent / 'peers'))
from cloud_peers import N_POINTS, seeded_fields  # noqa: E402

pytestmark = pytest.mark.graph


def call(node, client, timeout=20.0):
    wait_for(lambda: client.service_is_ready(), timeout, f'service {client.srv_name}',
             spin=lambda: rclpy.spin_once(node, timeout_sec=0.05))
    future = client.call_async(Trigger.Request())
    wait_for(future.done, timeout, f'reply from {client.srv_name}',
             spin=lambda: rclpy.spin_once(node, timeout_sec=0.05))
    return future.result()


def test_cloud_and_service_between_two_processes():
    source = NodeProcess('cloud_source', ['source'], executable=[sys.executable, PEERS]).start()
    relay = NodeProcess('cloud_relay', ['relay'], executable=[sys.executable, PEERS]).start()
    rclpy.init()
    node = rclpy.create_node('graph_test_probe')
    try:
        received = []
        node.create_subscription(PointCloud2, 'cloud_out', received.append, COMMAND)
        send = node.create_client(Trigger, 'cloud_source/send')
        summary = node.create_client(Trigger, 'cloud_relay/summary')
        # the relay must be subscribed before the source publishes
        wait_for(lambda: node.count_subscribers('cloud_in') >= 1
                 and node.count_publishers('cloud_out') >= 1, 30, 'the relay to join the graph',
                 spin=lambda: rclpy.spin_once(node, timeout_sec=0.05))
        reply = call(node, send)
        assert reply.success and reply.message == f'sent {N_POINTS} points'
        wait_for(lambda: received, 30, 'the relayed cloud',
                 spin=lambda: rclpy.spin_once(node, timeout_sec=0.05))
        msg = received[0]
        assert (msg.height, msg.width) == (1, N_POINTS)
        assert msg.header.frame_id == 'camera_color_optical_frame'
        got = fields_from_pointcloud2(msg)
        want = seeded_fields()
        assert list(got) == list(want) + ['index']
        for name, arr in want.items():
            assert got[name].dtype == arr.dtype, name
            np.testing.assert_array_equal(got[name], arr)
        np.testing.assert_array_equal(got['index'], np.arange(N_POINTS, dtype=np.uint32))
        reply = call(node, summary)
        assert reply.success
        assert reply.message == (f"points={N_POINTS} label_sum={int(want['label'].sum())} "
                                 f"ring_sum={int(want['ring'].sum())}")
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        codes = [source.stop(), relay.stop()]
    assert codes == [0, 0], source.output() + relay.output()
    assert 'clean shutdown' in source.output() and 'clean shutdown' in relay.output()
