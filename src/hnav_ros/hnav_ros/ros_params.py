"""Declaring ROS parameters from one table (``params.ParamSpec``): descriptors, start-up and set checks.

Shared by the three nodes (every node package depends on harmonic_field). The table is the single
place a node's parameters are defined; the README's parameter tables are printed from it
(``hnav params``), so documentation and code cannot drift apart.
"""
from __future__ import annotations

from typing import Any, Callable, Sequence

from rclpy.parameter import Parameter
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)


from .params import ParameterError, ParamSpec, markdown_table  # noqa: F401  (re-exported)


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    d = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.range is not None and not isinstance(spec.default, (list, tuple)):
        lo, hi = spec.range
        if isinstance(spec.default, bool):
            pass
        elif isinstance(spec.default, int):
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi),
                                                         step=0.0)]
    if spec.choices is not None:
        d.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    elif spec.range is not None:
        d.additional_constraints = f'in [{spec.range[0]}, {spec.range[1]}]'
    return d


def declare_parameters(node, specs: Sequence[ParamSpec], *, live: frozenset[str] = frozenset(),
                       on_live: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Declare every spec on ``node`` and return ``{name: value}``.

    A set request is checked against the spec (refused with the reason). The node reads its parameters
    when it starts, so a request for one not in ``live`` is refused too, saying so: "Set parameter
    successful" for a value nothing would read was a silent no-op. Accepted ``live`` values replace theirs
    in the returned dict, then go to ``on_live({name: value})``, which applies them.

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
            param = node.declare_parameter(spec.name, default, descriptor(spec))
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
        changed = {}
        for p in params:
            spec = by_name.get(p.name)
            if spec is None:
                continue
            problem = spec.check(p.value)
            if problem:
                return SetParametersResult(successful=False, reason=problem)
            if p.name not in live and p.value != values.get(p.name):
                return SetParametersResult(successful=False, reason=(
                    f'{p.name} is read when {node.get_name()} starts, a change now would not take effect: give it '
                    f'at start-up (-p {node.get_name()}:{p.name}:=VALUE or a --params-file)'
                    + (f'; while it runs only {", ".join(sorted(live))} can change' if live else '')))
            if p.name in live:
                changed[p.name] = float(p.value) if isinstance(spec.default, float) else p.value
        values.update(changed)          # the node's dict of values: on_live reads them there too
        if changed and on_live is not None:
            on_live(changed)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    return values


def _one_line(exc: Exception) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
