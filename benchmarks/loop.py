#!/usr/bin/env python3
"""Lockstep control-loop rate through ROS 2 against the raw rclpy ping-pong ceiling, in one run.

Usage: scripts/with_env.sh python benchmarks/loop.py [--env two_room] [--seconds 5] [--repeat 3]

1. ceiling: two rclpy nodes in one process and one executor play ping-pong with
   nav_msgs/Odometry -> geometry_msgs/AccelStamped (each answer triggers the next odometry);
2. ours: the harmonic_nav graph (field, sim, policy nodes in one executor) drives the pure Dirichlet
   controller from every star start (5 times over) in lockstep; rate = sim steps / wall time.
3. recorder: ours again (EventsExecutor) with the rerun recorder node recording to an .rrd file; the
   ratio with/without is the cost of watching (issue 5: at most 10%, i.e. ratio >= 0.90).
Both with rclpy's SingleThreadedExecutor and with its EventsExecutor (the runner's default), measured
alternately (``--repeat`` times, best of each) so that machine noise hits all of them.
The last line is a JSON summary.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from geometry_msgs.msg import AccelStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402

EXECUTORS = {'single': SingleThreadedExecutor, 'events': EventsExecutor}


class Pinger(Node):
    def __init__(self, **kw):
        super().__init__('pinger', **kw)
        self.pub = self.create_publisher(Odometry, '/bench/odom', 10)
        self.sub = self.create_subscription(AccelStamped, '/bench/cmd', self.on_cmd, 10)
        self.count = 0
        self.msg = Odometry()

    def ping(self):
        self.msg.header.stamp.nanosec = self.count % 1_000_000_000
        self.pub.publish(self.msg)

    def on_cmd(self, msg):
        self.count += 1
        self.ping()


class Ponger(Node):
    def __init__(self, **kw):
        super().__init__('ponger', **kw)
        self.pub = self.create_publisher(AccelStamped, '/bench/cmd', 10)
        self.sub = self.create_subscription(Odometry, '/bench/odom', self.on_odom, 10)

    def on_odom(self, msg):
        cmd = AccelStamped()
        cmd.header.stamp = msg.header.stamp
        cmd.accel.linear.x = msg.pose.pose.position.x
        self.pub.publish(cmd)


def ping_pong_rate(seconds: float, domain_id: int, executor: str) -> float:
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    ex = EXECUTORS[executor](context=ctx)
    a, b = Pinger(context=ctx), Ponger(context=ctx)
    ex.add_node(a)
    ex.add_node(b)
    try:
        deadline = time.monotonic() + 5
        while a.pub.get_subscription_count() == 0 or b.pub.get_subscription_count() == 0:
            ex.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                raise RuntimeError('ping-pong nodes did not discover each other')
        a.ping()
        while a.count < 50:                       # warm up
            ex.spin_once(timeout_sec=1.0)
        c0, t0 = a.count, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            ex.spin_once(timeout_sec=1.0)
        return (a.count - c0) / (time.perf_counter() - t0)
    finally:
        ex.shutdown()
        a.destroy_node()
        b.destroy_node()
        rclpy.try_shutdown(context=ctx)


def graph_rate(env_name: str, domain_id: int, executor: str, repeat_starts: int = 5,
               record_dir: str | None = None) -> tuple[float, int]:
    from diagnostic_msgs.msg import DiagnosticStatus
    from hnav_ros import qos
    from harmonic_nav.envs import load_environment
    from harmonic_nav.runner import start_graph
    env = load_environment(env_name)
    starts = env.starts * repeat_starts        # a few thousand steps per measurement
    recorder = None if record_dir is None else {'sink': 'rrd', 'path': os.path.join(record_dir, f'loop-{domain_id}.rrd')}
    graph = start_graph(env, ['-p', 'mixing_policy:k:=0.0', '-p', 'mixing_policy:mode:=eval',
                              '-p', 'mixing_policy:starts:=[' + ', '.join(repr(c) for xy in starts for c in xy) + ']'],
                        domain_id=domain_id, executor=executor, recorder=recorder)
    first_reset = []
    graph.collector.create_subscription(
        DiagnosticStatus, qos.EPISODE_EVENT,
        lambda m: first_reset.append(time.perf_counter()) if m.message == 'reset' and not first_reset else None,
        qos.EVENTS)
    try:
        if not graph.spin_until(lambda: graph.collector.done, 120.0):
            raise RuntimeError('the graph did not finish')
        t1 = time.perf_counter()
        if recorder is not None and not graph.wait_recorder():
            raise RuntimeError('the recorder did not log every trial')
        steps = sum(r['steps'] for r in graph.collector.trials)
    finally:
        graph.shutdown()
    return steps / (t1 - first_reset[0]), steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--env', default='two_room')
    parser.add_argument('--seconds', type=float, default=4.0, help='ping-pong measuring time per repeat')
    parser.add_argument('--repeat', type=int, default=3)
    args = parser.parse_args()
    best: dict[str, dict[str, float]] = {e: {'ping_pong': 0.0, 'loop': 0.0} for e in EXECUTORS}
    steps = 0
    domain = 60
    recorded = 0.0
    pairwise: list[float] = []          # recorder run / the events run just before it, per repeat
    tmp = tempfile.mkdtemp(prefix='hnav-loop-')
    for i in range(args.repeat):
        for name in EXECUTORS:
            domain += 1
            pp = ping_pong_rate(args.seconds, domain, name)
            domain += 1
            rate, steps = graph_rate(args.env, domain, name)
            best[name]['ping_pong'] = max(best[name]['ping_pong'], pp)
            if name == 'events':
                last_events = rate
            best[name]['loop'] = max(best[name]['loop'], rate)
            print(f'repeat {i} {name:>6}: ping-pong {pp:7.0f} round trips/s, harmonic_nav lockstep {rate:7.0f} '
                  f'steps/s ({steps} steps), ratio {rate / pp:.2f}', file=sys.stderr)
        domain += 1
        rate, _ = graph_rate(args.env, domain, 'events', record_dir=tmp)
        recorded = max(recorded, rate)
        pairwise.append(rate / last_events)
        print(f'repeat {i}  events: harmonic_nav lockstep with the rerun recorder {rate:7.0f} steps/s', file=sys.stderr)
    ceiling = max(b['ping_pong'] for b in best.values())
    ours = max(b['loop'] for b in best.values())
    for name, b in best.items():
        print(f'{name:>6} executor: ping-pong {b["ping_pong"]:6.0f}/s, lockstep loop {b["loop"]:6.0f}/s, '
              f'ratio {b["loop"] / b["ping_pong"]:.2f}')
    print(f'fastest loop vs fastest ping-pong: {ours:.0f} / {ceiling:.0f} = {ours / ceiling:.2f} (target >= 0.60)')
    events = best['events']['loop']
    med = float(np.median(pairwise))
    print(f'with the rerun recorder: best {recorded:.0f} / {events:.0f} = {recorded / events:.2f} of the rate without; '
          f'per repeat {", ".join(f"{r:.2f}" for r in pairwise)}, median {med:.2f} (target >= 0.90)')
    shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps({'benchmark': 'loop', 'env': args.env, 'ratio': round(ours / ceiling, 3),
                      'ping_pong_hz': round(ceiling, 1), 'lockstep_hz': round(ours, 1),
                      'per_executor': {n: {'ping_pong_hz': round(b['ping_pong'], 1), 'lockstep_hz': round(b['loop'], 1),
                                           'ratio': round(b['loop'] / b['ping_pong'], 3)} for n, b in best.items()},
                      'recorder': {'lockstep_hz': round(recorded, 1), 'ratio': round(recorded / events, 3),
                                   'pairwise_ratios': [round(r, 3) for r in pairwise], 'median_ratio': round(med, 3),
                                   'target_ratio': 0.9},
                      'steps_per_run': steps, 'repeats': args.repeat, 'target_ratio': 0.6,
                      'machine': f'{os.cpu_count()} cores'}))


if __name__ == '__main__':
    main()
