"""Grid operations: configuration space, connectivity, goal regions, geodesic distance, and the
neighbour stencils (shifted views, 4-neighbour counts, central differences) of the fields and their checks.

All masks are boolean arrays indexed ``[row, col]`` with row 0 at the bottom
(see docs/CORES.md). Nothing here mutates its inputs.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph

__all__ = ['inflate', 'connected_to', 'goal_region', 'geodesic_distance', 'grid_graph', 'shifted',
           'four_neighbours', 'central_differences']

#: 4-connectivity structuring element for :func:`scipy.ndimage.label`.
FOUR_CONNECTED = ndimage.generate_binary_structure(2, 1)

# Relative slack on ``radius / resolution`` so that a centre exactly at the radius
# (e.g. 0.2 m at 0.05 m/cell = 4 cells) counts as "within" despite rounding.
_RADIUS_SLACK = 1e-9


def _bool_grid(mask, name):
    arr = np.asarray(mask)
    if arr.ndim != 2 or arr.size == 0:
        raise ValueError(f'{name} must be a non-empty 2-D array, got shape {arr.shape}')
    if arr.dtype != bool:
        raise ValueError(f'{name} must be a boolean array, got dtype {arr.dtype}')
    return arr


def inflate(obstacles, radius_m: float, resolution: float) -> np.ndarray:
    """Configuration-space obstacles for a disc robot.

    A cell is blocked when its centre lies within ``radius_m`` (inclusive) of the
    centre of an obstacle cell. Cells outside the map count as obstacles, so the
    map border is a wall: a ring of virtual obstacle cells surrounds the grid.

    Parameters
    ----------
    obstacles : numpy.ndarray of bool, shape (rows, cols)
    radius_m : float
        Robot radius in metres, finite and >= 0.
    resolution : float
        Cell edge in metres, finite and > 0.

    Returns
    -------
    numpy.ndarray of bool, shape (rows, cols)

    Examples
    --------
    >>> obs = np.zeros((5, 7), bool); obs[2, 3] = True
    >>> inflate(obs, 0.1, 0.1).astype(int)
    array([[1, 1, 1, 1, 1, 1, 1],
           [1, 0, 0, 1, 0, 0, 1],
           [1, 0, 1, 1, 1, 0, 1],
           [1, 0, 0, 1, 0, 0, 1],
           [1, 1, 1, 1, 1, 1, 1]])
    >>> inflate(obs, 0.0, 0.1).sum()  # radius 0: only the obstacle itself
    np.int64(1)
    """
    obstacles = _bool_grid(obstacles, 'obstacles')
    radius_m = float(radius_m)
    resolution = float(resolution)
    if not math.isfinite(radius_m) or radius_m < 0.0:
        raise ValueError(f'radius_m must be finite and >= 0, got {radius_m}')
    if not math.isfinite(resolution) or resolution <= 0.0:
        raise ValueError(f'resolution must be finite and > 0, got {resolution}')
    padded = np.pad(obstacles, 1, constant_values=True)
    dist = ndimage.distance_transform_edt(~padded)[1:-1, 1:-1]
    return dist <= radius_m / resolution * (1.0 + _RADIUS_SLACK)


def connected_to(free, seed_mask) -> np.ndarray:
    """The 4-connected component(s) of ``free`` that contain a seed cell.

    Seeds outside ``free`` are ignored.

    Examples
    --------
    >>> free = np.array([[1, 1, 0, 1],
    ...                  [0, 1, 0, 1]], bool)
    >>> seed = np.zeros_like(free); seed[0, 0] = True
    >>> connected_to(free, seed).astype(int)
    array([[1, 1, 0, 0],
           [0, 1, 0, 0]])
    """
    free = _bool_grid(free, 'free')
    seed_mask = _bool_grid(seed_mask, 'seed_mask')
    if seed_mask.shape != free.shape:
        raise ValueError(f'seed_mask shape {seed_mask.shape} differs from free shape {free.shape}')
    labels, _ = ndimage.label(free, structure=FOUR_CONNECTED)
    hit = np.unique(labels[seed_mask & free])
    hit = hit[hit > 0]
    return np.isin(labels, hit)


def goal_region(omap, goal_xy, radius_m: float, *, free=None) -> np.ndarray:
    """Free cells whose centres lie within ``radius_m`` of the goal, plus the goal's own cell.

    Parameters
    ----------
    omap : OccupancyMap
    goal_xy : (float, float)
        Goal in the map frame, metres; must lie on the map.
    radius_m : float
        Goal radius in metres, finite and >= 0.
    free : numpy.ndarray of bool, optional
        Which cells are free; defaults to ``~obstacle_mask(omap)``. Pass the
        configuration-space free mask to get the region the solvers use.

    Returns
    -------
    numpy.ndarray of bool
        The goal's own cell is always included, even when it is not free (the
        caller decides whether that is an error).

    Examples
    --------
    >>> from harmonic_field.maps import OccupancyMap
    >>> m = OccupancyMap(np.zeros((5, 5), np.int8), 1.0, (0.0, 0.0))
    >>> goal_region(m, (2.5, 2.5), 1.0).astype(int)
    array([[0, 0, 0, 0, 0],
           [0, 0, 1, 0, 0],
           [0, 1, 1, 1, 0],
           [0, 0, 1, 0, 0],
           [0, 0, 0, 0, 0]])
    """
    from .maps import obstacle_mask

    gx, gy = (float(v) for v in goal_xy)
    radius_m = float(radius_m)
    if not math.isfinite(radius_m) or radius_m < 0.0:
        raise ValueError(f'radius_m must be finite and >= 0, got {radius_m}')
    if not omap.contains(gx, gy):
        raise ValueError(f'goal ({gx}, {gy}) lies outside the map')
    if free is None:
        free = ~obstacle_mask(omap)
    free = _bool_grid(free, 'free')
    if free.shape != omap.shape:
        raise ValueError(f'free shape {free.shape} differs from map shape {omap.shape}')
    rows, cols = omap.shape
    res = omap.resolution
    xs = omap.origin[0] + (np.arange(cols) + 0.5) * res
    ys = omap.origin[1] + (np.arange(rows) + 0.5) * res
    d2 = (ys[:, None] - gy) ** 2 + (xs[None, :] - gx) ** 2
    region = free & (d2 <= (radius_m * (1.0 + _RADIUS_SLACK)) ** 2)
    region[omap.cell_of(gx, gy)] = True
    return region


def grid_graph(free, *, connectivity: int = 4) -> sparse.csr_matrix:
    """Adjacency matrix (flat row-major indices) of the free cells, edge weight = step length.

    With ``connectivity=8`` a diagonal step (weight sqrt(2)) is allowed only when
    both orthogonal cells it passes are free (no cutting of obstacle corners).
    """
    free = _bool_grid(free, 'free')
    if connectivity not in (4, 8):
        raise ValueError(f'connectivity must be 4 or 8, got {connectivity}')
    rows, cols = free.shape
    idx = np.arange(rows * cols).reshape(rows, cols)
    heads, tails, weights = [], [], []

    def add(mask, a, b, w):
        heads.append(a[mask])
        tails.append(b[mask])
        weights.append(np.full(int(mask.sum()), w))

    add(free[:, :-1] & free[:, 1:], idx[:, :-1], idx[:, 1:], 1.0)
    add(free[:-1, :] & free[1:, :], idx[:-1, :], idx[1:, :], 1.0)
    if connectivity == 8:
        ortho = free[:-1, :-1] & free[:-1, 1:] & free[1:, :-1] & free[1:, 1:]
        add(ortho, idx[:-1, :-1], idx[1:, 1:], math.sqrt(2.0))
        add(ortho, idx[:-1, 1:], idx[1:, :-1], math.sqrt(2.0))
    a = np.concatenate(heads)
    b = np.concatenate(tails)
    w = np.concatenate(weights)
    n = rows * cols
    return sparse.csr_matrix((np.concatenate([w, w]), (np.concatenate([a, b]), np.concatenate([b, a]))),
                             shape=(n, n))


def geodesic_distance(free, seed_mask, *, connectivity: int = 4) -> np.ndarray:
    """Shortest-path distance in cells from the nearest seed, through free cells.

    Parameters
    ----------
    free, seed_mask : numpy.ndarray of bool, shape (rows, cols)
        Seeds outside ``free`` are ignored.
    connectivity : {4, 8}
        4: breadth-first search, integer distances (each step 1). 8: Dijkstra with
        diagonal steps of length sqrt(2), no corner cutting.

    Returns
    -------
    numpy.ndarray of float64
        ``inf`` where no seed is reachable (and outside ``free``).

    Examples
    --------
    >>> free = np.ones((3, 4), bool); free[1, 1:3] = False
    >>> seed = np.zeros_like(free); seed[1, 0] = True
    >>> geodesic_distance(free, seed)
    array([[ 1.,  2.,  3.,  4.],
           [ 0., inf, inf,  5.],
           [ 1.,  2.,  3.,  4.]])
    """
    free = _bool_grid(free, 'free')
    seed_mask = _bool_grid(seed_mask, 'seed_mask')
    if seed_mask.shape != free.shape:
        raise ValueError(f'seed_mask shape {seed_mask.shape} differs from free shape {free.shape}')
    out = np.full(free.shape, np.inf)
    seeds = np.flatnonzero(seed_mask & free)
    if seeds.size == 0:
        return out
    if connectivity == 4:
        return _bfs_distance(free, seeds)
    graph = grid_graph(free, connectivity=connectivity)
    dist = csgraph.dijkstra(graph, directed=False, indices=seeds, min_only=True, unweighted=False)
    out = dist.reshape(free.shape)
    out[~free] = np.inf
    return out


_ADJACENCY_CACHE: list = []          # [(shape, free bytes, (indptr, indices))]: the last grid's, reused


def _adjacency(free):
    """CSR ``(indptr, indices)`` of the 4-neighbour graph of the free cells over all cells (row-major), one
    more (empty) row for a virtual node; the last grid's is kept (a re-solve asks for the same one)."""
    key = (free.shape, free.tobytes())
    cached = _ADJACENCY_CACHE[0] if _ADJACENCY_CACHE else None
    if cached is not None and cached[0] == key[0] and cached[1] == key[1]:
        return cached[2]
    rows, cols = free.shape
    n = rows * cols
    # written directly (no COO -> CSR sort, a third of the time and less fresh memory): in row-major
    # numbering a cell's neighbours below (i - cols), left, right and above (i + cols) are in order
    pad = np.zeros((rows + 2, cols + 2), bool)
    pad[1:-1, 1:-1] = free
    near = np.stack([pad[:-2, 1:-1], pad[1:-1, :-2], pad[1:-1, 2:], pad[2:, 1:-1]], axis=-1)
    near &= free[..., None]
    near = near.reshape(n, 4)
    nnz = int(near.sum())
    idx = np.int32 if max(n, nnz) < np.iinfo(np.int32).max else np.int64   # scipy's choice
    indptr = np.zeros(n + 1, idx)
    np.cumsum(near.sum(axis=1), out=indptr[1:])
    cells = np.arange(n, dtype=idx)[:, None] + np.array([-cols, -1, 1, cols], idx)
    out = (indptr, cells[near])
    for array in out:
        array.flags.writeable = False
    _ADJACENCY_CACHE[:] = [(key[0], key[1], out)]
    return out


def _bfs_distance(free, seeds):
    """4-connected step counts from the nearest seed (flat indices of free cells): one breadth-first
    search from a virtual node joined to every seed (scipy's C traversal), then the depths by pointer
    jumping over the predecessors. The same integers as Dijkstra on the unweighted graph, in a fifth
    of the time on the office map."""
    rows, cols = free.shape
    n = rows * cols
    indptr, indices = _adjacency(free)
    # the virtual node n is one more row, holding the seeds
    graph = sparse.csr_matrix((np.ones(indices.size + seeds.size, np.int8),
                               np.concatenate([indices, seeds.astype(indices.dtype)]),
                               np.concatenate([indptr, [indptr[-1] + seeds.size]])), shape=(n + 1, n + 1))
    order, pred = csgraph.breadth_first_order(graph, n, directed=True, return_predecessors=True)
    anc = np.arange(n + 1)
    depth = np.zeros(n + 1, np.int64)
    reached = order[1:]
    anc[reached] = pred[reached]
    depth[reached] = 1
    while True:
        if np.array_equal(anc[anc], anc):
            break
        depth += depth[anc]
        anc = anc[anc]
    out = np.full(n, np.inf)
    out[reached] = depth[reached] - 1
    out = out.reshape(free.shape)
    out[~free] = np.inf
    return out


# ----------------------------------------------------------------------------- stencils


def shifted(padded: np.ndarray, dr: int, dc: int) -> np.ndarray:
    """The (rows, cols) view of a grid padded by one cell, shifted so each cell sees its (dr, dc) neighbour."""
    return padded[1 + dr:padded.shape[0] - 1 + dr, 1 + dc:padded.shape[1] - 1 + dc]


def four_neighbours(mask: np.ndarray) -> np.ndarray:
    """int8 count of each cell's 4-neighbours that are set in ``mask`` (off the grid counts as unset)."""
    padded = np.pad(mask, 1, constant_values=False)
    return (shifted(padded, -1, 0).astype(np.int8) + shifted(padded, 1, 0) + shifted(padded, 0, -1)
            + shifted(padded, 0, 1))


def central_differences(values, free, *, mirror: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(d/dx, d/dy)`` of ``values`` by central differences over ``free`` (value per cell): a blocked or
    off-map neighbour holds 0, or with ``mirror`` the cell's own value (zero normal derivative)."""
    v = np.where(free, values, 0.0)
    padded = np.pad(v, 1)
    pfree = np.pad(free, 1)

    def neighbour(dr, dc):
        nb = shifted(padded, dr, dc)
        return np.where(shifted(pfree, dr, dc), nb, v) if mirror else nb

    return 0.5 * (neighbour(0, 1) - neighbour(0, -1)), 0.5 * (neighbour(1, 0) - neighbour(-1, 0))
