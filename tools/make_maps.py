#!/usr/bin/env python3
"""Write the paper's two environments as Nav2 map_server maps (PGM + YAML) into config/maps/.

The maps are data; this script is how they were made, and `tests/test_maps_shipped.py` checks that
the committed files are exactly what it writes (so the two never drift apart).

Usage: python tools/make_maps.py [--out config/maps]

Layouts (0.2 m cells, row 0 = bottom, 1-cell outer wall):
- two_room (64 x 128 cells, 25.6 m x 12.8 m): two rooms joined by a short corridor near the top of
  the dividing wall; the goal lies in the lower part of the right room.
- horseshoe (64 x 128 cells): a U-shaped corridor around a central block that rises from the bottom;
  the goal lies at the bottom of the right arm.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

RESOLUTION = 0.2
FREE, OCCUPIED = 254, 0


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


MAPS = {'two_room': two_room, 'horseshoe': horseshoe}


def pgm_bytes(wall: np.ndarray, name: str) -> bytes:
    """P5 bytes with a comment line in the header, like maps saved by nav2 map_saver."""
    img = np.where(wall, OCCUPIED, FREE).astype(np.uint8)[::-1]   # image row 0 = top
    rows, cols = img.shape
    header = f'P5\n# CREATOR: harmonic_nav tools/make_maps.py ({name}) {RESOLUTION:.3f} m/pix\n{cols} {rows}\n255\n'
    return header.encode('ascii') + img.tobytes()


def yaml_text(name: str) -> str:
    return (f'image: {name}.pgm\nmode: trinary\nresolution: {RESOLUTION}\norigin: [0.0, 0.0, 0.0]\n'
            'negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.25\n')


def write_all(out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, make in MAPS.items():
        (out / f'{name}.pgm').write_bytes(pgm_bytes(make(), name))
        (out / f'{name}.yaml').write_text(yaml_text(name))
        written += [out / f'{name}.pgm', out / f'{name}.yaml']
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path, default=Path(__file__).resolve().parents[1] / 'config' / 'maps')
    args = parser.parse_args()
    for path in write_all(args.out):
        print(path)


if __name__ == '__main__':
    main()
