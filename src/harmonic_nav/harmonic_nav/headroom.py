"""How much there is to learn: per star, a physical lower bound, both pure controllers, the best constant k
and (from a run) the learned policy. ROS-free; ``hnav headroom`` prints it.

``lower_bound`` is a true bound: no path from the star to the goal disc is shorter than the
configuration-space geodesic, and no robot with ``|a| <= a_max`` starting at rest covers a distance
``d`` faster than ``sqrt(2 d / a_max)`` (or the capped version). The geodesic is bounded from below by
the 8-connected grid distance divided by its worst-case excess over the Euclidean length
(``sqrt(4 - 2 sqrt 2)`` = 1.0824), less one cell diagonal (the start inside its cell, the disc edge
before the first goal cell centre).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from mixing_policy.profile import min_time_lower_bound

from .headless import World, evaluate, grid_info

OCTILE_EXCESS = math.sqrt(4.0 - 2.0 * math.sqrt(2.0))
"""Largest ratio of the 8-connected grid distance to the Euclidean distance (at 22.5 degrees)."""

CONSTANT_KS = tuple(round(0.1 * i, 1) for i in range(11))
"""The constant mixing coefficients tried for ``best_constant``."""

def lower_bounds(world: World, starts) -> list[float]:
    """The physical lower bound on the time to the goal from rest at every start (see module notes)."""
    g = grid_info(world)
    cp = world.controller_params
    out = []
    for x, y in starts:
        d = float(g.geodesic[g.cell(x, y)])
        d = max(d / OCTILE_EXCESS - math.sqrt(2.0) * g.resolution, 0.0)
        out.append(min_time_lower_bound(d, cp.a_max, cp.speed_cap))
    return out


def _times(results) -> list[float | None]:
    return [r.time_to_goal if r.outcome == 'goal' else None for r in results]


def _mean(values) -> float | None:
    """Mean over the stars, or None when any star failed (a failure is never averaged away)."""
    vals = list(values)
    if not vals or any(v is None for v in vals):
        return None
    return float(np.mean(vals))


def learned_times(run_dir: Path, n_stars: int) -> list[float | None]:
    """The last greedy evaluation of a run (results.json), per star."""
    path = Path(run_dir) / 'results.json'
    try:
        res = json.loads(path.read_text())
    except OSError as exc:
        raise ValueError(f'cannot read {path}: {exc.strerror}') from None
    except json.JSONDecodeError:
        raise ValueError(f'{path} is not JSON') from None
    last = res.get('learned') or {}
    times = last.get('times')
    if not isinstance(times, list) or len(times) != n_stars:
        raise ValueError(f'{path} has no final evaluation over the {n_stars} stars of this environment')
    return [t if o == 'goal' else None for t, o in zip(times, last.get('outcomes', ['goal'] * n_stars))]


def headroom(world: World, starts, run_dir: Path | None = None) -> dict:
    """The ``hnav headroom`` document: ``{"env", "stars": [...], "mean": {...}}`` (see the README)."""
    lb = lower_bounds(world, starts)
    per_k = {k: _times(evaluate(world, k, starts)) for k in CONSTANT_KS}
    learned = learned_times(run_dir, len(starts)) if run_dir is not None else None
    stars = []
    for i, s in enumerate(starts):
        ok = {k: t[i] for k, t in per_k.items() if t[i] is not None}
        best = min(ok.items(), key=lambda kv: (kv[1], kv[0])) if ok else None
        stars.append({'start': [float(s[0]), float(s[1])], 'lower_bound': lb[i],
                      'dirichlet': per_k[0.0][i], 'neumann': per_k[1.0][i],
                      'best_constant': {'k': best[0], 'time': best[1]} if best else {'k': None, 'time': None},
                      'learned': learned[i] if learned is not None else None,
                      'failed': {str(k): t[i] is None for k, t in per_k.items() if t[i] is None}})
    # the best constant k on the star mean (one k for every star) besides the per-star best
    means = {k: _mean(t) for k, t in per_k.items()}
    ok_means = {k: m for k, m in means.items() if m is not None}
    best_k = min(ok_means.items(), key=lambda kv: (kv[1], kv[0])) if ok_means else (None, None)
    mean = {'lower_bound': _mean(lb), 'dirichlet': means[0.0], 'neumann': means[1.0],
            'best_constant': {'k': None, 'time': _mean(s['best_constant']['time'] for s in stars)},
            'best_single_constant': {'k': best_k[0], 'time': best_k[1]},
            'learned': _mean(learned) if learned is not None else None,
            'failures': {'dirichlet': per_k[0.0].count(None), 'neumann': per_k[1.0].count(None),
                         'best_constant': sum(s['best_constant']['time'] is None for s in stars)}}
    if learned is not None:
        mean['failures']['learned'] = learned.count(None)
    return {'env': world.env.name, 'stars': stars, 'mean': mean,
            'constant_ks': list(CONSTANT_KS), 'a_max': world.controller_params.a_max,
            'v_max': world.controller_params.v_max}


def markdown(doc: dict) -> str:
    """The headroom document as a Markdown table (seconds; '-' where a trial failed)."""
    def f(v):
        return '-' if v is None else f'{v:.2f}'
    rows = [f'Headroom on {doc["env"]} (s; v_max {doc["v_max"]:g} = {"no cap" if doc["v_max"] == 0 else "cap"})',
            '', '| star | lower bound | Dirichlet | Neumann | best constant k (time) | learned |',
            '|---|---|---|---|---|---|']
    for s in doc['stars']:
        b = s['best_constant']
        rows.append(f'| ({s["start"][0]:g}, {s["start"][1]:g}) | {f(s["lower_bound"])} | {f(s["dirichlet"])} | '
                    f'{f(s["neumann"])} | {b["k"] if b["k"] is not None else "-"} ({f(b["time"])}) | {f(s["learned"])} |')
    m = doc['mean']
    rows.append(f'| mean | {f(m["lower_bound"])} | {f(m["dirichlet"])} | {f(m["neumann"])} | per star '
                f'({f(m["best_constant"]["time"])}); one k = {m["best_single_constant"]["k"]} '
                f'({f(m["best_single_constant"]["time"])}) | {f(m["learned"])} |')
    n = len(doc['stars'])
    fails = m['failures']

    def arrived(key):
        return '-' if key not in fails else f'{n - fails[key]} of {n}'
    rows.append(f'| arrived | - | {arrived("dirichlet")} | {arrived("neumann")} | per star {arrived("best_constant")} '
                f'| {arrived("learned")} |')
    return '\n'.join(rows)
