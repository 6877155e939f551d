"""Write tests/golden/results_60_<env>.json: a 60-trial headless run per shipped environment.

These files pin behaviour: tests/test_golden.py reruns the same command and compares. Regenerate
them only on purpose (a change that is meant to change results), and say so in the commit.

    scripts/with_env.sh python tools/make_golden.py [ENV ...]
"""
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENVS = ('two_room', 'horseshoe', 'office')
TRIALS = 60
# what a run records about where and how fast it ran, not what it computed
VOLATILE = ('wall_s', 'run_dir', 'recordings')


def golden_command(env: str, out: Path) -> list[str]:
    return [str(ROOT / 'hnav'), 'run', '--env', env, '--trials', str(TRIALS), '--headless', '--seed', '0',
            '--no-figures', '--quiet', '--json', '--out', str(out)]


def stable(results: dict) -> dict:
    return {k: v for k, v in results.items() if k not in VOLATILE}


def run_one(env: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / env
        subprocess.run(golden_command(env, out), check=True, stdout=subprocess.DEVNULL, timeout=600)
        return stable(json.loads((out / 'results.json').read_text()))


def main(argv: list[str]) -> int:
    for env in argv or ENVS:
        path = ROOT / 'tests' / 'golden' / f'results_{TRIALS}_{env}.json'
        path.write_text(json.dumps(run_one(env), sort_keys=True) + '\n')
        print(f'wrote {path.relative_to(ROOT)}')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
