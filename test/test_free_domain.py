"""free_domain: a domain with another graph's node on it is taken; run_job and the test session
draw their domain with it, so two graphs on one machine do not talk to each other."""
import os

import pytest

from cleaning_cell.tools.free_domain import domain_is_free

pytestmark = pytest.mark.graph


def test_a_domain_with_a_node_on_it_is_taken():
    import rclpy

    domain = int(os.environ['ROS_DOMAIN_ID'])       # this session's: drawn free at start
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        node = rclpy.create_node('someone_else', context=ctx)
        assert not domain_is_free(domain, 5.0)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
