"""The real Nav2 sample maps (config/maps/nav2/) and the maps with free-standing pillars (config/maps/).

Each map is loaded with its exact map_server semantics, both fields are solved, the descent and the
streamline checks run from every free cell, and pure Dirichlet and pure Neumann drive from sampled
starts (headless). Free-standing obstacles give the Neumann field stagnation points
(harmonic_field.fields.repair_stagnation); these maps are where that shows. The warehouse (1.4M free
cells) is solved once, in the slow set.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from harmonic_field.checks import (descent_outcome, descent_reaches_goal, head_on_cells, streamline_outcome,
                                   streamline_reaches_goal, trace_streamlines)
from harmonic_field.fields import compute_fields, neumann_streamline_warning, repair_stagnation
from harmonic_field.maps import load_map

from conftest import speckled

ROOT = Path(__file__).resolve().parents[1]
NAV2 = ROOT / 'config' / 'maps' / 'nav2'
MAPS = ROOT / 'config' / 'maps'

#: map -> (yaml, shape, resolution, origin, goals in the map frame, robot radius)
CASES = {
    'turtlebot3_world': (NAV2 / 'turtlebot3_world.yaml', (384, 384), 0.05, (-10.0, -10.0),
                         [(-1.5, 0.5), (0.88, 1.53), (0.73, -2.17)], 0.2),
    'depot': (NAV2 / 'depot.yaml', (307, 604), 0.05, (0.0, 0.0), [(4.625, 7.725)], 0.2),
    'pillar_room': (MAPS / 'pillar_room.yaml', (120, 200), 0.1, (-10.0, -6.0), [(8.5, 1.5), (-8.5, -4.5)], 0.2),
    'pillar_field': (MAPS / 'pillar_field.yaml', (60, 300), 0.1, (-15.0, -3.0), [(13.5, 0.0)], 0.2),
}
SOLVED = [(name, i) for name, case in CASES.items() for i in range(len(case[4]))]


@pytest.fixture(scope='module')
def solved():
    cache = {}

    def get(name, i):
        if (name, i) not in cache:
            path, _, _, _, goals, radius = CASES[name]
            cache[name, i] = compute_fields(load_map(path), goals[i], robot_radius=radius)
        return cache[name, i]
    return get


@pytest.mark.parametrize('name', list(CASES))
def test_map_loads_with_its_yaml_geometry(name):
    path, shape, res, origin, _, _ = CASES[name]
    m = load_map(path)
    assert m.data.shape == shape
    assert m.resolution == pytest.approx(res)
    assert m.origin == pytest.approx(origin)
    assert set(np.unique(m.data)) <= {-1, 0, 100}
    assert (m.data == 0).sum() > 1000


def test_the_nav2_files_are_the_upstream_ones_with_their_licence():
    assert (NAV2 / 'LICENSE').read_text().startswith('\n                                 Apache License')
    readme = (NAV2 / 'README.md').read_text()
    assert 'ros-navigation/navigation2' in readme and 'Apache' in readme
    for name in ('turtlebot3_world', 'depot', 'warehouse'):
        head = (NAV2 / f'{name}.pgm').read_bytes()[:2]
        assert head == b'P5'


@pytest.mark.parametrize('name, i', SOLVED)
def test_both_fields_reach_the_goal_from_every_free_cell(solved, name, i):
    """Descent on the potentials and the (linked) streamline check of the direction grids: 1.0 on every map."""
    f = solved(name, i)
    for which in ('dirichlet', 'neumann'):
        assert descent_reaches_goal(f, which) == 1.0, which
        assert streamline_reaches_goal(f, which) == 1.0, which
    assert f.stats['neumann']['streamline_reaches_goal'] == 1.0


@pytest.mark.parametrize('i', range(3))
def test_exact_streamlines_reach_the_goal_on_the_turtlebot3_world(solved, i):
    """Every streamline integrated to its end (no linking) reaches the goal, for both fields."""
    f = solved('turtlebot3_world', i)
    for which in ('dirichlet', 'neumann'):
        out = streamline_outcome(f, which, link_tol=0.0)
        assert (out[f.free] == 1).all(), which


def test_pillars_have_stagnation_points_that_fail_without_the_repair():
    """Without the repair, Neumann streamlines on the TurtleBot3 world run into pillars; with it none does,
    and the change is local: a few percent of the cells, all near a pillar's head-on point."""
    path, _, _, _, goals, radius = CASES['turtlebot3_world']
    m = load_map(path)
    raw = compute_fields(m, goals[0], robot_radius=radius, stagnation_repair=False)
    fixed = compute_fields(m, goals[0], robot_radius=radius)
    assert streamline_reaches_goal(raw, 'neumann', link_tol=0.0) < 1.0
    assert streamline_reaches_goal(fixed, 'neumann', link_tol=0.0) == 1.0
    assert head_on_cells(raw.phi_neumann, raw.free, raw.goal).any()
    changed = np.any(raw.dir_neumann != fixed.dir_neumann, axis=-1)
    assert changed.sum() == fixed.stats['neumann']['stagnation_repair_cells']
    assert 0 < changed.sum() < 0.1 * fixed.free.sum()
    np.testing.assert_array_equal(raw.dir_dirichlet, fixed.dir_dirichlet)
    np.testing.assert_array_equal(raw.phi_neumann, fixed.phi_neumann)


def failing_streamlines(dirs, fields) -> int:
    """Free cells whose linked or exact streamline of ``dirs`` misses the goal (the repair's own count)."""
    out = [trace_streamlines(dirs, fields.free, fields.goal, link_tol=tol)[0] for tol in (0.05, 0.0)]
    return int((fields.free & ((out[0] != 1) | (out[1] != 1))).sum())


def test_on_a_speckled_map_the_repair_keeps_its_best_candidate_never_worse_than_none():
    """Fifteen speckles on the TurtleBot3 world: no radius makes every streamline reach the goal (their
    blends meet), and the widest zone left 887 cells failing against 14 unrepaired. The repair keeps the
    candidate with the fewest failing cells, the unrepaired directions among the candidates, and says so."""
    raw = compute_fields(speckled(CASES['turtlebot3_world'][0], 15, 1), CASES['turtlebot3_world'][4][0],
                         stagnation_repair=False)
    before = failing_streamlines(raw.dir_neumann, raw)
    assert before > 0
    dirs, info = repair_stagnation(raw.dir_neumann, raw.dir_dirichlet, raw.free, raw.goal, raw.phi_neumann)
    assert info['stagnation_radii_tried'] == [4, 6, 8, 12, 16]     # every radius left some failing
    after = failing_streamlines(dirs, raw)
    assert 0 < after <= before
    for radius in info['stagnation_radii_tried']:                   # no single fixed radius does better
        one, _ = repair_stagnation(raw.dir_neumann, raw.dir_dirichlet, raw.free, raw.goal, raw.phi_neumann,
                                   radii=(radius,))
        assert after <= failing_streamlines(one, raw)
    changed = np.any(dirs != raw.dir_neumann, axis=-1)
    assert 0 < changed.sum() <= info['stagnation_repair_cells']   # a zone cell where the blend equals N stays
    assert 1.0 - info['streamline_reaches_goal'] == pytest.approx(after / raw.free.sum())


def test_a_speckled_room_behind_one_cell_gets_its_own_neumann_source():
    """Eighty speckles on the TurtleBot3 world (seed 0) leave a room of 930 free cells that opens onto the
    rest through one cell: with the default source alone no flux leaves it, phi is flat there and the
    descent stops in a quarter of the map. Given sources of its own, every cell reaches the goal."""
    from harmonic_field.fields import goal_domain
    path, _, _, _, goals, radius = CASES['turtlebot3_world']
    m = speckled(path, 80, 0)
    default = goal_domain(m, goals[0], 0.4, radius)[4]
    alone = compute_fields(m, goals[0], robot_radius=radius, neumann_source=default, stagnation_repair=False)
    stuck = alone.free & ~descent_outcome(alone, 'neumann')
    assert stuck.sum() > 0.2 * alone.free.sum() and np.ptp(alone.phi_neumann[stuck]) < 1e-12
    f = compute_fields(m, goals[0], robot_radius=radius)
    info = f.stats['neumann']['dead_regions']
    assert info['regions'] >= 1 and info['source_cells'] == (f.source & ~default).sum()
    assert (f.source & ~default & stuck).sum() >= 1              # a source in the room that stood still
    assert descent_reaches_goal(f, 'neumann') == 1.0 and descent_reaches_goal(f, 'dirichlet') == 1.0
    assert f.stats['neumann']['streamline_reaches_goal'] == 1.0
    assert neumann_streamline_warning(f) is None


def test_a_room_behind_a_doorway_as_wide_as_the_robot_drains_through_it(tmp_path):
    """A room behind a 0.35 m doorway (robot radius 0.2 m, 0.05 m cells: one cell of configuration space)
    gets Neumann sources of its own, and every policy drives out of it to the goal. Without them its
    descent stalled, and pure Neumann drove out on the stagnation repair's blend with Dirichlet (543 cells
    changed, against 24 now) in 7.7 s and 9.2 s, against 5.6 s and 7.0 s."""
    from harmonic_field.maps import save_map
    from harmonic_nav.envs import custom_environment
    from harmonic_nav.headless import build_world, run_episode
    from mixing_policy.agent import FixedMixAgent
    data = np.full((60, 120), 254, np.uint8)
    data[28:33, :] = 0                      # a wall 0.25 m thick across the map
    data[28:33, 24:31] = 254                # the doorway, 7 pixels
    data[28:, 48:] = 0                      # the room: 1.2 m x 1.35 m above the wall's left part
    path = save_map(tmp_path / 'doorway.yaml', data, 0.05, (0.0, 0.0))
    room = [(0.5, 2.5), (2.0, 2.5)]
    world = build_world(custom_environment(str(path), (0.3, 0.3), room, {}))
    f = world.fields
    assert f.free[30].sum() == 1                                          # one cell of c-space
    assert f.stats['neumann'].get('dead_regions', {}).get('source_cells', 0) >= 1
    assert descent_reaches_goal(f, 'neumann') == 1.0 and f.stats['neumann']['streamline_reaches_goal'] == 1.0
    for k in (0.0, 0.5, 1.0):
        for start in room:
            r = run_episode(world.sim(), FixedMixAgent(world.controller(), k), start)
            assert r.outcome == 'goal', (k, start, r)


def test_neumann_streamlines_that_miss_the_goal_are_a_warning():
    """The solved fields say when pure Neumann cannot reach the goal from some cells; hnav prints it."""
    m = speckled(CASES['turtlebot3_world'][0], 15, 1)
    fields = compute_fields(m, CASES['turtlebot3_world'][4][0])
    frac = fields.stats['neumann']['streamline_reaches_goal']
    assert frac < 1.0
    text = neumann_streamline_warning(fields)
    failing = round((1.0 - frac) * fields.free.sum())
    assert text is not None and f'from {failing} of {int(fields.free.sum())} free cells' in text, text
    assert 'pure Neumann (k = 1)' in text
    clean = compute_fields(load_map(CASES['turtlebot3_world'][0]), CASES['turtlebot3_world'][4][0])
    assert clean.stats['neumann']['streamline_reaches_goal'] == 1.0
    assert neumann_streamline_warning(clean) is None


def test_maps_without_free_standing_obstacles_are_not_touched():
    """two_room and horseshoe have walls only: no head-on point, so the Neumann directions are unchanged."""
    for name in ('two_room', 'horseshoe'):
        m = load_map(MAPS / f'{name}.yaml')
        goal = {'two_room': (19.0, 3.0), 'horseshoe': (20.0, 2.0)}[name]
        a = compute_fields(m, goal, robot_radius=0.2)
        b = compute_fields(m, goal, robot_radius=0.2, stagnation_repair=False)
        assert a.stats['neumann']['stagnation_repair_cells'] == 0
        np.testing.assert_array_equal(a.dir_neumann, b.dir_neumann)


def test_linked_streamlines_agree_with_exact_ones_within_the_euler_steps_own_error():
    """The linked check (each streamline joins the one through a cell centre it passes within 0.05 cell
    of) against the exact one, before any repair: they differ in fewer cells than halving the exact
    check's step changes it."""
    path, _, _, _, goals, radius = CASES['turtlebot3_world']
    f = compute_fields(load_map(path), goals[0], robot_radius=radius, stagnation_repair=False)
    for which in ('dirichlet', 'neumann'):
        exact = streamline_outcome(f, which, link_tol=0.0)[f.free] == 1
        linked = streamline_outcome(f, which)[f.free] == 1
        fine = streamline_outcome(f, which, link_tol=0.0, step=0.25)[f.free] == 1
        assert (linked != exact).sum() <= max((fine != exact).sum(), 2), which


@pytest.mark.parametrize('link_tol', [0.05, 0.0])
def test_streamlines_traced_in_chunks_equal_one_pass_to_the_bit(monkeypatch, link_tol):
    """trace_streamlines takes its first steps in chunks of streamlines (each streamline's steps depend on
    its own position only): outcome and end cell equal a single pass over all of them, on a real map with
    free-standing obstacles, linked and exact, with chunks too small for the map, phases of a few steps
    (streamlines cross from phase to phase and into the joint one) and chunks to the end (live 0)."""
    from harmonic_field import checks
    path, _, _, _, goals, radius = CASES['turtlebot3_world']
    f = compute_fields(load_map(path), goals[0], robot_radius=radius, stagnation_repair=False)
    assert f.free.sum() > 5000                                    # streamlines for many chunks
    for which in ('dirichlet', 'neumann'):
        monkeypatch.setattr(checks, 'FIRST_STEPS', 0)              # one pass
        ref = checks.trace_streamlines(f.directions(which), f.free, f.goal, link_tol=link_tol)
        for first, chunk, live in ((5, 97, 97), (24, 1000, 5000), (10_000, 3000, 3000), (3, 500, 0)):
            monkeypatch.setattr(checks, 'FIRST_STEPS', first)
            monkeypatch.setattr(checks, 'CHUNK', chunk)
            monkeypatch.setattr(checks, 'CHUNK_WHILE_LIVE', live)
            got = checks.trace_streamlines(f.directions(which), f.free, f.goal, link_tol=link_tol)
            np.testing.assert_array_equal(got[0], ref[0])
            np.testing.assert_array_equal(got[1], ref[1])
        assert (ref[0][f.free] == 1).mean() > 0.99


def test_a_goal_notch_is_part_of_the_goal():
    """A free cell whose free 4-neighbours are all goal cells holds phi_N = 0 exactly (no descent): it is
    absorbed into the goal (TurtleBot3 world, goal (-1.5, 0.5): one cell)."""
    path, _, _, _, goals, radius = CASES['turtlebot3_world']
    f = compute_fields(load_map(path), goals[0], robot_radius=radius)
    assert f.stats['goal_pocket_cells'] == 1
    assert (f.phi_neumann[f.free & ~f.goal] > 0).all()


@pytest.mark.parametrize('name', ['turtlebot3_world', 'pillar_room', 'pillar_field', 'depot'])
def test_pure_controllers_arrive_from_sampled_starts(name):
    """Pure Dirichlet and pure Neumann from five sampled free starts (seeded): every start arrives, 0 crashes."""
    from harmonic_nav.envs import custom_environment
    from harmonic_nav.headless import build_world, check_starts, evaluate
    path, _, _, _, goals, _ = CASES[name]
    world = build_world(custom_environment(path, goals[0], None))
    rng = np.random.default_rng(0)
    cells = np.argwhere(world.fields.free & ~world.fields.goal & ~world.blocked)
    starts = [world.omap.center_of(int(r), int(c)) for r, c in cells[rng.choice(len(cells), 5, replace=False)]]
    check_starts(world, starts)
    for k in (0.0, 1.0):
        results = evaluate(world, k, starts)
        assert [r.outcome for r in results] == ['goal'] * 5, (k, [r.outcome for r in results])
        assert all(math.isfinite(r.time_to_goal) for r in results)


@pytest.mark.slow
def test_the_nav2_warehouse_solves_and_reaches_the_goal_everywhere():
    """1.4M free cells at 3 cm, origin (-15.1, -25): both fields, descent and streamline checks, 1.0."""
    m = load_map(NAV2 / 'warehouse.yaml')
    assert m.data.shape == (1674, 1006)
    f = compute_fields(m, (-3.15, 3.09), robot_radius=0.2)
    assert f.free.sum() > 1_000_000
    for which in ('dirichlet', 'neumann'):
        assert descent_reaches_goal(f, which) == 1.0
    assert streamline_reaches_goal(f, 'dirichlet') == 1.0
    assert f.stats['neumann']['streamline_reaches_goal'] == 1.0


def test_an_rgba_png_with_transparent_unknown_loads_like_the_pgm(tmp_path):
    """map_server's other format: the TurtleBot3 world as an RGBA PNG, unknown = alpha 0, `mode: scale`."""
    from harmonic_field.maps import obstacle_mask, occupancy_from_image
    from PIL import Image
    pgm = load_map(NAV2 / 'turtlebot3_world.yaml')
    with Image.open(NAV2 / 'turtlebot3_world.pgm') as img:
        grey = np.asarray(img)
    rgba = np.dstack([grey, grey, grey, np.where(grey == 205, 0, 255).astype(np.uint8)])
    Image.fromarray(rgba, 'RGBA').save(tmp_path / 'tb3.png')
    (tmp_path / 'tb3.yaml').write_text('image: tb3.png\nmode: scale\nresolution: 0.05\n'
                                       'origin: [-10.0, -10.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\n'
                                       'free_thresh: 0.196\n')
    png = load_map(tmp_path / 'tb3.yaml')
    np.testing.assert_array_equal(obstacle_mask(png), obstacle_mask(pgm))
    np.testing.assert_array_equal(png.data == -1, pgm.data == -1)
    with Image.open(tmp_path / 'tb3.png') as img:
        trinary = occupancy_from_image(img, free_thresh=0.196, mode='trinary')
    np.testing.assert_array_equal(trinary, pgm.data)            # alpha averaged in, as map_io does


def test_slam_walls_leave_dead_end_spurs_that_are_pruned(solved):
    """The TurtleBot3 world's jagged SLAM walls leave one-cell spurs after inflation, where the Neumann
    solution ties exactly with the only neighbour; compute_fields prunes them (descent is 1.0 above)."""
    assert solved('turtlebot3_world', 0).dead_end_cells > 0


@pytest.mark.parametrize('name', ['turtlebot3_world', 'depot', 'pillar_field'])
def test_drawn_stars_are_spread_over_the_distance_to_the_goal(name):
    """Stars drawn without --starts: one from each band of the candidates' geodesic distance to the goal
    but the nearest sixth, valid starts, the same for a seed and different for another."""
    from harmonic_field.grid import geodesic_distance
    from harmonic_nav.cli_common import STARS, random_starts
    from harmonic_nav.envs import custom_environment
    from harmonic_nav.headless import build_world, check_starts
    yaml, _, _, _, goals, _ = CASES[name]
    world = build_world(custom_environment(yaml, goals[0], [], {}))
    stars = random_starts(world, STARS, 0)
    assert len(stars) == STARS and stars == random_starts(world, STARS, 0) != random_starts(world, STARS, 1)
    check_starts(world, stars)                                 # raises on an invalid start
    f = world.fields
    ok = f.free & ~f.goal & ~world.blocked
    dist = geodesic_distance(f.free, f.goal)
    edges = np.cumsum([len(b) for b in np.array_split(np.arange(ok.sum()), STARS + 1)])[:-1]
    cut = np.sort(dist[ok])[edges]                             # the distance where each far band begins
    star_dist = [dist[world.omap.cell_of(*s)] for s in stars]
    for i, d in enumerate(star_dist):                          # star i lies in band i + 1 (edges inclusive)
        assert cut[i] <= d <= (cut[i + 1] if i + 1 < STARS else np.inf), (i, d, cut)


def test_a_start_in_an_obstacle_says_what_is_there_and_the_nearest_free_cell():
    """A start in a pillar's unknown core of turtlebot3_world is refused as a goal there is, with the reason."""
    from harmonic_nav.envs import EnvError, custom_environment
    from harmonic_nav.headless import build_world, check_starts
    world = build_world(custom_environment(CASES['turtlebot3_world'][0], (-1.5, 0.5), [], {}))
    with pytest.raises(EnvError, match=r'^start \(0\.0, 0\.0\) lies in an obstacle of the configuration space '
                                       r'\(robot_radius 0\.2 m\): in unknown space .*; the nearest free cell is '
                                       r'\(-0\.275, -0\.175\)$'):
        check_starts(world, [(0.0, 0.0)])
    check_starts(world, [(-0.275, -0.175)])                   # the cell it names is a valid start


def test_the_stall_survey_counts_the_stalls_the_creep_removes():
    """tools/stall_survey.py on the TurtleBot3 world with 40 speckles (seed 1), three random goals (two of
    them refused by the fields): without the creep one Dirichlet and one Neumann trial of five stand still
    in front of a gap, with it all five of each arrive; nothing crashes; the JSON counts every trial once."""
    proc = subprocess.run([sys.executable, str(ROOT / 'tools' / 'stall_survey.py'),
                           str(ROOT / 'config' / 'maps' / 'nav2' / 'turtlebot3_world.yaml'), '--goals', '3',
                           '--speckle', '40', '--speckle-seed', '1'], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.splitlines()[-1])
    got = {key: (t['goal'], t['stood_still'], t['crash']) for key, t in out['totals'].items()}
    assert got == {'dirichlet, creep': (5, 0, 0), 'dirichlet, no creep': (4, 1, 0),
                   'neumann, creep': (5, 0, 0), 'neumann, no creep': (4, 1, 0)}, got
    assert all(t['trials'] == t['goal'] + t['timeout'] + t['crash'] == 5 for t in out['totals'].values())
    assert out['goals_skipped'] == 2 and 'skipped' in proc.stderr
