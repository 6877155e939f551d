#!/usr/bin/env python3
"""Benchmark: both harmonic fields on large maps; solve time vs grid size and fitted exponents.

Usage::

    scripts/with_env.sh python benchmarks/scaling.py [--quick] [--sizes 128,256,512,1024,2048]
        [--sor-max 1024] [--sor-budget 150] [--no-warehouse] [--no-amg] [--warehouse-scale 1.0]
        [--methods direct,cholmod,grid_nd,sor,amg] [--out runs/scaling]

Maps: the two-room layout of :mod:`harmonic_field.layouts` (outer wall, a dividing wall with a
doorway of rows/8 cells, goal in the right room; robot_radius 0) scaled to N x N for each
size, and the warehouse floor plan of :mod:`harmonic_nav.warehouse` (1000 x 1700 cells at
0.03 m, 257 cut-off islands; robot_radius 0.2 m, goal in front of the middle dock door),
written as a Nav2 map under ``runs/scaling/`` and loaded back through the project's loader.

Methods, each of both fields (Dirichlet and Neumann, solved in two threads as compute_fields
does):

* ``direct``: ``compute_fields`` with SuperLU (MMD_AT_PLUS_A ordering, diagonal pivots; the
  project default below ~390,000 free cells, and at every size without cvxopt);
* ``cholmod``: the same with CHOLMOD's supernodal Cholesky (cvxopt; the default above that size
  when cvxopt is installed; skipped when it is not);
* ``grid_nd``: the same with ``permc_spec='GRID_ND'`` (our nested dissection, then NATURAL);
* ``sor``: ``compute_fields(method='sor')`` (red-black SOR, optimal omega, max-norm residual
  1e-8, cap 100 x max(rows, cols) iterations); run on ascending sizes while the predicted time
  of the next one (last time x (cells ratio)^1.5) stays under ``--sor-budget`` seconds;
* ``amg``: pyamg classical Ruge-Stuben AMG (CG-accelerated, relative residual 1e-10) on the same two
  systems, solved one after the other (pyamg is optional: skipped when it is not installed).

Each (map, method) runs in a child process of its own, so the peak RSS printed is that run's
(``ru_maxrss`` of the child: Python, numpy and scipy included). Reported per run: the solve time
of both fields (wall), compute_fields' total, free cells (connected to the goal), the descent
check (fraction of free cells whose discrete steepest descent reaches the goal, both fields;
``descent_outcome``), underflow cells (p < 1e-300) and, for the methods other than ``direct``,
the largest relative difference of ``p`` from the direct solve, the number of free cells where
the Dirichlet descent direction differs from the direct one (cosine < 0.999) and the number of
free cells with ``p <= 0``. Then the least-squares exponent ``b`` of ``time = a * cells^b`` per
method over the sizes it ran. The LAST stdout line is a one-line JSON summary.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for sub in ('src/harmonic_field', 'src/harmonic_nav'):
    try:
        __import__(Path(sub).name)
    except ImportError:
        sys.path.insert(0, str(ROOT / sub))

from harmonic_field.checks import descent_outcome  # noqa: E402
from harmonic_field.fields import HarmonicFields, compute_fields, descent_directions  # noqa: E402
from harmonic_field.laplace import UNDERFLOW_LEVEL  # noqa: E402
from harmonic_field.layouts import two_room_occupancy  # noqa: E402  (the layout benchmarks/solver.py times)
from harmonic_field.maps import OccupancyMap, load_map  # noqa: E402

METHODS = ('direct', 'cholmod', 'grid_nd', 'sor', 'amg')
TWO_ROOM_RES = 0.05
WAREHOUSE_ROBOT_RADIUS = 0.2


# ----------------------------------------------------------------------------- maps


def load_case(spec):
    """(omap, goal_xy, robot_radius) of a case ``{'map': 'two_room', 'size': N}`` or warehouse."""
    if spec['map'] == 'two_room':
        n = int(spec['size'])
        omap = OccupancyMap(two_room_occupancy(n, n), TWO_ROOM_RES, (0.0, 0.0))
        return omap, omap.center_of(n // 2, int(0.78 * n)), 0.0
    from harmonic_nav.warehouse import GOAL_XY
    return load_map(spec['yaml']), GOAL_XY, WAREHOUSE_ROBOT_RADIUS


# ----------------------------------------------------------------------------- one run (child)


def _descent(fields):
    free = int(fields.free.sum())
    return {f'descent_{k[0]}': float(descent_outcome(fields, k).sum() / free)
            for k in ('dirichlet', 'neumann')}


def _compare(fields, ref):
    """Differences of a run's potentials from the direct solve saved in ``ref`` (npz)."""
    free, goal = fields.free, fields.goal
    p_ref = ref['p']
    mask = free & ~goal & (p_ref >= UNDERFLOW_LEVEL)
    p = fields.p_dirichlet
    rel = np.abs(p[mask] - p_ref[mask]) / p_ref[mask]
    d_ref = descent_directions(p_ref, free, goal, 'dirichlet').astype(np.float64)
    d = fields.dir_dirichlet.astype(np.float64)
    active = free & ~goal
    cos = (d * d_ref).sum(axis=-1)
    n_ref = ref['phi']
    nmask = free & ~goal
    n_rel = np.abs(fields.phi_neumann[nmask] - n_ref[nmask]) / np.maximum(n_ref[nmask], 1e-300)
    return {'max_rel_diff_p': float(rel.max()) if rel.size else 0.0,
            'max_rel_diff_phi': float(n_rel.max()) if n_rel.size else 0.0,
            'dirichlet_direction_differs_cells': int(np.count_nonzero(active & (cos < 0.999))),
            'nonpositive_p_cells': int(np.count_nonzero(active & (p <= 0)))}


def _amg_fields(omap, goal_xy, robot_radius, ref_path):
    """Both fields from pyamg on the systems of the direct run (its free / goal / source masks)."""
    import pyamg

    from harmonic_field.laplace import dirichlet_system, neumann_system

    ref = np.load(ref_path)
    free, goal, source = ref['free'], ref['goal'], ref['source']
    seconds = {}
    values = {}
    iterations = {}
    start_both = time.perf_counter()
    for kind, (unknown, (matrix, rhs, _)) in (
            ('dirichlet', dirichlet_system(free, goal)),
            ('neumann', neumann_system(free, goal, source))):
        start = time.perf_counter()
        ml = pyamg.ruge_stuben_solver(matrix.tocsr())
        residuals = []
        x = ml.solve(rhs, tol=1e-10, accel='cg', maxiter=500, residuals=residuals)
        seconds[kind] = time.perf_counter() - start
        iterations[kind] = len(residuals) - 1
        grid = np.zeros(free.shape)
        grid[unknown] = x
        grid[goal if kind == 'dirichlet' else source] = 1.0
        values[kind] = grid
    seconds['both_wall'] = time.perf_counter() - start_both
    p, phi = values['dirichlet'], values['neumann']
    zeros = np.zeros(free.shape, np.float32)
    fields = HarmonicFields(
        omap=omap, free=free, goal=goal, cut_off_cells=0, p_dirichlet=p, phi_neumann=phi,
        dir_dirichlet=descent_directions(p, free, goal, 'dirichlet'),
        dir_neumann=descent_directions(phi, free, goal, 'neumann'), clearance=zeros,
        solve_seconds=seconds, goal_xy=goal_xy, goal_radius=0.4, source=source,
        stats={'dirichlet': {'iterations': iterations['dirichlet']},
               'neumann': {'iterations': iterations['neumann']}})
    return fields, ref


def run_child(spec):
    """Run one (map, method) case; returns the result dict (printed as JSON by --child)."""
    omap, goal_xy, robot_radius = load_case(spec)
    method = spec['method']
    out = {'map': spec['map'], 'size': spec.get('size'), 'method': method,
           'shape': list(omap.shape)}
    start = time.perf_counter()
    ref = None
    if method == 'amg':
        fields, ref = _amg_fields(omap, goal_xy, robot_radius, spec['ref'])
    else:
        kwargs = {'direct': {'solver': 'superlu'}, 'cholmod': {'solver': 'cholmod'},
                  'grid_nd': {'permc_spec': 'GRID_ND', 'solver': 'superlu'}, 'sor': {'method': 'sor'}}[method]
        fields = compute_fields(omap, goal_xy, robot_radius=robot_radius, **kwargs)
    total = time.perf_counter() - start
    sd, sn = fields.stats['dirichlet'], fields.stats['neumann']
    out.update(
        solve_s=fields.solve_seconds['both_wall'], dirichlet_s=fields.solve_seconds['dirichlet'],
        neumann_s=fields.solve_seconds['neumann'], total_s=total,
        free_cells=int(fields.free.sum()), cut_off_cells=int(fields.cut_off_cells),
        dead_end_cells=int(fields.dead_end_cells),
        underflow_cells=int(np.count_nonzero(fields.free & ~fields.goal
                                             & (fields.p_dirichlet < UNDERFLOW_LEVEL))),
        min_p=float(fields.p_dirichlet[fields.free].min()),
        zero_direction_cells_d=int(sd.get('zero_direction_cells', -1)),
        zero_direction_cells_n=int(sn.get('zero_direction_cells', -1)),
        **_descent(fields))
    if method in ('direct', 'cholmod', 'grid_nd'):
        out.update(factor_nnz=None if method == 'cholmod' else int(sd['factor_nnz'] + sn['factor_nnz']),
                   symmetric_pivots=bool(sd['symmetric_pivots'] and sn['symmetric_pivots']))
        if method == 'grid_nd':
            out['ordering_s'] = float(sd.get('ordering_seconds', 0.0) + sn.get('ordering_seconds', 0.0))
    if method in ('sor', 'amg'):
        out.update(iterations=[sd.get('iterations'), sn.get('iterations')])
    if method == 'sor':
        out['converged'] = [bool(sd['converged']), bool(sn['converged'])]
    if method == 'direct' and spec.get('ref'):
        np.savez(spec['ref'], free=fields.free, goal=fields.goal, source=fields.source,
                 p=fields.p_dirichlet, phi=fields.phi_neumann)
    elif ref is not None or (spec.get('ref') and Path(spec['ref']).is_file()):
        out.update(_compare(fields, ref if ref is not None else np.load(spec['ref'])))
    out['peak_rss_mb'] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def spawn(spec, timeout):
    """Run a case in a child process; returns its result dict or {'error': ...}."""
    cmd = [sys.executable, str(Path(__file__).resolve()), '--child', json.dumps(spec)]
    start = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {**spec, 'error': f'timed out after {timeout:.0f} s'}
    wall = time.perf_counter() - start
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith('{')]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr.strip().splitlines() or ['no output'])[-1]
        return {**spec, 'error': f'exit {proc.returncode}: {tail}'}
    result = json.loads(lines[-1])
    result['child_wall_s'] = wall
    return result


# ----------------------------------------------------------------------------- report


def fit_exponent(cells, seconds):
    """Least-squares slope of log(seconds) against log(cells); None with fewer than 2 points."""
    if len(cells) < 2:
        return None
    x = np.log(np.asarray(cells, float))
    y = np.log(np.asarray(seconds, float))
    slope, _ = np.polyfit(x, y, 1)
    return float(slope)


def fmt_row(r):
    if 'error' in r:
        return f'{r["map"]:>9} {str(r.get("size") or "-"):>5} {r["method"]:>8}  ERROR {r["error"]}'
    extra = ''
    if 'max_rel_diff_p' in r:
        extra = (f' rel.diff p {r["max_rel_diff_p"]:.1e}, D direction differs in '
                 f'{r["dirichlet_direction_differs_cells"]} cells, p <= 0 in {r["nonpositive_p_cells"]}')
    if 'converged' in r and not all(r['converged']):
        extra += f' (NOT converged: {r["converged"]}, iterations {r["iterations"]})'
    elif 'iterations' in r:
        extra += f' (iterations {r["iterations"]})'
    return (f'{r["map"]:>9} {str(r.get("size") or "-"):>5} {r["method"]:>8} {r["free_cells"]:>9d} '
            f'{r["solve_s"]:>8.2f} {r["total_s"]:>8.2f} {r["descent_d"]:>8.6f} {r["descent_n"]:>8.6f} '
            f'{r["underflow_cells"]:>6d} {r["min_p"]:>9.1e} {r["peak_rss_mb"]:>8.0f}{extra}')


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--child', help=argparse.SUPPRESS)
    parser.add_argument('--quick', action='store_true',
                        help='two-room sizes <= 256 only, warehouse at scale 0.25, SOR up to 256')
    parser.add_argument('--sizes', default='128,256,512,1024,2048',
                        help='comma-separated N for the N x N two-room maps')
    parser.add_argument('--methods', default=','.join(METHODS))
    parser.add_argument('--sor-max', type=int, default=1024, help='largest N that SOR is run at')
    parser.add_argument('--sor-budget', type=float, default=150.0,
                        help='skip SOR at a size whose predicted time exceeds this (s)')
    parser.add_argument('--no-warehouse', action='store_true')
    parser.add_argument('--no-amg', action='store_true')
    parser.add_argument('--warehouse-scale', type=float, default=1.0)
    parser.add_argument('--timeout', type=float, default=900.0, help='per child run (s)')
    parser.add_argument('--out', type=Path, default=ROOT / 'runs' / 'scaling',
                        help='folder for the warehouse map and the reference solutions')
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(run_child(json.loads(args.child))))
        return 0

    sizes = [int(s) for s in args.sizes.split(',') if s.strip()]
    sor_max, wh_scale = args.sor_max, args.warehouse_scale
    if args.quick:
        sizes = [s for s in sizes if s <= 256] or [64, 128, 256]
        if len(sizes) < 2:
            sizes = [64, 128, 256]
        sor_max = min(sor_max, 256)
        wh_scale = min(wh_scale, 0.25)
    methods = [m for m in args.methods.split(',') if m]
    for m in methods:
        if m not in METHODS:
            parser.error(f'unknown method {m!r} (choose from {", ".join(METHODS)})')
    if 'amg' in methods:
        try:
            import pyamg  # noqa: F401
        except ImportError:
            print('# pyamg is not installed: the amg column is skipped', file=sys.stderr)
            methods.remove('amg')
    if args.no_amg and 'amg' in methods:
        methods.remove('amg')
    if 'cholmod' in methods:
        from harmonic_field.laplace import _cvxopt_cholmod
        if _cvxopt_cholmod() is None:
            print('# cvxopt is not installed: the cholmod column is skipped', file=sys.stderr)
            methods.remove('cholmod')
    args.out.mkdir(parents=True, exist_ok=True)

    print(f'# harmonic_field scaling benchmark  python {platform.python_version()}  numpy '
          f'{np.__version__}  cpus {os.cpu_count()}  {platform.machine()}')
    print('# both fields per run; solve s = wall time of both solves (two threads for direct, '
          'grid_nd and sor where both fit in 1 GB; cholmod: the Neumann solve in a forked child where both '
          'fit in 1 GB; amg sequential); total s = compute_fields')
    header = (f'{"map":>9} {"N":>5} {"method":>8} {"free":>9} {"solve s":>8} {"total s":>8} '
              f'{"desc D":>8} {"desc N":>8} {"undfl":>6} {"min p":>9} {"RSS MB":>8}')
    print(header, flush=True)
    results = []
    sor_last = None
    for n in sizes:
        ref = str(args.out / f'ref_two_room_{n}.npz')
        for method in methods:
            spec = {'map': 'two_room', 'size': n, 'method': method, 'ref': ref}
            if method == 'sor':
                if n > sor_max:
                    continue
                if sor_last is not None:
                    predicted = sor_last[1] * (n * n / sor_last[0]) ** 1.5
                    if predicted > args.sor_budget:
                        print(f'# SOR skipped at {n}x{n}: predicted {predicted:.0f} s > budget '
                              f'{args.sor_budget:.0f} s', flush=True)
                        sor_max = n - 1
                        continue
            if method in ('cholmod', 'grid_nd', 'sor', 'amg') and not Path(ref).is_file() and 'direct' in methods:
                continue                       # the direct run failed: nothing to compare against
            r = spawn(spec, args.timeout)
            results.append(r)
            print(fmt_row(r), flush=True)
            if method == 'sor' and 'error' not in r:
                sor_last = (r['free_cells'], r['solve_s'])
    warehouse = []
    if not args.no_warehouse:
        from harmonic_nav.warehouse import write_warehouse
        yaml_path = write_warehouse(args.out, wh_scale)
        ref = str(args.out / 'ref_warehouse.npz')
        for method in methods:
            if method == 'sor':
                cells = 1000 * 1700 * wh_scale ** 2
                if sor_last is None or sor_last[1] * (cells / sor_last[0]) ** 1.5 > args.sor_budget:
                    print('# SOR skipped on the warehouse (predicted time over the budget)', flush=True)
                    continue
            spec = {'map': 'warehouse', 'yaml': str(yaml_path), 'method': method, 'ref': ref}
            r = spawn(spec, args.timeout)
            warehouse.append(r)
            print(fmt_row(r), flush=True)

    for ref in args.out.glob('ref_*.npz'):   # the reference solutions (32 MB each at 2048 x 2048)
        ref.unlink()
    exponents, local = {}, {}
    for method in methods:
        ok = [r for r in results if r['method'] == method and 'error' not in r]
        exponents[method] = fit_exponent([r['free_cells'] for r in ok], [r['solve_s'] for r in ok])
        total_exp = fit_exponent([r['free_cells'] for r in ok], [r['total_s'] for r in ok])
        local[method] = [round(fit_exponent([a['free_cells'], b['free_cells']],
                                            [a['solve_s'], b['solve_s']]), 3)
                         for a, b in zip(ok, ok[1:])]
        if exponents[method] is not None:
            print(f'exponent {method:>8}: solve time ~ cells^{exponents[method]:.3f} '
                  f'(compute_fields total ^{total_exp:.3f}) over N = '
                  f'{", ".join(str(r["size"]) for r in ok)}; between consecutive sizes '
                  f'{", ".join(f"{v:.2f}" for v in local[method])}')
    ok = [r for r in results + warehouse if 'error' not in r]
    exact = [r for r in ok if r['method'] in ('direct', 'cholmod', 'grid_nd')]
    direct_1024 = [r for r in ok if r['method'] == 'direct' and r['size'] == 1024]
    all_descent = bool(exact) and all(r['descent_d'] == 1.0 and r['descent_n'] == 1.0 for r in exact)

    def compact(r):
        keep = ('map', 'size', 'method', 'free_cells', 'solve_s', 'total_s', 'descent_d', 'descent_n',
                'underflow_cells', 'peak_rss_mb', 'dirichlet_direction_differs_cells',
                'nonpositive_p_cells', 'max_rel_diff_p', 'converged', 'cut_off_cells', 'error')
        return {k: (round(v, 4) if isinstance(v, float) and k.endswith('_s') else
                    round(v, 1) if k == 'peak_rss_mb' else v) for k, v in r.items() if k in keep}

    summary = {
        'benchmark': 'scaling',
        'machine': f'{platform.machine()}, {os.cpu_count()} cpus',
        'sizes': sizes,
        'exponents': {k: (round(v, 3) if v is not None else None) for k, v in exponents.items()},
        'local_exponents': local,
        'runs': [compact(r) for r in results],
        'warehouse': [compact(r) for r in warehouse],
        'target_1024_both_fields_solved': bool(direct_1024),
        'target_descent_everywhere_exact_methods': all_descent,
        'target_exponent_le_1_3_direct': (exponents.get('direct') is not None
                                          and exponents['direct'] <= 1.3),
    }
    print(json.dumps(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())
