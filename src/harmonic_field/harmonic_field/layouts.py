"""Synthetic occupancy layouts built in code, shared by the tests and the benchmarks.

OccupancyGrid values (0 free, 100 occupied), row 0 at the bottom, sized in cells so that one
layout scales: wrap one in :class:`~harmonic_field.maps.OccupancyMap` with a resolution and an
origin. The environments' shipped maps are another matter: ``tools/make_maps.py`` writes those.
"""
from __future__ import annotations

import numpy as np

__all__ = ['horseshoe_occupancy', 'two_room_occupancy']


def two_room_occupancy(rows: int = 64, cols: int = 128) -> np.ndarray:
    """Two rooms side by side: an outer wall, a dividing wall in the middle with a doorway in its middle.

    The dividing wall is ``max(2, cols // 64)`` cells thick, the doorway ``max(4, rows // 8)`` rows
    high; at the default 64 x 128 that is a 2-cell wall with an 8-cell door.

    >>> d = two_room_occupancy(16, 16)
    >>> d.shape, int(d[8, 8]), int(d[0, 8]), int(d[8, 1]), sorted(int(v) for v in np.unique(d))
    ((16, 16), 0, 100, 0, [0, 100])
    """
    data = np.zeros((rows, cols), np.int8)
    data[[0, -1], :] = 100
    data[:, [0, -1]] = 100
    thick = max(2, cols // 64)
    mid = cols // 2
    data[:, mid - thick // 2:mid - thick // 2 + thick] = 100
    door = max(4, rows // 8)
    lo = rows // 2 - door // 2
    data[lo:lo + door, mid - thick // 2:mid - thick // 2 + thick] = 0
    return data


def horseshoe_occupancy(rows: int = 64, cols: int = 128, width: int = 14) -> np.ndarray:
    """A U-shaped corridor ``width`` cells wide: two arms along x joined at the right end, 2-cell walls.

    >>> d = horseshoe_occupancy()
    >>> int((d == 0).sum()), int(d[32, 64]), int(d[8, 64]), int(d[32, 118])
    (3920, 100, 0, 0)
    """
    data = np.full((rows, cols), 100, np.int8)
    data[2:2 + width, 2:cols - 2] = 0
    data[rows - 2 - width:rows - 2, 2:cols - 2] = 0
    data[2:rows - 2, cols - 2 - width:cols - 2] = 0
    return data
