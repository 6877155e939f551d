"""The trial report: one finished trial as the policy node publishes it, and its codec to and from
``diagnostic_msgs/DiagnosticStatus`` (no rclpy.init needed).

A report travels on /diagnostics as a status named ``mixing_policy/trial`` whose message is the
outcome and whose level is OK for a goal and WARN otherwise. Its values are plain strings that
``ros2 topic echo /diagnostics`` shows as they are: text as text (``kind``, ``outcome``), numbers as
JSON numbers (``steps: '212'``, ``end_time: '21.2'``), and a field without a value is left out (a
crash has no ``time_to_goal``). The keys:

================  =========================================================================
``index``         the trial's place in the session (stable across restarts)
``kind``          ``fixed`` (eval mode), ``dirichlet`` / ``neumann`` (baselines), ``eval``, ``learn``
``outcome``       ``goal``, ``crash`` or ``timeout``
``steps``         control steps of the trial
``start_x/_y``    its start position (m, map frame)
``end_x/_y``      where it ended
``end_speed``     the robot's speed there (m/s)
``end_time``      sim time at its end (s)
``time_to_goal``  its duration (s) when it reached the goal
``k``             the policy node's fixed k (parameter ``k``)
``robot``         the robot that ran it (several robots only)
``trial``         learning trials finished when it was reported (learning only, as the four below)
``epsilon``       the exploration rate at that point
``crashes``       crashes during learning so far
``eval_points``   greedy evaluations so far
``last_eval``     the mean time to goal of the last greedy evaluation (s)
``pure_mean``     baselines: the pure policy's mean time to goal, once every star has run
``pure_dirichlet`` learning: pure Dirichlet's mean time to goal, once known (so is ``pure_neumann``):
                  a resumed run, which runs no baseline, still draws both lines
``traced``        rows of /mixing/trace the policy published for this trial before this report
================  =========================================================================
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

#: the status name of a trial report on /diagnostics
TRIAL_STATUS = 'mixing_policy/trial'
#: the status name of the policy's session: message 'done' (value trials) or 'failed' (value reason)
SESSION_STATUS = 'mixing_policy/session'
HARDWARE_ID = 'mixing_policy'


@dataclass(frozen=True)
class TrialReport:
    """One finished trial (see the module docstring for the meaning of each field)."""

    index: int
    kind: str
    outcome: str
    steps: int
    start: tuple[float, float] | None = None
    end: tuple[float, float] | None = None
    end_time: float | None = None
    time_to_goal: float | None = None
    k: float | None = None
    robot: int | None = None
    trial: int | None = None
    epsilon: float | None = None
    crashes: int | None = None
    eval_points: int | None = None
    last_eval: float | None = None
    pure_mean: float | None = None
    traced: int | None = None
    pure_dirichlet: float | None = None
    pure_neumann: float | None = None
    end_speed: float | None = None

    def as_dict(self) -> dict:
        """The fields as a plain dict, coordinates as [x, y] lists (None where absent)."""
        d = asdict(self)
        for key in ('start', 'end'):
            d[key] = None if d[key] is None else [float(d[key][0]), float(d[key][1])]
        return d


#: fields that are text; the others are numbers (PAIRS: two numbers under <name>_x and <name>_y)
TEXT = ('kind', 'outcome')
INTS = ('index', 'steps', 'robot', 'trial', 'crashes', 'eval_points', 'traced')
PAIRS = ('start', 'end')
REQUIRED = ('index', 'kind', 'outcome', 'steps')


class TrialReportError(ValueError):
    """A status that is not a well-formed trial report (the message names the key and the value)."""


def _number(value) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TrialReportError(f'expected a number, got {value!r}')
    return json.dumps(value)     # ints as ints, floats as Python's shortest repr (NaN, Infinity)


def to_status(report: TrialReport) -> DiagnosticStatus:
    """The /diagnostics status of ``report``; :func:`from_status` gives ``report`` back."""
    values = []
    for f in fields(TrialReport):
        v = getattr(report, f.name)
        if v is None:
            continue
        if f.name in TEXT:
            values.append((f.name, str(v)))
        elif f.name in PAIRS:
            values += [(f'{f.name}_x', _number(float(v[0]))), (f'{f.name}_y', _number(float(v[1])))]
        else:
            values.append((f.name, _number(int(v) if f.name in INTS else float(v))))
    level = DiagnosticStatus.OK if report.outcome == 'goal' else DiagnosticStatus.WARN
    return DiagnosticStatus(level=level, name=TRIAL_STATUS, message=report.outcome, hardware_id=HARDWARE_ID,
                            values=[KeyValue(key=k, value=v) for k, v in values])


def session_status(message: str, level=DiagnosticStatus.OK, **values) -> DiagnosticStatus:
    """The policy's ``mixing_policy/session`` status with ``values`` as text."""
    return DiagnosticStatus(level=level, name=SESSION_STATUS, message=message, hardware_id=HARDWARE_ID,
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


def _parse(key: str, text: str, integer: bool):
    try:
        v = json.loads(text)
    except ValueError:
        raise TrialReportError(f'trial report: {key} = {text!r} is not a number') from None
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
        raise TrialReportError(f'trial report: {key} = {text!r} is not {"an integer" if integer else "a number"}')
    return v if integer else float(v)


def from_status(status: DiagnosticStatus) -> TrialReport:
    """The report in a ``mixing_policy/trial`` status; :class:`TrialReportError` if it is not one.

    Keys other than the report's are ignored; a missing optional key is None.
    """
    if status.name != TRIAL_STATUS:
        raise TrialReportError(f'status {status.name!r} is not a trial report ({TRIAL_STATUS})')
    v = {kv.key: kv.value for kv in status.values}
    missing = [k for k in REQUIRED if k not in v]
    if missing:
        raise TrialReportError(f'trial report without {", ".join(missing)}: {v}')
    out = {}
    for f in fields(TrialReport):
        name = f.name
        if name in TEXT:
            out[name] = v[name]
        elif name in PAIRS:
            xy = [_parse(f'{name}_{c}', v[f'{name}_{c}'], False) if f'{name}_{c}' in v else None for c in 'xy']
            if (xy[0] is None) != (xy[1] is None):
                raise TrialReportError(f'trial report: {name}_x and {name}_y come together, got {xy}')
            out[name] = None if xy[0] is None else (xy[0], xy[1])
        elif name in v:
            out[name] = _parse(name, v[name], name in INTS)
    if out['index'] is None or out['steps'] is None:
        raise TrialReportError(f'trial report: index and steps must be numbers, got {v}')
    if out['index'] < 0 or out['steps'] < 0:
        raise TrialReportError(f'trial report: index and steps must be >= 0, got {out["index"]}, {out["steps"]}')
    return TrialReport(**out)

