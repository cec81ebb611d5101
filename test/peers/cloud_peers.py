"""Two small rclpy nodes for the two-process graph test (run as ``python cloud_peers.py ROLE``).

source: on ``cloud_source/send`` (Trigger) publishes a seeded 100,000-point cloud with typed
        fields (x, y, z float32, intensity float64, ring uint16, label int32) on ``cloud_in``.
relay:  subscribes ``cloud_in``, decodes it with cleaning_cell.conversions, re-encodes it with
        one more field (``index`` uint32) on ``cloud_out``, and answers ``cloud_relay/summary``
        (Trigger) with the point count and field sums of the last cloud.
Both exit 0 on SIGINT (ExternalShutdownException caught), printing 'clean shutdown'.
"""
import sys

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from cleaning_cell.conversions import fields_from_pointcloud2, pointcloud2_from_fields
from cleaning_cell.qos import COMMAND

N_POINTS = 100_000


def seeded_fields(seed: int = 42, n: int = N_POINTS) -> dict:
    rng = np.random.default_rng(seed)
    return {
        'x': rng.normal(size=n).astype(np.float32),
        'y': rng.normal(size=n).astype(np.float32),
        'z': rng.uniform(0.5, 3.0, size=n).astype(np.float32),
        'intensity': rng.uniform(size=n),
        'ring': rng.integers(0, 64, size=n).astype(np.uint16),
        'label': rng.integers(-5, 5, size=n).astype(np.int32),
    }


class Source(Node):
    def __init__(self):
        super().__init__('cloud_source')
        self.pub = self.create_publisher(PointCloud2, 'cloud_in', COMMAND)
        self.create_service(Trigger, 'cloud_source/send', self.on_send)

    def on_send(self, _req, res):
        self.pub.publish(pointcloud2_from_fields(seeded_fields(), 'camera_color_optical_frame',
                                                 self.get_clock().now().to_msg()))
        res.success, res.message = True, f'sent {N_POINTS} points'
        return res


class Relay(Node):
    def __init__(self):
        super().__init__('cloud_relay')
        self.last = None
        self.pub = self.create_publisher(PointCloud2, 'cloud_out', COMMAND)
        self.create_subscription(PointCloud2, 'cloud_in', self.on_cloud, COMMAND)
        self.create_service(Trigger, 'cloud_relay/summary', self.on_summary)

    def on_cloud(self, msg):
        fields = fields_from_pointcloud2(msg)
        fields['index'] = np.arange(len(fields['x']), dtype=np.uint32)
        self.last = fields
        self.pub.publish(pointcloud2_from_fields(fields, msg.header.frame_id, msg.header.stamp))

    def on_summary(self, _req, res):
        if self.last is None:
            res.success, res.message = False, 'no cloud received yet'
            return res
        f = self.last
        res.success = True
        res.message = (f"points={len(f['x'])} label_sum={int(f['label'].sum())} "
                       f"ring_sum={int(f['ring'].sum())}")
        return res


def main(argv=None):
    role = (argv or sys.argv)[1]
    rclpy.init(args=argv)
    node = {'source': Source, 'relay': Relay}[role]()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        print('clean shutdown', flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
