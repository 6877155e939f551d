"""Map loader: Nav2 map_server semantics on small images made here with Pillow; the writer, read back."""
import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal
from PIL import Image

try:
    import harmonic_field  # noqa: F401
except ImportError:  # running from a source checkout without colcon
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harmonic_field.maps import (FREE_PIXEL, OCCUPIED_PIXEL, UNKNOWN_PIXEL, MapError, OccupancyMap, load_map,
                                 obstacle_mask, occupancy_from_image, pgm_bytes, save_map)

GOOD = {
    'resolution': 0.05,
    'origin': '[0.0, 0.0, 0.0]',
    'negate': 0,
    'occupied_thresh': 0.65,
    'free_thresh': 0.25,
}


def write_yaml(folder, image_name='map.pgm', drop=(), **overrides):
    keys = dict(GOOD, image=image_name)
    keys.update(overrides)
    lines = [f'{k}: {v}' for k, v in keys.items() if k not in drop]
    path = Path(folder) / 'map.yaml'
    path.write_text('\n'.join(lines) + '\n')
    return path


def save(folder, pixels, name='map.pgm', mode=None):
    Image.fromarray(np.asarray(pixels, np.uint8), mode=mode).save(Path(folder) / name)
    return name


def nav2_trinary(v, negate=False, occ_th=0.65, free_th=0.25):
    """Reference: map_io.cpp for one grey 8-bit value, written out longhand."""
    shade = (257.0 * v) / 65535.0
    occ = shade if negate else 1.0 - shade
    if occ_th < occ:
        return 100
    if occ < free_th:
        return 0
    return -1


# ----------------------------------------------------------------------------- values


def test_trinary_values_and_row_flip(tmp_path):
    pixels = np.array([[0, 255, 128, 254],
                       [255, 255, 0, 100]], np.uint8)  # image row 0 = top
    write_yaml(tmp_path, save(tmp_path, pixels))
    m = load_map(tmp_path / 'map.yaml')
    assert m.data.dtype == np.int8
    assert m.shape == (2, 4)
    # grid row 0 is the image's bottom row
    assert_array_equal(m.data, [[0, 0, 100, -1], [100, 0, -1, 0]])


def test_trinary_thresholds_are_strict_like_nav2(tmp_path):
    values = np.arange(256, dtype=np.uint8).reshape(16, 16)
    write_yaml(tmp_path, save(tmp_path, values))
    m = load_map(tmp_path / 'map.yaml')
    expected = np.array([[nav2_trinary(int(v)) for v in row] for row in values[::-1]])
    assert_array_equal(m.data, expected)
    # around the default thresholds: occ = 1 - v/255
    flat = dict(zip(values[::-1].ravel().tolist(), m.data.ravel().tolist()))
    assert flat[89] == 100 and flat[90] == -1     # 0.6510 > 0.65 ; 0.6471 is not
    assert flat[191] == -1 and flat[192] == 0     # 0.2510 is not < 0.25 ; 0.2471 is


@pytest.mark.parametrize('negate', ['1', 'true'])
def test_negate_swaps_black_and_white(tmp_path, negate):
    write_yaml(tmp_path, save(tmp_path, [[0, 255]]), negate=negate)
    assert_array_equal(load_map(tmp_path / 'map.yaml').data, [[0, 100]])


def test_negate_false_spelled_as_bool(tmp_path):
    write_yaml(tmp_path, save(tmp_path, [[0, 255]]), negate='false')
    assert_array_equal(load_map(tmp_path / 'map.yaml').data, [[100, 0]])


def test_origin_and_geometry(tmp_path):
    write_yaml(tmp_path, save(tmp_path, np.full((3, 5), 255)), origin='[-3.5, 2.0, 0.0]',
               resolution=0.5)
    m = load_map(tmp_path / 'map.yaml')
    assert m.origin == (-3.5, 2.0)
    assert m.resolution == 0.5
    assert (m.width_m, m.height_m) == (2.5, 1.5)
    assert m.cell_of(-3.5, 2.0) == (0, 0)
    assert m.cell_of(-1.01, 3.49) == (2, 4)
    assert m.center_of(2, 4) == (-1.25, 3.25)
    assert not m.contains(-1.0, 3.0)      # right edge excluded
    assert not m.contains(-3.6, 2.5)
    with pytest.raises(ValueError, match='outside the map'):
        m.cell_of(0.0, 0.0)


def test_pgm_with_comment_lines(tmp_path):
    # P5 (binary) with a comment in the header, as written by map_saver
    body = bytes([0, 255, 255, 205, 255, 0])
    (tmp_path / 'binary.pgm').write_bytes(b'P5\n# CREATOR: map_saver.cpp 0.050 m/pix\n3 2\n255\n' + body)
    # map_saver writes unknown as 205 and free_thresh 0.196: occ = 50/255 = 0.19608 -> unknown
    write_yaml(tmp_path, 'binary.pgm', free_thresh=0.196)
    assert_array_equal(load_map(tmp_path / 'map.yaml').data, [[-1, 0, 100], [100, 0, 0]])
    # P2 (ASCII) with comments between the header fields
    (tmp_path / 'ascii.pgm').write_text('P2\n# one\n3 2\n# two\n255\n0 255 255\n205 255 0\n')
    write_yaml(tmp_path, 'ascii.pgm', free_thresh=0.196)
    assert_array_equal(load_map(tmp_path / 'map.yaml').data, [[-1, 0, 100], [100, 0, 0]])


def test_png_alpha_trinary_averages_alpha_in(tmp_path):
    # map_io.cpp (trinary): channels R, G, B and alpha (255 = opaque) are averaged
    rgba = np.array([[[255, 255, 255, 255], [255, 255, 255, 0], [0, 0, 0, 0], [255, 255, 255, 100]]],
                    np.uint8)
    write_yaml(tmp_path, save(tmp_path, rgba, 'map.png', 'RGBA'))
    # white opaque: free; white transparent: shade 0.75 -> occ 0.25, not < 0.25 -> unknown;
    # black transparent: occupied; white alpha 100: shade (765 + 100) / 1020 -> occ 0.152 -> free
    assert_array_equal(load_map(tmp_path / 'map.yaml').data, [[0, -1, 100, 0]])


def test_grey_alpha_png_uses_three_grey_channels_plus_alpha(tmp_path):
    # Magick reports R = G = B = grey, so the trinary mean is (3 * grey + alpha) / 4:
    # grey 100, alpha 0 -> shade 75/255 -> occ 0.706. A (grey + alpha) / 2 mean would give
    # occ 0.804; occupied_thresh 0.72 separates the two readings.
    la = np.array([[[100, 0], [200, 255]]], np.uint8)
    write_yaml(tmp_path, save(tmp_path, la, 'map.png', 'LA'), occupied_thresh=0.72)
    assert_array_equal(load_map(tmp_path / 'map.yaml').data, [[-1, 0]])


def test_scale_mode(tmp_path):
    values = np.array([[0, 40, 100, 150, 190, 200, 255]], np.uint8)
    write_yaml(tmp_path, save(tmp_path, values), mode='scale')
    m = load_map(tmp_path / 'map.yaml')
    occ = 1.0 - values[0] / 255.0
    expected = np.where(occ > 0.65, 100, np.where(occ < 0.25, 0, np.rint((occ - 0.25) / 0.4 * 100)))
    assert_array_equal(m.data[0], expected)
    assert m.data[0].tolist() == [100, 100, 89, 40, 1, 0, 0]


def test_scale_mode_non_opaque_is_unknown(tmp_path):
    rgba = np.array([[[255, 255, 255, 255], [255, 255, 255, 254], [0, 0, 0, 0], [128, 128, 128, 255]]],
                    np.uint8)
    write_yaml(tmp_path, save(tmp_path, rgba, 'map.png', 'RGBA'), mode='Scale')
    assert_array_equal(load_map(tmp_path / 'map.yaml').data, [[0, -1, -1, 62]])


def test_raw_mode(tmp_path):
    values = np.array([[0, 1, 65, 100, 101, 255]], np.uint8)
    write_yaml(tmp_path, save(tmp_path, values), mode='raw', negate=1)
    assert_array_equal(load_map(tmp_path / 'map.yaml').data, [[0, 1, 65, 100, -1, -1]])


def test_rgb_channels_are_averaged():
    rgb = np.array([[[255, 0, 0], [255, 255, 0], [30, 60, 90]]], np.uint8)
    got = occupancy_from_image(Image.fromarray(rgb, 'RGB'))
    # mean 85 -> occ 0.667 -> 100 ; mean 170 -> occ 0.333 -> -1 ; mean 60 -> 100
    assert_array_equal(got, [[100, -1, 100]])


def test_sixteen_bit_pgm(tmp_path):
    raw = np.array([[0, 65535]], '>u2').tobytes()
    (tmp_path / 'deep.pgm').write_bytes(b'P5\n2 1\n65535\n' + raw)
    write_yaml(tmp_path, 'deep.pgm')
    assert_array_equal(load_map(tmp_path / 'map.yaml').data, [[100, 0]])


def test_image_relative_to_yaml_folder_and_absolute(tmp_path, monkeypatch):
    sub = tmp_path / 'maps'
    sub.mkdir()
    save(sub, [[0]])
    write_yaml(sub, 'map.pgm')
    monkeypatch.chdir(tmp_path)
    assert load_map('maps/map.yaml').data.tolist() == [[100]]
    write_yaml(sub, str(sub / 'map.pgm'))
    assert load_map(sub / 'map.yaml').data.tolist() == [[100]]


def test_obstacle_mask_counts_unknown_and_lethal():
    m = OccupancyMap(np.array([[-1, 0, 64, 65, 100]], np.int8), 1.0, (0.0, 0.0))
    assert obstacle_mask(m).tolist() == [[True, False, False, True, True]]


def test_occupancy_map_validates_and_is_read_only():
    m = OccupancyMap(np.zeros((2, 2), np.int16), 0.1, (0, 0))
    assert m.data.dtype == np.int8
    with pytest.raises(ValueError):
        m.data[0, 0] = 1
    with pytest.raises(ValueError, match='resolution'):
        OccupancyMap(np.zeros((2, 2), np.int8), 0.0, (0, 0))
    with pytest.raises(ValueError, match='-1..100'):
        OccupancyMap(np.full((2, 2), 101), 0.1, (0, 0))
    with pytest.raises(ValueError, match='integer'):
        OccupancyMap(np.zeros((2, 2)), 0.1, (0, 0))
    with pytest.raises(ValueError, match='origin'):
        OccupancyMap(np.zeros((2, 2), np.int8), 0.1, (0, math.nan))


# ----------------------------------------------------------------------------- errors


def assert_map_error(path, *fragments):
    with pytest.raises(MapError) as info:
        load_map(path)
    message = str(info.value)
    assert '\n' not in message, message
    assert str(path) in message, message
    for fragment in fragments:
        assert fragment in message, message
    return message


def test_missing_yaml(tmp_path):
    assert_map_error(tmp_path / 'nope.yaml', 'does not exist')


def test_unreadable_yaml(tmp_path):
    path = tmp_path / 'map.yaml'
    path.write_text('image: [unclosed\nresolution: 0.05\n')
    assert_map_error(path, 'cannot read map YAML')
    path.write_text('- just\n- a list\n')
    assert_map_error(path, 'mapping')


@pytest.mark.parametrize('key', ['image', 'resolution', 'origin', 'negate', 'occupied_thresh',
                                 'free_thresh'])
def test_missing_key(tmp_path, key):
    save(tmp_path, [[255]])
    assert_map_error(write_yaml(tmp_path, drop=(key,)), f"missing key '{key}'")


def test_mode_defaults_to_trinary(tmp_path):
    write_yaml(tmp_path, save(tmp_path, [[128]]))
    assert load_map(tmp_path / 'map.yaml').data.tolist() == [[-1]]


def test_image_missing(tmp_path):
    assert_map_error(write_yaml(tmp_path, 'absent.pgm'), 'absent.pgm', 'does not exist')


def test_image_unreadable(tmp_path):
    (tmp_path / 'junk.png').write_bytes(b'this is not an image at all')
    assert_map_error(write_yaml(tmp_path, 'junk.png'), 'cannot read image', 'junk.png')


def test_image_truncated(tmp_path):
    save(tmp_path, np.random.default_rng(0).integers(0, 255, (64, 64)), 'full.png')
    data = (tmp_path / 'full.png').read_bytes()
    (tmp_path / 'cut.png').write_bytes(data[: len(data) // 2])
    assert_map_error(write_yaml(tmp_path, 'cut.png'), 'cannot read image', 'cut.png')
    (tmp_path / 'cut.pgm').write_bytes(b'P5\n10 10\n255\n' + bytes(50))
    assert_map_error(write_yaml(tmp_path, 'cut.pgm'), 'cannot read image', 'cut.pgm')


@pytest.mark.parametrize('value', ['0', '-0.05', '.nan', '.inf', 'fast'])
def test_bad_resolution(tmp_path, value):
    save(tmp_path, [[255]])
    assert_map_error(write_yaml(tmp_path, resolution=value), 'resolution')


@pytest.mark.parametrize('value', ['[0.0, 0.0]', '[0.0, 0.0, 0.0, 0.0]', '[.nan, 0.0, 0.0]',
                                   '[0.0, .inf, 0.0]', '3.0', '[a, b, c]'])
def test_bad_origin(tmp_path, value):
    save(tmp_path, [[255]])
    assert_map_error(write_yaml(tmp_path, origin=value), 'origin')


def test_non_zero_yaw_is_refused(tmp_path):
    save(tmp_path, [[255]])
    assert_map_error(write_yaml(tmp_path, origin='[0.0, 0.0, 0.1]'), 'origin yaw must be 0')


@pytest.mark.parametrize('overrides, fragment', [
    ({'occupied_thresh': 1.5}, 'occupied_thresh must lie in [0, 1]'),
    ({'free_thresh': -0.1}, 'free_thresh must lie in [0, 1]'),
    ({'free_thresh': 0.65}, 'must be smaller than'),
    ({'free_thresh': 0.7}, 'must be smaller than'),
    ({'occupied_thresh': 'high'}, 'must be a number'),
])
def test_bad_thresholds(tmp_path, overrides, fragment):
    save(tmp_path, [[255]])
    assert_map_error(write_yaml(tmp_path, **overrides), fragment)


def test_unknown_mode(tmp_path):
    save(tmp_path, [[255]])
    assert_map_error(write_yaml(tmp_path, mode='ternary'), "unknown mode 'ternary'")


@pytest.mark.parametrize('value', ['2', '-1', 'maybe'])
def test_bad_negate(tmp_path, value):
    save(tmp_path, [[255]])
    assert_map_error(write_yaml(tmp_path, negate=value), 'negate')


def test_empty_image_name(tmp_path):
    assert_map_error(write_yaml(tmp_path, "''"), 'image')


def test_loader_does_not_depend_on_cwd(tmp_path, monkeypatch):
    write_yaml(tmp_path, save(tmp_path, [[0, 255]]))
    elsewhere = tmp_path / 'elsewhere'
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert load_map(os.path.join('..', 'map.yaml')).data.tolist() == [[100, 0]]


# ----------------------------------------------------------------------------- the writer


@pytest.mark.parametrize('free_thresh, unknown_reads', [(0.196, -1), (0.25, 0)])
def test_save_map_round_trips_through_load_map(tmp_path, free_thresh, unknown_reads):
    rng = np.random.default_rng(3)
    pixels = rng.choice(np.array([OCCUPIED_PIXEL, UNKNOWN_PIXEL, FREE_PIXEL], np.uint8), size=(37, 53))
    pixels[-1, 0] = OCCUPIED_PIXEL                     # the top-left of the image
    path = save_map(tmp_path / 'sub' / 'saved.yaml', pixels, 0.05, (-2.5, 1.25), free_thresh=free_thresh)
    assert path == tmp_path / 'sub' / 'saved.yaml' and (tmp_path / 'sub' / 'saved.pgm').is_file()
    m = load_map(path)
    expected = np.where(pixels == OCCUPIED_PIXEL, 100, np.where(pixels == FREE_PIXEL, 0, unknown_reads))
    assert_array_equal(m.data, expected)
    assert m.resolution == float(np.float32(0.05)) and m.origin == (-2.5, 1.25)
    with Image.open(tmp_path / 'sub' / 'saved.pgm') as image:      # image row 0 is the top of the map
        assert image.mode == 'L' and image.size == (53, 37)
        assert_array_equal(np.asarray(image), pixels[::-1])


def test_save_map_writes_what_map_saver_writes(tmp_path):
    pixels = np.full((2, 3), FREE_PIXEL, np.uint8)
    pixels[0, 0] = OCCUPIED_PIXEL
    path = save_map(tmp_path / 'm.yaml', pixels, 0.2, creator='test')
    assert (tmp_path / 'm.pgm').read_bytes() == b'P5\n# CREATOR: test 0.200 m/pix\n3 2\n255\n' + bytes(
        [254, 254, 254, 0, 254, 254])
    assert path.read_text() == ('image: m.pgm\nmode: trinary\nresolution: 0.2\norigin: [0.0, 0.0, 0.0]\n'
                                'negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.25\n')
    assert load_map(path).data.tolist() == [[100, 0, 0], [0, 0, 0]]


@pytest.mark.parametrize('pixels, comment, fragment', [
    (np.zeros((2, 2), np.int16), None, 'uint8'),
    (np.zeros(4, np.uint8), None, '2-D'),
    (np.zeros((0, 3), np.uint8), None, 'non-empty'),
    (np.zeros((2, 2), np.uint8), 'two\nlines', 'one line'),
])
def test_pgm_bytes_refuses_what_it_cannot_write(pixels, comment, fragment):
    with pytest.raises(ValueError, match=fragment):
        pgm_bytes(pixels, comment=comment)
