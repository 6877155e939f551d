"""The README stays true: its parameter tables are what `hnav params` prints."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_readme_parameter_tables_match_the_code():
    out = subprocess.run([sys.executable, '-m', 'harmonic_nav.cli', 'params'], capture_output=True, text=True,
                         check=True).stdout
    readme = (ROOT / 'README.md').read_text()
    for block in out.strip().split('#### ')[1:]:
        assert block.strip() in readme, f'README parameter table out of date for {block.splitlines()[0]}'


def test_readme_names_the_two_commands():
    readme = (ROOT / 'README.md').read_text()
    assert 'make run' in readme and 'make test' in readme
    assert 'make test' in (ROOT / '.ci' / 'run').read_text()
