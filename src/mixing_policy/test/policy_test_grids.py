"""Shared by test_controller.py and test_learner.py: importing it puts the sources beside these tests
first on sys.path (the tests test them, not an installed copy); ``clearance_of`` builds the clearance
grid of a hand-made map."""
import sys
from pathlib import Path

import numpy as np

_SRC = Path(__file__).resolve().parents[2]
for _pkg in ('harmonic_field', 'robot_sim', 'mixing_policy'):
    if str(_SRC / _pkg) not in sys.path:
        sys.path.insert(0, str(_SRC / _pkg))


def clearance_of(free, res):
    """Metres from each free cell centre to the nearest non-free closed cell or the map edge (float32)."""
    rows, cols = free.shape
    yc = (np.arange(rows) + 0.5) * res
    xc = (np.arange(cols) + 0.5) * res
    X, Y = np.meshgrid(xc, yc)
    d = np.minimum.reduce([X, cols * res - X, Y, rows * res - Y])
    rr, cc = np.nonzero(~free)
    if rr.size:
        ddx = np.maximum(np.abs(X[..., None] - (cc + 0.5) * res) - res / 2, 0.0)
        ddy = np.maximum(np.abs(Y[..., None] - (rr + 0.5) * res) - res / 2, 0.0)
        d = np.minimum(d, np.hypot(ddx, ddy).min(axis=-1))
    return np.where(free, d, 0.0).astype(np.float32)
