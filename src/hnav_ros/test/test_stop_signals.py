"""StopSignals: a stop signal during a spin is raised after the spin returns, never inside it."""
import os
import signal

import pytest
from hnav_ros.stop_signals import STOP_SIGNALS, StopSignals


class FakeExecutor:
    """Stands in for an rclpy executor: 'runs a callback' that receives a signal half-way through."""

    def __init__(self, signum=signal.SIGINT):
        self.signum = signum
        self.callbacks_finished = 0

    def spin_once(self, timeout_sec):
        os.kill(os.getpid(), self.signum)
        self.callbacks_finished += 1          # the rest of the callback still runs


@pytest.mark.parametrize('signum', STOP_SIGNALS, ids=['SIGINT', 'SIGTERM'])
def test_a_signal_during_a_spin_is_raised_after_the_callback_finished(signum):
    ex = FakeExecutor(signum)
    with StopSignals() as stops:
        with pytest.raises(KeyboardInterrupt):
            stops.spin_once(ex, 0.05)
        assert ex.callbacks_finished == 1 and stops.stopped


def test_a_signal_outside_a_spin_interrupts_at_once():
    with StopSignals() as stops:
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(10_000_000):       # never reached the end: the handler raises in this loop
                pass
            pytest.fail('the signal did not interrupt')
        assert stops.stopped


def test_without_repeat_the_shutdown_after_a_stop_is_not_interrupted():
    with StopSignals(repeat=False) as stops:
        with pytest.raises(KeyboardInterrupt):
            stops.spin_once(FakeExecutor(), 0.05)
        os.kill(os.getpid(), signal.SIGTERM)        # e.g. the runner's SIGINT after the terminal's
        stops.spin_once(FakeExecutor(), 0.05)       # ignored, and so is this spin's signal
    with StopSignals() as stops:                    # repeat (a runner): a second Ctrl-C still interrupts
        with pytest.raises(KeyboardInterrupt):
            stops.spin_once(FakeExecutor(), 0.05)
        with pytest.raises(KeyboardInterrupt):
            stops.spin_once(FakeExecutor(), 0.05)


def test_the_previous_handlers_come_back():
    before = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    with StopSignals():
        assert all(signal.getsignal(s) != before[s] for s in STOP_SIGNALS)
    assert {s: signal.getsignal(s) for s in STOP_SIGNALS} == before
