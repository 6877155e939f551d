"""``hnav``: the harmonic_nav command line.

    hnav eval  --env two_room --policy dirichlet|neumann|mix [--k K] [--headless] [--processes] [--json]
    hnav eval  --map FILE.yaml --goal X,Y [--starts X,Y;X,Y...] ...
    hnav field --env two_room [--json]
    hnav run   --env two_room [--rerun rrd|spawn|connect[=URL]|serve|off]   (the main job; see README)
    hnav figures runs/<name> [--seeds EXPERIMENT_DIR] [--stars 0,1]

Every error is one line on stderr and a non-zero exit (2 for bad input, 1 for a failed run).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

DEFAULT_TRIALS = 300


COORDINATE_OPTIONS = ('--goal', '--starts')
"""The options whose value is a coordinate (list) and so may begin with '-': Nav2 maps have negative origins."""

_NEGATIVE_VALUE = re.compile(r'-(\.?\d|inf|nan)', re.IGNORECASE)


def join_negative_values(argv: list[str]) -> list[str]:
    """``--goal -5.22,5.82`` -> ``--goal=-5.22,5.82`` (and so for every option of COORDINATE_OPTIONS, or
    an abbreviation argparse would accept), before argparse sees it.

    argparse takes a value that begins with '-' for an option unless it is a plain negative number, so
    ``--goal -1.5,0.5`` would be "expected one argument". The joined form means the same to argparse;
    values that do not look like numbers, and everything after ``--``, are left alone.

    >>> join_negative_values(['field', '--goal', '-1.5,0.5', '--starts', '-1,2;3,-4', '--json'])
    ['field', '--goal=-1.5,0.5', '--starts=-1,2;3,-4', '--json']
    >>> join_negative_values(['eval', '--goal', '1,2', '--go', '-.5,1', '--', '--goal', '-1,1'])
    ['eval', '--goal', '1,2', '--go=-.5,1', '--', '--goal', '-1,1']
    """
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok == '--':
            return out + list(argv[i:])
        if i + 1 < len(argv) and len(tok) > 2 and '=' not in tok and \
                any(opt.startswith(tok) for opt in COORDINATE_OPTIONS) and _NEGATIVE_VALUE.match(argv[i + 1]):
            out.append(f'{tok}={argv[i + 1]}')
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def _die(msg: str, code: int = 2) -> None:
    print(f'hnav: error: {msg}', file=sys.stderr)
    raise SystemExit(code)


def _warn(msg: str) -> None:
    print(f'hnav: warning: {msg}', file=sys.stderr)


def _parse_overrides(items: list[str]) -> dict[str, dict]:
    """``-p node:name:=value`` (as in --ros-args) into {node: {name: value}}."""
    import yaml
    out: dict[str, dict] = {}
    for item in items or []:
        if ':=' not in item or ':' not in item.split(':=')[0]:
            _die(f'parameter override must be node:name:=value, got {item!r}')
        key, value = item.split(':=', 1)
        node, name = key.split(':', 1)
        out.setdefault(node, {})[name] = yaml.safe_load(value)
    return out


def _file_overrides(paths: list[str]) -> dict[str, dict]:
    """``--params-file`` files as {node: {name: value}} (a ``/**`` section applies to every node)."""
    from .envs import NODES, read_params_file
    out: dict[str, dict] = {}
    for path in paths or []:
        doc = read_params_file(Path(path))
        for section, values in doc.items():
            for node in (NODES if section == '/**' else (section.lstrip('/'),)):
                out.setdefault(node, {}).update(values)
    return out


def _environment(args):
    from .envs import custom_environment, load_environment, parse_starts, parse_xy
    overrides = _file_overrides(getattr(args, 'params_file', []))
    for node, values in _parse_overrides(getattr(args, 'param', [])).items():
        overrides.setdefault(node, {}).update(values)
    starts = parse_starts(args.starts) if getattr(args, 'starts', None) else None
    goal = parse_xy(args.goal, 'goal') if getattr(args, 'goal', None) else None
    if args.map:
        if args.env:
            _die('give either --env or --map, not both')
        if goal is None:
            _die('--map needs --goal X,Y')
        return custom_environment(args.map, goal, starts, overrides)
    if starts:                   # --starts and --goal win over -p, as the last word on the command line
        overrides.setdefault('mixing_policy', {})['starts'] = [float(c) for xy in starts for c in xy]
    if goal:
        overrides.setdefault('harmonic_field', {})['goal'] = list(goal)
    return load_environment(args.env or 'two_room', overrides)


def _env_cli_args(args, starts: bool = True) -> list[str]:
    """The environment options of ``args`` again, for the ``hnav run`` subprocesses of experiment/compare."""
    out = ['--env', args.env] if args.env else ['--map', args.map, f'--goal={args.goal}']
    if args.env and getattr(args, 'goal', None):      # a new goal for a shipped environment travels too
        out += [f'--goal={args.goal}']
    if starts and getattr(args, 'starts', None):
        out += [f'--starts={args.starts}']
    for item in getattr(args, 'params_file', []):
        out += ['--params-file', item]
    for item in args.param:
        out += ['-p', item]
    return out


def _world(env):
    from .headless import build_world
    world = build_world(env)
    if world.fields.cut_off_cells:
        _warn(f'{world.fields.cut_off_cells} free cells are not connected to the goal; treated as obstacles')
    return world


def _checked_world(env):
    """:func:`_world`, with the environment's stars checked as the simulator will take them (a start off
    the map, in or touching an obstacle, or cut off from the goal is refused before anything starts)."""
    from .headless import check_starts
    world = _world(env)
    if env.starts:
        check_starts(world, env.starts)
    return world


def _random_starts(world, n: int, seed: int) -> list[tuple[float, float]]:
    import numpy as np
    rng = np.random.default_rng(seed)
    free = np.argwhere(world.fields.free & ~world.fields.goal & ~world.blocked)
    picks = free[rng.choice(len(free), size=min(n, len(free)), replace=False)]
    return [world.omap.center_of(int(r), int(c)) for r, c in picks]


def _stars(args, world):
    """The star starts of a command: the environment's, or five random free cells on a --map without
    --starts (seeded by --seed; ``world.env`` then carries them); refused if one is not a valid start."""
    from .headless import check_starts
    env = world.env
    starts = env.starts
    if not starts or (args.map and not args.starts):
        starts = _random_starts(world, 5, args.seed)
        world.env = env.with_overrides('mixing_policy', starts=[float(c) for xy in starts for c in xy])
    check_starts(world, starts)
    return starts


def cmd_eval(args) -> int:
    from mixing_policy.agent import policy_k

    from .headless import evaluate
    k = policy_k(args.policy, args.k if args.policy == 'mix' else None)
    world = _world(_environment(args))
    starts = _stars(args, world)
    env = world.env
    t0 = time.perf_counter()
    if args.headless:
        results = [r.as_dict() for r in evaluate(world, k, starts)]
        via = 'headless'
    else:
        from .runner import run_eval
        results = run_eval(env, k, processes=args.processes)
        via = 'ros'
    wall = time.perf_counter() - t0
    times = [r['time_to_goal'] for r in results if r['outcome'] == 'goal']
    n = len(results)
    out = {'env': env.name, 'policy': args.policy, 'via': via, 'starts': results,
           # over every start: a failed one (timeout, crash) makes it null, never averaged away
           'mean_time_to_goal': (sum(times) / n) if n and len(times) == n else None,
           'crashes': sum(r['outcome'] == 'crash' for r in results),
           'k': k, 'reached': len(times), 'timeouts': sum(r['outcome'] == 'timeout' for r in results),
           'starts_total': n, 'arrived': f'{len(times)} of {n}',
           'seed': args.seed, 'wall_s': round(wall, 3)}
    if args.json:
        print(json.dumps(out))
    else:
        print(f'{env.name}: policy {args.policy} (k = {k:g}) via {via}')
        print(f'{"start":>16}  {"outcome":>8}  {"time (s)":>8}  {"steps":>6}')
        for r in results:
            t = f'{r["time_to_goal"]:.1f}' if r['time_to_goal'] is not None else '-'
            print(f'{"(%.2f, %.2f)" % tuple(r["start"]):>16}  {r["outcome"]:>8}  {t:>8}  {r["steps"]:>6}')
        print(arrival_summary(out['mean_time_to_goal'], out['reached'], n, out['timeouts'], out['crashes']))
    return 0 if out['reached'] == len(results) else 1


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
    from .headroom import headroom, markdown
    world = _world(_environment(args))
    starts = _stars(args, world)
    if args.run and not Path(args.run).is_dir():
        _die(f'run directory {args.run} does not exist')
    try:
        doc = headroom(world, starts, Path(args.run) if args.run else None)
    except ValueError as exc:
        _die(str(exc))
    print(json.dumps(doc) if args.json else markdown(doc))
    return 0


def cmd_field(args) -> int:
    from harmonic_field.fields import descent_reaches_goal
    env = _environment(args)
    world = _world(env)
    f = world.fields
    norms = {k: float(f.stats[k]['min_gradient_norm']) for k in ('dirichlet', 'neumann')}
    out = {'env': env.name, 'grid': list(f.free.shape), 'resolution': world.omap.resolution,
           'free_cells': int(f.free.sum()), 'cut_off_cells': int(f.cut_off_cells),
           'dead_end_cells': int(f.dead_end_cells),
           'solve_seconds': {k: round(v, 6) for k, v in f.solve_seconds.items()},
           'min_gradient_norm': norms,
           'min_dirichlet_p': float(f.p_dirichlet[f.free & ~f.goal].min()),
           'descent_reaches_goal': {w: descent_reaches_goal(f, w) for w in ('dirichlet', 'neumann')}}
    from harmonic_field.fields import streamline_reaches_goal
    # the stagnation repair's last trace is this very check of the Neumann directions it returned
    cached = f.stats['neumann'].get('streamline_reaches_goal')
    out['streamline_reaches_goal'] = {
        w: cached if (w == 'neumann' and cached is not None) else streamline_reaches_goal(f, w)
        for w in ('dirichlet', 'neumann')}
    out['stagnation_repair'] = {k: f.stats['neumann'].get(f'stagnation_{k}')
                                for k in ('repair_cells', 'points', 'radius')}
    out['goal_pocket_cells'] = int(f.stats.get('goal_pocket_cells', 0))
    if args.json:
        print(json.dumps(out))
    else:
        for key, value in out.items():
            print(f'{key}: {value}')
    ok = all(v == 1.0 for key in ('descent_reaches_goal', 'streamline_reaches_goal') for v in out[key].values())
    return 0 if ok else 1


def _parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(x) for x in text.split(',') if x.strip()]
    except ValueError:
        _die(f'--seeds must be comma-separated integers like 0,1,2, got {text!r}')
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        _die(f'--seeds must be distinct non-negative integers like 0,1,2, got {text!r}')
    return seeds


def _check_trials(args) -> None:
    if args.trials < 1:
        _die(f'--trials must be a positive number of trials, got {args.trials}')
    if args.eval_every < 1:
        _die(f'--eval-every must be >= 1, got {args.eval_every}')


def cmd_run(args) -> int:
    """The main job: learn k(s) online through the ROS graph (or headless), then a comparison table."""
    from mixing_policy.session import SessionConfig

    from .training import train
    _check_trials(args)
    if args.learner not in ('harmonic', 'primitive'):
        _die(f'unknown learner {args.learner!r} (harmonic or primitive)')
    if args.robots < 1:
        _die(f'--robots must be at least 1, got {args.robots}')
    if args.robots > 1 and args.rerun not in (None, 'off'):
        _die('--rerun records one robot: with --robots > 1 use --rerun off (the default then)')
    if args.resume:
        run_dir = Path(args.resume)
        spec_path = run_dir / 'run.json'
        if not args.env and not args.map and spec_path.is_file():
            try:
                saved = json.loads(spec_path.read_text())
                args.env = saved.get('env')
                args.learner = saved.get('learner', 'harmonic')
                if args.trials == DEFAULT_TRIALS:
                    args.trials = saved['session']['trials']
                args.seed = saved['session']['seed']
                args.eval_every = saved['session']['eval_every']
                args.robots = int(saved.get('robots', args.robots))
            except (OSError, ValueError, KeyError) as exc:
                _die(f'{spec_path} is unreadable: {exc}')
    env = _environment(args)
    world = _world(env)
    if not env.starts or (args.map and not args.starts and not args.resume):
        starts = _random_starts(world, 5, args.seed)      # any Nav2 map: stars at random free cells
        env = env.with_overrides('mixing_policy', starts=[float(c) for xy in starts for c in xy])
        world.env = env
    from .headless import check_starts
    check_starts(world, env.starts)
    if args.robots > 1:
        from .training import free_start_cells
        cells = free_start_cells(world)
        if args.robots > cells:
            _die(f'--robots {args.robots} is more than the {cells} free start cells of this map')
    if not args.resume:
        run_dir = Path(args.out or (Path('runs') / (args.name or f'{env.name}-s{args.seed}-{time.strftime("%Y%m%d-%H%M%S")}')))
    cfg = SessionConfig(trials=args.trials, eval_every=args.eval_every, seed=args.seed)
    from .recording import parse_sink
    if args.record:
        if args.headless:
            _die('--record writes the topics of the ROS graph: not with --headless')
        from .mcap_bag import BagWriter
        BagWriter(args.record).close()          # refuse an unwritable file now, not after the run
    if args.rerun is None:   # a primitive run is tens of thousands of trials: gigabytes of recording
        args.rerun = 'off' if args.learner == 'primitive' or args.robots > 1 else 'rrd'
    parse_sink(args.rerun)
    res = train(env, run_dir, cfg, headless=args.headless, processes=args.processes, resume=bool(args.resume),
                quiet=args.quiet or args.json, k_map=not args.no_k_map, learner=args.learner, world=world,
                rerun=args.rerun, warn=lambda m: print(f'hnav: error: {m}', file=sys.stderr), record=args.record,
                robots=args.robots)
    figures = []
    if not args.no_figures:
        from .figures import FigureError, make_figures
        try:
            figures = make_figures(run_dir, warn=_warn)
        except FigureError as exc:        # the run itself is done and saved: say so, do not fail it
            _warn(f'no figures: {exc}')
        res['figures'] = [str(f) for f in figures]
    if args.json:
        print(json.dumps({k: v for k, v in res.items() if k != 'k_map'}))
        return 0
    pure, learned = res['pure'], res['learned']
    print(f'{env.name}: time to goal (s) per star start after {res["trials"]} trials of the {args.learner} learner '
          f'(via {res["via"]}, seed {args.seed}{f", {args.robots} robots" if args.robots > 1 else ""})')
    print(f'{"start":>16}  {"dirichlet":>10}  {"neumann":>10}  {"learned":>10}')
    for i, st in enumerate(env.starts):
        cells = [pure['dirichlet_times'][i], pure['neumann_times'][i], learned['times'][i]]
        print(f'{"(%.2f, %.2f)" % st:>16}  ' + '  '.join(f'{c:>10.1f}' if c is not None else f'{"fail":>10}'
                                                         for c in cells))
    print(f'{"mean":>16}  {pure["dirichlet"]:>10.2f}  {pure["neumann"]:>10.2f}  {learned["mean_time_to_goal"]:>10.2f}')
    n = len(env.starts)
    arrived = [sum(t is not None for t in col) for col in (pure['dirichlet_times'], pure['neumann_times'],
                                                           learned['times'])]
    print(f'{"arrived":>16}  ' + '  '.join(f'{f"{a} of {n}":>10}' for a in arrived))
    if min(arrived) < n:      # the session's means count a failed star as the timeout: say so
        print(f'(a star that did not arrive counts as the timeout, '
              f'{world.sim_params.max_steps * world.sim_params.dt:g} s, in its mean)')
    best = min(pure['dirichlet'], pure['neumann'])
    gain = 100 * (best - learned['mean_time_to_goal']) / best
    print(f'learned vs better pure policy: {gain:+.1f}%; first beat both after '
          f'{res["trials_to_beat_both"]} trials; {res["crashes_during_learning"]} crashes during learning; '
          f'{res["wall_s"]:.0f} s')
    files = ', '.join(['results.json', 'checkpoint.pt', 'run.json'] + res.get('recordings', [])[-1:])
    print(f'run directory: {run_dir} ({files})')
    if figures:
        print(f'figures: {run_dir / "figures"} ({", ".join(f.name for f in figures)})')
    return 0


def cmd_figures(args) -> int:
    """The paper's Figures 2/3 as PNGs from a run's results.json and recording."""
    from .figures import make_figures
    try:
        stars = tuple(int(s) for s in args.stars.split(','))
    except ValueError:
        _die(f'--stars must be two star indices like 0,1, got {args.stars!r}')
    files = make_figures(Path(args.run_dir), seeds_dir=Path(args.seeds) if args.seeds else None, stars=stars,
                         warn=_warn)
    for f in files:
        print(f)
    return 0


def cmd_experiment(args) -> int:
    """Several seeds in parallel processes; mean and 95% interval of the learning curve."""
    import subprocess
    from concurrent.futures import ThreadPoolExecutor

    from .experiment import aggregate
    _check_trials(args)
    seeds = _parse_seeds(args.seeds)
    env = _environment(args)
    _checked_world(env)                           # validate map, goal and stars before spawning anything
    out = Path(args.out or (Path('runs') / f'experiment-{env.name}-{time.strftime("%Y%m%d-%H%M%S")}'))
    try:
        out.mkdir(parents=True, exist_ok=False)
    except OSError as exc:
        _die(f'cannot create experiment directory {out}: {exc.strerror}')
    env_args = _env_cli_args(args)
    jobs = max(1, min(args.jobs or (os.cpu_count() or 1), len(seeds)))
    base_domain = 100 + (os.getpid() % 50) * 2

    def one(i_seed):
        i, seed = i_seed
        cmd = [sys.executable, '-m', 'harmonic_nav.cli', 'run', *env_args, '--trials', str(args.trials),
               '--eval-every', str(args.eval_every), '--seed', str(seed), '--out', str(out / f'seed_{seed}'),
               '--json', '--no-k-map', '--rerun', 'off', '--no-figures'] + (['--headless'] if args.headless else [])
        envvars = dict(os.environ, ROS_DOMAIN_ID=str((base_domain + i) % 230 + 1))
        proc = subprocess.run(cmd, capture_output=True, text=True, env=envvars)
        if proc.returncode != 0:
            raise RuntimeError(f'seed {seed} failed: {proc.stderr.strip().splitlines()[-1] if proc.stderr else proc.returncode}')
        return json.loads(proc.stdout)

    print(f'[hnav] {len(seeds)} seeds x {args.trials} trials on {env.name}, {jobs} at a time '
          f'({"headless" if args.headless else "through the ROS graph"}) ...', file=sys.stderr)
    with ThreadPoolExecutor(jobs) as pool:
        try:
            per_seed = list(pool.map(one, enumerate(seeds)))
        except RuntimeError as exc:
            _die(str(exc), code=1)
    summary = aggregate(env.name, per_seed, via='headless' if args.headless else 'ros')
    (out / 'experiment.json').write_text(json.dumps(summary, indent=1))
    if args.json:
        print(json.dumps(summary))
    else:
        pure = summary['pure']
        n_stars = len(pure['dirichlet_times'])

        def arrived(times):
            return f'{sum(t is not None for t in times)} of {n_stars} arrived'
        print(f'{env.name}: {len(seeds)} seeds, pure dirichlet {pure["dirichlet"]:.2f} s '
              f'({arrived(pure["dirichlet_times"])}), neumann {pure["neumann"]:.2f} s ({arrived(pure["neumann_times"])})')
        print(f'{"trials":>7}  {"mean":>7}  {"95% interval":>17}  {"star trials arrived":>19}')
        for p in summary['curve']:
            got = f'{p["arrived"]} of {p["star_trials"]}'
            print(f'{p["trials"]:>7}  {p["mean"]:>7.2f}  [{p["ci95"][0]:>6.2f}, {p["ci95"][1]:>6.2f}]  {got:>19}')
        if any(p['arrived'] < p['star_trials'] for p in summary['curve']) or \
                any(t is None for t in pure['dirichlet_times'] + pure['neumann_times']):
            print('(a star trial that did not arrive counts as the timeout in the means)')
        print(f'trials to beat both (upper 95% bound below the better pure policy): '
              f'{summary["trials_to_beat_both_ci"]}; per seed: {summary["trials_to_beat_both_per_seed"]}; '
              f'crashes during learning: {summary["crashes_during_learning"]}')
        print(f'written to {out / "experiment.json"}')
    return 0


def cmd_compare(args) -> int:
    """The paper's three-way comparison: harmonic learner vs primitive-acceleration Q-learning."""
    from .compare import compare_learners, markdown
    if args.harmonic_trials < 1 or args.max_primitive_trials < 1:
        _die('--harmonic-trials and --max-primitive-trials must be positive numbers of trials')
    if args.primitive_eval_every < 1:
        _die(f'--primitive-eval-every must be >= 1, got {args.primitive_eval_every}')
    seeds = _parse_seeds(args.seeds)
    env = _environment(args)
    _checked_world(env)
    out = Path(args.out or (Path('runs') / f'compare-{env.name}-{time.strftime("%Y%m%d-%H%M%S")}'))
    try:
        out.mkdir(parents=True, exist_ok=False)
    except OSError as exc:
        _die(f'cannot create comparison directory {out}: {exc.strerror}')
    env_args = _env_cli_args(args, starts=False)
    print(f'[hnav] {env.name}: harmonic {args.harmonic_trials} trials vs primitive up to '
          f'{args.max_primitive_trials} trials, seeds {seeds} (headless) ...', file=sys.stderr)
    try:
        summary = compare_learners(env.name, env_args, seeds, args.harmonic_trials, args.max_primitive_trials,
                                   args.primitive_eval_every, out, jobs=args.jobs or os.cpu_count() or 1)
    except RuntimeError as exc:
        _die(str(exc), code=1)
    (out / 'compare.json').write_text(json.dumps(summary, indent=1))
    (out / 'compare.md').write_text(markdown(summary))
    if args.json:
        print(json.dumps(summary))
    else:
        print(markdown(summary))
        print(f'written to {out}')
    return 0


def cmd_up(args) -> int:
    """Start the graph (policy idle unless told otherwise) and keep it up until Ctrl-C: for inspection."""
    import signal

    from .runner import start_graph
    env = _environment(args)
    _checked_world(env)
    extra = ['-p', f'mixing_policy:mode:={args.mode}']
    if args.realtime:
        extra += ['-p', 'robot_sim:clock_mode:=realtime']
    graph = start_graph(env, extra, processes=args.processes)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    print(f'hnav: graph up on ROS domain {os.environ.get("ROS_DOMAIN_ID", "0")} ({env.name}, policy {args.mode}'
          f'{", realtime clock" if args.realtime else ""}); Ctrl-C stops it', file=sys.stderr, flush=True)
    try:
        graph.spin_until(lambda: bool(stop), args.duration or 1e12)
    except KeyboardInterrupt:
        pass
    finally:
        graph.shutdown()
    return 0


def _tool():
    from .graph_tools import GraphTool
    return GraphTool()


def cmd_topic(args) -> int:
    with _tool() as t:
        if args.topic_cmd == 'list':
            for name, types in t.settled_topics().items():
                print(f'{name} [{", ".join(types)}]' if args.show_types else name)
        elif args.topic_cmd == 'info':
            print(t.info(args.topic, args.verbose))
        elif args.topic_cmd == 'echo':
            n = t.echo(args.topic, once=args.once, field=args.field, count=args.count, timeout=args.timeout,
                       full_arrays=args.full)
            if n == 0 and args.timeout is not None:
                _die(f'no message on {args.topic} within {args.timeout:g} s', code=1)
        elif args.topic_cmd == 'hz':
            stats = t.hz(args.topic, window=args.window, duration=args.duration)
            if not stats and args.duration is not None:
                _die(f'fewer than two messages on {args.topic} within {args.duration:g} s', code=1)
    return 0


def cmd_node(args) -> int:
    with _tool() as t:
        for n in t.settled_nodes():
            print(n)
    return 0


def cmd_param(args) -> int:
    with _tool() as t:
        if args.param_cmd == 'get':
            v = t.param_get(args.node, args.name)
            kind = {bool: 'Boolean', int: 'Integer', float: 'Double', str: 'String'}.get(type(v), 'Array')
            print(f'{kind} value is: {v}')            # as ros2 param get prints it
        else:
            print(t.param_set(args.node, args.name, args.value))
    return 0


def cmd_replay(args) -> int:
    """Re-publish an MCAP recording (hnav run --record) with its QoS and timing."""
    from .mcap_bag import read_bag, replay
    summary, _ = read_bag(args.file)
    if args.info:
        print(json.dumps(summary, indent=1))
        return 0
    if args.rate < 0:
        _die(f'--rate must be >= 0 (0: as fast as possible), got {args.rate}')
    topics = [t for t in args.topics.split(',') if t] if args.topics else None
    print(f'hnav: replaying {summary["messages"]} messages on {len(summary["channels"])} topics from {args.file}',
          file=sys.stderr)
    sent = replay(args.file, rate=args.rate, topics=topics, loop=args.loop, delay=max(args.delay, 0.0))
    print(json.dumps({'sent': sent}))
    return 0


def cmd_params(args) -> int:
    """Every node parameter as Markdown tables (the README's parameter section is this output)."""
    from harmonic_field.params import PARAMS as FIELD
    from hnav_ros.params import markdown_table
    from mixing_policy.params import PARAMS as POLICY
    from robot_sim.params import PARAMS as SIM

    from .recorder_params import PARAMS as RECORDER
    for node, specs in (('harmonic_field', FIELD), ('robot_sim', SIM), ('mixing_policy', POLICY),
                        ('hnav_recorder', RECORDER)):
        print(f'#### {node}\n\n{markdown_table(specs)}\n')
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='hnav', description='harmonic_nav: learn to mix harmonic controllers.')
    sub = parser.add_subparsers(dest='command', required=True)

    def env_args(p, starts=True):
        p.add_argument('--env', help='shipped environment: two_room or horseshoe (config/<env>.yaml)')
        p.add_argument('--map', help='any Nav2 map_server YAML file (needs --goal)')
        p.add_argument('--goal', help='goal X,Y in metres (map frame)')
        if starts:
            p.add_argument('--starts', help='start positions X,Y;X,Y;... (default: the environment\'s stars)')
        p.add_argument('--params-file', action='append', default=[], metavar='FILE',
                       help='a ROS 2 parameters file laid over the environment (repeatable; -p wins), e.g. '
                            'config/cruise/cruise.yaml for the cruise-capped setup')
        p.add_argument('-p', '--param', action='append', default=[], metavar='NODE:NAME:=VALUE',
                       help='override a node parameter, as in --ros-args -p (repeatable)')
        p.add_argument('--seed', type=int, default=0, help='seed (random starts on a --map without --starts)')
        p.add_argument('--json', action='store_true', help='print exactly one JSON object on stdout')

    p = sub.add_parser('eval', help='one trial of a fixed policy from every star start')
    env_args(p)
    p.add_argument('--policy', default='dirichlet', choices=('dirichlet', 'neumann', 'mix'))
    p.add_argument('--k', type=float, default=None, help='k in [0, 1] for --policy mix')
    p.add_argument('--headless', action='store_true', help='the ROS-free cores in one loop')
    p.add_argument('--processes', action='store_true', help='each node in its own process')
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser('headroom', help='per star: lower bound, both pure controllers, best constant k, learned')
    env_args(p)
    p.add_argument('--run', help='a run directory (runs/<name>) whose last evaluation fills the learned column')
    p.set_defaults(func=cmd_headroom)

    p = sub.add_parser('field', help='solve both fields and check them')
    env_args(p, starts=False)
    p.set_defaults(func=cmd_field)

    def learn_args(p):
        p.add_argument('--trials', type=int, default=DEFAULT_TRIALS, help=f'learning trials (default {DEFAULT_TRIALS})')
        p.add_argument('--eval-every', type=int, default=25, help='greedy evaluation every N trials (default 25)')
        p.add_argument('--headless', action='store_true', help='the ROS-free cores in one loop (same numbers)')

    p = sub.add_parser('run', help='the main job: learn k(s) online, then compare with both pure policies')
    env_args(p)
    learn_args(p)
    p.add_argument('--name', help='run name (default: <env>-s<seed>-<timestamp>)')
    p.add_argument('--out', help='run directory (default: runs/<name>)')
    p.add_argument('--resume', metavar='RUN_DIR', help='continue the run in RUN_DIR from its checkpoint')
    p.add_argument('--processes', action='store_true', help='each node in its own process')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.add_argument('--no-k-map', action='store_true', help='skip the zero-velocity k map in results.json')
    p.add_argument('--learner', default='harmonic', help='harmonic (default) or primitive (the paper\'s baseline)')
    p.add_argument('--rerun', default=None, metavar='SINK',
                   help='rerun recording: rrd (default: runs/<name>/recording.rrd; off for --learner primitive), '
                        'spawn (open a viewer), connect[=URL] (a running viewer), serve (web viewer), off; '
                        'all but off also write the file')
    p.add_argument('--no-figures', action='store_true', help='do not write figures/ at the end')
    p.add_argument('--record', metavar='FILE.mcap', help='record every topic of the run into an MCAP file')
    p.add_argument('--robots', type=int, default=1, metavar='N',
                   help='N robots (namespaces robot_0 .. robot_N-1) feeding one learner (default 1: /odom, ...)')
    p.set_defaults(func=cmd_run)

    p = sub.add_parser('experiment', help='several seeds in parallel; mean and 95%% interval')
    env_args(p)
    learn_args(p)
    p.add_argument('--seeds', default='0,1,2,3,4', help='comma-separated seeds (default 0,1,2,3,4)')
    p.add_argument('--jobs', type=int, default=None, help='parallel processes (default: the number of cores)')
    p.add_argument('--out', help='experiment directory (default: runs/experiment-<env>-<timestamp>)')
    p.set_defaults(func=cmd_experiment)

    p = sub.add_parser('compare', help='harmonic learner vs primitive-acceleration Q-learning (the paper)')
    env_args(p, starts=False)
    p.add_argument('--harmonic-trials', type=int, default=100, help='harmonic learning trials (default 100)')
    p.add_argument('--max-primitive-trials', type=int, default=30000,
                   help='budget of the primitive learner (default 30000)')
    p.add_argument('--primitive-eval-every', type=int, default=500,
                   help='greedy evaluation of the primitive learner every N trials (default 500)')
    p.add_argument('--seeds', default='0,1,2', help='comma-separated seeds (default 0,1,2)')
    p.add_argument('--jobs', type=int, default=None, help='parallel processes (default: the number of cores)')
    p.add_argument('--out', help='output directory (default: runs/compare-<env>-<timestamp>)')
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser('figures', help='the paper\'s Figures 2/3 as PNGs from a run (results.json + recording)')
    p.add_argument('run_dir', help='runs/<name> (or an hnav experiment directory)')
    p.add_argument('--seeds', metavar='EXPERIMENT_DIR', help='learning curve: the mean and 95%% band of this experiment')
    p.add_argument('--stars', default='0,1', help='the two star starts whose trajectories are drawn (default 0,1)')
    p.set_defaults(func=cmd_figures)

    p = sub.add_parser('up', help='start the graph and keep it up until Ctrl-C (inspect it with hnav topic ...)')
    env_args(p)
    p.add_argument('--mode', default='idle', choices=('idle', 'eval', 'learn'), help='policy mode (default idle)')
    p.add_argument('--realtime', action='store_true', help='the sim on its wall-clock timer (odometry flows)')
    p.add_argument('--processes', action='store_true', help='each node in its own process')
    p.add_argument('--duration', type=float, default=None, help='stop after this many seconds')
    p.set_defaults(func=cmd_up)

    p = sub.add_parser('topic', help='inspect topics of a running graph (like ros2 topic)')
    tsub = p.add_subparsers(dest='topic_cmd', required=True)
    q = tsub.add_parser('list', help='every topic')
    q.add_argument('-t', '--show-types', action='store_true')
    q = tsub.add_parser('info', help='type, publishers and subscribers')
    q.add_argument('topic')
    q.add_argument('-v', '--verbose', action='store_true', help='every endpoint with its QoS')
    q = tsub.add_parser('echo', help='print messages as YAML')
    q.add_argument('topic')
    q.add_argument('--once', action='store_true', help='one message, then exit')
    q.add_argument('--field', help='print only this field (a.b.c)')
    q.add_argument('--count', type=int, default=None, help='stop after N messages')
    q.add_argument('--timeout', type=float, default=None, help='give up after S seconds (exit 1 if none came)')
    q.add_argument('--full', action='store_true', help='print arrays in full, not abbreviated')
    q = tsub.add_parser('hz', help='message rate')
    q.add_argument('topic')
    q.add_argument('--window', type=int, default=10000, help='messages the statistics cover')
    q.add_argument('--duration', type=float, default=None, help='stop after S seconds')
    p.set_defaults(func=cmd_topic)

    p = sub.add_parser('node', help='nodes of a running graph')
    nsub = p.add_subparsers(dest='node_cmd', required=True)
    nsub.add_parser('list')
    p.set_defaults(func=cmd_node)

    p = sub.add_parser('param', help='get or set a parameter of a running node')
    psub = p.add_subparsers(dest='param_cmd', required=True)
    q = psub.add_parser('get')
    q.add_argument('node')
    q.add_argument('name')
    q = psub.add_parser('set')
    q.add_argument('node')
    q.add_argument('name')
    q.add_argument('value', help='YAML value, as ros2 param set takes it')
    p.set_defaults(func=cmd_param)

    p = sub.add_parser('replay', help='re-publish an MCAP recording of a run')
    p.add_argument('file')
    p.add_argument('--rate', type=float, default=1.0, help='speed factor (default 1; 0 = as fast as possible)')
    p.add_argument('--topics', help='comma-separated topics (default: all)')
    p.add_argument('--loop', action='store_true', help='start again at the end')
    p.add_argument('--info', action='store_true', help='print the channels and counts, publish nothing')
    p.add_argument('--delay', type=float, default=1.0, help='seconds for discovery before the first message')
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser('params', help='print every node parameter (Markdown)')
    p.set_defaults(func=cmd_params)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(join_negative_values(sys.argv[1:] if argv is None else list(argv)))
    # torch (180 MB) only where something learns: not the graph tools (they start fast), not the field
    # check, not a headless evaluation of a constant k
    no_torch = args.command in ('topic', 'node', 'param', 'params', 'figures', 'replay', 'field') or \
        (args.command == 'eval' and args.headless)
    if not no_torch:
        import torch
        torch.set_num_threads(1)      # tiny tensors: threads only add overhead (and noise to timings)
    from harmonic_field.fields import FieldError
    from harmonic_field.maps import MapError

    from .envs import EnvError
    from .errors import RunnerError, ToolError, is_ros_import_error, no_ros_message
    graph_command = args.command in ('up', 'topic', 'node', 'param') or \
        (args.command == 'replay' and not args.info) or \
        (args.command in ('run', 'eval', 'experiment') and not getattr(args, 'headless', False))
    if graph_command:                 # say so before anything is written or started
        import importlib.util
        if importlib.util.find_spec('rclpy') is None:
            _die(no_ros_message(f'hnav {args.command}'))
    if getattr(args, 'policy', None) == 'mix' and args.k is None:
        _die('--policy mix needs --k K with K in [0, 1]')
    if getattr(args, 'k', None) is not None and not (0.0 <= args.k <= 1.0):
        _die(f'--k must lie in [0, 1], got {args.k}')
    try:
        return args.func(args)
    except (EnvError, MapError, FieldError, ToolError) as exc:
        _die(str(exc))
    except RunnerError as exc:
        _die(str(exc), code=1)
    except RuntimeError as exc:
        _die(str(exc), code=1)
    except ValueError as exc:
        _die(str(exc))
    except ModuleNotFoundError as exc:
        if not is_ros_import_error(exc):
            raise
        _die(no_ros_message(f'hnav {args.command}'))
    except KeyboardInterrupt:
        _die('interrupted', code=130)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
