"""The shipped maps are exactly what tools/make_maps.py writes, and the environments are sane."""
import importlib.util
from pathlib import Path

import pytest
from harmonic_field.maps import load_map
from harmonic_nav.envs import known_environments, load_environment
from harmonic_nav.headless import build_world, check_starts

ROOT = Path(__file__).resolve().parents[1]


def test_committed_maps_match_generator(tmp_path):
    spec = importlib.util.spec_from_file_location('make_maps', ROOT / 'tools' / 'make_maps.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    for path in mod.write_all(tmp_path):
        assert path.read_bytes() == (ROOT / 'config' / 'maps' / path.name).read_bytes(), path.name


@pytest.mark.parametrize('name', ['two_room', 'horseshoe'])
def test_environment_has_goal_and_4_to_6_stars(name):
    assert name in known_environments()
    env = load_environment(name)
    assert 4 <= len(env.starts) <= 6
    omap = load_map(env.map_yaml)
    assert omap.shape == (64, 128)
    world = build_world(env)
    check_starts(world, env.starts)          # raises if a star is in a wall or cut off
    assert world.fields.cut_off_cells == 0
