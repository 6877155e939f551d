"""Environments: a ROS 2 parameters file (config/<name>.yaml) naming a map, a goal and star starts.

The same file configures the nodes (``--params-file``) and the headless trainer, so both run with the
same numbers. Parameter values resolve as: node defaults (the ``PARAMS`` tables) <- the YAML's
``/**`` section <- its node section <- command-line overrides.
"""
from __future__ import annotations

import math
import operator
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from mixing_policy.learner_config import LearnerConfig

NODES = ('harmonic_field', 'robot_sim', 'mixing_policy')


class EnvError(ValueError):
    """A bad environment name, file, goal or start (one-line message)."""


def repo_root() -> Path:
    env = os.environ.get('HNAV_ROOT')
    if env:
        return Path(env)
    here = Path(__file__).resolve()          # symlink-install: resolves into src/harmonic_nav/...
    for parent in here.parents:
        if (parent / 'config').is_dir() and (parent / 'src').is_dir():
            return parent
    raise EnvError('cannot find the harmonic_nav repository (set HNAV_ROOT)')


def config_dir() -> Path:
    return repo_root() / 'config'


def known_environments() -> list[str]:
    return sorted(p.stem for p in config_dir().glob('*.yaml'))


def node_defaults() -> dict[str, dict[str, Any]]:
    from harmonic_field.params import PARAMS as FIELD
    from mixing_policy.params import PARAMS as POLICY
    from robot_sim.params import PARAMS as SIM
    return {name: {s.name: s.default for s in specs}
            for name, specs in zip(NODES, (FIELD, SIM, POLICY))}


@dataclass(frozen=True)
class Environment:
    """Everything one run needs to know about its world."""

    name: str
    params_file: Path | None
    params: dict[str, dict[str, Any]]
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    explicit: dict[str, frozenset[str]] = field(default_factory=dict)
    """Per node, the parameters given by the environment file or an override (the rest are defaults)."""

    @property
    def map_yaml(self) -> Path:
        return Path(self.params['harmonic_field']['map_yaml'])

    @property
    def goal(self) -> tuple[float, float]:
        g = self.params['harmonic_field']['goal']
        return float(g[0]), float(g[1])

    @property
    def starts(self) -> list[tuple[float, float]]:
        flat = self.params['mixing_policy']['starts']
        return [(float(flat[i]), float(flat[i + 1])) for i in range(0, len(flat) - 1, 2)]

    def with_overrides(self, node: str, **values) -> 'Environment':
        """The same environment with some of ``node``'s parameters overridden (re-resolved and re-checked)."""
        ov = {n: dict(v) for n, v in self.overrides.items()}
        ov.setdefault(node, {}).update(values)
        return resolve(self.params_file, ov, self.name)

    def ros_args(self) -> list[str]:
        """``--ros-args`` for the nodes: the params file, then every override as ``-p node:name:=v``."""
        args = ['--ros-args']
        if self.params_file is not None:
            args += ['--params-file', str(self.params_file)]
        for node, values in self.overrides.items():
            for name, value in values.items():
                args += ['-p', f'{node}:{name}:={yaml_value(value)}']
        return args


class ParamLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that reads a number in exponent form without a dot (``1e-3``, ``1e308``) as a
    float, as ROS 2 reads a parameter (rcl's YAML parser and ``-p name:=value``) and YAML 1.2 does; YAML
    1.1 made it a string, so ``-p mixing_policy:v_max:=1e308`` was refused as "must be a number"."""


ParamLoader.add_implicit_resolver(
    'tag:yaml.org,2002:float', re.compile(r'^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$'),
    list('-+0123456789'))


def load_yaml(text: str) -> Any:
    """A parameter value or a parameters file as ROS 2 reads it (:class:`ParamLoader`).

    >>> load_yaml('1e-3'), load_yaml('1e308'), load_yaml('-2E+2'), load_yaml('8'), load_yaml('1.5'), load_yaml('e3')
    (0.001, 1e+308, -200.0, 8, 1.5, 'e3')
    """
    return yaml.load(text, Loader=ParamLoader)


def yaml_value(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(yaml_value(v) for v in value) + ']'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, bool):
        return 'true' if value else 'false'
    return str(value)


def read_params_file(path: Path) -> dict[str, dict[str, Any]]:
    try:
        doc = load_yaml(path.read_text())
    except OSError as exc:
        raise EnvError(f'cannot read environment file {path}: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise EnvError(f'environment file {path} is not valid YAML: {str(exc).splitlines()[0]}') from None
    if not isinstance(doc, dict):
        raise EnvError(f'environment file {path} must be a mapping of node names to ros__parameters')
    out: dict[str, dict[str, Any]] = {}
    for key, section in doc.items():
        if not isinstance(section, dict) or not isinstance(section.get('ros__parameters', {}), dict):
            raise EnvError(f'environment file {path}: section {key!r} has no ros__parameters mapping')
        out[str(key)] = dict(section.get('ros__parameters') or {})
    return out


def resolve(params_file: Path | None, overrides: dict[str, dict[str, Any]], name: str) -> Environment:
    base = node_defaults()
    from_file = read_params_file(params_file) if params_file else {}
    _check_names(base, from_file, params_file, overrides)
    common = from_file.get('/**', {})
    params: dict[str, dict[str, Any]] = {}
    explicit: dict[str, frozenset[str]] = {}
    for node in NODES:
        merged = dict(base[node])
        given = {k: v for k, v in common.items() if k in base[node]}
        given.update(from_file.get(node, {}))
        given.update(overrides.get(node, {}))
        merged.update(given)
        params[node] = merged
        explicit[node] = frozenset(given)
    map_yaml = Path(params['harmonic_field']['map_yaml'])
    if not map_yaml.is_absolute() and params_file is not None:
        map_yaml = (params_file.parent / map_yaml).resolve()
    params['harmonic_field']['map_yaml'] = str(map_yaml)
    overrides = {n: dict(v) for n, v in overrides.items()}
    overrides.setdefault('harmonic_field', {})['map_yaml'] = str(map_yaml)
    for node, values in _check_types(base, params, explicit).items():
        params[node].update(values)              # 1 for a double: the nodes get 1.0 (rclpy refuses 1)
        overrides.setdefault(node, {}).update(values)
    env = Environment(name=name, params_file=params_file, params=params, overrides=overrides, explicit=explicit)
    _check(env)
    return env


def _type_name(default: Any) -> str:
    return ('true or false' if isinstance(default, bool) else 'an integer' if isinstance(default, int) else
            'a number' if isinstance(default, float) else 'a string' if isinstance(default, str) else
            'a list' if isinstance(default, list) else type(default).__name__)


def _has_type_of(value: Any, default: Any) -> bool:
    """``value`` has the ROS parameter type of ``default`` (an integer passes for a double, as rclpy's YAML
    does not; the runner writes it as a double)."""
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(value, bool) and isinstance(default, bool)
    if isinstance(default, int):
        return isinstance(value, int)
    if isinstance(default, float):
        return isinstance(value, (int, float))
    if isinstance(default, list):               # the list parameters (goal, starts) hold numbers
        return isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                               for v in value)
    return isinstance(value, type(default))


def _check_types(base: dict[str, dict[str, Any]], params: dict[str, dict[str, Any]],
                 explicit: dict[str, frozenset[str]]) -> dict[str, dict[str, float]]:
    """Every parameter given (environment file, --params-file, -p) has its default's type: one line naming
    the node, the parameter and the value otherwise (before any node starts). Returns the integers given
    for double parameters, as floats: headless and the nodes then see the same value, and rclpy, which
    refuses an INTEGER for a DOUBLE, gets a double."""
    coerced: dict[str, dict[str, float]] = {}
    for node in NODES:
        for name in sorted(explicit[node] & base[node].keys()):    # (ROS's own parameters have no table)
            default, value = base[node][name], params[node][name]
            if not _has_type_of(value, default):
                what = _type_name(default) + (' of numbers' if isinstance(default, list) else '')
                raise EnvError(f'{node} {name} must be {what} (default {yaml_value(default)}), got {value!r}')
            if isinstance(default, float) and isinstance(value, int):
                coerced.setdefault(node, {})[name] = float(value)
    return coerced


ROS_BUILTIN = frozenset({'use_sim_time', 'start_type_description_service'})
"""Parameters every rclpy node declares itself: a parameters file may set them."""


def check_params_doc(doc: dict[str, dict], where: str, base: dict[str, dict] | None = None) -> None:
    """Refuse a node or a parameter of a parameters file (``where``) that no node of the graph has: ROS
    would ignore it without a word. A ``/**`` section's parameter must belong to some node; any other
    section must name one of :data:`NODES`, and each of its parameters one of that node's."""
    base = node_defaults() if base is None else base
    for section, values in doc.items():
        if section == '/**':
            anywhere = set().union(*(base[n] for n in NODES)) | ROS_BUILTIN
            bad = sorted(str(n) for n in values if n not in anywhere)
            if bad:
                raise EnvError(f'{where}: no node has the parameter {", ".join(map(repr, bad))} of its /** '
                               f'section (the parameters: hnav params)')
        elif section.lstrip('/') not in base:
            raise EnvError(f'{where}: unknown node {section!r} (the nodes: {", ".join(NODES)})')
        else:
            _check_param_names(base, section.lstrip('/'), values, where)


def _check_param_names(base: dict[str, dict], node: str, names, where: str) -> None:
    bad = sorted(str(n) for n in names if n not in base[node] and n not in ROS_BUILTIN)
    if bad:
        raise EnvError(f'{where}: {node} has no parameter {", ".join(map(repr, bad))} (its parameters: hnav params)')


def _check_names(base: dict[str, dict], from_file: dict[str, dict], params_file: Path | None,
                 overrides: dict[str, dict]) -> None:
    """The checks of :func:`check_params_doc` on the environment file and on every override."""
    check_params_doc(from_file, f'parameters file {params_file}', base)
    for node, values in overrides.items():
        if node not in base:
            raise EnvError(f'parameter override for unknown node {node!r} (the nodes: {", ".join(NODES)})')
        _check_param_names(base, node, values, 'parameter override')


#: (node, parameter, the other node, its parameter, refused when (node's, other's) values are, how that reads,
#: why, unit): the shared physical parameters whose disagreement voids the safety filter's guarantee or the
#: learner's times (each node has its own copy; /** sets both)
_SAFETY_PAIRS = (
    ('robot_sim', 'robot_radius', 'harmonic_field', 'robot_radius', operator.gt, 'is larger than',
     'the fields\' configuration space would let the robot touch obstacles: it crashes', 'm'),
    ('robot_sim', 'a_max', 'mixing_policy', 'a_max', operator.lt, 'is smaller than',
     'the controller would brake and turn harder than the robot can: it crashes', 'm/s^2'),
    ('robot_sim', 'dt', 'mixing_policy', 'dt', operator.ne, 'differs from',
     "the controller's one-step safety check and the learning curve's times assume the sim's step", 's'),
    ('robot_sim', 'max_steps', 'mixing_policy', 'max_steps', operator.ne, 'differs from',
     "the learning curve counts a trial that timed out as the sim's timeout", 'steps'),
)


def _check_safety_pairs(params: dict[str, dict[str, Any]]) -> None:
    """Refuse a simulated robot that is wider or accelerates less than the fields and the controller assume,
    or steps with another dt or timeout than the controller and the learner count with.

    The other way round for the first two (a larger inflation, a weaker assumed bound) is only conservative
    and stays allowed. Values that are not numbers are left to the type and range checks.
    """
    for node, name, other, other_name, refused, relation, why, unit in _SAFETY_PAIRS:
        try:
            mine, theirs = float(params[node][name]), float(params[other][other_name])
        except (TypeError, ValueError):
            continue
        if refused(mine, theirs):
            raise EnvError(f'{node} {name} {mine:g} {unit} {relation} {other} {other_name} {theirs:g} {unit}: {why}; '
                           f'set both (-p {node}:{name}:=V -p {other}:{other_name}:=V, or {name} under /** in a '
                           '--params-file)')


def _check(env: Environment) -> None:
    _check_safety_pairs(env.params)
    goal = env.params['harmonic_field']['goal']
    if len(goal) != 2 or not all(math.isfinite(float(v)) for v in goal):
        raise EnvError(f'goal must be two finite numbers x,y, got {goal!r}')
    flat = env.params['mixing_policy']['starts']
    if len(flat) % 2 or not all(math.isfinite(float(v)) for v in flat):
        raise EnvError(f'starts must be pairs of finite numbers, got {flat!r}')


def load_environment(name: str, overrides: dict[str, dict[str, Any]] | None = None) -> Environment:
    """A shipped environment by name (config/<name>.yaml)."""
    path = config_dir() / f'{name}.yaml'
    if not path.is_file():
        raise EnvError(f'unknown environment {name!r} (known: {", ".join(known_environments())})')
    return resolve(path, overrides or {}, name)


def custom_environment(map_yaml: str | Path, goal: tuple[float, float],
                       starts: list[tuple[float, float]] | None,
                       overrides: dict[str, dict[str, Any]] | None = None) -> Environment:
    """Any Nav2 map with a goal; the starts default to those given (or must be drawn by the caller)."""
    path = Path(map_yaml).resolve()
    if not path.is_file():
        raise EnvError(f'map file {map_yaml} does not exist')
    ov = {n: dict(v) for n, v in (overrides or {}).items()}
    ov.setdefault('harmonic_field', {}).update(map_yaml=str(path), goal=[float(goal[0]), float(goal[1])])
    if starts:
        ov.setdefault('mixing_policy', {})['starts'] = [float(c) for xy in starts for c in xy]
    return resolve(None, ov, path.stem)


def parse_xy(text: str, what: str) -> tuple[float, float]:
    """'X,Y' -> (x, y).

    >>> parse_xy('1.5,-2', 'goal')
    (1.5, -2.0)
    """
    parts = text.split(',')
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise EnvError(f'{what} must be X,Y (two numbers), got {text!r}') from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise EnvError(f'{what} must be finite, got {text!r}')
    return x, y


def parse_starts(text: str) -> list[tuple[float, float]]:
    """'X,Y;X,Y' -> [(x, y), ...].

    >>> parse_starts('1,2;3,4')
    [(1.0, 2.0), (3.0, 4.0)]
    """
    items = [s for s in text.split(';') if s.strip()]
    if not items:
        raise EnvError(f'--starts must be X,Y;X,Y..., got {text!r}')
    return [parse_xy(s, 'start') for s in items]


#: The primitive learner acts every control step (the paper's baseline) with lambda 0.7, unless told
#: otherwise: the harmonic learner's 2 s decisions and lambda 1 were chosen for k, not for accelerations.
PRIMITIVE_DEFAULTS = {'decision_steps': 1, 'lam': 0.7}


def learner_config(env: Environment, learner: str = 'harmonic') -> LearnerConfig:
    """The learner hyperparameters of ``env`` (node parameters ``learner.*``, defaults from LearnerConfig;
    for the primitive learner, :data:`PRIMITIVE_DEFAULTS` where the environment and overrides are silent)."""
    pp = env.params['mixing_policy']
    given = env.explicit.get('mixing_policy', frozenset())
    defaults = PRIMITIVE_DEFAULTS if learner == 'primitive' else {}
    return LearnerConfig(**{name: defaults[name] if name in defaults and f'learner.{name}' not in given
                            else pp.get(f'learner.{name}', f.default)
                            for name, f in LearnerConfig.__dataclass_fields__.items()})
