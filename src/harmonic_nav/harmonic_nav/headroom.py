"""How much there is to learn: per star, a physical lower bound, both pure controllers, the best constant k
and (from a run) the learned policy. ROS-free; ``hnav headroom`` prints it.

``lower_bound`` is a true bound: no path from the star to the goal disc is shorter than the
configuration-space geodesic, and no robot with ``|a| <= a_max`` starting at rest covers a distance
``d`` faster than ``sqrt(2 d / a_max)`` (or the capped version). The geodesic is bounded from below by
the 8-connected grid distance divided by its worst-case excess over the Euclidean length
(``sqrt(4 - 2 sqrt 2)`` = 1.0824), less one cell diagonal (the start inside its cell, the disc edge
before the first goal cell centre).

``best_schedule`` (on request: it costs about a thousand trials per star) is the fastest k schedule in
time found by a cross-entropy search from each star. A k(s) learner deciding every ``decision_steps``
steps drives a schedule of that kind from a start at rest, so no such learner beats the best schedule
from that star. It is a search result, not a bound: the best schedule may be faster than the one found.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from mixing_policy.agent import ScheduleAgent
from mixing_policy.profile import min_time_lower_bound

from .headless import World, evaluate, grid_info, run_episode

OCTILE_EXCESS = math.sqrt(4.0 - 2.0 * math.sqrt(2.0))
"""Largest ratio of the 8-connected grid distance to the Euclidean distance (at 22.5 degrees)."""

CONSTANT_KS = tuple(round(0.1 * i, 1) for i in range(11))
"""The constant mixing coefficients tried for ``best_constant``."""

SCHEDULE_POPULATION = 60
"""Schedules drawn per iteration of the cross-entropy search."""

SCHEDULE_ELITE = 8
"""The fastest schedules of an iteration that set the next iteration's mean and spread."""

SCHEDULE_ITERS = 25
"""Default iterations of the search (``hnav headroom --schedule-iters``)."""


def best_schedule(world: World, start, incumbent: float, time: float, *, hold: int,
                  iters: int = SCHEDULE_ITERS, seed: int = 0, on_iter=None) -> dict:
    """The fastest k schedule found from ``start`` (at rest) by a cross-entropy search.

    Parameters
    ----------
    incumbent, time : the best constant k from this start and its time (s); the search starts from it
        and keeps it in every population, so the result is never slower than the best constant.
    hold : control steps per entry of the schedule (the learner's ``decision_steps``).
    iters : iterations of :data:`SCHEDULE_POPULATION` schedules each.
    seed : seeds the draws, an int or a sequence of ints as ``numpy.random.default_rng`` takes them (one
        seed, one result).

    Returns ``{"time", "k", "hold_s", "rollouts"}``: ``k`` lists the entries the trial used (the last
    one holds after), and replaying it with :class:`~mixing_policy.agent.ScheduleAgent` gives ``time``.
    A trial that crashes or times out is never chosen.
    """
    sim, ctrl = world.sim(), world.controller()
    dt = world.sim_params.dt
    n = min(int(math.ceil(round(time / dt) / hold)) + 4, int(math.ceil(world.sim_params.max_steps / hold)))
    rng = np.random.default_rng(seed)

    def rollout(ks):
        r = run_episode(sim, ScheduleAgent(ctrl, tuple(ks), hold), start)
        return (float(r.time_to_goal), int(r.steps)) if r.outcome == 'goal' else (math.inf, 0)

    best_x = np.full(n, float(incumbent))
    best_t, best_steps = rollout(best_x)
    mu, sd = best_x.copy(), np.full(n, 0.35)
    rollouts = 1
    for _ in range(iters):
        xs = np.clip(mu + sd * rng.standard_normal((SCHEDULE_POPULATION, n)), 0.0, 1.0)
        xs[0] = best_x
        res = [rollout(x) for x in xs[1:]]
        rollouts += len(res)
        times = np.array([best_t] + [t for t, _ in res])
        order = np.argsort(times, kind='stable')
        if times[order[0]] < best_t:
            best_t, best_steps = res[order[0] - 1]
            best_x = xs[order[0]].copy()
        elite = xs[order[:SCHEDULE_ELITE]]
        mu = 0.7 * elite.mean(axis=0) + 0.3 * mu
        sd = 0.7 * elite.std(axis=0) + 0.3 * sd + 0.02
        if on_iter is not None:
            on_iter()
    used = max(int(math.ceil(best_steps / hold)), 1)
    return {'time': best_t if math.isfinite(best_t) else None,
            'k': [float(k) for k in best_x[:used]] if math.isfinite(best_t) else None,
            'hold_s': hold * dt, 'rollouts': rollouts}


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


def headroom(world: World, starts, run_dir: Path | None = None, *, schedules: dict | None = None) -> dict:
    """The ``hnav headroom`` document: ``{"env", "stars": [...], "mean": {...}}`` (see the README).

    ``schedules``: ``{"hold", "iters", "seed"[, "on_iter"]}`` adds ``best_schedule`` (see
    :func:`best_schedule`) to every star and to the mean."""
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
        if schedules is not None:
            hold = schedules['hold']
            stars[-1]['best_schedule'] = (
                best_schedule(world, s, best[0], best[1], hold=hold, iters=schedules['iters'],
                              seed=[schedules['seed'], i], on_iter=schedules.get('on_iter')) if best else
                {'time': None, 'k': None, 'hold_s': hold * world.sim_params.dt, 'rollouts': 0})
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
    if schedules is not None:
        mean['best_schedule'] = {'time': _mean(s['best_schedule']['time'] for s in stars)}
        mean['failures']['best_schedule'] = sum(s['best_schedule']['time'] is None for s in stars)
    return {'env': world.env.name, 'stars': stars, 'mean': mean,
            'constant_ks': list(CONSTANT_KS), 'a_max': world.controller_params.a_max,
            'v_max': world.controller_params.v_max}


def markdown(doc: dict) -> str:
    """The headroom document as a Markdown table (seconds; '-' where a trial failed)."""
    def f(v):
        return '-' if v is None else f'{v:.2f}'
    sched = 'best_schedule' in doc['mean']
    rows = [f'Headroom on {doc["env"]} (s; v_max {doc["v_max"]:g} = {"no cap" if doc["v_max"] == 0 else "cap"})',
            '', '| star | lower bound | Dirichlet | Neumann | best constant k (time) | '
            + ('best k schedule found | ' if sched else '') + 'learned |',
            '|---|---|---|---|---|' + ('---|' if sched else '') + '---|']
    for s in doc['stars']:
        b = s['best_constant']
        rows.append(f'| ({s["start"][0]:g}, {s["start"][1]:g}) | {f(s["lower_bound"])} | {f(s["dirichlet"])} | '
                    f'{f(s["neumann"])} | {b["k"] if b["k"] is not None else "-"} ({f(b["time"])}) | '
                    + (f'{f(s["best_schedule"]["time"])} | ' if sched else '') + f'{f(s["learned"])} |')
    m = doc['mean']
    rows.append(f'| mean | {f(m["lower_bound"])} | {f(m["dirichlet"])} | {f(m["neumann"])} | per star '
                f'({f(m["best_constant"]["time"])}); one k = {m["best_single_constant"]["k"]} '
                f'({f(m["best_single_constant"]["time"])}) | '
                + (f'{f(m["best_schedule"]["time"])} | ' if sched else '') + f'{f(m["learned"])} |')
    n = len(doc['stars'])
    fails = m['failures']

    def arrived(key):
        return '-' if key not in fails else f'{n - fails[key]} of {n}'
    rows.append(f'| arrived | - | {arrived("dirichlet")} | {arrived("neumann")} | per star {arrived("best_constant")} '
                + (f'| {arrived("best_schedule")} ' if sched else '') + f'| {arrived("learned")} |')
    if sched:
        hold = doc['stars'][0]['best_schedule']['hold_s'] if doc['stars'] else 0.0
        rows += ['', f'best k schedule found: the fastest schedule of k in time (one k per {hold:g} s) that a '
                 'cross-entropy search found from each star; no k(s) deciding at that interval beats the best '
                 'schedule, and the best schedule is at least this fast.']
    return '\n'.join(rows)
