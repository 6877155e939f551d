"""The tests' ``hnav(...)`` forks its processes from tests/cli_zygote.py: what a test sees of such a process
(exit status, stdout, stderr, the working directory, the environment, a timeout) is what it sees of a fresh
``python -m harmonic_nav.cli``, or the tests of the CLI would prove nothing about the CLI a person runs."""
import json
import os
import subprocess
import time
from pathlib import Path

import pytest

import conftest
from conftest import HNAV, hnav

ROOT = Path(__file__).resolve().parents[1]


def fresh(*args, cwd=ROOT, env=None):
    """``hnav ARGS`` in a new interpreter, as hnav(...) ran it before the zygote."""
    return subprocess.run([*HNAV, *args], capture_output=True, text=True, cwd=cwd, timeout=300,
                          env=dict(os.environ, **(env or {})))


@pytest.mark.parametrize('argv', [
    ('eval', '--env', 'nope'),                                      # a one-line error, exit 2
    ('eval', '--bogus'),                                            # argparse's usage and error
    ('params',),                                                    # a long stdout
    ('eval', '--map', 'maps/nope.yaml', '--goal', '1,1'),           # a path relative to the working directory
], ids=['bad-env', 'usage', 'params', 'missing-map'])
def test_a_forked_call_prints_and_exits_as_a_fresh_interpreter(argv):
    cwd = ROOT / 'config'
    forked, new = hnav(*argv, cwd=cwd), fresh(*argv, cwd=cwd)
    assert conftest._ZYGOTE.proc is not None and conftest._ZYGOTE.proc.poll() is None, 'the zygote is not running'
    assert (forked.returncode, forked.stdout, forked.stderr) == (new.returncode, new.stdout, new.stderr)


def test_a_forked_call_runs_in_its_working_directory():
    """A map given relative to ``cwd`` is found there: the same evaluation as a fresh interpreter's."""
    argv = ('eval', '--map', 'maps/horseshoe.yaml', '--goal', '21.5,1.5', '--starts', '1.5,1.5', '--policy', 'dirichlet',
            '--headless', '--json')
    forked, new = hnav(*argv, cwd=ROOT / 'config'), fresh(*argv, cwd=ROOT / 'config')
    assert forked.returncode == new.returncode == 0, forked.stderr
    a, b = json.loads(forked.stdout), json.loads(new.stdout)
    a.pop('wall_s'), b.pop('wall_s')
    assert a == b and a['reached'] == 1


def test_a_forked_eval_gives_the_fresh_interpreters_results_and_sees_its_environment():
    """The same evaluation, float for float; ROS_DOMAIN_ID reaches the child."""
    argv = ('eval', '--env', 'two_room', '--policy', 'mix', '--k', '0.3', '--headless', '--json')
    forked, new = hnav(*argv), fresh(*argv)
    assert forked.returncode == new.returncode == 0, forked.stderr
    a, b = json.loads(forked.stdout), json.loads(new.stdout)
    a.pop('wall_s'), b.pop('wall_s')
    assert a == b
    # a ROS_DOMAIN_ID out of range is the CLI's one-line error naming it: the variable got to the child
    bad = hnav('topic', 'list', domain_id=400)
    assert bad.returncode == 2 and 'got 400' in bad.stderr
    assert bad.stderr == fresh('topic', 'list', env={'ROS_DOMAIN_ID': '400'}).stderr


def test_a_call_past_its_timeout_is_killed_and_raises_as_subprocess_run_does(tmp_path):
    t0 = time.monotonic()
    with pytest.raises(subprocess.TimeoutExpired) as info:
        hnav('run', '--env', 'two_room', '--trials', '100000', '--headless', '--rerun', 'off', '--quiet',
             '--no-figures', '--out', str(tmp_path / 'run'), timeout=3)
    assert time.monotonic() - t0 < 30
    assert isinstance(info.value.stderr, str)
    zygote = conftest._ZYGOTE.proc.pid
    children = Path(f'/proc/{zygote}/task/{zygote}/children').read_text().split()
    assert children == [], f'the killed call left {children} behind'


def test_an_environment_read_at_start_up_gets_a_fresh_interpreter():
    """A variable that numpy, torch or Python read when they load cannot be changed in a fork."""
    z = conftest._ZYGOTE
    assert z.fits(dict(os.environ))
    assert z.fits(dict(os.environ, ROS_DOMAIN_ID='7'))
    for name in ('OMP_NUM_THREADS', 'PYTHONFAULTHANDLER', 'OPENBLAS_CORETYPE', 'PYTHONPATH'):
        assert not z.fits(dict(os.environ, **{name: os.environ.get(name, '') + 'x'})), name


def test_the_zygote_starts_again_when_the_sessions_environment_changes(monkeypatch):
    """A start-up variable set in this process (threadpoolctl sets KMP_DUPLICATE_LIB_OK the first time it
    limits threads; a monkeypatch) restarts the zygote in the new environment, so that every call still
    forks; only a call's own start-up variables get a fresh interpreter."""
    z = conftest._CliZygote()
    try:
        assert z.fits(dict(os.environ))
        first = z.proc.pid
        value = os.environ.get('OMP_NUM_THREADS', '') + '7'
        monkeypatch.setenv('OMP_NUM_THREADS', value)
        assert z.fits(dict(os.environ)) and z.proc.pid != first and z.environ['OMP_NUM_THREADS'] == value
        assert not z.fits(dict(os.environ, OMP_NUM_THREADS=value + '1'))      # this call's own: fresh
        monkeypatch.undo()
        assert z.fits(dict(os.environ)) and z.environ.get('OMP_NUM_THREADS') == os.environ.get('OMP_NUM_THREADS')
        assert z.proc.poll() is None
    finally:
        z.stop()
