#!/usr/bin/env python3
"""Learning wall time: headless vs through the ROS graph, the same seed and trials, in one run.

Usage: scripts/with_env.sh python benchmarks/learning.py [--env two_room] [--trials 300] [--seed 0]

Targets (issue 3): headless 300 trials of one seed in under 2 minutes on these 2 cores; the same run
through the ROS graph within 2x of headless. Also checks that both give the same learning curve.
Then the primitive-acceleration learner headless for ``--primitive-trials`` trials (issue 4's target:
30,000 trials of one seed in under 30 minutes; pass --primitive-trials 30000 to measure it in full).
The last line is a JSON summary.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def main() -> None:
    import torch
    from harmonic_nav.envs import load_environment
    from harmonic_nav.training import train
    from mixing_policy.session import SessionConfig
    torch.set_num_threads(1)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--env', default='two_room')
    parser.add_argument('--trials', type=int, default=300)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--primitive-trials', type=int, default=2000)
    args = parser.parse_args()
    env = load_environment(args.env)
    cfg = SessionConfig(trials=args.trials, eval_every=25, seed=args.seed)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for via in ('headless', 'ros'):
            t0 = time.perf_counter()
            res = train(env, Path(tmp) / via, cfg, headless=via == 'headless', quiet=True, k_map=False,
                        domain_id=77)
            wall = time.perf_counter() - t0
            state = torch.load(Path(tmp) / via / 'checkpoint.pt', weights_only=False)
            steps = sum(r['steps'] for r in state['records'])
            out[via] = {'wall_s': round(wall, 2), 'session_s': res['wall_s'], 'steps': steps,
                        'steps_per_s': round(steps / res['wall_s'], 1), 'curve': res['curve']}
            print(f'{via:>8}: {args.trials} trials ({steps} sim steps incl. evaluations) in {res["wall_s"]:.1f} s '
                  f'= {steps / res["wall_s"]:.0f} steps/s', file=sys.stderr)
        if args.primitive_trials > 0:
            pcfg = SessionConfig(trials=args.primitive_trials, eval_every=max(1, args.primitive_trials // 4),
                                 seed=args.seed)
            res = train(env, Path(tmp) / 'primitive', pcfg, headless=True, quiet=True, k_map=False,
                        learner='primitive')
            state = torch.load(Path(tmp) / 'primitive' / 'checkpoint.pt', weights_only=False)
            steps = sum(r['steps'] for r in state['records'])
            out['primitive'] = {'trials': args.primitive_trials, 'session_s': res['wall_s'], 'steps': steps,
                                'steps_per_s': round(steps / res['wall_s'], 1),
                                'crashes': res['crashes_during_learning']}
            print(f'primitive: {args.primitive_trials} trials ({steps} steps) in {res["wall_s"]:.1f} s '
                  f'= {steps / res["wall_s"]:.0f} steps/s, {res["crashes_during_learning"]} crashes', file=sys.stderr)
    ratio = out['ros']['session_s'] / out['headless']['session_s']
    same = out['ros']['curve'] == out['headless']['curve']
    print(f'headless {out["headless"]["session_s"]:.1f} s (target < 120 s), ROS {out["ros"]["session_s"]:.1f} s, '
          f'ROS / headless = {ratio:.2f} (target <= 2.0); same curve: {same}')
    print(json.dumps({'benchmark': 'learning', 'env': args.env, 'trials': args.trials, 'seed': args.seed,
                      'headless_s': out['headless']['session_s'], 'ros_s': out['ros']['session_s'],
                      'ros_over_headless': round(ratio, 3), 'headless_steps_per_s': out['headless']['steps_per_s'],
                      'ros_steps_per_s': out['ros']['steps_per_s'], 'same_curve': same,
                      'primitive': out.get('primitive'),
                      'machine': f'{os.cpu_count()} cores'}))


if __name__ == '__main__':
    main()
