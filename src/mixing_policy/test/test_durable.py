"""Unit tests of mixing_policy.durable (ROS-free, torch-free) and of the driver's checkpoints through a
background writer: a token is durable only once its bytes are on disk, in order, and a failed write is
raised in the caller's thread and never reported durable."""

import sys
import threading
from pathlib import Path

import numpy as np
import pytest

_SRC = Path(__file__).resolve().parents[2]
for _pkg in ('hnav_ros', 'harmonic_field', 'robot_sim', 'mixing_policy'):  # test the sources beside this file
    sys.path.insert(0, str(_SRC / _pkg))

from mixing_policy import durable  # noqa: E402
from mixing_policy.driver import Schedule, Trial, TrialDriver  # noqa: E402
from mixing_policy.durable import DurableWriter, atomic_write  # noqa: E402


@pytest.fixture
def held(monkeypatch):
    """atomic_write held at a gate until the test opens it; ``calls`` lists the (path, bytes) written."""
    gate, calls, real = threading.Event(), [], durable.atomic_write

    def slow(path, data):
        assert gate.wait(10)
        real(path, data)
        calls.append((path, data))
    monkeypatch.setattr(durable, 'atomic_write', slow)
    return gate, calls


def test_atomic_write_replaces_the_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / 'f'
    atomic_write(str(path), b'one')
    atomic_write(str(path), b'two')
    assert path.read_bytes() == b'two' and sorted(p.name for p in tmp_path.iterdir()) == ['f']


def test_a_failed_atomic_write_keeps_the_old_file(tmp_path):
    path = tmp_path / 'f'
    atomic_write(str(path), b'good')
    with pytest.raises(TypeError):
        atomic_write(str(path), 'not bytes')                # the write itself fails, after the open
    assert path.read_bytes() == b'good' and sorted(p.name for p in tmp_path.iterdir()) == ['f']


def test_tokens_are_durable_only_once_their_bytes_are_on_disk_in_order(tmp_path, held):
    gate, calls = held
    path = str(tmp_path / 'ckpt')
    w = DurableWriter()
    w.submit(path, b'first', 'a')
    assert w.pending and w.durable() == [] and not Path(path).exists()
    gate.set()
    assert w.flush() == ['a'] and Path(path).read_bytes() == b'first'
    assert not w.pending and w.durable() == []
    w.submit(path, b'second', 'b')
    w.submit(str(tmp_path / 'other'), b'x', 'c')
    assert w.close() == ['b', 'c'] and Path(path).read_bytes() == b'second'
    with pytest.raises(RuntimeError, match='closed'):
        w.submit(path, b'late', 'd')


def test_queued_bytes_of_a_path_are_superseded_by_newer_ones(tmp_path, held):
    gate, calls = held
    path = str(tmp_path / 'ckpt')
    w = DurableWriter()
    w.submit(path, b'1', 1)                 # the thread takes this one and waits at the gate
    while not w._busy:
        threading.Event().wait(0.001)
    for i in (2, 3, 4):
        w.submit(path, str(i).encode(), i)  # queued behind it: only the newest is written
    gate.set()
    assert w.close() == [1, 2, 3, 4]
    assert calls == [(path, b'1'), (path, b'4')] and w.writes == 2 and Path(path).read_bytes() == b'4'


def test_a_failed_write_is_raised_in_the_callers_thread_and_never_durable(tmp_path, monkeypatch):
    path = tmp_path / 'ckpt'
    atomic_write(str(path), b'good')

    def full(p, data):
        raise OSError(28, 'No space left on device')
    monkeypatch.setattr(durable, 'atomic_write', full)
    w = DurableWriter()
    w.submit(str(path), b'new', 'lost')
    with pytest.raises(OSError, match='No space left'):
        w.flush()
    assert w.durable() == [] and path.read_bytes() == b'good'
    monkeypatch.undo()
    w.submit(str(path), b'again', 'kept')   # the writer goes on after the error was raised
    assert w.close() == ['kept'] and path.read_bytes() == b'again'


class Snapshots(Schedule):
    """A one-robot schedule whose checkpoint is the number of trials finished, as bytes."""

    learns = True

    def __init__(self, n):
        self.queue = [Trial('learn', (float(i), 0.0), (0.0, 0.0), None, i) for i in range(n)]
        self.current = None
        self.records = []
        self.loaded = []

    done = property(lambda self: not self.queue and self.current is None)

    def running(self):
        return [self.current] if self.current is not None else []

    def next_trial(self, lane=0):
        if self.current is None and self.queue:
            self.current = self.queue.pop(0)
        return self.current

    def act(self, pos, vel, lane=0):
        return np.zeros(2), 0.0

    def end_trial(self, outcome, pos, vel, steps, time, lane=0):
        self.current = None
        self.records.append({'outcome': outcome})
        return self.records[-1]

    def restart_trials(self):
        self.current = None

    def use_controller(self, controller):
        pass

    def checkpoint_bytes(self):
        return str(len(self.records)).encode()

    def save(self, path):
        Path(path).write_bytes(self.checkpoint_bytes())
        return True

    def load(self, path):
        self.loaded.append(Path(path).read_bytes())
        self.current = None
        return True


def finish_one(d):
    d.assign()
    d.put_end(0, 'goal', np.zeros(2), np.zeros(2), 1, 0.1)
    return d.run_round()[0].end.index


@pytest.mark.parametrize('background', [False, True])
def test_the_driver_hands_back_each_checkpoints_token_once_it_is_on_disk(tmp_path, held, background):
    gate, calls = held
    path = tmp_path / 'ckpt'
    d = TrialDriver(Snapshots(3), str(path), writer=DurableWriter() if background else None)
    if not background:
        gate.set()                          # the schedule's own save: the writer is not involved
    i = finish_one(d)
    assert d.checkpoint(f'report {i}')
    if background:
        assert d.durable() == [] and not path.exists()  # queued: the next trial may start meanwhile
        d.assign()
        gate.set()
        d.flush_writer()
    else:
        d.assign()
    assert path.read_bytes() == b'1' and d.durable() == ['report 0'] and d.durable() == []
    assert not d.checkpoint('mid-trial')                        # a trial runs: no checkpoint, token dropped
    d.flush_writer()
    assert d.durable() == []


def test_rewind_and_pause_wait_for_the_queued_checkpoint(tmp_path, held):
    gate, calls = held
    path = tmp_path / 'ckpt'
    s = Snapshots(6)
    d = TrialDriver(s, str(path), writer=DurableWriter())
    finish_one(d)
    d.checkpoint('one')
    d.assign()                              # the next trial runs, then stalls
    threading.Timer(0.05, gate.set).start()
    assert d.rewind() and s.loaded == [b'1']            # the newest checkpoint, not an older file
    assert d.durable() == ['one']
    finish_one(d)
    d.checkpoint('two')
    d.assign()
    assert d.pause() and path.read_bytes() == b'2' and d.durable() == ['two']
    d.rewind()
    finish_one(d)
    assert d.pause() and path.read_bytes() == b'3' and d.durable() == []  # its own checkpoint: no token


@pytest.mark.parametrize('background', [False, True])
def test_a_checkpoint_without_a_token_hands_nothing_back(tmp_path, background):
    d = TrialDriver(Snapshots(2), str(tmp_path / 'ckpt'), writer=DurableWriter() if background else None)
    finish_one(d)
    assert d.checkpoint()
    d.flush_writer()
    assert d.durable() == [] and (tmp_path / 'ckpt').read_bytes() == b'1'


def test_large_data_is_written_from_a_copy_that_the_writer_unmaps(tmp_path, held):
    """Data of MMAP_COPY_BYTES or more is queued as a copy in an anonymous map: what reaches the disk is
    the caller's bytes, a superseded copy is unmapped too, and the caller's object is not held."""
    import os
    import sys
    gate, calls = held
    path = str(tmp_path / 'ckpt')
    big = [os.urandom(durable.MMAP_COPY_BYTES + i) for i in (0, 1, 2)]
    refs = [sys.getrefcount(b) for b in big]
    w = DurableWriter()
    for i in range(3):
        w.submit(path, big[i], i)
    assert [sys.getrefcount(b) for b in big] == refs          # the queue holds copies
    gate.set()
    assert w.close() == [0, 1, 2] and Path(path).read_bytes() == big[-1]
    assert all(isinstance(d, durable.mmap.mmap) and d.closed for _, d in calls)
