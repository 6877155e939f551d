"""What the ``hnav`` commands share: one-line errors, the CLI's defaults (read from the node parameter
tables), the environment of a command (--env/--map, --goal, --starts, -p, --params-file) and its stars.

No rclpy and no torch here: every command imports this module.
"""
from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
import threading
from pathlib import Path

from hnav_ros.params import ParamSpec
from mixing_policy.params import PARAMS as POLICY_PARAMS

from .recorder_params import PARAMS as RECORDER_PARAMS


def policy_param(name: str) -> ParamSpec:
    """The mixing_policy node's parameter ``name``: the CLI's defaults, choices and ranges come from it."""
    return next(s for s in POLICY_PARAMS if s.name == name)


def recorder_param(name: str) -> ParamSpec:
    """The hnav_recorder node's parameter ``name``."""
    return next(s for s in RECORDER_PARAMS if s.name == name)


DEFAULT_TRIALS: int = policy_param('trials').default
"""``--trials`` when not given (the policy node's ``trials``); ``hnav run --resume`` then takes the run's own."""
DEFAULT_EVAL_EVERY: int = policy_param('eval_every').default
DEFAULT_SEED: int = policy_param('seed').default
ROBOTS: ParamSpec = policy_param('robots')
"""``--robots``: its default and its range."""
DEFAULT_ROBOTS: int = ROBOTS.default
LEARNER: ParamSpec = policy_param('learner')
"""``--learner``: its default and the learners there are."""
K: ParamSpec = policy_param('k')
"""``--k``: the range it must lie in."""
DEFAULT_SINK: str = recorder_param('sink').default
"""``--rerun`` when not given (and not turned off for a primitive run)."""

STARS = 5
"""Star starts drawn on a --map without --starts (:func:`random_starts`)."""


def die(msg: str, code: int = 2) -> None:
    print(f'hnav: error: {msg}', file=sys.stderr)
    raise SystemExit(code)


def warn(msg: str) -> None:
    print(f'hnav: warning: {msg}', file=sys.stderr)


def experiment_hint(path) -> str:
    """'' unless ``path`` is an ``hnav experiment`` or ``hnav compare`` directory given where one run's
    directory goes; then the sentence that names one of its runs."""
    path = Path(path)
    if not path.is_dir() or (path / 'run.json').is_file():
        return ''
    runs = sorted((p for p in path.iterdir() if p.is_dir() and (p / 'run.json').is_file()),
                  key=lambda p: [int(t) if t.isdigit() else t for t in re.split(r'(\d+)', p.name)])
    if not runs:
        return ''
    what = 'an hnav experiment directory' if (path / 'experiment.json').is_file() or runs[0].name.startswith('seed_') \
        else 'an hnav compare directory' if (path / 'compare.json').is_file() else 'a directory of runs'
    if len(runs) == 1:
        return f'; it is {what}: give its run, {runs[0]}'
    return f'; it is {what}: give one of its {len(runs)} runs, e.g. {runs[0]}'


def _parse_overrides(items: list[str]) -> dict[str, dict]:
    """``-p node:name:=value`` (as in --ros-args) into {node: {name: value}}."""
    from .envs import load_yaml
    out: dict[str, dict] = {}
    for item in items or []:
        if ':=' not in item or ':' not in item.split(':=')[0]:
            die(f'parameter override must be node:name:=value, got {item!r}')
        key, value = item.split(':=', 1)
        node, name = key.split(':', 1)
        out.setdefault(node, {})[name] = load_yaml(value)
    return out


def _file_overrides(paths: list[str]) -> dict[str, dict]:
    """``--params-file`` files as {node: {name: value}} (a ``/**`` section applies to every node)."""
    from .envs import NODES, ROS_BUILTIN, check_params_doc, node_defaults, read_params_file
    base = node_defaults()
    out: dict[str, dict] = {}
    for path in paths or []:
        doc = read_params_file(Path(path))
        check_params_doc(doc, f'parameters file {path}', base)
        for section, values in doc.items():
            if section == '/**':        # each parameter to the nodes that have it
                for node in NODES:
                    mine = {k: v for k, v in values.items() if k in base[node] or k in ROS_BUILTIN}
                    if mine:
                        out.setdefault(node, {}).update(mine)
            else:
                out.setdefault(section.lstrip('/'), {}).update(values)
    return out


def environment(args):
    """The environment of a command: a shipped one (--env, default two_room) or a Nav2 map (--map, --goal),
    with --params-file, -p, --starts and --goal laid over it in that order."""
    from .envs import custom_environment, load_environment, parse_starts, parse_xy
    overrides = _file_overrides(getattr(args, 'params_file', []))
    for node, values in _parse_overrides(getattr(args, 'param', [])).items():
        overrides.setdefault(node, {}).update(values)
    starts = parse_starts(args.starts) if getattr(args, 'starts', None) else None
    goal = parse_xy(args.goal, 'goal') if getattr(args, 'goal', None) else None
    if args.map:
        if args.env:
            die('give either --env or --map, not both')
        if goal is None:
            die('--map needs --goal X,Y')
        return custom_environment(args.map, goal, starts, overrides)
    if starts:                   # --starts and --goal win over -p, as the last word on the command line
        overrides.setdefault('mixing_policy', {})['starts'] = [float(c) for xy in starts for c in xy]
    if goal:
        overrides.setdefault('harmonic_field', {})['goal'] = list(goal)
    return load_environment(args.env or 'two_room', overrides)


def env_cli_args(args) -> list[str]:
    """The environment options of ``args`` again, for the ``hnav run`` subprocesses of experiment/compare."""
    out = ['--env', args.env] if args.env else ['--map', args.map, f'--goal={args.goal}']
    if args.env and getattr(args, 'goal', None):      # a new goal for a shipped environment travels too
        out += [f'--goal={args.goal}']
    if getattr(args, 'starts', None):
        out += [f'--starts={args.starts}']
    for item in getattr(args, 'params_file', []):
        out += ['--params-file', item]
    for item in args.param:
        out += ['-p', item]
    return out


def world_of(env):
    """The solved world of ``env``; free cells cut off from the goal, Neumann streamlines that miss it
    (:func:`harmonic_field.fields.neumann_streamline_warning`) and stars inside the goal region are warnings."""
    from harmonic_field.fields import neumann_streamline_warning
    from .headless import build_world, starts_in_goal
    world = build_world(env)
    if world.fields.cut_off_cells:
        warn(f'{world.fields.cut_off_cells} free cells are not connected to the goal; treated as obstacles')
    if (text := neumann_streamline_warning(world.fields)) is not None:
        warn(text)
    for x, y, d in starts_in_goal(world, env.starts or []):
        warn(f'start ({x:g}, {y:g}) lies in the goal region ({d:.2f} m from the goal, goal_radius '
             f'{world.sim_params.goal_radius:g} m): its trial ends at the first step')
    return world


def checked_world(env):
    """:func:`world_of`, with the environment's stars checked as the simulator will take them (a start off
    the map, in or touching an obstacle, or cut off from the goal is refused before anything starts)."""
    from .headless import check_starts
    world = world_of(env)
    if env.starts:
        check_starts(world, env.starts)
    return world


def random_starts(world, n: int, seed: int) -> list[tuple[float, float]]:
    """``n`` star starts on a map without ``--starts``, spread over the distance to the goal.

    The candidate cells (free, not the goal, with room for the robot) are ordered by their geodesic
    distance to the goal (4-connected steps, ties in row-major order) and split into ``n + 1`` bands of
    equal size; one star is drawn at random (``seed``) from each band but the nearest, nearest band
    first. Uniform draws put every star of a seed within 2 m of the goal on turtlebot3_world, where a
    trial lasts a second and there is nothing to learn. A map with fewer than ``n + 1`` candidates
    gives every candidate."""
    import numpy as np
    from harmonic_field.grid import geodesic_distance
    fields = world.fields
    ok = fields.free & ~fields.goal & ~world.blocked
    dist = geodesic_distance(fields.free, fields.goal)[ok]
    cells = np.argwhere(ok)                     # row-major, as ``dist``
    if len(cells) <= n:
        return [world.omap.center_of(int(r), int(c)) for r, c in cells]
    order = np.argsort(dist, kind='stable')
    rng = np.random.default_rng(seed)
    picks = [band[rng.integers(len(band))] for band in np.array_split(order, n + 1)[1:]]
    return [world.omap.center_of(int(r), int(c)) for r, c in cells[picks]]


def stars(args, world):
    """The star starts of a command: the environment's, or STARS drawn by random_starts on a --map without
    --starts (seeded by --seed; ``world.env`` then carries them); refused if one is not a valid start."""
    from .headless import check_starts
    env = world.env
    starts = env.starts
    if not starts or (args.map and not args.starts):
        starts = random_starts(world, STARS, args.seed)
        world.env = env.with_overrides('mixing_policy', starts=[float(c) for xy in starts for c in xy])
    check_starts(world, starts)
    return starts


_CHILDREN: set = set()
"""The ``hnav run`` processes of experiment/compare now running (:func:`run_child`)."""
_STOPPING = threading.Event()
"""Set by :func:`stop_children`: no new child starts."""
_CHILDREN_LOCK = threading.Lock()

MAX_DOMAIN_ID = 232
"""The largest ROS_DOMAIN_ID whose DDS ports fit in 16 bits (ROS 2 docs, "The ROS_DOMAIN_ID")."""
DOMAIN_LOCKS = Path(tempfile.gettempdir())
"""Where the ROS domains of running experiments' seeds are locked: ``hnav-domain-D.lock``, one per domain."""
SEED_DOMAINS = 230
"""Seeds run on domains 1 .. SEED_DOMAINS (below MAX_DOMAIN_ID; 0 is everyone's default)."""


@contextlib.contextmanager
def reserved_domain(preferred: int):
    """A ROS domain for one seed of an experiment: the first of ``preferred``, ``preferred + 1``, ... (in
    1 .. SEED_DOMAINS, round) that no seed of another ``hnav experiment`` holds, held until the block ends
    or the process dies (an flock). ROS_DOMAIN_ID's own domain, where the user's graph is likely up, is
    skipped. Two experiments started at once chose the same domains one time in ten (from their pids), and
    their seeds' graphs would have shared /odom and /cmd_accel."""
    import fcntl
    own = os.environ.get('ROS_DOMAIN_ID', '').strip()
    for step in range(SEED_DOMAINS):
        domain = (preferred - 1 + step) % SEED_DOMAINS + 1
        if own == str(domain):
            continue
        try:                     # not inherited by the seed's process (O_CLOEXEC): the lock is this one's
            fd = os.open(DOMAIN_LOCKS / f'hnav-domain-{domain}.lock', os.O_RDWR | os.O_CREAT, 0o666)
        except OSError:          # another user's lock file
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        try:
            yield domain
        finally:
            os.close(fd)
        return
    raise RuntimeError(f'every ROS domain 1-{SEED_DOMAINS} is held by a seed of another hnav experiment')


def run_child(cmd: list[str], env: dict | None = None):
    """``subprocess.run(cmd, capture_output=True, text=True, env=env)`` for a seed's ``hnav run``, from a
    pool thread, with the process kept where :func:`stop_children` finds it (a RuntimeError once that
    has run)."""
    import subprocess
    with _CHILDREN_LOCK:
        if _STOPPING.is_set():
            raise RuntimeError('interrupted')
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        _CHILDREN.add(proc)
    try:
        out, err = proc.communicate()
    finally:
        _CHILDREN.discard(proc)
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


STOP_GRACE_S = 20.0
"""How long :func:`stop_children` gives a seed's ``hnav run`` to stop on SIGTERM before it kills it (one
stops in under a second: it keeps its last checkpoint and exits)."""


def stop_children(grace_s: float = STOP_GRACE_S) -> None:
    """SIGTERM to every :func:`run_child` process still running, and none started after (an interrupted
    experiment; each seed stops as on Ctrl-C, keeping its checkpoint). One still running ``grace_s`` later
    is killed, with a warning naming it, and so is every one when a second Ctrl-C or SIGTERM comes while
    they stop: the interrupted command's exit never waits on a seed that does not stop."""
    import subprocess
    import time
    with _CHILDREN_LOCK:
        _STOPPING.set()
        procs = [proc for proc in _CHILDREN if proc.poll() is None]
        for proc in procs:
            proc.terminate()
    deadline = time.monotonic() + grace_s
    try:
        for proc in procs:
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                warn(f'{_child_name(proc)} did not stop within {grace_s:g} s of SIGTERM; killed')
                proc.kill()
    except KeyboardInterrupt:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
        raise


def _child_name(proc) -> str:
    """A child by what it runs: ``hnav run --seed 3 (pid 1234)``."""
    args = list(proc.args)
    seed = args[args.index('--seed') + 1] if '--seed' in args[:-1] else None
    return f'hnav run{f" --seed {seed}" if seed is not None else ""} (pid {proc.pid})'


def map_children(fn, items, jobs: int) -> list:
    """``list(ThreadPoolExecutor(jobs).map(fn, items))`` for functions that run :func:`run_child`; on
    Ctrl-C or SIGTERM the children are stopped and the queued items dropped before the interruption goes
    on (a pool's own exit would wait for every item, each a seed's whole run)."""
    from concurrent.futures import ThreadPoolExecutor
    pool = ThreadPoolExecutor(max(1, jobs))
    try:
        return list(pool.map(fn, items))
    except KeyboardInterrupt:
        stop_children()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        pool.shutdown(wait=True)          # the running threads end with their (stopped) children


def starts_arg(starts) -> str:
    """Starts as a ``--starts`` value that parses back to the same floats (``repr``).

    >>> starts_arg([(0.1 + 0.2, -1.5), (2.0, 3.0)])
    '0.30000000000000004,-1.5;2.0,3.0'
    """
    return ';'.join(f'{float(x)!r},{float(y)!r}' for x, y in starts)


def shared_stars(args, world) -> None:
    """experiment/compare on a --map without --starts: the stars drawn once (:func:`stars`, ``--seed``) go
    to every seed's run as ``--starts``; each run would otherwise draw its own from its seed, and the seeds'
    curves, averaged and set against the first run's pure baseline, would come from different stars."""
    if args.map and not getattr(args, 'starts', None):
        args.starts = starts_arg(stars(args, world))


def parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(x) for x in text.split(',') if x.strip()]
    except ValueError:
        die(f'--seeds must be comma-separated integers like 0,1,2, got {text!r}')
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        die(f'--seeds must be distinct non-negative integers like 0,1,2, got {text!r}')
    return seeds


NODES = ('field', 'sim', 'policy')
"""``--nodes``: the graph's nodes by the runner's names for them (``sim``: every robot's sim)."""


def parse_nodes(text: str | None) -> tuple[str, ...]:
    """``--nodes field,policy`` -> ('field', 'policy') (in the graph's order); None: all of them.

    >>> parse_nodes('policy,field'), parse_nodes(None)
    (('field', 'policy'), ('field', 'sim', 'policy'))
    """
    if text is None:
        return NODES
    names = [n.strip() for n in text.split(',') if n.strip()]
    bad = [n for n in names if n not in NODES]
    if bad or not names:
        die(f'--nodes takes a comma-separated subset of {", ".join(NODES)}, got {text!r}')
    return tuple(n for n in NODES if n in names)


def check_jobs(args) -> None:
    """``--jobs``: at least 1 when given (not given: the number of cores)."""
    if args.jobs is not None and args.jobs < 1:
        die(f'--jobs must be at least 1, got {args.jobs}')


def check_robots(robots: int) -> None:
    """``--robots``: at least 1, at most what the policy node takes."""
    if robots < 1:
        die(f'--robots must be at least 1, got {robots}')
    if robots > ROBOTS.range[1]:
        die(f'--robots {robots} is more than the policy node takes (at most {int(ROBOTS.range[1])})')


def check_trials(args) -> None:
    if args.trials < 1:
        die(f'--trials must be a positive number of trials, got {args.trials}')
    if args.eval_every < 1:
        die(f'--eval-every must be >= 1, got {args.eval_every}')
