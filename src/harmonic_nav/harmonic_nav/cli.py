"""``hnav``: the harmonic_nav command line.

    hnav eval  --env two_room --policy dirichlet|neumann|mix [--k K] [--headless] [--processes] [--json]
    hnav eval  --map FILE.yaml --goal X,Y [--starts X,Y;X,Y...] ...
    hnav field --env two_room [--json]
    hnav run   --env two_room            (the main job; see README)

Every error is one line on stderr and a non-zero exit (2 for bad input, 1 for a failed run).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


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


def _environment(args):
    from .envs import EnvError, custom_environment, load_environment, parse_starts, parse_xy
    overrides = _parse_overrides(getattr(args, 'param', []))
    if args.map:
        if args.env:
            _die('give either --env or --map, not both')
        if not args.goal:
            _die('--map needs --goal X,Y')
        starts = parse_starts(args.starts) if getattr(args, 'starts', None) else None
        return custom_environment(args.map, parse_xy(args.goal, 'goal'), starts, overrides)
    env = load_environment(args.env or 'two_room', overrides)
    if getattr(args, 'starts', None):
        from .envs import resolve
        ov = {n: dict(v) for n, v in env.overrides.items()}
        ov.setdefault('mixing_policy', {})['starts'] = [c for xy in parse_starts(args.starts) for c in xy]
        env = resolve(env.params_file, ov, env.name)
    if getattr(args, 'goal', None):
        from .envs import resolve
        ov = {n: dict(v) for n, v in env.overrides.items()}
        ov.setdefault('harmonic_field', {})['goal'] = list(parse_xy(args.goal, 'goal'))
        env = resolve(env.params_file, ov, env.name)
    del EnvError
    return env


def _world(env):
    from .headless import build_world
    world = build_world(env)
    if world.fields.cut_off_cells:
        _warn(f'{world.fields.cut_off_cells} free cells are not connected to the goal; treated as obstacles')
    return world


def _random_starts(world, n: int, seed: int) -> list[tuple[float, float]]:
    import numpy as np
    rng = np.random.default_rng(seed)
    free = np.argwhere(world.fields.free & ~world.fields.goal & ~world.blocked)
    picks = free[rng.choice(len(free), size=min(n, len(free)), replace=False)]
    return [world.omap.center_of(int(r), int(c)) for r, c in picks]


def cmd_eval(args) -> int:
    from mixing_policy.agent import policy_k

    from .headless import check_starts, evaluate
    k = policy_k(args.policy, args.k if args.policy == 'mix' else None)
    env = _environment(args)
    world = _world(env)
    starts = env.starts
    if not starts or (args.map and not args.starts):
        starts = _random_starts(world, 5, args.seed)
        from .envs import resolve
        ov = {n: dict(v) for n, v in env.overrides.items()}
        ov.setdefault('mixing_policy', {})['starts'] = [float(c) for xy in starts for c in xy]
        env = resolve(env.params_file, ov, env.name)
        world.env = env
    check_starts(world, starts)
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
    out = {'env': env.name, 'policy': args.policy, 'via': via, 'starts': results,
           'mean_time_to_goal': (sum(times) / len(times)) if times else None,
           'crashes': sum(r['outcome'] == 'crash' for r in results),
           'k': k, 'reached': len(times), 'timeouts': sum(r['outcome'] == 'timeout' for r in results),
           'seed': args.seed, 'wall_s': round(wall, 3)}
    if args.json:
        print(json.dumps(out))
    else:
        print(f'{env.name}: policy {args.policy} (k = {k:g}) via {via}')
        print(f'{"start":>16}  {"outcome":>8}  {"time (s)":>8}  {"steps":>6}')
        for r in results:
            t = f'{r["time_to_goal"]:.1f}' if r['time_to_goal'] is not None else '-'
            print(f'{"(%.2f, %.2f)" % tuple(r["start"]):>16}  {r["outcome"]:>8}  {t:>8}  {r["steps"]:>6}')
        mean = out['mean_time_to_goal']
        print(f'mean time to goal {mean:.2f} s, {out["crashes"]} crashes' if mean is not None
              else f'no start reached the goal, {out["crashes"]} crashes')
    return 0 if out['reached'] == len(results) else 1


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
    try:
        from harmonic_field.fields import streamline_reaches_goal
        out['streamline_reaches_goal'] = {w: streamline_reaches_goal(f, w) for w in ('dirichlet', 'neumann')}
    except ImportError:
        pass
    if args.json:
        print(json.dumps(out))
    else:
        for key, value in out.items():
            print(f'{key}: {value}')
    ok = all(v == 1.0 for v in out['descent_reaches_goal'].values())
    return 0 if ok else 1


def cmd_run(args) -> int:
    """The main job (until learning lands): both pure controllers through the ROS graph, a table."""
    from .runner import run_eval
    env = _environment(args)
    world = _world(env)
    from .headless import check_starts
    check_starts(world, env.starts)
    run_dir = Path(args.out or (Path('runs') / (args.name or f'{env.name}-{time.strftime("%Y%m%d-%H%M%S")}')))
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _die(f'cannot create run directory {run_dir}: {exc.strerror}')
    results = {}
    for policy, k in (('dirichlet', 0.0), ('neumann', 1.0)):
        print(f'[hnav] {env.name}: {policy} from {len(env.starts)} starts through the ROS graph ...',
              file=sys.stderr)
        results[policy] = run_eval(env, k, processes=args.processes)
    summary = {'env': env.name, 'via': 'ros', 'seed': args.seed, 'policies': results}
    (run_dir / 'results.json').write_text(json.dumps(summary, indent=1))
    print(f'{env.name}: time to goal (s) per star start')
    print(f'{"start":>16}  {"dirichlet":>10}  {"neumann":>10}')
    for i, s in enumerate(env.starts):
        cells = []
        for policy in results:
            r = results[policy][i]
            cells.append(f'{r["time_to_goal"]:.1f}' if r['outcome'] == 'goal' else r['outcome'])
        print(f'{"(%.2f, %.2f)" % s:>16}  {cells[0]:>10}  {cells[1]:>10}')
    for policy, rs in results.items():
        times = [r['time_to_goal'] for r in rs if r['outcome'] == 'goal']
        mean = sum(times) / len(times) if times else math.nan
        print(f'{policy:>10}: mean {mean:.2f} s, {sum(r["outcome"] == "crash" for r in rs)} crashes')
    print(f'results written to {run_dir / "results.json"}')
    return 0


def cmd_params(args) -> int:
    """Every node parameter as Markdown tables (the README's parameter section is this output)."""
    from harmonic_field.field_node import PARAMS as FIELD
    from harmonic_field.ros_params import markdown_table
    from mixing_policy.policy_node import PARAMS as POLICY
    from robot_sim.sim_node import PARAMS as SIM
    for node, specs in (('harmonic_field', FIELD), ('robot_sim', SIM), ('mixing_policy', POLICY)):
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

    p = sub.add_parser('field', help='solve both fields and check them')
    env_args(p, starts=False)
    p.set_defaults(func=cmd_field)

    p = sub.add_parser('run', help='the main job')
    env_args(p)
    p.add_argument('--name', help='run name (default: <env>-<timestamp>)')
    p.add_argument('--out', help='run directory (default: runs/<name>)')
    p.add_argument('--processes', action='store_true', help='each node in its own process')
    p.set_defaults(func=cmd_run)
    p = sub.add_parser('params', help='print every node parameter (Markdown)')
    p.set_defaults(func=cmd_params)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from harmonic_field.fields import FieldError
    from harmonic_field.maps import MapError

    from .envs import EnvError
    from .runner import RunnerError
    if getattr(args, 'policy', None) == 'mix' and args.k is None:
        _die('--policy mix needs --k K with K in [0, 1]')
    if getattr(args, 'k', None) is not None and not (0.0 <= args.k <= 1.0):
        _die(f'--k must lie in [0, 1], got {args.k}')
    try:
        return args.func(args)
    except (EnvError, MapError, FieldError) as exc:
        _die(str(exc))
    except RunnerError as exc:
        _die(str(exc), code=1)
    except ValueError as exc:
        _die(str(exc))
    except KeyboardInterrupt:
        _die('interrupted', code=130)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
