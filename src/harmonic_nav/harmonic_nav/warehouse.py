"""A deterministic warehouse floor plan (Nav2 map) for the large-map benchmarks; ROS-free.

The full-size map is 1000 rows x 1700 columns at 0.03 m (51 m x 30 m, 1.7 million cells), too
large to commit, so it is generated on demand (``benchmarks/scaling.py`` writes it under ``runs/``)::

    python -m harmonic_nav.warehouse --out runs/warehouse            # full size
    python -m harmonic_nav.warehouse --out /tmp/wh --scale 0.25      # 250 x 425 at 0.12 m

The layout is fixed in metres; ``scale`` only changes the resolution (``0.03 / scale``) and the
grid (``round(1000 * scale)`` x ``round(1700 * scale)``), and every wall keeps at least one cell,
so a reduced map has the same rooms, aisles and islands. No random numbers: the same call gives
the same grid, byte for byte.

Content (x along the 51 m, y along the 30 m, origin at the lower-left corner):

* a building wall (0.24 m) and, below it, a fenced loading apron (y < 2.4 m) reached through
  five 3 m dock doors; a dock leveller pit (a closed box) in front of each door;
* an office block in the upper-left corner: four rooms off a 1.5 m corridor, 0.9 m doors;
* a rack area: 7 single-deep rack rows (1.0 m deep, 2.2 m aisles, 17 m long) in two blocks
  split by a 2.5 m cross aisle, each rack a row of 1.35 m pallet positions whose outline is
  steel (occupied) and whose inside is free floor behind the beams: every position is an
  enclosed free region, cut off from the floor (an island);
* a wire-mesh locker cage (6 x 10 closed lockers, each an island) and a row of empty EUR
  pallets (hollow outlines, islands) on the open floor;
* building columns (0.4 m square) on a 6 m grid where they do not hit anything else;
* unknown (grey) cells under the office desks, as a scan leaves them.

:func:`warehouse_grid` returns the trinary pixels (map_saver values), :func:`warehouse_map`
an :class:`~harmonic_field.maps.OccupancyMap`, and :func:`write_warehouse` a Nav2 map
(PGM + YAML) that :func:`harmonic_field.maps.load_map` reads back to the same grid.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from harmonic_field.maps import FREE_PIXEL, OCCUPIED_PIXEL, UNKNOWN_PIXEL, OccupancyMap, save_map

__all__ = ['FULL_SHAPE', 'FULL_RESOLUTION', 'GOAL_XY', 'ISLANDS_MIN', 'warehouse_grid',
           'warehouse_map', 'write_warehouse']

OCC, UNKNOWN, FREE = OCCUPIED_PIXEL, UNKNOWN_PIXEL, FREE_PIXEL   # map_saver's trinary pixel values
FULL_SHAPE = (1000, 1700)               # rows (y), cols (x)
FULL_RESOLUTION = 0.03                  # m per cell at scale 1
WIDTH_M = FULL_SHAPE[1] * FULL_RESOLUTION   # 51 m
HEIGHT_M = FULL_SHAPE[0] * FULL_RESOLUTION  # 30 m
#: A goal on the main floor, in front of the middle dock door (metres, map frame).
GOAL_XY = (25.5, 4.0)
#: The layout has at least this many enclosed free regions not connected to the main floor.
ISLANDS_MIN = 200

WALL = 0.24        # building wall
STEEL = 0.08       # rack frame, cage mesh, pallet boards


class _Canvas:
    """Trinary pixel grid (row 0 = bottom) drawn with axis-aligned boxes given in metres."""

    def __init__(self, scale: float):
        self.res = FULL_RESOLUTION / scale
        self.rows = int(round(FULL_SHAPE[0] * scale))
        self.cols = int(round(FULL_SHAPE[1] * scale))
        self.img = np.full((self.rows, self.cols), UNKNOWN, np.uint8)

    def _span(self, lo, hi, n):
        """Cells whose centres lie in [lo, hi] metres; at least the one nearest to the middle."""
        a = math.ceil(lo / self.res - 0.5)
        b = math.floor(hi / self.res - 0.5)
        if b < a:
            a = b = int(math.floor((lo + hi) / 2.0 / self.res))
        return slice(max(0, a), min(n, b + 1))

    def box(self, x0, y0, x1, y1, value=OCC):
        self.img[self._span(y0, y1, self.rows), self._span(x0, x1, self.cols)] = value

    def outline(self, x0, y0, x1, y1, thick, inside=None):
        """A closed rectangular outline ``thick`` metres wide; its inside set to ``inside``."""
        if inside is not None:
            self.box(x0, y0, x1, y1, inside)
        self.box(x0, y0, x1, y0 + thick)
        self.box(x0, y1 - thick, x1, y1)
        self.box(x0, y0, x0 + thick, y1)
        self.box(x1 - thick, y0, x1, y1)


RACK_X = ((12.0, 29.0), (31.5, 48.5))   # two rack blocks, split by a 2.5 m cross aisle
RACK_Y0, RACK_DEPTH, AISLE = 4.6, 1.0, 2.2
RACK_ROWS = 7
BAY = 1.35 - 0.005                      # pallet-position pitch (whole positions per block)


def _racks(cv: _Canvas) -> list:
    """Rack rows; returns the rectangles covered (for placing columns)."""
    covered = []
    pitch = RACK_DEPTH + AISLE
    for i in range(RACK_ROWS):
        y0 = RACK_Y0 + i * pitch
        y1 = y0 + RACK_DEPTH
        for xa, xb in RACK_X:
            n_bays = int((xb - xa) // BAY)
            edges = xa + np.arange(n_bays + 1) * ((xb - xa) / n_bays)
            for a, b in zip(edges[:-1], edges[1:]):
                cv.outline(a, y0, b, y1, STEEL, inside=FREE)   # one bay: an enclosed island
            covered.append((xa, y0, xb, y1))
    return covered


def _offices(cv: _Canvas) -> tuple:
    """Office block in the upper-left corner: a corridor along x, two rooms each side of it."""
    x0, x1, y0, y1 = WALL, 10.5, 21.0, HEIGHT_M - WALL
    cv.box(x1 - WALL / 2, y0, x1 + WALL / 2, y1)            # block wall towards the floor (east)
    cv.box(x0, y0 - WALL / 2, x1 + WALL / 2, y0 + WALL / 2)  # block wall towards the floor (south)
    cy0, cy1 = 24.75, 26.25                                   # the corridor (1.5 m)
    cv.box(x0, cy0 - 0.06, x1, cy0 + 0.06)
    cv.box(x0, cy1 - 0.06, x1, cy1 + 0.06)
    cv.box(5.0, y0, 5.12, cy0)                                 # room dividers
    cv.box(5.0, cy1, 5.12, y1)
    for dx in (1.5, 6.6):                                      # 0.9 m doors: rooms -> corridor
        cv.box(dx, cy0 - 0.1, dx + 0.9, cy0 + 0.1, FREE)
        cv.box(dx + 1.2, cy1 - 0.1, dx + 2.1, cy1 + 0.1, FREE)
    cv.box(x1 - 0.2, cy0 + 0.2, x1 + 0.2, cy1 - 0.2, FREE)    # corridor -> floor (1.1 m)
    cv.box(7.5, y0 - 0.2, 8.5, y0 + 0.2, FREE)                 # lower-right room -> floor
    for dx, dy in ((1.0, 22.0), (6.0, 22.2), (1.2, 27.5), (6.5, 27.8)):
        cv.outline(dx, dy, dx + 1.6, dy + 0.8, STEEL, inside=UNKNOWN)   # desks (unseen under)
    return (0.0, y0 - WALL, x1 + WALL, HEIGHT_M)


def _docks(cv: _Canvas) -> list:
    """Apron below the building, five dock doors, a closed leveller pit in front of each."""
    apron_top = 2.4
    cv.box(0.0, apron_top - WALL, WIDTH_M, apron_top)         # the building's south wall
    cv.outline(0.0, 0.0, WIDTH_M, apron_top, STEEL)            # apron fence
    doors = []
    for i in range(5):
        xc = 9.5 + i * 8.0
        cv.box(xc - 1.5, apron_top - WALL - 0.05, xc + 1.5, apron_top + 0.05, FREE)
        cv.outline(xc - 1.0, 0.5, xc + 1.0, 1.4, STEEL, inside=FREE)   # leveller pit: island
        doors.append((xc - 1.5, 0.0, xc + 1.5, apron_top + 0.6))
    return doors


def _cage_and_pallets(cv: _Canvas) -> list:
    """A locker cage (6 x 10 closed lockers) and 24 empty pallets on the open floor."""
    covered = []
    cx0, cy0, size = 0.8, 4.2, 0.8
    for i in range(6):
        for j in range(10):
            x, y = cx0 + j * size, cy0 + i * size
            cv.outline(x, y, x + size, y + size, STEEL)        # interior left free: island
    covered.append((cx0 - 0.3, cy0 - 0.3, cx0 + 10 * size + 0.3, cy0 + 6 * size + 0.3))
    for k in range(24):
        x = 0.9 + (k % 8) * 1.25
        y = 10.5 + (k // 8) * 1.9
        cv.outline(x, y, x + 0.8, y + 1.2, STEEL)              # EUR pallet, hollow: island
    covered.append((0.5, 10.2, 11.0, 16.5))
    return covered


def _columns(cv: _Canvas, keep_out: list) -> None:
    for x in np.arange(6.0, WIDTH_M - 1.0, 6.0):
        for y in np.arange(3.6, HEIGHT_M - 1.0, 6.0):
            if any(a - 0.8 <= x <= b + 0.8 and c - 0.8 <= y <= d + 0.8 for a, c, b, d in keep_out):
                continue
            cv.box(x - 0.2, y - 0.2, x + 0.2, y + 0.2)


def warehouse_grid(scale: float = 1.0) -> np.ndarray:
    """Trinary pixels (0 occupied, 205 unknown, 254 free) of the warehouse, row 0 = bottom (y = 0).

    ``scale`` in (0, 1]: the grid is ``round(1000 * scale) x round(1700 * scale)`` cells of
    ``0.03 / scale`` m (the same layout, coarser). Deterministic.

    >>> g = warehouse_grid(0.1)
    >>> g.shape, sorted(int(v) for v in np.unique(g))
    ((100, 170), [0, 205, 254])
    """
    scale = float(scale)
    if not (math.isfinite(scale) and 0.05 <= scale <= 1.0):
        raise ValueError(f'scale must lie in [0.05, 1], got {scale}')
    cv = _Canvas(scale)
    cv.box(0.0, 0.0, WIDTH_M, HEIGHT_M, FREE)
    cv.outline(0.0, 0.0, WIDTH_M, HEIGHT_M, WALL)               # outer wall (unknown beyond: none)
    keep_out = _docks(cv)
    keep_out += _racks(cv)
    keep_out.append(_offices(cv))
    keep_out += _cage_and_pallets(cv)
    _columns(cv, keep_out)
    return cv.img


def warehouse_map(scale: float = 1.0):
    """The warehouse as an :class:`~harmonic_field.maps.OccupancyMap` (origin (0, 0)).

    Values as Nav2's trinary loader gives them (100 occupied, 0 free, -1 unknown).
    """
    img = warehouse_grid(scale)
    data = np.where(img == OCC, 100, np.where(img == FREE, 0, -1)).astype(np.int8)
    return OccupancyMap(data, float(np.float32(FULL_RESOLUTION / float(scale))), (0.0, 0.0))


def write_warehouse(out, scale: float = 1.0, name: str = 'warehouse') -> Path:
    """Write ``<out>/<name>.pgm`` and ``<out>/<name>.yaml`` (Nav2 map_server format); returns the YAML."""
    # free_thresh 0.196: the unknown pixels (occupancy 0.196) read back as unknown, not free
    return save_map(Path(out) / f'{name}.yaml', warehouse_grid(scale), FULL_RESOLUTION / float(scale),
                    creator='harmonic_nav warehouse.py', free_thresh=0.196)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description='Write the warehouse floor plan as a Nav2 map.')
    parser.add_argument('--out', type=Path, default=Path('runs') / 'warehouse')
    parser.add_argument('--scale', type=float, default=1.0, help='in [0.05, 1]; 1 = 1000 x 1700 at 0.03 m')
    parser.add_argument('--name', default='warehouse')
    args = parser.parse_args(argv)
    path = write_warehouse(args.out, args.scale, args.name)
    print(path)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
