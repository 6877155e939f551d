#!/usr/bin/env python3
"""Large maps: the Nav2 warehouse through the CLI, the streamline check, the memory model.

Usage: scripts/with_env.sh python benchmarks/large_maps.py [--skip-cli]

1. `hnav field --json` on config/maps/nav2/warehouse.yaml (1674 x 1006 at 3 cm, 1.3M free cells), wall
   time, streamline check included (target < 60 s), and the time of both fields (target < 5 s), three
   runs (`--repeats`) in fresh processes, the run of median both-field time reported; alternating with
   them, the same with the fields solved side by side (`-p harmonic_field:parallel_solve_gb:=8`: CHOLMOD's
   Neumann solve in a forked child), and for each run the peak of the summed PSS of its process tree
   (the memory of parent and child together); and `hnav eval
   --policy dirichlet --headless` there, peak RSS of the process (target < 1.5 GB). Each runs in its own
   process. Beside the CLI run (whose factorisation is the default, CHOLMOD where cvxopt is installed),
   both fields of the same map and goal with each factorisation, SuperLU and CHOLMOD, each in a child
   process of its own: their solve times side by side and the largest difference between their
   potentials.
2. The streamline check on the Nav2 depot (156k free cells): linked (the default, link_tol 0.05 cell)
   against exact (every streamline integrated to its end), time ratio and cells where they differ, and
   beside them the cells where the exact check changes when its Euler step is halved.
3. The memory model (harmonic_field.laplace.solve_memory_bytes) against one measured solve (an open
   square of 1024 x 1024 cells, in a child process), and the largest square open map whose fields
   solve within 24 GB by that model (one field at a time, the order compute_fields uses on large maps).
The last line is a JSON summary.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
WAREHOUSE = ROOT / 'config' / 'maps' / 'nav2' / 'warehouse.yaml'
DEPOT = ROOT / 'config' / 'maps' / 'nav2' / 'depot.yaml'
GOAL = '-3.15,3.09'          # the warehouse cell farthest from any obstacle


def child(cmd: list[str]) -> tuple[float, float, str]:
    """Run a command; (wall s, peak RSS of it in GB, stdout)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t = time.perf_counter()
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    if peak <= before:
        print('warning: peak RSS not above an earlier child; reported as the running maximum', file=sys.stderr)
    return wall, peak * 1024 / 1e9, out.stdout


def _tree(pid: int) -> list[int]:
    """``pid`` and its descendants (from /proc)."""
    out = [pid]
    try:
        for task in os.listdir(f'/proc/{pid}/task'):
            with open(f'/proc/{pid}/task/{task}/children') as fh:
                for kid in fh.read().split():
                    out += _tree(int(kid))
    except OSError:
        pass
    return out


def _pss(pid: int) -> int:
    try:
        with open(f'/proc/{pid}/smaps_rollup') as fh:
            for line in fh:
                if line.startswith('Pss:'):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def sampled_child(cmd: list[str], every: float = 0.02) -> tuple[float, float, str]:
    """Run a command; (wall s, the peak of the summed PSS of it and its descendants in GB, stdout). PSS
    splits the pages a forked child shares with its parent between them, so the sum is the memory of
    the whole tree; ru_maxrss, a process's own peak, would count the shared pages twice, or leave the child
    out. Sampled every ``every`` s: a spike shorter than that can be missed."""
    t = time.perf_counter()
    with tempfile.TemporaryFile('w+') as out, tempfile.TemporaryFile('w+') as err:   # files: a full pipe
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=out, stderr=err, text=True)  # would stop the child
        peak = 0
        while proc.poll() is None:
            peak = max(peak, sum(_pss(p) for p in _tree(proc.pid)))
            time.sleep(every)
        if proc.returncode:
            err.seek(0)
            raise subprocess.CalledProcessError(proc.returncode, cmd, stderr=err.read())
        out.seek(0)
        text = out.read()
    return time.perf_counter() - t, peak / 1e9, text


#: The memory budget that lets the warehouse's two fields solve side by side (its estimate for both: 3.8 GB).
SIDE_BY_SIDE = ['-p', 'harmonic_field:parallel_solve_gb:=8']


PEAK_WRAPPER = ('import resource, subprocess, sys\n'
                'r = subprocess.run(sys.argv[1:], check=True, capture_output=True, text=True)\n'
                'print(r.stdout.rstrip("\\n")); print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n')
"""A fresh Python that runs the command and prints its stdout, then its peak RSS in KB as the last line."""


def fresh_child(cmd: list[str]) -> tuple[float, float, str]:
    """Run a command under :data:`PEAK_WRAPPER`, so that its peak is its own (not the running maximum
    that :func:`child` reads): (wall s, peak RSS in GB, its stdout)."""
    t = time.perf_counter()
    res = subprocess.run([sys.executable, '-c', PEAK_WRAPPER] + cmd, cwd=ROOT, capture_output=True, text=True,
                         check=True, env=os.environ)
    wall = time.perf_counter() - t
    out, _, peak = res.stdout.rstrip('\n').rpartition('\n')
    return wall, int(peak) * 1024 / 1e9, out


def learn_run(hnav: list[str]) -> dict:
    """`hnav run --headless` on the warehouse, 2 learning trials and a greedy evaluation after them, with its
    rerun recording (the k map of every evaluation: 1.3M greedy inversions each): wall and peak RSS."""
    with tempfile.TemporaryDirectory() as tmp:
        wall, peak, text = fresh_child(hnav + [
            'run', '--headless', '--map', str(WAREHOUSE), f'--goal={GOAL}', '--trials', '2', '--eval-every', '2',
            '--seed', '0', '--no-figures', '--quiet', '--out', str(Path(tmp) / 'run'), '--json'])
    doc = json.loads(text.strip().splitlines()[-1])
    row = {'wall_s': round(wall, 1), 'peak_rss_gb': round(peak, 3), 'trials': 2,
           'crashes_during_learning': doc['crashes_during_learning'],
           'arrived': sum(t is not None for t in doc['learned']['times']), 'stars': len(doc['learned']['times'])}
    print(f'hnav run --headless, warehouse, 2 trials with its recording (k map at each evaluation): {wall:.1f} s, '
          f'peak RSS {peak:.2f} GB; {row["arrived"]} of {row["stars"]} stars arrived', flush=True)
    return row


def square_solve(n: int) -> None:
    """Child mode: solve both fields of an open n x n room, one at a time, with SuperLU (the solver
    whose peak the memory model estimates; CHOLMOD needs less); print the unknowns."""
    from harmonic_field.fields import compute_fields
    from harmonic_field.maps import OccupancyMap
    data = np.zeros((n, n), np.int8)
    data[[0, -1], :] = data[:, [0, -1]] = 100
    f = compute_fields(OccupancyMap(data, 0.05, (0.0, 0.0)), (n * 0.025, n * 0.025), robot_radius=0.0,
                       parallel=False, stagnation_repair=False, solver='superlu')
    print(json.dumps({'unknowns': f.stats['dirichlet']['unknowns'], 'nnz': f.stats['dirichlet']['factor_nnz']}))


def solver_fields(solver: str, out_dir: str) -> None:
    """Child mode: both fields of the warehouse with one factorisation (no stagnation repair: the
    solves are what is compared); the potentials go to ``out_dir``, the seconds to stdout."""
    from harmonic_field.fields import compute_fields
    from harmonic_field.maps import load_map
    gx, gy = (float(v) for v in GOAL.split(','))
    f = compute_fields(load_map(WAREHOUSE), (gx, gy), stagnation_repair=False, solver=solver)
    np.savez(Path(out_dir) / f'{solver}.npz', p=f.p_dirichlet, phi=f.phi_neumann, free=f.free)
    print(json.dumps({'solver': f.stats['solver'], 'seconds': {k: round(v, 3) for k, v in f.solve_seconds.items()},
                      'analysis_s': {k: f.stats[k].get('analysis_seconds') for k in ('dirichlet', 'neumann')}}))


def compare_solvers() -> dict | None:
    """SuperLU and CHOLMOD on the warehouse, each in its own process, one after the other."""
    from harmonic_field.laplace import _cvxopt_cholmod
    if _cvxopt_cholmod() is None:
        print('cvxopt is not installed: CHOLMOD not measured (pip install cvxopt==1.3.3)', flush=True)
        return None
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        for solver in ('superlu', 'cholmod'):
            _, _, text = child([sys.executable, __file__, '--child-solver', solver, tmp])
            res[solver] = json.loads(text.strip().splitlines()[-1])
        a, b = np.load(Path(tmp) / 'superlu.npz'), np.load(Path(tmp) / 'cholmod.npz')
        free = a['free']
        diff = {}
        for key in ('p', 'phi'):
            x, y = a[key][free], b[key][free]
            pos = x > 0
            diff[key] = float(np.max(np.abs(y[pos] - x[pos]) / x[pos]))
    s, c = res['superlu']['seconds']['both_wall'], res['cholmod']['seconds']['both_wall']
    out = {'superlu': res['superlu'], 'cholmod': res['cholmod'], 'superlu_over_cholmod': round(s / c, 2),
           'max_rel_difference': diff}
    print(f'both fields, warehouse, side by side: SuperLU {s:.1f} s, CHOLMOD {c:.1f} s ({s / c:.2f}x; target '
          f'< 5 s); largest relative difference of p {diff["p"]:.1e}, of phi {diff["phi"]:.1e}', flush=True)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--skip-cli', action='store_true', help='leave out part 1 (the warehouse CLI runs)')
    parser.add_argument('--square', type=int, default=1024, help='side of the measured open square (cells)')
    parser.add_argument('--repeats', type=int, default=3,
                        help='runs of `hnav field` on the warehouse, each in a fresh process; the median counts')
    parser.add_argument('--child-square', type=int, help=argparse.SUPPRESS)
    parser.add_argument('--child-solver', nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child_square:
        square_solve(args.child_square)
        return 0
    if args.child_solver:
        solver_fields(*args.child_solver)
        return 0
    from harmonic_field.checks import streamline_outcome
    from harmonic_field.fields import compute_fields
    from harmonic_field.laplace import solve_memory_bytes
    from harmonic_field.maps import load_map
    out = {'benchmark': 'large_maps'}
    hnav = [str(ROOT / 'hnav')]
    if not args.skip_cli:
        runs = {'default': [], 'side_by_side': []}
        for _ in range(args.repeats):             # each a fresh process, as a user runs it; the two alternate
            for how, extra in (('default', []), ('side_by_side', SIDE_BY_SIDE)):
                wall, peak, text = sampled_child(hnav + ['field', '--map', str(WAREHOUSE), f'--goal={GOAL}', '--json']
                                                 + extra)
                doc = json.loads(text.strip().splitlines()[-1])
                runs[how].append({
                    'wall_s': round(wall, 1), 'free_cells': doc['free_cells'], 'solver': doc.get('solver'),
                    'solve_s': doc['solve_seconds'], 'descent': doc['descent_reaches_goal'],
                    'streamline': doc['streamline_reaches_goal'], 'stagnation_repair': doc['stagnation_repair'],
                    'peak_total_gb': round(peak, 3), 'neumann_forked': doc['side_by_side']['neumann_forked'],
                    'forked_child_private_bytes': doc['side_by_side']['forked_child_private_bytes']})
                print(f'hnav field --json{" " + " ".join(extra) if extra else ""}, warehouse ({doc["free_cells"]:,} '
                      f'free cells): {wall:.1f} s wall (target < 60 s), both fields '
                      f'{doc["solve_seconds"]["both_wall"]:.2f} s (Neumann forked: {doc["side_by_side"]["neumann_forked"]}), '
                      f'peak {peak:.2f} GB (summed PSS of the process tree); descent {doc["descent_reaches_goal"]}, '
                      f'streamline {doc["streamline_reaches_goal"]}', flush=True)
        # the run of median both-field time stands for them (a fresh process pays for every new page of
        # memory, and that cost varies from run to run on a shared virtual machine)
        for how, key in (('default', 'field'), ('side_by_side', 'field_side_by_side')):
            by_time = sorted(runs[how], key=lambda r: r['solve_s']['both_wall'])
            out[key] = dict(by_time[len(by_time) // 2],
                            both_wall_runs_s=[round(r['solve_s']['both_wall'], 2) for r in runs[how]],
                            peak_total_gb_max=max(r['peak_total_gb'] for r in runs[how]))
        out['field_side_by_side']['params'] = SIDE_BY_SIDE[1]
        out['solvers'] = compare_solvers()
        wall, peak, _ = fresh_child(hnav + ['eval', '--map', str(WAREHOUSE), f'--goal={GOAL}', '--policy',
                                            'dirichlet', '--headless', '--seed', '0', '--json'])
        out['eval'] = {'wall_s': round(wall, 1), 'peak_rss_gb': round(peak, 3)}
        print(f'hnav eval --headless, warehouse: {wall:.1f} s, peak RSS {peak:.2f} GB (target < 1.5 GB)', flush=True)
        out['learn'] = learn_run(hnav)
    # 2. linked vs exact streamlines on the depot
    m = load_map(DEPOT)
    f = compute_fields(m, (4.625, 7.725), robot_radius=0.2, stagnation_repair=False)
    rows = {}
    for which in ('dirichlet', 'neumann'):
        t = time.perf_counter()
        linked = streamline_outcome(f, which)
        t_linked = time.perf_counter() - t
        t = time.perf_counter()
        exact = streamline_outcome(f, which, link_tol=0.0)
        t_exact = time.perf_counter() - t
        fine = streamline_outcome(f, which, link_tol=0.0, step=0.25)
        ok = lambda o: o[f.free] == 1  # noqa: E731
        rows[which] = {'linked_s': round(t_linked, 2), 'exact_s': round(t_exact, 2),
                       'speedup': round(t_exact / t_linked, 1),
                       'failed_linked': int((~ok(linked)).sum()), 'failed_exact': int((~ok(exact)).sum()),
                       'differ_linked_exact': int((ok(linked) != ok(exact)).sum()),
                       'differ_exact_half_step': int((ok(fine) != ok(exact)).sum())}
        r = rows[which]
        print(f'streamline check, depot ({int(f.free.sum()):,} cells, no stagnation repair), {which}: linked '
              f'{t_linked:.1f} s, exact {t_exact:.1f} s ({r["speedup"]}x); failing cells linked {r["failed_linked"]}, '
              f'exact {r["failed_exact"]}; they differ in {r["differ_linked_exact"]} cells, exact vs exact at '
              f'half the step in {r["differ_exact_half_step"]}', flush=True)
    out['streamline_depot'] = rows
    # 3. memory model: one measured square, and the largest square within 24 GB
    n = args.square
    _, peak_gb, text = fresh_child([sys.executable, __file__, '--child-square', str(n)])
    solved = json.loads(text.strip().splitlines()[0])
    peak = peak_gb * 1e9
    est = solve_memory_bytes(solved['unknowns'])
    out['square'] = {'side': n, 'unknowns': solved['unknowns'], 'factor_nnz': solved['nnz'],
                     'peak_rss_gb': round(peak / 1e9, 3), 'estimated_gb': round(est / 1e9, 3),
                     'estimate_over_measured': round(est / peak, 2)}
    print(f'open square {n} x {n}: peak RSS {peak / 1e9:.2f} GB (whole process), estimated solve {est / 1e9:.2f} GB '
          f'(ratio {est / peak:.2f})', flush=True)
    budget = 24e9
    lo, hi = 256, 20000
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if solve_memory_bytes((mid - 2) ** 2) <= budget:
            lo = mid
        else:
            hi = mid
    out['largest_square_24gb'] = {'side': lo, 'cells': lo * lo,
                                  'estimated_gb': round(solve_memory_bytes((lo - 2) ** 2) / 1e9, 1)}
    print(f'largest open square whose fields solve within 24 GB (model, one field at a time): {lo} x {lo} '
          f'({lo * lo / 1e6:.1f}M cells)', flush=True)
    out['target_field_lt_60s'] = out.get('field', {}).get('wall_s', math.inf) < 60
    out['target_eval_lt_1_5gb'] = out.get('eval', {}).get('peak_rss_gb', math.inf) < 1.5
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
