"""Write tests/golden/results_60_<env>.json: a 60-trial headless run per shipped environment.

These files pin behaviour: tests/test_golden.py reruns the same command and compares. Regenerate
them only on purpose (a change that is meant to change results), and say so in the commit.

    scripts/with_env.sh python tools/make_golden.py [ENV ...]
    scripts/with_env.sh python tools/make_golden.py --variant NAME [ENV ...]

One seed gives the same run on one machine, but not to the bit on every CPU: the BLAS kernel that
OpenBLAS picks for the CPU (Haswell, SkylakeX, ...) sums in another order, and a learning run carries
the last-bit difference on. A run on such a CPU is kept as a *variant*, tests/golden/NAME/, and the test
accepts a run that equals the main golden or one variant. ``--variant`` writes only the environments
whose run equals none of the files there. Without it the main files are rewritten and the variants of
those environments are deleted: they pinned the behaviour that the change replaces.
"""
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENVS = ('two_room', 'horseshoe', 'office')
TRIALS = 60
# what a run records about where and how fast it ran, not what it computed
VOLATILE = ('wall_s', 'run_dir', 'recordings')


#: OpenBLAS's kernels fixed for the golden runs: its Haswell (AVX2) kernels run on every x86_64 CPU these
#: machines have (AVX-512 Xeons and AMD EPYCs alike), so that a run gives the same bits on either; without
#: it OpenBLAS picks the CPU's own (SkylakeX on the Xeons), which moves the office's k map (8a78fe7)
GOLDEN_ENV = {'OPENBLAS_CORETYPE': 'Haswell'}


def golden_env() -> dict[str, str]:
    """The environment of a golden run: this process's, with :data:`GOLDEN_ENV`."""
    return {**os.environ, **GOLDEN_ENV}


def golden_command(env: str, out: Path) -> list[str]:
    return [str(ROOT / 'hnav'), 'run', '--env', env, '--trials', str(TRIALS), '--headless', '--seed', '0',
            '--no-figures', '--quiet', '--json', '--out', str(out)]


def stable(results: dict) -> dict:
    return {k: v for k, v in results.items() if k not in VOLATILE}


def run_one(env: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / env
        subprocess.run(golden_command(env, out), check=True, stdout=subprocess.DEVNULL, timeout=600,
                       env=golden_env())
        return stable(json.loads((out / 'results.json').read_text()))


GOLDEN = ROOT / 'tests' / 'golden'


def goldens(env: str) -> list[Path]:
    """The main golden file of ``env`` first, then its CPU variants (tests/golden/NAME/)."""
    name = f'results_{TRIALS}_{env}.json'
    return [GOLDEN / name] + sorted(GOLDEN.glob(f'*/{name}'))


def main(argv: list[str]) -> int:
    import argparse
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--variant', help='write tests/golden/VARIANT/ for a CPU whose runs differ in the last bits')
    parser.add_argument('envs', nargs='*', metavar='ENV', help=f'some of {", ".join(ENVS)} (default: all)')
    args = parser.parse_args(argv)
    bad = [e for e in args.envs if e not in ENVS]
    if bad:
        parser.error(f'unknown environment {bad[0]!r}; choose from {", ".join(ENVS)}')
    if args.variant is not None and (not args.variant.replace('-', '').replace('_', '').isalnum()):
        parser.error(f'--variant must be a plain name (letters, digits, - and _), got {args.variant!r}')
    sys.path.insert(0, str(ROOT / 'tests'))
    from test_golden import differences
    for env in args.envs or ENVS:
        got = run_one(env)
        main_file, *variants = goldens(env)
        if args.variant is None:
            for old in variants:
                old.unlink()
                print(f'removed {old.relative_to(ROOT)} (it pinned the behaviour this run replaces)')
            path = main_file
        else:
            same = [p for p in (main_file, *variants)
                    if p.exists() and not any(differences(json.loads(p.read_text()), got))]
            if same:
                print(f'{env}: equals {same[0].relative_to(ROOT)}; nothing written')
                continue
            path = GOLDEN / args.variant / main_file.name
            path.parent.mkdir(exist_ok=True)
        path.write_text(json.dumps(got, sort_keys=True) + '\n')
        print(f'wrote {path.relative_to(ROOT)}')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
