"""The live-goal re-solver (harmonic_field.resolve): equal to the direct solve cell by cell, descent from
every free cell, and the fallback to the direct solve when it cannot certify a goal."""
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

try:
    import harmonic_field  # noqa: F401
except ImportError:  # running from a source checkout without colcon
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harmonic_field import resolve
from harmonic_field.checks import descent_outcome, streamline_reaches_goal
from harmonic_field.fields import FieldError, compute_fields, descent_directions, repair_stagnation
from harmonic_field.layouts import horseshoe_occupancy, two_room_occupancy
from harmonic_field.maps import OccupancyMap, load_map
from harmonic_field.resolve import RESOLVE_TOL, GoalResolver

ROOT = Path(__file__).resolve().parents[3]
#: what a re-solve must match the direct solve to, cell by cell (both are within ~1e-12 of the truth)
REL_TOL = 1e-10


def rel_diff(a, b, cells):
    m = cells & (b > 0)
    return float((np.abs(a - b)[m] / b[m]).max(initial=0.0))


def assert_matches_direct(fast, direct):
    info = fast.stats['resolve']
    assert info['method'] == 'capacitance' and info['fallback'] is None
    assert info['streamlines'] == 'verified'
    assert_array_equal(fast.dir_neumann, direct_repair(fast))      # the repair of compute_fields, to the bit
    assert fast.stats['resolve']['error_bound'] <= RESOLVE_TOL
    for name in ('free', 'goal', 'source', 'clearance'):
        assert_array_equal(getattr(fast, name), getattr(direct, name))
    inner = direct.free & ~direct.goal
    assert rel_diff(fast.p_dirichlet, direct.p_dirichlet, inner) <= REL_TOL
    assert rel_diff(fast.phi_neumann, direct.phi_neumann, inner & ~direct.source) <= REL_TOL
    assert_array_equal(fast.p_dirichlet[~inner], direct.p_dirichlet[~inner])      # the held values exactly
    assert_array_equal(fast.phi_neumann[~inner], direct.phi_neumann[~inner])
    # Dirichlet directions come from log p: as good as p itself
    assert float(np.abs(fast.dir_dirichlet - direct.dir_dirichlet).max()) <= 1e-5
    # the published directions are those of the re-solved potentials, to the bit
    assert_array_equal(fast.dir_dirichlet, descent_directions(fast.p_dirichlet, fast.free, fast.goal, 'dirichlet'))
    for kind in ('dirichlet', 'neumann'):
        assert {'zero_direction_cells', 'wall_slip_cells', 'min_gradient_norm'} <= fast.stats[kind].keys(), kind
        want = direct.stats[kind]['min_positive']
        assert abs(fast.stats[kind]['min_positive'] - want) <= REL_TOL * want, kind
    for which in ('dirichlet', 'neumann'):
        assert_array_equal(descent_outcome(fast, which), fast.free)


def direct_repair(fields):
    """compute_fields' stagnation repair run on the re-solved potentials and directions."""
    raw = descent_directions(fields.phi_neumann, fields.free, fields.goal, 'neumann')
    return repair_stagnation(raw, fields.dir_dirichlet, fields.free, fields.goal, fields.phi_neumann)[0]


def two_room_map():
    return OccupancyMap(two_room_occupancy(64, 128), 0.2, (-1.0, -2.0))


def corridor_map():
    """A 3-cell-wide corridor 396 cells long (after the inflation by two cells): p falls below 1e-100."""
    data = np.full((9, 402), 100, np.int8)
    data[1:8, 1:401] = 0
    return OccupancyMap(data, 0.1, (0.0, 0.0))


HAVE_CVXOPT = resolve._cvxopt_cholmod() is not None
needs_cvxopt = pytest.mark.skipif(not HAVE_CVXOPT, reason='cvxopt (CHOLMOD) is not installed')
#: both factorisations of the operators (CHOLMOD's where cvxopt is installed)
BACKENDS = ['superlu', pytest.param('cholmod', marks=needs_cvxopt)]


@pytest.fixture(scope='module', params=BACKENDS)
def two_room(request):
    m = two_room_map()
    r = GoalResolver(m, (19.0, 4.5), backend=request.param)
    assert r.backend == r.op_d.backend == r.op_n.backend == request.param
    return m, r


@pytest.fixture(scope='module')
def office():
    """The office with the default factorisation (CHOLMOD where cvxopt is installed); SuperLU's is tested on
    the smaller maps (each office goal's direct solve, the reference, takes a second)."""
    m = load_map(ROOT / 'config' / 'maps' / 'office.yaml')
    return m, GoalResolver(m, (16.0, 4.0))


@pytest.mark.parametrize('goal', [(19.0, 4.5), (3.0, 8.0), (-0.5, -1.5), (11.9, 4.4), (24.2, 10.2)])
def test_two_room_resolve_equals_direct(two_room, goal):
    m, r = two_room
    fast = r.solve(goal)
    assert_matches_direct(fast, compute_fields(m, goal))
    assert streamline_reaches_goal(fast, 'dirichlet') == 1.0
    assert streamline_reaches_goal(fast, 'neumann') == 1.0


@pytest.mark.parametrize('goal', [(4.0, 24.0), (22.0, 17.0), (12.8, 12.8), (20.0, 2.0)])
def test_office_resolve_equals_direct(office, goal):
    m, r = office
    fast = r.solve(goal)
    direct = compute_fields(m, goal)
    assert_matches_direct(fast, direct)
    # the stagnation repair ran on the re-solved field as on the direct one
    assert fast.stats['neumann']['streamline_reaches_goal'] == 1.0
    assert fast.stats['neumann']['stagnation_radius'] == direct.stats['neumann']['stagnation_radius']


def test_one_thread_gives_the_fields_of_two(two_room):
    """The two fields' potentials and checks in one thread or in two: the same grids and stats, to the bit
    (the stats' min_positive was NaN, unequal to itself, before it was computed without initial=nan)."""
    m, r = two_room
    serial = GoalResolver(m, (19.0, 4.5), parallel=False, backend=r.backend)
    for goal in [(3.0, 8.0), (24.2, 10.2)]:
        a, b = r.solve(goal), serial.solve(goal)
        for name in ('p_dirichlet', 'phi_neumann', 'dir_dirichlet', 'dir_neumann', 'free', 'goal', 'source'):
            assert_array_equal(getattr(a, name), getattr(b, name))
        assert a.stats == b.stats


@pytest.mark.parametrize('backend', BACKENDS)
def test_horseshoe_and_pin_inside_the_goal(backend):
    """The Neumann operator is grounded at the first free cell (row-major, bottom left); a goal there
    holds the ground, a goal elsewhere removes it with one more capacitance row: both as direct.

    The goal in the middle of the top arm leaves its left half a dead end, where phi_N falls by 2.7e-8 of
    itself from cell to cell at the least. A goal half-way up the right side, (24.0, 6.5), leaves the whole
    top arm (22 m) a dead end: at its far end phi_N is flat to the last bit, so whether the discrete
    descent goes on there is decided by rounding, and the BLAS kernel of the CPU decides it (the direct
    solve's own descent fails there on an AVX2 machine, not on an AVX-512 one)."""
    m = OccupancyMap(horseshoe_occupancy(64, 128, 14), 0.2, (0.0, 0.0))
    r = GoalResolver(m, (1.7, 11.1), backend=backend)
    first = tuple(int(v) for v in np.argwhere(r.free)[0])
    at_pin = m.center_of(*first)
    for goal in (at_pin, (1.7, 11.1), (12.0, 11.1)):
        assert_matches_direct(r.solve(goal), compute_fields(m, goal))


@pytest.mark.parametrize('backend', BACKENDS)
def test_tiny_potentials_keep_their_relative_accuracy(backend):
    m = corridor_map()
    r = GoalResolver(m, (20.0, 0.45), backend=backend)
    goal = (0.35, 0.45)
    fast, direct = r.solve(goal), compute_fields(m, goal)
    inner = direct.free & ~direct.goal
    assert direct.p_dirichlet[inner].min() < 1e-100
    assert_matches_direct(fast, direct)


def test_goal_errors_are_those_of_compute_fields(two_room):
    m, r = two_room
    for goal in [(-5.0, 0.0), (11.9, 0.0)]:              # off the map; in the dividing wall
        with pytest.raises(FieldError) as fast:
            r.solve(goal)
        with pytest.raises(FieldError) as direct:
            compute_fields(m, goal)
        assert str(fast.value) == str(direct.value)


def test_fallback_when_the_bound_cannot_be_certified(two_room):
    m, _ = two_room
    r = GoalResolver(m, (19.0, 4.5), tol=1e-30)
    f = r.solve((3.0, 8.0))
    assert f.stats['resolve']['method'] == 'direct'
    assert 'certified relative error' in f.stats['resolve']['fallback']
    direct = compute_fields(m, (3.0, 8.0))
    assert_array_equal(f.p_dirichlet, direct.p_dirichlet)          # the direct solve itself, to the bit
    assert_array_equal(f.phi_neumann, direct.phi_neumann)
    assert_array_equal(f.dir_neumann, direct.dir_neumann)


def test_fallback_when_the_descent_fails(two_room, monkeypatch):
    m, r = two_room
    monkeypatch.setattr(resolve, 'descent_outcome', lambda fields, which: np.zeros_like(fields.free))
    f = r.solve((3.0, 8.0))
    assert f.stats['resolve'] == {'method': 'direct',
                                  'fallback': 'the discrete descent does not reach the goal from every free cell'}
    assert_array_equal(f.p_dirichlet, compute_fields(m, (3.0, 8.0)).p_dirichlet)


def test_fallback_for_a_goal_in_another_component():
    data = np.zeros((20, 41), np.int8)
    data[:, 20] = 100                                    # two rooms, no door
    m = OccupancyMap(data, 0.1, (0.0, 0.0))
    r = GoalResolver(m, (0.55, 0.55), robot_radius=0.0)
    same = r.solve((1.55, 1.05))
    assert same.stats['resolve']['method'] == 'capacitance'
    other = r.solve((3.55, 1.05))
    assert other.stats['resolve']['method'] == 'direct'
    assert 'free cells differ' in other.stats['resolve']['fallback']
    assert_array_equal(other.p_dirichlet, compute_fields(m, (3.55, 1.05), robot_radius=0.0).p_dirichlet)


def test_capacitance_matrix_is_the_inverse_restricted(two_room):
    """S = E^T A^{-1} E from the forward solves on the reach equals the full solves' columns."""
    _, r = two_room
    op = r.op_d
    cells = np.array([5, 700, 3000, 3001])
    full = np.stack([op.solve(np.eye(op.n)[c]) for c in cells], axis=1)[cells]
    assert np.allclose(op.capacitance(cells), full, rtol=1e-12, atol=0)


def test_charges_solve_equals_the_full_solve(two_room):
    """A^{-1} E y by the backward half (CHOLMOD) or a full solve (SuperLU) equals the full solve of E y,
    for both operators (the Neumann one grounded at its pin)."""
    _, r = two_room
    rng = np.random.default_rng(3)
    for op in (r.op_d, r.op_n):
        cells = np.array([0, 5, 700, 3000, 3001, op.n - 1])
        y = rng.uniform(-1.0, 1.0, cells.size)
        reach, w = op.reach_solve(cells)
        b = np.zeros(op.n)
        b[cells] = y
        want = op.solve(b)
        got = op.solve_charges(reach, w, cells, y)
        assert np.allclose(got, want, rtol=1e-12, atol=1e-14 * np.abs(want).max())


@needs_cvxopt
def test_cholmod_operator_is_the_factorisation_it_describes(two_room):
    """P A P^T = L D L^T with the perm, L (unit diagonal first, off-diagonals <= 0) and D the operator
    exposes, and the module-wide cvxopt options are left as they were."""
    from scipy import sparse

    from harmonic_field.laplace import _assemble
    m, _ = two_room
    r = GoalResolver(m, (19.0, 4.5), backend='cholmod')
    cholmod = resolve._cvxopt_cholmod()[0]
    assert 'supernodal' not in cholmod.options
    op = r.op_d
    matrix, _, _ = _assemble(r.free, np.where(r.free, 4, 0), np.zeros(r.free.shape))
    order = np.argsort(op.perm)                  # position -> cell
    permuted = matrix.tocsc()[order][:, order]
    low = op.low
    assert_array_equal(low.diagonal(), np.ones(op.n))
    assert (low - sparse.eye(op.n)).max() <= 0
    assert (op.diag > 0).all()
    assert abs(permuted - low @ sparse.diags(op.diag) @ low.T).max() <= 1e-12


def test_operator_backend_rules(monkeypatch):
    assert resolve.operator_backend('superlu', 10) == 'superlu'
    assert resolve.operator_backend('auto', resolve.CHOLMOD_MAX_CELLS + 1) == 'superlu'
    assert resolve.operator_backend('auto', 10) == ('cholmod' if HAVE_CVXOPT else 'superlu')
    with pytest.raises(ValueError, match='backend must be one of'):
        resolve.operator_backend('umfpack', 10)
    monkeypatch.setattr(resolve, '_cvxopt_cholmod', lambda: None)
    assert resolve.operator_backend('auto', 10) == 'superlu'
    with pytest.raises(ValueError, match=r'needs cvxopt'):
        resolve.operator_backend('cholmod', 10)


@pytest.mark.parametrize('goal', [(22.0, 17.0), (12.8, 12.8)])
def test_deferred_candidate_is_the_final_repair(office, goal):
    """solve_deferred: certified potentials and the repair's first candidate at once; finish() runs the
    repair's streamline trace and, when the first radius suffices (these goals), keeps the candidate."""
    _, r = office
    first, finish = r.solve_deferred(goal)
    assert first.stats['resolve']['streamlines'] == 'pending'
    assert first.stats['resolve']['error_bound'] <= RESOLVE_TOL
    assert 'stagnation_radius' not in first.stats['neumann']
    final = finish()
    assert final.stats['resolve']['streamlines'] == 'verified'
    assert final.stats['resolve']['candidate_kept'] is True
    assert final.stats['neumann']['stagnation_radius'] == 4
    assert_array_equal(final.dir_neumann, first.dir_neumann)
    assert final.p_dirichlet is first.p_dirichlet and final.phi_neumann is first.phi_neumann
    assert_array_equal(final.dir_neumann, r.solve(goal).dir_neumann)


def test_deferred_candidate_replaced_when_the_repair_grows(office):
    """Goal (4, 24): the first radius leaves streamlines that fail, the repair grows to 6 cells; finish()
    returns that repair and says the candidate was not kept."""
    _, r = office
    first, finish = r.solve_deferred((4.0, 24.0))
    final = finish()
    assert final.stats['resolve']['candidate_kept'] is False
    assert final.stats['neumann']['stagnation_radius'] == 6
    assert final.stats['neumann']['streamline_reaches_goal'] == 1.0
    assert not np.array_equal(final.dir_neumann, first.dir_neumann)
    assert_array_equal(final.dir_neumann, direct_repair(final))


def test_deferred_direct_fallback_has_nothing_to_finish(two_room):
    m, _ = two_room
    r = GoalResolver(m, (19.0, 4.5), tol=1e-30)
    fields, finish = r.solve_deferred((3.0, 8.0))
    assert finish is None and fields.stats['resolve']['method'] == 'direct'


class _FakeBlas:
    """A threadpoolctl controller stand-in: counts the limits set and restored."""

    def __init__(self):
        self.limits, self.restored = [], 0

    def limit(self, *, limits, user_api):
        self.limits.append((limits, user_api))
        fake = self

        class Limiter:
            def restore_original_limits(self):
                fake.restored += 1
        return Limiter()


def test_one_blas_thread_nests_and_restores_once():
    blas = _FakeBlas()
    with resolve.one_blas_thread(blas):
        with resolve.one_blas_thread(blas):
            assert blas.limits == [(1, 'blas')] and blas.restored == 0
        assert blas.restored == 0                    # the outer use still holds the limit
    assert blas.restored == 1
    with pytest.raises(RuntimeError):
        with resolve.one_blas_thread(blas):
            raise RuntimeError('a failed re-solve')
    assert blas.limits == [(1, 'blas')] * 2 and blas.restored == 2
    with resolve.one_blas_thread(None):              # no threadpoolctl: nothing to limit
        pass


def test_a_resolve_runs_with_one_blas_thread_and_restores_the_threads(two_room, monkeypatch):
    threadpoolctl = pytest.importorskip('threadpoolctl')
    m, r = two_room
    if r._blas is None or not r._blas.select(user_api='blas').lib_controllers:
        pytest.skip('no BLAS library seen by threadpoolctl')

    def blas_threads():
        return sorted(i['num_threads'] for i in threadpoolctl.threadpool_info() if i['user_api'] == 'blas')

    before = blas_threads()
    seen = []
    fast = r._fast

    def watched(*args):
        seen.append(blas_threads())
        return fast(*args)

    monkeypatch.setattr(r, '_fast', watched)
    assert r.solve((3.0, 8.0)).stats['resolve']['method'] == 'capacitance'
    assert seen == [[1] * len(before)]
    assert blas_threads() == before


def _spread_goals(resolver, omap, count, seed):
    """``count`` goals at cell centres of the resolver's free cells at least 6 cells from a wall."""
    from scipy import ndimage
    cand = np.argwhere(ndimage.distance_transform_edt(resolver.free) >= 6)
    picks = np.random.default_rng(seed).choice(len(cand), count, replace=False)
    return [tuple(float(v) for v in omap.center_of(*cand[i])) for i in picks]


@pytest.mark.parametrize('name, first, count, backend', [
    # the TurtleBot3 SLAM map: nine free-standing pillars, unknown space all around, origin (-10, -10);
    # small enough for CHOLMOD
    ('turtlebot3_world', (-1.975, 0.025), 3, 'cholmod'),
    # the depot: shelves and free-standing obstacles, 156,387 cells in the component: SuperLU by the rule
    ('depot', (4.625, 7.725), 1, 'superlu')])
def test_nav2_maps_resolve_equals_direct(name, first, count, backend):
    if backend == 'cholmod' and not HAVE_CVXOPT:
        pytest.skip('cvxopt (CHOLMOD) is not installed')
    m = load_map(ROOT / 'config' / 'maps' / 'nav2' / f'{name}.yaml')
    r = GoalResolver(m, first)
    assert r.backend == backend                          # the default rule picked it
    for goal in _spread_goals(r, m, count, seed=1):
        assert_matches_direct(r.solve(goal), compute_fields(m, goal))
