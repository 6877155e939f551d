"""Several robots in their own namespaces feeding one learner through the ROS graph (hnav run --robots N)."""
from pathlib import Path

import pytest
import torch
from conftest import hnav, read_rrd
from harmonic_nav.envs import load_environment
from harmonic_nav.runner import RunnerError, start_graph
from harmonic_nav.training import train
from mixing_policy.session import SessionConfig

pytestmark = pytest.mark.ros


def records(run_dir: Path) -> list[dict]:
    return torch.load(run_dir / 'checkpoint.pt', weights_only=False)['records']


@pytest.mark.parametrize('robots,processes', [(2, False), (3, True)])
def test_robots_through_ros_equal_headless(tmp_path, domain_id, robots, processes):
    env = load_environment('two_room')
    cfg = SessionConfig(trials=6, eval_every=3, seed=4)
    ros = train(env, tmp_path / 'ros', cfg, quiet=True, domain_id=domain_id, processes=processes, robots=robots,
                k_map=False)
    headless = train(env, tmp_path / 'headless', cfg, headless=True, quiet=True, robots=robots, k_map=False)
    assert ros['robots'] == headless['robots'] == robots
    assert ros['curve'] == headless['curve'], 'one seed must give one run through ROS and headless'
    assert ros['pure'] == headless['pure']
    recs = records(tmp_path / 'ros')
    assert recs == records(tmp_path / 'headless')
    assert {r['robot'] for r in recs} == set(range(robots))
    assert sorted(r['index'] for r in recs if r['kind'] == 'learn') == list(range(cfg.trials))


def test_two_robots_are_recorded_as_the_headless_trainer_records_them(tmp_path, domain_id):
    """Both robots' trials in the rerun recording, in the order of their indices: the recorder node (the
    policy's /mixing/trace rows carry the robot) and the headless trainer log the same trials, steps and
    positions, and each trial has a row per step, from its record's start."""
    import numpy as np
    from harmonic_field.maps import load_map
    from harmonic_nav.figures import load_trials
    from harmonic_nav.recording import MapGeometry
    env = load_environment('two_room')
    cfg = SessionConfig(trials=6, eval_every=3, seed=4)
    train(env, tmp_path / 'ros', cfg, quiet=True, domain_id=domain_id, robots=2, k_map=False, rerun='rrd')
    train(env, tmp_path / 'headless', cfg, headless=True, quiet=True, robots=2, k_map=False, rerun='rrd')
    a, b = (load_trials([tmp_path / via / 'recording.rrd']) for via in ('ros', 'headless'))
    recs = records(tmp_path / 'ros')
    assert len(a) == len(b) == len(recs), (len(a), len(b), len(recs))
    omap = load_map(env.map_yaml)
    geo = MapGeometry(omap.shape[0], omap.shape[1], omap.resolution, omap.origin)
    for ta, tb, rec in zip(a, b, recs):                 # the records are in the order the trials ended
        assert (ta['type'], ta['outcome']) == (tb['type'], tb['outcome'])
        assert ta['outcome'] == rec['outcome']
        assert np.array_equal(ta['px'], tb['px'])
        assert len(ta['px']) == rec['steps'] + 1            # every step and the end point
        assert np.allclose(geo.to_m(ta['px'])[0], rec['start'], atol=1e-9)

    # entity -> its rows' (step, trial) timeline values (sim_time differs by a nanosecond here and there: the
    # sims' stamps against the trainer's float clock). The trial timeline could differ for the first of two
    # learning trials that end in one round (the report reads the count after the round); not in this run.
    def timelines(path):
        out = {}
        for entity, batches in read_rrd(path).items():
            for rb in batches:
                if 'trial' in rb.schema.names:
                    out.setdefault(entity, []).extend(zip(rb.column('step').to_pylist(),
                                                          rb.column('trial').to_pylist()))
        return {entity: sorted(v) for entity, v in out.items()}
    ta, tb = (timelines(tmp_path / via / 'recording.rrd') for via in ('ros', 'headless'))
    assert ta == tb and any(e.startswith('/world/trials/') for e in ta) and '/learning/learned' in ta


def test_robots_live_in_their_namespaces(domain_id):
    env = load_environment('two_room')
    graph = start_graph(env, ['-p', 'robot_sim:max_steps:=777'], domain_id=domain_id, nodes=('field', 'sim'),
                        robots=2)
    try:
        topics = dict(graph.collector.get_topic_names_and_types())
        for i in (0, 1):
            for name, kind in (('odom', 'nav_msgs/msg/Odometry'), ('sim/episode_event',
                                                                    'diagnostic_msgs/msg/DiagnosticStatus')):
                assert topics.get(f'/robot_{i}/{name}') == [kind]
        assert '/odom' not in topics and '/map' in topics      # the map is shared, the robots' topics are not
        names = {(ns, n) for n, ns in graph.collector.get_node_names_and_namespaces()}
        assert {('/robot_0', 'robot_sim'), ('/robot_1', 'robot_sim')} <= names
        sims = [n for n in graph.nodes if n.get_name() == 'robot_sim']
        # the environment's sim parameters and the -p override reach the namespaced sims
        assert [s.p['max_steps'] for s in sims] == [777, 777]
        assert all(s.lc_active for s in sims)
        # a second graph with the same robot namespaces on this domain is refused before it starts anything
        with pytest.raises(RunnerError, match='already in use'):
            start_graph(env, [], domain_id=domain_id, robots=2)
    finally:
        graph.shutdown()
    # once it is shut down its nodes have left the domain: the same graph starts again in this process
    # (they stayed until the garbage collector ran, and this start was refused: "/robot_0 already in use")
    again = start_graph(env, [], domain_id=domain_id, nodes=('field', 'sim'), robots=2)
    try:
        names = {(ns, n) for n, ns in again.collector.get_node_names_and_namespaces()}
        assert {('/robot_0', 'robot_sim'), ('/robot_1', 'robot_sim')} <= names
    finally:
        again.shutdown()


def small_room(tmp_path):
    """A 12 x 12 room at 0.1 m (walls at its border): 100 free cells, fewer once inflated."""
    import numpy as np
    from harmonic_field.maps import FREE_PIXEL, OCCUPIED_PIXEL, save_map
    pixels = np.full((12, 12), FREE_PIXEL, np.uint8)
    pixels[[0, -1], :] = pixels[:, [0, -1]] = OCCUPIED_PIXEL
    return save_map(tmp_path / 'small.yaml', pixels, 0.1)


def test_bad_robot_counts_are_one_line_errors(tmp_path, bad_input, domain_id):
    for what, extra in (('--robots 0', ['--robots', '0']), ('--robots -3', ['--robots', '-3']),
                        ('more robots than the policy node takes', ['--robots', '257']),
                        ('a million robots', ['--robots', '1000000']),
                        ('more robots than start cells', ['--map', str(small_room(tmp_path)), '--goal', '0.9,0.9',
                                                          '--robots', '200'])):
        with bad_input.case(f'hnav run {what}'):
            out = tmp_path / what.replace(' ', '_')
            where = [] if '--map' in extra else ['--env', 'two_room']
            r = hnav('run', *where, '--trials', '2', '--quiet', '--out', str(out), *extra, domain_id=domain_id)
            assert r.returncode != 0
            lines = r.stderr.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith('hnav: error:'), r.stderr
            assert not (out / 'checkpoint.pt').exists()


def test_namespace_collision_is_a_one_line_error(tmp_path, bad_input, domain_id):
    env = load_environment('two_room')
    graph = start_graph(env, [], domain_id=domain_id, nodes=('sim',), robots=2)
    try:
        with bad_input.case('hnav run --robots 2 beside a graph that has /robot_0 and /robot_1'):
            r = hnav('run', '--env', 'two_room', '--trials', '2', '--quiet', '--robots', '2', '--out',
                     str(tmp_path / 'run'), domain_id=domain_id)
            assert r.returncode != 0
            lines = [ln for ln in r.stderr.strip().splitlines() if ln.startswith('hnav:')]
            assert len(lines) == 1 and 'already in use' in lines[0], r.stderr
    finally:
        graph.shutdown()
