#!/usr/bin/env python3
"""Learning wall time: headless vs through the ROS graph, the same seed and trials, in one run.

Usage: scripts/with_env.sh python benchmarks/learning.py [--env two_room] [--trials 300] [--seed 0] [--repeat 3]

Targets (issue 3): headless 300 trials of one seed in under 2 minutes on these 2 cores; the same run
through the ROS graph within 2x of headless. Also checks that both give the same learning curve.
The two run ``--repeat`` times, alternating (headless, ROS, headless, ...), so that the machine's
drift hits both; the ratio is that of the two medians (each pair's ratio is printed too: on a shared
machine a single pair moved between 1.9 and 2.6 within an hour).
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
    parser.add_argument('--repeat', type=int, default=3, help='headless/ROS pairs, alternating (default 3)')
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error(f'--repeat must be at least 1, got {args.repeat}')
    env = load_environment(args.env)
    cfg = SessionConfig(trials=args.trials, eval_every=25, seed=args.seed)
    runs = {'headless': [], 'ros': []}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeat):
            for via in ('headless', 'ros'):
                t0 = time.perf_counter()
                res = train(env, Path(tmp) / f'{via}{rep}', cfg, headless=via == 'headless', quiet=True,
                            k_map=False, domain_id=77)
                wall = time.perf_counter() - t0
                state = torch.load(Path(tmp) / f'{via}{rep}' / 'checkpoint.pt', weights_only=False)
                steps = sum(r['steps'] for r in state['records'])
                runs[via].append({'wall_s': round(wall, 2), 'session_s': res['wall_s'], 'steps': steps,
                                  'steps_per_s': round(steps / res['wall_s'], 1), 'curve': res['curve']})
                print(f'{via:>8} #{rep}: {args.trials} trials ({steps} sim steps incl. evaluations) in '
                      f'{res["wall_s"]:.1f} s = {steps / res["wall_s"]:.0f} steps/s', file=sys.stderr)
        out = {}
        for via, rs in runs.items():            # the median run of each (by its session time)
            out[via] = sorted(rs, key=lambda r: r['session_s'])[len(rs) // 2]
        pairs = [round(r['session_s'] / h['session_s'], 3) for h, r in zip(runs['headless'], runs['ros'])]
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
    curve = runs['headless'][0]['curve']
    same = all(r['curve'] == curve for rs in runs.values() for r in rs)
    print(f'headless {out["headless"]["session_s"]:.1f} s (target < 120 s), ROS {out["ros"]["session_s"]:.1f} s '
          f'(medians of {args.repeat}), ROS / headless = {ratio:.2f} (target <= 2.0; pairs '
          f'{", ".join(f"{p:.2f}" for p in pairs)}); same curve: {same}')
    print(json.dumps({'benchmark': 'learning', 'env': args.env, 'trials': args.trials, 'seed': args.seed,
                      'headless_s': out['headless']['session_s'], 'ros_s': out['ros']['session_s'],
                      'ros_over_headless': round(ratio, 3), 'headless_steps_per_s': out['headless']['steps_per_s'],
                      'ros_steps_per_s': out['ros']['steps_per_s'], 'same_curve': same,
                      'repeat': args.repeat, 'pair_ratios': pairs,
                      'headless_all_s': [r['session_s'] for r in runs['headless']],
                      'ros_all_s': [r['session_s'] for r in runs['ros']],
                      'primitive': out.get('primitive'),
                      'machine': f'{os.cpu_count()} cores'}))


if __name__ == '__main__':
    main()
