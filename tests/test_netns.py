"""The graph split over two machines (issue 15, deliverable 5), as two Linux network namespaces.

The test makes two new network namespaces joined by a veth pair on a subnet of their own (both ends are
created inside the namespaces: the host's interfaces and routes are never touched, and nothing can leave
the pair), and removes them afterwards, even when the test fails. In one namespace ``hnav run --nodes
field,policy`` learns; in the other ``hnav up --nodes sim`` keeps two robots' sims up: the README's two
commands, with the README's DDS settings. The run's records must equal those of the same run on one host
(through ROS, and headless), and the lockstep traffic must have crossed the veth: at least one packet each
way and one serialized /odom of bytes per simulated step. Fast DDS's shared-memory transport is left out
(``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``), so that nothing could bypass the veth and no /dev/shm segment is
made. Needs root and iproute2; skipped otherwise.
"""
from __future__ import annotations

import contextlib
import itertools
import json
import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
from conftest import HNAV, hnav
from harmonic_nav.runner import stop_process

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
IP = shutil.which('ip') or '/usr/sbin/ip'
SUBNET = '10.77.15'                 # private (RFC 1918); it exists only inside the two namespaces
ROBOTS = ['--env', 'two_room', '--robots', '2']
RUN = ['--trials', '12', '--eval-every', '4', '--seed', '0', '--no-figures', '--no-k-map']
_names = itertools.count()


@dataclass(frozen=True)
class Pair:
    """Two network namespaces and the veth ends in them: ``a`` (10.77.15.1) and ``b`` (10.77.15.2)."""

    ns_a: str
    ns_b: str
    if_a: str
    if_b: str
    addr_a: str = f'{SUBNET}.1'
    addr_b: str = f'{SUBNET}.2'

    def counters(self) -> dict:
        """The veth end in ``ns_a``: {'rx': {'packets': .., 'bytes': ..}, 'tx': {...}} (``ip -s -j link``)."""
        out = subprocess.run([IP, '-n', self.ns_a, '-s', '-j', 'link', 'show', 'dev', self.if_a],
                             capture_output=True, text=True, check=True).stdout
        stats = json.loads(out)[0]['stats64']
        return {d: {k: int(stats[d][k]) for k in ('packets', 'bytes')} for d in ('rx', 'tx')}


def _ip(*args: str) -> None:
    r = subprocess.run([IP, *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise OSError(f'ip {" ".join(args)}: {r.stderr.strip()}')


def _kill_left_in(ns: str) -> None:
    """Processes still in a namespace of this test (started by it: the namespace is its own) are ended."""
    r = subprocess.run([IP, 'netns', 'pids', ns], capture_output=True, text=True)
    for pid in r.stdout.split():
        with contextlib.suppress(ProcessLookupError, ValueError):
            os.kill(int(pid), signal.SIGKILL)


@pytest.fixture
def veth_pair():
    if os.geteuid() != 0 or not os.path.exists(IP):
        pytest.skip('two network namespaces need root and iproute2 (ip netns)')
    tag = f'{os.getpid()}x{next(_names)}'
    pair = Pair(f'hnav-a-{tag}', f'hnav-b-{tag}', f'hna{tag}'[:15], f'hnb{tag}'[:15])
    made = []
    try:
        for ns in (pair.ns_a, pair.ns_b):
            _ip('netns', 'add', ns)
            made.append(ns)
        # both ends are born in the namespaces: the host's namespace never holds either
        _ip('-n', pair.ns_a, 'link', 'add', pair.if_a, 'type', 'veth', 'peer', 'name', pair.if_b, 'netns', pair.ns_b)
        for ns, dev, addr in ((pair.ns_a, pair.if_a, pair.addr_a), (pair.ns_b, pair.if_b, pair.addr_b)):
            _ip('-n', ns, 'addr', 'add', f'{addr}/24', 'dev', dev)
            _ip('-n', ns, 'link', 'set', dev, 'up')
            _ip('-n', ns, 'link', 'set', 'lo', 'up')
    except OSError as exc:
        for ns in made:
            subprocess.run([IP, 'netns', 'del', ns], capture_output=True)
        if not made:
            pytest.skip(f'cannot make a network namespace here: {exc}')
        raise
    try:
        yield pair
    finally:
        for ns in made:
            _kill_left_in(ns)
            subprocess.run([IP, 'netns', 'del', ns], capture_output=True)     # its veth end goes with it
        left = subprocess.run([IP, 'netns', 'list'], capture_output=True, text=True).stdout
        assert pair.ns_a not in left and pair.ns_b not in left, left


def records(run_dir: Path) -> list[dict]:
    return torch.load(run_dir / 'checkpoint.pt', weights_only=False)['records']


def results(run_dir: Path) -> dict:
    res = json.loads((run_dir / 'results.json').read_text())
    return {k: res[k] for k in ('curve', 'pure', 'learned', 'trials', 'crashes_during_learning', 'robots')}


@pytest.fixture(scope='module')
def single_host(tmp_path_factory):
    """The same run on one host: through the ROS graph (every node here, discovery on localhost), and headless."""
    out = tmp_path_factory.mktemp('single')
    ros = hnav('run', *ROBOTS, *RUN, '--quiet', '--out', str(out / 'ros'), domain_id=200 + os.getpid() % 30)
    assert ros.returncode == 0, ros.stderr
    headless = hnav('run', *ROBOTS, *RUN, '--quiet', '--headless', '--out', str(out / 'headless'))
    assert headless.returncode == 0, headless.stderr
    assert records(out / 'ros') == records(out / 'headless')
    return out / 'ros'


@contextlib.contextmanager
def in_netns(ns: str, argv: list[str], env: dict, log: Path):
    """``argv`` in network namespace ``ns`` (stderr to ``log``); SIGTERM at the end, SIGKILL if it lingers."""
    with open(log, 'w') as fh:
        proc = subprocess.Popen([IP, 'netns', 'exec', ns, *argv], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                                stderr=fh)
    try:
        yield proc
    finally:
        stop_process(proc, timeout=30, sig=signal.SIGTERM)


def wait_for(log: Path, text: str, proc: subprocess.Popen, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while text not in log.read_text():
        assert proc.poll() is None, f'exited with code {proc.returncode} before "{text}":\n{log.read_text()}'
        assert time.monotonic() < deadline, f'no "{text}" within {timeout:.0f} s:\n{log.read_text()}'
        time.sleep(0.2)


DISCOVERY = {
    # the README's setting: multicast discovery, on the subnets of this machine's interfaces (the veth's)
    'subnet': lambda pair, me: {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'},
    # for networks without multicast: each side names the other (ROS 2: this host, plus unicast to the peer)
    'static-peers': lambda pair, me: {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                                      'ROS_STATIC_PEERS': pair.addr_b if me == 'a' else pair.addr_a},
}


@pytest.mark.parametrize('discovery', [
    'subnet', pytest.param('static-peers', marks=pytest.mark.slow)])
def test_split_over_two_namespaces_gives_the_single_host_records(tmp_path, veth_pair, single_host, domain_id,
                                                                 discovery):
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message

    def env(me: str) -> dict:
        e = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), FASTDDS_BUILTIN_TRANSPORTS='UDPv4',
                 **DISCOVERY[discovery](veth_pair, me))
        if discovery != 'static-peers':
            e.pop('ROS_STATIC_PEERS', None)
        return e

    before = veth_pair.counters()
    run_dir = tmp_path / 'split'
    learner_log, sims_log = tmp_path / 'learner.log', tmp_path / 'sims.log'
    with in_netns(veth_pair.ns_a, [*HNAV, 'run', *ROBOTS, *RUN, '--nodes', 'field,policy', '--out', str(run_dir)],
                  env('a'), learner_log) as learner:
        # the learner first: its policy's /robot_i/... topics are up when the sims come (not a clash)
        wait_for(learner_log, 'the policy waits for /robot_0/robot_sim, /robot_1/robot_sim', learner, 120)
        with in_netns(veth_pair.ns_b, [*HNAV, 'up', *ROBOTS, '--nodes', 'sim'], env('b'), sims_log) as sims:
            try:
                learner.wait(timeout=300)
            except subprocess.TimeoutExpired:
                pytest.fail(f'the split run did not finish in 300 s:\n{learner_log.read_text()[-3000:]}\n'
                            f'{sims_log.read_text()[-3000:]}')
            assert learner.returncode == 0, learner_log.read_text()[-3000:]
            assert sims.poll() is None, f'the sims stopped first:\n{sims_log.read_text()}'
        assert sims.returncode == 0, sims_log.read_text()             # SIGTERM: a clean shutdown
    assert 'nodes /robot_0/robot_sim, /robot_1/robot_sim' in sims_log.read_text()
    after = veth_pair.counters()

    recs = records(run_dir)
    assert recs == records(single_host), 'one seed must give one run, split over two hosts or not'
    assert results(run_dir) == results(single_host)
    assert {r['robot'] for r in recs} == {0, 1}
    # every simulated step is an /odom from b to a and a /cmd_accel back: they went through the veth
    steps = sum(r['steps'] for r in recs)
    rx = {k: after['rx'][k] - before['rx'][k] for k in ('packets', 'bytes')}
    tx = {k: after['tx'][k] - before['tx'][k] for k in ('packets', 'bytes')}
    assert rx['packets'] >= steps and tx['packets'] >= steps, (steps, rx, tx)
    assert rx['bytes'] >= steps * len(serialize_message(Odometry())), (steps, rx)


# ----------------------------------------------------------------------------- the parts, on one host
def test_sims_join_a_policy_that_waits_for_them_but_not_beside_other_sims(domain_id):
    """``hnav up --nodes sim`` after ``hnav run --nodes field,policy``: the policy's /robot_i/... topics are
    its partner's, not a clash; a second set of sims in the same namespaces still is."""
    from harmonic_nav.envs import load_environment
    from harmonic_nav.runner import RunnerError, start_graph
    env = load_environment('two_room')
    learner = start_graph(env, ['-p', 'mixing_policy:mode:=learn'], domain_id=domain_id, nodes=('field', 'policy'),
                          robots=2)
    try:
        assert learner.managed == ['harmonic_field', 'mixing_policy']
        topics = dict(learner.collector.get_topic_names_and_types())
        assert '/robot_0/cmd_accel' in topics and '/robot_1/sim/set_state' in topics
        sims = start_graph(env, [], domain_id=domain_id, nodes=('sim',), robots=2)
        try:
            assert sims.managed == ['robot_0/robot_sim', 'robot_1/robot_sim']
            with pytest.raises(RunnerError, match='already in use.*node /robot_0/robot_sim'):
                start_graph(env, [], domain_id=domain_id, nodes=('sim',), robots=2)
        finally:
            sims.shutdown()
    finally:
        learner.shutdown()


def _main_error(capsys, *argv: str) -> str:
    from harmonic_nav.cli import main
    with pytest.raises(SystemExit) as exc:
        main(list(argv))
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and err[0].startswith('hnav: error:'), (exc.value.code, err)
    return err[0]


@pytest.mark.parametrize('argv,words', [
    (['run', '--nodes', 'field,sim'], ['must include policy']),
    (['run', '--nodes', 'sims'], ['field, sim, policy', "'sims'"]),
    (['run', '--nodes', ','], ['field, sim, policy']),
    (['run', '--nodes', 'policy', '--headless'], ['--headless']),
    (['up', '--nodes', 'policy,sim', '--robots', '2'], ['--mode learn']),
    (['up', '--nodes', 'sim', '--robots', '0'], ['at least 1']),
    (['up', '--nodes', 'sim', '--robots', '257'], ['at most 256']),
    (['up', '--nodes', 'bogus'], ["'bogus'"]),
])
def test_bad_nodes_and_robots_are_one_line_errors(capsys, bad_input, tmp_path, argv, words):
    with bad_input.case(f'hnav {" ".join(argv)}'):
        line = _main_error(capsys, *argv, *(['--out', str(tmp_path / 'run')] if argv[0] == 'run' else []))
        for w in words:
            assert w in line, line
        assert not (tmp_path / 'run').exists()
