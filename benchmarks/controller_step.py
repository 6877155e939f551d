#!/usr/bin/env python3
"""The PD controller's command alone: microseconds per MixedController.command over the paper's stars.

Usage: scripts/with_env.sh python benchmarks/controller_step.py [--envs two_room,horseshoe] [--ks 0,0.5,1]
       [--repeat 3]

Every star of each environment is driven headless to its end at each constant k (no cap: the default
streamline envelope and the safety filter), and every call of ``command`` is timed with perf_counter;
the figure is the median over ``--repeat`` passes of the mean per call. Also printed: a checksum of all
the accelerations commanded (their exact float64 sum, as a hex string), which is the same for two
commits exactly when the two controllers command the same bits along these trajectories. To compare
with an older commit, run this file with ``PYTHONPATH`` pointing at that commit's ``src/mixing_policy``
and ``src/robot_sim`` (a ``git worktree``), alternating with the current code. The last line is a JSON
summary. No target: the policy step and the loop benchmarks carry the targets this feeds into.
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import time

import numpy as np


def one_pass(worlds, ks) -> tuple[float, int, list[float]]:
    clock = time.perf_counter
    total, calls, values = 0.0, 0, []
    for world in worlds:
        ctl, sim = world.controller(), world.sim()
        for k in ks:
            for star in world.env.starts:
                sim.reset(np.asarray(star, float), np.zeros(2))
                while True:
                    t = clock()
                    acc, _info = ctl.command(sim.pos, sim.vel, k)
                    total += clock() - t
                    calls += 1
                    values.extend((float(acc[0]), float(acc[1])))
                    r = sim.step(acc)
                    if r.event:
                        break
    return total, calls, values


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--envs', default='two_room,horseshoe')
    parser.add_argument('--ks', default='0,0.5,1')
    parser.add_argument('--repeat', type=int, default=3)
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error(f'--repeat must be at least 1, got {args.repeat}')
    from harmonic_nav.envs import load_environment
    from harmonic_nav.headless import build_world
    ks = [float(k) for k in args.ks.split(',')]
    worlds = [build_world(load_environment(name)) for name in args.envs.split(',')]
    means, checksums, calls = [], set(), 0
    for _ in range(args.repeat):
        total, calls, values = one_pass(worlds, ks)
        means.append(1e6 * total / calls)
        checksums.add(math.fsum(values).hex())
    if len(checksums) != 1:
        raise SystemExit(f'the commands differ between passes: {sorted(checksums)}')
    us = statistics.median(means)
    checksum = checksums.pop()
    print(f'{calls} commands a pass ({args.envs}, k in {ks}): {us:.1f} us each (median of {args.repeat} passes: '
          f'{", ".join(f"{m:.1f}" for m in means)}); checksum of the accelerations {checksum}')
    print(json.dumps({'benchmark': 'controller_step', 'envs': args.envs.split(','), 'ks': ks, 'commands': calls,
                      'us_per_command': round(us, 2), 'passes_us': [round(m, 2) for m in means],
                      'checksum': checksum}))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
