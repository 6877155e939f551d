#!/usr/bin/env python3
"""Soak: learn for many trials through the ROS graph; memory (RSS) and step latency at intervals.

Usage: scripts/with_env.sh python benchmarks/soak.py [--trials 2000] [--every 100] [--env two_room]
                                                   [--in-process] [--headless]

The graph runs with each node in its own process (``--in-process``: one executor, as ``hnav run``).
A probe in the runner subscribes to /odom and /cmd_accel and matches their stamps: the step latency
is the wall time from an /odom to the command that answers it (p50/p99 per interval), the loop rate
the sim steps per wall second. Every ``--every`` learning trials it prints the RSS of each node
process and of the runner (from /proc), then a summary: growth of each RSS from the end of warm-up
(the first interval) to the end, and the latency drift (last interval's p50 / first's). Issue 7's
targets: RSS growth under 20 MB over 2,000 trials, no latency drift. ``--headless`` soaks the ROS-free
learning loop alone (RSS of this process), for comparison. The last line is a JSON summary.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time

import numpy as np

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def rss_mb(pid: int | str = 'self') -> float:
    with open(f'/proc/{pid}/status') as fh:
        for line in fh:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    return float('nan')


def summarise(rows: list[dict], names: list[str]) -> dict:
    first, last = rows[0], rows[-1]
    out = {'intervals': len(rows), 'trials': last['trials'],
           'rss_mb_first': {n: round(first['rss'][n], 1) for n in names},
           'rss_mb_last': {n: round(last['rss'][n], 1) for n in names},
           'rss_growth_mb': {n: round(last['rss'][n] - first['rss'][n], 1) for n in names}}
    out['rss_growth_mb_max'] = max(out['rss_growth_mb'].values())
    if 'p50_ms' in first and first['p50_ms'] and last['p50_ms']:
        out['latency_p50_drift'] = round(last['p50_ms'] / first['p50_ms'], 3)
        out['latency_p99_drift'] = round(last['p99_ms'] / first['p99_ms'], 3) if first['p99_ms'] else None
    return out


def soak_headless(env, trials: int, every: int, seed: int) -> dict:
    from harmonic_nav.headless import build_session, build_world, run_session
    from mixing_policy.session import SessionConfig
    world = build_world(env)
    session = build_session(world, SessionConfig(trials=trials, eval_every=every, seed=seed))
    rows, t0, mark = [], time.perf_counter(), [every]
    print(f'{"trials":>7} {"wall s":>8} {"rss MB":>8}')

    def on_trial(rec):
        if session.learn_done >= mark[0]:
            rows.append({'trials': session.learn_done, 'wall_s': time.perf_counter() - t0,
                         'rss': {'headless': rss_mb()}})
            print(f'{session.learn_done:7d} {rows[-1]["wall_s"]:8.1f} {rows[-1]["rss"]["headless"]:8.1f}', flush=True)
            mark[0] += every
    run_session(world, session, on_trial=on_trial)
    return summarise(rows, ['headless'])


def soak_ros(env, trials: int, every: int, seed: int, processes: bool) -> dict:
    from geometry_msgs.msg import AccelStamped
    from hnav_ros import qos
    from harmonic_nav.runner import start_graph
    from nav_msgs.msg import Odometry

    ckpt = os.path.join(tempfile.mkdtemp(prefix='hnav-soak-'), 'checkpoint.pt')
    args = ['-p', 'mixing_policy:mode:=learn', '-p', f'mixing_policy:trials:={trials}',
            '-p', f'mixing_policy:eval_every:={every}', '-p', f'mixing_policy:seed:={seed}',
            '-p', f'mixing_policy:checkpoint:={ckpt}']
    graph = start_graph(env, args, processes=processes)
    sent: dict[tuple, float] = {}
    lat: list[float] = []
    steps = [0]

    def on_odom(msg):
        sent[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = time.perf_counter()
        steps[0] += 1

    def on_cmd(msg):
        t = sent.pop((msg.header.stamp.sec, msg.header.stamp.nanosec), None)
        if t is not None:
            lat.append(time.perf_counter() - t)
        if len(sent) > 1000:
            sent.clear()
    graph.collector.create_subscription(Odometry, qos.ODOM, on_odom, qos.RELIABLE)
    graph.collector.create_subscription(AccelStamped, qos.CMD_ACCEL, on_cmd, qos.RELIABLE)
    names = [n for n, _ in graph.commands] if processes else ['graph']
    pids = {n: p.pid for (n, _), p in zip(graph.commands, graph.procs)} if processes else {'graph': 'self'}
    names.append('runner') if processes else None
    pids.setdefault('runner', 'self')
    rows, mark, t0, t_mark, s_mark = [], every, time.perf_counter(), time.perf_counter(), 0
    print(f'{"trials":>7} {"wall s":>8} {"steps/s":>8} {"p50 ms":>7} {"p99 ms":>7}  ' +
          ' '.join(f'{n + " MB":>15}' for n in names))
    try:
        def learned():
            return sum(t.get('kind') == 'learn' for t in graph.collector.trials)
        while True:
            graph.spin_until(lambda: learned() >= mark or graph.collector.done or bool(graph.collector.failed),
                             3600)
            if graph.collector.failed:
                raise RuntimeError(graph.collector.failed)
            now = time.perf_counter()
            arr = np.array(lat) * 1e3 if lat else np.array([np.nan])
            row = {'trials': learned(), 'wall_s': now - t0, 'steps_per_s': (steps[0] - s_mark) / (now - t_mark),
                   'p50_ms': float(np.percentile(arr, 50)), 'p99_ms': float(np.percentile(arr, 99)),
                   'rss': {n: rss_mb(pids[n]) for n in names}}
            rows.append(row)
            print(f'{row["trials"]:7d} {row["wall_s"]:8.1f} {row["steps_per_s"]:8.0f} {row["p50_ms"]:7.3f} '
                  f'{row["p99_ms"]:7.3f}  ' + ' '.join(f'{row["rss"][n]:15.1f}' for n in names), flush=True)
            lat.clear()
            t_mark, s_mark = now, steps[0]
            mark += every
            if graph.collector.done:
                break
    finally:
        graph.shutdown()
    return summarise(rows, names)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--env', default='two_room')
    parser.add_argument('--trials', type=int, default=2000)
    parser.add_argument('--every', type=int, default=100, help='learning trials per interval (and evaluation)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--in-process', action='store_true', help='one executor for the three nodes')
    parser.add_argument('--headless', action='store_true', help='the ROS-free loop alone')
    args = parser.parse_args()
    if args.trials < 2 * args.every:
        parser.error('--trials must cover at least two intervals (--every)')
    import torch
    torch.set_num_threads(1)
    from harmonic_nav.envs import load_environment
    env = load_environment(args.env)
    print(f'# soak: {args.trials} trials, {args.env}, {"headless" if args.headless else "ROS graph"}'
          f'{"" if args.headless else (", in-process" if args.in_process else ", node processes")}; '
          f'{platform.machine()}, {os.cpu_count()} cpus, python {platform.python_version()}', file=sys.stderr)
    if args.headless:
        out = soak_headless(env, args.trials, args.every, args.seed)
    else:
        out = soak_ros(env, args.trials, args.every, args.seed, processes=not args.in_process)
    out.update(benchmark='soak', env=args.env, via='headless' if args.headless else 'ros',
               target_rss_growth_mb=20.0, rss_target_met=out['rss_growth_mb_max'] < 20.0,
               machine=platform.machine(), cpus=os.cpu_count())
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
