"""Atomic, durable file writes, in the caller's thread or in a background thread. ROS-free, torch-free.

:func:`atomic_write` puts bytes on disk the way a checkpoint must get there: a temporary file, fsync,
a rename over the old file, fsync of the directory. A reader sees the old file or the new one, never a
torn one, and after a power cut the new name points at the new bytes.

The fsyncs are most of that time (about 3 ms a checkpoint on these virtual disks, two thirds of what a
checkpoint after every trial cost the policy node). :class:`DurableWriter` does the writing in a thread
of its own, where the fsyncs wait without holding the GIL, and tells the caller which writes are
durable: the policy node sends a trial's report only once the checkpoint that holds the trial is on
disk, as it did when it wrote that checkpoint itself, and drives the next trial meanwhile.
"""
from __future__ import annotations

import mmap
import os
import threading


def atomic_write(path: str, data: bytes) -> None:
    """``data`` to ``path`` through ``path.tmp``, fsync and a rename; then the directory is fsynced.

    A write that fails leaves the old file as it was and no temporary file behind (the error is raised).
    """
    tmp = f'{path}.tmp'
    try:
        with open(tmp, 'wb') as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())      # the bytes are on disk before the name points at them
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    fsync_directory(path)


def fsync_directory(path: str) -> None:
    """fsync the directory of ``path`` (a rename in it survives a power cut); quietly nothing where the
    file system does not allow it."""
    try:
        dir_fd = os.open(os.path.dirname(os.path.abspath(path)), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


MMAP_COPY_BYTES = 64 * 1024
"""Data from this size on is queued as a copy in an anonymous memory map (see :meth:`DurableWriter.submit`)."""


class DurableWriter:
    """:func:`atomic_write` in a background thread, in the order of submission.

    ``submit(path, data, token)`` queues a write and returns at once; :meth:`durable` returns the tokens
    whose data is on disk (in submission order), :meth:`flush` waits for every queued write first. Data
    queued for a path that newer data for the same path has not been written yet is skipped: only the
    newest bytes of a path are written, and the skipped writes' tokens are durable with it (a checkpoint
    holds everything the older ones did). A failed write is raised, in the caller's thread, by the next
    :meth:`submit`, :meth:`durable` or :meth:`flush`; its tokens never become durable.

    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> w = DurableWriter()
    >>> w.submit(str(d / 'a'), b'one', 1); w.submit(str(d / 'a'), b'two', 2)
    >>> w.flush(), (d / 'a').read_bytes(), w.durable()
    ([1, 2], b'two', [])
    >>> w.close()
    []
    """

    def __init__(self):
        self._cv = threading.Condition()
        self._queue: list[tuple[str, bytes, object]] = []
        self._durable: list = []
        self._busy = False
        self._error: BaseException | None = None
        self._closing = False
        self._thread: threading.Thread | None = None
        self.writes = 0                 # files written (skipped, superseded data not counted)

    @property
    def pending(self) -> bool:
        """Some submitted write is not durable yet, or its token was not collected by :meth:`durable`."""
        return bool(self._queue or self._busy or self._durable)

    def submit(self, path: str, data: bytes, token=None) -> None:
        """Queue ``data`` for ``path``; ``token`` (None: none) comes back from :meth:`durable`. Data of ``MMAP_COPY_BYTES`` or more is copied into an anonymous
        memory map that the thread unmaps once written, so the caller's bytes can be freed at once."""
        if len(data) >= MMAP_COPY_BYTES:
            # freed in the caller's thread before it allocates anything else, the caller's bytes leave
            # no hole in its heap, as when it wrote them itself; kept alive during the write instead,
            # small allocations landed beyond them and each larger checkpoint grew the heap (the policy
            # node: +3-5 MB over 2,000 trials)
            copy = mmap.mmap(-1, len(data))
            copy.write(data)
            data = copy
        with self._cv:
            self._raise()
            if self._closing:
                raise RuntimeError('DurableWriter is closed')
            self._queue.append((path, data, token))
            if self._thread is None:
                # a daemon: a process that exits without close() is not held up by it (close() is the
                # way to be sure that everything submitted is on disk)
                self._thread = threading.Thread(target=self._run, name='durable-writer', daemon=True)
                self._thread.start()
            self._cv.notify_all()

    def durable(self) -> list:
        """The tokens of the writes that are on disk since the last call, in submission order."""
        with self._cv:
            out, self._durable = self._durable, []
            self._raise()
            return out

    def flush(self) -> list:
        """Wait until every submitted write is on disk (or failed: raised); then :meth:`durable`."""
        with self._cv:
            while (self._queue or self._busy) and self._error is None:
                self._cv.wait()
        return self.durable()

    def close(self) -> list:
        """:meth:`flush`, then end the thread; the writer takes no more writes."""
        try:
            return self.flush()
        finally:
            with self._cv:
                self._closing = True
                self._cv.notify_all()
            if self._thread is not None:
                self._thread.join()

    def _raise(self) -> None:
        if self._error is not None:
            exc, self._error = self._error, None
            raise exc

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._queue and not self._closing:
                    self._cv.wait()
                if not self._queue:
                    return
                batch, self._queue = self._queue, []
                self._busy = True
            tokens = self._write(batch)
            batch = None                # the last reference to its data
            with self._cv:
                if tokens is not None:
                    self._durable.extend(tokens)
                self._busy = False
                self._cv.notify_all()

    def _write(self, batch: list) -> list | None:
        """Write the newest bytes of each path of ``batch``: its tokens, or None when a write failed (the
        error is kept for the caller's thread)."""
        newest = {path: data for path, data, _ in batch}      # insertion order: each path's first
        try:
            for path, data in newest.items():
                atomic_write(path, data)
                self.writes += 1
        except BaseException as exc:   # raised in the caller's thread; this batch is not durable
            with self._cv:
                self._error = exc
            return None
        finally:
            for _, data, _ in batch:
                if isinstance(data, mmap.mmap):
                    data.close()
        return [token for *_, token in batch if token is not None]
