#!/usr/bin/env python3
"""`make bench`: run every benchmark, keep each one's JSON summary, write the performance section of docs/PERFORMANCE.md.

Usage: scripts/with_env.sh python tools/bench_report.py [--only a,b] [--no-soak] [--from-json] [--write]

Each benchmark runs in its own process (benchmarks/<name>.py); its last stdout line is its JSON
summary, saved as runs/bench/<name>.json next to its full output (<name>.log). ``--from-json``
renders from the saved files without running anything; ``--write`` replaces the text between
the ``bench-report`` markers of docs/PERFORMANCE.md with the rendered section. Every ratio in the section was
measured side by side in one run of one benchmark on the machine named in it.

The section has one row per measure of :data:`ROWS` (issue 15's table first), always: the verdict (met /
not met) is computed from the benchmark's JSON against :data:`TARGETS`, and a benchmark without a JSON
gives 'not run'. The 2,000-trial soak (about 7 minutes of the ~30) is in the default set; ``--no-soak``
(``make bench NOSOAK=1``) leaves it out, and then a soak.json saved earlier is rendered, or 'not run'.
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / 'runs' / 'bench'
BEGIN, END = '<!-- bench-report:begin -->', '<!-- bench-report:end -->'

#: name -> arguments of benchmarks/<name>.py (the defaults `make bench` uses)
BENCHMARKS = {
    'scaling': [],
    'loop': ['--repeat', '3'],
    'policy_step': ['--trials', '100'],
    'learning': [],
    'multi_robot': ['--seeds', '0,1,2,3,4'],
    'envelope': [],
    'large_maps': [],
    'live_goal': [],
    'soak': ['--trials', '2000', '--every', '100'],     # about 7 minutes (SKIPPABLE)
}


def cpu_model() -> str:
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.lower().startswith(('model name', 'cpu model')):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or 'unknown CPU'


def run(name: str, args: list[str]) -> dict:
    OUT.mkdir(parents=True, exist_ok=True)
    log = OUT / f'{name}.log'
    print(f'[bench] {name}: benchmarks/{name}.py {" ".join(args)} (output: {log})', file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    with open(log, 'w') as fh:
        proc = subprocess.run([sys.executable, str(ROOT / 'benchmarks' / f'{name}.py'), *args], cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=fh, text=True)
        fh.write(proc.stdout)
    lines = [ln for ln in proc.stdout.strip().splitlines() if ln.startswith('{')]
    if proc.returncode != 0 or not lines:
        raise SystemExit(f'bench_report: error: benchmarks/{name}.py failed (exit {proc.returncode}); see {log}')
    summary = json.loads(lines[-1])
    summary['_wall_s'] = round(time.perf_counter() - t0, 1)
    summary['_when'] = dt.datetime.now(dt.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')
    summary['_machine'] = f'{platform.machine()}, {os.cpu_count()} cores, {cpu_model()}'
    (OUT / f'{name}.json').write_text(json.dumps(summary, indent=1))
    print(f'[bench] {name}: done in {summary["_wall_s"]:.0f} s', file=sys.stderr, flush=True)
    return summary


def fmt(x, digits=2, unit=''):
    if x is None:
        return 'n/a'
    return f'{x:,.{digits}f}{unit}'


def met(flag) -> str:
    return 'n/a' if flag is None else ('**met**' if flag else '**not met**')


#: The targets, as numbers: every verdict is computed from a benchmark's JSON against these (issue 15's
#: table first, then the older ones).
TARGETS = {
    'live_goal_ms': 100.0,              # office 256x256, median goal -> new grids in the policy
    'warehouse_both_fields_s': 5.0,     # Nav2 warehouse, the field node's solve of both fields
    'steps_2_vs_1': 1.7,                # steps/s of all robots together, 2 robots / 1
    'steps_4_vs_1': 2.5,
    'beat_2_vs_1': 0.6,                 # wall time to beat both pure policies, 2 robots / 1 (median per seed)
    'loop_ratio': 0.6,                  # lockstep loop / ping-pong ceiling, each executor
    'ros_over_headless': 2.0,           # learning wall time, 300 trials
    'soak_p50_drift': 1.1,              # p50 step latency, last / first interval of the 2,000-trial soak
    'soak_rss_growth_mb': 20.0,
    'scaling_exponent': 1.3,
    'recorder_ratio': 0.9,
    'policy_p99_ms': 1.0,
    'envelope_ratio': 1.15,
    'large_field_s': 60.0,
    'large_eval_gb': 1.5,
}

#: long benchmarks that ``--no-soak`` (``make bench NOSOAK=1``) leaves out
SKIPPABLE = {'soak'}


def _scaling(s):
    ex = s.get('exponents', {})
    loc = s.get('local_exponents', {}).get('direct', [])
    runs = s.get('runs', [])
    direct = {r['size']: r['solve_s'] for r in runs if r.get('method') == 'direct' and r.get('size')}
    wh = next((r for r in s.get('warehouse', []) if r.get('method') == 'direct'), None)
    sizes = ', '.join(f'{n}x{n} {direct[n]:.1f} s' for n in sorted(direct) if n >= 512)
    text = ('fitted exponent of time vs free cells: ' + ', '.join(f'{k} **{v:.2f}**' if k == 'direct' else f'{k} {v:.2f}'
                                                                   for k, v in ex.items() if v is not None)
            + (f'; direct between consecutive sizes {", ".join(f"{x:.2f}" for x in loc)}' if loc else '')
            + f'; direct {sizes}'
            + (f'; warehouse 1000x1700 {wh["solve_s"]:.1f} s, descent {wh["descent_d"]:.6f} / {wh["descent_n"]:.6f}'
               if wh else ''))
    ok = (ex['direct'] <= TARGETS['scaling_exponent'] and s['target_1024_both_fields_solved']
          and s['target_descent_everywhere_exact_methods'])
    return text, ok


def _live_goal(lg):
    office = next((r for r in lg['results'] if r['env'] == 'office'), None)
    if office is None:
        return 'no office run in the JSON (`--envs` without office)', None
    lat = office['latency_ms']
    others = '; '.join(f'{r["env"]} {r["grid"][0]}x{r["grid"][1]} median {r["latency_ms"]["median"]:.0f} ms'
                       for r in lg['results'] if r is not office)
    # one decimal: the verdict is on the median to the 0.1 ms the benchmark keeps (99.9 is < 100)
    return (f'median **{lat["median"]:.1f} ms**, max {lat["max"]:.1f} ms over {office["goals"]} goals; field solve '
            f'{office["solve_ms"]["median"]:.0f} ms, the rest (transport, rebuild) {office["transport_ms_median"]:.0f} ms'
            + (f'; {others}' if others else ''), lat['median'] < TARGETS['live_goal_ms'])


def _warehouse_fields(lm):
    f = lm['field']
    sv = f['solve_s']
    parts = ', '.join(f'{k} {sv[k]:.1f} s' for k in ('dirichlet', 'neumann', 'stagnation_repair') if k in sv)
    runs = f.get('both_wall_runs_s')
    median = f'median of {len(runs)} fresh processes ({", ".join(f"{r:.1f}" for r in runs)} s); ' if runs else ''
    text = (f'**{sv["both_wall"]:.1f} s** for both with {f.get("solver") or "superlu"} ({median}{parts}; '
            f'{f["free_cells"]:,} free cells)')
    if 'peak_total_gb_max' in f:
        text += f', peak {f["peak_total_gb_max"]:.2f} GB (summed PSS of the process tree)'
    fast = lm.get('field_side_by_side')
    if fast:
        runs = ', '.join(f'{r:.1f}' for r in fast['both_wall_runs_s'])
        text += (f'; solved side by side (`-p {fast["params"]}`, alternating with those runs): median '
                 f'{fast["solve_s"]["both_wall"]:.1f} s ({runs} s), Neumann solve forked: {fast["neumann_forked"]}, '
                 f'peak {fast["peak_total_gb_max"]:.2f} GB for both processes')
    side = lm.get('solvers')
    if side:
        text += (f'; the factorisations compared without the repair: SuperLU {side["superlu"]["seconds"]["both_wall"]:.1f} s, '
                 f'CHOLMOD {side["cholmod"]["seconds"]["both_wall"]:.1f} s ({side["superlu_over_cholmod"]}x)')
    return text, sv['both_wall'] < TARGETS['warehouse_both_fields_s']


def _large_maps(lm):
    fld, ev_, sq, big = lm.get('field', {}), lm.get('eval', {}), lm['square'], lm['largest_square_24gb']
    sd = lm['streamline_depot']
    learn = lm.get('learn')
    text = (f'`hnav field --json` **{fld.get("wall_s", "-")} s** (streamline check included); `hnav eval` '
            f'peak RSS **{ev_.get("peak_rss_gb", "-")} GB**; '
            + (f'`hnav run --headless`, 2 trials and its recording: {learn["wall_s"]} s, peak RSS '
               f'{learn["peak_rss_gb"]} GB; ' if learn else '')
            + 'streamline check on the depot, linked vs exact: '
            + ', '.join(f'{w[0].upper()} {r["speedup"]}x faster, {r["differ_linked_exact"]} cells differ '
                        f'({r["differ_exact_half_step"]} between exact steps 0.5 and 0.25)' for w, r in sd.items())
            + f'; memory model {sq["estimate_over_measured"]}x the measured {sq["side"]}^2 solve; largest '
            f'open square within 24 GB {big["side"]} x {big["side"]}')
    ok = None
    if 'wall_s' in fld and 'peak_rss_gb' in ev_:
        ok = fld['wall_s'] < TARGETS['large_field_s'] and ev_['peak_rss_gb'] < TARGETS['large_eval_gb']
    return text, ok


def _robots(mr):
    sm = mr['summary']
    one = sm['1']['median_steps_per_s']
    rate = {n: v['median_steps_per_s'] / one for n, v in sm.items()}
    text = ' -> '.join(f'{v["median_steps_per_s"]:.0f}' for v in sm.values()) + ' steps/s (' + ', '.join(
        f'{n} robot{"s" if n != "1" else ""} **{rate[n]:.2f}x**' for n in sm) + ')'
    if '2' not in rate or '4' not in rate:
        return text + '; no 2- or 4-robot run in the JSON', None
    return text, rate['2'] >= TARGETS['steps_2_vs_1'] and rate['4'] >= TARGETS['steps_4_vs_1']


def _beat(mr):
    sm = mr['summary']
    parts = [f'1 robot: median {fmt(sm["1"]["median_wall_to_beat_s"], 1, " s")} to beat both ({sm["1"]["reached"]} seeds)']
    for n, v in sm.items():
        if n != '1':
            parts.append(f'{n} robots: median per-seed ratio **{fmt(v["median_ratio_vs_1"])}** '
                         f'({", ".join(f"{x:.2f}" for x in v["per_seed_ratio_vs_1"])}; reached {v["reached"]})')
    two = sm.get('2', {}).get('median_ratio_vs_1')
    return '; '.join(parts), None if two is None else two <= TARGETS['beat_2_vs_1']


def _loop(executor):
    def row(lp):
        b = lp['per_executor'][executor]
        text = f'{fmt(b["lockstep_hz"], 0)} / {fmt(b["ping_pong_hz"], 0)} Hz = **{b["ratio"]:.2f}**'
        if 'ratio_typed' in b:      # the ceiling is the faster of the ping-pongs as objects and as bytes
            text += (f' (ping-pong {fmt(b["ping_pong_typed_hz"], 0)} Hz as message objects, '
                     f'{fmt(b["ping_pong_raw_hz"], 0)} Hz as bytes; {b["ratio_typed"]:.2f} of the first)')
        return text, b['ratio'] >= TARGETS['loop_ratio']
    return row


def _recorder(lp):
    rc = lp['recorder']
    extra = (f'; {rc["steps_per_run"]:,} steps a run, the recorder process {rc["recorder_cpu_us_per_step"]:.0f} us CPU '
             'per step' if 'recorder_cpu_us_per_step' in rc else '')
    return (f'best {rc["ratio"]:.2f}, median of pairs **{rc["median_ratio"]:.2f}** '
            f'({", ".join(f"{r:.2f}" for r in rc["pairwise_ratios"])}){extra}',
            rc['median_ratio'] >= TARGETS['recorder_ratio'])


def _policy_step(ps):
    d, a = ps['decision'], ps['all']
    text = (f'learning decisions p50 {d["p50_ms"]:.3f} ms, **p99 {d["p99_ms"]:.3f} ms** (n = {d["n"]:,}); '
            f'every step p50 {a["p50_ms"]:.3f} ms, p99 {a["p99_ms"]:.3f} ms')
    if 'update' in ps:          # the TD update made after the command is sent (a JSON from before: no such key)
        u, du = ps['update'], ps['decision_with_update']
        text += (f'; the deferred TD update after a decision p50 {u["p50_ms"]:.3f} ms, p99 {u["p99_ms"]:.3f} ms; '
                 f'decision and update together p50 {du["p50_ms"]:.3f} ms, p99 {du["p99_ms"]:.3f} ms')
    return text, d['p99_ms'] < TARGETS['policy_p99_ms']


def _learning(ln):
    reps = ln.get('repeat', 1)
    med = f' (medians of {reps} alternating runs; pairs {", ".join(f"{p:.2f}" for p in ln["pair_ratios"])})' \
        if reps > 1 and 'pair_ratios' in ln else ''
    return (f'{ln["trials"]} trials: headless {ln["headless_s"]:.1f} s, ROS {ln["ros_s"]:.1f} s = '
            f'**{ln["ros_over_headless"]:.2f}x**{med}; same curve: {ln["same_curve"]}',
            ln['ros_over_headless'] <= TARGETS['ros_over_headless'])


def _soak_drift(sk):
    series = sk.get('latency_p50_ms')
    text = (f'{sk["trials"]:,} trials: p50 {sk["latency_p50_ms_first"]:.2f} ms (first interval) -> '
            f'{sk["latency_p50_ms_last"]:.2f} ms (last) = **{sk["latency_p50_drift"]:.2f}**; p99 drift '
            f'{fmt(sk.get("latency_p99_drift"))}'
            + (f'; p50 per interval {min(series):.2f}-{max(series):.2f} ms' if series else '')
            + (f'; with the load outside the soak held at its mean {sk["latency_p50_drift_load_held"]:.2f}'
               if 'latency_p50_drift_load_held' in sk else '')
            + (f'; CPU per step of all processes, last / first {sk["cpu_ms_per_step_drift"]:.2f}'
               if 'cpu_ms_per_step_drift' in sk else '')
            + (f'; {sk["_wall_s"]:.0f} s' if '_wall_s' in sk else ''))
    return text, sk['latency_p50_drift'] <= TARGETS['soak_p50_drift']


def _soak_rss(sk):
    g = sk['rss_growth_mb']
    return (', '.join(f'{n} {v:+.1f} MB' for n, v in g.items()) + f' (max **{sk["rss_growth_mb_max"]:.1f} MB**)',
            sk['rss_growth_mb_max'] < TARGETS['soak_rss_growth_mb'])


def _arrived(ok, ratios) -> str:
    """'' when every star arrived, else ' (k of n arrived)': a failed star is said, never averaged away."""
    return '' if len(ok) == len(ratios) else f' ({len(ok)} of {len(ratios)} arrived)'


def _envelope(ev):
    parts, ray = [], []
    every = [x for by in ev['envs'].values() for key, v in by.items() if key.startswith('streamline')
             for c in v['caps'].values() for x in c['ratio']]        # every star under every cap
    for env, by in ev['envs'].items():
        for key, label in (('streamline/dirichlet', 'D'), ('streamline/neumann', 'N')):
            r = by[key]['caps']['0.0']['ratio']
            ok = [x for x in r if x is not None]
            parts.append(f'{env} {label} mean {sum(ok) / len(ok):.2f}, max {max(ok):.2f}{_arrived(ok, r)}' if ok
                         else f'{env} {label}: no star arrived')
        for key, label in (('directional/dirichlet', 'D'), ('directional/neumann', 'N')):
            r = by[key]['caps']['0.0']['ratio']
            ok = [x for x in r if x is not None]
            ray.append(f'{env} {label} {sum(ok) / len(ok):.2f}{_arrived(ok, r)}' if ok else f'{env} {label} none arrived')
    return ('; '.join(parts) + f'; straight-ray envelope: {", ".join(ray)}; monotone in the cap (2, 4, none): '
            f'{ev["monotone_met"]}',
            all(x is not None and x <= TARGETS['envelope_ratio'] for x in every) and ev['monotone_met'])


T = TARGETS
#: (benchmark, measure, target as shown, row function of the benchmark's JSON -> (result, met or None))
ROWS = [
    ('live_goal', 'Live goal: /goal_pose -> new grids in the policy, office 256x256 (benchmarks/live_goal.py)',
     f'< {T["live_goal_ms"]:.0f} ms median', _live_goal),
    ('large_maps', 'Both fields, Nav2 warehouse (benchmarks/large_maps.py, `hnav field`)',
     f'< {T["warehouse_both_fields_s"]:.0f} s', _warehouse_fields),
    ('multi_robot', 'Steps/s of all robots together, 1 -> 2 -> 4 robots (benchmarks/multi_robot.py)',
     f'2 robots >= {T["steps_2_vs_1"]}x, 4 robots >= {T["steps_4_vs_1"]}x of 1', _robots),
    ('multi_robot', 'Many robots, one learner: wall time to beat both pure policies, 2 robots vs 1',
     f'<= {T["beat_2_vs_1"]}x (median per-seed ratio)', _beat),
    ('loop', 'Lockstep loop / rclpy ping-pong ceiling, single-threaded executor (benchmarks/loop.py; ceiling: '
             'the faster ping-pong, message objects or bytes)',
     f'>= {T["loop_ratio"]:.2f}', _loop('single')),
    ('loop', 'Lockstep loop / rclpy ping-pong ceiling, events executor', f'>= {T["loop_ratio"]:.2f}', _loop('events')),
    ('learning', 'Learning wall time, ROS graph vs headless (benchmarks/learning.py)',
     f'<= {T["ros_over_headless"]:.1f}x', _learning),
    ('soak', 'Soak: p50 step latency, last / first interval (benchmarks/soak.py, ROS graph)',
     f'<= {T["soak_p50_drift"]}', _soak_drift),
    ('soak', 'Soak: RSS growth of each process, first interval to last', f'< {T["soak_rss_growth_mb"]:.0f} MB',
     _soak_rss),
    ('scaling', 'Solver scaling, both fields (benchmarks/scaling.py)',
     f'exponent <= {T["scaling_exponent"]}; 1024x1024 solved; descent from every free cell', _scaling),
    ('loop', 'Recorder overhead (loop with / without the rerun recorder)', f'>= {T["recorder_ratio"]:.2f}', _recorder),
    ('policy_step', 'Policy step latency: state in, command out (the inversion; the TD update follows the command; '
                    'benchmarks/policy_step.py)',
     f'p99 < {T["policy_p99_ms"]:g} ms', _policy_step),
    ('envelope', 'Pure controllers / time-optimal profile along their streamline, no cap (benchmarks/envelope.py)',
     f'every star <= {T["envelope_ratio"]}; monotone', _envelope),
    ('large_maps', 'Large maps: the Nav2 warehouse, 1.3M free cells (benchmarks/large_maps.py)',
     f'field < {T["large_field_s"]:.0f} s; eval < {T["large_eval_gb"]} GB', _large_maps),
]


def load_results(directory: Path) -> dict:
    """The saved summaries ``<name>.json`` in ``directory``, for the benchmarks that have one."""
    return {name: json.loads((directory / f'{name}.json').read_text()) for name in BENCHMARKS
            if (directory / f'{name}.json').is_file()}


def not_run(name: str) -> str:
    how = f'`tools/bench_report.py --only {name}`'
    return f'not run (no runs/bench/{name}.json; {how})'


def rows_of(res: dict) -> list[tuple[str, str, str, str]]:
    """(measure, result, target, verdict) for every row of :data:`ROWS`: the verdict is the row function's,
    computed from the saved numbers; a benchmark without a JSON gives 'not run', a JSON without a key the
    row reads says which."""
    out = []
    for name, measure, target, fn in ROWS:
        r = res.get(name)
        if r is None:
            out.append((measure, not_run(name), target, 'not run'))
            continue
        try:
            text, ok = fn(r)
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            text, ok = f'cannot read runs/bench/{name}.json ({type(exc).__name__}: {exc})', None
        out.append((measure, text, target, met(ok)))
    return out


def where_and_when(res: dict) -> str:
    """'on MACHINE; FIRST to LAST. ' of the runs in ``res``."""
    machines = sorted({r['_machine'] for r in res.values() if '_machine' in r})
    whens = sorted(r['_when'] for r in res.values() if '_when' in r)
    return (f'on {", ".join(machines) or "an unknown machine"}; '
            + (f'{whens[0]}{" to " + whens[-1] if len(whens) > 1 else ""}. ' if whens else ''))


def render(res: dict) -> str:
    out = [BEGIN, '',
           f'Generated by `make bench` (tools/bench_report.py) {where_and_when(res)}'
           + 'Each ratio was measured side by side within one benchmark run; the machine is shared, so single '
           'figures move by 10-20% between runs. Every verdict is computed from the JSON against the targets in '
           '`tools/bench_report.py`. Full outputs: `runs/bench/*.log`.', '',
           '| measure | result | target | |', '|---|---|---|---|']
    out += [f'| {a} | {b} | {c} | {d} |' for a, b, c, d in rows_of(res)]
    out += ['', END]
    return '\n'.join(out)


def headline(result: str) -> str:
    """The figures a row's result puts in bold (its verdict's numbers), else its first 60 characters."""
    bold = re.findall(r'\*\*([^*]+)\*\*', result)
    return ', '.join(bold) if bold else (result if len(result) <= 100 else result[:97] + '...')


def render_summary(res: dict) -> str:
    """The README's short table: each row's measure, its bold figures, target and verdict."""
    out = [SUMMARY_BEGIN, '', f'Measured {where_and_when(res)}The absolute times (the live goal, the fields, the '
           'policy step) depend on the machine; the ratios much less.', '',
           '| measure | measured | target | |', '|---|---|---|---|']
    out += [f'| {a} | {headline(b)} | {c} | {d} |' for a, b, c, d in rows_of(res)]
    out += ['', SUMMARY_END]
    return '\n'.join(out)


REPORT = ROOT / 'docs' / 'PERFORMANCE.md'
"""The page whose ``bench-report`` section ``--write`` rewrites."""
README = ROOT / 'README.md'
"""The page whose ``bench-summary`` section ``--write`` rewrites (the short table)."""
SUMMARY_BEGIN, SUMMARY_END = '<!-- bench-summary:begin -->', '<!-- bench-summary:end -->'


def write_report(section: str, path: Path = REPORT, begin: str = BEGIN, end: str = END) -> None:
    text = path.read_text()
    if begin not in text or end not in text:
        raise SystemExit(f'bench_report: error: {path.relative_to(ROOT)} has no {begin} ... {end} markers')
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    path.write_text(head + section + tail)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--only', help='comma-separated benchmarks (default: all)')
    parser.add_argument('--no-soak', action='store_true',
                        help='leave out the 2,000-trial ROS soak (benchmarks/soak.py, about 7 minutes)')
    parser.add_argument('--from-json', action='store_true', help='render from runs/bench/*.json, run nothing')
    parser.add_argument('--write', '--write-readme', dest='write', action='store_true',
                        help='replace the performance section of docs/PERFORMANCE.md and the README summary')
    args = parser.parse_args()
    names = list(BENCHMARKS) if not args.only else args.only.split(',')
    if args.no_soak:
        names = [n for n in names if n not in SKIPPABLE]
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        parser.error(f'unknown benchmark(s) {", ".join(unknown)} (one of {", ".join(BENCHMARKS)})')
    res = {}
    for name in BENCHMARKS:
        if name in names and not args.from_json:
            res[name] = run(name, BENCHMARKS[name])
    res = {**load_results(OUT), **res}
    res = {n: res[n] for n in BENCHMARKS if n in res}
    if not res:
        raise SystemExit('bench_report: error: no benchmark results (run without --from-json first)')
    section = render(res)
    print(section)
    if args.write:
        write_report(section)
        write_report(render_summary(res), README, SUMMARY_BEGIN, SUMMARY_END)
        print('[bench] docs/PERFORMANCE.md performance section and the README summary rewritten', file=sys.stderr)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
