"""Managed nodes: the runner's transitions, and the policy's checkpoint on deactivate / reload on activate."""
import io
import time

import pytest
import torch
from harmonic_nav.envs import load_environment
from harmonic_nav.errors import RunnerError
from harmonic_nav.runner import start_graph
from harmonic_nav.training import train
from lifecycle_msgs.msg import Transition
from mixing_policy.session import SessionConfig

pytestmark = pytest.mark.ros
POLICY = 'mixing_policy'


def learn_args(ckpt, trials=10, eval_every=5, seed=2):
    return ['-p', 'mixing_policy:mode:=learn', '-p', f'mixing_policy:trials:={trials}',
            '-p', f'mixing_policy:eval_every:={eval_every}', '-p', f'mixing_policy:seed:={seed}',
            '-p', f'mixing_policy:checkpoint:={ckpt}']


def test_runner_configures_and_activates_every_node_and_brings_them_down(domain_id):
    env = load_environment('two_room')
    graph = start_graph(env, ['-p', 'mixing_policy:mode:=idle'], domain_id=domain_id)
    try:
        assert graph.managed == ['harmonic_field', 'robot_sim', POLICY]
        assert [graph.state(n) for n in graph.managed] == ['active'] * 3
        graph.bring_down()
        assert [graph.state(n) for n in graph.managed] == ['unconfigured'] * 3
        graph.bring_up()                                  # and up again: configure after cleanup works
        assert [graph.state(n) for n in graph.managed] == ['active'] * 3
    finally:
        graph.shutdown()


def test_deactivate_saves_the_checkpoint_and_activate_resumes_from_it(tmp_path, domain_id):
    """Pause a learning policy between trials: nothing is driven while inactive; the curve is unchanged."""
    env = load_environment('two_room')
    ckpt = tmp_path / 'checkpoint.pt'
    graph = start_graph(env, learn_args(ckpt), domain_id=domain_id)
    try:
        col = graph.collector
        assert graph.spin_until(lambda: sum(t.get('kind') == 'learn' for t in col.trials) >= 3, 120)
        graph.transition(POLICY, Transition.TRANSITION_DEACTIVATE)
        assert graph.state(POLICY) == 'inactive'
        saved = torch.load(ckpt, weights_only=False)
        n_at_pause = len(col.trials)
        assert 3 <= saved['learn_done'] <= 10
        graph.spin_until(lambda: False, 1.5)               # inactive: no trial starts, none ends
        assert len(col.trials) <= n_at_pause + 1           # at most the trial that was running is reported
        assert torch.load(ckpt, weights_only=False)['learn_done'] == saved['learn_done']
        graph.transition(POLICY, Transition.TRANSITION_ACTIVATE)
        assert graph.spin_until(lambda: col.done or bool(col.failed), 300) and not col.failed
    finally:
        graph.shutdown()
    final = torch.load(ckpt, weights_only=False)
    train(env, tmp_path / 'ref', SessionConfig(trials=10, eval_every=5, seed=2), headless=True, quiet=True,
                k_map=False)
    learn = [r['index'] for r in final['records'] if r['kind'] == 'learn']
    assert learn == list(range(10)), 'no learning trial lost or counted twice'
    assert [r for r in final['records'] if r['kind'] == 'learn'] == \
        [r for r in torch.load(tmp_path / 'ref' / 'checkpoint.pt', weights_only=False)['records']
         if r['kind'] == 'learn'], 'a pause must not change what is learned'


def test_a_failed_configure_is_a_one_line_runner_error(tmp_path, domain_id):
    env = load_environment('two_room').with_overrides('harmonic_field', map_yaml=str(tmp_path / 'missing.yaml'))
    t0 = time.monotonic()
    with pytest.raises(RunnerError, match='harmonic_field: configure failed.*does not exist') as info:
        start_graph(env, ['-p', 'mixing_policy:mode:=idle'], domain_id=domain_id)
    assert '\n' not in str(info.value) and time.monotonic() - t0 < 60


def test_a_trial_is_reported_only_once_the_checkpoint_that_holds_it_is_on_disk(tmp_path, domain_id):
    """The policy writes its checkpoints in a thread: the reports wait for them, so that a report never
    names a trial that a kill at that moment would lose (checked after every message the runner takes)."""
    env = load_environment('two_room')
    ckpt = tmp_path / 'checkpoint.pt'
    graph = start_graph(env, learn_args(ckpt, trials=8, eval_every=4), domain_id=domain_id)
    col, seen = graph.collector, []

    def check():
        if len(col.trials) > len(seen):
            on_disk = len(torch.load(ckpt, weights_only=False)['records']) if ckpt.exists() else 0
            seen.append((max(t['index'] for t in col.trials) + 1, on_disk))
        return col.done
    try:
        assert graph.spin_until(check, 120)
    finally:
        graph.shutdown()
    assert len(seen) >= 5 and all(reported <= on_disk for reported, on_disk in seen), seen
    assert len(torch.load(ckpt, weights_only=False)['records']) == len(col.trials) == max(r for r, _ in seen)


def test_deactivate_after_the_last_trial_succeeds_and_keeps_the_final_checkpoint(tmp_path, domain_id):
    """Between trials deactivate writes a checkpoint of its own (the soak's shutdown found it failing)."""
    env = load_environment('two_room')
    ckpt = tmp_path / 'checkpoint.pt'
    graph = start_graph(env, learn_args(ckpt, trials=2, eval_every=2), domain_id=domain_id)
    try:
        assert graph.spin_until(lambda: graph.collector.done, 120)
        final = ckpt.read_bytes()
        graph.transition(POLICY, Transition.TRANSITION_DEACTIVATE)     # a failure is a RunnerError
        assert graph.state(POLICY) == 'inactive'
        n = len(graph.collector.trials)
        assert len(torch.load(ckpt, weights_only=False)['records']) == n
        assert torch.load(ckpt, weights_only=False)['records'] == torch.load(io.BytesIO(final), weights_only=False)['records']
    finally:
        graph.shutdown()


def test_a_lost_answer_to_a_transition_request_is_found_in_the_nodes_state(domain_id, monkeypatch):
    """A node can carry out a transition and lose its answer (its writer of the answer not yet matched:
    'failed to send response (timeout)'); the runner sees the new state and goes on."""
    from harmonic_nav import runner
    from rclpy.task import Future
    monkeypatch.setattr(runner, 'STATE_CHECK_S', 0.5)
    env = load_environment('two_room')
    graph = start_graph(env, ['-p', 'mixing_policy:mode:=idle'], domain_id=domain_id)
    try:
        policy = next(n for n in graph.nodes if n.get_name() == POLICY)
        client = graph._client(POLICY, 'change_state')
        lost = []

        def carried_out_answer_lost(request):
            lost.append(policy.trigger_deactivate())
            return Future()                                 # never done
        monkeypatch.setattr(client, 'call_async', carried_out_answer_lost)
        t0 = time.monotonic()
        graph.transition(POLICY, Transition.TRANSITION_DEACTIVATE, timeout=30)
        assert lost and time.monotonic() - t0 < 10 and graph.state(POLICY) == 'inactive'
        monkeypatch.undo()
        graph.transition(POLICY, Transition.TRANSITION_ACTIVATE)
        assert graph.state(POLICY) == 'active'
    finally:
        graph.shutdown()
