#!/usr/bin/env python3
"""Where do the pure controllers stand still? Arrivals of pure Dirichlet and pure Neumann from random goals
on a map, with the creep margin and without it (``creep_margin = margin``), headless.

Usage: scripts/with_env.sh python tools/stall_survey.py MAP.yaml [--goals 8] [--speckle N --speckle-seed S]
       [--creep-margin M]

Each goal is a free cell drawn at random (``--seed``); goals the fields refuse (in an obstacle of the
configuration space, ...) are skipped and counted. From each goal, five stars are drawn as ``hnav run
--map`` draws them (``cli_common.random_starts``). ``--speckle N`` first turns N free cells occupied
(``harmonic_field.maps.speckle``: SLAM speckle). Per policy and margin: arrived, timed out (and of those,
stood still), crashed. The last line is a JSON summary.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import numpy as np


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('map')
    parser.add_argument('--goals', type=int, default=8)
    parser.add_argument('--seed', type=int, default=0, help='seed of the goal draws (default 0)')
    parser.add_argument('--speckle', type=int, default=0, metavar='N', help='free cells turned occupied first')
    parser.add_argument('--speckle-seed', type=int, default=0)
    parser.add_argument('--creep-margin', type=float, default=None, metavar='M',
                        help="the creep's margin in metres (default: mixing_policy's creep_margin)")
    args = parser.parse_args()
    if args.goals < 1 or args.speckle < 0:
        parser.error('--goals must be at least 1 and --speckle at least 0')
    if args.creep_margin is not None and not 0.0 <= args.creep_margin < 10.0:
        parser.error(f'--creep-margin must lie in [0, 10) m, got {args.creep_margin}')
    from harmonic_field.maps import load_map, save_map, speckle, trinary_pixels
    from harmonic_nav.cli_common import random_starts
    from harmonic_nav.cli_eval import STALL_SPEED
    from harmonic_nav.envs import custom_environment
    from harmonic_nav.headless import build_world, evaluate_agent
    from mixing_policy.agent import FixedMixAgent
    from mixing_policy.controller import MixedController

    omap = load_map(args.map)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(args.map)
        if args.speckle:
            omap = speckle(omap, args.speckle, args.speckle_seed)
            path = save_map(Path(tmp) / 'speckled.yaml', trinary_pixels(omap), omap.resolution, omap.origin,
                            free_thresh=0.196)         # unknown reads back as unknown, as in the original
        rng = np.random.default_rng(args.seed)
        free = np.argwhere(omap.data == 0)
        totals: dict[str, dict[str, int]] = {}
        skipped = 0
        for g in range(args.goals):
            r, c = free[rng.integers(len(free))]
            goal = omap.center_of(int(r), int(c))
            try:
                world = build_world(custom_environment(path, goal, None))
                starts = random_starts(world, 5, g)
            except ValueError as exc:             # the fields or the starts refuse this goal
                skipped += 1
                print(f'goal ({goal[0]:.2f}, {goal[1]:.2f}) skipped: {exc}', file=sys.stderr)
                continue
            margin = world.controller_params.margin
            creep_margin = world.controller_params.creep_margin if args.creep_margin is None else args.creep_margin
            sampler = world.sampler()
            for policy, k in (('dirichlet', 0.0), ('neumann', 1.0)):
                for label, creep in (('creep', creep_margin), ('no creep', margin)):
                    ctl = MixedController(sampler, dataclasses.replace(world.controller_params, creep_margin=creep))
                    t = totals.setdefault(f'{policy}, {label}', {'trials': 0, 'goal': 0, 'timeout': 0,
                                                                'stood_still': 0, 'crash': 0})
                    for res in evaluate_agent(world, FixedMixAgent(ctl, k), starts):
                        t['trials'] += 1
                        t[res.outcome] += 1
                        t['stood_still'] += res.outcome == 'timeout' and res.end_speed < STALL_SPEED
        for key, t in totals.items():
            print(f'{key:>20}: {t["goal"]} of {t["trials"]} arrived, {t["timeout"]} timed out '
                  f'({t["stood_still"]} stood still), {t["crash"]} crashed')
        print(json.dumps({'map': str(args.map), 'speckle': args.speckle, 'speckle_seed': args.speckle_seed,
                          'goals': args.goals, 'goals_skipped': skipped, 'totals': totals}))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
