"""The Nav2-like stand-in maps (config/maps/nav2_like/) load and solve like real Nav2 maps.

They are synthetic imitations of nav2_bringup's turtlebot3_world and depot maps, written by
tools/make_realistic_maps.py (see the README next to them).
"""
import importlib.util
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image
from scipy import ndimage

from harmonic_field.fields import compute_fields, descent_reaches_goal
from harmonic_field.grid import inflate
from harmonic_field.maps import load_map, obstacle_mask, occupancy_from_image

ROOT = Path(__file__).resolve().parents[1]
MAPS = ROOT / 'config' / 'maps' / 'nav2_like'
ROBOT_RADIUS = 0.1
TB3_GOAL = (0.55, -0.55)     # between the pillars of the hexagon's lower-right quarter
DEPOT_GOAL = (-9.0, -1.5)    # in the aisle between the first and second rack rows


def _generator():
    spec = importlib.util.spec_from_file_location('make_realistic_maps',
                                                  ROOT / 'tools' / 'make_realistic_maps.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_committed_files_match_generator(tmp_path):
    # The PNG is compared byte for byte too: its zlib stream depends on the Pillow build, which
    # requirements.txt pins. After a Pillow upgrade, regenerate with tools/make_realistic_maps.py.
    written = _generator().write_all(tmp_path)
    assert {p.name for p in written} == {p.name for p in MAPS.iterdir()}
    for path in written:
        assert path.read_bytes() == (MAPS / path.name).read_bytes(), path.name


def test_pgm_header_and_pixels_as_map_saver_writes_them():
    for name, res in (('tb3_world_like', '0.050'), ('depot_like', '0.040')):
        raw = (MAPS / f'{name}.pgm').read_bytes()
        assert raw.startswith(f'P5\n# CREATOR: map_saver.cpp {res} m/pix\n'.encode())
        with Image.open(MAPS / f'{name}.pgm') as img:
            values = set(np.unique(np.asarray(img)).tolist())
        assert values == {0, 205, 254}, name
    assert (MAPS / 'tb3_world_like.pgm').read_bytes()[:52] == (
        b'P5\n# CREATOR: map_saver.cpp 0.050 m/pix\n384 384\n255\n')


@pytest.mark.parametrize('name', ['tb3_world_like', 'tb3_world_like_alpha', 'depot_like'])
def test_map_loads_with_yaml_geometry(name):
    doc = yaml.safe_load((MAPS / f'{name}.yaml').read_text())
    omap = load_map(MAPS / f'{name}.yaml')
    with Image.open(MAPS / doc['image']) as img:
        cols, rows = img.size
    assert omap.shape == (rows, cols)
    assert omap.resolution == float(np.float32(doc['resolution']))   # float32, as in OccupancyGrid
    assert omap.origin == tuple(doc['origin'][:2])
    assert set(np.unique(omap.data).tolist()) == {-1, 0, 100}


FIELD_CASES = {'tb3_world_like': dict(goal_xy=TB3_GOAL, goal_radius=0.2),
               'depot_like': dict(goal_xy=DEPOT_GOAL, goal_radius=0.3)}


@pytest.fixture(scope='module', params=sorted(FIELD_CASES))
def solved(request):
    """(name, map, fields, seconds) for each map, solved once per module with robot_radius 0.1."""
    omap = load_map(MAPS / f'{request.param}.yaml')
    t0 = time.perf_counter()
    fields = compute_fields(omap, **FIELD_CASES[request.param], robot_radius=ROBOT_RADIUS)
    return request.param, omap, fields, time.perf_counter() - t0


def test_tb3_world_like_geometry():
    omap = load_map(MAPS / 'tb3_world_like.yaml')
    assert omap.shape == (384, 384)
    assert omap.data[omap.cell_of(0.0, 0.0)] == 100            # the centre pillar
    assert omap.data[omap.cell_of(0.0, 2.0)] == 0              # inside the hexagon
    assert omap.data[omap.cell_of(0.0, 2.6)] == -1             # beyond the wall
    assert omap.data[omap.cell_of(-8.0, 8.0)] == -1


def test_cut_off_islands(solved):
    name, omap, fields, seconds = solved
    cspace_free = ~inflate(obstacle_mask(omap), ROBOT_RADIUS, omap.resolution)
    labels, count = ndimage.label(cspace_free)                  # 4-connected components
    assert labels[omap.cell_of(*fields.goal_xy)] > 0
    assert fields.cut_off_cells + fields.dead_end_cells == int((cspace_free & ~fields.free).sum())
    if name == 'tb3_world_like':
        assert count == 1 and fields.cut_off_cells == 0
    else:                                                       # rack flue spaces and the cage
        assert count - 1 >= 3 and fields.cut_off_cells > 0
    assert seconds < 30.0, f'{name}: fields took {seconds:.1f} s'  # depot ~2-3 s; generous for CI


def test_dirichlet_descent_reaches_goal(solved):
    assert descent_reaches_goal(solved[2], 'dirichlet') == 1.0


def test_neumann_descent_reaches_goal(solved):
    """Jagged (SLAM-like) walls leave one-cell dead-end spurs after inflation, where the discrete
    Neumann solution ties exactly with the only neighbour; compute_fields prunes them."""
    name, fields = solved[0], solved[2]
    if name == 'depot_like':
        assert fields.dead_end_cells > 0, 'the depot is meant to have dead-end spurs'
    assert descent_reaches_goal(fields, 'neumann') == 1.0


def test_alpha_png_obstacles_equal_pgm():
    pgm = load_map(MAPS / 'tb3_world_like.yaml')
    png = load_map(MAPS / 'tb3_world_like_alpha.yaml')          # mode: scale, unknown = alpha 0
    with Image.open(MAPS / 'tb3_world_like_alpha.png') as img:
        assert img.mode == 'RGBA'
        alpha = np.asarray(img)[..., 3]
        trinary = occupancy_from_image(img, free_thresh=0.196, mode='trinary')
    assert set(np.unique(alpha).tolist()) == {0, 255}
    np.testing.assert_array_equal(obstacle_mask(png), obstacle_mask(pgm))
    np.testing.assert_array_equal(png.data, pgm.data)
    np.testing.assert_array_equal(trinary, pgm.data)            # alpha averaged in, as map_io does
