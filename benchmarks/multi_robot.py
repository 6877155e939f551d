#!/usr/bin/env python3
"""Many robots, one learner: wall time to beat both pure policies with N = 1, 2, 4 robots, in one run.

Usage: scripts/with_env.sh python benchmarks/multi_robot.py [--robots 1,2,4] [--seeds 0,1,2]
                                                          [--trials 100] [--eval-every 10] [--in-process]

For each seed and each N the graph is started (each node, and each robot's sim, in its own process;
``--in-process``: one executor) and learns on two_room until a greedy evaluation beats both pure
policies (every star reached, mean time to goal below the better pure one: the session's
``trials_to_beat_both``); the wall time is measured from the end of the lifecycle bring-up to the report
that closes that evaluation (as the runner receives it). Every run goes on to ``--trials`` learning
trials, so that the steps/s of all robots together are measured over the same trials for every N. Issue 8's
target: 2 robots reach it in <= 0.65x the wall time of 1 robot. Printed per seed, then the ratio of
the medians over seeds and the median of the per-seed ratios; the last line is a JSON summary.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def one_run(env, robots: int, seed: int, trials: int, eval_every: int, processes: bool, domain_id: int) -> dict:
    from harmonic_nav.runner import start_graph

    ckpt = os.path.join(tempfile.mkdtemp(prefix='hnav-multi-'), 'checkpoint.pt')
    args = ['-p', 'mixing_policy:mode:=learn', '-p', f'mixing_policy:trials:={trials}',
            '-p', f'mixing_policy:eval_every:={eval_every}', '-p', f'mixing_policy:seed:={seed}',
            '-p', f'mixing_policy:checkpoint:={ckpt}']
    t_start = time.perf_counter()
    graph = start_graph(env, args, processes=processes, domain_id=domain_id, robots=robots)
    t0 = time.perf_counter()
    pure: dict[str, float] = {}
    hit: dict = {}
    seen = [0]

    def beaten() -> bool:
        trials_seen = graph.collector.trials
        for t in trials_seen[seen[0]:]:
            if t.get('pure_mean') not in (None, '', 'None'):
                pure[t['kind']] = float(t['pure_mean'])
            if t.get('kind') == 'eval' and len(pure) == 2 and t.get('last_eval') not in (None, ''):
                if not hit and float(t['last_eval']) < min(pure.values()):      # the first evaluation to beat both
                    hit.update(wall=time.perf_counter() - t0, mean=float(t['last_eval']), trials=int(t['trial']))
        seen[0] = len(trials_seen)
        # the run goes on to its last trial after the hit: the steps/s of every N are then measured
        # over the same number of learning trials (runs that stopped at the hit lasted 2-14 s, and
        # their rates moved with that length more than with N)
        return graph.collector.done or bool(graph.collector.failed)
    try:
        graph.spin_until(beaten, 3600)
        if graph.collector.failed:
            raise RuntimeError(graph.collector.failed)
        learned = sum(t.get('kind') == 'learn' for t in graph.collector.trials)
        steps = sum(int(t['steps']) for t in graph.collector.trials)
        wall = time.perf_counter() - t0
    finally:
        graph.shutdown()
    return {'robots': robots, 'seed': seed, 'beat_at_trials': hit.get('trials'), 'wall_to_beat_s': hit.get('wall'),
            'learned_mean_s': hit.get('mean'), 'pure': pure, 'learning_trials_run': learned,
            'steps': steps, 'wall_s': wall, 'steps_per_s': steps / wall, 'bring_up_s': t0 - t_start}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--env', default='two_room')
    parser.add_argument('--robots', default='1,2,4')
    parser.add_argument('--seeds', default='0,1,2')
    parser.add_argument('--trials', type=int, default=100, help='learning trials at most (default 100)')
    parser.add_argument('--eval-every', type=int, default=10)
    parser.add_argument('--in-process', action='store_true', help='one executor for every node')
    parser.add_argument('--domain-id', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', '0') or 0))
    args = parser.parse_args()
    ns = [int(n) for n in args.robots.split(',')]
    seeds = [int(s) for s in args.seeds.split(',')]
    if 1 not in ns or any(n < 1 for n in ns):
        parser.error('--robots must include 1 (the reference) and only counts >= 1')
    import torch
    torch.set_num_threads(1)
    from harmonic_nav.envs import load_environment
    env = load_environment(args.env)
    mode = 'in-process' if args.in_process else 'node processes'
    print(f'# multi-robot: {args.env}, {mode}, up to {args.trials} trials, eval every {args.eval_every}; '
          f'{platform.machine()}, {os.cpu_count()} cpus', file=sys.stderr)
    print(f'{"seed":>4} {"robots":>6} {"beat at":>8} {"wall to beat s":>15} {"steps/s":>8} {"wall s":>7}')
    runs = []
    for seed in seeds:
        for n in ns:
            r = one_run(env, n, seed, args.trials, args.eval_every, not args.in_process, args.domain_id)
            runs.append(r)
            wb = f'{r["wall_to_beat_s"]:.1f}' if r['wall_to_beat_s'] is not None else 'not reached'
            print(f'{seed:>4} {n:>6} {str(r["beat_at_trials"]):>8} {wb:>15} {r["steps_per_s"]:>8.0f} '
                  f'{r["wall_s"]:>7.1f}', flush=True)
    summary = {}
    for n in ns:
        mine = [r for r in runs if r['robots'] == n]
        walls = [r['wall_to_beat_s'] for r in mine if r['wall_to_beat_s'] is not None]
        ratios = []
        for r in mine:
            ref = next(x for x in runs if x['robots'] == 1 and x['seed'] == r['seed'])
            if r['wall_to_beat_s'] is not None and ref['wall_to_beat_s'] is not None:
                ratios.append(r['wall_to_beat_s'] / ref['wall_to_beat_s'])
        summary[n] = {'reached': f'{len(walls)}/{len(mine)}',
                      'median_wall_to_beat_s': statistics.median(walls) if walls else None,
                      'median_steps_per_s': statistics.median(r['steps_per_s'] for r in mine),
                      'per_seed_ratio_vs_1': [round(x, 3) for x in ratios],
                      'median_ratio_vs_1': round(statistics.median(ratios), 3) if ratios else None}
    ref = summary[1]['median_wall_to_beat_s']
    print(f'{"robots":>6} {"reached":>8} {"median wall to beat s":>22} {"ratio of medians":>17} '
          f'{"median per-seed ratio":>22} {"steps/s":>8}')
    for n, s in summary.items():
        med = s['median_wall_to_beat_s']
        s['ratio_of_medians_vs_1'] = round(med / ref, 3) if med is not None and ref else None
        print(f'{n:>6} {s["reached"]:>8} {med if med is None else round(med, 1)!s:>22} '
              f'{s["ratio_of_medians_vs_1"]!s:>17} {s["median_ratio_vs_1"]!s:>22} {s["median_steps_per_s"]:>8.0f}')
    two = summary.get(2, {}).get('median_ratio_vs_1')
    print(json.dumps({'benchmark': 'multi_robot', 'env': args.env, 'mode': mode, 'machine': platform.machine(),
                      'cpus': os.cpu_count(), 'summary': {str(k): v for k, v in summary.items()},
                      'target_2_robots_ratio': 0.65, 'target_met': two is not None and two <= 0.65,
                      'runs': runs}))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
