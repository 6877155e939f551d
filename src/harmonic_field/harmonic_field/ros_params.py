"""Declaring ROS parameters from one table: typed default, description, range or choices.

Shared by the three nodes (every node package depends on harmonic_field). The table is the single
place a node's parameters are defined; the README's parameter tables are printed from it
(``hnav params``), so documentation and code cannot drift apart.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Sequence

from rclpy.parameter import Parameter
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)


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

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.range is not None and not isinstance(self.default, (list, tuple)):
            lo, hi = self.range
            if isinstance(self.default, bool):
                pass
            elif isinstance(self.default, int):
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
            else:
                d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi),
                                                             step=0.0)]
        if self.choices is not None:
            d.additional_constraints = 'one of: ' + ', '.join(self.choices)
        elif self.range is not None:
            d.additional_constraints = f'in [{self.range[0]}, {self.range[1]}]'
        return d


def declare_parameters(node, specs: Sequence[ParamSpec]) -> dict[str, Any]:
    """Declare every spec on ``node`` and return ``{name: value}``.

    Raises
    ------
    ParameterError
        When a value given at start-up (params file, ``-p``) is out of range or of the wrong type.
    """
    values: dict[str, Any] = {}
    by_name = {s.name: s for s in specs}
    for spec in specs:
        default = spec.default
        if isinstance(default, list) and not default:      # an empty list has no type of its own
            default = Parameter.Type.DOUBLE_ARRAY
        try:
            param = node.declare_parameter(spec.name, default, spec.descriptor())
        except Exception as exc:  # rclpy raises several types for range and type violations
            raise ParameterError(f'{node.get_name()}: {_one_line(exc)}') from None
        value = param.value
        if isinstance(spec.default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(spec.default, list):
            value = [] if value is None else list(value)
        problem = spec.check(value)
        if problem:
            raise ParameterError(f'{node.get_name()}: {problem}')
        values[spec.name] = value

    def on_set(params) -> SetParametersResult:
        for p in params:
            spec = by_name.get(p.name)
            if spec is None:
                continue
            problem = spec.check(p.value)
            if problem:
                return SetParametersResult(successful=False, reason=problem)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    return values


def _one_line(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def markdown_table(specs: Iterable[ParamSpec]) -> str:
    """The parameters as a Markdown table (name, default, range, description)."""
    rows = ['| name | default | range | description |', '|---|---|---|---|']
    for s in specs:
        rng = (', '.join(s.choices) if s.choices else
               f'[{s.range[0]}, {s.range[1]}]' if s.range else '')
        rows.append(f'| `{s.name}` | `{s.default!r}` | {rng} | {s.description} |')
    return '\n'.join(rows)
