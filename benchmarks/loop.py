#!/usr/bin/env python3
"""Lockstep control-loop rate through ROS 2 against the raw rclpy ping-pong ceiling, in one run.

Usage: scripts/with_env.sh python benchmarks/loop.py [--env two_room] [--seconds 5] [--repeat 3]

1. ceiling: two rclpy nodes in one process and one SingleThreadedExecutor play ping-pong with
   nav_msgs/Odometry -> geometry_msgs/AccelStamped (each answer triggers the next odometry);
2. ours: the harmonic_nav graph (field, sim, policy nodes in one executor) drives the pure Dirichlet
   controller from every star start in lockstep; rate = sim steps / wall time of the trials.
The two are measured alternately (``--repeat`` times, best of each) so that machine noise hits both.
The last line is a JSON summary.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import rclpy  # noqa: E402
from geometry_msgs.msg import AccelStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402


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


def ping_pong_rate(seconds: float, domain_id: int) -> float:
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    ex = SingleThreadedExecutor(context=ctx)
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


def graph_rate(env_name: str, domain_id: int) -> tuple[float, int]:
    from diagnostic_msgs.msg import DiagnosticStatus
    from harmonic_field import qos
    from harmonic_nav.envs import load_environment
    from harmonic_nav.runner import start_graph
    env = load_environment(env_name)
    starts = env.starts
    graph = start_graph(env, ['-p', 'mixing_policy:k:=0.0', '-p', 'mixing_policy:mode:=eval',
                              '-p', 'mixing_policy:starts:=[' + ', '.join(repr(c) for xy in starts for c in xy) + ']'],
                        domain_id=domain_id)
    first_reset = []
    graph.collector.create_subscription(
        DiagnosticStatus, qos.EPISODE_EVENT,
        lambda m: first_reset.append(time.perf_counter()) if m.message == 'reset' and not first_reset else None,
        qos.EVENTS)
    try:
        if not graph.spin_until(lambda: graph.collector.done, 120.0):
            raise RuntimeError('the graph did not finish')
        t1 = time.perf_counter()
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
    ceiling, ours, steps = [], [], 0
    for i in range(args.repeat):
        ceiling.append(ping_pong_rate(args.seconds, domain_id=90 + i))
        rate, steps = graph_rate(args.env, domain_id=95 + i)
        ours.append(rate)
        print(f'repeat {i}: ping-pong {ceiling[-1]:7.0f} round trips/s, harmonic_nav lockstep {rate:7.0f} '
              f'steps/s ({steps} steps), ratio {rate / ceiling[-1]:.2f}', file=sys.stderr)
    best_c, best_o = max(ceiling), max(ours)
    print(f'ping-pong ceiling (best of {args.repeat}): {best_c:.0f} round trips/s')
    print(f'lockstep loop     (best of {args.repeat}): {best_o:.0f} steps/s')
    print(f'ratio: {best_o / best_c:.2f} (target >= 0.60)')
    print(json.dumps({'benchmark': 'loop', 'env': args.env, 'ping_pong_hz': round(best_c, 1),
                      'lockstep_hz': round(best_o, 1), 'ratio': round(best_o / best_c, 3),
                      'ratio_per_repeat': [round(o / c, 3) for o, c in zip(ours, ceiling)],
                      'steps_per_run': steps, 'target_ratio': 0.6, 'machine': f'{os.cpu_count()} cores'}))


if __name__ == '__main__':
    main()
