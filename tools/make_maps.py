#!/usr/bin/env python3
"""Write the paper's two environments as Nav2 map_server maps (PGM + YAML) into config/maps/.

The maps are data; this script is how they were made, and `tests/test_maps_shipped.py` checks that
the committed files are exactly what it writes (so the two never drift apart).

Usage: scripts/with_env.sh python tools/make_maps.py [--out config/maps]

Layouts (0.2 m cells, row 0 = bottom, 1-cell outer wall):
- two_room (64 x 128 cells, 25.6 m x 12.8 m): two rooms joined by a short corridor near the top of
  the dividing wall; the goal lies in the lower part of the right room.
- horseshoe (64 x 128 cells): a U-shaped corridor around a central block that rises from the bottom;
  the goal lies at the bottom of the right arm.
- office (256 x 256 cells at 0.1 m, 25.6 m x 25.6 m): an office floor, a corridor across the middle,
  four offices on each side with 1 m doors, desks and a meeting table; the size at which live goal
  changes are measured (issue 6).
- pillar_room (120 x 200 cells at 0.1 m, 20 m x 12 m, origin (-10, -6)): an open hall with a 3 x 5
  grid of free-standing round pillars (radius 0.3 m, 3 m apart), as in a parking deck or a
  TurtleBot3-world arena: potential flow round each pillar has stagnation points.
- pillar_field (60 x 300 cells at 0.1 m, 30 m x 6 m, origin (-15, -3)): a corridor filled with a
  dense staggered field of thin pillars (radius 0.15 m, rows 0.8 m apart, 1.2 m along a row), as
  in a shelf-leg or column forest.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

try:
    import harmonic_field  # noqa: F401
except ImportError:  # a source checkout without colcon
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'src' / 'harmonic_field'))

from harmonic_field.maps import FREE_PIXEL, OCCUPIED_PIXEL, save_map  # noqa: E402

RESOLUTION = 0.2


def two_room() -> np.ndarray:
    """Occupancy image (True = wall), row 0 = bottom."""
    wall = np.zeros((64, 128), bool)
    wall[0, :] = wall[-1, :] = wall[:, 0] = wall[:, -1] = True
    wall[:, 56:72] = True             # the thick dividing wall ...
    wall[42:50, 56:72] = False        # ... pierced by a corridor 8 cells (1.6 m) wide, 16 long
    return wall


def horseshoe() -> np.ndarray:
    wall = np.zeros((64, 128), bool)
    wall[0, :] = wall[-1, :] = wall[:, 0] = wall[:, -1] = True
    wall[0:44, 40:88] = True          # the central block: arms 39 cells wide, bend 19 rows high
    return wall


def office() -> np.ndarray:
    """256 x 256 cells at 0.1 m: 2-cell walls, a 2 m corridor (rows 118-137), 8 offices with doors, furniture."""
    n = 256
    wall = np.zeros((n, n), bool)
    wall[:2, :] = wall[-2:, :] = wall[:, :2] = wall[:, -2:] = True
    wall[116:118, :] = wall[138:140, :] = True                 # the corridor's walls
    for c in (64, 128, 192):                                   # walls between offices, both sides
        wall[:116, c - 1:c + 1] = True
        wall[140:, c - 1:c + 1] = True
    for i, c0 in enumerate((2, 65, 129, 193)):                 # a 1 m door per office, off centre
        d = c0 + 12 + 9 * i
        wall[116:118, d:d + 10] = False
        u = c0 + 35 - 5 * i
        wall[138:140, u:u + 10] = False
    for r0, c0 in ((45, 12), (30, 84), (60, 148), (30, 212), (180, 20), (200, 90), (170, 150), (200, 215)):
        wall[r0:r0 + 6, c0:c0 + 12] = True                      # desks, 1.2 m x 0.6 m
    wall[185:205, 140:175] = True                               # a meeting table
    wall[60:80, 30:36] = True                                   # a shelf
    return wall


def _discs(shape, res, centres, radius) -> np.ndarray:
    """Cells (row 0 = bottom) whose centres lie within ``radius`` m of any centre (x, y in m from the corner)."""
    rows, cols = shape
    y = (np.arange(rows)[:, None] + 0.5) * res
    x = (np.arange(cols)[None, :] + 0.5) * res
    out = np.zeros(shape, bool)
    for cx, cy in centres:
        out |= (x - cx) ** 2 + (y - cy) ** 2 <= radius ** 2
    return out


def pillar_room() -> np.ndarray:
    """120 x 200 cells at 0.1 m: an open hall, 2-cell outer wall, 15 round pillars (r 0.3 m) 3 m apart."""
    wall = np.zeros((120, 200), bool)
    wall[:2, :] = wall[-2:, :] = wall[:, :2] = wall[:, -2:] = True
    centres = [(4.0 + 3.0 * i, 3.0 + 3.0 * j) for i in range(5) for j in range(3)]
    return wall | _discs(wall.shape, 0.1, centres, 0.3)


def pillar_field() -> np.ndarray:
    """60 x 300 cells at 0.1 m: a corridor 6 m wide with a dense staggered field of pillars (r 0.15 m)."""
    wall = np.zeros((60, 300), bool)
    wall[:2, :] = wall[-2:, :] = wall[:, :2] = wall[:, -2:] = True
    centres = []
    for j, y in enumerate(np.arange(0.9, 5.2, 0.8)):
        for x in np.arange(4.0 + 0.6 * (j % 2), 26.0, 1.2):
            centres.append((float(x), float(y)))
    return wall | _discs(wall.shape, 0.1, centres, 0.15)


#: name -> (layout, resolution in m[, origin (x, y) in m])
MAPS = {'two_room': (two_room, RESOLUTION), 'horseshoe': (horseshoe, RESOLUTION), 'office': (office, 0.1),
        'pillar_room': (pillar_room, 0.1, (-10.0, -6.0)), 'pillar_field': (pillar_field, 0.1, (-15.0, -3.0))}


def write_all(out: Path) -> list[Path]:
    """Write every map of MAPS into ``out`` (as map_saver would: P5 with a CREATOR line); returns the files."""
    written = []
    for name, (make, res, *origin) in MAPS.items():
        pixels = np.where(make(), OCCUPIED_PIXEL, FREE_PIXEL).astype(np.uint8)
        yaml_path = save_map(Path(out) / f'{name}.yaml', pixels, res, *origin,
                             creator=f'harmonic_nav tools/make_maps.py ({name})')
        written += [yaml_path.with_suffix('.pgm'), yaml_path]
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path, default=Path(__file__).resolve().parents[1] / 'config' / 'maps')
    args = parser.parse_args()
    for path in write_all(args.out):
        print(path)


if __name__ == '__main__':
    main()
