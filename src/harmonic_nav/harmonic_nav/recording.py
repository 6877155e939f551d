"""Rerun recording of a harmonic_nav run: one ROS-free code path for the recorder node and the headless trainer.

Coordinates: every entity under ``world/`` is in map-image pixels (x = column, y = rows from the top
of the map image, so the map appears upright in rerun's y-down 2D view); metres are
``x = origin_x + (px) * resolution``, ``y = origin_y + (rows - py) * resolution``. Timelines:
``step`` (control steps since the recording began), ``sim_time`` (the sim's clock, seconds) and
``trial`` (learning trials done). Entity paths (also in the README):

=================================  ======================================================================
``world/map``                      the occupancy map (Image, static)
``world/goal``, ``world/stars``    goal region and star starts (Points2D)
``world/robot``                    the robot, every step (Points2D)
``world/robot/trail``              the current trial's trajectory so far, one circle per step coloured by k
``world/trials/<kind>/<n>``        each finished trial (LineStrips2D + Points2D, colour = trial type;
                                   AnyValues: outcome, time_to_goal, k per step); kind = dirichlet,
                                   neumann, learned (greedy evaluation) or exploration (learning)
``world/trials/<kind>/<n>/crash``  a crash marker
``fields/<dirichlet|neumann>/potential``  the potential (Image; log10 p for Dirichlet, phi for Neumann)
``fields/<dirichlet|neumann>/gradient``   subsampled descent directions (Arrows2D)
``policy/k``                       the current mixing coefficient (Scalars, ``step``/``sim_time``)
``learning/learned``               greedy evaluation mean time to goal (Scalars, ``trial``)
``learning/dirichlet``, ``learning/neumann``  the pure policies' mean times (Scalars lines)
``learning/crashes``               crashes during learning so far (Scalars, ``trial``; its own view)
``k_map``                          the zero-velocity greedy k after each evaluation (Image, ``trial``;
                                   darker = more Neumann)
=================================  ======================================================================
"""
from __future__ import annotations

import os
import shutil
import socket
import sys
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlparse

import numpy as np

from .envs import EnvError

#: trial kinds of the learning session (mixing_policy.session.Trial.kind) -> recorded trial type
TRIAL_TYPES = {'dirichlet': 'dirichlet', 'neumann': 'neumann', 'eval': 'learned', 'learn': 'exploration',
               'fixed': 'learned'}
TYPE_COLORS = {'dirichlet': (31, 119, 180), 'neumann': (214, 39, 40), 'learned': (44, 160, 44),
               'exploration': (150, 150, 150)}
CRASH_COLOR = (255, 0, 255)
#: one colour per policy in every view and figure: the learning-curve series use the trajectories' colours
SERIES = {'learning/dirichlet': ('pure Dirichlet', TYPE_COLORS['dirichlet']),
          'learning/neumann': ('pure Neumann', TYPE_COLORS['neumann']),
          'learning/learned': ('learned (greedy evaluation)', TYPE_COLORS['learned']),
          'learning/crashes': ('crashes during learning', CRASH_COLOR),
          'policy/k': ('k (0 = Dirichlet, 1 = Neumann)', (200, 200, 200))}   # light: the plot is dark
OBSTACLE_RGB = (120, 85, 60)
SINKS = ('rrd', 'spawn', 'connect', 'serve', 'off')
DEFAULT_CONNECT_URL = 'rerun+http://127.0.0.1:9876/proxy'


class RecordingError(EnvError):
    """A sink that cannot be opened (one line, for the command line; exit code 2)."""


@dataclass(frozen=True)
class MapGeometry:
    """The map grid the pixel coordinates refer to."""

    rows: int
    cols: int
    resolution: float
    origin: tuple[float, float]

    def to_px(self, xy) -> np.ndarray:
        """Metres (N, 2) -> image pixels (N, 2): x right, y down from the top of the map."""
        a = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        out = np.empty_like(a)
        out[:, 0] = (a[:, 0] - self.origin[0]) / self.resolution
        out[:, 1] = self.rows - (a[:, 1] - self.origin[1]) / self.resolution
        return out

    def to_m(self, px) -> np.ndarray:
        a = np.asarray(px, dtype=np.float64).reshape(-1, 2)
        out = np.empty_like(a)
        out[:, 0] = self.origin[0] + a[:, 0] * self.resolution
        out[:, 1] = self.origin[1] + (self.rows - a[:, 1]) * self.resolution
        return out

    def px_bounds(self, bounds) -> tuple[tuple[float, float], tuple[float, float]]:
        """World (x0, x1, y0, y1) metres -> ((left, right), (top, bottom)) image pixels, clipped to the map.

        >>> MapGeometry(10, 20, 0.5, (-5.0, -2.0)).px_bounds((-4.0, 0.0, -2.0, 1.0))
        ((2.0, 10.0), (4.0, 10.0))
        """
        def clip(v, hi):               # rounded: the map's right edge is its column count, not 1005.9999999
            return float(min(max(round(float(v), 6), 0.0), hi))

        x0, x1, y0, y1 = (float(v) for v in bounds)
        (left, top), (right, bottom) = self.to_px([(x0, y1), (x1, y0)])
        return (clip(left, self.cols), clip(right, self.cols)), (clip(top, self.rows), clip(bottom, self.rows))

    def known_view(self, occupancy) -> tuple[tuple[float, float], tuple[float, float]] | None:
        """The pixel box worth framing (the known area with a margin, see ``harmonic_field.maps.known_bounds``);
        None when that is the whole map (a fully known map is framed as it always was)."""
        from harmonic_field.maps import known_bounds
        view = self.px_bounds(known_bounds(occupancy, self.resolution, self.origin))
        return None if view == ((0.0, float(self.cols)), (0.0, float(self.rows))) else view


def parse_sink(spec: str) -> tuple[str, str | None]:
    """``rrd`` | ``spawn`` | ``connect[=URL]`` | ``serve`` | ``off`` -> (kind, url)."""
    kind, _, url = spec.partition('=')
    if kind not in SINKS:
        raise RecordingError(f'--rerun must be one of rrd, spawn, connect[=URL], serve, off; got {spec!r}')
    if url and kind != 'connect':
        raise RecordingError(f'--rerun {kind} takes no URL')
    if kind == 'connect':
        url = url or DEFAULT_CONNECT_URL
        u = urlparse(url)
        if not u.scheme.startswith('rerun') or not u.hostname or not u.port:
            raise RecordingError(f'--rerun connect URL must look like {DEFAULT_CONNECT_URL}, got {url!r}')
    return kind, url or None


def viewer_reachable(url: str, timeout: float = 1.0) -> str | None:
    """None if something listens at ``url``'s host:port, else the reason (one line)."""
    u = urlparse(url)
    try:
        with socket.create_connection((u.hostname, u.port), timeout=timeout):
            return None
    except OSError as exc:
        return exc.strerror or str(exc)


def _warn(msg: str) -> None:
    print(f'hnav: error: {msg}', file=sys.stderr)


def viewer_executable() -> str:
    return shutil.which('rerun') or str(Path(sys.executable).with_name('rerun'))


def resolve_sink(sink: str, rrd_path: Path | str | None, warn=None) -> str:
    """Check ``sink`` before a run: the sink to use, or RecordingError (one line).

    The file must be writable (RecordingError otherwise: nothing would be recorded). A ``connect`` URL
    with no viewer listening, or ``spawn`` without a display or viewer executable, is a warning through
    ``warn`` and the recording goes to the file alone: the run itself goes on.
    """
    warn = warn or _warn
    kind, url = parse_sink(sink)
    if kind == 'off':
        return sink
    if rrd_path is None:
        if kind == 'rrd':
            raise RecordingError('--rerun rrd needs a file to write')
    else:
        rrd_path = Path(rrd_path)
        try:
            rrd_path.parent.mkdir(parents=True, exist_ok=True)
            fresh = not rrd_path.exists()
            with open(rrd_path, 'ab'):
                pass
            if fresh:
                rrd_path.unlink()
        except OSError as exc:
            raise RecordingError(f'cannot write the recording {rrd_path}: {exc.strerror}') from None
    fallback = 'rrd' if rrd_path is not None else 'off'
    if kind == 'spawn':
        if sys.platform == 'linux' and not (os.environ.get('DISPLAY') or os.environ.get('WAYLAND_DISPLAY')):
            warn(f'--rerun spawn: no display to open a viewer on; recording to {rrd_path} only')
            return fallback
        if not Path(viewer_executable()).exists():
            warn(f'--rerun spawn: no rerun viewer executable found; recording to {rrd_path} only')
            return fallback
    elif kind == 'connect':
        why = viewer_reachable(url)
        if why is not None:
            warn(f'--rerun connect: no rerun viewer at {url} ({why}); recording to {rrd_path} only')
            return fallback
    return sink


def k_colors(k: np.ndarray) -> np.ndarray:
    """k in [0, 1] -> RGB (uint8): Dirichlet blue (k = 0) to Neumann red (k = 1); NaN (no k) grey."""
    k = np.asarray(k, dtype=np.float64)
    lo, hi = np.array(TYPE_COLORS['dirichlet'], float), np.array(TYPE_COLORS['neumann'], float)
    kk = np.clip(np.nan_to_num(k, nan=0.5), 0.0, 1.0)[:, None]
    rgb = (1 - kk) * lo + kk * hi
    rgb[np.isnan(k)] = 128
    return rgb.astype(np.uint8)


def map_image(occupancy: np.ndarray) -> np.ndarray:
    """Occupancy (rows, cols) int8, row 0 = bottom -> upright RGB image (free white, occupied dark, unknown grey)."""
    occ = np.flipud(np.asarray(occupancy))
    img = np.full(occ.shape + (3,), 205, np.uint8)
    img[(occ >= 0) & (occ < 50)] = 255
    img[occ >= 50] = 40
    return img


def scalar_image(values: np.ndarray, valid: np.ndarray, cmap: str = 'viridis') -> np.ndarray:
    """A scalar grid (row 0 = bottom) -> upright RGB through a matplotlib colormap; invalid cells coloured as obstacles."""
    from matplotlib import colormaps
    v = np.asarray(values, dtype=np.float64)
    ok = valid & np.isfinite(v)
    img = np.empty(v.shape + (3,), np.uint8)
    img[:] = OBSTACLE_RGB
    if ok.any():
        lo, hi = float(v[ok].min()), float(v[ok].max())
        t = (v[ok] - lo) / (hi - lo) if hi > lo else np.zeros(ok.sum())
        img[ok] = (colormaps[cmap](t)[:, :3] * 255).astype(np.uint8)
    return np.flipud(img)


def k_map_image(kmap) -> np.ndarray:
    """Zero-velocity k map (row 0 = bottom, None/NaN = no free cell) -> upright RGB, darker = more Neumann."""
    k = np.array([[np.nan if v is None else v for v in row] for row in kmap], dtype=np.float64) \
        if isinstance(kmap, list) else np.asarray(kmap, dtype=np.float64)
    img = np.empty(k.shape + (3,), np.uint8)
    img[:] = OBSTACLE_RGB
    ok = np.isfinite(k)
    img[ok] = np.round(255 * (1.0 - np.clip(k[ok], 0, 1)))[:, None].astype(np.uint8)
    return np.flipud(img)


def curve_range(values) -> tuple[float, float] | None:
    """The learning curve's y range (s): its values (pure lines and evaluations) with 10% margins.

    >>> curve_range([8.0, 10.0])
    (7.8, 10.2)
    """
    vals = [float(v) for v in values if v is not None and np.isfinite(v)]
    if not vals:
        return None
    lo, hi = min(vals), max(vals)
    pad = 0.1 * (hi - lo) if hi > lo else max(0.05 * abs(hi), 0.1)
    return round(lo - pad, 6), round(hi + pad, 6)


def blueprint(y_range: tuple[float, float] | None = None,
              map_view: tuple[tuple[float, float], tuple[float, float]] | None = None):
    """The viewer layout: map and trajectories, the k map, the learning curve framed on ``y_range``; the
    time panel on the ``trial`` timeline, following the latest data (a finished recording opens on its
    last evaluation and its final k map). ``map_view`` ((left, right), (top, bottom)) in map pixels
    (:meth:`MapGeometry.known_view`) frames the map, k-map and field views on the known part of the map;
    None leaves rerun's own framing (the whole map)."""
    import rerun.blueprint as rrb
    bounds = None if map_view is None else rrb.VisualBounds2D(x_range=list(map_view[0]), y_range=list(map_view[1]))
    every_trial = rrb.VisibleTimeRange('trial', start=rrb.TimeRangeBoundary.infinite(),
                                       end=rrb.TimeRangeBoundary.infinite())
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(name='map + trajectories', origin='world', visual_bounds=bounds),
            rrb.Vertical(
                rrb.Spatial2DView(name='k map (darker = more Neumann)', origin='k_map', visual_bounds=bounds),
                rrb.TimeSeriesView(name='learning curve (s)', origin='learning', time_ranges=every_trial,
                                   contents=['+ $origin/**', '- /learning/crashes'],
                                   axis_y=rrb.ScalarAxis(range=y_range, zoom_lock=False) if y_range else None),
                rrb.Tabs(rrb.TimeSeriesView(name='k', origin='policy'),
                         rrb.TimeSeriesView(name='crashes', origin='learning/crashes', time_ranges=every_trial),
                         rrb.Spatial2DView(name='Dirichlet', origin='fields/dirichlet', visual_bounds=bounds),
                         rrb.Spatial2DView(name='Neumann', origin='fields/neumann', visual_bounds=bounds)),
            ),
            column_shares=[3, 2]),
        rrb.TimePanel(timeline='trial', play_state='following'),
        collapse_panels=False)


class Recorder:
    """Logs one run to a rerun recording stream.

    The caller reports steps (:meth:`step`), finished trials (:meth:`trial_end`), evaluation
    points and k maps; the recorder turns them into entities (see the module docstring). Per-step
    data are buffered and sent as columns every ``flush_every`` steps, which keeps the cost per
    step to a list append (``benchmarks/loop.py`` measures it).
    """

    def __init__(self, stream, geometry: MapGeometry | None = None, *, flush_every: int = 25,
                 arrow_stride: int | None = None):
        self.rr = stream
        self.geo = geometry
        self.flush_every = int(flush_every)
        self.arrow_stride = arrow_stride
        self.step_count = 0
        self.trial_count = 0        # learning trials done (the 'trial' timeline)
        self.n_trials = 0           # finished trials of every kind
        self.k = float('nan')
        self._t: list[float] = []
        self._xy: list[tuple[float, float]] = []
        self._k: list[float] = []
        self._sent = 0              # buffered steps already sent as columns
        self._trail_xy: list[tuple[float, float]] = []
        self._trail_k: list[float] = []
        self.pure: dict[str, float] = {}
        self._curve: list[float] = []   # evaluation means so far (the learning curve's y range)
        self._y_range = None
        self._map_view = None       # the map views' framing (MapGeometry.known_view); None: rerun's own
        self.eval_points = 0        # evaluation points recorded
        self.closed = False
        import rerun as rr
        for path, (name, color) in SERIES.items():
            self.rr.log(path, rr.SeriesLines(colors=[color], names=[name], widths=[2.0]), static=True)

    # -- sinks ----------------------------------------------------------------------------------
    @classmethod
    def open(cls, sink: str, rrd_path: Path | str | None, *, application_id: str = 'harmonic_nav',
             recording_id: str | None = None, warn=None, **kwargs) -> 'Recorder | None':
        """A recorder on ``sink`` (see :func:`parse_sink`, checked by :func:`resolve_sink`); None for ``off``.

        Every sink but ``off`` also writes ``rrd_path`` (when given), so a viewer that goes away loses nothing.
        """
        import rerun as rr
        kind, url = parse_sink(resolve_sink(sink, rrd_path, warn))
        if kind == 'off':
            return None
        stream = rr.RecordingStream(application_id, recording_id=recording_id)
        sinks = [rr.FileSink(str(rrd_path))] if rrd_path is not None else []
        if kind == 'spawn':
            stream.spawn(connect=False, executable_path=viewer_executable())
            sinks.append(rr.GrpcSink())
        elif kind == 'connect':
            sinks.append(rr.GrpcSink(url))
        elif kind == 'serve':
            server = rr.GrpcServerSink()
            sinks.append(server)
            uri = server.uri.replace('0.0.0.0', '127.0.0.1')
            try:
                rr.serve_web_viewer(connect_to=uri, open_browser=False)
                print(f'hnav: rerun web viewer at http://127.0.0.1:9090/?url={uri}', file=sys.stderr)
            except Exception as exc:         # the port may be taken: the gRPC server still serves viewers
                (warn or _warn)(f'--rerun serve: cannot serve the web viewer ({exc}); connect a viewer to {uri}')
        stream.set_sinks(*sinks, default_blueprint=blueprint())
        return cls(stream, **kwargs)

    # -- the world --------------------------------------------------------------------------------
    def set_map(self, occupancy: np.ndarray, resolution: float, origin) -> None:
        import rerun as rr
        rows, cols = np.asarray(occupancy).shape
        self.geo = MapGeometry(int(rows), int(cols), float(resolution), (float(origin[0]), float(origin[1])))
        self.rr.log('world/map', rr.Image(map_image(occupancy), draw_order=-10.0), static=True)
        view = self.geo.known_view(occupancy)
        if view != self._map_view:      # a mostly unknown map: open on its known part, not a speck in grey
            self._map_view = view
            self.rr.send_blueprint(blueprint(self._y_range, view))

    def set_goal(self, goal_xy, radius: float) -> None:
        import rerun as rr
        self._set_time()
        px = self.geo.to_px([goal_xy])
        self.rr.log('world/goal', rr.Points2D(px, radii=radius / self.geo.resolution, colors=[(255, 200, 0, 160)],
                                              labels=['goal']))

    def set_stars(self, stars) -> None:
        import rerun as rr
        if not len(stars):
            return
        px = self.geo.to_px(stars)
        self.rr.log('world/stars', rr.Points2D(px, radii=2.0, colors=[(0, 0, 0)],
                                               labels=[f'star {i}' for i in range(len(px))]), static=True)

    def set_fields(self, free: np.ndarray, p_dirichlet: np.ndarray | None, phi_neumann: np.ndarray | None,
                   dir_dirichlet: np.ndarray, dir_neumann: np.ndarray) -> None:
        """Both potentials as images and both descent-direction grids as subsampled arrows."""
        import rerun as rr
        self._set_time()
        free = np.asarray(free, bool)
        pots = {'dirichlet': None if p_dirichlet is None else
                np.log10(np.where(free, np.maximum(p_dirichlet, 1e-300), np.nan)),
                'neumann': phi_neumann}
        for name, pot in pots.items():
            if pot is not None:
                self.rr.log(f'fields/{name}/potential', rr.Image(scalar_image(pot, free, 'viridis'), draw_order=-10.0))
        stride = self.arrow_stride or max(2, max(self.geo.rows, self.geo.cols) // 48)
        r, c = np.mgrid[stride // 2:self.geo.rows:stride, stride // 2:self.geo.cols:stride]
        for name, d in (('dirichlet', dir_dirichlet), ('neumann', dir_neumann)):
            d = np.asarray(d)[r, c]
            ok = free[r, c] & (np.abs(d).sum(-1) > 0)
            origins = np.stack([c[ok] + 0.5, self.geo.rows - r[ok] - 0.5], 1)
            vectors = np.stack([d[ok][:, 0], -d[ok][:, 1]], 1) * stride * 0.8
            self.rr.log(f'fields/{name}/gradient', rr.Arrows2D(origins=origins, vectors=vectors,
                                                               colors=[(255, 255, 255)]))

    # -- the control loop -----------------------------------------------------------------------
    def set_k(self, k: float) -> None:
        self.k = float(k)

    def step(self, t: float, x: float, y: float, k: float | None = None) -> None:
        """One control step: the robot at (x, y) m at sim time t s, where the policy chose ``k``
        (default: the last :meth:`set_k`; NaN: no mixing coefficient, a primitive action)."""
        if k is not None:
            self.k = float(k)
        self._t.append(t)
        self._xy.append((x, y))
        self._k.append(self.k)
        self.step_count += 1
        if len(self._t) - self._sent >= self.flush_every:
            self.flush()

    def steps(self, t, xy, k) -> None:
        """A run of control steps at once (a finished trial, as the recorder node gets it): sim times
        ``t`` (s), positions ``xy`` ((n, 2) m) and the ``k`` of each (NaN: none). The same rows as
        :meth:`step` for each, sent in one flush instead of one every ``flush_every`` steps."""
        t = np.asarray(t, np.float64)
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        k = np.asarray(k, np.float64)
        if not (t.shape[0] == xy.shape[0] == k.shape[0]):
            raise ValueError(f'steps: {t.shape[0]} times, {xy.shape[0]} positions and {k.shape[0]} k')
        if t.shape[0] == 0:
            return
        self._t.extend(t.tolist())
        self._xy.extend(map(tuple, xy.tolist()))
        self._k.extend(k.tolist())
        self.k = float(k[-1])
        self.step_count += t.shape[0]
        self.flush()

    def flush(self) -> None:
        """Send the buffered steps: robot position and k as columns, the trail so far."""
        import rerun as rr
        n = len(self._t) - self._sent
        if n == 0 or self.geo is None:
            return
        t = np.asarray(self._t[self._sent:])
        xy = self.geo.to_px(self._xy[self._sent:])
        k = np.asarray(self._k[self._sent:])
        steps = np.arange(self.step_count - n, self.step_count)
        idx = [rr.TimeColumn('step', sequence=steps), rr.TimeColumn('sim_time', duration=t),
               rr.TimeColumn('trial', sequence=np.full(n, self.trial_count))]
        self.rr.send_columns('world/robot', indexes=idx,
                             columns=rr.Points2D.columns(positions=xy, radii=np.full(n, 1.5, np.float32)).partition(
                                 np.ones(n, int)))
        ok = np.isfinite(k)
        if ok.any():
            m = int(ok.sum())
            self.rr.send_columns('policy/k', indexes=[rr.TimeColumn('step', sequence=steps[ok]),
                                                      rr.TimeColumn('sim_time', duration=t[ok]),
                                                      rr.TimeColumn('trial', sequence=np.full(m, self.trial_count))],
                                 columns=rr.Scalars.columns(scalars=k[ok]))
        self._trail_xy.extend(map(tuple, xy))
        self._trail_k.extend(k.tolist())
        self._sent = len(self._t)
        self._set_time(t[-1])
        self.rr.log('world/robot/trail', rr.Points2D(np.asarray(self._trail_xy), radii=1.0,
                                                     colors=k_colors(np.asarray(self._trail_k))))

    def _set_time(self, t: float | None = None) -> None:
        self.rr.set_time('step', sequence=max(self.step_count - 1, 0))
        self.rr.set_time('trial', sequence=self.trial_count)
        if t is not None:
            self.rr.set_time('sim_time', duration=float(t))

    def trial_end(self, kind: str, outcome: str, final_xy, *, time_to_goal: float | None = None,
                  learn_trials: int | None = None, t: float | None = None) -> str:
        """A trial finished; returns its entity path. ``kind`` is a session kind (or a trial type)."""
        import rerun as rr
        self.flush()
        ttype = TRIAL_TYPES.get(kind, kind)
        path = f'world/trials/{ttype}/{self.n_trials:05d}'
        xy_m = list(self._xy)
        ks = list(self._k)
        if final_xy is not None:         # where the trial ended: no k was chosen there
            xy_m.append((float(final_xy[0]), float(final_xy[1])))
            ks.append(float('nan'))
        if self.geo is not None and xy_m:
            px = self.geo.to_px(xy_m)
            color = TYPE_COLORS.get(ttype, (0, 0, 0))
            self._set_time(t if t is not None else (self._t[-1] if self._t else None))
            self.rr.log(path, rr.LineStrips2D([px], colors=[color], radii=0.4),
                        rr.Points2D(px, colors=[color], radii=0.8),
                        rr.AnyValues(outcome=outcome, time_to_goal=float('nan') if time_to_goal is None
                                     else float(time_to_goal), k=np.asarray(ks, np.float64), session_kind=kind))
            if outcome == 'crash':
                self.rr.log(f'{path}/crash', rr.Points2D(px[-1:], colors=[CRASH_COLOR], radii=3.0, labels=['crash']))
        self.n_trials += 1
        if learn_trials is not None:
            self.trial_count = int(learn_trials)
        self._t, self._xy, self._k, self._sent = [], [], [], 0
        self._trail_xy, self._trail_k = [], []
        self.rr.log('world/robot/trail', rr.Clear(recursive=False))
        return path

    # -- learning ---------------------------------------------------------------------------------
    def pure_line(self, kind: str, mean_time_to_goal: float) -> None:
        """A pure policy's mean time to goal: drawn as a line (logged again at every learning point)."""
        self.pure[kind] = float(mean_time_to_goal)
        self._log_pure()

    def pure_lines(self, means) -> None:
        """:meth:`pure_line` for each ``(kind, mean)`` of ``means`` whose mean is known (not None) and whose
        line is not drawn yet (a resumed run's first report brings both)."""
        for kind, mean in means:
            if mean is not None and kind not in self.pure:
                self.pure_line(kind, mean)

    def _log_pure(self) -> None:
        import rerun as rr
        self._set_time()
        for name, v in self.pure.items():
            self.rr.log(f'learning/{name}', rr.Scalars(v))
        self._frame_curve()

    def _frame_curve(self) -> None:
        """Send the layout again when the learning curve's y range changed: framed on the evaluations and
        the better pure policy, so the gain stays visible (the other pure line may lie above it)."""
        y = curve_range([min(self.pure.values(), default=None), *self._curve])
        if y is not None and y != self._y_range:
            self._y_range = y
            self.rr.send_blueprint(blueprint(y, self._map_view))

    def learning_point(self, trials: int, mean_time_to_goal: float | None, crashes: int | None = None) -> None:
        """A greedy evaluation after ``trials`` learning trials (None: it did not reach the goal from every star)."""
        import rerun as rr
        self.trial_count = int(trials)
        self._set_time()
        if mean_time_to_goal is not None:
            self.rr.log('learning/learned', rr.Scalars(float(mean_time_to_goal)))
            self._curve.append(float(mean_time_to_goal))
        if crashes is not None:
            self.rr.log('learning/crashes', rr.Scalars(float(crashes)))
        self._log_pure()

    def k_map(self, kmap, trials: int | None = None) -> None:
        import rerun as rr
        if trials is not None:
            self.trial_count = int(trials)
        self._set_time()
        self.rr.log('k_map', rr.Image(k_map_image(kmap)))

    def close(self) -> None:
        if self.closed:
            return
        self.flush()
        self.rr.flush(timeout_sec=30.0)
        self.rr.disconnect()
        self.closed = True


def record_world(recorder: Recorder, world) -> None:
    """The headless trainer's world (a :class:`harmonic_nav.headless.World`): what the node gets from the topics."""
    om, f = world.omap, world.fields
    recorder.set_map(om.data, om.resolution, om.origin)
    recorder.set_stars(world.env.starts)
    recorder.set_goal(f.goal_xy, world.sim_params.goal_radius)
    recorder.set_fields(f.clearance > 0, f.p_dirichlet, f.phi_neumann, f.dir_dirichlet, f.dir_neumann)


def record_session_trial(recorder: Recorder, session, rec: dict, final_xy, t: float) -> None:
    """A finished trial of a headless learning session: the same calls the node makes from the policy's results."""
    recorder.trial_end(rec['kind'], rec['outcome'], final_xy, time_to_goal=rec['time_to_goal'],
                       learn_trials=session.learn_done, t=t)
    recorder.pure_lines(session.pure_means().items())   # a resumed session has its baselines already
    if session.eval_points > recorder.eval_points:
        recorder.eval_points = session.eval_points
        point = session.curve[-1]
        recorder.learning_point(session.learn_done, point['mean_time_to_goal'], session.learn_crashes)
        if not session.primitive:
            recorder.k_map(session.k_map(), session.learn_done)
