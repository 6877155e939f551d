"""The primitive-acceleration Q-learner: action set, greedy choice, update, crash accounting."""
import math

import numpy as np
import pytest
import torch
from harmonic_nav.envs import load_environment
from harmonic_nav.headless import build_session, build_world, run_session
from mixing_policy.learner import PRIMITIVE_DIRECTIONS, LearnerConfig, PrimitiveLearner
from mixing_policy.session import SessionConfig


@pytest.fixture(autouse=True)
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_action_set_is_zero_and_eight_compass_directions():
    assert PRIMITIVE_DIRECTIONS.shape == (9, 2)
    assert np.array_equal(PRIMITIVE_DIRECTIONS[0], [0.0, 0.0])
    norms = np.linalg.norm(PRIMITIVE_DIRECTIONS[1:], axis=1)
    np.testing.assert_allclose(norms, 1.0, atol=1e-15)
    angles = np.sort(np.mod(np.arctan2(PRIMITIVE_DIRECTIONS[1:, 1], PRIMITIVE_DIRECTIONS[1:, 0]), 2 * math.pi))
    np.testing.assert_allclose(np.diff(angles), math.pi / 4, atol=1e-12)
    np.testing.assert_allclose(PrimitiveLearner.acceleration(3, 2.0), 2.0 * PRIMITIVE_DIRECTIONS[3])


def learner(**kw):
    return PrimitiveLearner(LearnerConfig(decision_steps=1, **kw), (0.0, 0.0, 10.0, 5.0), 1.0)


def test_greedy_is_the_argmax_and_batch_agrees():
    lr = learner()
    rng = np.random.default_rng(0)
    with torch.no_grad():
        lr.net.weight.copy_(torch.as_tensor(rng.normal(size=lr.net.weight.shape)))
    states = np.column_stack([rng.uniform(0, 10, 50), rng.uniform(0, 5, 50), rng.uniform(-1, 1, 50),
                              rng.uniform(-1, 1, 50)])
    for st in states:
        a, q = lr.greedy(st[:2], st[2:])
        values = lr.action_values(st[:2], st[2:])
        assert a == int(np.argmax(values)) and q == pytest.approx(values.max())
    np.testing.assert_array_equal(lr.greedy_batch(states), [lr.greedy(s[:2], s[2:])[0] for s in states])


def test_update_moves_only_the_taken_action_towards_its_return():
    lr = learner(alpha=0.5)
    pos, vel = (5.0, 2.5), (0.0, 0.0)
    before = lr.action_values(pos, vel)
    errors = []
    for _ in range(5):
        lr.update(pos, vel, 4, -1.0, 1.0, None, True)
        errors.append(lr.action_values(pos, vel)[4] + 1.0)
    np.testing.assert_allclose(np.array(errors[1:]) / np.array(errors[:-1]), 0.5, rtol=1e-9)
    after = lr.action_values(pos, vel)
    np.testing.assert_array_equal(np.delete(after, 4), np.delete(before, 4))


def test_primitive_session_uses_raw_accelerations_and_counts_crashes():
    world = build_world(load_environment('two_room'))
    session = build_session(world, SessionConfig(trials=40, eval_every=40, seed=0),
                            LearnerConfig(decision_steps=1), learner='primitive')
    a_max = world.controller_params.a_max
    seen = {'learn_accels': set()}
    original_act = session.act

    def act(pos, vel, lane=0):          # the Schedule protocol: the driver names the robot
        acc, k = original_act(pos, vel, lane=lane)
        if session.current.kind == 'learn':
            seen['learn_accels'].add(round(float(np.hypot(*acc)), 12))
            assert math.isnan(k)
        return acc, k

    session.act = act
    run_session(world, session)
    res = session.results()
    assert res['learner'] == 'primitive'
    assert seen['learn_accels'] <= {0.0, round(a_max, 12)}
    learn = [r for r in session.records if r['kind'] == 'learn']
    assert len(learn) == 40 and [r['index'] for r in learn] == list(range(40))
    crashes = sum(r['outcome'] == 'crash' for r in learn)
    assert res['crashes_during_learning'] == crashes > 0, 'raw accelerations crash, and every crash is counted'
    # the pure baselines still run the harmonic controllers
    assert all(r['outcome'] == 'goal' for r in session.baselines['dirichlet'])
    with pytest.raises(ValueError, match='primitive'):
        session.k_map()


def test_unknown_learner_is_refused():
    world = build_world(load_environment('two_room'))
    with pytest.raises(ValueError, match='unknown learner'):
        build_session(world, SessionConfig(trials=1), learner='tabular')
