"""Node parameters as data: typed default, description, range or choices (ROS-free).

The table of each node lives in its package's ``params`` module, importable without rclpy, so the
headless trainer, ``hnav params`` and the README tables read the same defaults the nodes declare
(``ros_params.declare_parameters`` turns a table into ROS parameters with descriptors).

One source per setting. A node parameter that is also a field of a core's settings dataclass
(``SimParams``, ``ControllerParams``, ``LearnerConfig``, ``SessionConfig``) is declared once, on the
field, with :func:`setting` (its default and its allowed values); the dataclass checks itself by it
(:func:`check_settings`) and the node table takes the default, range and choices from it
(:meth:`ParamSpec.of`), so a value the node refuses is refused by the dataclass too, and the other way
round.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any, Callable, Iterable

import numpy as np

_SETTING = 'hnav_ros.setting'
"""Key of a dataclass field's metadata that holds its :class:`Allowed`."""


def check_real(owner: str, name: str, value: Any, ok: Callable[[float], bool], allowed: str) -> None:
    """Raise a one-line ValueError unless ``value`` is a finite real number (not a bool) with ``ok(value)``.

    >>> check_real('clip', 'a_max', 0.0, lambda v: v > 0, 'a_max > 0')
    Traceback (most recent call last):
        ...
    ValueError: clip.a_max = 0.0 is out of range; allowed: a_max > 0
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) \
            or not ok(value):
        raise ValueError(f'{owner}.{name} = {value!r} is out of range; allowed: {allowed}')


@dataclass(frozen=True)
class Allowed:
    """The values one setting allows.

    ``kind`` is the default's type: ``'bool'``, ``'int'`` (an integer, not a bool), ``'real'`` (a finite
    number, not a bool) or ``'str'``. ``range`` is the closed interval ``[lo, hi]`` (``hi`` may be
    ``math.inf``: no upper bound); ``choices`` the allowed values; ``hint`` is added to the message.
    """

    kind: str
    range: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None
    hint: str = ''

    def admits(self, value: Any) -> bool:
        if self.kind == 'bool':
            return isinstance(value, (bool, np.bool_))
        if self.choices is not None:
            return value in self.choices
        if self.kind in ('int', 'real'):
            if isinstance(value, bool) or not isinstance(
                    value, numbers.Integral if self.kind == 'int' else numbers.Real) or not math.isfinite(value):
                return False
            return self.range is None or self.range[0] <= value <= self.range[1]
        return isinstance(value, str)

    def text(self, name: str) -> str:
        """What is allowed, as the messages say it: ``0.0001 <= dt <= 1.0``, ``one of ('a', 'b')``."""
        if self.kind == 'bool':
            return 'True or False'
        if self.choices is not None:
            return f'one of {self.choices}'
        if self.range is None:
            return f'a {"integer" if self.kind == "int" else "finite number"}{self.hint}'
        lo, hi = self.range
        bounds = f'{name} >= {lo}' if hi == math.inf else f'{lo} <= {name} <= {hi}'
        return ('integer ' if self.kind == 'int' else '') + bounds + self.hint


def setting(default: Any, *, range: tuple[float, float] | None = None, choices: tuple[str, ...] | None = None,
            hint: str = '') -> Any:
    """A dataclass field with its default and allowed values, the one place they are written.

    >>> from dataclasses import dataclass
    >>> @dataclass(frozen=True)
    ... class Demo:
    ...     dt: float = setting(0.1, range=(1e-4, 1.0))
    ...     def __post_init__(self):
    ...         check_settings(self)
    >>> Demo(dt=2.0)
    Traceback (most recent call last):
        ...
    ValueError: Demo.dt = 2.0 is out of range; allowed: 0.0001 <= dt <= 1.0
    >>> ParamSpec.of(Demo, 'dt', 'Step (s).')
    ParamSpec(name='dt', default=0.1, description='Step (s).', range=(0.0001, 1.0), choices=None, read_only=False)
    """
    kind = ('bool' if isinstance(default, bool) else 'int' if isinstance(default, numbers.Integral)
            else 'real' if isinstance(default, numbers.Real) else 'str')
    allowed = Allowed(kind, None if range is None else tuple(range), None if choices is None else tuple(choices),
                      hint)
    if not allowed.admits(default):
        raise ValueError(f'default {default!r} is outside its own range: {allowed.text("value")}')
    return dataclasses.field(default=default, metadata={_SETTING: allowed})


def setting_of(owner: type, name: str) -> Any:
    """A field with the same default and allowed values as ``owner``'s setting ``name`` (a value two
    cores must agree on, such as the simulator's ``dt``, is written once)."""
    f = owner.__dataclass_fields__[name]
    return dataclasses.field(default=f.default, metadata=f.metadata)


def allowed_values(owner: type, name: str) -> Allowed | None:
    """The :class:`Allowed` of ``owner``'s field ``name``, or None if it is not a :func:`setting`."""
    return owner.__dataclass_fields__[name].metadata.get(_SETTING)


def check_settings(obj: Any) -> None:
    """Raise a one-line ValueError (``Owner.name = value is out of range; allowed: ...``) for the first
    field of the dataclass ``obj`` whose value its :func:`setting` does not allow."""
    owner = type(obj).__name__
    for f in dataclasses.fields(obj):
        allowed = f.metadata.get(_SETTING)
        if allowed is not None:
            value = getattr(obj, f.name)
            if not allowed.admits(value):
                raise ValueError(f'{owner}.{f.name} = {value!r} is out of range; allowed: {allowed.text(f.name)}')


class ParameterError(ValueError):
    """An invalid parameter value (at start-up or in a set request)."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, typed default, description, and an optional range or set of choices."""

    name: str
    default: Any
    description: str
    range: tuple[float, float] | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False

    @classmethod
    def of(cls, owner: type, field: str, description: str, *, name: str | None = None,
           read_only: bool = False) -> 'ParamSpec':
        """The node parameter of the dataclass setting ``owner.field`` (named ``name``, default ``field``):
        default, range and choices are the field's, only the description is the node's."""
        allowed = allowed_values(owner, field)
        if allowed is None:
            raise ValueError(f'{owner.__name__}.{field} is not declared with setting()')
        if allowed.range is not None and not all(math.isfinite(b) for b in allowed.range):
            raise ValueError(f'{owner.__name__}.{field}: a node parameter needs a finite range')
        return cls(name or field, owner.__dataclass_fields__[field].default, description, range=allowed.range,
                   choices=allowed.choices, read_only=read_only)

    def check(self, value: Any) -> str | None:
        """Return why ``value`` is not acceptable, or None when it is."""
        if self.range is not None:
            lo, hi = self.range
            values = value if isinstance(value, (list, tuple)) else [value]
            for v in values:
                if not (lo <= v <= hi):  # also refuses NaN
                    return f'parameter {self.name!r} = {value!r} is outside [{lo}, {hi}]'
        if self.choices is not None and value not in self.choices:
            return f'parameter {self.name!r} = {value!r} is not one of {", ".join(self.choices)}'
        return None


def default_of(specs: Iterable[ParamSpec], name: str) -> Any:
    """The default of the parameter ``name`` in a node's table (KeyError if it has none).

    >>> default_of([AUTOSTART], 'autostart')
    True
    """
    for s in specs:
        if s.name == name:
            return s.default
    raise KeyError(name)


def markdown_table(specs: Iterable[ParamSpec]) -> str:
    """The parameters as a Markdown table (name, default, range, description)."""
    rows = ['| name | default | range | description |', '|---|---|---|---|']
    for s in specs:
        rng = (', '.join(s.choices) if s.choices else
               f'[{s.range[0]}, {s.range[1]}]' if s.range else '')
        rows.append(f'| `{s.name}` | `{s.default!r}` | {rng} | {s.description} |')
    return '\n'.join(rows)


AUTOSTART = ParamSpec('autostart', True, 'Configure and activate at start-up (false: wait for a lifecycle manager).')
