#!/usr/bin/env python3
"""Live goal changes: time from a /goal_pose to the new gradient grids in the policy node, in one run.

Usage: scripts/with_env.sh python benchmarks/live_goal.py [--envs two_room,office] [--goals 5]

The graph (field, sim, policy; one process, EventsExecutor) runs with the policy idle; the benchmark
publishes a geometry_msgs/PoseStamped on /goal_pose and waits until the policy node has rebuilt its
controller from the re-published grids. Reported per map: that latency (median and max over the goals),
and the field node's own solve time for the same goals (both fields, in parallel threads), so the
transport share is visible. Target (issue 6): under 100 ms on a 256 x 256 map (the office map).
The last line is a JSON summary.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import numpy as np  # noqa: E402

#: goals per environment (free cells, spread over the map)
GOALS = {'two_room': [(4.0, 10.0), (20.0, 10.0), (9.0, 4.0), (24.0, 2.0), (2.5, 2.5), (21.0, 3.0)],
         'office': [(4.0, 24.0), (22.0, 17.0), (12.8, 12.8), (5.0, 10.0), (20.0, 2.0), (16.0, 4.0)]}


def measure(env_name: str, n_goals: int, domain_id: int) -> dict:
    from geometry_msgs.msg import PoseStamped
    from hnav_ros import qos
    from harmonic_nav.envs import load_environment
    from harmonic_nav.runner import start_graph
    from mixing_policy.policy_node import PolicyNode
    from harmonic_field.field_node import FieldNode
    env = load_environment(env_name)
    graph = start_graph(env, ['-p', 'mixing_policy:mode:=idle'], domain_id=domain_id)
    policy = next(n for n in graph.nodes if isinstance(n, PolicyNode))
    field = next(n for n in graph.nodes if isinstance(n, FieldNode))
    pub = graph.collector.create_publisher(PoseStamped, qos.GOAL_POSE, qos.RELIABLE)
    latencies, solves = [], []
    shape = None
    try:
        if not graph.spin_until(lambda: policy.controller is not None and pub.get_subscription_count() > 0, 60):
            raise RuntimeError('the graph did not come up')
        shape = list(field.omap.shape)          # the managed field node drops its map at cleanup
        for goal in GOALS[env_name][:n_goals]:
            before = policy.controller
            msg = PoseStamped()
            msg.header.frame_id = 'map'
            msg.pose.position.x, msg.pose.position.y = goal
            msg.pose.orientation.w = 1.0
            t0 = time.perf_counter()
            pub.publish(msg)
            if not graph.spin_until(lambda: policy.controller is not before
                                    and tuple(field.fields.goal_xy) == goal, 30):
                raise RuntimeError(f'goal {goal} never reached the policy')
            latencies.append(time.perf_counter() - t0)
            solves.append(field.fields.solve_seconds['both_wall'])
            print(f'{env_name} goal {goal}: policy has the new grids after {latencies[-1] * 1e3:.0f} ms '
                  f'(field solve {solves[-1] * 1e3:.0f} ms)', file=sys.stderr)
    finally:
        graph.shutdown()
    return {'env': env_name, 'grid': shape, 'goals': len(latencies),
            'latency_ms': {'median': round(1e3 * float(np.median(latencies)), 1), 'max': round(1e3 * max(latencies), 1),
                           'all': [round(1e3 * x, 1) for x in latencies]},
            'solve_ms': {'median': round(1e3 * float(np.median(solves)), 1)},
            'transport_ms_median': round(1e3 * float(np.median(np.array(latencies) - np.array(solves))), 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--envs', default='two_room,office')
    parser.add_argument('--goals', type=int, default=5)
    args = parser.parse_args()
    out = []
    for i, name in enumerate(args.envs.split(',')):
        r = measure(name, args.goals, 70 + i)
        out.append(r)
        print(f'{name} {r["grid"][0]}x{r["grid"][1]}: goal -> new grids in the policy: median '
              f'{r["latency_ms"]["median"]:.0f} ms, max {r["latency_ms"]["max"]:.0f} ms; of which the field solve '
              f'{r["solve_ms"]["median"]:.0f} ms (median)')
    big = next((r for r in out if r['grid'] == [256, 256]), None)
    if big:
        print(f'256x256 target < 100 ms: {"met" if big["latency_ms"]["max"] < 100 else "not met"} '
              f'(median {big["latency_ms"]["median"]:.0f} ms)')
    print(json.dumps({'benchmark': 'live_goal', 'results': out, 'target_ms_256': 100,
                      'machine': f'{os.cpu_count()} cores'}))


if __name__ == '__main__':
    main()
