"""Shared pytest setup: --runslow, a private ROS domain id per test, platforms without ROS 2, and the
helpers the test files share (``from conftest import hnav, clearance_of``).

The ros-* wheels (rclpy, the rmw, the messages) are published on PyPI for x86_64 only. Where they
are missing (aarch64), the ROS-free core is still tested in full; every test marked ``ros`` is
skipped with that reason, and so are the modules whose imports reach rclpy or a message package
(found by reading their top-level imports, following the project's own modules), instead of
failing to collect. ``tests/test_platform.py`` states which case this run is in.
"""
import ast
import atexit
import contextlib
import functools
import importlib.util
import itertools
import os
import platform
import re
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

HAVE_ROS = importlib.util.find_spec('rclpy') is not None
NO_ROS_REASON = (f'ROS 2 (rclpy) is not installed: PyPI publishes the ros-* wheels for x86_64 only and this '
                 f'machine is {platform.machine()}')
_ROOT = Path(__file__).resolve().parent
_OWN = {p.name: p / p.name for p in (_ROOT / 'src').iterdir() if (p / p.name / '__init__.py').is_file()}
_ROS_ROOTS = ('rclpy', 'rosidl_runtime_py', 'rosidl_parser', 'builtin_interfaces', 'rosgraph_msgs')
_not_collected: list[str] = []


def _is_ros_module(name: str) -> bool:
    top = name.split('.')[0]
    return top in _ROS_ROOTS or top.endswith('_msgs') or top.endswith('_srvs')


def _own_module_file(name: str) -> Path | None:
    parts = name.split('.')
    base = _OWN.get(parts[0])
    if base is None:
        return None
    path = base.joinpath(*parts[1:])
    for cand in (path.with_suffix('.py'), path / '__init__.py'):
        if cand.is_file():
            return cand
    return None


@functools.cache
def imports_ros(path: Path) -> bool:
    """True if ``path``'s top-level imports reach a ROS module, directly or through our own modules."""
    try:
        tree = ast.parse(path.read_text())
    except (OSError, SyntaxError):
        return False
    package = None
    if path.parent.name in _OWN and _OWN[path.parent.name] == path.parent:
        package = path.parent.name
    for node in tree.body:                              # top level only: lazy imports stay lazy
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level and package:
                mod = package + ('.' + node.module if node.module else '')
                names = [mod] + [f'{mod}.{a.name}' for a in node.names]
            elif node.module:
                names = [node.module] + [f'{node.module}.{a.name}' for a in node.names]
        for name in names:
            if _is_ros_module(name):
                return True
            own = _own_module_file(name)
            if own is not None and own != path and imports_ros(own):
                return True
    return False


def pytest_ignore_collect(collection_path, config):
    if HAVE_ROS or collection_path.suffix != '.py' or not collection_path.is_file():
        return None
    if imports_ros(collection_path):
        _not_collected.append(str(collection_path.relative_to(_ROOT)))
        return True
    return None


class BadInputCount:
    """Cases of bad input tried, and held (the case body ran to its end: the input was refused or clamped)."""

    def __init__(self):
        self.tried = 0
        self.held = 0
        self.failed: list[str] = []

    @contextlib.contextmanager
    def case(self, name: str):
        self.tried += 1
        try:
            yield
        except BaseException:
            self.failed.append(name)
            raise
        self.held += 1


_BAD_INPUT = pytest.StashKey[BadInputCount]()


@pytest.fixture(scope='session')
def bad_input(request) -> BadInputCount:
    """Count bad-input cases: ``with bad_input.case('what'): ...`` (reported at the end of the run)."""
    return request.config.stash.setdefault(_BAD_INPUT, BadInputCount())


def pytest_terminal_summary(terminalreporter):
    count = terminalreporter.config.stash.get(_BAD_INPUT, None)
    if count is not None and count.tried:
        terminalreporter.write_line(f'bad input: {count.tried} cases tried, {count.held} held'
                                    + (f'; not held: {", ".join(count.failed[:10])}' if count.failed else ''))
    if sum(_ZYGOTE.calls.values()):
        c = _ZYGOTE.calls
        terminalreporter.write_line(f'hnav calls: {c["forked"]} forked from tests/cli_zygote.py, {c["fresh"]} in fresh '
                                    f'interpreters, {c["starts"]} zygote start(s)')
    if _not_collected:
        terminalreporter.write_line(f'{len(_not_collected)} modules not collected ({NO_ROS_REASON}): '
                                    + ', '.join(sorted(_not_collected)))

_domains = itertools.count(1 + (os.getpid() % 50))


def pytest_addoption(parser):
    parser.addoption('--runslow', action='store_true', default=False, help='run tests marked slow')


def pytest_collection_modifyitems(config, items):
    skip_ros = pytest.mark.skip(reason=NO_ROS_REASON)
    skip_slow = pytest.mark.skip(reason='slow experiment: run with --runslow (make test-all)')
    for item in items:
        if not HAVE_ROS and 'ros' in item.keywords:
            item.add_marker(skip_ros)
        elif 'slow' in item.keywords and not config.getoption('--runslow'):
            item.add_marker(skip_slow)


@pytest.fixture
def domain_id():
    """A ROS domain id of this test's own (1..100), so parallel runs never hear each other."""
    return 1 + (next(_domains) % 100)


# ----------------------------------------------------------------------------- helpers for the test files

#: ``hnav`` as this interpreter runs it: the argv prefix for a ``subprocess.Popen`` of the CLI.
HNAV = (sys.executable, '-m', 'harmonic_nav.cli')


def hnav(*args: str, domain_id: int | None = None, env: dict | None = None, timeout: float | None = 300,
         cwd=_ROOT) -> subprocess.CompletedProcess:
    """Run ``hnav ARGS`` to its end in a process of its own, from the repository root, stdout and stderr captured
    as text (``subprocess.run``'s result).

    ``domain_id`` sets its ROS_DOMAIN_ID (default: the one this process has); ``env`` holds variables set on
    top of this process's environment; past ``timeout`` seconds (None: no limit) the process is killed and
    ``subprocess.TimeoutExpired`` is raised.

    The process is forked from ``tests/cli_zygote.py``, which has the CLI's imports loaded already (1-3 s of
    each call saved), wherever the call's environment differs from this process's only in variables read at
    run time (the zygote starts again when this process's environment changes); otherwise, and with
    ``HNAV_TEST_SUBPROCESS=1``, it is a fresh interpreter. The end of the run counts both kinds.
    """
    environ = dict(os.environ, **(env or {}))
    if domain_id is not None:
        environ['ROS_DOMAIN_ID'] = str(domain_id)
    cwd = str(cwd)
    if _ZYGOTE.fits(environ):
        _ZYGOTE.calls['forked'] += 1
        return _ZYGOTE.run(list(args), environ, cwd, timeout)
    _ZYGOTE.calls['fresh'] += 1
    return subprocess.run([*HNAV, *args], capture_output=True, text=True, cwd=cwd, env=environ, timeout=timeout)


class _CliZygote:
    """The client of ``tests/cli_zygote.py``: started at the first call, stopped when pytest exits."""

    RUNTIME_ONLY = frozenset({'ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_LOCALHOST_ONLY',
                              'PYTEST_CURRENT_TEST'})
    """Variables a call may set or change and still be forked: nothing reads them before the CLI runs."""

    def __init__(self):
        self.proc = None
        self.environ = None
        self.failed = os.environ.get('HNAV_TEST_SUBPROCESS') == '1'
        self.lock = threading.Lock()
        self.calls = {'forked': 0, 'fresh': 0, 'starts': 0}
        atexit.register(self.stop)

    @classmethod
    def same_start(cls, a: dict, b: dict) -> bool:
        """Whether an interpreter started in ``a`` and one started in ``b`` start alike: they differ in
        ``RUNTIME_ONLY`` variables at most."""
        return all(a.get(k) == b.get(k) for k in (set(a) | set(b)) - cls.RUNTIME_ONLY)

    def fits(self, environ: dict) -> bool:
        """Whether a call in ``environ`` can be forked, with the zygote started (or started again) here if need
        be. A call's own start-up variables (``hnav(env=...)``) get a fresh interpreter. When the session's
        environment itself has changed (threadpoolctl sets KMP_DUPLICATE_LIB_OK the first time it limits
        threads; a test's monkeypatch), the zygote is started again in it, so that it always starts as a
        fresh interpreter of this moment would."""
        with self.lock:
            if self.failed:
                return False
            if self.proc is not None and self.same_start(environ, self.environ):
                return True
            if not self.same_start(environ, os.environ):
                return False
            self.stop()
            self._start()
            return not self.failed

    def _start(self):
        import tempfile
        self.dir = tempfile.mkdtemp(prefix='hnav-zygote-')
        self.path = os.path.join(self.dir, 'socket')
        self.environ = dict(os.environ)
        self.calls['starts'] += 1
        self.proc = subprocess.Popen([sys.executable, str(_ROOT / 'tests' / 'cli_zygote.py'), self.path],
                                     cwd=_ROOT, env=self.environ, stdout=subprocess.PIPE, text=True)
        if self.proc.stdout.readline().strip() != 'ready':
            self.proc.wait()
            print(f'tests/cli_zygote.py did not start (exit {self.proc.returncode}): hnav runs in fresh '
                  f'interpreters', file=sys.stderr)
            self.failed = True
            self.stop()

    def stop(self):
        """Kill the zygote, if one runs (a later call starts another); at exit, too."""
        import shutil
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.kill()
            self.proc.wait()
            self.proc.stdout.close()
            shutil.rmtree(self.dir, ignore_errors=True)
        self.proc = None

    def run(self, argv: list[str], environ: dict, cwd: str, timeout: float | None) -> subprocess.CompletedProcess:
        """``hnav ARGV`` in a forked child, as ``subprocess.run(..., capture_output=True, text=True)``."""
        import io
        import json
        import locale
        import signal
        import socket
        import tempfile
        import time
        cmd = [*HNAV, *argv]
        with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err, \
                socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as conn:
            conn.connect(self.path)
            request = json.dumps({'argv': argv, 'env': environ, 'cwd': cwd}).encode() + b'\n'
            socket.send_fds(conn, [request], [out.fileno(), err.fileno()])
            reader = _Lines(conn)
            pid = json.loads(reader.line(None))['pid']
            deadline = None if timeout is None else time.monotonic() + timeout
            line = reader.line(deadline)
            if line is None:                                 # subprocess.run's timeout: kill, wait, raise
                os.kill(pid, signal.SIGKILL)
                reader.line(None)
            texts = []
            for f in (out, err):
                f.seek(0)
                texts.append(io.TextIOWrapper(f, encoding=locale.getpreferredencoding(False)).read())
            if line is None:
                raise subprocess.TimeoutExpired(cmd, timeout, output=texts[0], stderr=texts[1])
            return subprocess.CompletedProcess(cmd, json.loads(line)['returncode'], texts[0], texts[1])


class _Lines:
    """Newline-ended messages read from a socket, each by a deadline (``time.monotonic``; None: no limit)."""

    def __init__(self, conn):
        self.conn, self.buf = conn, b''

    def line(self, deadline):
        """The next line, or None if ``deadline`` passed first; ConnectionError if the socket closed."""
        import time
        while b'\n' not in self.buf:
            self.conn.settimeout(None if deadline is None else max(deadline - time.monotonic(), 1e-3))
            try:
                chunk = self.conn.recv(1 << 16)
            except TimeoutError:
                return None
            if not chunk:
                raise ConnectionError('tests/cli_zygote.py closed the connection')
            self.buf += chunk
        line, self.buf = self.buf.split(b'\n', 1)
        return line


_ZYGOTE = _CliZygote()


# ------------------------------------------------------------ Fast DDS shared memory (/dev/shm)

def shm() -> set[str]:
    """The Fast DDS segment, lock and semaphore names in /dev/shm now."""
    return {p.name for p in Path('/dev/shm').iterdir() if 'fastdds' in p.name or 'fast_datasharing' in p.name} \
        if Path('/dev/shm').is_dir() else set()


def of_domain(name: str, domain_id: int) -> bool:
    """False for a Fast DDS port segment or mutex of another ROS domain (its ports are
    7400 + 250 * domain + 0..249): another graph running beside this test made it."""
    m = re.search(r'fastdds_port(\d+)', name)
    return m is None or 0 <= int(m.group(1)) - (7400 + 250 * domain_id) < 250


def shm_in_use() -> set[str]:
    """The /dev/shm names some live process has mapped or open: not left behind (another test's graph
    running beside this one may own them)."""
    used = set()
    for proc in Path('/proc').iterdir():
        if not proc.name.isdigit():
            continue
        try:
            used.update(line.rsplit('/dev/shm/', 1)[1].split(' ')[0] for line in (proc / 'maps').read_text().splitlines()
                        if '/dev/shm/' in line)
            for fd in (proc / 'fd').iterdir():
                target = os.readlink(fd)
                if target.startswith('/dev/shm/'):
                    used.add(target[len('/dev/shm/'):].split(' ')[0])
        except OSError:
            continue
    return used


@pytest.fixture
def segments_of_the_killed(domain_id):
    """A SIGKILLed process cannot take its Fast DDS segments out of /dev/shm (a normal exit does): after a
    test that kills one, the segments made during it on this test's domain that no live process maps or
    holds open are removed (``fastdds shm clean`` would remove every unused one on the machine)."""
    before = shm()
    yield
    for name in shm() - before - shm_in_use():
        if of_domain(name, domain_id):
            Path('/dev/shm', name).unlink(missing_ok=True)


def clearance_of(free, res) -> np.ndarray:
    """Metres from each free cell centre to the nearest non-free cell (a ``res`` square) or the map edge (float32).

    The exact clearance the controller tests hand to ``FieldSampler``; 0 outside ``free``.

    >>> clearance_of(np.array([[True, True, False]]), 0.5)
    array([[0.25, 0.25, 0.  ]], dtype=float32)
    """
    rows, cols = free.shape
    yc = (np.arange(rows) + 0.5) * res
    xc = (np.arange(cols) + 0.5) * res
    X, Y = np.meshgrid(xc, yc)
    d = np.minimum.reduce([X, cols * res - X, Y, rows * res - Y])
    rr, cc = np.nonzero(~free)
    if rr.size:
        ddx = np.maximum(np.abs(X[..., None] - (cc + 0.5) * res) - res / 2, 0.0)
        ddy = np.maximum(np.abs(Y[..., None] - (rr + 0.5) * res) - res / 2, 0.0)
        d = np.minimum(d, np.hypot(ddx, ddy).min(axis=-1))
    return np.where(free, d, 0.0).astype(np.float32)


def speckled(yaml_path, n: int, seed: int):
    """The Nav2 map at ``yaml_path`` with ``n`` of its free cells turned occupied at random (numpy ``seed``):
    SLAM speckle, free-standing obstacles close together."""
    from harmonic_field.maps import load_map, speckle
    return speckle(load_map(yaml_path), n, seed)


def read_rrd(path: Path) -> dict[str, list]:
    """entity path -> list of record batches (one per chunk), read back from a rerun recording."""
    from rerun.chunk import RrdReader
    out: dict[str, list] = {}
    for ch in RrdReader(path).stream().to_chunks():
        out.setdefault(ch.entity_path, []).append(ch.to_record_batch())
    return out


def rows(entities: dict, path: str, column: str | None = None) -> int:
    """Rows of ``path`` in :func:`read_rrd`'s entities (with ``column``: rows where it holds a value)."""
    n = 0
    for rb in entities.get(path, []):
        if column is None:
            n += rb.num_rows
        elif column in rb.schema.names:
            n += sum(v is not None for v in rb.column(column).to_pylist())
    return n
