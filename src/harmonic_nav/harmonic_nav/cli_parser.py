"""The ``hnav`` argument parser: one small function per command, in three groups (evaluation, learning,
the live graph), over the argument groups they share; defaults come from the node parameter tables
(:mod:`harmonic_nav.cli_common`)."""
from __future__ import annotations

import argparse
import re

from .cli_common import DEFAULT_EVAL_EVERY, DEFAULT_ROBOTS, DEFAULT_SEED, DEFAULT_TRIALS, LEARNER
from .cli_eval import cmd_eval, cmd_field, cmd_headroom
from .cli_graph import GOAL_TIMEOUT_S, MATCH_WAIT_S, cmd_goal, cmd_node, cmd_param, cmd_params, cmd_replay, \
    cmd_topic, cmd_up
from .cli_learn import cmd_compare, cmd_experiment, cmd_figures, cmd_run

COORDINATE_OPTIONS = ('--goal', '--starts')
"""The options whose value is a coordinate (list) and so may begin with '-': Nav2 maps have negative origins."""

COORDINATE_COMMANDS = ('goal',)
"""The commands whose positional argument is a coordinate X,Y (``hnav goal -1.5,0.5``)."""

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

    The positional X,Y of a command of COORDINATE_COMMANDS moves behind a ``--`` at the end, where argparse
    takes it for what it is:

    >>> join_negative_values(['goal', '-1.5,0.5', '--wait'])
    ['goal', '--wait', '--', '-1.5,0.5']
    """
    if argv and argv[0] in COORDINATE_COMMANDS and '--' not in argv:
        xy = next((i for i, tok in enumerate(argv[1:], 1) if ',' in tok and _NEGATIVE_VALUE.match(tok)), None)
        if xy is not None:
            argv = [*argv[:xy], *argv[xy + 1:], '--', argv[xy]]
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='hnav', description='harmonic_nav: learn to mix harmonic controllers.')
    sub = parser.add_subparsers(dest='command', required=True)
    for add in (_eval, _headroom, _field,                          # a fixed policy, the fields
                _run, _experiment, _compare, _figures,             # learning
                _up, _topic, _goal, _node, _param, _replay, _params):   # the live graph and its parameters
        add(sub)
    return parser


# ---------------------------------------------------------------------- argument groups several commands share
def _env_args(p, starts: bool = True) -> None:
    """The environment of a command (shipped or a Nav2 map), its parameters, --seed and --json."""
    from .envs import known_environments
    p.add_argument('--env', help=f'shipped environment: {", ".join(known_environments())} (config/<env>.yaml)')
    p.add_argument('--map', help='any Nav2 map_server YAML file (needs --goal)')
    p.add_argument('--goal', help='goal X,Y in metres (map frame)')
    if starts:
        p.add_argument('--starts', help='start positions X,Y;X,Y;... (default: the environment\'s stars)')
    p.add_argument('--params-file', action='append', default=[], metavar='FILE',
                   help='a ROS 2 parameters file laid over the environment (repeatable; -p wins), e.g. '
                        'config/cruise/cruise.yaml for the cruise-capped setup')
    p.add_argument('-p', '--param', action='append', default=[], metavar='NODE:NAME:=VALUE',
                   help='override a node parameter, as in --ros-args -p (repeatable)')
    p.add_argument('--seed', type=int, default=DEFAULT_SEED, help='seed (random starts on a --map without --starts)')
    p.add_argument('--json', action='store_true', help='print exactly one JSON object on stdout')


def _learn_args(p) -> None:
    """The schedule of a learning run (run, experiment)."""
    p.add_argument('--trials', type=int, default=DEFAULT_TRIALS, help=f'learning trials (default {DEFAULT_TRIALS})')
    p.add_argument('--eval-every', type=int, default=DEFAULT_EVAL_EVERY,
                   help=f'greedy evaluation every N trials (default {DEFAULT_EVAL_EVERY})')
    p.add_argument('--headless', action='store_true', help='the ROS-free cores in one loop (same numbers)')


def _processes_arg(p) -> None:
    p.add_argument('--processes', action='store_true', help='each node in its own process')
    p.add_argument('--no-pin', action='store_true',
                   help='with --processes: leave the policy and the sims on every CPU (default: the policy '
                        'alone on one CPU, the sims on the others)')


def _nodes_arg(p) -> None:
    p.add_argument('--nodes', metavar='LIST',
                   help='start only these nodes (comma-separated: field, sim, policy; default all); the others '
                        'run elsewhere on the same ROS domain, e.g. on another machine (README: across machines)')


def _robots_arg(p) -> None:
    p.add_argument('--robots', type=int, default=DEFAULT_ROBOTS, metavar='N',
                   help=f'N robots (namespaces robot_0 .. robot_N-1) feeding one learner (default {DEFAULT_ROBOTS}: '
                        '/odom, ...)')


def _jobs_arg(p) -> None:
    p.add_argument('--jobs', type=int, default=None,
                   help='parallel processes (at least 1; default: the number of cores)')


# ---------------------------------------------------------------------- a fixed policy, the fields
def _eval(sub) -> None:
    p = sub.add_parser('eval', help='one trial of a fixed policy, or of a learned k(s), from every star start')
    _env_args(p)
    p.add_argument('--policy', default='dirichlet', choices=('dirichlet', 'neumann', 'mix', 'learned'))
    p.add_argument('--k', type=float, default=None, help='k in [0, 1] for --policy mix')
    p.add_argument('--run', metavar='DIR', default=None,
                   help="--policy learned: the run directory (hnav run's --out) whose checkpoint.pt holds the "
                        "k(s); its environment, map and goal unless --env/--map is given")
    p.add_argument('--headless', action='store_true', help='the ROS-free cores in one loop')
    _processes_arg(p)
    p.set_defaults(func=cmd_eval)


def _headroom(sub) -> None:
    p = sub.add_parser('headroom', help='per star: lower bound, both pure controllers, best constant k, learned')
    _env_args(p)
    p.add_argument('--run', help='a run directory (runs/<name>) whose last evaluation fills the learned column')
    p.add_argument('--schedules', action='store_true',
                   help='also search the fastest k schedule in time from every star (best_schedule; about '
                        'a thousand trials per star)')
    p.add_argument('--schedule-iters', type=int, default=None, metavar='N',
                   help='iterations of that search, 1 to 1000 (default 25, of 60 trials each)')
    p.add_argument('--plot', metavar='FILE.png', help='with --schedules: draw the best schedules on the map')
    p.set_defaults(func=cmd_headroom)


def _field(sub) -> None:
    p = sub.add_parser('field', help='solve both fields and check them')
    _env_args(p, starts=False)
    p.set_defaults(func=cmd_field)


# ---------------------------------------------------------------------- learning
def _run(sub) -> None:
    p = sub.add_parser('run', help='the main job: learn k(s) online, then compare with both pure policies')
    _env_args(p)
    _learn_args(p)
    p.add_argument('--name', help='run name (default: <env>-s<seed>-<timestamp>)')
    p.add_argument('--out', help='run directory (default: runs/<name>)')
    p.add_argument('--resume', metavar='RUN_DIR', help='continue the run in RUN_DIR from its checkpoint')
    _processes_arg(p)
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.add_argument('--no-k-map', action='store_true', help='skip the zero-velocity k map in results.json')
    p.add_argument('--learner', default=LEARNER.default,
                   help='harmonic (default) or primitive (the paper\'s baseline)')
    p.add_argument('--rerun', default=None, metavar='SINK',
                   help='rerun recording: rrd (default: runs/<name>/recording.rrd; off for --learner primitive), '
                        'spawn (open a viewer), connect[=URL] (a running viewer), serve (web viewer), off; '
                        'all but off also write the file')
    p.add_argument('--no-figures', action='store_true', help='do not write figures/ at the end')
    p.add_argument('--record', metavar='FILE.mcap', help='record every topic of the run into an MCAP file')
    _robots_arg(p)
    _nodes_arg(p)
    p.set_defaults(func=cmd_run)


def _experiment(sub) -> None:
    p = sub.add_parser('experiment', help='several seeds in parallel; mean and 95%% interval')
    _env_args(p)
    _learn_args(p)
    p.add_argument('--seeds', default='0,1,2,3,4', help='comma-separated seeds (default 0,1,2,3,4)')
    _jobs_arg(p)
    p.add_argument('--out', help='experiment directory (default: runs/experiment-<env>-<timestamp>)')
    p.set_defaults(func=cmd_experiment)


def _compare(sub) -> None:
    p = sub.add_parser('compare', help='harmonic learner vs primitive-acceleration Q-learning (the paper)')
    _env_args(p, starts=False)
    p.add_argument('--harmonic-trials', type=int, default=100, help='harmonic learning trials (default 100)')
    p.add_argument('--max-primitive-trials', type=int, default=30000,
                   help='budget of the primitive learner (default 30000)')
    p.add_argument('--primitive-eval-every', type=int, default=500,
                   help='greedy evaluation of the primitive learner every N trials (default 500)')
    p.add_argument('--seeds', default='0,1,2', help='comma-separated seeds (default 0,1,2)')
    _jobs_arg(p)
    p.add_argument('--out', help='output directory (default: runs/compare-<env>-<timestamp>)')
    p.set_defaults(func=cmd_compare)


def _figures(sub) -> None:
    p = sub.add_parser('figures', help='the paper\'s Figures 2/3 as PNGs from a run (results.json + recording)')
    p.add_argument('run_dir', help='runs/<name> (or an hnav experiment directory)')
    p.add_argument('--seeds', metavar='EXPERIMENT_DIR',
                   help='learning curve: the mean and 95%% band of this experiment')
    p.add_argument('--stars', default='0,1', help='the two star starts whose trajectories are drawn (default 0,1)')
    p.set_defaults(func=cmd_figures)


# ---------------------------------------------------------------------- the live graph and its parameters
def _up(sub) -> None:
    p = sub.add_parser('up', help='start the graph and keep it up until Ctrl-C (inspect it with hnav topic ...)')
    _env_args(p)
    p.add_argument('--mode', default='idle', choices=('idle', 'eval', 'learn'), help='policy mode (default idle)')
    p.add_argument('--realtime', action='store_true', help='the sim on its wall-clock timer (odometry flows)')
    _processes_arg(p)
    _robots_arg(p)
    _nodes_arg(p)
    p.add_argument('--duration', type=float, default=None, help='stop after this many seconds')
    p.set_defaults(func=cmd_up)


def _topic(sub) -> None:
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
    q = tsub.add_parser('pub', help='publish a message given as YAML (like ros2 topic pub)')
    q.add_argument('topic')
    q.add_argument('type', metavar='TYPE',
                   help='message type, e.g. geometry_msgs/msg/PoseStamped or geometry_msgs/PoseStamped')
    q.add_argument('values', metavar='YAML', nargs='?', default='',
                   help='the message\'s fields as YAML, e.g. "{linear: {x: 0.5}}" (default: the default message)')
    times = q.add_mutually_exclusive_group()
    times.add_argument('-1', '--once', action='store_true', help='publish one message, then exit')
    times.add_argument('-t', '--times', type=int, default=None, metavar='N', help='publish N messages, then exit')
    q.add_argument('-r', '--rate', type=float, default=1.0, metavar='HZ', help='messages per second (default 1)')
    q.add_argument('-w', '--wait-matching-subscriptions', type=int, default=None, metavar='N',
                   help='first wait until N subscriptions matched (default: 1 with --once or --times, else 0)')
    q.add_argument('--max-wait-time', type=float, default=MATCH_WAIT_S, metavar='S',
                   help=f'give up waiting for subscriptions after S seconds, nothing published '
                        f'(default {MATCH_WAIT_S:g})')
    q.add_argument('--qos-reliability', default='reliable', choices=('reliable', 'best_effort', 'system_default'))
    q.add_argument('--qos-durability', default='volatile', choices=('volatile', 'transient_local', 'system_default'))
    q.add_argument('--qos-depth', type=int, default=1, metavar='N', help='history depth (default 1)')
    q = tsub.add_parser('hz', help='message rate')
    q.add_argument('topic')
    q.add_argument('--window', type=int, default=10000, help='messages the statistics cover')
    q.add_argument('--duration', type=float, default=None, help='stop after S seconds')
    p.set_defaults(func=cmd_topic)


def _goal(sub) -> None:
    p = sub.add_parser('goal', help='send the running graph (hnav up) a new goal X,Y: the field node re-solves')
    p.add_argument('xy', metavar='X,Y', help='the goal in metres, e.g. 20,10 or -1.5,0.5')
    p.add_argument('--frame', default='map', help='frame_id of the goal (default map: the field node\'s frame)')
    p.add_argument('--wait', action='store_true',
                   help='wait until the field node has published the new grids, and say how long that took')
    p.add_argument('--timeout', type=float, default=GOAL_TIMEOUT_S, metavar='S',
                   help=f'with --wait: give up after S seconds (exit 1; default {GOAL_TIMEOUT_S:g})')
    p.add_argument('--max-wait-time', type=float, default=MATCH_WAIT_S, metavar='S',
                   help=f'give up after S seconds when no field node subscribes, nothing sent (exit 1; '
                        f'default {MATCH_WAIT_S:g})')
    p.add_argument('--json', action='store_true', help='print exactly one JSON object on stdout')
    p.set_defaults(func=cmd_goal)


def _node(sub) -> None:
    p = sub.add_parser('node', help='nodes of a running graph')
    nsub = p.add_subparsers(dest='node_cmd', required=True)
    nsub.add_parser('list')
    p.set_defaults(func=cmd_node)


def _param(sub) -> None:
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


def _replay(sub) -> None:
    p = sub.add_parser('replay', help='re-publish an MCAP recording of a run')
    p.add_argument('file')
    p.add_argument('--rate', type=float, default=1.0, help='speed factor (default 1; 0 = as fast as possible)')
    p.add_argument('--topics', help='comma-separated topics (default: all)')
    p.add_argument('--loop', action='store_true', help='start again at the end')
    p.add_argument('--info', action='store_true', help='print the channels and counts, publish nothing')
    p.add_argument('--delay', type=float, default=1.0, help='seconds for discovery before the first message')
    p.set_defaults(func=cmd_replay)


def _params(sub) -> None:
    p = sub.add_parser('params', help='print every node parameter (Markdown)')
    p.set_defaults(func=cmd_params)
