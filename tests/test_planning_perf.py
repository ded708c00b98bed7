"""The planner's fast paths give the results of the plain computation: the incremental re-solve of the
time-optimal core (gimbalctl.planning.timing.Solver) equals a full solve bit for bit, rescaled rows equal
rebuilt ones, and the core's memory stays bounded per path node (docs/planning.md, Measurements).
No timings here: bench/bench_planning.py measures them."""

from __future__ import annotations

import tracemalloc

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from gimbalctl.planning import timing

V = np.array([4.18879, 4.18879, 4.18879])
A = np.array([10.0007, 10.0007, 10.0007])


def _path(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    s = np.cumsum(rng.uniform(0.5, 1.5, n))
    s = (s - s[0]) / (s[-1] - s[0])
    w = rng.uniform(1, 6, 3)
    ph = rng.uniform(0, 6, 3)
    amp = rng.uniform(0.3, 3, 3)
    q = amp * np.sin(w * s[:, None] + ph)
    d = amp * w * np.cos(w * s[:, None] + ph)
    return s, q, d[:-1].copy(), d[1:].copy()


def _first_solve(solver, cap) -> None:
    """The first solve of a random path; about 1 in 300 of them has a corner with no stop there (no
    admissible speed): not a case for these tests."""
    try:
        solver.solve(None, cap)
    except ValueError:
        assume(False)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(5, 900), changes=st.lists(
    st.tuples(st.floats(0, 1), st.floats(0, 1), st.floats(0.05, 4.0)), min_size=1, max_size=4))
def test_incremental_resolve_equals_a_full_solve(seed, n, changes):
    s, q, m0, m1 = _path(n, seed)
    rows = timing.Rows(s, q, m0, m1, V, A)
    inc = timing.Solver(rows)
    cap = np.full(n, np.inf)
    _first_solve(inc, cap)
    for a, b, c in changes:                       # caps set, moved and removed, one solve after each
        i0, i1 = sorted((int(a * n), int(b * n)))
        cap = cap.copy()
        cap[i0:i1 + 1] = c * c if c < 3.9 else np.inf
        got = inc.solve(None, cap)
        full = timing.Solver(timing.Rows(s, q, m0, m1, V, A)).solve(None, cap)
        assert np.array_equal(got.x, full.x)
        assert np.array_equal(got.node_times, full.node_times)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(5, 600), frac=st.floats(0.01, 0.5), k=st.floats(0.3, 1.0))
def test_rescaled_rows_equal_rebuilt_rows_and_their_solve(seed, n, frac, k):
    s, q, m0, m1 = _path(n, seed)
    rng = np.random.default_rng(seed)
    sv, sa = np.ones(n - 1), np.ones(n - 1)
    pick = rng.random(n - 1) < frac
    sv[pick] = k
    sa[pick[::-1]] = k * k
    inc = timing.Solver(timing.Rows(s, q, m0, m1, V, A))
    _first_solve(inc, None)
    inc.rescale(sv, sa)
    ref_rows = timing.Rows(s, q, m0, m1, V, A)
    ref_rows.sv[:], ref_rows.sa[:] = sv, sa
    for c0 in range(0, n - 1, 97):
        ref_rows.fill(np.arange(c0, min(n - 1, c0 + 97)))
    for name in ("gamma", "beta", "p", "r", "lim0", "lim1", "static"):
        assert np.array_equal(getattr(inc.rows, name), getattr(ref_rows, name)), name

    def x_or_error(solver):               # a random path with a corner and no stop there: no admissible speed
        try:
            return solver.solve(None, None).x
        except ValueError as err:
            return str(err)

    got, ref = x_or_error(inc), x_or_error(timing.Solver(ref_rows))
    assert type(got) is type(ref) and np.array_equal(got, ref)


def test_topp_is_time_optimal_under_the_limits_and_resolves_the_same():
    """topp() with a solver from an earlier call (other caps in between) returns what a fresh call does."""
    s, q, m0, m1 = _path(3000, 7)
    fresh = timing.topp(s, q, m0, m1, V, A)
    solver = timing.Solver(timing.Rows(s, q, m0, m1, V, A))
    cap = np.full(len(s), np.inf)
    cap[1000:2000] = 0.01
    timing.topp(s, q, m0, m1, V, A, x_cap=cap, solver=solver, interior_fix="tighten")
    again = timing.topp(s, q, m0, m1, V, A, solver=solver)
    assert np.array_equal(fresh.x, again.x)
    rv, ra = timing.interval_peaks(s, q, m0, m1, fresh, V, A)
    assert max(rv.max(), ra.max()) <= 1 + 2e-7


def test_topp_memory_per_node_is_bounded():
    """tracemalloc peak of one topp() call on a 30 000-node path: at most 400 B per node (was ~958 B)."""
    s, q, m0, m1 = _path(30_000, 3)
    timing.topp(s, q, m0, m1, V, A)
    tracemalloc.start()
    try:
        timing.topp(s, q, m0, m1, V, A)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak / len(s) <= 400, peak / len(s)
