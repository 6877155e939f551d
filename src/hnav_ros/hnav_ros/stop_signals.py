"""SIGINT and SIGTERM that stop a process between two ``spin_once`` calls, never inside a callback.

Python runs a signal handler in the main thread at the next bytecode. While an rclpy executor spins, that
bytecode may belong to a callback the executor runs from C++; with the EventsExecutor a
``KeyboardInterrupt`` raised there crosses pybind11, which either reports it as a different error
(``hnav run``, Ctrl-C: "Unable to convert call argument '0' to Python object", exit 1) or calls
``std::terminate`` (an event handler's ``__exit__`` in a node process: the process aborts and Fast DDS
leaves its shared-memory segments in /dev/shm). With :class:`StopSignals` installed the handler only
notes the signal while :meth:`StopSignals.spin_once` runs, and ``KeyboardInterrupt`` is raised once the
executor has returned; at any other moment it is raised at once, as Python does by default.

Examples
--------
>>> import signal
>>> class Executor:                     # a stand-in: a signal arrives during one spin
...     def spin_once(self, timeout_sec):
...         signal.raise_signal(signal.SIGINT)
...         self.returned = True
>>> ex = Executor()
>>> with StopSignals() as stops:
...     try:
...         stops.spin_once(ex, 0.05)
...     except KeyboardInterrupt:
...         print('stopped after the spin returned:', ex.returned)
stopped after the spin returned: True
"""
from __future__ import annotations

import signal
import threading

__all__ = ['STOP_SIGNALS', 'StopSignals']

#: the signals that stop a node or a runner
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    """A context manager that installs the handler for :data:`STOP_SIGNALS` (main thread only; elsewhere
    it does nothing, since Python lets only the main thread set handlers) and restores the previous
    handlers on exit.

    ``repeat`` false: once a stop signal has raised ``KeyboardInterrupt``, later ones are ignored, so that
    the clean shutdown that follows is not itself interrupted (a node process gets SIGINT from the terminal
    and again from the runner that stops it). True (a runner): a second Ctrl-C interrupts the shutdown too.
    ``stopped`` tells whether a stop signal has been acted on.
    """

    def __init__(self, *, repeat: bool = True) -> None:
        self.repeat = repeat
        self.stopped = False
        self.received: int | None = None       # the signal noted during a spin, not yet raised
        self._spinning = False
        self._previous: dict = {}

    def install(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread() and not self._previous:
            self._previous = {s: signal.signal(s, self._handler) for s in STOP_SIGNALS}
        return self

    def uninstall(self) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous = {}

    def __enter__(self) -> StopSignals:
        return self.install()

    def __exit__(self, *exc) -> None:
        self.uninstall()

    def _handler(self, signum, frame) -> None:
        if self.stopped and not self.repeat:
            return
        if self._spinning:
            self.received = signum
            return
        self.stopped = True
        raise KeyboardInterrupt

    def spin_once(self, executor, timeout_sec: float) -> None:
        """``executor.spin_once(timeout_sec=...)``; ``KeyboardInterrupt`` after it when a stop signal came."""
        self._spinning = True
        try:
            executor.spin_once(timeout_sec=timeout_sec)
        finally:
            self._spinning = False
        if self.received is not None:
            self.received = None
            self.stopped = True
            raise KeyboardInterrupt
