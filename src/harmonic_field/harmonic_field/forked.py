"""A call in a forked child process, its result pickled back (ROS-free, POSIX).

:func:`harmonic_field.fields.compute_fields` runs CHOLMOD's Neumann solve this way where the fields solve
side by side: cvxopt holds the GIL, so a thread would only wait, and the child inherits the Dirichlet
system's symbolic analysis, which cannot be sent to another process.
"""
from __future__ import annotations

import os
import pickle
import select
import signal
import time

__all__ = ['ForkedCall']


class ForkedCall:
    """``fn()`` in a child process forked at :meth:`start`, its result pickled back through a pipe.

    For work that holds the GIL on state that cannot be sent to another process (a CHOLMOD analysis):
    the child inherits the parent's memory as it is at the fork, runs ``fn`` in its only thread and
    leaves with ``os._exit`` (no atexit handler, no flush of the parent's buffered output, nothing of
    ROS is touched). SIGINT and SIGTERM take their default action in the child, so an interruption is
    the parent's to handle. :meth:`result` returns ``fn``'s value or raises the exception ``fn`` raised;
    it returns None when the child was never started, or died without answering (:attr:`failure` then
    says how). :attr:`child_private_bytes`: the memory of the child's own (not shared with the parent)
    when ``fn`` returned, from /proc (None where that cannot be read). Leaving the ``with`` block kills
    a child that is still running.

    >>> with ForkedCall(lambda: os.getpid()) as call:
    ...     call.start()
    ...     pid = call.result()
    >>> pid != os.getpid(), call.failure
    (True, None)
    """

    def __init__(self, fn):
        self.fn = fn
        self.pid = None
        self.failure = None
        self.child_private_bytes = None
        self._read = None

    @staticmethod
    def available() -> bool:
        """Whether this platform can fork (not Windows)."""
        return hasattr(os, 'fork')

    def start(self) -> None:
        """Fork the child (once; a second call does nothing)."""
        if self.pid is not None:
            return
        read, write = os.pipe()
        pid = os.fork()
        if pid == 0:                                                  # the child
            code = 1
            try:
                os.close(read)
                signal.signal(signal.SIGINT, signal.SIG_DFL)
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                try:
                    answer = (True, self.fn())
                except BaseException as exc:                          # re-raised in the parent
                    answer = (False, exc)
                answer += (_private_bytes(),)
                try:
                    data = pickle.dumps(answer, pickle.HIGHEST_PROTOCOL)
                except Exception as exc:
                    data = pickle.dumps((False, RuntimeError(f'the forked call\'s result cannot be pickled: {exc}'),
                                         answer[2]))
                with os.fdopen(write, 'wb') as out:
                    out.write(data)
                code = 0
            finally:
                os._exit(code)
        os.close(write)
        self.pid, self._read = pid, read

    def result(self, timeout: float | None = None):
        """``fn``'s value (waiting for the child at most ``timeout`` seconds, then killing it), its
        exception raised here, or None (see the class)."""
        if self.pid is None:
            return None
        deadline = None if timeout is None else time.monotonic() + timeout
        chunks = []
        while True:
            wait = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            if not select.select([self._read], [], [], wait)[0]:
                self.failure = f'the forked call gave no answer within {timeout:g} s and was killed'
                self.__exit__(None, None, None)
                return None
            chunk = os.read(self._read, 1 << 20)
            if not chunk:
                break
            chunks.append(chunk)
        os.close(self._read)
        self._read = None
        data = b''.join(chunks)
        _, status = os.waitpid(self.pid, 0)
        self.pid = None
        code = os.waitstatus_to_exitcode(status)
        try:
            ok, value, self.child_private_bytes = pickle.loads(data)
        except Exception:                                             # nothing, or cut off: it died
            how = f'signal {-code} ({signal.Signals(-code).name})' if code < 0 else f'exit status {code}'
            self.failure = f'the forked call ended with {how} and {len(data)} bytes of its answer'
            return None
        if not ok:
            raise value
        return value

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self._read is not None:
            os.close(self._read)
            self._read = None
        if self.pid is not None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            os.waitpid(self.pid, 0)
            self.pid = None
        return False


def _private_bytes() -> int | None:
    """This process's private memory (clean and dirty pages it does not share), or None."""
    try:
        with open('/proc/self/smaps_rollup') as fh:
            return sum(int(line.split()[1]) * 1024 for line in fh if line.startswith(('Private_Clean:', 'Private_Dirty:')))
    except (OSError, ValueError, IndexError):
        return None
