"""Behaviour is pinned: a 60-trial headless run per environment gives the results.json it gave when
tests/golden/ was written (tools/make_golden.py). A refactor must leave these equal; a change meant
to alter results regenerates them on purpose.

Integers, strings, outcomes and times-to-goal must be equal exactly. Other floats (the k map, means)
may differ by 1e-9 relative, so that a BLAS built for another CPU does not fail the check; any change
of behaviour moves them by far more.
"""
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tools'))
import make_golden  # noqa: E402


def differences(want, got, path='results'):
    if isinstance(want, dict) and isinstance(got, dict):
        if set(want) != set(got):
            yield f'{path}: keys {sorted(set(want) ^ set(got))} differ'
        for k in want.keys() & got.keys():
            yield from differences(want[k], got[k], f'{path}.{k}')
    elif isinstance(want, list) and isinstance(got, list):
        if len(want) != len(got):
            yield f'{path}: length {len(want)} != {len(got)}'
        for i, (w, g) in enumerate(zip(want, got)):
            yield from differences(w, g, f'{path}[{i}]')
    elif isinstance(want, float) and isinstance(got, float) and not any(
            s in path for s in ('times', 'trials_to_beat')):
        if not math.isclose(want, got, rel_tol=1e-9, abs_tol=1e-12):
            yield f'{path}: {want!r} != {got!r}'
    elif want != got or type(want) is not type(got):
        yield f'{path}: {want!r} != {got!r}'


def test_differences_sees_a_change():
    base = {'a': [1.0, 2.0], 'times': [3.0], 'n': 1}
    assert list(differences(base, base)) == []
    assert list(differences(base, {'a': [1.0, 2.0 + 1e-14], 'times': [3.0], 'n': 1})) == []
    assert list(differences(base, {'a': [1.0, 2.001], 'times': [3.0], 'n': 1}))
    assert list(differences(base, {'a': [1.0, 2.0], 'times': [3.0 + 1e-14], 'n': 1}))
    assert list(differences(base, {'a': [1.0, 2.0], 'times': [3.0], 'n': 2}))
    assert list(differences(base, {'a': [1.0, 2.0], 'times': [3.0]}))


def test_sixty_trials_unchanged_in_every_environment():
    """Each environment's run equals its main golden file or one of its CPU variants (tools/make_golden.py)."""
    # the three runs in parallel: about 20 s on two cores instead of 33
    with tempfile.TemporaryDirectory() as tmp:
        procs = {env: subprocess.Popen(make_golden.golden_command(env, Path(tmp) / env), env=make_golden.golden_env(),
                                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                 for env in make_golden.ENVS}
        problems = []
        for env, proc in procs.items():
            _, err = proc.communicate(timeout=600)
            assert proc.returncode == 0, f'{env}: {err[-2000:]}'
            got = make_golden.stable(json.loads((Path(tmp) / env / 'results.json').read_text()))
            found = {p: list(differences(json.loads(p.read_text()), got)) for p in make_golden.goldens(env)}
            if all(found.values()):
                problems += [f'{env} vs {p.relative_to(ROOT)}: {d}' for p, ds in found.items() for d in ds[:10]]
    assert not problems, '\n'.join(problems[:40])


def test_a_cpu_variant_differs_from_the_main_golden_only_in_the_last_bits_of_learning():
    """A variant is the same behaviour on another CPU: the same outcomes, times, pure baselines and settings;
    only what a last-bit difference carried through learning can move (the k map). A variant that differed
    more would hide a change of behaviour."""
    for env in make_golden.ENVS:
        main_file, *variants = make_golden.goldens(env)
        main = json.loads(main_file.read_text())
        for path in variants:
            var = json.loads(path.read_text())
            assert [d for d in differences(main, var) if not d.startswith('results.k_map')] == [], path
