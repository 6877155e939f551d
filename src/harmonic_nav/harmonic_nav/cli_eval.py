"""The ``hnav`` commands that evaluate a fixed policy or the fields: ``eval``, ``headroom``, ``field``."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from .cli_common import die, environment, experiment_hint, stars, warn, world_of

#: A timeout that ended slower than this (m/s) stood still: the controller found no safe speed there.
STALL_SPEED = 1e-6


def cmd_eval(args) -> int:
    from mixing_policy.agent import policy_k

    from .headless import evaluate, evaluate_learned
    learned = args.policy == 'learned'
    if learned:
        run_dir, state = learned_run(args)
        k = None
    else:
        if args.run is not None:
            die('--run goes with --policy learned')
        k = policy_k(args.policy, args.k if args.policy == 'mix' else None)
    world = world_of(environment(args))
    starts = stars(args, world)
    env = world.env
    if learned:
        check_learned_world(run_dir, env)
    t0 = time.perf_counter()
    if args.headless:
        try:
            episodes = evaluate_learned(world, state, starts) if learned else evaluate(world, k, starts)
        except ValueError as exc:
            die(f'{run_dir}: {exc}')
        results = [r.as_dict() for r in episodes]
        via = 'headless'
    else:
        from .runner import run_eval
        results = run_eval(env, 0.0 if learned else k, processes=args.processes, pin_cpus=not args.no_pin,
                           policy_checkpoint=str((run_dir / 'checkpoint.pt').resolve()) if learned else None)
        via = 'ros'
    wall = time.perf_counter() - t0
    out = eval_summary(env.name, args.policy, via, k, results, args.seed, wall)
    if learned:
        out['run'] = str(run_dir)
    if (text := stall_warning(out, env.params['mixing_policy']['margin'],
                              env.params['mixing_policy']['creep_margin'])) is not None:
        warn(text)
    if args.json:
        print(json.dumps(out))
    else:
        print_eval(out)
    return 0 if out['reached'] == len(results) else 1


def learned_run(args) -> tuple[Path, dict]:
    """``--policy learned --run DIR``: the run directory and its checkpoint's state; without --env and
    --map, ``args`` take the run's environment (or map), goal and stars, as ``hnav run --resume`` does."""
    from mixing_policy.session import read_checkpoint

    from .training import RunDirError, resume_settings
    if args.run is None:
        die('--policy learned needs --run DIR: the directory of an hnav run (its checkpoint.pt holds the k(s))')
    if args.k is not None:
        die('--k goes with --policy mix, not learned')
    run_dir = Path(args.run)
    ckpt = run_dir / 'checkpoint.pt'
    if not run_dir.is_dir():
        die(f'run directory {run_dir} does not exist')
    if not ckpt.is_file():
        die(f'{run_dir} holds no checkpoint.pt (the learned k(s) of an hnav run){experiment_hint(run_dir)}')
    try:
        saved = resume_settings(run_dir)
    except RunDirError as exc:
        die(str(exc))
    if saved is not None and saved.learner != 'harmonic':
        die(f'{run_dir} is a run of the {saved.learner} learner, whose policy is over accelerations, not k(s)')
    if saved is not None and not args.env and not args.map:
        if saved.map_yaml is not None:
            args.map = saved.map_yaml
        else:
            args.env = saved.env
        if saved.goal is not None and args.goal is None:
            args.goal = '%r,%r' % saved.goal
        if saved.stars and not args.starts:
            args.starts = ';'.join('%r,%r' % s for s in saved.stars)
    try:
        state = read_checkpoint(ckpt)
    except ValueError as exc:
        die(str(exc))
    return run_dir, state


def check_learned_world(run_dir: Path, env) -> None:
    """A warning when the run learned its k(s) with other controller or field and sim settings than ``env``
    has: the learned policy is still safe there (the controller keeps every k safe), not tuned for it."""
    import json

    from .envs import learner_config
    from .training import _differences, run_spec, saved_controller
    try:
        saved = json.loads((run_dir / 'run.json').read_text())
    except (OSError, ValueError):
        return                          # a checkpoint without run.json: nothing to compare with
    from mixing_policy.session import SessionConfig
    now = run_spec(env, SessionConfig(), learner_config(env), 'eval')
    if (saved.get('env'), saved.get('goal')) != (now['env'], now['goal']):
        warn(f'{run_dir} learned its k(s) in {saved.get("env")} with the goal {saved.get("goal")}, not in {now["env"]} '
             f'with the goal {now["goal"]}; it stays safe here, but was not learned for it')
    for key, what in (('controller', 'controller settings'), ('world', 'field and sim settings')):
        was = saved_controller(saved) if key == 'controller' else saved.get(key)
        if key in saved and was != now[key]:
            warn(f'{run_dir} learned its k(s) with other {what}: {_differences(was, now[key])}; it '
                 'stays safe here, but was not learned for them')


def eval_summary(env_name: str, policy: str, via: str, k: float, results: list[dict], seed: int,
                 wall: float) -> dict:
    """The ``hnav eval --json`` object of ``results`` (one dict per start)."""
    times = [r['time_to_goal'] for r in results if r['outcome'] == 'goal']
    n = len(results)
    for r in results:       # a timeout that stood still at its end: it would have stood there for good
        speed = r.get('end_speed')
        r['stalled'] = r['outcome'] == 'timeout' and speed is not None and speed < STALL_SPEED
    return {'env': env_name, 'policy': policy, 'via': via, 'starts': results,
            # over every start: a failed one (timeout, crash) makes it null, never averaged away
            'mean_time_to_goal': (sum(times) / n) if n and len(times) == n else None,
            'crashes': sum(r['outcome'] == 'crash' for r in results),
            'k': k, 'reached': len(times), 'timeouts': sum(r['outcome'] == 'timeout' for r in results),
            'starts_total': n, 'arrived': f'{len(times)} of {n}', 'stalled': sum(r['stalled'] for r in results),
            'seed': seed, 'wall_s': round(wall, 3)}


def stall_warning(out: dict, margin: float, creep_margin: float) -> str | None:
    """One line when some timeouts of ``out`` (:func:`eval_summary`) stood still at their end, else None.

    >>> out = {'stalled': 1, 'timeouts': 2, 'starts': [{'stalled': True, 'end': [1.0, -2.25]},
    ...                                                   {'stalled': False, 'end': [3.0, 4.0]}]}
    >>> print(stall_warning(out, 0.1, 0.02))  # doctest: +NORMALIZE_WHITESPACE
    1 of the 2 timeouts stood still, at (1.00, -2.25): the controller found no speed it could keep safe there,
    as in a passage narrower than its margin (mixing_policy margin 0.1 m, creep_margin 0.02 m near rest) or
    a corner it cannot slide past; a smaller -p mixing_policy:creep_margin:=VALUE may get through
    >>> stall_warning({'stalled': 1, 'timeouts': 1, 'starts': [{'stalled': True, 'end': [0.0, 0.0]}]}, 0.1, 0.1)[:40]
    'the timeout stood still, at (0.00, 0.00)'
    >>> stall_warning({'stalled': 0, 'timeouts': 1, 'starts': [{'stalled': False, 'end': [0.0, 0.0]}]}, 0.1, 0.02)
    """
    if not out['stalled']:
        return None
    where = ', '.join('(%.2f, %.2f)' % tuple(r['end']) for r in out['starts'] if r['stalled'])
    n, of = out['stalled'], out['timeouts']
    which = (f'{n} of the {of} timeouts' if n < of else 'the timeout' if n == 1 else f'the {n} timeouts')
    return (f'{which} stood still, at {where}: the controller found no '
            f'speed it could keep safe there, as in a passage narrower than its margin (mixing_policy margin '
            f'{margin:g} m, creep_margin {min(creep_margin, margin):g} m near rest) or a corner it cannot slide '
            f'past; a smaller -p mixing_policy:creep_margin:=VALUE may get through')


def print_eval(out: dict) -> None:
    """The printed table of ``hnav eval``: one row per start, then :func:`arrival_summary`."""
    what = f'k(s) of {out["run"]}' if out['k'] is None else f'k = {out["k"]:g}'
    print(f'{out["env"]}: policy {out["policy"]} ({what}) via {out["via"]}')
    print(f'{"start":>16}  {"outcome":>8}  {"time (s)":>8}  {"steps":>6}')
    for r in out['starts']:
        t = f'{r["time_to_goal"]:.1f}' if r['time_to_goal'] is not None else '-'
        outcome = 'stalled' if r.get('stalled') else r['outcome']
        print(f'{"(%.2f, %.2f)" % tuple(r["start"]):>16}  {outcome:>8}  {t:>8}  {r["steps"]:>6}')
    print(arrival_summary(out['mean_time_to_goal'], out['reached'], out['starts_total'], out['timeouts'],
                          out['crashes']))


def _count(n: int, word: str, plural: str) -> str:
    return f'{n} {word if n == 1 else plural}'


def arrival_summary(mean: float | None, reached: int, total: int, timeouts: int, crashes: int) -> str:
    """The last line of a printed evaluation: the mean only when every start arrived, and always "n of m".

    >>> arrival_summary(3.5, 4, 4, 0, 0)
    'mean time to goal 3.50 s (4 of 4 arrived)'
    >>> arrival_summary(None, 3, 4, 1, 0)
    'mean time to goal -: 3 of 4 arrived, 1 timeout'
    >>> arrival_summary(None, 0, 2, 1, 1)
    'mean time to goal -: 0 of 2 arrived, 1 timeout, 1 crash'
    """
    if mean is not None:
        return f'mean time to goal {mean:.2f} s ({reached} of {total} arrived)'
    failures = [_count(timeouts, 'timeout', 'timeouts')] if timeouts else []
    failures += [_count(crashes, 'crash', 'crashes')] if crashes else []
    return f'mean time to goal -: {reached} of {total} arrived' + ''.join(f', {f}' for f in failures)


def cmd_headroom(args) -> int:
    """Per star: a physical lower bound, both pure controllers, the best constant k, the learned policy."""
    from .headroom import SCHEDULE_ITERS, headroom, markdown
    if args.schedule_iters is not None and not args.schedules:
        die('--schedule-iters needs --schedules')
    if args.plot is not None and not args.schedules:
        die('--plot needs --schedules')
    if args.plot is not None and not args.plot.endswith('.png'):
        die(f'--plot writes a PNG: {args.plot} does not end in .png')
    if args.plot is not None and not Path(args.plot).resolve().parent.is_dir():
        die(f'--plot: the directory of {args.plot} does not exist')
    iters = SCHEDULE_ITERS if args.schedule_iters is None else args.schedule_iters
    if not 1 <= iters <= 1000:
        die(f'--schedule-iters must lie in [1, 1000], got {iters}')
    env = environment(args)
    world = world_of(env)
    starts = stars(args, world)
    if args.run and not Path(args.run).is_dir():
        die(f'run directory {args.run} does not exist')
    if args.run and not (Path(args.run) / 'results.json').is_file():     # before minutes of schedule search
        die(f'{args.run} holds no results.json (an hnav run\'s last evaluation){experiment_hint(args.run)}')
    schedules = bar = None
    if args.schedules:
        from tqdm import tqdm

        from .envs import learner_config
        bar = tqdm(total=iters * len(starts), desc='schedule search', unit='iter', file=sys.stderr,
                   dynamic_ncols=True, disable=None)
        schedules = {'hold': learner_config(env).decision_steps, 'iters': iters, 'seed': args.seed,
                     'on_iter': bar.update}
    try:
        doc = headroom(world, starts, Path(args.run) if args.run else None, schedules=schedules)
    except ValueError as exc:
        die(str(exc))
    finally:
        if bar is not None:
            bar.close()
    print(json.dumps(doc) if args.json else markdown(doc))
    if args.plot is not None:
        from .figures import schedule_figure
        try:
            schedule_figure(world, doc, Path(args.plot))
        except OSError as exc:
            die(f'cannot write {args.plot}: {exc.strerror}')
    return 0


def cmd_field(args) -> int:
    from harmonic_field.checks import descent_reaches_goal, streamline_reaches_goal
    from harmonic_field.fields import side_by_side, side_by_side_hint
    env = environment(args)
    world = world_of(env)
    f = world.fields
    norms = {k: float(f.stats[k]['min_gradient_norm']) for k in ('dirichlet', 'neumann')}
    out = {'env': env.name, 'grid': list(f.free.shape), 'resolution': world.omap.resolution,
           'free_cells': int(f.free.sum()), 'cut_off_cells': int(f.cut_off_cells),
           'dead_end_cells': int(f.dead_end_cells),
           'solve_seconds': {k: round(v, 6) for k, v in f.solve_seconds.items()},
           'solver': f.stats.get('solver'),
           'side_by_side': side_by_side(f),
           'min_gradient_norm': norms,
           'min_dirichlet_p': float(f.p_dirichlet[f.free & ~f.goal].min()),
           'descent_reaches_goal': {w: descent_reaches_goal(f, w) for w in ('dirichlet', 'neumann')}}
    # the stagnation repair's last trace is this very check of the Neumann directions it returned
    cached = f.stats['neumann'].get('streamline_reaches_goal')
    out['streamline_reaches_goal'] = {
        w: cached if (w == 'neumann' and cached is not None) else streamline_reaches_goal(f, w)
        for w in ('dirichlet', 'neumann')}
    out['stagnation_repair'] = {k: f.stats['neumann'].get(f'stagnation_{k}')
                                for k in ('repair_cells', 'points', 'radius')}
    out['goal_pocket_cells'] = int(f.stats.get('goal_pocket_cells', 0))
    out['dead_regions'] = f.stats['neumann'].get('dead_regions')
    if (hint := side_by_side_hint(f)) is not None:
        print(f'hnav: note: {hint}', file=sys.stderr)
    if args.json:
        print(json.dumps(out))
    else:
        for key, value in out.items():
            print(f'{key}: {value}')
    ok = all(v == 1.0 for key in ('descent_reaches_goal', 'streamline_reaches_goal') for v in out[key].values())
    return 0 if ok else 1
