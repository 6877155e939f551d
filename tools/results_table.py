#!/usr/bin/env python3
"""Print the README's results tables (Markdown) from the project's own commands.

Usage: scripts/with_env.sh python tools/results_table.py
Runs `hnav eval --json` for both pure controllers in both environments, through the ROS graph and
headless, and `hnav field --json`, and prints the tables exactly as the README shows them.
"""
import json
import subprocess
import sys


def hnav(*args):
    out = subprocess.run([sys.executable, '-m', 'harmonic_nav.cli', *args, '--json'], capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout)


def main():
    print('| env | policy | via | time to goal per star (s) | mean (s) | crashes |')
    print('|---|---|---|---|---|---|')
    for env in ('two_room', 'horseshoe'):
        for policy in ('dirichlet', 'neumann'):
            for via in ('ros', 'headless'):
                r = hnav('eval', '--env', env, '--policy', policy, *(['--headless'] if via == 'headless' else []))
                times = ', '.join(f'{s["time_to_goal"]:.1f}' if s['outcome'] == 'goal' else s['outcome']
                                  for s in r['starts'])
                print(f'| {env} | {policy} | {r["via"]} | {times} | {r["mean_time_to_goal"]:.2f} | {r["crashes"]} |')
    print()
    print('| env | grid | free cells | Dirichlet solve (s) | Neumann solve (s) | min gradient D / N | '
          'descent reaches goal D / N |')
    print('|---|---|---|---|---|---|---|')
    for env in ('two_room', 'horseshoe'):
        f = hnav('field', '--env', env)
        g = f['min_gradient_norm']
        d = f['descent_reaches_goal']
        print(f'| {env} | {f["grid"][0]}x{f["grid"][1]} | {f["free_cells"]} | {f["solve_seconds"]["dirichlet"]:.3f} | '
              f'{f["solve_seconds"]["neumann"]:.3f} | {g["dirichlet"]:.1e} / {g["neumann"]:.1e} | '
              f'{d["dirichlet"]} / {d["neumann"]} |')


if __name__ == '__main__':
    main()
