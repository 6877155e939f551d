"""known_bounds (issue 13): the part of a map the figures and the rerun views frame, the known cells with a margin."""
from pathlib import Path

import numpy as np
import pytest
from harmonic_field.maps import KNOWN_MARGIN_MIN_M, OccupancyMap, known_bounds, load_map
from harmonic_nav.recording import MapGeometry

ROOT = Path(__file__).resolve().parents[1]


def island(rows=384, cols=384, res=0.05, origin=(-10.0, -10.0), r=(147, 252), c=(141, 255)) -> OccupancyMap:
    """A mostly unknown map (the TurtleBot3 world's layout): known cells rows r[0]..r[1]-1, cols c[0]..c[1]-1."""
    d = np.full((rows, cols), -1, np.int8)
    d[r[0]:r[1], c[0]:c[1]] = 0
    d[r[0], c[0]:c[1]] = 100          # a wall is known too
    return OccupancyMap(d, res, origin)


def test_mostly_unknown_map_with_negative_origin_is_cropped_to_its_known_cells_and_half_a_metre():
    m = island()
    x0, x1, y0, y1 = m.known_bounds()
    # known x: -10 + 141 * 0.05 = -2.95 .. -10 + 255 * 0.05 = 2.75; y: -2.65 .. 2.6; 5% of 5.7 m < 0.5 m
    assert (x0, x1, y0, y1) == pytest.approx((-3.45, 3.25, -3.15, 3.1), abs=1e-9)
    assert m.known_bounds() == known_bounds(m.data, m.resolution, m.origin)
    # never beyond the map
    assert m.origin[0] <= x0 < x1 <= m.origin[0] + m.width_m
    assert m.origin[1] <= y0 < y1 <= m.origin[1] + m.height_m


def test_the_margin_is_five_percent_of_a_large_known_area_and_can_be_given():
    m = island(rows=600, cols=600, res=0.1, origin=(-30.0, -20.0), r=(100, 300), c=(50, 450))   # 40 m x 20 m known
    assert m.known_bounds() == pytest.approx((-27.0, 17.0, -12.0, 12.0), abs=1e-9)             # 5% of 40 m = 2 m
    assert m.known_bounds(0.0) == pytest.approx((-25.0, 15.0, -10.0, 10.0), abs=1e-9)
    assert m.known_bounds(margin=1.0) == pytest.approx((-26.0, 16.0, -11.0, 11.0), abs=1e-9)
    for bad in (-0.1, float('nan'), float('inf')):
        with pytest.raises(ValueError, match='margin'):
            m.known_bounds(bad)


def test_the_margin_stops_at_the_edges_of_the_map():
    m = island(rows=40, cols=60, res=0.05, origin=(-1.0, -2.0), r=(2, 40), c=(0, 55))   # touches left and top
    x0, x1, y0, y1 = m.known_bounds()
    assert (x0, y1) == (m.origin[0], m.origin[1] + m.height_m)           # the map's own edges, bit for bit
    assert x1 == m.origin[0] + m.width_m                                 # 55 cells + 0.5 m > 60 cells: clipped
    assert y0 == m.origin[1]                                             # 2 cells + 0.5 m below: clipped


@pytest.mark.parametrize('origin', [(0.0, 0.0), (-15.1, -25.0), (3.3, -7.7)])
def test_a_fully_known_map_is_the_whole_map(origin):
    m = OccupancyMap(np.zeros((37, 53), np.int8), 0.03, origin)
    full = (m.origin[0], m.origin[0] + 53 * m.resolution, m.origin[1], m.origin[1] + 37 * m.resolution)
    assert m.known_bounds() == full
    geo = MapGeometry(37, 53, m.resolution, m.origin)
    assert geo.px_bounds(full) == ((0.0, 53.0), (0.0, 37.0))
    assert geo.known_view(m.data) is None                # the rerun views keep their own framing


def test_a_map_with_no_known_cell_is_the_whole_map():
    m = OccupancyMap(np.full((8, 9), -1, np.int8), 0.5, (-2.0, -2.0))
    assert m.known_bounds() == (-2.0, 2.5, -2.0, 2.0)


@pytest.mark.parametrize('name', ['two_room', 'horseshoe', 'office'])
def test_shipped_fully_known_maps_are_drawn_whole(name):
    m = load_map(ROOT / 'config' / 'maps' / f'{name}.yaml')
    rows, cols = m.shape
    assert m.known_bounds() == (m.origin[0], m.origin[0] + cols * m.resolution,
                                m.origin[1], m.origin[1] + rows * m.resolution)
    assert MapGeometry(rows, cols, m.resolution, m.origin).known_view(m.data) is None


def test_pixel_box_of_the_known_area():
    """World bounds -> image pixels (y down from the top row), as the figures and the rerun views use them."""
    m = island()
    geo = MapGeometry(384, 384, m.resolution, m.origin)
    (left, right), (top, bottom) = geo.px_bounds(m.known_bounds())
    margin = KNOWN_MARGIN_MIN_M / m.resolution                           # 10 cells
    assert (left, right) == pytest.approx((141 - margin, 255 + margin))
    assert (top, bottom) == pytest.approx((384 - 252 - margin, 384 - 147 + margin))
    assert geo.known_view(m.data) == ((left, right), (top, bottom))


def test_the_figures_axes_are_in_the_map_frames_metres():
    """The figures draw a map in pixels; their ticks say where in the map frame (metres, as --goal and
    --starts take them): on the TurtleBot3 world's island, negative coordinates, at the pixels of those
    coordinates."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from harmonic_nav.figures import map_axes
    m = island()
    geo = MapGeometry(384, 384, m.resolution, m.origin)
    fig, ax = plt.subplots()
    try:
        map_axes(ax, m, geo)
        xs = [float(t.get_text().replace('\u2212', '-')) for t in ax.get_xticklabels()]
        ys = [float(t.get_text().replace('\u2212', '-')) for t in ax.get_yticklabels()]
        assert xs == [-2.0, 0.0, 2.0] and ys == [-2.0, 0.0, 2.0]         # known x -3.45..3.25, y -3.15..3.1
        assert np.allclose(ax.get_xticks(), [(x + 10.0) / 0.05 for x in xs])
        assert np.allclose(ax.get_yticks(), [384 - (y + 10.0) / 0.05 for y in ys])     # image y grows down
        assert ax.get_xlabel() == 'x (m)' and ax.get_ylabel() == 'y (m)'
    finally:
        plt.close(fig)
