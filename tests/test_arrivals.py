"""A failed start is never averaged away (issue 13): the experiment summary counts the star trials that
arrived, and tools/results_table.py prints "n of m" where some did not."""
import json
import subprocess
import sys
from pathlib import Path

from harmonic_nav.experiment import aggregate

ROOT = Path(__file__).resolve().parents[1]


def fake_run(seed, outcomes_per_point, pure_times):
    curve = [{'trials': 10 * i, 'mean_time_to_goal': 5.0 + i + seed, 'outcomes': list(o),
              'times': [5.0 if x == 'goal' else None for x in o]} for i, o in enumerate(outcomes_per_point)]
    pure = {'dirichlet': 6.0, 'neumann': 7.0, 'dirichlet_times': pure_times, 'neumann_times': [7.0, 7.0, 7.0]}
    return {'seed': seed, 'curve': curve, 'pure': pure, 'trials': 10 * (len(curve) - 1), 'trials_to_beat_both': None,
            'crashes_during_learning': 0, 'wall_s': 1.0}


def test_aggregate_counts_the_star_trials_that_arrived():
    runs = [fake_run(0, [('goal', 'goal', 'timeout'), ('goal', 'goal', 'goal')], [6.0, None, 6.0]),
            fake_run(1, [('goal', 'crash', 'timeout'), ('goal', 'goal', 'goal')], [6.0, None, 6.0])]
    s = aggregate('e', runs, via='headless')
    assert [(p['arrived'], p['star_trials']) for p in s['curve']] == [(3, 6), (6, 6)]
    assert s['pure']['dirichlet_times'] == [6.0, None, 6.0] and s['pure']['dirichlet'] == 6.0


def results_table(tmp_path, summary):
    path = tmp_path / 'experiment.json'
    path.write_text(json.dumps(summary))
    return subprocess.run([sys.executable, str(ROOT / 'tools' / 'results_table.py'), str(path)], capture_output=True,
                          text=True, check=True).stdout


def test_results_table_shows_failed_star_trials(tmp_path):
    runs = [fake_run(0, [('goal', 'goal', 'timeout'), ('goal', 'timeout', 'goal')], [6.0, None, 6.0])]
    out = results_table(tmp_path, aggregate('e', runs, via='headless'))
    assert '6.00 (2 of 3 arrived) | 7.00 |' in out                  # pure Dirichlet failed a star
    assert '[6.00, 6.00], 2 of 3 star trials arrived |' in out       # the final point
    assert out.count('2 of 3 star trials arrived') == 3              # final point, and both curve points


def test_results_table_unchanged_where_every_star_arrived(tmp_path):
    runs = [fake_run(0, [('goal',) * 3, ('goal',) * 3], [6.0, 6.0, 6.0])]
    summary = aggregate('e', runs, via='headless')
    out = results_table(tmp_path, summary)
    assert 'arrived' not in out
    for p in summary['curve']:                                     # an experiment.json from before the fields
        del p['arrived'], p['star_trials']
    del summary['pure']['dirichlet_times'], summary['pure']['neumann_times']
    assert results_table(tmp_path, summary) == out
