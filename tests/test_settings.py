"""One source per setting: a node parameter that is also a field of a core's settings dataclass
(``SimParams``, ``ControllerParams``, ``LearnerConfig``, ``SessionConfig``) has one default and one set of allowed values.

Both paths are tried at the edges of the range, not only compared by their tables: the node's check
(``ParamSpec.check``, what the nodes run at start-up and on every set request) and the dataclass's own
``__post_init__`` (what the headless trainer and every core caller meet) accept the two ends and refuse
the nearest values outside, NaN and the wrong choices. The dataclasses' messages stay one line.
"""
from __future__ import annotations

import math
from dataclasses import fields

import pytest

from mixing_policy.controller import ControllerParams
from mixing_policy.learner_config import LearnerConfig, SessionConfig
from mixing_policy.params import PARAMS as POLICY_PARAMS
from robot_sim.dynamics import SimParams
from robot_sim.params import PARAMS as SIM_PARAMS


def mapped():
    """(node, spec, dataclass, field) for every node parameter that is a dataclass field."""
    out = []
    for spec in SIM_PARAMS:
        if spec.name in SimParams.__dataclass_fields__:
            out.append(('robot_sim', spec, SimParams, spec.name))
    for spec in POLICY_PARAMS:
        if spec.name.startswith('learner.'):
            out.append(('mixing_policy', spec, LearnerConfig, spec.name.removeprefix('learner.')))
        elif spec.name in SessionConfig.__dataclass_fields__:
            out.append(('mixing_policy', spec, SessionConfig, spec.name))
        elif spec.name in ControllerParams.__dataclass_fields__:
            out.append(('mixing_policy', spec, ControllerParams, spec.name))
        elif spec.name in SimParams.__dataclass_fields__:        # max_steps: the sim's timeout
            out.append(('mixing_policy', spec, SimParams, spec.name))
    return out


MAPPED = mapped()


#: the LearnerConfig counts whose product check_learner_size bounds
SIZE_COUNTS = ('n_x', 'n_y', 'n_v', 'n_k', 'dense_k', 'inversion_starts', 'inversion_iters')


def build(cls, field, value):
    extra = {'v_max': 1.0} if (cls, field, value) == (ControllerParams, 'governor', 'off') else {}
    if cls is LearnerConfig and field in SIZE_COUNTS:      # each count's range with the others at 1 (their
        extra = {f: 1 for f in SIZE_COUNTS if f != field}  # product is a cross-field rule too)
    return cls(**{field: value, **extra})      # governor 'off' needs a speed cap (a cross-field rule)


def test_every_setting_is_a_node_parameter():
    covered = {(cls, field) for _, _, cls, field in MAPPED}
    not_nodes = {cls.__name__: {f.name for f in fields(cls)} - {f for c, f in covered if c is cls}
                 for cls in (SimParams, ControllerParams, LearnerConfig, SessionConfig)}
    # the start-speed bound is the trainer's, the safety filter is always on in the nodes
    assert not_nodes == {'SimParams': {'v_max_start'}, 'ControllerParams': {'safety_filter'}, 'LearnerConfig': set(),
                        'SessionConfig': set()}


@pytest.mark.parametrize('node,spec,cls,field', MAPPED, ids=[f'{n}.{s.name}' for n, s, _, _ in MAPPED])
def test_node_parameter_and_dataclass_field_agree(node, spec, cls, field):
    default = cls.__dataclass_fields__[field].default
    assert spec.default == default and type(spec.default) is type(default), (spec.default, default)
    if spec.choices:
        good = list(spec.choices)
        bad = ['', 'nonsense', spec.choices[0].upper() + '_']
    else:
        assert spec.range is not None, f'{node}.{spec.name} has no range'
        lo, hi = spec.range
        good = [lo, hi, spec.default]
        if isinstance(default, int):
            bad = [lo - 1, hi + 1]
        else:
            bad = [math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf), math.nan]
    for value in good:
        assert spec.check(value) is None, (spec.name, value)
        build(cls, field, value)
    for value in bad:
        assert spec.check(value), (spec.name, value)
        with pytest.raises(ValueError, match=rf'^{cls.__name__}\.{field} = .* allowed: ') as err:
            build(cls, field, value)
        assert '\n' not in str(err.value)


@pytest.mark.parametrize('cls,field,bad', [
    (SimParams, 'dt', 0.0), (SimParams, 'dt', 1.5), (SimParams, 'dt', float('nan')), (SimParams, 'a_max', 0.0),
    (SimParams, 'a_max', -1.0), (SimParams, 'v_max_start', -0.1), (SimParams, 'robot_radius', -0.01),
    (SimParams, 'goal_radius', 0.0), (SimParams, 'max_steps', 0), (SimParams, 'max_steps', 2.5),
    (SimParams, 'max_steps', True), (SimParams, 'dt', 'fast'), (SimParams, 'v_max_start', math.inf),
    (ControllerParams, 'v_max', -0.5), (ControllerParams, 'v_max', float('inf')),
    (ControllerParams, 'lat_fraction', 0.0), (ControllerParams, 'lat_fraction', 1.5),
    (ControllerParams, 'feedforward', -0.1), (ControllerParams, 'feedforward', 2.5),
    (ControllerParams, 'feedforward', float('nan')), (ControllerParams, 'turn_brake_tries', 0),
    (ControllerParams, 'turn_brake_tries', 2.5), (ControllerParams, 'turn_brake_tries', True),
    (ControllerParams, 'lookahead_points', 3), (ControllerParams, 'lookahead_points', 2.5),
    (ControllerParams, 'a_max', -1.0), (ControllerParams, 'kp', 0.0), (ControllerParams, 'brake_fraction', 0.0),
    (ControllerParams, 'brake_fraction', 1.2), (ControllerParams, 'margin', -0.1), (ControllerParams, 'governor', 'on'),
    (ControllerParams, 'dt', 0.0), (ControllerParams, 'kp', float('inf')), (ControllerParams, 'v_max', True),
    (ControllerParams, 'safety_filter', 1),
    (LearnerConfig, 'n_x', 0), (LearnerConfig, 'n_k', 0), (LearnerConfig, 'decision_steps', 0),
    (LearnerConfig, 'dense_k', 0), (LearnerConfig, 'alpha', 0.0), (LearnerConfig, 'alpha', 1.5),
    (LearnerConfig, 'lam', 1.5), (LearnerConfig, 'lam', -0.1), (LearnerConfig, 'gamma', 1.1),
    (LearnerConfig, 'width', 0.0), (LearnerConfig, 'epsilon_start', 2.0), (LearnerConfig, 'n_v', 2.0),
    (LearnerConfig, 'inversion_iters', True), (LearnerConfig, 'crash_penalty', 'high'),
    (SessionConfig, 'trials', 0), (SessionConfig, 'eval_every', 0), (SessionConfig, 'seed', -1),
    (SessionConfig, 'seed', 2**31), (SessionConfig, 'trials', 2.5),
], ids=lambda v: v.__name__ if isinstance(v, type) else repr(v))
def test_dataclasses_refuse_bad_values_in_one_line(cls, field, bad):
    with pytest.raises(ValueError, match=rf'^{cls.__name__}\.{field} = .* allowed: ') as err:
        cls(**{field: bad})
    assert '\n' not in str(err.value)


@pytest.mark.parametrize('budget_gb,side_by_side', [(None, True), (0.0, False)])
def test_the_headless_world_solves_side_by_side_within_the_field_nodes_budget(budget_gb, side_by_side):
    """harmonic_field:parallel_solve_gb reaches compute_fields headless as it does in the node."""
    from harmonic_nav.envs import load_environment
    from harmonic_nav.headless import build_world
    over = {} if budget_gb is None else {'harmonic_field': {'parallel_solve_gb': budget_gb}}
    memory = build_world(load_environment('two_room', over)).fields.stats['memory']
    assert memory['parallel'] is side_by_side
    assert memory['parallel_bytes'] == (1e9 if budget_gb is None else budget_gb * 1e9)

