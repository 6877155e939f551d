"""tools/bench_report.py renders its table from saved JSON summaries: a row for every measure, the
verdict computed from the numbers against its targets, 'not run' where a benchmark has no JSON.
Small fixture JSONs only: no benchmark runs here."""
from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='module')
def br():
    spec = importlib.util.spec_from_file_location('bench_report', ROOT / 'tools' / 'bench_report.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def stamp(d: dict) -> dict:
    return {**d, '_machine': 'x86_64, 2 cores, test CPU', '_when': '2026-12-16 12:00 UTC', '_wall_s': 12.0}


def soak(drift: float, growth: float = 3.0) -> dict:
    return stamp({'trials': 2000, 'latency_p50_ms_first': 1.0, 'latency_p50_ms_last': drift,
                  'latency_p50_drift': drift, 'latency_p99_drift': 1.0, 'latency_p50_ms': [1.0, drift],
                  'latency_p50_drift_load_held': 0.97, 'cpu_ms_per_step_drift': 1.04,
                  'rss_growth_mb': {'policy': growth, 'sim': 0.0}, 'rss_growth_mb_max': growth})


def loop(single: float, events: float) -> dict:
    ex = lambda r: {'ping_pong_hz': 1000.0, 'lockstep_hz': 1000.0 * r, 'ratio': r}  # noqa: E731
    return stamp({'per_executor': {'single': ex(single), 'events': ex(events)},
                  'recorder': {'ratio': 0.95, 'median_ratio': 0.93, 'pairwise_ratios': [0.95, 0.93, 0.9]}})


def multi(rates: dict, beat2: float) -> dict:
    return stamp({'summary': {n: {'reached': '5/5', 'median_wall_to_beat_s': 16.0, 'median_steps_per_s': r,
                                  'per_seed_ratio_vs_1': [1.0] if n == '1' else [beat2],
                                  'median_ratio_vs_1': 1.0 if n == '1' else beat2} for n, r in rates.items()}})


def live(median: float) -> dict:
    return stamp({'results': [{'env': 'office', 'grid': [256, 256], 'goals': 5,
                               'latency_ms': {'median': median, 'max': median * 1.5, 'all': [median]},
                               'solve_ms': {'median': median / 2}, 'transport_ms_median': median / 2}]})


def warehouse(both: float) -> dict:
    return stamp({'field': {'wall_s': 50.0, 'free_cells': 1312571, 'solve_s': {'both_wall': both, 'dirichlet': both / 2,
                                                                              'neumann': both / 2}},
                  'eval': {'peak_rss_gb': 1.2}, 'square': {'estimate_over_measured': 1.2, 'side': 1024},
                  'largest_square_24gb': {'side': 3748}, 'streamline_depot': {}})


def learning(ratio: float) -> dict:
    return stamp({'trials': 300, 'headless_s': 10.0, 'ros_s': 10.0 * ratio, 'ros_over_headless': ratio,
                  'same_curve': True})


def verdicts(br, res: dict) -> dict[str, str]:
    return {measure: verdict for measure, _, _, verdict in br.rows_of(res)}


def row(br, res, prefix: str) -> str:
    (v,) = [v for m, v in verdicts(br, res).items() if m.startswith(prefix)]
    return v


def test_every_measure_has_a_row_even_with_no_results(br):
    rows = br.rows_of({})
    assert len(rows) == len(br.ROWS) >= 14
    assert {v for *_, v in rows} == {'not run'}
    text = br.render({})
    assert text.count('\n| ') == len(br.ROWS) + 1          # + the header row
    assert 'tools/bench_report.py --only soak' in text     # how to get a missing row


@pytest.mark.parametrize('drift, verdict', [(1.05, '**met**'), (1.1, '**met**'), (1.45, '**not met**')])
def test_soak_drift_verdict_comes_from_the_number(br, drift, verdict):
    res = {'soak': soak(drift)}
    assert row(br, res, 'Soak: p50') == verdict
    assert row(br, res, 'Soak: RSS') == '**met**'
    text = br.render(res)
    assert f'**{drift:.2f}**' in text
    assert 'held at its mean 0.97' in text and 'last / first 1.04' in text   # shown; the verdict is the printed ratio
    assert row(br, {'soak': soak(1.0, growth=25.0)}, 'Soak: RSS') == '**not met**'


def test_issue_15_rows_against_their_targets(br):
    good = {'loop': loop(0.65, 0.7), 'multi_robot': multi({'1': 400.0, '2': 720.0, '4': 1040.0}, 0.55),
            'live_goal': live(80.0), 'large_maps': warehouse(4.0), 'learning': learning(1.9), 'soak': soak(1.02)}
    bad = {'loop': loop(0.42, 0.51), 'multi_robot': multi({'1': 469.0, '2': 506.0, '4': 468.0}, 0.83),
           'live_goal': live(537.0), 'large_maps': warehouse(16.2), 'learning': learning(4.82), 'soak': soak(1.45)}
    issue_rows = ('Live goal', 'Both fields, Nav2', 'Steps/s', 'Many robots', 'Lockstep loop / rclpy ping-pong ceiling, '
                  'single', 'Lockstep loop / rclpy ping-pong ceiling, events', 'Learning wall', 'Soak: p50')
    for prefix in issue_rows:
        assert row(br, good, prefix) == '**met**', prefix
        assert row(br, bad, prefix) == '**not met**', prefix
    # each row on its own numbers: one executor met, the other not; 2 robots fast enough, 4 not
    mixed = {'loop': loop(0.42, 0.65), 'multi_robot': multi({'1': 400.0, '2': 720.0, '4': 900.0}, 0.55)}
    assert row(br, mixed, 'Lockstep loop / rclpy ping-pong ceiling, single') == '**not met**'
    assert row(br, mixed, 'Lockstep loop / rclpy ping-pong ceiling, events') == '**met**'
    assert row(br, mixed, 'Steps/s') == '**not met**'
    assert row(br, mixed, 'Many robots') == '**met**'


def test_a_json_without_the_keys_a_row_reads_is_said_so(br):
    rows = br.rows_of({'learning': stamp({'trials': 300})})
    (text, verdict) = [(t, v) for m, t, _, v in rows if m.startswith('Learning wall')][0]
    assert verdict == 'n/a' and 'cannot read runs/bench/learning.json' in text


def test_from_json_renders_the_saved_files(br, tmp_path, monkeypatch, capsys):
    (tmp_path / 'soak.json').write_text(json.dumps(soak(1.3)))
    (tmp_path / 'learning.json').write_text(json.dumps(learning(1.5)))
    monkeypatch.setattr(br, 'OUT', tmp_path)
    monkeypatch.setattr(sys, 'argv', ['bench_report.py', '--from-json'])
    assert br.main() == 0
    out = capsys.readouterr().out
    lines = {ln.split(' | ')[0].lstrip('| '): ln for ln in out.splitlines() if ln.startswith('| ')}
    assert lines['Soak: p50 step latency, last / first interval (benchmarks/soak.py, ROS graph)'].endswith(
        '| **not met** |')
    assert '**1.30**' in out
    assert lines['Learning wall time, ROS graph vs headless (benchmarks/learning.py)'].endswith('| **met** |')
    assert sum(ln.endswith('| not run |') for ln in lines.values()) == len(br.ROWS) - 3   # soak x2, learning


def test_the_readme_summary_has_every_row_with_its_bold_figures_and_verdict(br):
    res = {'soak': soak(1.06), 'loop': loop(0.3, 0.7)}
    res['soak'].update(_machine='x86_64, 2 cores, AMD EPYC', _when='2026-12-17 08:45 UTC')
    res['loop'].update(_machine='x86_64, 2 cores, AMD EPYC', _when='2026-12-17 09:00 UTC')
    text = br.render_summary(res)
    assert 'Measured on x86_64, 2 cores, AMD EPYC; 2026-12-17 08:45 UTC to 2026-12-17 09:00 UTC.' in text
    lines = [ln for ln in text.splitlines() if ln.startswith('| ') and not ln.startswith('| measure')]
    assert len(lines) == len(br.ROWS)
    (drift,) = [ln for ln in lines if ln.startswith('| Soak: p50')]
    assert '**1.06**' not in drift and '| 1.06' in drift and drift.endswith('| **met** |')
    (single,) = [ln for ln in lines if 'single-threaded' in ln]
    assert '0.30' in single and single.endswith('| **not met** |')
    assert text.startswith(br.SUMMARY_BEGIN) and text.endswith(br.SUMMARY_END)


def test_the_live_goal_median_is_shown_to_the_tenth_the_verdict_reads(br):
    """A median of 99.9 ms meets < 100 ms; shown rounded to 100 ms it would read as a contradiction."""
    lg = {'results': [{'env': 'office', 'grid': [256, 256], 'goals': 5, 'latency_ms': {'median': 99.9, 'max': 107.4},
                       'solve_ms': {'median': 68.7}, 'transport_ms_median': 31.2}]}
    text, ok = br._live_goal(lg)
    assert ok is True
    assert 'median **99.9 ms**, max 107.4 ms' in text
    lg['results'][0]['latency_ms']['median'] = 100.0
    assert br._live_goal(lg)[1] is False


def test_the_warehouse_row_is_judged_on_the_default_solve_and_shows_the_side_by_side_one(br):
    """The fields solved side by side (a raised parallel_solve_gb) are shown with their memory, but the
    verdict and the README's figure are the default's: 5.3 s is not met even where 4.6 s is beside it."""
    res = {'large_maps': warehouse(5.3)}
    res['large_maps']['field'].update(both_wall_runs_s=[5.3, 5.5, 5.1], peak_total_gb_max=1.29)
    res['large_maps']['field_side_by_side'] = {
        'solve_s': {'both_wall': 4.6}, 'both_wall_runs_s': [4.9, 4.6, 4.5], 'neumann_forked': True,
        'peak_total_gb_max': 2.2, 'params': 'harmonic_field:parallel_solve_gb:=8'}
    assert row(br, res, 'Both fields, Nav2') == '**not met**'
    text = br.render(res)
    assert 'peak 1.29 GB (summed PSS of the process tree)' in text
    assert 'median 4.6 s (4.9, 4.6, 4.5 s), Neumann solve forked: True, peak 2.20 GB for both processes' in text
    (line,) = [ln for ln in br.render_summary(res).splitlines() if ln.startswith('| Both fields, Nav2')]
    assert '| 5.3 s |' in line and '4.6' not in line


def envelope(ratios: dict) -> dict:
    """benchmarks/envelope.py's JSON for one environment: {governor/policy: ratios per star without a cap}."""
    return stamp({'envs': {'two_room': {key: {'caps': {'0.0': {'ratio': r}}, 'monotone': True}
                                        for key, r in ratios.items()}},
                  'monotone_met': True, 'efficient_met': False})


def test_the_envelope_row_says_which_stars_failed_and_never_averages_them_away(br):
    """A star that did not arrive (None) is not met and is said; a governor that arrived from no star
    (the straight-ray envelope without the safety filter) is said too, not a ZeroDivisionError."""
    res = {'envelope': envelope({'streamline/dirichlet': [1.1, None, 1.12], 'streamline/neumann': [1.0, 1.1, 1.14],
                                 'directional/dirichlet': [None, None, None], 'directional/neumann': [2.0, 3.0, None]})}
    assert row(br, res, 'Pure controllers') == '**not met**'
    text = br.render(res)
    assert 'two_room D mean 1.11, max 1.12 (2 of 3 arrived); two_room N mean 1.08, max 1.14;' in text
    assert 'straight-ray envelope: two_room D none arrived, two_room N 2.50 (2 of 3 arrived)' in text
    res['envelope']['envs']['two_room']['streamline/dirichlet']['caps']['0.0']['ratio'] = [1.1, 1.0, 1.12]
    assert row(br, res, 'Pure controllers') == '**met**'


def test_the_envelope_benchmark_summarises_stars_that_did_not_arrive():
    """benchmarks/envelope.py -p safety_filter:=false: the straight-ray envelope crashes from every star;
    its line says so instead of stopping the benchmark with max() of nothing."""
    spec = importlib.util.spec_from_file_location('envelope_bench', ROOT / 'benchmarks' / 'envelope.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.ratio_summary([1.1, 1.3], ['goal', 'goal']) == 'mean 1.20 max 1.30'
    assert mod.ratio_summary([None, 1.2, None], ['timeout', 'goal', 'crash']) == \
        'mean 1.20 max 1.20 (1 of 3 arrived; 1 crash, 1 timeout)'
    assert mod.ratio_summary([None, None], ['crash', 'crash']) == 'no star arrived (0 of 2; 2 crash)'
