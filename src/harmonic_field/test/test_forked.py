"""ForkedCall: a value, an exception, a dead child, a child killed on the way out or for its time."""
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

try:
    import harmonic_field  # noqa: F401
except ImportError:  # running from a source checkout without colcon
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harmonic_field.forked import ForkedCall


def test_forked_call_returns_raises_and_reports_a_dead_child():
    with ForkedCall(lambda: (os.getpid(), np.arange(100_000.0))) as call:      # more than a pipe holds
        call.start()
        call.start()                                                            # once only
        pid, values = call.result()
    assert pid != os.getpid() and values[-1] == 99_999.0 and call.failure is None
    assert call.child_private_bytes > values.nbytes                             # the child's own pages
    with ForkedCall(lambda: int('x')) as call:
        call.start()
        with pytest.raises(ValueError, match="invalid literal for int"):        # fn's own exception
            call.result()
    with ForkedCall(lambda: os.kill(os.getpid(), signal.SIGKILL)) as call:
        call.start()
        assert call.result() is None
    assert call.failure == 'the forked call ended with signal 9 (SIGKILL) and 0 bytes of its answer'
    call = ForkedCall(lambda: 1)
    assert call.result() is None and call.failure is None                       # never started


def test_leaving_a_forked_call_early_kills_its_child():
    with pytest.raises(KeyboardInterrupt):
        with ForkedCall(lambda: time.sleep(60)) as call:
            call.start()
            pid = call.pid
            raise KeyboardInterrupt
    with pytest.raises(ChildProcessError):                                      # killed and reaped
        os.waitpid(pid, os.WNOHANG)
    assert call.pid is None


def test_a_forked_call_that_does_not_answer_in_time_is_killed():
    with ForkedCall(lambda: time.sleep(60)) as call:
        call.start()
        pid = call.pid
        t = time.monotonic()
        assert call.result(timeout=0.3) is None
        assert time.monotonic() - t < 5
    assert call.failure == 'the forked call gave no answer within 0.3 s and was killed'
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)
