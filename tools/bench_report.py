#!/usr/bin/env python3
"""`make bench`: run every benchmark, keep each one's JSON summary, write the performance section of docs/PERFORMANCE.md.

Usage: scripts/with_env.sh python tools/bench_report.py [--only a,b] [--from-json] [--write]

Each benchmark runs in its own process (benchmarks/<name>.py); its last stdout line is its JSON
summary, saved as runs/bench/<name>.json next to its full output (<name>.log). ``--from-json``
renders from the saved files without running anything; ``--write`` replaces the text between
the ``bench-report`` markers of docs/PERFORMANCE.md with the rendered section. Every ratio in the section was
measured side by side in one run of one benchmark on the machine named in it.
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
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


def render(res: dict) -> str:
    rows = []
    machines = sorted({r['_machine'] for r in res.values()})
    whens = sorted(r['_when'] for r in res.values())
    s = res.get('scaling')
    if s:
        ex = s.get('exponents', {})
        loc = s.get('local_exponents', {}).get('direct', [])
        runs = s.get('runs', [])
        direct = {r['size']: r['solve_s'] for r in runs if r.get('method') == 'direct' and r.get('size')}
        wh = next((r for r in s.get('warehouse', []) if r.get('method') == 'direct'), None)
        sizes = ', '.join(f'{n}x{n} {direct[n]:.1f} s' for n in sorted(direct) if n >= 512)
        rows.append(('Solver scaling, both fields (benchmarks/scaling.py)',
                     'fitted exponent of time vs free cells: ' + ', '.join(f'{k} **{v:.2f}**' if k == 'direct'
                                                                          else f'{k} {v:.2f}' for k, v in ex.items()
                                                                          if v is not None)
                     + (f'; direct between consecutive sizes {", ".join(f"{x:.2f}" for x in loc)}' if loc else '')
                     + f'; direct {sizes}'
                     + (f'; warehouse 1000x1700 {wh["solve_s"]:.1f} s, descent {wh["descent_d"]:.6f} / '
                        f'{wh["descent_n"]:.6f}' if wh else ''),
                     'exponent <= 1.3; 1024x1024 solved; descent from every free cell',
                     met(s.get('target_exponent_le_1_3_direct') and s.get('target_1024_both_fields_solved')
                         and s.get('target_descent_everywhere_exact_methods'))))
    lp = res.get('loop')
    if lp:
        pe = lp['per_executor']
        rows.append(('Lockstep loop vs DDS ping-pong ceiling',
                     '; '.join(f'{n}: {fmt(b["lockstep_hz"], 0)} / {fmt(b["ping_pong_hz"], 0)} Hz = '
                               f'**{b["ratio"]:.2f}**' for n, b in pe.items()),
                     '>= 0.60', met(lp['ratio'] >= 0.6)))
        rc = lp['recorder']
        rows.append(('Recorder overhead (loop with / without the rerun recorder)',
                     f'best {rc["ratio"]:.2f}, median of pairs **{rc["median_ratio"]:.2f}** '
                     f'({", ".join(f"{r:.2f}" for r in rc["pairwise_ratios"])})', '>= 0.90',
                     met(rc['median_ratio'] >= 0.9)))
    ps = res.get('policy_step')
    if ps:
        d, a = ps['decision'], ps['all']
        rows.append(('Policy step latency (inversion + update)',
                     f'learning decisions p50 {d["p50_ms"]:.3f} ms, **p99 {d["p99_ms"]:.3f} ms** (n = {d["n"]:,}); '
                     f'every step p50 {a["p50_ms"]:.3f} ms, p99 {a["p99_ms"]:.3f} ms', 'p99 < 1 ms',
                     met(ps['target_met'])))
    ln = res.get('learning')
    if ln:
        rows.append(('Learning wall time, ROS graph vs headless',
                     f'{ln["trials"]} trials: headless {ln["headless_s"]:.1f} s, ROS {ln["ros_s"]:.1f} s = '
                     f'**{ln["ros_over_headless"]:.2f}x**; same curve: {ln["same_curve"]}', '<= 2.0x',
                     met(ln['ros_over_headless'] <= 2.0)))
    mr = res.get('multi_robot')
    if mr:
        sm = mr['summary']
        parts = []
        for n, v in sm.items():
            if n == '1':
                parts.append(f'1 robot: median {fmt(v["median_wall_to_beat_s"], 1, " s")} to beat both '
                             f'({v["reached"]} seeds)')
            else:
                parts.append(f'{n} robots: median per-seed ratio **{fmt(v["median_ratio_vs_1"])}** '
                             f'({", ".join(f"{x:.2f}" for x in v["per_seed_ratio_vs_1"])}; reached {v["reached"]})')
        one = sm['1']['median_steps_per_s']
        parts.append('loop rate (all robots) ' + ', '.join(f'{n}: {v["median_steps_per_s"]:.0f} steps/s'
                                                          f' ({v["median_steps_per_s"] / one:.2f}x)'
                                                          for n, v in sm.items()))
        rows.append(('Many robots, one learner: wall time to beat both pure policies', '; '.join(parts),
                     '2 robots <= 0.65x', met(mr['target_met'])))
    ev = res.get('envelope')
    if ev:
        parts, ray = [], []
        for env, by in ev['envs'].items():
            for key, label in (('streamline/dirichlet', 'D'), ('streamline/neumann', 'N')):
                r = [x for x in by[key]['caps']['0.0']['ratio'] if x is not None]
                parts.append(f'{env} {label} mean {sum(r) / len(r):.2f}, max {max(r):.2f}')
            for key, label in (('directional/dirichlet', 'D'), ('directional/neumann', 'N')):
                r = [x for x in by[key]['caps']['0.0']['ratio'] if x is not None]
                ray.append(f'{env} {label} {sum(r) / len(r):.2f}')
        rows.append(('Pure controllers / time-optimal profile along their streamline, no cap (benchmarks/envelope.py)',
                     '; '.join(parts) + f'; straight-ray envelope: {", ".join(ray)}; monotone in the cap (2, 4, none): '
                     f'{ev["monotone_met"]}', 'every star <= 1.15; monotone',
                     met(ev['efficient_met'] and ev['monotone_met'])))
    lm = res.get('large_maps')
    if lm:
        fld, ev_, sq, big = lm.get('field', {}), lm.get('eval', {}), lm['square'], lm['largest_square_24gb']
        sd = lm['streamline_depot']
        rows.append(('Large maps: the Nav2 warehouse, 1.3M free cells (benchmarks/large_maps.py)',
                     f'`hnav field --json` **{fld.get("wall_s", "-")} s** (streamline check included); `hnav eval` '
                     f'peak RSS **{ev_.get("peak_rss_gb", "-")} GB**; streamline check on the depot, linked vs exact: '
                     + ', '.join(f'{w[0].upper()} {r["speedup"]}x faster, {r["differ_linked_exact"]} cells differ '
                                 f'({r["differ_exact_half_step"]} between exact steps 0.5 and 0.25)'
                                 for w, r in sd.items())
                     + f'; memory model {sq["estimate_over_measured"]}x the measured {sq["side"]}^2 solve; largest '
                     f'open square within 24 GB {big["side"]} x {big["side"]}',
                     'field < 60 s; eval < 1.5 GB',
                     met(lm['target_field_lt_60s'] and lm['target_eval_lt_1_5gb'])))
    out = [BEGIN, '',
           f'Generated by `make bench` (tools/bench_report.py) on {", ".join(machines)}; '
           f'{whens[0]}{" to " + whens[-1] if len(whens) > 1 else ""}. '
           'Each ratio was measured side by side within one benchmark run; the machine is shared, so single '
           'figures move by 10-20% between runs. Full outputs: `runs/bench/*.log`.', '',
           '| measure | result | target | |', '|---|---|---|---|']
    out += [f'| {a} | {b} | {c} | {d} |' for a, b, c, d in rows]
    out += ['', END]
    return '\n'.join(out)


REPORT = ROOT / 'docs' / 'PERFORMANCE.md'
"""The page whose ``bench-report`` section ``--write`` rewrites."""


def write_report(section: str) -> None:
    path = REPORT
    text = path.read_text()
    if BEGIN not in text or END not in text:
        raise SystemExit(f'bench_report: error: {path.relative_to(ROOT)} has no {BEGIN} ... {END} markers')
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    path.write_text(head + section + tail)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--only', help='comma-separated benchmarks (default: all)')
    parser.add_argument('--from-json', action='store_true', help='render from runs/bench/*.json, run nothing')
    parser.add_argument('--write', '--write-readme', dest='write', action='store_true',
                        help='replace the performance section of docs/PERFORMANCE.md')
    args = parser.parse_args()
    names = list(BENCHMARKS) if not args.only else args.only.split(',')
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        parser.error(f'unknown benchmark(s) {", ".join(unknown)} (one of {", ".join(BENCHMARKS)})')
    res = {}
    for name in BENCHMARKS:
        saved = OUT / f'{name}.json'
        if name in names and not args.from_json:
            res[name] = run(name, BENCHMARKS[name])
        elif saved.is_file():
            res[name] = json.loads(saved.read_text())
    if not res:
        raise SystemExit('bench_report: error: no benchmark results (run without --from-json first)')
    section = render(res)
    print(section)
    if args.write:
        write_report(section)
        print('[bench] docs/PERFORMANCE.md performance section rewritten', file=sys.stderr)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
