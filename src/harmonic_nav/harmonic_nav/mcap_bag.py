"""MCAP recording and replay of every topic of a run (``hnav run --record FILE.mcap``, ``hnav replay FILE``).

Messages are written as the CDR bytes they travelled as (raw subscriptions: nothing is decoded or
re-encoded), with ROS 2 schemas (``ros2msg``: the ``.msg`` definition and its dependencies, read from the
``share/<pkg>/msg/`` directories the wheels install), the ``ros2`` profile, and each channel's offered
QoS in its metadata, as rosbag2 writes them: Foxglove, ``rerun mcap info`` and the mcap readers open the
file. The bag node runs in its own process (started by the runner before the graph's nodes); replay
re-publishes the bytes with the recorded QoS and timing.
"""
from __future__ import annotations

import os
import re
import sys
import time
from pathlib import Path

from .envs import EnvError

BUILTIN = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32', 'uint32',
           'int64', 'uint64', 'string', 'wstring'}
SEPARATOR = '=' * 80


class BagError(EnvError):
    """An MCAP file that cannot be written or read (one line, exit 2)."""


def _share_dirs() -> list[Path]:
    dirs = [Path(sys.prefix) / 'share']
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / 'share')
    return dirs


def msg_file(type_name: str) -> Path:
    pkg, _, name = type_name.replace('/msg/', '/').partition('/')
    for d in _share_dirs():
        f = d / pkg / 'msg' / f'{name}.msg'
        if f.is_file():
            return f
    raise BagError(f'no .msg definition of {type_name} is installed (looked in share/{pkg}/msg/)')


def _field_types(text: str, pkg: str) -> list[str]:
    deps = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        ftype, _, rest = line.partition(' ')
        if '=' in rest.split(' ', 1)[0] or re.match(r'^\w+\s*=', rest.strip()):
            continue                                   # a constant
        base = re.sub(r'\[.*\]$', '', ftype)
        base = re.sub(r'<=\d+$', '', base)
        if base in BUILTIN:
            continue
        deps.append(base if '/' in base else f'{pkg}/{base}')
    return deps


def message_definition(type_name: str) -> str:
    """The ``ros2msg`` schema text of ``pkg/msg/Type``: its .msg file, then every dependency once."""
    root = type_name.replace('/msg/', '/')
    seen, order, todo = {root}, [], [root]
    texts = {}
    while todo:
        t = todo.pop(0)
        text = msg_file(t).read_text()
        texts[t] = text
        order.append(t)
        for dep in _field_types(text, t.split('/')[0]):
            dep = dep.replace('/msg/', '/')
            if dep not in seen:
                seen.add(dep)
                todo.append(dep)
    parts = [texts[root].rstrip('\n')]
    for t in order[1:]:
        parts.append(f'{SEPARATOR}\nMSG: {t}\n{texts[t].rstrip(chr(10))}')
    return '\n'.join(parts) + '\n'


class BagWriter:
    """An MCAP file of raw CDR messages (ROS-free: give it bytes)."""

    def __init__(self, path: Path | str):
        from mcap.writer import CompressionType, Writer
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.fh = open(self.path, 'wb')
        except OSError as exc:
            raise BagError(f'cannot write {self.path}: {exc.strerror}') from None
        self.w = Writer(self.fh, compression=CompressionType.ZSTD)
        self.w.start(profile='ros2', library='harmonic_nav')
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.closed = False

    def add_channel(self, topic: str, type_name: str, qos: dict | None = None) -> int:
        if topic in self.channels:
            return self.channels[topic]
        if type_name not in self.schemas:
            self.schemas[type_name] = self.w.register_schema(type_name, 'ros2msg',
                                                             message_definition(type_name).encode())
        meta = {'offered_qos_profiles': _qos_yaml(qos or {})}
        cid = self.w.register_channel(topic, 'cdr', self.schemas[type_name], metadata=meta)
        self.channels[topic] = cid
        self.counts[topic] = 0
        return cid

    def write(self, topic: str, data: bytes, log_time_ns: int | None = None) -> None:
        t = log_time_ns if log_time_ns is not None else time.time_ns()
        n = self.counts[topic]
        self.w.add_message(self.channels[topic], log_time=t, data=bytes(data), publish_time=t, sequence=n)
        self.counts[topic] = n + 1

    def close(self) -> None:
        if not self.closed:
            self.w.finish()
            self.fh.close()
            self.closed = True


def _qos_yaml(q: dict) -> str:
    return ('- history: keep_last\n'
            f'  depth: {q.get("depth", 10)}\n'
            f'  reliability: {q.get("reliability", "reliable")}\n'
            f'  durability: {q.get("durability", "volatile")}\n')


def read_bag(path: Path | str):
    """(summary dict, iterator of (topic, schema name, log_time_ns, data, channel metadata)); BagError if corrupt."""
    from mcap.reader import make_reader
    path = Path(path)
    if path.is_dir():
        raise BagError(f'{path} is a directory, not an MCAP file (hnav run --record FILE.mcap writes one)')
    if not path.is_file():
        raise BagError(f'{path} does not exist')
    try:
        fh = open(path, 'rb')
        reader = make_reader(fh)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError('no summary section (the file was not closed)')
        counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    except Exception as exc:                  # mcap raises several error types for a damaged file
        raise BagError(f'{path} is not a readable MCAP file: {exc}') from None

    def messages():
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                yield channel.topic, schema.name, message.log_time, message.data, dict(channel.metadata)
        except Exception as exc:
            raise BagError(f'{path} is damaged: {exc}') from None
        finally:
            fh.close()
    return {'channels': {summary.channels[c].topic: summary.schemas[summary.channels[c].schema_id].name
                         for c in summary.channels}, 'counts': counts,
            'messages': summary.statistics.message_count,
            'metadata': {summary.channels[c].topic: dict(summary.channels[c].metadata) for c in summary.channels}}, \
        messages()


# -- the ROS side -------------------------------------------------------------------------------------

def _qos_of(profile) -> dict:
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    return {'depth': profile.depth,
            'reliability': 'reliable' if profile.reliability == ReliabilityPolicy.RELIABLE else 'best_effort',
            'durability': 'transient_local' if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL else 'volatile'}


#: the bag's reader queue on the loop's topics: DDS's own threads put what arrives there and acknowledge
#: it, the bag's Python takes it from there; a KEEP_LAST queue drops its oldest once it is full. With
#: 1,000 a loaded machine's bag lost 27 and 19 steps of two trials in the middle of a 2,862-step run (CI):
#: its Python fell that far behind the loop's two writers for a moment
LOOP_READER_DEPTH = 100_000


def _profile(q: dict, depth: int = 1000):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=max(int(q.get('depth', 10)), depth if q.get('durability') != 'transient_local' else 1),
                      history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE if q.get('reliability', 'reliable') == 'reliable'
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if q.get('durability') == 'transient_local'
                      else DurabilityPolicy.VOLATILE)


def bag_main(args=None) -> None:
    """``python -m harmonic_nav.mcap_bag --ros-args -p path:=FILE``: record every topic until SIGINT."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from hnav_ros import qos
    from hnav_ros.ros_params import ParamSpec, declare_parameters
    from hnav_ros.stop_signals import StopSignals
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    from .graph_tools import message_class

    class BagNode(Node):
        def __init__(self):
            super().__init__('hnav_bag')
            self.p = declare_parameters(self, (
                ParamSpec('path', 'run.mcap', 'The MCAP file written.'),
                ParamSpec('discover_every', 0.5, 'Seconds between looks for new topics.', range=(0.05, 60.0)),))
            self.bag = BagWriter(self.p['path'])
            self.subs = {}
            for topic, (type_name, profile) in qos.TOPICS.items():     # the graph's own topics, before they exist
                self.subscribe(topic, type_name, _qos_of(profile))
            self.status_pub = self.create_publisher(DiagnosticArray, qos.DIAGNOSTICS, qos.EVENTS)
            self.create_timer(self.p['discover_every'], self.discover)
            self.create_timer(1.0, self.publish_status)
            self._matched = -1
            self.create_timer(0.05, self.publish_if_matched_changed)
            self.publish_status()

        def subscribe(self, topic, type_name, q):
            cls = message_class(type_name)
            self.bag.add_channel(topic, type_name, q)
            write = self.bag.write
            profile = _profile(q, LOOP_READER_DEPTH) if topic.endswith(LOOP_TOPICS) else _profile(q)
            self.subs[topic] = self.create_subscription(cls, topic, lambda data, t=topic: write(t, data),
                                                        profile, raw=True)

        def discover(self):
            for topic, types in self.get_topic_names_and_types():
                if topic in self.subs or not types:
                    continue
                pubs = self.get_publishers_info_by_topic(topic)
                if not pubs:
                    continue
                q = _qos_of(pubs[0].qos_profile)
                try:
                    self.subscribe(topic, types[0], q)
                except Exception as exc:        # a type the wheels do not ship: skip it, say so once
                    self.subs[topic] = None
                    self.get_logger().warning(f'not recording {topic}: {exc}')

        def loop_publishers(self) -> int:
            """Publishers of the lockstep loop's topics (any robot's /odom and /cmd_accel) that this
            bag's subscriptions have matched: the runner starts the loop once they are (volatile topics:
            what goes out before the match is not recorded)."""
            return sum(sub.get_publisher_count() for topic, sub in self.subs.items()
                       if sub is not None and topic.endswith(LOOP_TOPICS))

        def publish_if_matched_changed(self):
            if self.loop_publishers() != self._matched:
                self.publish_status()

        def publish_status(self):
            self._matched = self.loop_publishers()
            arr = DiagnosticArray()
            arr.status = [DiagnosticStatus(name='hnav_bag/status', message='recording', hardware_id='hnav_bag',
                                           values=[KeyValue(key='topics', value=str(len(self.bag.channels))),
                                                   KeyValue(key='messages', value=str(sum(self.bag.counts.values()))),
                                                   KeyValue(key='loop_publishers', value=str(self._matched))])]
            self.status_pub.publish(arr)

    node = None
    with StopSignals(repeat=False) as stops:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        try:
            node = BagNode()
            ex = SingleThreadedExecutor()     # rclpy's EventsExecutor busy-spins on raw subscriptions (checked)
            ex.add_node(node)
            try:
                while rclpy.ok():
                    stops.spin_once(ex, 0.05)
            except KeyboardInterrupt:
                drain(ex, lambda: sum(node.bag.counts.values()))
        except ExternalShutdownException:
            pass
        except (BagError, ValueError) as exc:
            print(f'hnav_bag: error: {exc}', flush=True)
            raise SystemExit(2)
        finally:
            if node is not None:
                node.bag.close()
                node.destroy_node()
            rclpy.try_shutdown()


#: the lockstep loop's topics (their ends: every robot's namespace): volatile and fast, the ones a bag that
#: matched their writers late would miss the start of
LOOP_TOPICS = ('/odom', '/cmd_accel')

#: On a stop signal the bag goes on taking what has arrived until nothing has for DRAIN_QUIET_S seconds,
#: at most DRAIN_MAX_S: a loop of several thousand steps a second outruns the bag, which then holds
#: hundreds of messages when the run ends (on a loaded CI machine a bag ended 119 of 2,862 short).
DRAIN_QUIET_S = 0.25
DRAIN_MAX_S = 5.0


def drain(executor, count, quiet: float = DRAIN_QUIET_S, longest: float = DRAIN_MAX_S) -> int:
    """Spin ``executor`` until ``count()`` has not grown for ``quiet`` seconds (at most ``longest``);
    the messages taken meanwhile."""
    start = time.monotonic()
    first = last = count()
    still = time.monotonic()
    while time.monotonic() - start < longest and time.monotonic() - still < quiet:
        executor.spin_once(timeout_sec=0.05)
        n = count()
        if n != last:
            last, still = n, time.monotonic()
    return last - first


def replay(path: Path | str, *, rate: float = 1.0, topics: list[str] | None = None, loop: bool = False,
           domain_id: int | None = None, delay: float = 1.0) -> dict[str, int]:
    """Re-publish a bag's messages with their recorded QoS and timing (scaled by ``rate``; 0 = at once).

    Every publisher is created first and given ``delay`` seconds for discovery (as ``ros2 bag play
    --delay``), so the first messages reach subscribers that are already up. Returns the counts sent.
    """
    import rclpy
    import yaml
    from rclpy.context import Context
    from rclpy.node import Node

    from .graph_tools import message_class
    summary, _ = read_bag(path)
    wanted = set(topics) if topics else None
    if wanted and not wanted <= set(summary['channels']):
        raise BagError(f'{path} has no topic {", ".join(sorted(wanted - set(summary["channels"])))}')
    ctx = Context()
    kwargs = {'context': ctx}
    if domain_id is not None:
        kwargs['domain_id'] = domain_id
    rclpy.init(**kwargs)
    node = Node('hnav_replay', context=ctx)
    pubs, sent = {}, {}
    try:
        for topic, type_name in summary['channels'].items():
            if wanted is not None and topic not in wanted:
                continue
            try:
                q = (yaml.safe_load(summary['metadata'][topic].get('offered_qos_profiles', '')) or [{}])[0]
            except yaml.YAMLError:
                q = {}
            try:
                cls = message_class(type_name)
            except Exception as exc:
                raise BagError(str(exc)) from None
            pubs[topic] = node.create_publisher(cls, topic, _profile(q))
            sent[topic] = 0
        time.sleep(delay)
        while True:
            _, msgs = read_bag(path)
            t0_bag = t0_wall = None
            for topic, _type, t, data, _meta in msgs:
                if topic not in pubs:
                    continue
                if t0_bag is None:
                    t0_bag, t0_wall = t, time.monotonic()
                if rate > 0:
                    wait = (t - t0_bag) / 1e9 / rate - (time.monotonic() - t0_wall)
                    if wait > 0:
                        time.sleep(wait)
                pubs[topic].publish(data)
                sent[topic] += 1
            if not loop:
                break
        time.sleep(0.2)                   # let the last messages leave
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return sent


if __name__ == '__main__':
    bag_main()
