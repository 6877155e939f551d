#!/usr/bin/env python3
"""Print the README's results tables (Markdown) from the project's own commands.

Usage: scripts/with_env.sh python tools/results_table.py              (pure controllers and fields)
       scripts/with_env.sh python tools/results_table.py EXPERIMENT.json... (learning, from hnav experiment)
       scripts/with_env.sh python tools/results_table.py --k-map RUN_DIR X1,X2,...
           (the zero-velocity greedy k of a run, mean per band of x between the given metres)
Runs `hnav eval --json` for both pure controllers in both environments, through the ROS graph and
headless, and `hnav field --json`, and prints the tables exactly as the README shows them; given
experiment.json files written by `hnav experiment`, prints the learning tables instead.
"""
import json
import subprocess
import sys


def hnav(*args):
    out = subprocess.run([sys.executable, '-m', 'harmonic_nav.cli', *args, '--json'], capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout)


def arrived(r):
    """'n of m' of an `hnav eval --json` result (older results have no "arrived": counted here)."""
    return r.get('arrived') or f'{sum(s["outcome"] == "goal" for s in r["starts"])} of {len(r["starts"])}'


def failed_note(point):
    """', n of m star trials arrived' where some did not (a curve mean counts them as the timeout)."""
    if point.get('arrived', point.get('star_trials')) == point.get('star_trials'):
        return ''
    return f', {point["arrived"]} of {point["star_trials"]} star trials arrived'


def pure_cell(s, kind):
    """A pure policy's mean of an experiment, with 'n of m arrived' where a star failed (counted as the timeout)."""
    times = s['pure'].get(f'{kind}_times', [])
    note = f' ({sum(t is not None for t in times)} of {len(times)} arrived)' if None in times else ''
    return f'{s["pure"][kind]:.2f}{note}'


def learning_tables(paths):
    print('| env | via | seeds | pure Dirichlet (s) | pure Neumann (s) | learned at 300 trials: mean [95% interval] (s) | '
          'gain vs better pure | best point | trials to beat both (upper 95% bound) | per seed | crashes |')
    print('|---|---|---|---|---|---|---|---|---|---|---|')
    for path in paths:
        s = json.load(open(path))
        f, b = s['final'], s['best_point']
        print(f'| {s["env"]} | {s["via"]} | {len(s["seeds"])} | {pure_cell(s, "dirichlet")} | {pure_cell(s, "neumann")} | '
              f'{f["mean"]:.2f} [{f["ci95"][0]:.2f}, {f["ci95"][1]:.2f}]{failed_note(s["curve"][-1])} | '
              f'{f["gain_vs_better_pure_pct"]:+.1f}% | '
              f'{b["mean"]:.2f} at {b["trials"]} | {s["trials_to_beat_both_ci"]} | {s["trials_to_beat_both_per_seed"]} | '
              f'{s["crashes_during_learning"]} |')
    print()
    for path in paths:
        s = json.load(open(path))
        print(f'Learning curve, {s["env"]} ({s["via"]}): trials -> mean [95% interval] of the greedy time to goal (s)')
        print()
        print('| ' + ' | '.join(str(p['trials']) for p in s['curve']) + ' |')
        print('|' + '---|' * len(s['curve']))
        print('| ' + ' | '.join(f'{p["mean"]:.2f} [{p["ci95"][0]:.2f}, {p["ci95"][1]:.2f}]{failed_note(p)}'
                                for p in s['curve']) + ' |')
        print()


def k_map_bands(run_dir, edges):
    """Mean greedy k at zero velocity (results.json's k_map, paper Fig. 2D / 3C) per band of x."""
    import numpy as np
    res = json.load(open(f'{run_dir}/results.json'))
    spec = json.load(open(f'{run_dir}/run.json'))
    import yaml
    meta = yaml.safe_load(open(spec['map_yaml']))
    k = np.array([[np.nan if v is None else v for v in row] for row in res['k_map']], float)
    x = meta['origin'][0] + (np.arange(k.shape[1]) + 0.5) * meta['resolution']
    bounds = [-np.inf, *edges, np.inf]
    cells = []
    for lo, hi in zip(bounds, bounds[1:]):
        band = k[:, (x >= lo) & (x < hi)]
        name = (f'x < {hi:g} m' if lo == -np.inf else f'x >= {lo:g} m' if hi == np.inf else f'{lo:g} <= x < {hi:g} m')
        cells.append(f'{name}: {np.nanmean(band):.2f}')
    print(f'{res.get("env", run_dir)} (seed {res["seed"]}, {res["trials"]} trials): mean greedy k at zero velocity, '
          + '; '.join(cells))


def main():
    if len(sys.argv) > 1 and sys.argv[1] == '--k-map':
        k_map_bands(sys.argv[2], [float(v) for v in sys.argv[3].split(',')])
        return
    if len(sys.argv) > 1:
        learning_tables(sys.argv[1:])
        return
    print('| env | policy | via | time to goal per star (s) | mean (s) | arrived | crashes |')
    print('|---|---|---|---|---|---|---|')
    for env in ('two_room', 'horseshoe', 'office'):
        for policy in ('dirichlet', 'neumann'):
            for via in ('ros', 'headless'):
                r = hnav('eval', '--env', env, '--policy', policy, *(['--headless'] if via == 'headless' else []))
                times = ', '.join(f'{s["time_to_goal"]:.1f}' if s['outcome'] == 'goal' else s['outcome']
                                  for s in r['starts'])
                mean = r['mean_time_to_goal']      # null unless every star arrived
                print(f'| {env} | {policy} | {r["via"]} | {times} | {"-" if mean is None else f"{mean:.2f}"} | '
                      f'{arrived(r)} | {r["crashes"]} |')
    print()
    print('| env | grid | free cells | Dirichlet solve (s) | Neumann solve (s) | min gradient D / N | '
          'descent reaches goal D / N |')
    print('|---|---|---|---|---|---|---|')
    for env in ('two_room', 'horseshoe', 'office'):
        f = hnav('field', '--env', env)
        g = f['min_gradient_norm']
        d = f['descent_reaches_goal']
        print(f'| {env} | {f["grid"][0]}x{f["grid"][1]} | {f["free_cells"]} | {f["solve_seconds"]["dirichlet"]:.3f} | '
              f'{f["solve_seconds"]["neumann"]:.3f} | {g["dirichlet"]:.1e} / {g["neumann"]:.1e} | '
              f'{d["dirichlet"]} / {d["neumann"]} |')


if __name__ == '__main__':
    main()
