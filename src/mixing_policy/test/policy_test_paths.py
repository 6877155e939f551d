"""Shared by test_controller.py and test_learner.py: importing it puts the sources beside these tests
first on sys.path (the tests test them, not an installed copy). The clearance grid of a hand-made map
is ``conftest.clearance_of``."""
import sys
from pathlib import Path

_SRC = Path(__file__).resolve().parents[2]
for _pkg in ('harmonic_field', 'robot_sim', 'mixing_policy'):
    if str(_SRC / _pkg) not in sys.path:
        sys.path.insert(0, str(_SRC / _pkg))

