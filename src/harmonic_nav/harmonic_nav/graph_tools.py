"""``hnav topic|node|param``: inspecting a running graph (in any process) without ros2cli.

Built on rclpy's graph API (``get_topic_names_and_types``, ``get_publishers_info_by_topic``, ...),
dynamic message import (``<pkg>.msg.<Type>`` from a type string) and the parameter services of every
node (rcl_interfaces, through :class:`rclpy.parameter_client.AsyncParameterClient`). The output follows
``ros2 topic ...`` (YAML messages separated by ``---``), with numeric arrays abbreviated.
"""
from __future__ import annotations

import array
import importlib
import math
import re
import sys
import time

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .errors import ToolError  # noqa: F401  (re-exported)

#: seconds to let discovery complete before answering a graph question
DISCOVERY_S = 1.5
#: numeric arrays longer than this are printed abbreviated
ARRAY_HEAD = 8


class GraphTool:
    """A short-lived node in its own context that asks the graph questions."""

    def __init__(self, domain_id: int | None = None, discovery_s: float = DISCOVERY_S):
        self.ctx = Context()
        kwargs = {'context': self.ctx, 'args': []}
        if domain_id is not None:
            kwargs['domain_id'] = domain_id
        rclpy.init(**kwargs)
        self.node = Node(f'hnav_tool_{int(time.time() * 1000) % 100000}', context=self.ctx,
                         start_parameter_services=False)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.spin(discovery_s)

    def spin(self, seconds: float, until=None) -> bool:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if until is not None and until():
                return True
            self.ex.spin_once(timeout_sec=min(0.05, max(deadline - time.monotonic(), 0.0)))
        return until() if until is not None else True

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- topics -----------------------------------------------------------------------------------
    def settle(self, probe, wait: float = 5.0, extra: float = 0.5):
        """Discovery on a busy machine: wait until ``probe()`` finds something, then a little longer."""
        if self.spin(wait, until=lambda: bool(probe())):
            self.spin(extra)
        return probe()

    def topics(self) -> dict[str, list[str]]:
        own = self.node.get_fully_qualified_name()
        out = {}
        for name, types in self.node.get_topic_names_and_types():
            pubs = [p for p in self.node.get_publishers_info_by_topic(name)
                    if f'{p.node_namespace.rstrip("/")}/{p.node_name}' != own]
            subs = [s for s in self.node.get_subscriptions_info_by_topic(name)
                    if f'{s.node_namespace.rstrip("/")}/{s.node_name}' != own]
            if pubs or subs:
                out[name] = types
        return dict(sorted(out.items()))

    def topic_type(self, topic: str, wait: float = 4.0) -> str:
        """The type of ``topic``; discovery may take a few seconds more on a busy machine, so wait for it."""
        self.spin(wait, until=lambda: bool(self.topics().get(topic)))
        types = self.topics().get(topic)
        if not types:
            raise ToolError(f'topic {topic} does not exist in the graph (hnav topic list shows what does)')
        return types[0]

    def info(self, topic: str, verbose: bool = False) -> str:
        ttype = self.topic_type(topic)

        def unnamed() -> bool:     # an endpoint is discovered before the node that owns it is
            return any(e.node_name == '_NODE_NAME_UNKNOWN_' for e in
                       self.node.get_publishers_info_by_topic(topic) + self.node.get_subscriptions_info_by_topic(topic))
        if verbose:
            self.spin(3.0, until=lambda: not unnamed())
        pubs = self.node.get_publishers_info_by_topic(topic)
        subs = self.node.get_subscriptions_info_by_topic(topic)
        lines = [f'Type: {ttype}', '', f'Publisher count: {len(pubs)}']
        if verbose:
            lines += _endpoints(pubs)
        lines += ['', f'Subscription count: {len(subs)}']
        if verbose:
            lines += _endpoints(subs)
        return '\n'.join(lines)

    def matching_qos(self, topic: str) -> QoSProfile:
        """A QoS that matches every publisher of ``topic`` (as ros2 topic echo does): latched topics deliver."""
        pubs = self.node.get_publishers_info_by_topic(topic)
        reliable = bool(pubs) and all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
        latched = bool(pubs) and all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs)
        return QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                          reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)

    def echo(self, topic: str, *, once: bool = False, field: str | None = None, count: int | None = None,
             timeout: float | None = None, out=sys.stdout, full_arrays: bool = False) -> int:
        """Print messages of ``topic`` as YAML until ``count`` (1 with ``once``) or ``timeout``; returns how many."""
        cls = message_class(self.topic_type(topic))
        if field:
            check_field(cls, field)
        got = [0]
        limit = 1 if once else count

        def cb(msg):
            if limit is not None and got[0] >= limit:
                return
            value = get_field(msg, field) if field else msg
            out.write(to_yaml(value, full_arrays=full_arrays) + '\n---\n')
            out.flush()
            got[0] += 1

        self.node.create_subscription(cls, topic, cb, self.matching_qos(topic))
        self.spin(timeout if timeout is not None else math.inf,
                  until=lambda: limit is not None and got[0] >= limit)
        return got[0]

    def hz(self, topic: str, *, window: int = 10000, duration: float | None = None, out=sys.stdout) -> dict:
        """Message rate of ``topic`` (raw subscription: nothing is deserialised), printed every second."""
        cls = message_class(self.topic_type(topic))
        stamps: list[float] = []
        self.node.create_subscription(cls, topic, lambda _m: stamps.append(time.monotonic()),
                                      self.matching_qos(topic), raw=True)
        t_end = time.monotonic() + (duration if duration is not None else math.inf)
        stats = {}
        while time.monotonic() < t_end:
            self.spin(min(1.0, t_end - time.monotonic()))
            recent = np.diff(stamps[-window:])
            if len(recent) >= 1:
                stats = {'rate': float(1.0 / recent.mean()), 'min': float(recent.min()), 'max': float(recent.max()),
                         'std_dev': float(recent.std()), 'window': int(len(recent) + 1)}
                out.write(f'average rate: {stats["rate"]:.3f}\n\tmin: {stats["min"]:.3f}s max: {stats["max"]:.3f}s '
                          f'std dev: {stats["std_dev"]:.5f}s window: {stats["window"]}\n')
                out.flush()
        return stats

    # -- nodes and parameters ---------------------------------------------------------------------------
    def settled_topics(self) -> dict[str, list[str]]:
        return self.settle(self.topics)

    def settled_nodes(self) -> list[str]:
        return self.settle(self.nodes)

    def nodes(self) -> list[str]:
        own = self.node.get_fully_qualified_name()
        names = {f'{ns.rstrip("/")}/{n}' for n, ns in self.node.get_node_names_and_namespaces()}
        return sorted(names - {own})

    def _param_client(self, target: str):
        from rclpy.parameter_client import AsyncParameterClient
        target = target if target.startswith('/') else '/' + target
        self.spin(4.0, until=lambda: target in self.nodes())
        if target not in self.nodes():
            raise ToolError(f'node {target} is not in the graph (hnav node list shows what is)')
        client = AsyncParameterClient(self.node, target)
        if not client.wait_for_services(timeout_sec=5.0):
            raise ToolError(f'node {target} offers no parameter services')
        return client, target

    def _call(self, future, what: str, timeout: float = 5.0):
        if not self.spin(timeout, until=future.done):
            raise ToolError(f'{what}: no answer within {timeout:.0f} s')
        return future.result()

    def param_get(self, target: str, name: str):
        from rcl_interfaces.msg import ParameterType
        from rclpy.parameter import parameter_value_to_python
        client, target = self._param_client(target)
        res = self._call(client.get_parameters([name]), f'get {name} on {target}')
        if not res.values or res.values[0].type == ParameterType.PARAMETER_NOT_SET:
            raise ToolError(f'node {target} has no parameter {name}')
        return parameter_value_to_python(res.values[0])

    def param_set(self, target: str, name: str, value: str) -> str:
        from rcl_interfaces.msg import Parameter as ParameterMsg
        from rcl_interfaces.msg import ParameterType, ParameterValue
        from rclpy.parameter import get_parameter_value
        current = self.param_get(target, name)          # refuses unknown nodes and parameters first
        client, target = self._param_client(target)
        pv = get_parameter_value(value)
        if isinstance(current, float) and not isinstance(current, bool):
            if pv.type == ParameterType.PARAMETER_INTEGER:
                pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(pv.integer_value))
            elif pv.type == ParameterType.PARAMETER_STRING and _is_float(pv.string_value):
                # YAML 1.1 reads 1e-3 (no dot), nan and inf as strings: for a double they are numbers
                pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(pv.string_value))
        msg = ParameterMsg(name=name, value=pv)
        res = self._call(client.set_parameters([msg]), f'set {name} on {target}')
        r = res.results[0]
        if not r.successful:
            raise ToolError(f'{target} refused {name} = {value}: {_named_types(r.reason) or "no reason given"} '
                            f'(it stays {current!r})')
        return 'Set parameter successful'


PARAMETER_TYPES = {1: 'a bool', 2: 'an integer', 3: 'a double', 4: 'a string', 5: 'a byte array',
                   6: 'a bool array', 7: 'an integer array', 8: 'a double array', 9: 'a string array'}
"""rcl_interfaces/ParameterType's values, as a person says them."""


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _named_types(reason: str) -> str:
    """rclpy's "Wrong parameter type, expected '3' got '4'" with the types named.

    >>> _named_types("Wrong parameter type, expected '3' got '4'")
    'wrong parameter type: it takes a double, got a string'
    """
    m = re.fullmatch(r"Wrong parameter type, expected '(\d+)' got '(\d+)'", reason or '')
    if m is None:
        return reason
    want, got = (PARAMETER_TYPES.get(int(g), f'type {g}') for g in m.groups())
    return f'wrong parameter type: it takes {want}, got {got}'


def _endpoints(infos) -> list[str]:
    lines = []
    for i in infos:
        q = i.qos_profile
        lines += ['', f'Node name: {i.node_name}', f'Node namespace: {i.node_namespace}',
                  f'Topic type: {i.topic_type}', f'Endpoint type: {i.endpoint_type.name}',
                  'QoS profile:', f'  Reliability: {q.reliability.name}', f'  History (Depth): {q.history.name} ({q.depth})',
                  f'  Durability: {q.durability.name}', f'  Lifespan: {_duration(q.lifespan)}',
                  f'  Deadline: {_duration(q.deadline)}', f'  Liveliness: {q.liveliness.name}']
    return lines


def _duration(d) -> str:
    ns = d.nanoseconds
    return 'Infinite' if ns >= 9223372036854775807 or ns == 0x7FFFFFFFFFFFFFFF else f'{ns} nanoseconds'


def message_class(type_name: str):
    """``pkg/msg/Type`` -> the message class; ToolError if the installed wheels do not ship it."""
    parts = type_name.split('/')
    if len(parts) != 3 or parts[1] != 'msg':
        raise ToolError(f'{type_name!r} is not a message type (pkg/msg/Type)')
    try:
        module = importlib.import_module(f'{parts[0]}.msg')
    except ImportError:
        raise ToolError(f'message type {type_name} is not installed (the ROS wheels here do not ship '
                        f'{parts[0]})') from None
    cls = getattr(module, parts[2], None)
    if not isinstance(cls, type) or not hasattr(cls, 'get_fields_and_field_types'):
        near = [n for n in dir(module) if n.lower() == parts[2].lower() and isinstance(getattr(module, n), type)]
        raise ToolError(f'{parts[0]} has no message type {parts[2]!r}'
                        + (f' (did you mean {parts[0]}/msg/{near[0]}?)' if near else ''))
    return cls


def check_field(cls, path: str) -> None:
    t = cls
    for part in path.split('.'):
        fields = t.get_fields_and_field_types()
        if part not in fields:
            raise ToolError(f'{cls.__name__} has no field {path!r} ({part!r} is not one of {", ".join(fields)})')
        sub = getattr(t(), part)
        if not hasattr(sub, 'get_fields_and_field_types'):
            if part != path.split('.')[-1]:
                raise ToolError(f'{part!r} in {path!r} is not a message')
            return
        t = type(sub)


def get_field(msg, path: str):
    for part in path.split('.'):
        msg = getattr(msg, part)
    return msg


def _scalar(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return '.nan' if v != v else ('.inf' if v == math.inf else ('-.inf' if v == -math.inf else repr(v)))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (bytes, bytearray)):          # a byte field is bytes of length 1: its number
        return str(v[0]) if len(v) == 1 else str(list(v))
    s = str(v)
    return "''" if s == '' else (f"'{s}'" if any(c in s for c in ':#{}[],&*?|<>=!%@`\'"') or s.strip() != s else s)


def _seq(v, full: bool) -> str:
    vals = list(v)
    if not full and len(vals) > ARRAY_HEAD:
        return '[' + ', '.join(_scalar(x) for x in vals[:ARRAY_HEAD]) + f', ...]  # {len(vals)} values'
    return '[' + ', '.join(_scalar(x) for x in vals) + ']'


def to_yaml(msg, indent: int = 0, full_arrays: bool = False) -> str:
    """A message (or field value) as YAML, like ``ros2 topic echo``; numeric arrays abbreviated."""
    pad = '  ' * indent
    if not hasattr(msg, 'get_fields_and_field_types'):
        if isinstance(msg, (list, tuple, array.array, np.ndarray)):
            return pad + _seq(msg, full_arrays)
        return pad + _scalar(msg)
    lines = []
    for name in msg.get_fields_and_field_types():
        v = getattr(msg, name)
        if hasattr(v, 'get_fields_and_field_types'):
            lines.append(f'{pad}{name}:')
            lines.append(to_yaml(v, indent + 1, full_arrays))
        elif isinstance(v, (list, tuple)) and v and hasattr(v[0], 'get_fields_and_field_types'):
            lines.append(f'{pad}{name}:')
            for item in v:
                sub = to_yaml(item, indent + 1, full_arrays).split('\n')
                sub[0] = f'{pad}- ' + sub[0].lstrip()
                lines += sub
        elif isinstance(v, (list, tuple, array.array, np.ndarray)):
            lines.append(f'{pad}{name}: {_seq(v, full_arrays)}')
        else:
            lines.append(f'{pad}{name}: {_scalar(v)}')
    return '\n'.join(lines)
