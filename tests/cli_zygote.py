"""A process that has imported what ``hnav`` imports and forks one child per ``hnav`` call of the tests.

``python -m harmonic_nav.cli ...`` spends 1-3 s importing numpy, scipy, torch and matplotlib before it reads
its first option; the tests run the CLI about 200 times. This server imports them once and forks a child
for each call. The child is a process of its own, as ``subprocess.run`` would start: its own stdout and
stderr (files the caller opened), environment, working directory, default signal handlers and exit code;
it runs ``harmonic_nav.cli`` as ``python -m`` does (``runpy``, as ``__main__``) and exits as the interpreter
exits (non-daemon threads joined, atexit functions run).

What is not preloaded, on purpose: rclpy and rerun start threads when they are imported, and a forked child
has none of its parent's threads; they are imported in the child, as in a fresh process. numpy's OpenBLAS
threads are re-created after a fork (its pthread_atfork handlers). The import-order tests (torch only after
the options are checked, ...) start a real interpreter and do not come here.

    python tests/cli_zygote.py SOCKET_PATH

Protocol, over a Unix stream socket, one call per connection: the caller sends one JSON line
``{"argv": [...], "env": {...}, "cwd": "..."}`` with two file descriptors (the child's stdout and stderr);
the server answers ``{"pid": N}`` once the child runs and ``{"returncode": RC}`` when it has ended
(``-SIGNUM`` for a child killed by a signal, as ``subprocess`` reports it).
"""
from __future__ import annotations

import json
import os
import signal
import socket
import sys

PRELOAD = ('numpy', 'scipy.sparse.linalg', 'scipy.ndimage', 'torch', 'matplotlib.pyplot',
           'harmonic_nav.cli_parser', 'harmonic_nav.headless', 'harmonic_nav.training', 'harmonic_nav.figures')
"""Imported once by the server; every module they import is then in each child's ``sys.modules``."""


def _run_cli(argv: list[str]) -> int:
    """In the forked child: ``python -m harmonic_nav.cli ARGV`` to its exit status, as the interpreter ends."""
    import atexit
    import runpy
    import threading
    import traceback
    sys.argv = ['-m', *argv]                       # runpy puts the module's path in argv[0], as `python -m`
    try:
        runpy.run_module('harmonic_nav.cli', run_name='__main__', alter_sys=True)
        code = 0
    except SystemExit as exc:
        if exc.code is None:
            code = 0
        elif isinstance(exc.code, int):
            code = exc.code
        else:
            print(exc.code, file=sys.stderr)
            code = 1
    except BaseException:                          # noqa: B036  (what the interpreter does with it)
        traceback.print_exc()
        code = 1
    threading._shutdown()                          # what Py_FinalizeEx does first: join non-daemon threads
    atexit._run_exitfuncs()
    return code


def _child(request: dict, out_fd: int, err_fd: int, listener: socket.socket) -> None:
    """Become the ``hnav`` process of ``request``; never returns."""
    code = 1
    try:
        listener.close()
        for signum in (signal.SIGTERM, signal.SIGCHLD):
            signal.signal(signum, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        os.chdir(request['cwd'])
        sys.path[0] = os.getcwd()                   # `python -m` puts the working directory first, not tests/
        os.environ.clear()
        os.environ.update(request['env'])
        devnull = os.open(os.devnull, os.O_RDONLY)
        for fd, target in ((devnull, 0), (out_fd, 1), (err_fd, 2)):
            os.dup2(fd, target)
            os.close(fd)
        # fresh text streams on the new descriptors, buffered as a fresh interpreter buffers them on files
        sys.stdin = sys.__stdin__ = open(0, closefd=False)
        sys.stdout = sys.__stdout__ = open(1, 'w', closefd=False)
        sys.stderr = sys.__stderr__ = open(2, 'w', buffering=1, closefd=False, errors='backslashreplace')
        code = _run_cli(request['argv'])
    except BaseException:                          # noqa: B036  (the set-up failed: say why, where stderr is)
        import traceback
        traceback.print_exc()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:
                pass
        os._exit(code)


def serve(path: str) -> None:
    """Preload, listen on ``path`` and serve calls one after another until killed (the caller kills it)."""
    import importlib
    for name in PRELOAD:
        importlib.import_module(name)
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(path)
    listener.listen(1)
    print('ready', flush=True)
    while True:
        conn, _ = listener.accept()
        with conn:
            line, fds, _, _ = socket.recv_fds(conn, 1 << 20, 2)
            if not line:                            # a caller that went away before it asked
                continue
            while not line.endswith(b'\n'):
                line += conn.recv(1 << 20)
            request = json.loads(line)
            out_fd, err_fd = fds
            pid = os.fork()
            if pid == 0:
                conn.close()
                _child(request, out_fd, err_fd, listener)
            os.close(out_fd)
            os.close(err_fd)
            conn.sendall(json.dumps({'pid': pid}).encode() + b'\n')
            _, status = os.waitpid(pid, 0)
            conn.sendall(json.dumps({'returncode': os.waitstatus_to_exitcode(status)}).encode() + b'\n')


if __name__ == '__main__':
    serve(sys.argv[1])
