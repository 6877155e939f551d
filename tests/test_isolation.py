"""Isolation: DDS stays on localhost unless told otherwise; a normal exit leaves no shared memory behind."""
import os
import subprocess
from pathlib import Path

import pytest
from conftest import HNAV, hnav, of_domain, shm, shm_in_use
from harmonic_nav.envs import load_environment

pytestmark = pytest.mark.ros
ROOT = Path(__file__).resolve().parents[1]


def test_runner_defaults_discovery_to_localhost_and_keeps_a_users_choice(monkeypatch, domain_id):
    """The graph's own context (its rclpy.init) and its child processes' environment get LOCALHOST unless
    the user chose otherwise; this process's environment is left as it was."""
    from harmonic_nav import runner
    env = load_environment('two_room')
    seen = []
    real_init = runner.rclpy.init

    def init(**kwargs):
        seen.append(os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE'))
        return real_init(**kwargs)
    monkeypatch.setattr(runner.rclpy, 'init', init)
    monkeypatch.delenv('ROS_AUTOMATIC_DISCOVERY_RANGE', raising=False)
    graph = runner.start_graph(env, nodes=('field',), domain_id=domain_id)
    graph.shutdown()
    assert seen == ['LOCALHOST'] and graph.envvars['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 'ROS_AUTOMATIC_DISCOVERY_RANGE' not in os.environ
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')
    graph = runner.start_graph(env, nodes=('field',), domain_id=domain_id)
    graph.shutdown()
    assert seen[-1] == 'SUBNET' and graph.envvars['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'


@pytest.mark.parametrize('processes', [False, True], ids=['in-process', 'processes'])
def test_a_normal_exit_leaves_no_shared_memory_segments(processes, domain_id):
    before = shm()
    out = hnav('eval', '--env', 'two_room', '--policy', 'dirichlet', '--json', *(['--processes'] if processes else []),
               domain_id=domain_id, timeout=600)
    assert out.returncode == 0, out.stderr
    left = {name for name in shm() - before - shm_in_use() if of_domain(name, domain_id)}
    assert not left, f'shared memory left behind: {sorted(left)[:5]}'


def children(pid: int) -> set[int]:
    try:
        return {int(c) for c in Path(f'/proc/{pid}/task/{pid}/children').read_text().split()}
    except OSError:
        return set()


def running(pid: int) -> bool:
    """Process ``pid`` exists and is not a zombie."""
    try:
        return '(zombie)' not in Path(f'/proc/{pid}/status').read_text()
    except OSError:
        return False


@pytest.mark.parametrize('pin', [True, False], ids=['pinned', 'no-pin'])
def test_no_child_outlives_a_killed_runner(tmp_path, domain_id, pin, segments_of_the_killed):
    """SIGKILL the runner of a --processes run with a recorder: its nodes and recorder end with it. While
    they run, the recorder has a lower CPU priority than the nodes (RECORDER_NICE), the nodes the runner's;
    the policy runs alone on one CPU and the sim on the others (runner.cpu_pins), field and recorder anywhere;
    with --no-pin every process may run on every CPU."""
    import signal
    import time
    from harmonic_nav.runner import RECORDER_NICE

    def niceness(pid):
        with open(f'/proc/{pid}/stat') as fh:
            return int(fh.read().rsplit(')', 1)[1].split()[16])

    def role(pid):
        """The node a child runs, from its command line; None until it has exec'd (a forked child still
        shows the runner's command line while spawn's preexec sets its niceness and CPUs)."""
        try:
            with open(f'/proc/{pid}/cmdline', 'rb') as fh:
                cmd = fh.read()
        except OSError:
            return None
        return next((n for n in ('field', 'sim', 'policy', 'recorder') if f'.{n}_node'.encode() in cmd), None)
    envvars = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    proc = subprocess.Popen([*HNAV, 'run', '--env', 'two_room', '--trials', '200',
                             '--processes', *([] if pin else ['--no-pin']), '--quiet', '--no-figures',
                             '--out', str(tmp_path / 'run')], cwd=ROOT,
                            env=envvars, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        want, roles = ['field', 'policy', 'recorder', 'sim'], {}   # each exec'd

        def seen():                                       # a child not yet exec'd is None: sorts as 'None'
            return sorted(roles.values(), key=str)
        while seen() != want and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            roles = {k: role(k) for k in children(proc.pid)}
        kids = set(roles)
        assert seen() == want, roles
        base = niceness(proc.pid)
        levels = sorted((roles[k] == 'recorder', niceness(k)) for k in kids)
        assert levels == [(False, base)] * (len(kids) - 1) + [(True, min(base + RECORDER_NICE, 19))], levels
        mine = os.sched_getaffinity(0)
        cpus = {}
        for k in kids:
            key = roles[k] if roles[k] in ('policy', 'sim') else 'other'
            cpus.setdefault(key, []).append(os.sched_getaffinity(k))
        if len(mine) >= 2 and pin:
            first = min(mine)
            assert cpus['policy'] == [{first}] and cpus['sim'] == [mine - {first}], cpus
            assert all(c == mine for c in cpus['other']), cpus
        else:                                             # one CPU, or --no-pin: nothing pinned
            assert all(c == mine for c in cpus['policy'] + cpus['sim'] + cpus['other']), cpus
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    deadline = time.monotonic() + 30
    while any(running(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.2)
    alive = [k for k in kids if running(k)]
    for k in alive:
        os.kill(k, signal.SIGKILL)
    assert not alive, f'{len(alive)} children outlived the runner'


@pytest.mark.parametrize('processes', [False, True], ids=['in-process', 'processes'])
def test_ctrl_c_stops_a_run_cleanly_and_keeps_its_checkpoint(tmp_path, processes, domain_id):
    """SIGINT to the terminal's process group of `hnav run` mid-learning: exit 130 with the --resume hint, no
    traceback, the checkpoint kept, no node process left running and no shared memory left behind."""
    import signal
    import time
    run_dir = tmp_path / 'run'
    before = shm()
    envvars = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    proc = subprocess.Popen([*HNAV, 'run', '--env', 'two_room', '--trials', '3000', '--rerun', 'off', '--quiet',
                             '--no-figures', '--out', str(run_dir), *(['--processes'] if processes else [])],
                            cwd=ROOT, env=envvars, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while not (run_dir / 'checkpoint.pt').is_file() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()[1]
        kids = children(proc.pid)
        time.sleep(1.0)                          # learning trials under way
        os.killpg(proc.pid, signal.SIGINT)       # what Ctrl-C in a terminal does
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert f'hnav run --resume {run_dir}' in err and 'Traceback' not in err, err
    assert (run_dir / 'checkpoint.pt').stat().st_size > 0
    alive = [k for k in kids if running(k)]
    assert not alive, f'{len(alive)} node processes still run'
    left = {name for name in shm() - before - shm_in_use() if of_domain(name, domain_id)}
    assert not left, f'shared memory left behind: {sorted(left)[:5]}'



def sigterm_when_ready(argv: list[str], ready, *, env=None, ready_s: float = 120.0, exit_s: float = 60.0,
                       before=None):
    """``python -m harmonic_nav.cli ARGV`` until ``ready(proc)`` (or it exits, or ``ready_s``), then
    ``before(proc)`` (its checks of the running process; its value is returned), then SIGTERM; waits
    ``exit_s`` for the exit (killed after that). Returns (exit code, stderr, what ``before`` returned)."""
    import signal
    import sys
    import time
    # PYTHONFAULTHANDLER: a command that does not exit is sent SIGABRT, which prints every thread's stack
    proc = subprocess.Popen([sys.executable, '-m', 'harmonic_nav.cli', *argv], cwd=ROOT,
                            env=dict(env if env is not None else os.environ, PYTHONFAULTHANDLER='1'),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    left = set()
    try:
        deadline = time.monotonic() + ready_s
        while time.monotonic() < deadline and proc.poll() is None and not ready(proc):
            time.sleep(0.05)
        seen = before(proc) if before is not None else None
        proc.send_signal(signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=exit_s)
        except subprocess.TimeoutExpired:                  # say where it stood: its processes, its threads
            left = descendants(proc.pid)
            tree = '; '.join(f'{pid} {describe(pid)}' for pid in sorted(left)) or 'none'
            proc.send_signal(signal.SIGABRT)
            _, err = proc.communicate(timeout=30)
            pytest.fail(f'no exit within {exit_s:g} s of SIGTERM. Its processes then: {tree}. Its stderr, with '
                        f'the stack of each of its threads:\n{err.split("Extension modules:")[0][-8000:]}')
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
    return proc.returncode, err, seen


def thread_children(pid: int) -> set[int]:
    """The children of every thread of ``pid`` (a pool's threads fork them; OSError once it is gone)."""
    return {int(c) for task in Path(f'/proc/{pid}/task').iterdir() for c in (task / 'children').read_text().split()}


def descendants(pid: int) -> set[int]:
    """The live processes below ``pid`` (the children of each of its threads, and theirs)."""
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        try:
            kids = thread_children(p)
        except OSError:
            continue
        todo.extend(kids - out)
        out |= kids
    return out


def describe(pid: int) -> str:
    """``pid``'s state and command line from /proc (for a failure message)."""
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
        cmd = Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace').strip()
        return f'[{state}] {cmd[:200]}'
    except OSError:
        return '(gone)'


def still_running(proc) -> None:
    """A ``before`` for :func:`sigterm_when_ready`: the command has not ended on its own."""
    assert proc.poll() is None, proc.communicate()[1]


@pytest.mark.parametrize('command', [['topic', 'echo', '/nothing_publishes_this', '--once'],
                                     ['goal', '3,3', '--max-wait-time', '60']], ids=['topic-echo', 'goal'])
def test_sigterm_stops_a_graph_tool_cleanly(command, domain_id):
    """SIGTERM (kill, timeout, a service manager) to a graph tool waiting on the graph: it stops as on Ctrl-C
    (exit 130, one line) and shuts its context down. It used to die on the spot, and Fast DDS left its
    shared-memory segments in /dev/shm."""
    import time
    before = shm()

    def mapped(proc):                                 # its participant exists: its segments are mapped
        return any('/dev/shm/fastdds' in line for line in Path(f'/proc/{proc.pid}/maps').read_text().splitlines())

    def settled(proc):
        still_running(proc)
        time.sleep(0.5)

    code, err, _ = sigterm_when_ready(command, mapped, env=dict(os.environ, ROS_DOMAIN_ID=str(domain_id)),
                                      ready_s=60, exit_s=30, before=settled)
    assert code == 130 and err.strip().splitlines()[-1] == 'hnav: error: interrupted', err
    assert 'Traceback' not in err, err
    left = {name for name in shm() - before - shm_in_use() if of_domain(name, domain_id)}
    assert not left, f'shared memory left behind: {sorted(left)[:5]}'


def test_sigterm_stops_an_experiment_and_its_seeds(tmp_path):
    """SIGTERM to `hnav experiment`: its seeds' `hnav run` processes are stopped too, a seed still queued
    does not start, and it exits 130 with one line. Its pool used to
    wait for every seed, the queued ones included, to finish."""
    out = tmp_path / 'exp'

    def children_of_its_threads(proc):               # forked by the pool's threads
        still_running(proc)
        kids = thread_children(proc.pid)
        assert len(kids) == 2
        return kids

    code, err, kids = sigterm_when_ready(       # both seeds under way: their run.json is written
        ['experiment', '--env', 'two_room', '--headless', '--trials', '5000', '--seeds', '0,1,2', '--jobs', '2',
         '--out', str(out)], lambda proc: all((out / f'seed_{s}' / 'run.json').is_file() for s in (0, 1)),
        before=children_of_its_threads)        # 5,000 trials per seed would take minutes to end on their own
    assert code == 130 and err.strip().splitlines()[-1] == 'hnav: error: interrupted', err
    assert not [k for k in kids if running(k)]
    assert not (out / 'seed_2').exists()            # the queued seed is dropped, not started


def test_sigterm_stops_a_headless_run_that_resumes_headless(tmp_path):
    """SIGTERM to `hnav run --headless` mid-learning: exit 130 and the command that goes on, with --headless
    (on a machine without ROS 2 a resume through the graph is refused); that command ends the run."""
    import json
    run_dir = tmp_path / 'run'
    code, err, _ = sigterm_when_ready(
        ['run', '--env', 'two_room', '--headless', '--trials', '300', '--rerun', 'off', '--quiet', '--no-figures',
         '--out', str(run_dir)], lambda proc: (run_dir / 'checkpoint.pt').is_file())
    if code == 0:
        pytest.skip('the run finished before the signal')      # a very fast machine
    again = f'hnav run --resume {run_dir} --headless'
    assert code == 130 and f'{again} goes on from there' in err and 'Traceback' not in err, err
    done = hnav(*again.split()[1:], '--json', '--no-figures', '--rerun', 'off')
    assert done.returncode == 0, done.stderr
    res = json.loads(done.stdout)
    assert res['resumed'] and res['via'] == 'headless' and res['trials'] == 300
