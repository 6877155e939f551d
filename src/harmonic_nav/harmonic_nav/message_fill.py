"""A ROS 2 message from the YAML of ``ros2 topic pub`` (``hnav topic pub``), strictly.

``ros2 topic pub`` fills messages with rosidl_runtime_py's ``set_message_fields``, which is not on PyPI;
this is the small filler in its place, driven by the messages' own type descriptions (``SLOT_TYPES``,
rosidl_parser). It takes the same YAML (flow ``"{header: {frame_id: map}, pose: {position: {x: 1.0}}}"``
or block style, ``header: auto`` and ``stamp: now`` as ros2 does) and the same type names
(``geometry_msgs/msg/PoseStamped`` or ``geometry_msgs/PoseStamped``), but it is stricter where
``set_message_fields`` converts silently: a field that does not exist, a string where a number goes (or
a number where a string goes: quote it), a bool for a number, a float for an integer, an integer out of
its type's range, an array of the wrong length: each is a :class:`ToolError` naming the field, and
nothing is published. An integer for a float field is taken (``x: 1`` is 1.0).

Only the message packages and rosidl_parser: nothing is published here (:mod:`.graph_pub` does that).
"""
from __future__ import annotations

import math
import re
import time

import yaml
from rosidl_parser.definition import (AbstractNestedType, AbstractString, AbstractWString, Array,
                                      BasicType, BoundedSequence, BoundedString, BoundedWString, NamespacedType)

from .errors import ToolError
from .graph_tools import message_class

_INT_BITS = {'int8': (8, True), 'int16': (16, True), 'int32': (32, True), 'int64': (64, True),
             'uint8': (8, False), 'uint16': (16, False), 'uint32': (32, False), 'uint64': (64, False),
             'short': (16, True), 'long': (32, True), 'long long': (64, True), 'unsigned short': (16, False),
             'unsigned long': (32, False), 'unsigned long long': (64, False), 'char': (8, False),
             'octet': (8, False)}
_FLOAT32_MAX = 3.402823466e+38
#: 1e-3 is a float in YAML 1.2 but a string to PyYAML (YAML 1.1 wants a dot): taken as the number for float fields
_EXPONENT_FLOAT = re.compile(r'[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+')


def message_type(name: str):
    """``pkg/msg/Type`` or ``pkg/Type`` (as ros2 takes them) -> (``pkg/msg/Type``, the message class).

    >>> message_type('geometry_msgs/Twist')[0]
    'geometry_msgs/msg/Twist'
    """
    parts = name.strip().split('/')
    if len(parts) == 2 and all(parts):
        parts = [parts[0], 'msg', parts[1]]
    full = '/'.join(parts)
    if len(parts) != 3 or parts[1] != 'msg' or not all(parts):
        raise ToolError(f'{name!r} is not a message type (pkg/msg/Type or pkg/Type, e.g. geometry_msgs/msg/Twist)')
    return full, message_class(full)


def parse_values(text: str | None):
    """The YAML body of ``hnav topic pub``: a mapping of field values, or None (empty: the default message)."""
    if text is None or not text.strip():
        return None
    try:
        values = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' (line {mark.line + 1}, column {mark.column + 1})' if mark is not None else ''
        what = getattr(exc, 'problem', None) or str(exc).splitlines()[0]
        raise ToolError(f'the message YAML does not parse: {what}{where}: {_short(text)}') from None
    if values is None:
        return None
    if not isinstance(values, dict):
        raise ToolError(f'the message YAML must be a mapping of fields like "{{data: 1.0}}", got {_short(text)}')
    return values


def make_message(type_name: str, text: str | None = None, now=None):
    """(``pkg/msg/Type``, a message of ``type_name`` filled from the YAML ``text``).

    ``now()`` gives the builtin_interfaces/Time for ``stamp: now`` and ``header: auto`` (default: wall time).

    >>> make_message('std_msgs/String', '{data: hello}')[1].data
    'hello'
    """
    full, cls = message_type(type_name)
    values = parse_values(text)
    msg = cls()
    if values is not None:
        fill(msg, values, now=now)
    return full, msg


def stamps_now(text: str | None) -> bool:
    """True if the YAML ``text`` asks for the current time somewhere (``stamp: now``, ``header: auto``).

    >>> stamps_now('{header: auto, pose: {}}'), stamps_now('{data: now}'), stamps_now('{data: 1}')
    (True, True, False)
    """
    def walk(v) -> bool:
        if isinstance(v, dict):
            return any(walk(x) for x in v.values())
        if isinstance(v, list):
            return any(walk(x) for x in v)
        return v in ('now', 'auto')
    return walk(parse_values(text))


def fill(msg, values: dict, now=None, path: str = ''):
    """Set the fields of ``msg`` from ``values`` ({field: value}, nested as the message is); returns ``msg``."""
    if not isinstance(values, dict):
        what = f'field {path!r}' if path else 'the message'
        raise ToolError(f'{what} is a {_type_name(msg)} message and takes a mapping of its fields, '
                        f'got {_show(values)}')
    fields = msg.get_fields_and_field_types()
    slots = dict(zip(fields, msg.SLOT_TYPES))
    for key, value in values.items():
        if key not in fields:
            raise ToolError(f'{_type_name(msg)} has no field {_join(path, key)!r} ({key!r} is not one of '
                            f'{", ".join(fields)})')
        sub = _join(path, key)
        converted = _value(slots[key], fields[key], getattr(msg, key), value, now, sub)
        try:
            setattr(msg, key, converted)
        except (AssertionError, TypeError, ValueError) as exc:    # the message's own checks, as a last word
            raise ToolError(f'field {sub!r} ({fields[key]}): {exc}') from None
    return msg


def _value(slot, type_text: str, current, value, now, path: str):
    if isinstance(slot, NamespacedType):
        return _nested(slot, current, value, now, path)
    if isinstance(slot, AbstractNestedType):
        if not isinstance(value, list):
            raise ToolError(f'field {path!r} is {type_text} and takes a list, got {_show(value)}')
        if isinstance(slot, Array) and len(value) != slot.size:
            raise ToolError(f'field {path!r} is {type_text} and takes exactly {slot.size} values, got {len(value)}')
        if isinstance(slot, BoundedSequence) and len(value) > slot.maximum_size:
            raise ToolError(f'field {path!r} is {type_text} and takes at most {slot.maximum_size} values, '
                            f'got {len(value)}')
        return [_item(slot.value_type, v, now, f'{path}[{i}]') for i, v in enumerate(value)]
    return _item(slot, value, now, path)


def _item(slot, value, now, path: str):
    if isinstance(slot, NamespacedType):
        return _nested(slot, None, value, now, path)
    if isinstance(slot, (AbstractString, AbstractWString)):
        if not isinstance(value, str):
            hint = f"; quote it: '{value}'" if isinstance(value, (int, float)) and not isinstance(value, bool) else ''
            raise ToolError(f'field {path!r} takes a string, got {_show(value)}{hint}')
        limit = slot.maximum_size if isinstance(slot, (BoundedString, BoundedWString)) else None
        if limit is not None and len(value) > limit:
            raise ToolError(f'field {path!r} takes at most {limit} characters, got {len(value)}')
        return value
    if not isinstance(slot, BasicType):
        raise ToolError(f'field {path!r}: type {slot!r} is not supported')
    t = slot.typename
    if t == 'boolean':
        if not isinstance(value, bool):
            raise ToolError(f'field {path!r} is boolean and takes true or false, got {_show(value)}')
        return value
    if t in ('float', 'double', 'long double'):
        if isinstance(value, str) and _EXPONENT_FLOAT.fullmatch(value.strip()):
            value = float(value)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ToolError(f'field {path!r} is {_msg_type(t)} and takes a number, got {_show(value)}')
        value = float(value)
        if t == 'float' and math.isfinite(value) and abs(value) > _FLOAT32_MAX:
            raise ToolError(f'field {path!r} is float32 and {value:g} is out of its range')
        return value
    if t in _INT_BITS:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ToolError(f'field {path!r} is {_msg_type(t)} and takes an integer, got {_show(value)}')
        bits, signed = _INT_BITS[t]
        lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
        if not lo <= value <= hi:
            raise ToolError(f'field {path!r} is {_msg_type(t)} and {value} is out of its range [{lo}, {hi}]')
        return bytes([value]) if t == 'octet' else value
    raise ToolError(f'field {path!r}: type {t} is not supported')


def _nested(slot: NamespacedType, current, value, now, path: str):
    full = '/'.join([*slot.namespaces, slot.name])
    cls = message_class(full)
    if full == 'builtin_interfaces/msg/Time' and value == 'now':
        return (now or _wall_now)()
    if full == 'std_msgs/msg/Header' and value == 'auto':
        return cls(stamp=(now or _wall_now)())
    msg = current if current is not None else cls()
    return fill(msg, value, now, path)


def _wall_now():
    from hnav_ros.conversions import ns_to_time
    return ns_to_time(time.time_ns())


def _msg_type(idl: str) -> str:
    return {'float': 'float32', 'double': 'float64', 'short': 'int16', 'long': 'int32', 'long long': 'int64',
            'unsigned short': 'uint16', 'unsigned long': 'uint32', 'unsigned long long': 'uint64',
            'octet': 'byte'}.get(idl, idl)


def _type_name(msg) -> str:
    mod = type(msg).__module__.split('.')
    return f'{mod[0]}/msg/{type(msg).__name__}'


def _join(path: str, key) -> str:
    return f'{path}.{key}' if path else str(key)


def _show(value) -> str:
    kind = {bool: 'a bool', int: 'an integer', float: 'a float', str: 'a string', list: 'a list',
            dict: 'a mapping', type(None): 'nothing'}.get(type(value), type(value).__name__)
    return kind if value is None else f'{_short(repr(value))} ({kind})'


def _short(text: str, n: int = 60) -> str:
    text = ' '.join(str(text).split())
    return text if len(text) <= n else text[:n - 3] + '...'
