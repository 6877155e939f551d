"""Node parameters as data: typed default, description, range or choices (ROS-free).

The table of each node lives in its package's ``params`` module, importable without rclpy, so the
headless trainer, ``hnav params`` and the README tables read the same defaults the nodes declare
(``ros_params.declare_parameters`` turns a table into ROS parameters with descriptors).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable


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


def markdown_table(specs: Iterable[ParamSpec]) -> str:
    """The parameters as a Markdown table (name, default, range, description)."""
    rows = ['| name | default | range | description |', '|---|---|---|---|']
    for s in specs:
        rng = (', '.join(s.choices) if s.choices else
               f'[{s.range[0]}, {s.range[1]}]' if s.range else '')
        rows.append(f'| `{s.name}` | `{s.default!r}` | {rng} | {s.description} |')
    return '\n'.join(rows)


AUTOSTART = ParamSpec('autostart', True, 'Configure and activate at start-up (false: wait for a lifecycle manager).')
