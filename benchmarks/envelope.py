#!/usr/bin/env python3
"""Time efficiency of the pure controllers: measured time / the time-optimal profile along the field's streamline.

Usage: scripts/with_env.sh python benchmarks/envelope.py [--envs two_room,horseshoe] [--caps 2,4,0]

For every star of each environment, pure Dirichlet (k = 0) and pure Neumann (k = 1) run headless under each
speed cap (0 = no cap) with the default streamline envelope and, side by side, with the straight-ray
('directional') envelope. Each time is divided by the minimum time along that field's own streamline from
the star (mixing_policy.profile: forward-backward pass over arc length, |a| <= a_max shared between the
tangential part and v^2 kappa, from rest, no stop at the goal). Targets (issue 12): every ratio <= 1.15
(below 1 is fine: the robot cut a corner), and the time non-increasing in the cap (2% or one step of slack).
``-p NAME:=VALUE`` sets a field of the controller's ControllerParams for every run (``-p
safety_filter:=false``: what the filter costs). Also the safety filter's share of the steps, and per star the length of the executed path (sampled
every control step) over the streamline's (``path_ratio``: above 1 where the robot went the longer way
round a curve). The last line is a JSON summary.
"""
from __future__ import annotations

import argparse
import collections
import json

import numpy as np


def ratio_summary(ratios, outcomes) -> str:
    """'mean M max X' over the stars that arrived (ratio None: it did not), and how the others ended.

    >>> ratio_summary([1.1, 1.3], ['goal', 'goal'])
    'mean 1.20 max 1.30'
    >>> ratio_summary([None, 1.2, None], ['crash', 'goal', 'timeout'])
    'mean 1.20 max 1.20 (1 of 3 arrived; 1 crash, 1 timeout)'
    >>> ratio_summary([None, None], ['crash', 'crash'])
    'no star arrived (0 of 2; 2 crash)'
    """
    ok = [x for x in ratios if x is not None]
    ends = collections.Counter(o for o in outcomes if o != 'goal')
    how = ', '.join(f'{n} {o}' for o, n in sorted(ends.items()))
    if not ok:
        return f'no star arrived (0 of {len(ratios)}; {how})'
    tail = '' if len(ok) == len(ratios) else f' ({len(ok)} of {len(ratios)} arrived; {how})'
    return f'mean {float(np.mean(ok)):.2f} max {max(ok):.2f}{tail}'


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--envs', default='two_room,horseshoe')
    parser.add_argument('--caps', default='2,4,0')
    parser.add_argument('-p', '--param', action='append', default=[], metavar='NAME:=VALUE',
                        help='a setting of the controller (mixing_policy.controller.ControllerParams) for every '
                             'run (repeatable), e.g. safety_filter:=false to see what the filter costs (a run '
                             'without it may crash; the policy node has no such parameter)')
    args = parser.parse_args()
    import dataclasses

    import yaml
    from mixing_policy.controller import ControllerParams, MixedController
    extra = {}
    for item in args.param:
        name, sep, value = item.partition(':=')
        if not sep or name not in {f.name for f in dataclasses.fields(ControllerParams)}:
            parser.error(f'--param must be NAME:=VALUE with NAME a field of ControllerParams, got {item!r}')
        extra[name] = yaml.safe_load(value)
    from harmonic_nav.envs import load_environment
    from harmonic_nav.headless import build_world
    from mixing_policy.profile import field_streamline, optimal_profile_time, path_curvature

    caps = [float(c) for c in args.caps.split(',')]
    summary = {'target_ratio': 1.15, 'params': extra, 'envs': {}}
    for name in args.envs.split(','):
        env_out = {}
        for gov in ('streamline', 'directional'):
            for k, pol in ((0.0, 'dirichlet'), (1.0, 'neumann')):
                rows = {}
                for cap in caps:
                    world = build_world(load_environment(name, {'mixing_policy': {'v_max': cap, 'governor': gov}}))
                    sim, smp = world.sim(), world.sampler()
                    ctl = MixedController(smp, dataclasses.replace(world.controller_params, **extra))
                    times, ratios, paths, ends, modes = [], [], [], [], collections.Counter()
                    for star in world.env.starts:
                        sim.reset(np.asarray(star, float), np.zeros(2))
                        length, last = 0.0, np.array(sim.pos, float)
                        while True:
                            acc, info = ctl.command(sim.pos, sim.vel, k)
                            modes[info.mode] += 1
                            r = sim.step(acc)
                            here = np.array(r.pos, float)
                            length += float(np.hypot(*(here - last)))
                            last = here
                            if r.event:
                                break
                        t = float(r.t) if r.event == 'goal' else None
                        pts = field_streamline(smp, star, k, world.fields.goal_xy, world.sim_params.goal_radius)
                        s, kap = path_curvature(pts, world.omap.resolution)
                        opt = optimal_profile_time(s, kap, world.sim_params.a_max, world.controller_params.speed_cap)
                        times.append(t)
                        ends.append(r.event)
                        ratios.append(None if t is None else round(t / opt, 3))
                        # the executed path (sampled every step) against the streamline: where the PD lags
                        # through a curve the robot drives the longer way round
                        paths.append(None if t is None else round(length / float(s[-1]), 3))
                    n = sum(modes.values())
                    rows[cap] = {'times': times, 'ratio': ratios, 'path_ratio': paths, 'outcomes': ends,
                                 'filter_share': round((modes['turn_brake'] + modes['brake']) / n, 4),
                                 'creep_share': round(modes['creep'] / n, 4)}
                    print(f'{name:>10} {gov:>11} {pol:>9} cap {cap or "none":>4}: ratio per star '
                          f'{ratios} {ratio_summary(ratios, ends)}; filter {100 * rows[cap]["filter_share"]:.1f}%'
                          f' of steps; path / streamline {paths}', flush=True)
                mono = True
                for lo, hi in zip(caps, caps[1:]):
                    for a, b in zip(rows[lo]['times'], rows[hi]['times']):
                        if a is None or b is None or b > max(1.02 * a, a + 0.1) + 1e-9:
                            mono = False
                env_out[f'{gov}/{pol}'] = {'caps': {str(c): v for c, v in rows.items()}, 'monotone': mono}
        summary['envs'][name] = env_out
    met = all(all(x is not None and x <= 1.15 for c in v['caps'].values() for x in c['ratio'])
              for e in summary['envs'].values() for key, v in e.items() if key.startswith('streamline'))
    mono = all(v['monotone'] for e in summary['envs'].values() for key, v in e.items() if key.startswith('streamline'))
    summary['efficient_met'] = met
    summary['monotone_met'] = mono
    print(f'streamline envelope: every ratio <= 1.15: {"met" if met else "NOT met"}; monotone in the cap: '
          f'{"met" if mono else "NOT met"}')
    print(json.dumps(summary))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
