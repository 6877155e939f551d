"""``hnav``: the harmonic_nav command line.

    hnav eval  --env two_room --policy dirichlet|neumann|mix [--k K] [--headless] [--processes] [--json]
    hnav eval  --map FILE.yaml --goal X,Y [--starts X,Y;X,Y...] ...
    hnav field --env two_room [--json]
    hnav run   --env two_room [--rerun rrd|spawn|connect[=URL]|serve|off]   (the main job; see README)
    hnav figures runs/<name> [--seeds EXPERIMENT_DIR] [--stars 0,1]

Every error is one line on stderr and a non-zero exit (2 for bad input, 1 for a failed run).

This module is the entry point (``python -m harmonic_nav.cli``, the ``hnav`` script): the checks every
command shares and the mapping of errors to exit codes. The arguments are in :mod:`.cli_parser`, the
commands in :mod:`.cli_eval` (eval, headroom, field), :mod:`.cli_learn` (run, experiment, compare,
figures) and :mod:`.cli_graph` (up, topic, goal, node, param, replay, params), what they share in
:mod:`.cli_common`.
"""
from __future__ import annotations

import os
import signal
import sys

_interrupted = False


def _on_sigint(signum, frame):
    """Python's own Ctrl-C handler, which also remembers that Ctrl-C came: a C extension that is being
    imported when it comes (numpy's multiarray) turns the KeyboardInterrupt into an ImportError."""
    global _interrupted
    _interrupted = True
    raise KeyboardInterrupt


if signal.getsignal(signal.SIGINT) is signal.default_int_handler:   # not where the shell ignores SIGINT
    signal.signal(signal.SIGINT, _on_sigint)
if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
    # SIGTERM (kill, timeout, a service manager) stops a command as Ctrl-C does. By default it killed the
    # process on the spot: a graph tool (`hnav topic echo`, `hnav goal`, ...) then never shut its rclpy
    # context down, and Fast DDS left its shared-memory segments in /dev/shm. (`hnav run` and the node
    # processes install their own handlers for both signals: hnav_ros.stop_signals.)
    signal.signal(signal.SIGTERM, _on_sigint)

try:
    from .cli_common import MAX_DOMAIN_ID, K, die
    from .cli_parser import COORDINATE_OPTIONS, build_parser, join_negative_values  # noqa: F401  (re-exported)
except BaseException as exc:       # Ctrl-C while the modules load (numpy, scipy): one line, no traceback
    if not (isinstance(exc, KeyboardInterrupt) or _interrupted):
        raise
    print('hnav: error: interrupted', file=sys.stderr)
    raise SystemExit(130) from None


EMPTY_REFUSED = ('env', 'map', 'goal', 'starts', 'run', 'resume', 'out', 'name', 'record', 'plot', 'seeds',
                 'nodes', 'topics', 'field', 'frame', 'stars')
"""The options whose empty value is refused: empty, each read as if it were not given."""


def main(argv=None) -> int:
    """Run one ``hnav`` command; Ctrl-C at any point (torch still loading included) is one line, exit 130."""
    try:
        return _main(argv)
    except KeyboardInterrupt:
        die('interrupted', code=130)
    except Exception:
        if _interrupted:              # an import that Ctrl-C broke (torch's, the ROS wheels')
            die('interrupted', code=130)
        raise


def _main(argv) -> int:
    # DDS stays on this machine unless the user says otherwise (the graph tools and replay make their own
    # contexts; runner.start_graph gives its graph the same default)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    args = build_parser().parse_args(join_negative_values(sys.argv[1:] if argv is None else list(argv)))
    for name in EMPTY_REFUSED:        # `--map "$MAP"` with MAP unset ran two_room, not a one-line error
        value = getattr(args, name, None)
        if isinstance(value, str) and not value.strip():
            die(f'--{name.replace("_", "-")} is empty: give a value, or leave the option out')
    # torch (180 MB, 2-3 s to import) only where something learns, and only once the command's own
    # options are checked (`hnav run` imports it after them): a mistyped option is a fast one-line error
    from harmonic_field.fields import FieldError
    from harmonic_field.maps import MapError

    from .envs import EnvError
    from .errors import RunnerError, ToolError, is_ros_import_error, no_ros_message
    graph_command = args.command in ('up', 'topic', 'goal', 'node', 'param') or \
        (args.command == 'replay' and not args.info) or \
        (args.command in ('run', 'eval', 'experiment') and not getattr(args, 'headless', False))
    if graph_command:                 # say so before anything is written or started
        import importlib.util
        if importlib.util.find_spec('rclpy') is None:
            die(no_ros_message(f'hnav {args.command}'))
        domain = os.environ.get('ROS_DOMAIN_ID', '').strip()
        if domain.isdigit() and int(domain) > MAX_DOMAIN_ID:   # rcl takes it; Fast DDS fails in three lines
            die(f'ROS_DOMAIN_ID must lie in [0, {MAX_DOMAIN_ID}], got {domain} (DDS computes its UDP ports from '
                f'it; 0 to 101 are safe on every OS)')
    if _interrupted:                  # Ctrl-C that an import swallowed (a `try: import ... except ImportError`)
        raise KeyboardInterrupt
    lo, hi = K.range
    if getattr(args, 'policy', None) == 'mix' and args.k is None:
        die(f'--policy mix needs --k K with K in [{lo:g}, {hi:g}]')
    if getattr(args, 'k', None) is not None and not (lo <= args.k <= hi):
        die(f'--k must lie in [{lo:g}, {hi:g}], got {args.k}')
    try:
        return args.func(args)
    except (EnvError, MapError, FieldError, ToolError) as exc:
        die(str(exc))
    except RunnerError as exc:
        die(str(exc), code=1)
    except RuntimeError as exc:
        die(str(exc), code=1)
    except ValueError as exc:
        die(str(exc))
    except ModuleNotFoundError as exc:
        if not is_ros_import_error(exc):
            raise
        die(no_ros_message(f'hnav {args.command}'))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
