"""The ``hnav`` commands that learn: ``run`` (the main job), ``experiment``, ``compare``, and ``figures``
of a run."""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from .cli_common import (DEFAULT_SINK, DEFAULT_TRIALS, LEARNER, STARS, check_jobs, check_robots, check_trials,
                         checked_world, die, env_cli_args, environment, map_children, parse_nodes, parse_seeds,
                         random_starts, reserved_domain, run_child, shared_stars, starts_arg, warn, world_of)


def cmd_run(args) -> int:
    """The main job: learn k(s) online through the ROS graph (or headless), then a comparison table."""
    nodes = _check_run_args(args)           # before torch is imported: a bad option is a fast error
    import torch
    torch.set_num_threads(1)                # tiny tensors: threads only add overhead (and noise to timings)
    from mixing_policy.session import SessionConfig

    from .training import train
    if args.resume:
        take_resumed_settings(args)
    env, world = _run_world(args)
    if args.resume:
        run_dir = Path(args.resume)
    else:
        name = args.name or f'{env.name}-s{args.seed}-{time.strftime("%Y%m%d-%H%M%S")}'
        run_dir = Path(args.out or (Path('runs') / name))
    cfg = SessionConfig(trials=args.trials, eval_every=args.eval_every, seed=args.seed)
    _check_recording_args(args)
    try:
        res = train(env, run_dir, cfg, headless=args.headless, processes=args.processes, resume=bool(args.resume),
                    quiet=args.quiet or args.json, k_map=not args.no_k_map, learner=args.learner, world=world,
                    rerun=args.rerun, warn=warn,
                    record=args.record, robots=args.robots, nodes=nodes, pin_cpus=not args.no_pin)
    except KeyboardInterrupt:
        if (run_dir / 'checkpoint.pt').is_file():    # a headless run resumes headless (where ROS 2 is missing too)
            again = f'hnav run --resume {run_dir}' + (' --headless' if args.headless else '')
            die(f'interrupted; the trials so far are in {run_dir}/checkpoint.pt: {again} goes on from there',
                code=130)
        raise
    figures = []
    if not args.no_figures:
        from .figures import FigureError, make_figures
        try:
            figures = make_figures(run_dir, warn=warn)
        except FigureError as exc:        # the run itself is done and saved: say so, do not fail it
            warn(f'no figures: {exc}')
        res['figures'] = [str(f) for f in figures]
    if args.json:
        print(json.dumps({k: v for k, v in res.items() if k != 'k_map'}))
        return 0
    _print_run(args, env, world, res, run_dir, figures)
    return 0


def _check_run_args(args) -> tuple[str, ...]:
    """The checks of ``hnav run``'s own options, before anything is read or solved; the nodes to start."""
    check_trials(args)
    if args.resume and not Path(args.resume).is_dir():      # as training.check_resume says it, only sooner
        die(f'resume directory {args.resume} does not exist')
    if args.learner not in LEARNER.choices:
        die(f'unknown learner {args.learner!r} ({" or ".join(LEARNER.choices)})')
    check_robots(args.robots)
    nodes = parse_nodes(args.nodes)
    if args.nodes is not None and args.headless:
        die('--nodes picks nodes of the ROS graph: not with --headless')
    if 'policy' not in nodes:
        die('hnav run learns in the policy node: --nodes must include policy (start the others with hnav up --nodes)')
    return nodes


def take_resumed_settings(args) -> None:
    """``--resume RUN_DIR`` without --env/--map: the run's own environment (or map, goal and stars), learner,
    seed, schedule and robots from its run.json (:func:`harmonic_nav.training.resume_settings`); --trials
    wins when given."""
    from .training import resume_settings
    if args.env or args.map:
        return
    saved = resume_settings(Path(args.resume), trials=None if args.trials == DEFAULT_TRIALS else args.trials,
                            robots=args.robots)
    if saved is not None:
        args.env, args.learner, args.trials = saved.env, saved.learner, saved.trials
        args.seed, args.eval_every, args.robots = saved.seed, saved.eval_every, saved.robots
        if saved.map_yaml is not None:      # a --map run: the same map
            args.env, args.map = None, saved.map_yaml
        if saved.goal is not None:          # the same goal and stars (repr: the same floats)
            args.goal = ','.join(repr(v) for v in saved.goal)
            args.starts = starts_arg(saved.stars)


def _run_world(args):
    """The environment and solved world of a run, with its stars (drawn by random_starts on a new --map run
    without --starts) checked, and room for every robot to start."""
    from .headless import check_starts
    env = environment(args)
    world = world_of(env)
    if not env.starts or (args.map and not args.starts and not args.resume):
        starts = random_starts(world, STARS, args.seed)      # any Nav2 map: stars near and far (random_starts)
        env = env.with_overrides('mixing_policy', starts=[float(c) for xy in starts for c in xy])
        world.env = env
    check_starts(world, env.starts)
    if args.robots > 1:
        from .training import free_start_cells
        cells = free_start_cells(world)
        if args.robots > cells:
            die(f'--robots {args.robots} is more than the {cells} free start cells of this map')
    return env, world


def _check_recording_args(args) -> None:
    """--record and --rerun, refused before the run (``args.rerun`` gets its default here)."""
    from .recording import parse_sink
    if args.record:
        if args.headless:
            die('--record writes the topics of the ROS graph: not with --headless')
        from .mcap_bag import BagWriter
        BagWriter(args.record).close()          # refuse an unwritable file now, not after the run
    if args.rerun is None:   # a primitive run is tens of thousands of trials: gigabytes of recording
        args.rerun = 'off' if args.learner == 'primitive' else DEFAULT_SINK
    parse_sink(args.rerun)


def _print_run(args, env, world, res: dict, run_dir: Path, figures: list) -> None:
    """The printed table of ``hnav run``: time to goal per star, pure and learned, and where it all is."""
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
    beat = res['trials_to_beat_both']
    beat = f'first beat both after {beat} trials' if beat is not None else f'never beat both within {res["trials"]} trials'
    print(f'learned vs better pure policy: {gain:+.1f}%; {beat}; {res["crashes_during_learning"]} crashes during '
          f'learning; {res["wall_s"]:.0f} s')
    files = ', '.join(['results.json', 'checkpoint.pt', 'run.json'] + res.get('recordings', [])[-1:])
    print(f'run directory: {run_dir} ({files})')
    if figures:
        print(f'figures: {run_dir / "figures"} ({", ".join(f.name for f in figures)})')


def cmd_figures(args) -> int:
    """The paper's Figures 2/3 as PNGs from a run's results.json and recording."""
    from .figures import make_figures
    try:
        stars = tuple(int(s) for s in args.stars.split(','))
    except ValueError:
        die(f'--stars must be two star indices like 0,1, got {args.stars!r}')
    files = make_figures(Path(args.run_dir), seeds_dir=Path(args.seeds) if args.seeds else None, stars=stars,
                         warn=warn)
    for f in files:
        print(f)
    return 0


def _new_dir(path: Path, what: str) -> Path:
    """Create the output directory of an experiment or comparison (one that exists already is refused)."""
    try:
        path.mkdir(parents=True, exist_ok=False)
    except OSError as exc:
        die(f'cannot create {what} directory {path}: {exc.strerror}')
    return path


def cmd_experiment(args) -> int:
    """Several seeds in parallel processes; mean and 95% interval of the learning curve."""
    check_trials(args)
    check_jobs(args)
    seeds = parse_seeds(args.seeds)
    from .experiment import aggregate       # scipy.stats: after the options' checks, which are instant
    env = environment(args)
    shared_stars(args, checked_world(env))       # validate map, goal and stars before spawning anything
    out = _new_dir(Path(args.out or (Path('runs') / f'experiment-{env.name}-{time.strftime("%Y%m%d-%H%M%S")}')),
                   'experiment')
    env_args = env_cli_args(args)
    jobs = max(1, min(args.jobs or (os.cpu_count() or 1), len(seeds)))
    base_domain = 100 + (os.getpid() % 50) * 2

    def one(i_seed):
        i, seed = i_seed
        with reserved_domain(base_domain + i) as domain:
            return _run_seed(args, env_args, seed, out / f'seed_{seed}', domain)

    print(f'[hnav] {len(seeds)} seeds x {args.trials} trials on {env.name}, {jobs} at a time '
          f'({"headless" if args.headless else "through the ROS graph"}) ...', file=sys.stderr)
    try:
        per_seed = map_children(one, enumerate(seeds), jobs)
    except RuntimeError as exc:
        die(str(exc), code=1)
    try:
        summary = aggregate(env.name, per_seed, via='headless' if args.headless else 'ros')
    except ValueError as exc:
        die(str(exc), code=1)
    (out / 'experiment.json').write_text(json.dumps(summary, indent=1))
    if args.json:
        print(json.dumps(summary))
    else:
        _print_experiment(env.name, seeds, summary, out)
    return 0


def _run_seed(args, env_args: list[str], seed: int, out: Path, domain_id: int) -> dict:
    """One seed of an experiment: ``hnav run ... --json`` in a process of its own, on its own ROS domain."""
    cmd = [sys.executable, '-m', 'harmonic_nav.cli', 'run', *env_args, '--trials', str(args.trials),
           '--eval-every', str(args.eval_every), '--seed', str(seed), '--out', str(out),
           '--json', '--no-k-map', '--rerun', 'off', '--no-figures'] + (['--headless'] if args.headless else [])
    envvars = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    proc = run_child(cmd, envvars)
    if proc.returncode != 0:
        why = proc.stderr.strip().splitlines()[-1] if proc.stderr else proc.returncode
        raise RuntimeError(f'seed {seed} failed: {why}')
    return json.loads(proc.stdout)


def _print_experiment(env_name: str, seeds: list[int], summary: dict, out: Path) -> None:
    pure = summary['pure']
    n_stars = len(pure['dirichlet_times'])

    def arrived(times):
        return f'{sum(t is not None for t in times)} of {n_stars} arrived'
    print(f'{env_name}: {len(seeds)} seeds, pure dirichlet {pure["dirichlet"]:.2f} s '
          f'({arrived(pure["dirichlet_times"])}), neumann {pure["neumann"]:.2f} s ({arrived(pure["neumann_times"])})')
    print(f'{"trials":>7}  {"mean":>7}  {"95% interval":>17}  {"star trials arrived":>19}')
    for p in summary['curve']:
        got = f'{p["arrived"]} of {p["star_trials"]}'
        print(f'{p["trials"]:>7}  {p["mean"]:>7.2f}  [{p["ci95"][0]:>6.2f}, {p["ci95"][1]:>6.2f}]  {got:>19}')
    if any(p['arrived'] < p['star_trials'] for p in summary['curve']) or \
            any(t is None for t in pure['dirichlet_times'] + pure['neumann_times']):
        print('(a star trial that did not arrive counts as the timeout in the means)')

    def never(t):
        return 'never' if t is None else str(t)
    print(f'trials to beat both (upper 95% bound below the better pure policy): '
          f'{never(summary["trials_to_beat_both_ci"])} (of {summary["trials"]}); per seed: '
          f'[{", ".join(never(t) for t in summary["trials_to_beat_both_per_seed"])}]; '
          f'gain vs the better pure policy {summary["final"]["gain_vs_better_pure_pct"]:+.1f}%; '
          f'crashes during learning: {summary["crashes_during_learning"]}')
    print(f'written to {out / "experiment.json"}')


def cmd_compare(args) -> int:
    """The paper's three-way comparison: harmonic learner vs primitive-acceleration Q-learning."""
    if args.harmonic_trials < 1 or args.max_primitive_trials < 1:
        die('--harmonic-trials and --max-primitive-trials must be positive numbers of trials')
    if args.primitive_eval_every < 1:
        die(f'--primitive-eval-every must be >= 1, got {args.primitive_eval_every}')
    check_jobs(args)
    seeds = parse_seeds(args.seeds)
    from .compare import compare_learners, markdown     # torch: after the options' checks
    env = environment(args)
    shared_stars(args, checked_world(env))
    out = _new_dir(Path(args.out or (Path('runs') / f'compare-{env.name}-{time.strftime("%Y%m%d-%H%M%S")}')),
                   'comparison')
    env_args = env_cli_args(args)
    print(f'[hnav] {env.name}: harmonic {args.harmonic_trials} trials vs primitive up to '
          f'{args.max_primitive_trials} trials, seeds {seeds} (headless) ...', file=sys.stderr)
    try:
        summary = compare_learners(env.name, env_args, seeds, args.harmonic_trials, args.max_primitive_trials,
                                   args.primitive_eval_every, out, jobs=args.jobs or os.cpu_count() or 1)
    except (RuntimeError, ValueError) as exc:
        die(str(exc), code=1)
    (out / 'compare.json').write_text(json.dumps(summary, indent=1))
    (out / 'compare.md').write_text(markdown(summary))
    if args.json:
        print(json.dumps(summary))
    else:
        print(markdown(summary))
        print(f'written to {out}')
    return 0
