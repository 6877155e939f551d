#!/usr/bin/env python3
"""Live goal changes: time from a /goal_pose to the new gradient grids in the policy node, in one run.

Usage: scripts/with_env.sh python benchmarks/live_goal.py [--envs two_room,office] [--goals 5] [--repeats 3]

Two parts, per map:

1. The re-solve candidates (ROS-free, the same goals, side by side in this process, ``--repeats``
   rounds, medians): the potentials of both fields for a new goal by
   - ``direct``: today's compute_fields solves (SuperLU from scratch, both fields in two threads);
   - ``reuse_ordering``: (a) the MMD ordering of the map computed once, each goal's systems permuted
     by it and factorised with NATURAL (same precision argument, no ordering work per goal);
   - ``capacitance``: (b) harmonic_field.resolve.GoalResolver: the goal-independent operators factorised
     once, the goal imposed by a small capacitance system (both fields, two threads, the certified bound
     and the descent check included; the whole fields object, as the field node publishes it, is timed
     separately as ``capacitance_fields``);
   - ``iterative``: (c) preconditioned CG on each goal's system, preconditioned by the factorised
     goal-independent operator, warm-started from the previous goal's potentials, to a relative
     residual of 1e-12;
   with each one's largest componentwise relative difference from the direct solve over the free cells.
2. The graph (field, sim, policy; one process, EventsExecutor) with the policy idle: a PoseStamped on
   /goal_pose, and the time until the policy node holds the new Dirichlet *and* Neumann grids, once with
   ``live_goal_solver: direct`` (before) and once with ``capacitance`` (after; the resolver is prepared in
   the background after start-up and the measurement waits for it), and with ``capacitance_blocking``
   (the stagnation repair's streamline check before publishing instead of right after; with
   ``capacitance`` the time to the checked grids, and how often they had to be republished, is reported
   too). Reported: that latency (median, max),
   the field node's own time for the same goals, and the rest (publishing, DDS, the policy's rebuild), and the CPU time of the process per goal
   (all nodes and threads; on a shared machine less noisy than the wall time).

Target (issue 15): under 100 ms on a 256 x 256 map (the office map). The last line is a JSON summary
(``results``: the graph with the capacitance re-solver, keys as before; ``before``: the same with the
direct re-solve; ``blocking``: capacitance_blocking; ``candidates``: part 1).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import numpy as np  # noqa: E402

#: goals per environment (free cells, spread over the map)
GOALS = {'two_room': [(4.0, 10.0), (20.0, 10.0), (9.0, 4.0), (24.0, 2.0), (2.5, 2.5), (21.0, 3.0)],
         'office': [(4.0, 24.0), (22.0, 17.0), (12.8, 12.8), (5.0, 10.0), (20.0, 2.0), (16.0, 4.0)]}
TARGET_MS = 100


# ----------------------------------------------------------------------------------- candidates


def _rel(a, b, mask):
    m = mask & (b > 0)
    return float((np.abs(a - b)[m] / b[m]).max(initial=0.0))


def candidates(env_name: str, n_goals: int, repeats: int) -> dict:
    from concurrent.futures import ThreadPoolExecutor

    from scipy.sparse import linalg as splinalg

    from harmonic_field.fields import goal_domain
    from harmonic_field.laplace import dirichlet_system, neumann_system, solve_dirichlet, solve_neumann
    from harmonic_field.maps import load_map
    from harmonic_field.resolve import GoalResolver
    from harmonic_nav.envs import load_environment

    env = load_environment(env_name)
    omap = load_map(env.map_yaml)
    t = time.perf_counter()
    resolver = GoalResolver(omap, env.goal)
    setup = time.perf_counter() - t
    # (a): the MMD elimination order of the map's free cells, from the goal-independent Dirichlet factor
    order_d = np.argsort(resolver.op_d.perm)      # position -> cell (free cells, row-major numbering)
    order_n = np.argsort(resolver.op_n.perm)
    goals = GOALS[env_name][:n_goals]
    domains = {g: goal_domain(omap, g, 0.4, 0.2) for g in goals}
    ref = {}
    times = {k: [] for k in ('direct', 'reuse_ordering', 'capacitance', 'capacitance_fields', 'iterative')}
    errors = {k: [] for k in ('reuse_ordering', 'capacitance', 'iterative')}
    verified = {'capacitance': [], 'iterative': []}
    iterations = []

    def both(fd, fn):
        with ThreadPoolExecutor(max_workers=2) as pool:
            jd, jn = pool.submit(fd), pool.submit(fn)
            return jd.result(), jn.result()

    def cg(kind, free, goal, source, x0):
        unknown, (matrix, rhs, _) = (dirichlet_system(free, goal) if kind == 'dirichlet'
                                     else neumann_system(free, goal, source))
        op = resolver.op_d if kind == 'dirichlet' else resolver.op_n
        idx = resolver.index[unknown]

        def prec(r):
            b = np.zeros(resolver.n)
            b[idx] = r
            return op.solve(b)[idx]

        m = splinalg.LinearOperator(matrix.shape, prec)
        count = [0]
        x, info = splinalg.cg(matrix, rhs, x0=x0[unknown], rtol=1e-12, atol=0.0, M=m, maxiter=500,
                              callback=lambda _: count.__setitem__(0, count[0] + 1))
        out = np.zeros(free.shape)
        out[unknown] = x
        out[goal if kind == 'dirichlet' else source] = 1.0
        return out, info == 0, count[0]

    for rep in range(repeats):
        prev = None
        for g in goals:
            _, _, free, goal, source, *_ = domains[g]
            t = time.perf_counter()
            p, phi = both(lambda: solve_dirichlet(free, goal), lambda: solve_neumann(free, goal, source))
            times['direct'].append(time.perf_counter() - t)
            ref[g] = (p, phi)
            t = time.perf_counter()
            pa, phia = both(lambda: solve_dirichlet(free, goal, permc_spec='GRID_ND', order=order_d),
                            lambda: solve_neumann(free, goal, source, permc_spec='GRID_ND', order=order_n))
            times['reuse_ordering'].append(time.perf_counter() - t)
            t = time.perf_counter()
            try:
                def solved(kind, src):
                    values, _, certify = resolver._field(kind, goal, src)
                    certify()
                    return values

                pb, phib = both(lambda: solved('dirichlet', None), lambda: solved('neumann', source))
                ok = True
            except Exception:           # noqa: BLE001 - a candidate that cannot certify is reported, not fatal
                pb, phib, ok = p, phi, False
            times['capacitance'].append(time.perf_counter() - t)
            t = time.perf_counter()
            f = resolver.solve(g)
            times['capacitance_fields'].append(time.perf_counter() - t)
            ok = ok and f.stats['resolve']['fallback'] is None
            warm = prev if prev is not None else (np.zeros(free.shape), np.zeros(free.shape))
            t = time.perf_counter()
            (pc, okd, itd), (phic, okn, itn) = both(lambda: cg('dirichlet', free, goal, None, warm[0]),
                                                    lambda: cg('neumann', free, goal, source, warm[1]))
            times['iterative'].append(time.perf_counter() - t)
            prev = (pc, phic)
            if rep == 0:
                mask = free & ~goal
                errors['reuse_ordering'].append(max(_rel(pa, p, mask), _rel(phia, phi, mask & ~source)))
                errors['capacitance'].append(max(_rel(pb, p, mask), _rel(phib, phi, mask & ~source)))
                errors['iterative'].append(max(_rel(pc, p, mask), _rel(phic, phi, mask & ~source)))
                verified['capacitance'].append(bool(ok))
                verified['iterative'].append(bool(okd and okn and (pc[mask] > 0).all()))
                iterations.append([itd, itn])
    med = {k: round(1e3 * float(np.median(v)), 1) for k, v in times.items()}
    return {'env': env_name, 'goals': len(goals), 'repeats': repeats, 'free_cells': resolver.n,
            'capacitance_setup_ms': round(1e3 * setup, 1), 'potentials_ms_median': med,
            'max_componentwise_rel_diff_vs_direct': {k: float(max(v)) for k, v in errors.items()},
            'capacitance_certified_all': all(verified['capacitance']),
            'iterative_converged_positive_all': all(verified['iterative']),
            'iterative_cg_iterations': iterations}


# ----------------------------------------------------------------------------------- the graph


def measure(env_name: str, n_goals: int, domain_id: int, live_solver: str = 'capacitance') -> dict:
    from geometry_msgs.msg import PoseStamped
    from hnav_ros import qos
    from harmonic_nav.envs import load_environment
    from harmonic_nav.runner import start_graph
    from mixing_policy.policy_node import PolicyNode
    from harmonic_field.field_node import FieldNode
    env = load_environment(env_name)
    graph = start_graph(env, ['-p', 'mixing_policy:mode:=idle', '-p', f'harmonic_field:live_goal_solver:={live_solver}'],
                        domain_id=domain_id)
    policy = next(n for n in graph.nodes if isinstance(n, PolicyNode))
    field = next(n for n in graph.nodes if isinstance(n, FieldNode))
    pub = graph.collector.create_publisher(PoseStamped, qos.GOAL_POSE, qos.RELIABLE)
    latencies, solves, totals, methods, cpus, finals, republished = [], [], [], [], [], [], []
    shape = None
    setup_ms = None
    try:
        if not graph.spin_until(lambda: policy.controller is not None and pub.get_subscription_count() > 0, 60):
            raise RuntimeError('the graph did not come up')
        shape = list(field.omap.shape)          # the managed field node drops its map at cleanup
        if field._take_resolver() is not None:  # prepared in the background after start-up: wait for it
            setup_ms = round(1e3 * field.resolver.setup_seconds, 1)
        for goal in GOALS[env_name][:n_goals]:
            msg = PoseStamped()
            msg.header.frame_id = 'map'
            msg.pose.position.x, msg.pose.position.y = goal
            msg.pose.orientation.w = 1.0

            seen = []                           # the field node's fields for this goal (first, final)

            def arrived(final=False):
                f = field.fields
                if tuple(f.goal_xy) != goal:
                    return False
                if not any(x is f for x in seen):
                    seen.append(f)
                if final and (f.stats.get('resolve') or {}).get('streamlines') == 'pending':
                    return False
                g = policy.grids
                want = [f] if final else seen
                return (policy.controller is not None and 'dirichlet' in g and 'neumann' in g
                        and any(np.array_equal(g['dirichlet'], x.dir_dirichlet)
                                and np.array_equal(g['neumann'], x.dir_neumann) for x in want))

            t0, c0 = time.perf_counter(), time.process_time()
            pub.publish(msg)
            if not graph.spin_until(arrived, 30):
                raise RuntimeError(f'goal {goal} never reached the policy')
            latencies.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
            if not graph.spin_until(lambda: arrived(final=True), 30):
                raise RuntimeError(f'goal {goal}: the final fields never reached the policy')
            finals.append(time.perf_counter() - t0)
            republished.append(not (field.fields.stats.get('resolve') or {}).get('candidate_kept', True))
            fs = seen[0]                         # the fields first published (timings up to publishing)
            solves.append(fs.solve_seconds['both_wall'])
            totals.append(fs.solve_seconds.get('total', np.nan))
            methods.append((fs.stats.get('resolve') or {'method': 'direct'})['method'])
            print(f'{env_name} [{live_solver}] goal {goal}: policy has the new grids after {latencies[-1] * 1e3:.0f} ms '
                  f'(potentials {solves[-1] * 1e3:.0f} ms, {methods[-1]})', file=sys.stderr)
    finally:
        graph.shutdown()
    lat = np.array(latencies)
    out = {'env': env_name, 'grid': shape, 'goals': len(latencies), 'live_goal_solver': live_solver,
           'latency_ms': {'median': round(1e3 * float(np.median(lat)), 1), 'max': round(1e3 * float(lat.max()), 1),
                          'all': [round(1e3 * x, 1) for x in latencies]},
           'solve_ms': {'median': round(1e3 * float(np.median(solves)), 1)},
           'transport_ms_median': round(1e3 * float(np.median(lat - np.array(solves))), 1),
           'methods': methods, 'resolver_setup_ms': setup_ms,
           # live_goal_solver capacitance: the streamline check of the repair runs after publishing; the
           # time until the policy holds the final (checked) grids, and the goals where they were republished
           'final_latency_ms': {'median': round(1e3 * float(np.median(finals)), 1),
                                'max': round(1e3 * float(np.max(finals)), 1)},
           'republished': int(sum(republished)),
           # CPU seconds of this process (every node, all threads) per goal: less sensitive to other load
           'cpu_ms': {'median': round(1e3 * float(np.median(cpus)), 1)}}
    if np.all(np.isfinite(totals)):
        out['field_total_ms'] = {'median': round(1e3 * float(np.median(totals)), 1)}
        out['after_field_ms_median'] = round(1e3 * float(np.median(lat - np.array(totals))), 1)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--envs', default='two_room,office')
    parser.add_argument('--goals', type=int, default=5)
    parser.add_argument('--repeats', type=int, default=3, help='rounds of the candidate comparison')
    parser.add_argument('--no-candidates', action='store_true', help='the graph part only')
    args = parser.parse_args()
    out, before, blocking, cands = [], [], [], []
    for i, name in enumerate(args.envs.split(',')):
        if not args.no_candidates:
            c = candidates(name, args.goals, args.repeats)
            cands.append(c)
            m = c['potentials_ms_median']
            e = c['max_componentwise_rel_diff_vs_direct']
            print(f'{name} ({c["free_cells"]} free cells), both potentials for a new goal, median of '
                  f'{c["goals"]} goals x {c["repeats"]}: direct {m["direct"]:.0f} ms | (a) reuse ordering '
                  f'{m["reuse_ordering"]:.0f} ms (rel diff {e["reuse_ordering"]:.0e}) | (b) capacitance '
                  f'{m["capacitance"]:.0f} ms (rel diff {e["capacitance"]:.0e}, certified: '
                  f'{c["capacitance_certified_all"]}; whole fields {m["capacitance_fields"]:.0f} ms; setup once '
                  f'{c["capacitance_setup_ms"]:.0f} ms) | (c) warm CG {m["iterative"]:.0f} ms (rel diff '
                  f'{e["iterative"]:.0e})')
        b = measure(name, args.goals, 70 + 3 * i, 'direct')
        k = measure(name, args.goals, 71 + 3 * i, 'capacitance_blocking')
        r = measure(name, args.goals, 72 + 3 * i, 'capacitance')
        before.append(b)
        blocking.append(k)
        out.append(r)
        print(f'{name} {r["grid"][0]}x{r["grid"][1]}: goal -> new grids in the policy, median (max): before '
              f'(direct re-solve) {b["latency_ms"]["median"]:.0f} ms ({b["latency_ms"]["max"]:.0f}) | capacitance '
              f'with the streamline check before publishing {k["latency_ms"]["median"]:.0f} ms '
              f'({k["latency_ms"]["max"]:.0f}) | capacitance, check after publishing {r["latency_ms"]["median"]:.0f} ms '
              f'({r["latency_ms"]["max"]:.0f}), checked grids at {r["final_latency_ms"]["median"]:.0f} ms, '
              f'republished for {r["republished"]} of {r["goals"]} goals; of the last, the field node '
              f'{r.get("field_total_ms", {}).get("median", float("nan")):.0f} ms (potentials '
              f'{r["solve_ms"]["median"]:.0f} ms) and {r.get("after_field_ms_median", float("nan")):.0f} ms '
              f'publishing, DDS and the policy rebuild; CPU per goal {b["cpu_ms"]["median"]:.0f} / '
              f'{k["cpu_ms"]["median"]:.0f} / {r["cpu_ms"]["median"]:.0f} ms')
    big = next((r for r in out if r['grid'] == [256, 256]), None)
    if big:
        print(f'256x256 target < {TARGET_MS} ms: {"met" if big["latency_ms"]["median"] < TARGET_MS else "not met"} '
              f'(median {big["latency_ms"]["median"]:.0f} ms, max {big["latency_ms"]["max"]:.0f} ms)')
    print(json.dumps({'benchmark': 'live_goal', 'results': out, 'before': before, 'blocking': blocking,
                      'candidates': cands,
                      'target_ms_256': TARGET_MS,
                      'target_met': bool(big and big['latency_ms']['median'] < TARGET_MS),
                      'machine': f'{os.cpu_count()} cores'}))


if __name__ == '__main__':
    main()
