"""Benchmark: sparse direct solve vs SOR (and Gauss-Seidel) for the harmonic fields.

Usage::

    .venv/bin/python benchmarks/solver.py [--sizes 64x128,128x256,256x512] [--big 1024x1024] [--quick]

On a two-room layout scaled to each size (outer wall, a middle wall with a doorway
of rows/8 cells, goal in the right room) it times, side by side in one run:

* the direct solve of the Dirichlet field (SuperLU, diagonal pivots; best of
  ``--repeat`` runs),
* red-black SOR with the optimal omega of the bounding box, to a max-norm residual
  of ``--tol`` (1e-8),
* Gauss-Seidel (omega = 1, the paper's relaxation) to the same tolerance, capped at
  ``--gs-maxiter`` iterations; a capped run is reported as such (its time is then
  a lower bound, never extrapolated),

and the fraction of free cells where the SOR direction agrees with the direct one
(cosine > 0.999): an absolute residual of 1e-8 says nothing about cells where p is
1e-8 or smaller. Then the full ``compute_fields`` (both fields) on the ``--big``
map. The table goes to stdout, progress to stderr, and the LAST stdout line is a
one-line JSON summary.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

try:
    import harmonic_field  # noqa: F401
except ImportError:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'src' / 'harmonic_field'))

from harmonic_field.checks import descent_reaches_goal
from harmonic_field.fields import compute_fields, descent_directions
from harmonic_field.laplace import optimal_omega, solve_dirichlet
from harmonic_field.layouts import horseshoe_occupancy, two_room_occupancy
from harmonic_field.maps import OccupancyMap

try:
    from tqdm import tqdm
except ImportError:  # progress is optional
    def tqdm(iterable, **_):
        return iterable


def parse_size(text):
    try:
        rows, cols = (int(v) for v in text.lower().split('x'))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f'size must look like 64x128, got {text!r}') from exc
    if rows < 16 or cols < 16:
        raise argparse.ArgumentTypeError(f'size {text!r} is too small (>= 16x16)')
    return rows, cols


def two_room_masks(rows, cols):
    free = two_room_occupancy(rows, cols) == 0
    goal = np.zeros_like(free)
    goal[rows // 2, int(0.78 * cols)] = True
    return free, goal


def horseshoe_masks(rows=64, cols=128, width=14):
    """The U-shaped corridor of the tests (c-space: walls already one cell thicker)."""
    free = horseshoe_occupancy(rows, cols, width) == 0
    goal = np.zeros_like(free)
    goal[rows - 9, 8] = True
    return free, goal


def direction_agreement(p_ref, p_test, free, goal):
    a = descent_directions(p_ref, free, goal, 'dirichlet').astype(np.float64)
    b = descent_directions(p_test, free, goal, 'dirichlet').astype(np.float64)
    cos = (a * b).sum(axis=-1)
    active = free & ~goal
    return float(np.mean(cos[active] > 0.999))


def time_direct(free, goal, repeat):
    best = np.inf
    for _ in range(repeat):
        stats = {}
        start = time.perf_counter()
        p = solve_dirichlet(free, goal, stats=stats)
        best = min(best, time.perf_counter() - start)
    return p, best, stats


def time_relaxation(free, goal, tol, maxiter, omega):
    stats = {}
    start = time.perf_counter()
    p = solve_dirichlet(free, goal, method='sor', tol=tol, maxiter=maxiter, omega=omega, stats=stats)
    return p, time.perf_counter() - start, stats


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--sizes', default='64x128,128x256,256x512',
                        help='comma-separated ROWSxCOLS for the side-by-side comparison')
    parser.add_argument('--big', default='1024x1024', type=parse_size,
                        help='size of the full compute_fields run (both fields)')
    parser.add_argument('--quick', action='store_true',
                        help='small sizes, 512x512 big map, Gauss-Seidel capped at 2000 iterations')
    parser.add_argument('--tol', type=float, default=1e-8, help='relaxation max-norm residual target')
    parser.add_argument('--sor-maxiter', type=int, default=None,
                        help='SOR iteration cap (default 100 * max(rows, cols))')
    parser.add_argument('--gs-maxiter', type=int, default=20000, help='Gauss-Seidel iteration cap')
    parser.add_argument('--no-gauss-seidel', action='store_true', help='skip the Gauss-Seidel column')
    parser.add_argument('--repeat', type=int, default=3, help='direct solve: best of N (sizes <= 128x256)')
    args = parser.parse_args(argv)

    sizes = [parse_size(s) for s in args.sizes.split(',') if s.strip()]
    big = args.big
    gs_maxiter = args.gs_maxiter
    if args.quick:
        sizes = [s for s in sizes if s[0] * s[1] <= 128 * 256] or [(64, 128)]
        big = (512, 512) if '--big' not in (argv if argv is not None else sys.argv[1:]) else big
        gs_maxiter = min(gs_maxiter, 2000)

    print(f'# harmonic_field solver benchmark  python {platform.python_version()}  numpy '
          f'{np.__version__}  cpus {os.cpu_count()}  {platform.machine()}')
    print(f'# two-room layout; Dirichlet field; relaxation to max-norm residual {args.tol:g}')
    rows_out = []
    for rows, cols in tqdm(sizes, desc='sizes', file=sys.stderr):
        free, goal = two_room_masks(rows, cols)
        repeat = args.repeat if rows * cols <= 128 * 256 else 1
        p_direct, t_direct, st_direct = time_direct(free, goal, repeat)
        p_sor, t_sor, st_sor = time_relaxation(free, goal, args.tol, args.sor_maxiter,
                                               optimal_omega(free.shape))
        entry = {
            'size': f'{rows}x{cols}', 'unknowns': st_direct['unknowns'], 'direct_s': t_direct,
            'sor_s': t_sor, 'sor_iterations': st_sor['iterations'],
            'sor_converged': st_sor['converged'], 'sor_residual': st_sor['residual'],
            'ratio': t_sor / t_direct, 'min_p': st_direct['min_positive'],
            'sor_direction_agreement': direction_agreement(p_direct, p_sor, free, goal),
        }
        if not args.no_gauss_seidel:
            _, t_gs, st_gs = time_relaxation(free, goal, args.tol, gs_maxiter, 1.0)
            entry.update(gs_s=t_gs, gs_iterations=st_gs['iterations'], gs_converged=st_gs['converged'],
                         gs_residual=st_gs['residual'], gs_ratio=t_gs / t_direct)
        rows_out.append(entry)

    # precision of the relaxation where p is tiny: the horseshoe, p down to ~1e-29
    hs_free, hs_goal = horseshoe_masks()
    hs_direct, hs_t_direct, hs_st = time_direct(hs_free, hs_goal, args.repeat)
    hs_sor, hs_t_sor, hs_st_sor = time_relaxation(hs_free, hs_goal, args.tol, args.sor_maxiter,
                                                  optimal_omega(hs_free.shape))
    horseshoe = {'direct_s': hs_t_direct, 'sor_s': hs_t_sor, 'sor_iterations': hs_st_sor['iterations'],
                 'sor_converged': hs_st_sor['converged'], 'min_p': hs_st['min_positive'],
                 'sor_min_p': float(hs_sor[hs_free & ~hs_goal].min()),
                 'sor_direction_agreement': direction_agreement(hs_direct, hs_sor, hs_free, hs_goal)}

    header = (f'{"size":>9} {"unknowns":>8} {"direct s":>9} {"SOR s":>8} {"SOR it":>7} '
              f'{"SOR/dir":>8} {"SOR dir ok":>10}')
    if not args.no_gauss_seidel:
        header += f' {"GS s":>9} {"GS it":>7} {"GS/dir":>8}'
    header += f' {"min p":>9}'
    print(header)
    for e in rows_out:
        line = (f'{e["size"]:>9} {e["unknowns"]:>8d} {e["direct_s"]:>9.4f} {e["sor_s"]:>8.3f} '
                f'{e["sor_iterations"]:>6d}{"" if e["sor_converged"] else "*"} {e["ratio"]:>8.1f} '
                f'{e["sor_direction_agreement"]:>10.4f}')
        if not args.no_gauss_seidel:
            cap = '' if e['gs_converged'] else '*'
            line += (f' {(">=" if cap else "") + format(e["gs_s"], ".2f"):>9} '
                     f'{e["gs_iterations"]:>6d}{cap or " "} {(">=" if cap else "") + format(e["gs_ratio"], ".0f"):>8}')
        line += f' {e["min_p"]:>9.1e}'
        print(line)
    if any(not e['sor_converged'] for e in rows_out) or any(not e.get('gs_converged', True)
                                                         for e in rows_out):
        print('# * iteration cap hit before the tolerance: that time is a lower bound')

    print(f'horseshoe 64x128: direct {horseshoe["direct_s"]:.4f} s, SOR {horseshoe["sor_s"]:.3f} s '
          f'({horseshoe["sor_iterations"]} it), min p direct {horseshoe["min_p"]:.1e} / SOR '
          f'{horseshoe["sor_min_p"]:.1e}, SOR direction agrees with direct in '
          f'{100 * horseshoe["sor_direction_agreement"]:.1f}% of free cells')

    # the full pipeline on the big map
    brow, bcol = big
    print(f'# compute_fields on a {brow}x{bcol} two-room map (both fields, direct)', flush=True)
    omap = OccupancyMap(two_room_occupancy(brow, bcol), 0.05, (0.0, 0.0))
    goal_xy = omap.center_of(brow // 2, int(0.78 * bcol))
    for _ in tqdm(range(1), desc=f'compute_fields {brow}x{bcol}', file=sys.stderr):
        start = time.perf_counter()
        fields = compute_fields(omap, goal_xy, robot_radius=0.0)
        total = time.perf_counter() - start
    big_info = {
        'both_fields_wall_s': fields.solve_seconds['both_wall'],
        'dirichlet_s': fields.solve_seconds['dirichlet'],
        'neumann_s': fields.solve_seconds['neumann'],
        'compute_fields_s': total,
        'free_cells': int(fields.free.sum()),
        'min_p': fields.stats['dirichlet']['min_positive'],
        'underflow_cells': fields.stats['dirichlet']['underflow_cells'],
        'descent_dirichlet': descent_reaches_goal(fields, 'dirichlet'),
        'descent_neumann': descent_reaches_goal(fields, 'neumann'),
    }
    print(f'{brow}x{bcol}: both fields {big_info["both_fields_wall_s"]:.2f} s wall (dirichlet '
          f'{big_info["dirichlet_s"]:.2f} s, neumann {big_info["neumann_s"]:.2f} s, solved in two '
          f'threads when cpus > 1), compute_fields total {total:.2f} s, '
          f'{big_info["free_cells"]} free cells, min p {big_info["min_p"]:.2e}, '
          f'descent reaches goal D {big_info["descent_dirichlet"]:.4f} N {big_info["descent_neumann"]:.4f}')

    ratios = [e['ratio'] for e in rows_out]
    by_size = {e['size']: e for e in rows_out}
    summary = {
        'benchmark': 'solver',
        'sizes': [e['size'] for e in rows_out],
        'direct_s': [round(e['direct_s'], 5) for e in rows_out],
        'sor_s': [round(e['sor_s'], 4) for e in rows_out],
        'sor_iterations': [e['sor_iterations'] for e in rows_out],
        'sor_converged': [e['sor_converged'] for e in rows_out],
        'ratio': [round(r, 2) for r in ratios],
        'sor_direction_agreement': [round(e['sor_direction_agreement'], 4) for e in rows_out],
        f'direct_{brow}x{bcol}_s': round(big_info['both_fields_wall_s'], 3),
        f'big_{brow}x{bcol}': {k: (round(v, 4) if isinstance(v, float) and abs(v) > 1e-3 else v)
                               for k, v in big_info.items()},
        'horseshoe_64x128': {k: (round(v, 5) if isinstance(v, float) and abs(v) > 1e-3 else v)
                             for k, v in horseshoe.items()},
        'ratio_grows': bool(all(b > a for a, b in zip(ratios, ratios[1:]))),
    }
    if not args.no_gauss_seidel:
        summary.update(
            gs_s=[round(e['gs_s'], 3) for e in rows_out],
            gs_iterations=[e['gs_iterations'] for e in rows_out],
            gs_converged=[e['gs_converged'] for e in rows_out],
            gs_ratio=[round(e['gs_ratio'], 1) for e in rows_out])
    if '128x256' in by_size:
        summary['direct_100x_faster_than_sor_at_128x256'] = bool(by_size['128x256']['ratio'] >= 100)
    print(json.dumps(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())
