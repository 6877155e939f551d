#!/usr/bin/env python3
"""Soak: learn for many trials through the ROS graph; memory (RSS), step latency and CPU at intervals.

Usage: scripts/with_env.sh python benchmarks/soak.py [--trials 2000] [--every 100] [--env two_room]
                                                   [--in-process] [--headless] [--scan-probe]

The graph runs with each node in its own process (``--in-process``: one executor, as ``hnav run``).
A probe in the runner subscribes to /odom and /cmd_accel and matches their stamps: the step latency
is the wall time from an /odom to the command that answers it, attributed to the trial it belongs to
(by the trial report that follows), the loop rate the sim steps per wall second. Every ``--every``
learning trials it prints p50/p99 over the interval's learning-trial steps (``all p50``: every step,
``eval p50``: the greedy evaluation's), the RSS of each node process and of the runner, and the CPU
time (user + system) each of them spent per step. The drift is the last interval's p50 over the first's,
both over learning steps: the row printed after the last interval holds only the final greedy
evaluation (star starts at rest), not a comparable interval. The summary also gives the growth of each
RSS from the end of the first interval to the end. Targets: RSS growth under 20 MB over 2,000 trials
(issue 7), p50 drift <= 1.1 (issue 15). ``--headless`` soaks the ROS-free learning loop alone: per
interval the p50/p99 of the policy's answer to a state (the driver's round), the sim step, steps per
learning trial and mean speed, and the RSS of this process. ``--scan-probe`` is the probe as it was
before the fix (it counted learned trials by a scan of every report, each time the runner's executor
handled a message), for comparison. The last line is a JSON summary.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time

import numpy as np

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def rss_mb(pid: int | str = 'self') -> float:
    with open(f'/proc/{pid}/status') as fh:
        for line in fh:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    return float('nan')


def cpu_s(pid: int | str = 'self') -> float:
    """User + system CPU seconds of a process so far (/proc/PID/stat)."""
    with open(f'/proc/{pid}/stat') as fh:
        fields = fh.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def machine_busy_s() -> float:
    """CPU seconds the whole machine has been busy (all cores; /proc/stat): the soak's processes and others."""
    with open('/proc/stat') as fh:
        v = [int(x) for x in fh.readline().split()[1:]]
    return (sum(v[:8]) - v[3] - v[4]) / os.sysconf('SC_CLK_TCK')   # all but idle and iowait


def summarise(rows: list[dict], names: list[str]) -> dict:
    first, last = rows[0], rows[-1]
    out = {'intervals': len(rows), 'trials': last['trials'],
           'rss_mb_first': {n: round(first['rss'][n], 1) for n in names},
           'rss_mb_last': {n: round(last['rss'][n], 1) for n in names},
           'rss_growth_mb': {n: round(last['rss'][n] - first['rss'][n], 1) for n in names}}
    out['rss_growth_mb_max'] = max(out['rss_growth_mb'].values())
    if 'p50_ms' in first and first['p50_ms'] and last['p50_ms']:
        out['latency_p50_drift'] = round(last['p50_ms'] / first['p50_ms'], 3)
        out['latency_p99_drift'] = round(last['p99_ms'] / first['p99_ms'], 3) if first['p99_ms'] else None
    return out


def soak_headless(env, trials: int, every: int, seed: int) -> dict:
    """The ROS-free loop: per interval, the wall time of the policy's answer to a state (the driver's
    round: inversion, exploration, TD update, controller) p50/p99, the sim step's, the steps per learning
    trial and the mean speed the robot acted at, so that a drift of the graph can be told from a drift
    of the work a step does."""
    from harmonic_nav.headless import build_session, build_world
    from mixing_policy.driver import TrialDriver, drive_sims
    from mixing_policy.session import SessionConfig
    world = build_world(env)
    session = build_session(world, SessionConfig(trials=trials, eval_every=every, seed=seed))
    rows, t0, mark = [], time.perf_counter(), [every]
    act: list[float] = []
    by_kind: dict[str, list[float]] = {}
    sim_t: list[float] = []
    speed: list[float] = []
    learn_steps = [0, 0]                # steps and trials of learning trials in this interval

    class TimedDriver(TrialDriver):
        def run_round(self):
            kinds = [t.kind for t in self.schedule.running()]
            t = time.perf_counter()
            out = super().run_round()
            if all(a.end is None for a in out):
                act.append(time.perf_counter() - t)
                by_kind.setdefault(kinds[0], []).append(act[-1])
            return out

    class TimedSim:
        def __init__(self, sim):
            self.sim = sim

        def __getattr__(self, name):
            return getattr(self.sim, name)

        def step(self, acc):
            speed.append(float(np.hypot(*self.sim.vel)))
            t = time.perf_counter()
            r = self.sim.step(acc)
            sim_t.append(time.perf_counter() - t)
            return r

    print(f'{"trials":>7} {"wall s":>8} {"act p50 ms":>10} {"act p99 ms":>10} {"sim p50 ms":>10} '
          f'{"steps/trial":>11} {"speed":>6} {"rss MB":>8}')

    def on_trial(end):
        rec = end.record
        if rec['kind'] == 'learn':
            learn_steps[0] += rec['steps']
            learn_steps[1] += 1
        if session.learn_done >= mark[0]:
            a = np.array(act) * 1e3
            rows.append({'trials': session.learn_done, 'wall_s': time.perf_counter() - t0,
                         'p50_ms': float(np.percentile(a, 50)), 'p99_ms': float(np.percentile(a, 99)),
                         'sim_p50_ms': float(np.percentile(np.array(sim_t) * 1e3, 50)),
                         'steps_per_learn_trial': learn_steps[0] / max(learn_steps[1], 1),
                         'mean_speed': float(np.mean(speed)), 'rss': {'headless': rss_mb()}})
            r = rows[-1]
            print(f'{r["trials"]:7d} {r["wall_s"]:8.1f} {r["p50_ms"]:10.3f} {r["p99_ms"]:10.3f} '
                  f'{r["sim_p50_ms"]:10.3f} {r["steps_per_learn_trial"]:11.1f} {r["mean_speed"]:6.2f} '
                  f'{r["rss"]["headless"]:8.1f}  ' +
                  ' '.join(f'{k} {len(v)} {np.percentile(v, 50) * 1e3:.3f}' for k, v in by_kind.items()), flush=True)
            by_kind.clear()
            act.clear(), sim_t.clear(), speed.clear()
            learn_steps[:] = [0, 0]
            mark[0] += every
    drive_sims(TimedDriver(session), [TimedSim(world.sim()) for _ in range(session.robots)],
               on_trial=on_trial)
    out = summarise(rows, ['headless'])
    out['steps_per_learn_trial'] = [round(r['steps_per_learn_trial'], 1) for r in rows]
    out['mean_speed'] = [round(r['mean_speed'], 3) for r in rows]
    return out


def soak_ros(env, trials: int, every: int, seed: int, processes: bool, scan_probe: bool = False) -> dict:
    from geometry_msgs.msg import AccelStamped
    from hnav_ros import qos
    from harmonic_nav.runner import start_graph
    from nav_msgs.msg import Odometry

    ckpt = os.path.join(tempfile.mkdtemp(prefix='hnav-soak-'), 'checkpoint.pt')
    args = ['-p', 'mixing_policy:mode:=learn', '-p', f'mixing_policy:trials:={trials}',
            '-p', f'mixing_policy:eval_every:={every}', '-p', f'mixing_policy:seed:={seed}',
            '-p', f'mixing_policy:checkpoint:={ckpt}']
    graph = start_graph(env, args, processes=processes)
    sent: dict[tuple, float] = {}
    cur: list[float] = []               # latencies of the trial running now (its kind is known at its report)
    lat: dict[str, list[float]] = {}    # this interval's latencies by trial kind
    steps = [0]
    seen = [0, 0]                       # reports attributed so far, learning trials among them

    def attribute() -> int:
        """Learning trials reported so far; the latencies since the last report go to its trial's kind.
        Incremental: O(new reports), not a scan of every report on every message."""
        trials = graph.collector.trials
        if len(trials) > seen[0]:
            seen[1] += sum(t.get('kind') == 'learn' for t in trials[seen[0]:])
            seen[0] = len(trials)
            lat.setdefault(trials[-1].get('kind'), []).extend(cur)
            cur.clear()
        return seen[1]

    def on_odom(msg):
        attribute()
        sent[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = time.perf_counter()
        steps[0] += 1

    def on_cmd(msg):
        t = sent.pop((msg.header.stamp.sec, msg.header.stamp.nanosec), None)
        if t is not None:
            cur.append(time.perf_counter() - t)
        if len(sent) > 1000:
            sent.clear()
    graph.collector.create_subscription(Odometry, qos.ODOM, on_odom, qos.RELIABLE)
    graph.collector.create_subscription(AccelStamped, qos.CMD_ACCEL, on_cmd, qos.RELIABLE)
    names = [n for n, _ in graph.commands] if processes else ['graph']
    pids = {n: p.pid for (n, _), p in zip(graph.commands, graph.procs)} if processes else {'graph': 'self'}
    names.append('runner') if processes else None
    pids.setdefault('runner', 'self')
    if scan_probe:                      # the probe before the fix: a scan of every report per message
        def learned():
            attribute()
            return sum(t.get('kind') == 'learn' for t in graph.collector.trials)
    else:
        learned = attribute
    rows, mark, t0, t_mark, s_mark = [], every, time.perf_counter(), time.perf_counter(), 0
    cpu_mark = {n: cpu_s(pids[n]) for n in names}
    busy_mark = machine_busy_s()
    print(f'{"trials":>7} {"wall s":>8} {"steps/s":>8} {"p50 ms":>7} {"p99 ms":>7} {"all p50":>7} '
          f'{"eval p50":>8}  ' + ' '.join(f'{n + " MB":>15}' for n in names) + '  CPU ms/step: ' + ' '.join(names)
          + '  other: cores busy outside the soak')
    try:
        while True:
            graph.spin_until(lambda: learned() >= mark or graph.collector.done or bool(graph.collector.failed),
                             3600)
            if graph.collector.failed:
                raise RuntimeError(graph.collector.failed)
            now = time.perf_counter()
            learned()
            n_steps = steps[0] - s_mark
            cpu = {n: cpu_s(pids[n]) for n in names}
            busy = machine_busy_s()
            ours = sum(cpu[n] - cpu_mark[n] for n in names)
            learn = np.array(lat.get('learn', [])) * 1e3
            every_kind = np.concatenate([np.array(v) for v in lat.values()] or [np.zeros(0)]) * 1e3
            ev = np.array(lat.get('eval', [])) * 1e3
            pct = lambda a, q: float(np.percentile(a, q)) if len(a) else None  # noqa: E731
            row = {'trials': learned(), 'wall_s': now - t0, 'steps_per_s': n_steps / (now - t_mark),
                   'learn_steps': len(learn), 'p50_ms': pct(learn, 50), 'p99_ms': pct(learn, 99),
                   'all_p50_ms': pct(every_kind, 50), 'eval_p50_ms': pct(ev, 50),
                   'cpu_ms_per_step': {n: 1e3 * (cpu[n] - cpu_mark[n]) / max(n_steps, 1) for n in names},
                   'other_cores': (busy - busy_mark - ours) / (now - t_mark),
                   'rss': {n: rss_mb(pids[n]) for n in names}}
            rows.append(row)
            f = lambda v, w=7: f'{v:{w}.3f}' if v is not None else f'{"-":>{w}}'  # noqa: E731
            print(f'{row["trials"]:7d} {row["wall_s"]:8.1f} {row["steps_per_s"]:8.0f} {f(row["p50_ms"])} '
                  f'{f(row["p99_ms"])} {f(row["all_p50_ms"])} {f(row["eval_p50_ms"], 8)}  ' +
                  ' '.join(f'{row["rss"][n]:15.1f}' for n in names) + '  ' +
                  ' '.join(f'{row["cpu_ms_per_step"][n]:.3f}' for n in names) + f'  other {row["other_cores"]:.2f}',
                  flush=True)
            lat.clear()
            t_mark, s_mark, cpu_mark, busy_mark = now, steps[0], cpu, busy
            mark += every
            if graph.collector.done:
                break
    finally:
        graph.shutdown()
    # the drift compares learning steps of the first and the last interval of learning trials: the row
    # after the last mark holds only the final greedy evaluation (star starts, no learning), another mix
    learning_rows = [r for r in rows if r['learn_steps']]
    out = summarise(rows, names)
    out.pop('latency_p50_drift', None), out.pop('latency_p99_drift', None)
    first, last = learning_rows[0], learning_rows[-1]
    out.update(latency_p50_ms_first=round(first['p50_ms'], 3), latency_p50_ms_last=round(last['p50_ms'], 3),
               latency_p50_drift=round(last['p50_ms'] / first['p50_ms'], 3),
               latency_p99_drift=round(last['p99_ms'] / first['p99_ms'], 3),
               latency_p50_ms=[round(r['p50_ms'], 3) for r in learning_rows],
               final_eval_p50_ms=round(rows[-1]['eval_p50_ms'], 3) if rows[-1]['eval_p50_ms'] else None,
               cpu_ms_per_step_first={n: round(first['cpu_ms_per_step'][n], 3) for n in names},
               cpu_ms_per_step_last={n: round(last['cpu_ms_per_step'][n], 3) for n in names},
               cpu_ms_per_step_drift=round(sum(last['cpu_ms_per_step'].values()) /
                                           sum(first['cpu_ms_per_step'].values()), 3),
               steps_per_s=[round(r['steps_per_s']) for r in learning_rows],
               other_cores=[round(r['other_cores'], 2) for r in learning_rows], scan_probe=scan_probe)
    out.update(load_fit(learning_rows))
    return out


def load_fit(rows: list[dict]) -> dict:
    """The p50 of the intervals fitted as a + b * (cores busy outside the soak) + c * (trials / 1000):
    on a shared machine the other load moves single intervals by tens of percent, so the drift with that
    load held at its mean (``latency_p50_drift_load_held``) tells ageing from neighbours."""
    if len(rows) < 4:
        return {}
    y = np.array([r['p50_ms'] for r in rows])
    other = np.array([r['other_cores'] for r in rows])
    t = np.array([r['trials'] for r in rows]) / 1000.0
    (a, b, c), *_ = np.linalg.lstsq(np.column_stack([np.ones_like(t), other, t]), y, rcond=None)
    at = lambda tt: a + b * other.mean() + c * tt  # noqa: E731
    return {'latency_p50_fit': {'ms': round(float(a), 3), 'ms_per_other_core': round(float(b), 3),
                                'ms_per_1000_trials': round(float(c), 3)},
            'latency_p50_drift_load_held': round(float(at(t[-1]) / at(t[0])), 3)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--env', default='two_room')
    parser.add_argument('--trials', type=int, default=2000)
    parser.add_argument('--every', type=int, default=100, help='learning trials per interval (and evaluation)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--in-process', action='store_true', help='one executor for the three nodes')
    parser.add_argument('--headless', action='store_true', help='the ROS-free loop alone')
    parser.add_argument('--scan-probe', action='store_true',
                        help='diagnosis: the probe as before the fix, counting learned trials by a scan of every '
                             'report at each message the runner handles (O(trials) per message)')
    args = parser.parse_args()
    if args.trials < 2 * args.every:
        parser.error('--trials must cover at least two intervals (--every)')
    import torch
    torch.set_num_threads(1)
    from harmonic_nav.envs import load_environment
    env = load_environment(args.env)
    print(f'# soak: {args.trials} trials, {args.env}, {"headless" if args.headless else "ROS graph"}'
          f'{"" if args.headless else (", in-process" if args.in_process else ", node processes")}; '
          f'{platform.machine()}, {os.cpu_count()} cpus, python {platform.python_version()}', file=sys.stderr)
    if args.headless:
        out = soak_headless(env, args.trials, args.every, args.seed)
    else:
        out = soak_ros(env, args.trials, args.every, args.seed, processes=not args.in_process,
                       scan_probe=args.scan_probe)
    out.update(benchmark='soak', env=args.env, via='headless' if args.headless else 'ros',
               target_rss_growth_mb=20.0, rss_target_met=out['rss_growth_mb_max'] < 20.0,
               machine=platform.machine(), cpus=os.cpu_count())
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
