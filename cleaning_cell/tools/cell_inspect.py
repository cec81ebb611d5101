"""cell_inspect: look at a running graph with rclpy's graph API alone (it stands in for ``ros2
node/topic/service/param`` where the ROS CLI is absent, as on a pip-only install).

    cell_inspect nodes                       # ros2 node list
    cell_inspect topics [-v]                 # ros2 topic list -t [-v]: types, publishers,
                                             #   subscribers and their QoS
    cell_inspect echo cell/status [--count 1] [--full]   # ros2 topic echo --once (YAML)
    cell_inspect hz driver/status [--window 5]           # ros2 topic hz
    cell_inspect services                    # ros2 service list -t
    cell_inspect call perception/observe     # ros2 service call ... std_srvs/srv/Trigger
    cell_inspect params perception           # ros2 param list /perception
    cell_inspect param perception part       # ros2 param get /perception part

Names are relative to the namespace given with ``--ros-args -r __ns:=/ns``. Discovery takes a
moment: every command first waits (``--wait``, default 3 s) for the graph to settle or for
what it needs to appear. Exit 0 done, 1 nothing found in time (the reason on stderr), 2 bad
use.
"""
from __future__ import annotations

import argparse
import sys
import time

import yaml

from cleaning_cell.tools.free_domain import others_seen

WAIT_DEFAULT = 3.0


def _qos_text(q) -> str:
    def dur(d) -> str:
        ns = getattr(d, 'nanoseconds', 0)
        return 'infinite' if ns <= 0 or ns >= 2 ** 63 - 1 else f'{ns / 1e9:g} s'
    name = lambda e: e.name.lower()  # noqa: E731
    text = f'{name(q.reliability)}, {name(q.durability)}'
    if q.history.name == 'KEEP_LAST':           # the graph reports history as unknown
        text += f', keep_last {q.depth}'
    if dur(q.deadline) != 'infinite':
        text += f', deadline {dur(q.deadline)}'
    if dur(q.lifespan) != 'infinite':
        text += f', lifespan {dur(q.lifespan)}'
    return text


def _endpoint(info) -> str:
    ns = info.node_namespace.rstrip('/')
    return f'{ns}/{info.node_name}'


class Inspector:
    """A short-lived node that answers one question about the graph."""

    def __init__(self, node, wait: float = WAIT_DEFAULT):
        import rclpy  # noqa: PLC0415

        self.rclpy = rclpy
        self.node = node
        self.wait = wait

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.rclpy.spin_once(self.node, timeout_sec=min(0.05, max(0.0, end -
                                                                      time.monotonic())))

    def others_seen(self) -> bool:
        """Whether any node but this one has been discovered (by name or by an endpoint)."""
        return others_seen(self.node)

    def settle(self, what=lambda n: n.get_topic_names_and_types(), ready=None) -> None:
        """Spin until ``what(node)`` stops changing (1 s, and at least 2 s from the start) with
        another node discovered (and ``ready(node)`` true, when given), or ``wait`` s have
        passed. A graph that shows nothing but this node is not taken as settled before
        ``wait``: a participant started right after another one exited can take seconds to be
        answered."""
        start = time.monotonic()
        end, least = start + self.wait, start + min(self.wait, 2.0)   # discovery takes ~1 s
        last, since = None, start
        while time.monotonic() < end:
            now = what(self.node)
            if now != last:
                last, since = now, time.monotonic()
            elif (time.monotonic() > least and time.monotonic() - since > 1.0
                  and self.others_seen() and (ready is None or ready(self.node))):
                return
            self.spin(0.05)

    def resolve(self, name: str) -> str:
        return self.node.resolve_topic_name(name)

    # ----------------------------------------------------------------- graph
    def nodes(self) -> list[str]:
        """The graph's nodes: those the graph names, and the owners of its endpoints (a
        participant's node list can arrive after its endpoints)."""
        def names(n) -> set[str]:
            found = {f'{ns.rstrip("/")}/{name}' for name, ns in n.get_node_names_and_namespaces()}
            for topic, _types in n.get_topic_names_and_types():
                for i in (n.get_publishers_info_by_topic(topic)
                          + n.get_subscriptions_info_by_topic(topic)):
                    if not i.node_name.startswith('_NODE_NAME_UNKNOWN'):
                        found.add(_endpoint(i))
            return found
        self.settle(lambda n: sorted(names(n)))
        return sorted(names(self.node) - {self.node.get_fully_qualified_name()})

    def topics(self) -> list[dict]:
        """[{name, types, publishers: [(node, qos)], subscribers: [(node, qos)]}] sorted."""
        self.settle()
        self.spin(0.3)            # endpoint node names arrive a little after the topics
        me = self.node.get_fully_qualified_name()
        out = []
        for name, types in sorted(self.node.get_topic_names_and_types()):
            pubs = [(_endpoint(i), _qos_text(i.qos_profile))
                    for i in self.node.get_publishers_info_by_topic(name)
                    if _endpoint(i) != me]
            subs = [(_endpoint(i), _qos_text(i.qos_profile))
                    for i in self.node.get_subscriptions_info_by_topic(name)
                    if _endpoint(i) != me]
            if pubs or subs:
                out.append({'name': name, 'types': list(types), 'publishers': pubs,
                            'subscribers': subs})
        return out

    def services(self) -> list[tuple[str, list[str]]]:
        """The graph's services, once every node discovered by name shows one (an rclpy or
        rclcpp node serves its parameters) or ``wait`` s have passed: a loaded machine names
        a participant's nodes before it matches their service endpoints (CI listed the test's
        own services six times without the cell_manager's)."""
        me = (self.node.get_name(), self.node.get_namespace())

        def every_node_serves(n) -> bool:
            try:
                return all(n.get_service_names_and_types_by_node(name, ns)
                           for name, ns in n.get_node_names_and_namespaces()
                           if (name, ns) != me)
            except Exception:  # noqa: BLE001 - a node gone between the two calls
                return False
        self.settle(lambda n: sorted(n.get_service_names_and_types()), every_node_serves)
        return sorted((n, list(t)) for n, t in self.node.get_service_names_and_types())

    def _subscription_qos(self, topic: str):
        from rclpy.qos import (  # noqa: PLC0415
            DurabilityPolicy,
            HistoryPolicy,
            QoSProfile,
            ReliabilityPolicy,
        )

        offered = [i.qos_profile for i in self.node.get_publishers_info_by_topic(topic)]
        latched = any(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
        best = offered and all(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in offered)
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10,
            reliability=ReliabilityPolicy.BEST_EFFORT if best else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
            else DurabilityPolicy.VOLATILE)

    def _topic_type(self, topic: str, timeout: float) -> str | None:
        end = time.monotonic() + timeout
        while True:
            types = dict(self.node.get_topic_names_and_types()).get(topic)
            if types and self.node.get_publishers_info_by_topic(topic):
                self.spin(0.2)    # all publishers discovered (their QoS decides ours)
                return types[0]
            if time.monotonic() > end:
                return None
            self.spin(0.05)

    def echo(self, topic: str, count: int = 1, timeout: float = 10.0) -> list:
        """The next ``count`` messages on a topic (a latched topic's last one at once)."""
        from cleaning_cell.tools.msgdefs import message_class  # noqa: PLC0415

        topic = self.resolve(topic)
        type_name = self._topic_type(topic, max(self.wait, timeout))
        if type_name is None:
            raise LookupError(f'no publisher of {topic} within {max(self.wait, timeout):g} s')
        got: list = []
        sub = self.node.create_subscription(message_class(type_name), topic, got.append,
                                            self._subscription_qos(topic))
        end = time.monotonic() + timeout
        while len(got) < count and time.monotonic() < end:
            self.spin(0.05)
        self.node.destroy_subscription(sub)
        if not got:
            raise LookupError(f'no message on {topic} [{type_name}] within {timeout:g} s')
        return got[:count]

    def hz(self, topic: str, window: float = 5.0) -> dict:
        """Messages received over ``window`` s: {'count', 'rate_hz', 'min_s', 'max_s',
        'mean_s', 'std_s'} of the intervals (rate from the mean interval)."""
        import numpy as np  # noqa: PLC0415

        from cleaning_cell.tools.msgdefs import message_class  # noqa: PLC0415

        topic = self.resolve(topic)
        type_name = self._topic_type(topic, self.wait)
        if type_name is None:
            raise LookupError(f'no publisher of {topic} within {self.wait:g} s')
        stamps: list[float] = []
        qos = self._subscription_qos(topic)
        from rclpy.qos import DurabilityPolicy  # noqa: PLC0415
        qos.durability = DurabilityPolicy.VOLATILE   # a latched message is no rate
        sub = self.node.create_subscription(message_class(type_name), topic,
                                            lambda _m: stamps.append(time.monotonic()),
                                            qos, raw=True)
        self.spin(window)
        self.node.destroy_subscription(sub)
        d = np.diff(stamps)
        if len(d) == 0:
            return {'topic': topic, 'count': len(stamps), 'rate_hz': 0.0}
        return {'topic': topic, 'count': len(stamps), 'rate_hz': float(1.0 / d.mean()),
                'min_s': float(d.min()), 'max_s': float(d.max()), 'mean_s': float(d.mean()),
                'std_s': float(d.std())}

    def call_trigger(self, service: str, timeout: float = 30.0) -> dict:
        from std_srvs.srv import Trigger  # noqa: PLC0415

        service = self.node.resolve_service_name(service)
        cli = self.node.create_client(Trigger, service)
        end = time.monotonic() + max(self.wait, 1.0)
        while not cli.service_is_ready():
            if time.monotonic() > end:
                raise LookupError(f'no server of {service} within {max(self.wait, 1.0):g} s')
            self.spin(0.05)
        future = cli.call_async(Trigger.Request())
        end = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > end:
                raise TimeoutError(f'{service} did not answer within {timeout:g} s')
            self.spin(0.05)
        res = future.result()
        return {'success': bool(res.success), 'message': res.message}

    def _param_client(self, node_name: str, srv: str, srv_type):
        fq = node_name if node_name.startswith('/') else \
            f'{self.node.get_namespace().rstrip("/")}/{node_name}'
        cli = self.node.create_client(srv_type, f'{fq}/{srv}')
        end = time.monotonic() + max(self.wait, 1.0)
        while not cli.service_is_ready():
            if time.monotonic() > end:
                raise LookupError(f'node {fq} offers no {srv} service (is it running?)')
            self.spin(0.05)
        return cli

    def _call(self, cli, req, timeout: float = 10.0):
        future = cli.call_async(req)
        end = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > end:
                raise TimeoutError(f'{cli.srv_name} did not answer within {timeout:g} s')
            self.spin(0.05)
        return future.result()

    def list_params(self, node_name: str) -> list[str]:
        from rcl_interfaces.srv import ListParameters  # noqa: PLC0415

        cli = self._param_client(node_name, 'list_parameters', ListParameters)
        return sorted(self._call(cli, ListParameters.Request()).result.names)

    def get_params(self, node_name: str, names: list[str]) -> dict:
        from rcl_interfaces.srv import GetParameters  # noqa: PLC0415
        from rclpy.parameter import parameter_value_to_python  # noqa: PLC0415

        cli = self._param_client(node_name, 'get_parameters', GetParameters)
        res = self._call(cli, GetParameters.Request(names=names))
        if len(res.values) != len(names):          # rclpy answers nothing for an unknown one
            known = set(self.list_params(node_name))
            missing = [n for n in names if n not in known]
            raise LookupError(f'{node_name} has no parameter {", ".join(map(repr, missing))}')
        out = {}
        for name, value in zip(names, res.values, strict=True):
            if value.type == 0:
                raise LookupError(f'{node_name} has no parameter {name!r}')
            out[name] = parameter_value_to_python(value)
        return out


def to_yaml(data) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False, width=100,
                          allow_unicode=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='cell_inspect', description=__doc__.split('\n')[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog='\n'.join(__doc__.split('\n')[3:]))
    ap.add_argument('--wait', type=float, default=WAIT_DEFAULT,
                    help='s to wait for discovery (default 3)')
    sub = ap.add_subparsers(dest='cmd', required=True)
    sub.add_parser('nodes', help='the nodes of the graph')
    t = sub.add_parser('topics', help='topics with types (-v: publishers, subscribers, QoS)')
    t.add_argument('-v', '--verbose', action='store_true')
    e = sub.add_parser('echo', help='print messages of a topic as YAML')
    e.add_argument('topic')
    e.add_argument('--count', type=int, default=1, help='messages (default 1: once)')
    e.add_argument('--timeout', type=float, default=10.0)
    e.add_argument('--full', action='store_true', help='print whole arrays (default: the '
                   'first 32 items)')
    h = sub.add_parser('hz', help="a topic's rate")
    h.add_argument('topic')
    h.add_argument('--window', type=float, default=5.0, help='s to measure (default 5)')
    sub.add_parser('services', help='services with types')
    c = sub.add_parser('call', help='call a std_srvs/srv/Trigger service')
    c.add_argument('service')
    c.add_argument('--timeout', type=float, default=30.0)
    p = sub.add_parser('params', help="a node's parameter names")
    p.add_argument('node')
    g = sub.add_parser('param', help="a node's parameter values (YAML)")
    g.add_argument('node')
    g.add_argument('names', nargs='+')
    args, ros_args = ap.parse_known_args(argv)

    import os  # noqa: PLC0415

    import rclpy  # noqa: PLC0415

    import cleaning_cell.qos  # noqa: F401, PLC0415  (the cell's Fast DDS profile)
    from cleaning_cell.tools.msgdefs import to_plain  # noqa: PLC0415

    rclpy.init(args=['cell_inspect', *ros_args])
    node = rclpy.create_node(f'cell_inspect_{os.getpid()}',
                             start_parameter_services=False)
    ins = Inspector(node, args.wait)
    try:
        if args.cmd == 'nodes':
            found = ins.nodes()
            print('\n'.join(found))
            return 0 if found else 1
        if args.cmd == 'topics':
            found = ins.topics()
            for tp in found:
                print(f'{tp["name"]} [{", ".join(tp["types"])}]')
                if args.verbose:
                    for kind in ('publishers', 'subscribers'):
                        print(f'  {kind}: {len(tp[kind])}')
                        for who, qos in tp[kind]:
                            print(f'    {who}: {qos}')
            return 0 if found else 1
        if args.cmd == 'echo':
            for m in ins.echo(args.topic, args.count, args.timeout):
                print(to_yaml(to_plain(m, None if args.full else 32)).rstrip('\n'))
                print('---')
            return 0
        if args.cmd == 'hz':
            r = ins.hz(args.topic, args.window)
            if r['count'] < 2:
                print(f'cell_inspect: {r["topic"]}: {r["count"]} message(s) in '
                      f'{args.window:g} s: no rate', file=sys.stderr)
                return 1
            print(f'{r["topic"]}: average rate {r["rate_hz"]:.3f} Hz over {r["count"]} '
                  f'messages\n  min {r["min_s"]:.4f} s  max {r["max_s"]:.4f} s  std dev '
                  f'{r["std_s"]:.5f} s  window {args.window:g} s')
            return 0
        if args.cmd == 'services':
            found = ins.services()
            me = node.get_fully_qualified_name()
            for name, types in found:
                if not name.startswith(me + '/'):
                    print(f'{name} [{", ".join(types)}]')
            return 0 if found else 1
        if args.cmd == 'call':
            res = ins.call_trigger(args.service, args.timeout)
            print(to_yaml(res).rstrip('\n'))
            return 0 if res['success'] else 1
        if args.cmd == 'params':
            print('\n'.join(f'  {n}' for n in ins.list_params(args.node)))
            return 0
        if args.cmd == 'param':
            print(to_yaml(ins.get_params(args.node, args.names)).rstrip('\n'))
            return 0
    except (LookupError, TimeoutError) as exc:
        print(f'cell_inspect: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 2


if __name__ == '__main__':
    sys.exit(main())
