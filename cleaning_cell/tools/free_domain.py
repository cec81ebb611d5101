"""free_domain: print a ROS domain id on which no other node is seen, for an isolated graph.

    python -m cleaning_cell.tools.free_domain [--wait 1.5] [--tries 8] [--seed N]

Two jobs (or a job and a test session) on one machine that draw the same random
``ROS_DOMAIN_ID`` talk to each other's nodes: a cell manager then calls the other graph's
perception, and sees "restarts" that are the other graph's nodes. This draws domain ids in
1..200 (the Fast DDS port range of a host allows up to 232) and returns the first where no
participant answers within ``--wait`` s. Exit 0 with the id on stdout; 1 if every try was taken
(the last id drawn is printed anyway).
"""
from __future__ import annotations

import argparse
import random
import sys
import time


def others_seen(node) -> bool:
    """Whether the graph shows any node but ``node`` (by name, or by a publisher's endpoint):
    the one test of "someone else is here" (free_domain, cell_inspect)."""
    me = node.get_fully_qualified_name()
    if any(f'{ns.rstrip("/")}/{name}' != me
           for name, ns in node.get_node_names_and_namespaces()):
        return True
    return any(f'{i.node_namespace.rstrip("/")}/{i.node_name}' != me
               for topic, _types in node.get_topic_names_and_types()
               for i in node.get_publishers_info_by_topic(topic))


def domain_is_free(domain: int, wait: float) -> bool:
    """True when no node of another process is discovered on ``domain`` within ``wait`` s."""
    import rclpy  # noqa: PLC0415

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        node = rclpy.create_node('free_domain_probe', context=ctx,
                                 enable_rosout=False, start_parameter_services=False)
        end = time.monotonic() + wait
        while time.monotonic() < end:
            if others_seen(node):
                return False
            time.sleep(0.05)
        return True
    finally:
        rclpy.try_shutdown(context=ctx)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='free_domain', description=__doc__.split('\n')[0])
    ap.add_argument('--wait', type=float, default=1.5, help='s to listen per domain')
    ap.add_argument('--tries', type=int, default=8, help='domains to try')
    ap.add_argument('--seed', type=int, default=None,
                    help='seed of the draw (default: the system\'s randomness)')
    args = ap.parse_args(argv)
    rng = random.Random(args.seed) if args.seed is not None else random.SystemRandom()
    domain = 0
    for _ in range(max(1, args.tries)):
        domain = rng.randint(1, 200)
        if domain_is_free(domain, args.wait):
            print(domain)
            return 0
    print(domain)
    return 1


if __name__ == '__main__':
    sys.exit(main())
