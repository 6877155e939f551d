"""The ``hnav`` commands for a live graph: ``up`` (start one), ``topic``, ``node`` and ``param`` (inspect
one, like ros2cli; ``topic pub`` publishes), ``goal`` (a new goal for its field node), ``replay``
(re-publish a recording), and ``params`` (every node parameter)."""
from __future__ import annotations

import json
import math
import os
import sys

from .cli_common import check_robots, checked_world, die, environment, parse_nodes, stars, warn

MATCH_WAIT_S = 10.0
"""Seconds ``topic pub`` and ``goal`` wait for a subscriber to match before they give up, nothing published."""
GOAL_TIMEOUT_S = 60.0
"""Seconds ``goal --wait`` waits for the field node's new grids (a large map takes its while to solve)."""


def cmd_up(args) -> int:
    """Start the graph (policy idle unless told otherwise) and keep it up until Ctrl-C or SIGTERM (the graph's
    StopSignals: either ends the spin): for inspection, or (``--nodes``) the part of a graph that runs on this
    machine."""
    from .runner import start_graph
    nodes = parse_nodes(args.nodes)
    check_robots(args.robots)
    if args.robots > 1 and 'policy' in nodes and args.mode != 'learn':
        die(f'--robots {args.robots} with the policy node needs --mode learn (eval and idle drive one robot)')
    env = environment(args)
    world = checked_world(env)
    if 'policy' in nodes and args.mode != 'idle':
        stars(args, world)       # on a --map without --starts: random_starts (seeded), as hnav run draws them
        env = world.env
    extra = ['-p', f'mixing_policy:mode:={args.mode}']
    if args.realtime:
        extra += ['-p', 'robot_sim:clock_mode:=realtime']
    graph = start_graph(env, extra, processes=args.processes, nodes=nodes, robots=args.robots,
                        pin_cpus=not args.no_pin)
    try:
        what = f'policy {args.mode}' if 'policy' in nodes else 'no policy'
        part = '' if nodes == parse_nodes(None) else f'; nodes {", ".join("/" + n for n in graph.managed)}'
        print(f'hnav: graph up on ROS domain {os.environ.get("ROS_DOMAIN_ID", "0")} ({env.name}, {what}'
              f'{", realtime clock" if args.realtime else ""}{part}); Ctrl-C stops it', file=sys.stderr, flush=True)
        graph.spin_until(lambda: False, args.duration or 1e12)
    except KeyboardInterrupt:
        pass
    finally:
        graph.shutdown()
    return 0


def _tool():
    from .graph_tools import GraphTool
    return GraphTool()


def cmd_topic(args) -> int:
    if args.topic_cmd == 'pub':
        return _topic_pub(args)
    with _tool() as t:
        if args.topic_cmd == 'list':
            for name, types in t.settled_topics().items():
                print(f'{name} [{", ".join(types)}]' if args.show_types else name)
        elif args.topic_cmd == 'info':
            print(t.info(args.topic, args.verbose))
        elif args.topic_cmd == 'echo':
            n = t.echo(args.topic, once=args.once, field=args.field, count=args.count, timeout=args.timeout,
                       full_arrays=args.full)
            if n == 0 and args.timeout is not None:
                die(f'no message on {args.topic} within {args.timeout:g} s', code=1)
        elif args.topic_cmd == 'hz':
            stats = t.hz(args.topic, window=args.window, duration=args.duration)
            if not stats and args.duration is not None:
                die(f'fewer than two messages on {args.topic} within {args.duration:g} s', code=1)
    return 0


def _topic_pub(args) -> int:
    """``hnav topic pub``: the message is made (and bad input refused) before anything joins the graph."""
    from .graph_pub import check_topic_name, publish, pub_qos
    from .message_fill import make_message, stamps_now
    if not (math.isfinite(args.rate) and args.rate > 0):
        die(f'--rate must be a positive number of messages per second, got {args.rate:g}')
    if args.times is not None and args.times < 1:
        die(f'--times must be >= 1, got {args.times}')
    wait_subs = args.wait_matching_subscriptions
    if wait_subs is None:
        wait_subs = 1 if (args.once or args.times is not None) else 0
    if wait_subs < 0:
        die(f'--wait-matching-subscriptions must be >= 0, got {wait_subs}')
    if not (math.isfinite(args.max_wait_time) and args.max_wait_time > 0):
        die(f'--max-wait-time must be a positive number of seconds, got {args.max_wait_time:g}')
    if args.qos_depth < 1:
        die(f'--qos-depth must be >= 1, got {args.qos_depth}')
    topic = check_topic_name(args.topic)
    type_name, msg = make_message(args.type, args.values)
    # 'stamp: now' and 'header: auto' stamp every message anew, as ros2 topic pub does
    refresh = (lambda: make_message(args.type, args.values)[1]) if stamps_now(args.values) else None
    with _tool() as t:
        publish(t, topic, type_name, msg, rate=args.rate, times=1 if args.once else args.times,
                wait_subscriptions=wait_subs, wait_s=args.max_wait_time, refresh=refresh,
                qos=pub_qos(args.qos_reliability, args.qos_durability, args.qos_depth))
    return 0


def cmd_goal(args) -> int:
    """``hnav goal X,Y``: the field node of the running graph re-solves for a new goal."""
    from .envs import parse_xy
    x, y = parse_xy(args.xy, 'the goal')
    for name, value in (('--timeout', args.timeout), ('--max-wait-time', args.max_wait_time)):
        if not (math.isfinite(value) and value > 0):
            die(f'{name} must be a positive number of seconds, got {value:g}')
    from .graph_pub import send_goal
    with _tool() as t:
        result = send_goal(t, x, y, frame=args.frame, wait=args.wait, timeout=args.timeout,
                           wait_s=args.max_wait_time)
    if not result.get('acknowledged', True):
        warn(f'the field node did not acknowledge the goal on {result["topic"]} in time (--wait says whether it '
             f'took it)')
    if args.json:
        print(json.dumps(result))
    elif args.wait:
        print(f'goal ({x:g}, {y:g}): the field node published its new grids {1e3 * result["seconds"]:.0f} ms '
              f'after the goal went out on {result["topic"]}')
    else:
        print(f'goal ({x:g}, {y:g}) in frame {args.frame!r} sent on {result["topic"]} '
              f'(--wait to wait for the new grids)')
    return 0


def cmd_node(args) -> int:
    with _tool() as t:
        for n in t.settled_nodes():
            print(n)
    return 0


def cmd_param(args) -> int:
    with _tool() as t:
        if args.param_cmd == 'get':
            v = t.param_get(args.node, args.name)
            kind = {bool: 'Boolean', int: 'Integer', float: 'Double', str: 'String'}.get(type(v), 'Array')
            print(f'{kind} value is: {v}')            # as ros2 param get prints it
        else:
            print(t.param_set(args.node, args.name, args.value))
    return 0


def cmd_replay(args) -> int:
    """Re-publish an MCAP recording (hnav run --record) with its QoS and timing."""
    from .mcap_bag import read_bag, replay
    summary, _ = read_bag(args.file)
    if args.info:
        print(json.dumps(summary, indent=1))
        return 0
    if args.rate < 0:
        die(f'--rate must be >= 0 (0: as fast as possible), got {args.rate}')
    topics = [t for t in args.topics.split(',') if t] if args.topics else None
    missing = [t for t in topics or [] if t not in summary['channels']]
    if missing:
        die(f'{args.file} has no topic {", ".join(missing)} (hnav replay --info lists its topics)')
    chosen = [t for t in summary['channels'] if topics is None or t in topics]
    count = sum(summary['counts'].get(t, 0) for t in chosen)
    print(f'hnav: replaying {count} messages on {len(chosen)} topic{"s" * (len(chosen) != 1)} from {args.file}',
          file=sys.stderr)
    sent = replay(args.file, rate=args.rate, topics=topics, loop=args.loop, delay=max(args.delay, 0.0))
    print(json.dumps({'sent': sent}))
    return 0


def cmd_params(args) -> int:
    """Every node parameter as Markdown tables (the README's parameter section is this output)."""
    from harmonic_field.params import PARAMS as FIELD
    from hnav_ros.params import markdown_table
    from mixing_policy.params import PARAMS as POLICY
    from robot_sim.params import PARAMS as SIM

    from .recorder_params import PARAMS as RECORDER
    for node, specs in (('harmonic_field', FIELD), ('robot_sim', SIM), ('mixing_policy', POLICY),
                        ('hnav_recorder', RECORDER)):
        print(f'#### {node}\n\n{markdown_table(specs)}\n')
    return 0
