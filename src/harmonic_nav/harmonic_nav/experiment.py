"""Aggregating learning runs over seeds: mean and 95% interval (Student t) per evaluation point."""
from __future__ import annotations

import math

import numpy as np
from scipy import stats


def mean_ci95(values) -> tuple[float, tuple[float, float]]:
    """Mean and the two-sided 95% Student-t interval of the mean.

    >>> m, (lo, hi) = mean_ci95([1.0, 2.0, 3.0])
    >>> m, round(lo, 3), round(hi, 3)
    (2.0, -0.484, 4.484)
    """
    v = np.asarray(values, float)
    m = float(v.mean())
    if len(v) < 2:
        return m, (m, m)
    half = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))
    return m, (m - half, m + half)


def same_stars(runs: list[dict]) -> None:
    """Refuse runs that start from different stars: their means, and the pure baseline of the first run,
    would compare different trials (a ValueError naming the first run that differs)."""
    first = runs[0].get('stars')
    for r in runs[1:]:
        if r.get('stars') != first:
            raise ValueError(f'seed {r.get("seed")} starts from other stars than seed {runs[0].get("seed")}: '
                             'their curves cannot be averaged')


def aggregate(env: str, runs: list[dict], via: str) -> dict:
    """One summary of several ``hnav run --json`` results (same env, trials and schedule)."""
    if not runs:
        raise ValueError('no runs to aggregate')
    same_stars(runs)
    n_points = min(len(r['curve']) for r in runs)
    pure_d, pure_n = runs[0]['pure']['dirichlet'], runs[0]['pure']['neumann']
    best = min(pure_d, pure_n)
    curve = []
    for i in range(n_points):
        vals = [r['curve'][i]['mean_time_to_goal'] for r in runs]
        m, ci = mean_ci95(vals)
        outcomes = [o for r in runs for o in r['curve'][i].get('outcomes', [])]
        curve.append({'trials': runs[0]['curve'][i]['trials'], 'mean': m, 'ci95': list(ci), 'per_seed': vals,
                      # the star trials of this point over all seeds (a failed one counts as the timeout in m)
                      'arrived': sum(o == 'goal' for o in outcomes), 'star_trials': len(outcomes)})
    beat_ci = next((p['trials'] for p in curve if p['ci95'][1] < best), None)
    beat_mean = next((p['trials'] for p in curve if p['mean'] < best), None)
    final = curve[-1]
    return {'env': env, 'via': via, 'seeds': [r['seed'] for r in runs],
            'trials': runs[0]['trials'],
            'pure': {'dirichlet': pure_d, 'neumann': pure_n, 'better': 'dirichlet' if pure_d <= pure_n else 'neumann',
                     'dirichlet_times': runs[0]['pure'].get('dirichlet_times', []),
                     'neumann_times': runs[0]['pure'].get('neumann_times', [])},
            'curve': curve,
            'final': {'mean': final['mean'], 'ci95': final['ci95'],
                      'gain_vs_better_pure_pct': 100 * (best - final['mean']) / best},
            'best_point': min(curve, key=lambda p: p['mean']),
            'trials_to_beat_both': beat_mean,
            'trials_to_beat_both_ci': beat_ci,
            'trials_to_beat_both_per_seed': [r['trials_to_beat_both'] for r in runs],
            'crashes_during_learning': sum(r['crashes_during_learning'] for r in runs),
            'crashes_per_seed': [r['crashes_during_learning'] for r in runs],
            'per_seed': [{'seed': r['seed'], 'curve': [(p['trials'], p['mean_time_to_goal']) for p in r['curve']],
                          'wall_s': r['wall_s']} for r in runs]}
