#!/usr/bin/env python3
"""Write synthetic stand-ins for Nav2's sample maps (map_server / map_saver format).

The real files (navigation2's nav2_bringup/maps/turtlebot3_world.pgm and depot.pgm) cannot be
downloaded on the offline build machine, so these imitate them: same file format, trinary pixel
values as map_saver writes them (0 occupied, 205 unknown, 254 free), laser-like jagged edges,
unknown space beyond the walls, stray specks. Everything is deterministic: the "noise" is a hash
of the pixel index (no random generator, no seed). `tests/test_realistic_maps.py` checks that the
committed files are exactly what this script writes.

Usage: python tools/make_realistic_maps.py [--out config/maps/nav2_like]

Written files: tb3_world_like.{pgm,yaml}, tb3_world_like_alpha.{png,yaml} (RGBA, unknown fully
transparent, mode scale), depot_like.{pgm,yaml}, README.md.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image

OCC, UNKNOWN, FREE = 0, 205, 254          # map_saver's trinary pixel values
TB3 = dict(shape=(384, 384), res=0.05, origin=(-10.0, -10.0))
DEPOT = dict(shape=(390, 760), res=0.04, origin=(-15.1, -7.74))


def hash01(shape, salt: int) -> np.ndarray:
    """Deterministic pseudo-noise in [0, 1) per pixel: a splitmix64-style hash of (row, col, salt)."""
    r, c = np.indices(shape, dtype=np.uint64)
    h = r * np.uint64(0x9E3779B97F4A7C15) + (c + np.uint64(salt)) * np.uint64(0xC2B2AE3D27D4EB4F)
    for shift, mult in ((30, 0xBF58476D1CE4E5B9), (27, 0x94D049BB133111EB)):
        h = (h ^ (h >> np.uint64(shift))) * np.uint64(mult)
    h ^= h >> np.uint64(31)
    return (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def centres(spec) -> tuple[np.ndarray, np.ndarray]:
    """World x, y of every cell centre (grid convention: row 0 = bottom)."""
    rows, cols = spec['shape']
    ox, oy = spec['origin']
    r, c = np.indices((rows, cols), dtype=np.float64)
    return ox + (c + 0.5) * spec['res'], oy + (r + 0.5) * spec['res']


def specks(img: np.ndarray, where: np.ndarray, salt: int, rate: float) -> None:
    """Stray occupied pixels (laser noise, reflections) at hash-chosen places inside `where`."""
    img[where & (hash01(img.shape, salt) < rate)] = OCC


def rough_edges(img: np.ndarray, salt: int, rate: float = 0.3) -> None:
    """Grow occupied pixels into free neighbours at hash-chosen places (jagged scan edges).

    Only grows walls, never erodes them, so nothing closed is ever opened."""
    occ = img == OCC
    near = np.zeros_like(occ)
    near[1:] |= occ[:-1]; near[:-1] |= occ[1:]; near[:, 1:] |= occ[:, :-1]; near[:, :-1] |= occ[:, 1:]
    img[near & (img == FREE) & (hash01(img.shape, salt) < rate)] = OCC


def tb3_world() -> np.ndarray:
    """TurtleBot3 world: hexagonal wall (4.5 m across the flats), 3 x 3 pillars 1.1 m apart."""
    x, y = centres(TB3)
    res, apothem = TB3['res'], 2.25
    angles = np.deg2rad(30.0 + 60.0 * np.arange(6))            # side normals: flats at top/bottom
    hexnorm = np.max([x * np.cos(a) + y * np.sin(a) for a in angles], axis=0)
    inner = apothem + (hash01(x.shape, 1) - 0.5) * 0.8 * res  # edges jitter by +-0.4 px
    outer = apothem + 2.5 * res + (hash01(x.shape, 2) - 0.5) * 0.8 * res
    img = np.full(x.shape, UNKNOWN, np.uint8)
    img[hexnorm < inner] = FREE
    img[(hexnorm >= inner) & (hexnorm < outer)] = OCC
    radius = 0.15 + (hash01(x.shape, 3) - 0.5) * 0.8 * res    # jagged pillar outlines
    for px in (-1.1, 0.0, 1.1):
        for py in (-1.1, 0.0, 1.1):
            img[np.hypot(x - px, y - py) <= radius] = OCC
    specks(img, hexnorm > apothem + 0.5, salt=4, rate=1.2e-4)
    return img


def box(img, spec, x0, y0, x1, y1, value=OCC, wall=0.0, inside=None) -> None:
    """Fill the world rectangle [x0, x1] x [y0, y1] with `value`; with `wall` > 0 only its outline
    `wall` metres thick, and the interior with `inside` (None: untouched)."""
    x, y = centres(spec)
    rect = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
    if wall > 0:
        core = (x >= x0 + wall) & (x <= x1 - wall) & (y >= y0 + wall) & (y <= y1 - wall)
        if inside is not None:
            img[core] = inside
        rect &= ~core
    img[rect] = value


def depot() -> np.ndarray:
    """Depot / warehouse floor (30.4 m x 15.6 m): closed building and loading apron, 3 rack rows,
    pallets, columns, an office with a door and 4 enclosed free islands (cut off from the rest)."""
    s = DEPOT
    img = np.full(s['shape'], UNKNOWN, np.uint8)
    box(img, s, -11.0, -7.3, 11.0, -5.7, wall=0.08, inside=FREE)   # fenced loading apron
    box(img, s, -14.5, -5.8, 14.7, 7.3, wall=0.12, inside=FREE)    # the building's outer wall
    for xa, xb in ((-9.0, -6.0), (5.0, 8.0)):                      # two 3 m dock doors -> apron
        box(img, s, xa, -5.9, xb, -5.6, FREE)
    pockets = {(-3.0, 0), (0.0, 1), (3.0, 0)}                     # hollow flue spaces: islands
    for row_y in (-3.0, 0.0, 3.0):                                 # 3 rack rows, aisles 1.9 m
        for seg, (xa, xb) in enumerate(((-13.0, -5.5), (-4.0, 3.0))):
            hollow = (row_y, seg) in pockets
            box(img, s, xa, row_y - 0.55, xb, row_y + 0.55, wall=0.12,
                inside=FREE if hollow else UNKNOWN)
            if not hollow:                                         # uprights between the bays
                for ux in np.arange(xa + 2.7, xb - 0.5, 2.7):
                    box(img, s, ux - 0.06, row_y - 0.55, ux + 0.06, row_y + 0.55)
    box(img, s, 9.0, 1.0, 11.5, 3.0, wall=0.08, inside=FREE)       # closed wire-mesh cage: island
    box(img, s, 10.5, 3.8, 14.7, 7.3, wall=0.12)                   # office walls (inside stays free)
    box(img, s, 12.0, 3.7, 12.9, 3.95, FREE)                       # its 0.9 m door
    box(img, s, 12.2, 6.0, 13.8, 6.7, wall=0.08, inside=UNKNOWN)   # desk
    for px, py in ((5.0, -4.3), (6.6, -4.3), (9.6, -4.6), (8.4, -2.2), (5.6, -0.6), (7.2, 0.9),
                   (12.5, -3.5), (13.4, 0.5)):                     # EUR pallets (0.8 m x 1.2 m)
        box(img, s, px - 0.4, py - 0.6, px + 0.4, py + 0.6, wall=0.08, inside=UNKNOWN)
    for cx in (-10.0, -5.0, 0.0, 5.0):                             # building columns
        box(img, s, cx - 0.15, 5.15, cx + 0.15, 5.45)
    rough_edges(img, salt=5)
    specks(img, img == UNKNOWN, salt=6, rate=1.0e-4)
    specks(img, img == FREE, salt=7, rate=2.0e-5)                  # dust in the free space
    return img


def pgm_bytes(grid: np.ndarray, res: float) -> bytes:
    """P5 file exactly as map_saver writes it (image row 0 = top of the map)."""
    rows, cols = grid.shape
    header = f'P5\n# CREATOR: map_saver.cpp {res:.3f} m/pix\n{cols} {rows}\n255\n'
    return header.encode('ascii') + np.ascontiguousarray(grid[::-1]).tobytes()


def alpha_png(grid: np.ndarray, path: Path) -> None:
    """RGBA PNG: unknown pixels fully transparent (grey 205 underneath), the rest opaque grey."""
    rgba = np.repeat(grid[::-1, :, None], 4, axis=2)
    rgba[..., 3] = np.where(grid[::-1] == UNKNOWN, 0, 255)
    Image.fromarray(rgba, 'RGBA').save(path, format='PNG')


def yaml_text(image: str, spec, mode: str = 'trinary') -> str:
    ox, oy = spec['origin']
    return (f'image: {image}\nmode: {mode}\nresolution: {spec["res"]}\norigin: [{ox}, {oy}, 0.0]\n'
            'negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n')


def histogram(grid: np.ndarray) -> str:
    return ', '.join(f'{v}: {int((grid == v).sum())}' for v in (OCC, UNKNOWN, FREE))


def readme(tb3: np.ndarray, dep: np.ndarray) -> str:
    return f"""# Nav2-like maps (synthetic stand-ins)

These maps are **synthetic**. They were made by `tools/make_realistic_maps.py` because the real
Nav2 sample maps (navigation2's `nav2_bringup/maps/turtlebot3_world.pgm` and `depot.pgm`) cannot
be downloaded on the offline build machine. They imitate the real files' format exactly (map_saver
P5 header `# CREATOR: map_saver.cpp <res> m/pix`, trinary pixels 0 occupied / 205 unknown / 254
free, YAML keys as map_saver writes them) and their kind of content, not their exact layout.

| file | imitates | size (px) | resolution | origin |
|---|---|---|---|---|
| `tb3_world_like.pgm` | TurtleBot3 world SLAM map | {TB3['shape'][1]} x {TB3['shape'][0]} | {TB3['res']} | {list(TB3['origin'])} |
| `tb3_world_like_alpha.png` | the same, RGBA, unknown = alpha 0, `mode: scale` | same | same | same |
| `depot_like.pgm` | Nav2 depot (warehouse floor) | {DEPOT['shape'][1]} x {DEPOT['shape'][0]} | {DEPOT['res']} | {list(DEPOT['origin'])} |

- **tb3_world_like**: hexagonal wall 4.5 m across the flats centred at (0, 0), 2-3 px thick with
  jagged edges; 9 pillars (radius 0.15 m) in a 3 x 3 grid 1.1 m apart; free inside, unknown
  outside, a few stray occupied specks. Pixels ({{value: count}}): {histogram(tb3)}.
- **depot_like**: a closed building (outer wall) with two 3 m dock doors onto a fenced loading
  apron; 3 rows of racks (outline occupied, interior unknown, uprights every 2.7 m), aisles
  1.9 m, cross aisle 1.5 m; 8 pallets; 4 columns; an office with a 0.9 m door and a desk;
  4 enclosed free islands that a planner must report as cut off (the hollow flue spaces of three
  rack segments and a closed wire-mesh cage). Pixels: {histogram(dep)}.
- Edge jitter and specks come from a hash of the pixel index: no random numbers, so the files are
  reproducible byte for byte (`tests/test_realistic_maps.py` checks it).

Regenerate: `python tools/make_realistic_maps.py` (or `--out DIR`).
"""


def write_all(out: Path) -> list[Path]:
    """Write every map into `out`; returns the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    tb3, dep = tb3_world(), depot()
    files = {
        'tb3_world_like.pgm': pgm_bytes(tb3, TB3['res']),
        'tb3_world_like.yaml': yaml_text('tb3_world_like.pgm', TB3).encode(),
        'tb3_world_like_alpha.yaml': yaml_text('tb3_world_like_alpha.png', TB3, 'scale').encode(),
        'depot_like.pgm': pgm_bytes(dep, DEPOT['res']),
        'depot_like.yaml': yaml_text('depot_like.pgm', DEPOT).encode(),
        'README.md': readme(tb3, dep).encode(),
    }
    for name, data in files.items():
        (out / name).write_bytes(data)
    alpha_png(tb3, out / 'tb3_world_like_alpha.png')
    return sorted([out / name for name in files] + [out / 'tb3_world_like_alpha.png'])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path,
                        default=Path(__file__).resolve().parents[1] / 'config' / 'maps' / 'nav2_like')
    for path in write_all(parser.parse_args().out):
        print(path, path.stat().st_size)


if __name__ == '__main__':
    main()
