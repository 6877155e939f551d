#!/usr/bin/env python3
"""Lockstep control-loop rate through ROS 2 against the raw rclpy ping-pong ceiling, in one run.

Usage: scripts/with_env.sh python benchmarks/loop.py [--env two_room] [--seconds 5] [--repeat 3]

1. ceiling: two rclpy nodes in one process and one executor play ping-pong with
   nav_msgs/Odometry -> geometry_msgs/AccelStamped (each answer triggers the next odometry), once as
   message objects ('typed') and once as serialised bytes ('raw': ``publish(bytes)`` and raw
   subscriptions, the way the sim and the policy move these two messages, hnav_ros.wire). A loop's
   ratio is to the faster of the two ceilings of its executor;
2. ours: the harmonic_nav graph (field, sim, policy nodes in one executor) drives the pure Dirichlet
   controller from every star start (5 times over) in lockstep; rate = sim steps / wall time.
3. recorder: ours again (EventsExecutor), with and without the rerun recorder node recording to an
   .rrd file, back to back, in alternating order from pair to pair (``--recorder-pairs``, default 6:
   the machine's noise from run to run is larger than the cost); the median ratio with/without is the
   cost of watching (issue 5: at most 10%, i.e. ratio >= 0.90). The runner starts the recorder at a
   lower CPU priority (runner.RECORDER_NICE). These runs are ``--recorder-starts``
   rounds of the stars long (default 25, about 11,000 steps, 3-4 s): at 5 rounds (0.7 s) the recorder's
   start-up (the map and fields it logs when they arrive) and the machine's noise decided the ratio.
   The recorder process's CPU time per step while the loop runs (its start-up left out) is printed
   beside it.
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
from hnav_ros.wire import AccelWire, OdometryWire  # noqa: E402

EXECUTORS = {'single': SingleThreadedExecutor, 'events': EventsExecutor}


class Pinger(Node):
    def __init__(self, raw=False, **kw):
        super().__init__('pinger', **kw)
        self.pub = self.create_publisher(Odometry, '/bench/odom', 10)
        self.sub = self.create_subscription(AccelStamped, '/bench/cmd', self.on_cmd, 10, raw=raw)
        self.count = 0
        self.msg = Odometry()
        self.wire = OdometryWire('map', 'base_link') if raw else None

    def ping(self):
        if self.wire is not None:
            self.pub.publish(self.wire.encode(self.count % 1_000_000_000, 0.0, 0.0, 0.0, 0.0))
            return
        self.msg.header.stamp.nanosec = self.count % 1_000_000_000
        self.pub.publish(self.msg)

    def on_cmd(self, msg):
        self.count += 1
        self.ping()


class Ponger(Node):
    def __init__(self, raw=False, **kw):
        super().__init__('ponger', **kw)
        self.pub = self.create_publisher(AccelStamped, '/bench/cmd', 10)
        self.sub = self.create_subscription(Odometry, '/bench/odom', self.on_odom, 10, raw=raw)
        self.wire = AccelWire() if raw else None

    def on_odom(self, msg):
        if self.wire is not None:
            stamp, frame_id, (x, _), _ = OdometryWire.decode(msg)
            self.pub.publish(self.wire.encode(stamp, frame_id, x, 0.0))
            return
        cmd = AccelStamped()
        cmd.header.stamp = msg.header.stamp
        cmd.accel.linear.x = msg.pose.pose.position.x
        self.pub.publish(cmd)


def ping_pong_rate(seconds: float, domain_id: int, executor: str, raw: bool = False) -> float:
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    ex = EXECUTORS[executor](context=ctx)
    a, b = Pinger(raw, context=ctx), Ponger(raw, context=ctx)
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


def process_cpu(pid: int) -> float:
    """User + system CPU seconds of a running process so far (/proc/<pid>/stat)."""
    with open(f'/proc/{pid}/stat') as fh:
        fields = fh.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def graph_rate(env_name: str, domain_id: int, executor: str, repeat_starts: int = 5,
               record_dir: str | None = None) -> tuple[float, int, float | None]:
    """(sim steps per second, sim steps, CPU seconds of the recorder process from the moment the graph
    is up, its start-up done, until it has logged every trial; None without a recorder)."""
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
    proc = graph.recorder_proc
    cpu0 = process_cpu(proc.pid) if proc is not None else None
    cpu = None
    try:
        if not graph.spin_until(lambda: graph.collector.done, 120.0):
            raise RuntimeError('the graph did not finish')
        t1 = time.perf_counter()
        if recorder is not None and not graph.wait_recorder():
            raise RuntimeError('the recorder did not log every trial')
        if cpu0 is not None:
            cpu = process_cpu(proc.pid) - cpu0
        steps = sum(r['steps'] for r in graph.collector.trials)
    finally:
        graph.shutdown()
    return steps / (t1 - first_reset[0]), steps, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--env', default='two_room')
    parser.add_argument('--seconds', type=float, default=4.0, help='ping-pong measuring time per repeat')
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--recorder-pairs', type=int, default=6,
                        help='pairs of runs with and without the recorder (>= 1; the median ratio counts)')
    parser.add_argument('--recorder-starts', type=int, default=25,
                        help='rounds of the stars in each run of the recorder pair (>= 1)')
    args = parser.parse_args()
    if args.recorder_starts < 1 or args.repeat < 1 or args.recorder_pairs < 1:
        parser.error('--repeat, --recorder-pairs and --recorder-starts must be >= 1')
    best: dict[str, dict[str, float]] = {e: {'ping_pong': 0.0, 'ping_pong_raw': 0.0, 'loop': 0.0} for e in EXECUTORS}
    steps = 0
    domain = 60
    recorded = without = 0.0
    pairwise: list[float] = []          # recorder run / the run without it beside it, per pair
    recorder_cpu: list[float] = []      # CPU seconds of the recorder process per step, per pair
    rec_steps = 0
    tmp = tempfile.mkdtemp(prefix='hnav-loop-')
    for i in range(args.repeat):
        for name in EXECUTORS:
            domain += 1
            pp = ping_pong_rate(args.seconds, domain, name)
            domain += 1
            raw = ping_pong_rate(args.seconds, domain, name, raw=True)
            domain += 1
            rate, steps, _ = graph_rate(args.env, domain, name)
            best[name]['ping_pong'] = max(best[name]['ping_pong'], pp)
            best[name]['ping_pong_raw'] = max(best[name]['ping_pong_raw'], raw)
            best[name]['loop'] = max(best[name]['loop'], rate)
            print(f'repeat {i} {name:>6}: ping-pong {pp:7.0f} round trips/s typed, {raw:7.0f} raw; harmonic_nav '
                  f'lockstep {rate:7.0f} steps/s ({steps} steps), ratio {rate / max(pp, raw):.2f}', file=sys.stderr)
    for i in range(args.recorder_pairs):      # the recorder pairs: more of them, the noise is larger than the cost
        pair = {}
        for with_recorder in ((False, True) if i % 2 == 0 else (True, False)):
            domain += 1
            pair[with_recorder], rec_steps, cpu = graph_rate(args.env, domain, 'events',
                                                             repeat_starts=args.recorder_starts,
                                                             record_dir=tmp if with_recorder else None)
            if with_recorder:
                recorder_cpu.append(cpu / rec_steps)
        recorded, without = max(recorded, pair[True]), max(without, pair[False])
        pairwise.append(pair[True] / pair[False])
        print(f'pair {i}  events, {rec_steps} steps: without the recorder {pair[False]:7.0f} steps/s, with the rerun '
              f'recorder {pair[True]:7.0f} steps/s (ratio {pairwise[-1]:.2f}; recorder CPU '
              f'{recorder_cpu[-1] * 1e6:.0f} us per step)', file=sys.stderr)
    for b in best.values():
        b['ceiling'] = max(b['ping_pong'], b['ping_pong_raw'])
    ceiling = max(b['ceiling'] for b in best.values())
    ours = max(b['loop'] for b in best.values())
    for name, b in best.items():
        print(f'{name:>6} executor: ping-pong {b["ping_pong"]:6.0f}/s typed, {b["ping_pong_raw"]:6.0f}/s raw, '
              f'lockstep loop {b["loop"]:6.0f}/s, ratio {b["loop"] / b["ceiling"]:.2f} '
              f'({b["loop"] / b["ping_pong"]:.2f} of the typed ping-pong)')
    print(f'fastest loop vs fastest ping-pong: {ours:.0f} / {ceiling:.0f} = {ours / ceiling:.2f} (target >= 0.60)')
    med = float(np.median(pairwise))
    print(f'with the rerun recorder ({rec_steps} steps a run): best {recorded:.0f} / {without:.0f} = '
          f'{recorded / without:.2f} of the rate without; per pair {", ".join(f"{r:.2f}" for r in pairwise)}, '
          f'median {med:.2f} (target >= 0.90); the recorder process {np.median(recorder_cpu) * 1e6:.0f} us CPU '
          'per step (median)')
    shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps({'benchmark': 'loop', 'env': args.env, 'ratio': round(ours / ceiling, 3),
                      'ping_pong_hz': round(ceiling, 1), 'lockstep_hz': round(ours, 1),
                      'per_executor': {n: {'ping_pong_hz': round(b['ceiling'], 1), 'lockstep_hz': round(b['loop'], 1),
                                           'ratio': round(b['loop'] / b['ceiling'], 3),
                                           'ping_pong_typed_hz': round(b['ping_pong'], 1),
                                           'ping_pong_raw_hz': round(b['ping_pong_raw'], 1),
                                           'ratio_typed': round(b['loop'] / b['ping_pong'], 3)}
                                       for n, b in best.items()},
                      'recorder': {'lockstep_hz': round(recorded, 1), 'ratio': round(recorded / without, 3),
                                   'pairwise_ratios': [round(r, 3) for r in pairwise], 'median_ratio': round(med, 3),
                                   'target_ratio': 0.9, 'without_hz': round(without, 1), 'steps_per_run': rec_steps,
                                   'recorder_cpu_us_per_step': round(float(np.median(recorder_cpu)) * 1e6, 1)},
                      'steps_per_run': steps, 'repeats': args.repeat, 'recorder_pairs': args.recorder_pairs,
                      'target_ratio': 0.6, 'machine': f'{os.cpu_count()} cores'}))


if __name__ == '__main__':
    main()
