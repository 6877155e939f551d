"""The paper's comparison: the harmonic learner against Q-learning over primitive accelerations.

Both learners run headless (the long runs), one process per (learner, seed), with the same simulator,
reward, crash rule and network family (`PrimitiveLearner` subclasses the harmonic learner).
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import torch

from .cli_common import map_children, run_child
from .experiment import mean_ci95, same_stars

PAPER = {'primitive_trials_to_match': '> 20,000', 'primitive_crashes': '> 200', 'harmonic_crashes': '0 (implied)',
         'asymptotic_gain_pct': '6'}


def _run(env_args, learner, trials, eval_every, seed, out: Path) -> dict:
    cmd = [sys.executable, '-m', 'harmonic_nav.cli', 'run', *env_args, '--learner', learner, '--trials', str(trials),
           '--eval-every', str(eval_every), '--seed', str(seed), '--out', str(out), '--headless', '--json',
           '--no-k-map', '--rerun', 'off', '--no-figures']
    proc = run_child(cmd, dict(os.environ))
    if proc.returncode != 0:
        last = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f'exit {proc.returncode}'
        raise RuntimeError(f'{learner} seed {seed} failed: {last}')
    res = json.loads(proc.stdout)
    records = torch.load(out / 'checkpoint.pt', weights_only=False)['records']
    crashes = np.cumsum([r['outcome'] == 'crash' for r in records if r['kind'] == 'learn'])
    res['cumulative_crashes'] = [int(crashes[p['trials'] - 1]) if p['trials'] else 0 for p in res['curve']]
    return res


def compare_learners(env: str, env_args: list[str], seeds: list[int], harmonic_trials: int, max_primitive: int,
                     primitive_eval_every: int, out: Path, jobs: int = 2) -> dict:
    jobs_list = [('harmonic', s, harmonic_trials, max(1, harmonic_trials // 4)) for s in seeds] + \
                [('primitive', s, max_primitive, primitive_eval_every) for s in seeds]
    runs = map_children(lambda j: _run(env_args, j[0], j[2], j[3], j[1], out / f'{j[0]}_seed{j[1]}'), jobs_list,
                        jobs)
    same_stars(runs)
    harm = runs[:len(seeds)]
    prim = runs[len(seeds):]
    per_seed = []
    for s, h, p in zip(seeds, harm, prim):
        level = h['curve'][-1]['mean_time_to_goal']
        match = next((pt['trials'] for pt in p['curve'] if all(o == 'goal' for o in pt['outcomes'])
                      and pt['mean_time_to_goal'] <= level), None)
        p_final = p['curve'][-1]['mean_time_to_goal']
        per_seed.append({'seed': s, 'harmonic_level': level, 'primitive_final': p_final,
                         'primitive_trials_to_match': match,
                         'primitive_crashes': p['crashes_during_learning'],
                         'harmonic_crashes': h['crashes_during_learning'],
                         'asymptotic_gain_pct': 100 * (level - p_final) / level})
    matches = [r['primitive_trials_to_match'] for r in per_seed]
    gain_mean, gain_ci = mean_ci95([r['asymptotic_gain_pct'] for r in per_seed])

    def learner_block(rs):
        n = min(len(r['curve']) for r in rs)
        curve = []
        for i in range(n):
            m, ci = mean_ci95([r['curve'][i]['mean_time_to_goal'] for r in rs])
            curve.append({'trials': rs[0]['curve'][i]['trials'], 'mean': m, 'ci95': list(ci),
                          'cumulative_crashes': [r['cumulative_crashes'][i] for r in rs]})
        return {'curve': curve, 'final_level': curve[-1]['mean'], 'trials': rs[0]['trials']}

    return {'env': env, 'seeds': seeds, 'via': 'headless',
            'harmonic': learner_block(harm), 'primitive': learner_block(prim),
            'primitive_trials_to_match': None if None in matches else max(matches),
            'primitive_trials_to_match_per_seed': matches,
            'primitive_crashes': float(np.mean([r['primitive_crashes'] for r in per_seed])),
            'harmonic_crashes': float(np.mean([r['harmonic_crashes'] for r in per_seed])),
            'asymptotic_gain_pct': gain_mean, 'asymptotic_gain_pct_ci95': list(gain_ci),
            'pure': harm[0]['pure'], 'per_seed': per_seed, 'paper': PAPER}


def markdown(s: dict) -> str:
    n = len(s['seeds'])
    match = s['primitive_trials_to_match']
    rows = [
        f'Comparison on {s["env"]} ({n} seed{"s" * (n != 1)}, headless; harmonic {s["harmonic"]["trials"]} trials, primitive '
        f'up to {s["primitive"]["trials"]} trials)',
        '',
        '| figure | measured (mean over seeds; per seed) | paper |',
        '|---|---|---|',
        f'| primitive trials to reach the harmonic level at {s["harmonic"]["trials"]} trials | '
        f'{match if match is not None else "not reached within the budget"}; '
        f'[{", ".join("not reached" if m is None else str(m) for m in s["primitive_trials_to_match_per_seed"])}] '
        f'| {PAPER["primitive_trials_to_match"]} |',
        f'| primitive crashes during learning | {s["primitive_crashes"]:.0f}; '
        f'{[r["primitive_crashes"] for r in s["per_seed"]]} | {PAPER["primitive_crashes"]} |',
        f'| harmonic crashes during learning | {s["harmonic_crashes"]:.0f}; '
        f'{[r["harmonic_crashes"] for r in s["per_seed"]]} | {PAPER["harmonic_crashes"]} |',
        f'| asymptotic gain of primitive over harmonic (%) | {s["asymptotic_gain_pct"]:+.1f} '
        f'[{s["asymptotic_gain_pct_ci95"][0]:+.1f}, {s["asymptotic_gain_pct_ci95"][1]:+.1f}]; '
        f'{[round(r["asymptotic_gain_pct"], 1) for r in s["per_seed"]]} | {PAPER["asymptotic_gain_pct"]} |',
        '',
    ]
    return '\n'.join(rows) + '\n'
