"""Rerun recording (issue 5): what a short run writes, read back with rerun.chunk.RrdReader; the figures; bad input."""
import contextlib
import json
import socket
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import hnav, read_rrd, rows
from harmonic_nav.envs import load_environment
from harmonic_nav.figures import FigureError, expected_size, load_trials, make_figures
from harmonic_nav.recording import (MapGeometry, Recorder, RecordingError, parse_sink, resolve_sink)
from harmonic_nav.training import train
from mixing_policy.session import SessionConfig

CFG = SessionConfig(trials=4, eval_every=2, seed=3)


def trial_entities(entities: dict) -> dict[str, str]:
    return {p: p.split('/')[3] for p in entities if p.startswith('/world/trials/') and p.count('/') == 4}


@pytest.fixture(scope='module')
def headless_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp('rec') / 'headless'
    res = train(load_environment('two_room'), run_dir, CFG, headless=True, quiet=True, rerun='rrd')
    return run_dir, res


def check_recording(run_dir: Path, res: dict) -> dict:
    """The entities of a recorded learning session and their row counts, from its results."""
    e = read_rrd(run_dir / 'recording.rrd')
    for static in ('/world/map', '/world/stars', '/world/goal', '/fields/dirichlet/potential',
                   '/fields/neumann/potential', '/fields/dirichlet/gradient', '/fields/neumann/gradient'):
        assert rows(e, static) == 1, static
    n_stars = len(res['stars'])
    n_evals = len(res['curve'])
    kinds = list(trial_entities(e).values())
    assert kinds.count('dirichlet') == n_stars and kinds.count('neumann') == n_stars
    assert kinds.count('learned') == n_evals * n_stars
    assert kinds.count('exploration') == res['trials']
    # one robot row per control step the policy answered; k on every one of them (harmonic learner)
    total_steps = 0
    for path in trial_entities(e):
        pos = [v for rb in e[path] for v in rb.column('Points2D:positions').to_pylist() if v is not None]
        assert len(pos) == 1, path
        total_steps += len(pos[0]) - 1          # the last point is where the trial ended
    assert rows(e, '/world/robot', 'Points2D:positions') == total_steps
    assert rows(e, '/policy/k', 'Scalars:scalars') == total_steps
    assert rows(e, '/learning/learned', 'Scalars:scalars') == n_evals
    assert rows(e, '/learning/crashes', 'Scalars:scalars') == n_evals
    assert rows(e, '/k_map', 'Image:buffer') == n_evals
    crashes = [p for p in e if p.endswith('/crash')]
    assert len(crashes) == res['crashes_during_learning']
    return e


def test_headless_recording_has_every_entity_and_row(headless_run):
    run_dir, res = headless_run
    check_recording(run_dir, res)


def test_recorded_trajectories_match_the_session(headless_run):
    """A learned trajectory read back from the file starts at its star and ends in the goal region."""
    run_dir, res = headless_run
    trials = load_trials([run_dir / 'recording.rrd'])
    om = res['k_map_info']
    geo = MapGeometry(om['rows'], om['cols'], om['resolution'], tuple(om['origin']))
    learned = [t for t in trials if t['type'] == 'learned']
    assert len(learned) == len(res['curve']) * len(res['stars'])
    last = learned[-len(res['stars']):]
    for t, star, ttg in zip(last, res['stars'], res['learned']['times']):
        xy = geo.to_m(t['px'])
        assert np.allclose(xy[0], star, atol=1e-9)
        assert np.hypot(*(xy[-1] - res['goal'])) <= res['goal_radius'] + 1e-6
        assert t['time_to_goal'] == pytest.approx(ttg)
        assert len(t['k']) == len(xy) and np.isnan(t['k'][-1]) and np.all((t['k'][:-1] >= 0) & (t['k'][:-1] <= 1))


@pytest.mark.ros
def test_ros_recording_equals_headless(headless_run, tmp_path, domain_id):
    """The recorder node (its own process) records the same trials, steps and positions as the headless path."""
    h_dir, h_res = headless_run
    run_dir = tmp_path / 'ros'
    res = train(load_environment('two_room'), run_dir, CFG, quiet=True, rerun='rrd', domain_id=domain_id)
    check_recording(run_dir, res)
    a = load_trials([h_dir / 'recording.rrd'])
    b = load_trials([run_dir / 'recording.rrd'])
    assert [(t['type'], t['outcome']) for t in a] == [(t['type'], t['outcome']) for t in b]
    for ta, tb in zip(a, b):
        assert np.array_equal(ta['px'], tb['px'])
        assert np.array_equal(ta['k'], tb['k'], equal_nan=True)


def test_figures_exist_with_their_size_and_are_not_blank(headless_run):
    run_dir, _ = headless_run
    files = {f.name: f for f in make_figures(run_dir)}
    kinds = {'fig2a_environment.png': 'environment', 'fig2bc_trajectories.png': 'trajectories',
             'fig2d_k_map.png': 'k_map', 'fig2e_learning_curve.png': 'learning_curve'}
    assert set(files) == set(kinds)
    for name, kind in kinds.items():
        img = np.asarray(Image.open(files[name]).convert('L'), float)
        assert (img.shape[1], img.shape[0]) == expected_size(kind), name
        assert img.std() > 10, f'{name} is (nearly) blank'


def test_trajectory_figure_draws_the_recorded_trials(headless_run, tmp_path):
    """Without the recording the trajectory figure is left out (and said so): it is drawn from the file."""
    run_dir, _ = headless_run
    copy = tmp_path / 'norec'
    copy.mkdir()
    for name in ('run.json', 'results.json'):
        (copy / name).write_bytes((run_dir / name).read_bytes())
    said = []
    names = [f.name for f in make_figures(copy, warn=said.append)]
    assert 'fig2bc_trajectories.png' not in names and 'fig2a_environment.png' in names
    assert any('no recording' in s for s in said)


@contextlib.contextmanager
def recorder_node(path: Path, domain_id: int):
    """A RecorderNode recording to ``path`` in a context of its own: (context, recorder, node); all closed after."""
    import rclpy
    import rerun as rr
    from rclpy.context import Context

    from harmonic_nav.recorder_node import RecorderNode
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    stream = rr.RecordingStream('harmonic_nav_test')
    stream.save(str(path))
    rec = Recorder(stream)
    node = RecorderNode(recorder=rec, context=ctx)
    try:
        yield ctx, rec, node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        rec.close()


@pytest.mark.ros
def test_recorder_survives_messages_before_the_map(tmp_path, domain_id):
    """A trial's steps and result arriving before /map are logged once the map comes."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from hnav_ros import qos
    from hnav_ros.conversions import grid_to_msg, map_to_msg
    from harmonic_field.maps import load_map
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray

    env = load_environment('two_room')
    with recorder_node(tmp_path / 'early.rrd', domain_id) as (ctx, rec, node):
        pub_node = rclpy.create_node('feeder', context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        ex.add_node(pub_node)
        try:
            trace = pub_node.create_publisher(Float64MultiArray, qos.TRACE, qos.EVENTS)
            diag = pub_node.create_publisher(DiagnosticArray, qos.DIAGNOSTICS, qos.EVENTS)
            mp = pub_node.create_publisher(type(map_to_msg(load_map(env.map_yaml))), qos.MAP, qos.LATCHED)
            deadline = time.monotonic() + 10
            while trace.get_subscription_count() == 0 or diag.get_subscription_count() == 0:
                ex.spin_once(timeout_sec=0.05)
                assert time.monotonic() < deadline, 'no discovery'
            rows_ = np.array([[0, 0.1 * i, 2.0 + 0.1 * i, 11.0, 1.0, 0.0, 0.5] for i in range(5)])
            trace.publish(grid_to_msg(rows_, double=True))
            st = DiagnosticStatus(name='mixing_policy/trial', message='goal', values=[
                KeyValue(key=k, value=v) for k, v in dict(index='0', kind='eval', outcome='goal', steps='5',
                                                          time_to_goal='0.5', end_x='2.5', end_y='11.0',
                                                          end_time='0.5').items()])
            diag.publish(DiagnosticArray(status=[st]))
            deadline = time.monotonic() + 10
            while node.steps_recorded < len(rows_) or not node.results:  # both arrived, before any map
                ex.spin_once(timeout_sec=0.05)
                assert time.monotonic() < deadline, 'the early steps or the early trial result never arrived'
            assert rec.n_trials == 0 and len(node.results) == 1       # kept, not lost, not crashed
            mp.publish(map_to_msg(load_map(env.map_yaml)))
            deadline = time.monotonic() + 10
            while rec.n_trials == 0:
                ex.spin_once(timeout_sec=0.05)
                assert time.monotonic() < deadline, 'the early trial was never logged'
            assert node.recorded == 1 and node.lost_steps == 0
        finally:
            ex.shutdown()
            pub_node.destroy_node()
    e = read_rrd(tmp_path / 'early.rrd')
    assert rows(e, '/world/robot', 'Points2D:positions') == 5
    assert list(trial_entities(e).values()) == ['learned']


# -- bad input ------------------------------------------------------------------------------------

@pytest.mark.parametrize('spec', ['bogus', 'rrd=x', 'connect=http://nohost', 'connect=rerun+http://h/proxy'])
def test_bad_sink_is_refused(spec):
    with pytest.raises(RecordingError):
        parse_sink(spec)


def test_sinks_parse():
    assert parse_sink('rrd') == ('rrd', None)
    assert parse_sink('connect') == ('connect', 'rerun+http://127.0.0.1:9876/proxy')
    assert parse_sink('connect=rerun+http://10.0.0.2:9000/proxy') == ('connect', 'rerun+http://10.0.0.2:9000/proxy')


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def test_connect_without_viewer_falls_back_to_the_file(tmp_path):
    said = []
    url = f'rerun+http://127.0.0.1:{free_port()}/proxy'
    assert resolve_sink(f'connect={url}', tmp_path / 'r.rrd', said.append) == 'rrd'
    assert len(said) == 1 and 'no rerun viewer' in said[0] and '\n' not in said[0]


def test_unwritable_recording_is_refused(tmp_path):
    blocker = tmp_path / 'file'
    blocker.write_text('not a directory')
    with pytest.raises(RecordingError, match='cannot write the recording'):
        resolve_sink('rrd', blocker / 'run' / 'recording.rrd')


def test_cli_unwritable_output_directory_is_one_line(tmp_path):
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    proc = hnav('run', '--env', 'two_room', '--trials', '2', '--headless', '--out', str(blocker / 'run'))
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and 'cannot' in proc.stderr


@pytest.mark.ros
def test_cli_run_goes_on_when_the_viewer_is_missing(tmp_path, domain_id):
    url = f'rerun+http://127.0.0.1:{free_port()}/proxy'
    proc = hnav('run', '--env', 'two_room', '--trials', '2', '--eval-every', '2', '--out', str(tmp_path / 'r'),
                '--rerun', f'connect={url}', '--quiet', domain_id=domain_id)
    assert proc.returncode == 0, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if 'no rerun viewer' in line]
    assert len(errors) == 1 and errors[0].startswith('hnav: warning: --rerun connect: '), errors   # it goes on
    assert (tmp_path / 'r' / 'results.json').is_file() and (tmp_path / 'r' / 'recording.rrd').is_file()
    assert (tmp_path / 'r' / 'figures' / 'fig2bc_trajectories.png').is_file()


def test_figures_of_an_old_or_missing_results_file_are_one_line(headless_run, tmp_path):
    run_dir, _ = headless_run
    proc = hnav('figures', str(tmp_path / 'nowhere'))
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    old = tmp_path / 'old'
    old.mkdir()
    (old / 'run.json').write_bytes((run_dir / 'run.json').read_bytes())
    proc = hnav('figures', str(old))
    assert proc.returncode == 2 and 'results.json is missing' in proc.stderr
    results = json.loads((run_dir / 'results.json').read_text())
    results['format_version'] = 0
    (old / 'results.json').write_text(json.dumps(results))
    proc = hnav('figures', str(old))
    assert proc.returncode == 2 and 'format' in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    (old / 'results.json').write_text('{not json')
    with pytest.raises(FigureError, match='unreadable'):
        make_figures(old)


def test_a_file_that_is_not_a_recording_is_refused(tmp_path):
    """`rerun rrd verify` exits 0 on a non-rrd file; the reader must not take it."""
    bad = tmp_path / 'recording.rrd'
    bad.write_text('this is not a rerun recording\n')
    with pytest.raises(FigureError, match='not a readable rerun recording'):
        load_trials([bad])


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(('127.0.0.1', port)) != 0


def test_serve_sink_serves_the_web_viewer_and_writes_the_file(tmp_path):
    import urllib.request
    if not (_port_free(9090) and _port_free(9876)):
        pytest.skip('ports 9090/9876 are taken on this machine')
    rec = Recorder.open('serve', tmp_path / 'served.rrd', warn=pytest.fail)
    try:
        rec.set_map(np.zeros((8, 16), np.int8), 0.2, (0.0, 0.0))
        rec.step(0.0, 1.0, 1.0, 0.5)
        rec.trial_end('eval', 'goal', (1.2, 1.0), time_to_goal=0.1)
        with urllib.request.urlopen('http://127.0.0.1:9090/', timeout=10) as page:
            assert page.status == 200
    finally:
        rec.close()
    assert rows(read_rrd(tmp_path / 'served.rrd'), '/world/robot', 'Points2D:positions') == 1


def test_learning_curve_framed_on_the_data_and_one_colour_per_policy():
    """Series colours are the trajectories' colours; the layout is re-sent as the curve's range grows."""
    from harmonic_nav.recording import SERIES, TYPE_COLORS, curve_range

    class Stream:
        def __init__(self):
            self.logged, self.blueprints = [], []

        def log(self, path, *archetypes, **kw):
            self.logged.append((path, archetypes, kw))

        def send_blueprint(self, bp, **kw):
            self.blueprints.append(bp)

        def set_time(self, *a, **kw):
            pass

    stream = Stream()
    rec = Recorder(stream)
    styles = {p: a for p, a, kw in stream.logged if kw.get('static')}
    for name in ('dirichlet', 'neumann', 'learned'):
        assert SERIES[f'learning/{name}'][1] == TYPE_COLORS[name] and f'learning/{name}' in styles
    rec.pure_line('dirichlet', 8.0)
    rec.pure_line('neumann', 11.0)
    assert rec._y_range == curve_range([8.0]) and len(stream.blueprints) == 1
    rec.learning_point(25, 9.0, 0)
    assert rec._y_range == curve_range([8.0, 9.0]) and len(stream.blueprints) == 2
    rec.learning_point(50, 8.5, 0)                    # inside the range: no new layout
    assert len(stream.blueprints) == 2


def view_bounds(bp) -> dict[str, list | None]:
    """name -> the VisualBounds2D range of every 2D view of a blueprint (None: rerun's own framing)."""
    import rerun.blueprint as rrb
    out, todo = {}, [bp.root_container]
    while todo:
        item = todo.pop()
        if isinstance(item, rrb.Spatial2DView):
            vb = (item.properties or {}).get('VisualBounds2D')
            out[str(item.name)] = None if vb is None else vb.range.as_arrow_array().to_pylist()[0]
        else:
            todo.extend(getattr(item, 'contents', []) or [])
    return out


def test_map_views_open_on_the_known_part_of_a_mostly_unknown_map(tmp_path):
    """Issue 13: a map that is mostly unknown (negative origin) is framed on its known cells with a margin,
    in the map, k-map and field views, also after the learning curve re-sends the layout; a fully known map
    leaves rerun's own framing (the whole map), as before."""
    from harmonic_field.maps import known_bounds

    class Stream:
        def __init__(self):
            self.blueprints = []

        def log(self, *a, **kw):
            pass

        def send_blueprint(self, bp, **kw):
            self.blueprints.append(bp)

        def set_time(self, *a, **kw):
            pass

    d = np.full((384, 384), -1, np.int8)
    d[147:252, 141:255] = 0
    origin = (-10.0, -10.0)
    stream = Stream()
    rec = Recorder(stream)
    rec.set_map(d, 0.05, origin)
    (left, right), (top, bottom) = rec.geo.px_bounds(known_bounds(d, 0.05, origin))
    expected = {'x_range': [left, right], 'y_range': [top, bottom]}
    assert expected == {'x_range': pytest.approx([131.0, 265.0]), 'y_range': pytest.approx([122.0, 247.0])}
    assert len(stream.blueprints) == 1
    bounds = view_bounds(stream.blueprints[-1])
    assert set(bounds) == {'map + trajectories', 'k map (darker = more Neumann)', 'Dirichlet', 'Neumann'}
    assert all(b == expected for b in bounds.values()), bounds
    rec.pure_line('dirichlet', 8.0)                      # the curve's framing re-sends the layout
    assert len(stream.blueprints) == 2 and all(b == expected for b in view_bounds(stream.blueprints[-1]).values())
    rec.set_map(np.zeros((64, 128), np.int8), 0.2, (0.0, 0.0))    # another map, fully known: no framing
    assert len(stream.blueprints) == 3
    assert all(b is None for b in view_bounds(stream.blueprints[-1]).values())
    rec.set_map(np.zeros((64, 128), np.int8), 0.2, (0.0, 0.0))    # the same again: nothing re-sent
    assert len(stream.blueprints) == 3

    # the same framing in a recorded file, read back from its blueprint stores
    from rerun.chunk import RrdReader
    path = tmp_path / 'island.rrd'
    rec = Recorder.open('rrd', path, warn=pytest.fail)
    rec.set_map(d, 0.05, origin)
    rec.close()
    reader = RrdReader(path)
    found = [rb.column('VisualBounds2D:range').to_pylist()[0][0]
             for store in reader.blueprints() for ch in reader.stream(store=store).to_chunks()
             for rb in [ch.to_record_batch()] if 'VisualBounds2D:range' in rb.schema.names]
    assert len(found) == 4 and all(b == expected for b in found)


def test_a_fully_known_map_records_no_view_bounds(headless_run):
    """The shipped two-room map is fully known: its recording frames the map as rerun always did."""
    from harmonic_nav.recording import blueprint
    from rerun.chunk import RrdReader
    run_dir, _ = headless_run
    reader = RrdReader(run_dir / 'recording.rrd')
    assert reader.blueprints()
    for store in reader.blueprints():
        for ch in reader.stream(store=store).to_chunks():
            assert 'VisualBounds2D:range' not in ch.to_record_batch().schema.names, ch.entity_path
    assert all(b is None for b in view_bounds(blueprint()).values())


def test_figures_frame_the_known_part_of_the_map():
    """The map and k-map figures of a mostly unknown map show its known cells with a margin; a fully known
    map is drawn whole, as before."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from harmonic_field.maps import OccupancyMap
    from harmonic_nav.figures import map_axes

    d = np.full((384, 384), -1, np.int8)
    d[147:252, 141:255] = 0
    for omap, xlim, ylim in ((OccupancyMap(d, 0.05, (-10.0, -10.0)), (131.0, 265.0), (247.0, 122.0)),
                             (OccupancyMap(np.zeros((64, 128), np.int8), 0.2, (0.0, 0.0)), (0.0, 128.0), (64.0, 0.0))):
        rows, cols = omap.shape
        geo = MapGeometry(rows, cols, omap.resolution, omap.origin)
        for image in (None, np.zeros((rows, cols, 3), np.uint8)):       # the map, or the k map on its grid
            fig, ax = plt.subplots()
            map_axes(ax, omap, geo, image)
            assert ax.get_xlim() == pytest.approx(xlim) and ax.get_ylim() == pytest.approx(ylim)
            plt.close(fig)


@pytest.mark.ros
def test_reports_that_overtake_their_rows_wait_for_them(tmp_path, domain_id):
    """/diagnostics and /mixing/trace have no order between them: a trial's report, and the next trial's,
    may arrive before the trial's last rows. The report's ``traced`` count keeps the recorder waiting."""
    from diagnostic_msgs.msg import DiagnosticArray
    from hnav_ros.conversions import grid_to_msg, map_to_msg
    from hnav_ros.trial_report import TrialReport, to_status
    from harmonic_field.maps import load_map

    env = load_environment('two_room')
    with recorder_node(tmp_path / 'order.rrd', domain_id) as (_ctx, rec, node):
        node.map_callback(map_to_msg(load_map(env.map_yaml)))
        trace = [np.array([[i, 0.1 * j, 2.0 + 0.1 * j, 11.0, 1.0, 0.0, 0.5] for j in range(n)]) for i, n in ((0, 25), (1, 7))]

        def report(i, n):
            return DiagnosticArray(status=[to_status(TrialReport(index=i, kind='eval', outcome='goal', steps=n,
                                                                 end=(4.0, 11.0), end_time=0.1 * n,
                                                                 time_to_goal=0.1 * n, traced=n))])
        node.trace_callback(grid_to_msg(trace[0][:20], double=True))   # the first batch of trial 0
        node.diagnostics_callback(report(0, 25))                      # both reports overtake the rest
        node.diagnostics_callback(report(1, 7))
        assert rec.n_trials == 0                                      # waiting for trial 0's last 5 rows
        node.trace_callback(grid_to_msg(np.vstack([trace[0][20:], trace[1]]), double=True))
        assert rec.n_trials == 2 and node.lost_steps == 0
    e = read_rrd(tmp_path / 'order.rrd')
    assert rows(e, '/world/robot', 'Points2D:positions') == 32
    assert [len(t['px']) for t in load_trials([tmp_path / 'order.rrd'])] == [26, 8]   # every row + the end point


@pytest.mark.ros
def test_a_resumed_runs_reports_draw_both_pure_lines(tmp_path, domain_id):
    """A resumed run runs no baseline trial: its learning reports carry both pure means, and the recorder
    draws the two lines from them (the learning curve of recording.1.rrd has its references)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from hnav_ros.conversions import grid_to_msg, map_to_msg
    from hnav_ros.trial_report import TrialReport, to_status
    from harmonic_field.maps import load_map

    env = load_environment('two_room')
    with recorder_node(tmp_path / 'resumed.rrd', domain_id) as (_ctx, rec, node):
        node.next_index = 40                                  # as first_trial sets it for a resumed run
        node.map_callback(map_to_msg(load_map(env.map_yaml)))
        node.trace_callback(grid_to_msg(np.array([[40, 0.1 * j, 2.0 + 0.1 * j, 11.0, 1.0, 0.0, 0.5]
                                                  for j in range(5)]), double=True))
        node.diagnostics_callback(DiagnosticArray(status=[to_status(TrialReport(
            index=40, kind='learn', outcome='goal', steps=5, end=(2.5, 11.0), end_time=0.5, time_to_goal=0.5,
            traced=5, trial=31, eval_points=2, last_eval=7.5, pure_dirichlet=7.47, pure_neumann=11.37))]))
        assert rec.n_trials == 1 and rec.pure == {'dirichlet': 7.47, 'neumann': 11.37}
    e = read_rrd(tmp_path / 'resumed.rrd')
    assert rows(e, '/learning/dirichlet') >= 1 and rows(e, '/learning/neumann') >= 1


def _record_trials(path: Path, batched: bool) -> None:
    """Two trials on a small map, each step by step (Recorder.step) or at once (Recorder.steps)."""
    rec = Recorder.open('rrd', path, recording_id='same')
    rec.set_map(np.zeros((20, 30), np.int8), 0.1, (-1.0, -0.5))
    rng = np.random.default_rng(4)
    for n, outcome in ((37, 'goal'), (61, 'crash')):
        t = np.arange(n) * 0.05
        xy = rng.random((n, 2)) * [2.9, 1.9] + [-1.0, -0.5]
        k = rng.random(n)
        k[::7] = np.nan                      # steps with no mixing coefficient
        if batched:
            rec.steps(t, xy, k)
        else:
            for i in range(n):
                rec.step(float(t[i]), float(xy[i, 0]), float(xy[i, 1]), float(k[i]))
        rec.trial_end('learn', outcome, xy[-1] + 0.01, time_to_goal=float(t[-1]), learn_trials=1, t=float(t[-1]))
    rec.close()


def test_a_trial_logged_at_once_records_what_its_steps_record(tmp_path):
    """Recorder.steps (the recorder node logs each finished trial so) gives the same trials, positions,
    k and per-step rows as one Recorder.step per row, in fewer sends."""
    _record_trials(tmp_path / 'steps.rrd', batched=False)
    _record_trials(tmp_path / 'batch.rrd', batched=True)
    a, b = load_trials([tmp_path / 'steps.rrd']), load_trials([tmp_path / 'batch.rrd'])
    assert len(a) == len(b) == 2
    for ta, tb in zip(a, b):
        assert (ta['type'], ta['outcome'], ta['time_to_goal']) == (tb['type'], tb['outcome'], tb['time_to_goal'])
        assert np.array_equal(ta['px'], tb['px'])
        assert np.array_equal(ta['k'], tb['k'], equal_nan=True)
    ea, eb = read_rrd(tmp_path / 'steps.rrd'), read_rrd(tmp_path / 'batch.rrd')
    assert rows(ea, '/world/robot', 'Points2D:positions') == rows(eb, '/world/robot', 'Points2D:positions') == 98
    assert rows(ea, '/policy/k', 'Scalars:scalars') == rows(eb, '/policy/k', 'Scalars:scalars') == 98 - 6 - 9
    assert len(eb['/world/robot']) < len(ea['/world/robot'])      # one send per trial, not one per 25 steps
    rec = Recorder.open('rrd', tmp_path / 'bad.rrd')
    with pytest.raises(ValueError, match='3 times, 2 positions and 3 k'):
        rec.steps([0.0, 0.1, 0.2], [[0, 0], [1, 1]], [0.5, 0.5, 0.5])
    rec.close()
