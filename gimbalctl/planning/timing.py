"""Time-optimal parameterisation of a joint path (the planner's timing core, benchable alone).

:func:`topp` times a fixed path q(s) (nodes, cubic Hermite pieces with tangents m0, m1) under per-joint
velocity and acceleration limits, by reachability on the discretised path (the TOPP-RA formulation: a
backward pass of controllable sdot^2 bounds, a greedy forward pass, each step a closed-form two-variable
problem). :func:`resample` puts the result on a uniform time grid; :func:`scaled` honours requested segment
times (slerp; smooth mode: ``planning.smooth``). Derivation and measurements: docs/planning.md.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from gimbalctl.planning.types import BoolArray, FloatArray, IntArray, TimedPath

__all__ = ["TimeParameterisation", "topp", "Rows", "Solver", "resample", "timed_path", "interval_peaks", "corners",
           "CORNER_RTOL", "scaled", "MET_RTOL"]

_BIG = 1e300                             # "no bound" that keeps 0 * bound finite
_PAIRS = {c: np.triu_indices(c, 1) for c in (2, 4, 6, 8)}


@dataclass
class TimeParameterisation:
    """Result of :func:`topp`: x (N,) = sdot^2 at the path nodes, u (N-1,) = sddot on each interval,
    dt (N-1,) interval durations (s), node_times (N,) s."""

    x: FloatArray
    u: FloatArray
    dt: FloatArray
    node_times: FloatArray

    @property
    def duration(self) -> float:
        return float(self.node_times[-1])


#: an interior node whose Hermite tangents dq/ds on its two sides differ by more than this (relative to the
#: larger, in the largest joint) is a corner of the joint path: the path speed must be 0 there, or the joint
#: velocity would jump. Smooth paths stay far below it (squad is C1: measured <= 1e-9 at the waypoints of
#: "smooth"), real corners far above (slerp waypoints, bridge ends: >= 0.3); a step left below it is at most
#: about CORNER_RTOL * vmax (4e-6 rad/s on the shipped gimbal, 4e-4 of amax * 1 ms)
CORNER_RTOL = 1e-6


def corners(m0: FloatArray, m1: FloatArray, rtol: float = CORNER_RTOL) -> BoolArray:
    """(n,) bool: the interior nodes where the joint path q(s) turns (tangent m1 of the interval on the left
    differs from m0 of the one on the right by more than rtol of the larger); False at both ends."""
    n = len(m0) + 1
    out = np.zeros(n, dtype=bool)
    for c0 in range(0, n - 2, 65536):             # in blocks: bounded temporaries
        c1 = min(n - 2, c0 + 65536)
        left, right = m1[c0:c1], m0[c0 + 1:c1 + 1]
        scale = np.maximum(np.abs(left).max(axis=1), np.abs(right).max(axis=1))
        out[1 + c0:1 + c1] = np.abs(left - right).max(axis=1) > rtol * scale
    return out


def topp(s: FloatArray | Sequence[float], q: npt.ArrayLike, m0: FloatArray, m1: FloatArray,
         max_velocity: npt.ArrayLike, max_accel: npt.ArrayLike, *, stop: npt.ArrayLike | None = None,
         x_cap: npt.ArrayLike | None = None, check_interior: bool = True,
         interior_fix: str = "auto", solver: Solver | None = None) -> TimeParameterisation:
    """Time-optimal parameterisation of a joint path along a fixed geometric path.

    s (N,) strictly increasing path parameter; q (N,D) joints at the nodes; m0, m1 (N-1,D) dq/ds at the
    left and right ends of each interval (the Hermite tangents); max_velocity, max_accel (D,) > 0. stop (N,)
    bool forces sdot = 0 at those nodes; so do both ends and every corner (:func:`corners`: the tangents on
    the two sides of a node differ), where a moving path would make the joint velocity jump. x_cap (N,)
    optional upper bound on sdot^2 at the nodes. solver: a :class:`Solver` of this path and these limits
    from an earlier call (a re-solve with other caps recomputes only what changed).

    Discretisation (as TOPP-RA): state x_i = sdot^2 at node i, control u_i = sddot constant on interval i,
    x_{i+1} = x_i + 2 u_i (s_{i+1} - s_i). Constraints per interval: |m0 u + H''(0) x_i| <= amax and
    |(m1 + 2 h H''(1)) u + H''(1) x_i| <= amax (the joint accelerations at both ends of the interval),
    |m0| sqrt(x_i) <= vmax and |m1| sqrt(x_{i+1}) <= vmax. A backward pass computes the largest
    controllable x at each node in closed form; a forward pass takes the largest admissible u.

    The constraint rows hold at the interval ends; with check_interior the velocity and the acceleration
    are also checked at their exact peaks inside every interval (:func:`interval_peaks`). Where an interior
    exceeds a limit (by > 2e-7 relative): interior_fix "scale" slows each rest-to-rest piece uniformly in
    time (exact, no re-solve); "tighten" scales that limit down locally and re-solves (at most 4 times);
    "auto" scales when the excess is below 0.2 % and tightens otherwise.
    """
    n = len(s)
    if n < 2:
        z = np.zeros(max(n, 1))
        return TimeParameterisation(z, np.zeros(0), np.zeros(0), z.copy())
    if n > 2:                                 # at rest at the corners (once here, not in every pass)
        turn = corners(m0, m1)
        stop = turn if stop is None else (np.asarray(stop, dtype=bool) | turn)
    if solver is None:
        solver = Solver(Rows(s, q, m0, m1, max_velocity, max_accel))
    sv, sa = np.ones(n - 1), np.ones(n - 1)
    solver.rescale(sv, sa)                    # every call starts from the full limits
    tp = solver.solve(stop, x_cap)
    if not check_interior:
        return tp
    for _ in range(5):
        rv, ra = _peak_max(solver.rows, tp)
        bad_v, bad_a = rv > 1 + 2e-7, ra > 1 + 2e-7
        if not (bad_v.any() or bad_a.any()):
            break
        excess = max(float(rv.max()), float(ra.max()))
        if interior_fix == "scale" or (interior_fix == "auto" and excess <= 1.002):
            return _scale_rest_pieces(tp, np.maximum(rv, np.sqrt(ra)))
        sv[bad_v] /= rv[bad_v] ** 3 * (1 + 2e-6)     # over-correct: the interior responds weakly
        sa[bad_a] /= ra[bad_a] ** 3 * (1 + 2e-6)
        solver.rescale(sv, sa)
        tp = solver.solve(stop, x_cap)
    return tp


def _scale_rest_pieces(tp: TimeParameterisation, need: FloatArray) -> TimeParameterisation:
    """Slow each stretch between rest nodes (x = 0) uniformly in time by max(1, need over it) (1 + 1e-7)."""
    x, u, dt = tp.x.copy(), tp.u.copy(), tp.dt.copy()
    rest = np.flatnonzero(x == 0.0)
    if rest[0] != 0:
        rest = np.concatenate([[0], rest])
    if rest[-1] != len(x) - 1:
        rest = np.concatenate([rest, [len(x) - 1]])
    for a, b in zip(rest[:-1], rest[1:]):
        if b <= a:
            continue
        f = float(need[a:b].max())
        if f > 1.0:
            f *= 1 + 1e-7
            x[a + 1:b] /= f * f
            u[a:b] /= f * f
            dt[a:b] *= f
    return TimeParameterisation(x, u, dt, np.concatenate([[0.0], np.cumsum(dt)]))


def _peaks(h: FloatArray, qa: FloatArray, qb: FloatArray, m0: FloatArray, m1: FloatArray, x0: FloatArray,
           x1: FloatArray, u: FloatArray, probes: tuple[float, ...]) -> tuple[FloatArray, FloatArray]:
    """|qdot| and |qddot| peaks (m, D) of a block of intervals (see :func:`interval_peaks`)."""
    g = (qa - qb) / h
    B = -6.0 * g - 4.0 * m0 - 2.0 * m1
    C = 6.0 * g + 3.0 * m0 + 3.0 * m1
    c0 = B * (x0 / h) + u * m0
    c1 = 2.0 * C * (x0 / h) + 3.0 * u * B
    c2 = 5.0 * u * C
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        tv = np.where(c2 != 0, -c1 / (2.0 * c2), 0.0)                  # vertex of qddot
        disc = np.sqrt(np.maximum(c1 * c1 - 4.0 * c2 * c0, 0.0))       # roots of qddot (stable form)
        k = -0.5 * (c1 + np.where(c1 >= 0, disc, -disc))
        r1 = np.where(c2 != 0, k / c2, np.where(c1 != 0, -c0 / c1, 0.0))
        r2 = np.where(k != 0, c0 / k, 0.0)

    def inside(t: FloatArray) -> FloatArray:
        return np.clip(np.where(np.isfinite(t), t, 0.0), 0.0, 1.0)

    def speed(t: FloatArray | float) -> FloatArray:
        return np.abs(m0 + (B + C * t) * t) * np.sqrt(np.maximum(x0 + 2.0 * u * h * t, 0.0))

    tv = inside(tv)
    ra = np.maximum(np.maximum(np.abs(c0), np.abs(c0 + c1 + c2)), np.abs(c0 + (c1 + c2 * tv) * tv))
    rv = np.maximum(np.abs(m0) * np.sqrt(x0), np.abs(m1) * np.sqrt(x1))
    for t in (inside(r1), inside(r2)):
        rv = np.maximum(rv, speed(t))
    for p in probes:
        rv = np.maximum(rv, speed(p))
    return rv, ra


def _peak_blocks(s: FloatArray, q: FloatArray, m0: FloatArray, m1: FloatArray, x: FloatArray, u: FloatArray,
                 probes: tuple[float, ...] = ()) -> Iterator[tuple[slice, FloatArray, FloatArray]]:
    for c0 in range(0, len(s) - 1, _CHUNK):
        c1 = min(len(s) - 1, c0 + _CHUNK)
        h = (s[c0 + 1:c1 + 1] - s[c0:c1])[:, None]
        rv, ra = _peaks(h, q[c0:c1], q[c0 + 1:c1 + 1], m0[c0:c1], m1[c0:c1], x[c0:c1, None],
                        x[c0 + 1:c1 + 1, None], u[c0:c1, None], probes)
        yield slice(c0, c1), rv, ra


def _peak_max(rows: Rows, tp: TimeParameterisation) -> tuple[FloatArray, FloatArray]:
    """Per interval, the largest of :func:`interval_peaks` over the joints: (n-1,) each."""
    m = len(rows.s) - 1
    rv_out, ra_out = np.empty(m), np.empty(m)
    for sl, rv, ra in _peak_blocks(rows.s, rows.q, rows.m0, rows.m1, tp.x, tp.u):
        rv_out[sl] = (rv / rows.V).max(axis=1)
        ra_out[sl] = (ra / rows.A).max(axis=1)
    return rv_out, ra_out


def interval_peaks(s: FloatArray, q: FloatArray, m0: FloatArray, m1: FloatArray, tp: TimeParameterisation,
                   V: FloatArray, A: FloatArray, probes: tuple[float, ...] = ()) -> tuple[FloatArray, FloatArray]:
    """Largest |qdot|/vmax and |qddot|/amax (each (n-1, D)) on every interval, exactly. In the fraction tau
    of the interval in s the Hermite piece has H' = m0 + B tau + C tau^2 and h H'' = B + 2 C tau, and
    x = sdot^2 = x0 + 2 u h tau, so qddot = H'' x + H' u = c0 + c1 tau + c2 tau^2 with c0 = B x0 / h + u m0,
    c1 = 2 C x0 / h + 3 u B, c2 = 5 u C: a quadratic, largest at an end or at its vertex. The velocity
    qdot = H' sqrt(x) has its interior extrema where qddot = 0 (d qdot^2 / d tau = 2 h H' qddot): at the
    ends or the roots of that quadratic. ``probes``: fractions evaluated as well (a cross-check)."""
    s, q = np.asarray(s, dtype=float), np.asarray(q, dtype=float)
    rv_out, ra_out = np.empty((len(s) - 1, q.shape[1])), np.empty((len(s) - 1, q.shape[1]))
    for sl, rv, ra in _peak_blocks(s, q, m0, m1, tp.x, tp.u, probes):
        rv_out[sl] = rv / V
        ra_out[sl] = ra / A
    return rv_out, ra_out


_CHUNK = 1024                             # intervals per block of the vectorised row and peak computations


class Rows:
    """Per-interval constraint data of one joint path under per-joint limits (scaled per interval by sv,
    sa), independent of caps and stops: gamma, beta (n-1, 2D), lim0, lim1, static, two_h (n-1,); the
    backward pass's lines p, r (n-1, 2D) follow from gamma, beta and two_h and are made per block
    (:meth:`pr`), not kept (96 B per node less)."""

    def __init__(self, s: npt.ArrayLike, q: npt.ArrayLike, m0: FloatArray, m1: FloatArray,
                 max_velocity: npt.ArrayLike, max_accel: npt.ArrayLike) -> None:
        self.s = np.asarray(s, dtype=float)
        self.q = np.asarray(q, dtype=float)
        self.m0, self.m1 = np.asarray(m0, dtype=float), np.asarray(m1, dtype=float)
        self.V = np.asarray(max_velocity, dtype=float)
        self.A = np.asarray(max_accel, dtype=float)
        h = np.diff(self.s)
        if np.any(h <= 0):
            raise ValueError("topp: path parameter s must be strictly increasing")
        m, C = len(h), 2 * self.q.shape[1]
        self.two_h = 2.0 * h
        self.sv, self.sa = np.ones(m), np.ones(m)
        self.gamma, self.beta = np.empty((m, C)), np.empty((m, C))
        self.lim0, self.lim1, self.static = np.empty(m), np.empty(m), np.empty(m)
        for c0 in range(0, m, _CHUNK):
            self.fill(np.arange(c0, min(m, c0 + _CHUNK)))

    def fill(self, ix: IntArray) -> None:
        """(Re)compute the rows of intervals ix (sorted) from the path and sv, sa."""
        q, m0, m1 = self.q, self.m0[ix], self.m1[ix]
        two_h = self.two_h[ix]
        h = (0.5 * two_h)[:, None]
        dq = q[ix + 1] - q[ix]
        # H''(0) and H''(1) of the cubic Hermite with tangents m0 (left), m1 (right), per unit s
        d2_0 = (6.0 * dq / h - 4.0 * m0 - 2.0 * m1) / h
        d2_1 = (-6.0 * dq / h + 2.0 * m0 + 4.0 * m1) / h
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            Vi = self.V[None, :] * self.sv[ix, None]
            self.lim0[ix] = np.min((Vi / np.abs(m0)) ** 2, axis=1)   # node i from the interval on its right
            self.lim1[ix] = np.min((Vi / np.abs(m1)) ** 2, axis=1)   # node i+1 from the interval on its left
            # constraint rows e u + f x in [-A, A]: the joint accelerations at both interval ends
            e = np.concatenate([m0, m1 + two_h[:, None] * d2_1], axis=1)
            f = np.concatenate([d2_0, d2_1], axis=1)
            Ar = np.concatenate([self.A, self.A])[None, :] * self.sa[ix, None]
            ae = np.abs(e)
            moving = ae > 1e-12
            inv_ae = np.where(moving, 1.0 / ae, 0.0)
            beta = -f * np.sign(e) * inv_ae                   # lo = -gamma + beta x, hi = gamma + beta x
            gamma = np.where(moving, Ar * inv_ae, _BIG)
            # pure x bounds from rows with e ~ 0: |f| x <= A
            if moving.all():
                st = np.full(len(ix), np.inf)
            else:
                st = np.where(~moving & (np.abs(f) > 0), Ar / np.abs(f), np.inf).min(axis=1)
            # lo_c(x) <= hi_d(x) for all row pairs c < d: |beta_c - beta_d| x <= gamma_c + gamma_d
            for c, d in zip(*_PAIRS[e.shape[1]]):
                st = np.minimum(st, (gamma[:, c] + gamma[:, d]) / np.abs(beta[:, c] - beta[:, d]))
            # hi_d(x) >= -x / (2h) (x_{i+1} >= 0 reachable): (beta_d + 1/(2h)) x >= -gamma_d
            c2 = beta + (1.0 / two_h)[:, None]
            neg = c2 < 0
            st = np.minimum(st, np.where(neg, gamma / np.where(neg, -c2, 1.0), np.inf).min(axis=1))
        self.gamma[ix], self.beta[ix], self.static[ix] = gamma, beta, st

    def pr(self, c0: int, c1: int) -> tuple[FloatArray, FloatArray]:
        """The backward pass's lines of intervals [c0, c1): lo_c(x) <= (K - x)/(2h), i.e.
        (beta_c + 1/(2h)) x <= K/(2h) + gamma_c, so x <= p K + r (rows with beta_c + 1/(2h) <= 0: no bound)."""
        two_h, gamma = self.two_h[c0:c1], self.gamma[c0:c1]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            c2 = self.beta[c0:c1] + (1.0 / two_h)[:, None]
            pos = c2 > 0
            inv_c2 = np.where(pos, 1.0 / c2, 0.0)
            P: FloatArray = inv_c2 / two_h[:, None]
            R: FloatArray = np.where(pos, gamma * inv_c2, _BIG)
        return P, R

    @property
    def p(self) -> FloatArray:
        """p of every interval (n-1, 2D) (see :meth:`pr`; made on each access)."""
        return self.pr(0, len(self.two_h))[0]

    @property
    def r(self) -> FloatArray:
        """r of every interval (n-1, 2D) (see :meth:`pr`; made on each access)."""
        return self.pr(0, len(self.two_h))[1]

    def node_bounds(self, stop: npt.ArrayLike | None, x_cap: npt.ArrayLike | None) -> FloatArray:
        """S (n,): the static sdot^2 bound of every node (velocity rows, caps, stops, the interval rows)."""
        n = len(self.s)
        S = np.empty(n)
        S[:-1] = self.lim0
        np.minimum(S[1:-1], self.lim1[:-1], out=S[1:-1])
        S[-1] = self.lim1[-1]
        if x_cap is not None:
            np.minimum(S, np.asarray(x_cap, dtype=float), out=S)
        S[0] = S[-1] = 0.0
        if stop is not None:
            S[np.asarray(stop, dtype=bool)] = 0.0
        np.minimum(S[:-1], self.static, out=S[:-1])
        np.clip(S[:-1], 0.0, _BIG, out=S[:-1])                # x = 0 is always admissible
        return S


class Solver:
    """The reachability solve of one path (:class:`Rows`) for caps and stops that change between solves:
    after the first, only the windows where bounds or rows changed are recomputed (backward below a change
    until K meets the previous K, forward above it until x does; a window that has not met it yet is
    continued from where it stopped): a full solve's result, bit for bit."""

    def __init__(self, rows: Rows) -> None:
        self.rows = rows
        self.last: tuple[FloatArray, FloatArray, FloatArray] | None = None     # S, K, x of the previous solve
        self.dirty: set[int] = set()                  # intervals refilled since that solve

    def rescale(self, sv: FloatArray, sa: FloatArray) -> None:
        """Set the per-interval limit scales; only the intervals whose scale changes are recomputed."""
        rw = self.rows
        ix = np.flatnonzero((sv != rw.sv) | (sa != rw.sa))
        if len(ix):
            rw.sv[ix], rw.sa[ix] = sv[ix], sa[ix]
            rw.fill(ix)
            self.dirty.update(ix.tolist())

    def solve(self, stop: npt.ArrayLike | None, x_cap: npt.ArrayLike | None) -> TimeParameterisation:
        rw = self.rows
        S = rw.node_bounds(stop, x_cap)
        if self.last is None:
            K = _backward(S, rw)
            x = _forward(K, rw.gamma, rw.beta, rw.two_h)
        else:
            S0, K0, x0 = self.last
            rows_ch = np.array(sorted(self.dirty), dtype=np.int64)
            K = _backward_update(S, rw, K0, np.union1d(np.flatnonzero(S != S0), rows_ch))
            x = _forward_update(K, rw.gamma, rw.beta, rw.two_h, x0,
                                np.union1d(np.flatnonzero(K != K0), rows_ch + 1))
        self.dirty.clear()
        self.last = (S, K, x)
        u = np.diff(x) / rw.two_h
        sq = np.sqrt(x)
        denom = sq[:-1] + sq[1:]
        with np.errstate(divide="ignore"):
            dt = np.where(denom > 0, rw.two_h / np.where(denom > 0, denom, 1.0), np.inf)
        if not np.all(np.isfinite(dt)):
            raise ValueError("topp: the path cannot be traversed (zero admissible speed on an interval): "
                             "a corner without a stop, or a degenerate path")
        return TimeParameterisation(x.copy(), u, dt, np.concatenate([[0.0], np.cumsum(dt)]))


def _cluster_ends(ch: IntArray, gap: int = 64) -> tuple[IntArray, IntArray]:
    """For each change ch[j] (sorted), the first and the last change of its cluster (changes <= gap apart)."""
    m = len(ch)
    brk = np.diff(ch) > gap
    first = np.maximum.accumulate(np.where(np.concatenate([[True], brk]), np.arange(m), 0))
    last = np.minimum.accumulate(np.where(np.concatenate([brk, [True]]), np.arange(m), m)[::-1])[::-1]
    return ch[first], ch[last]


def _backward_update(S: FloatArray, rows: Rows, K0: FloatArray, ch: IntArray) -> FloatArray:
    """K of :func:`_backward` for S, given K0 of a solve that differed only at the nodes ch (sorted)."""
    K = K0.copy()
    n = len(S)
    if len(ch) and ch[-1] == n - 1:
        K[-1] = S[-1]
    first, _ = _cluster_ends(ch)
    j = len(ch) - 1
    while j >= 0:
        b = min(int(ch[j]), n - 2)
        span = b - int(first[j]) + 64
        top = b                                       # K above top is final
        while True:                                   # windows [b - span, b], then 4x as far, continued
            lo = max(0, b - span)
            sub = S[lo:top + 2].copy()
            sub[-1] = K[top + 1]                      # final above the window
            K[lo:top + 1] = _backward(sub, rows, lo)[:-1]
            if lo == 0 or K[lo] == K0[lo]:
                break                                 # K meets the previous solve: the same below lo
            top = lo - 1
            span *= 4
        j = int(np.searchsorted(ch, lo, side="left")) - 1     # the next change below the window
    return K


def _forward_update(K: FloatArray, G: FloatArray, B: FloatArray, two_h: FloatArray, x0: FloatArray,
                    ch: IntArray) -> FloatArray:
    """x of :func:`_forward` for K, given x0 of a solve whose x_i could differ only at the nodes ch (sorted):
    where K_i or the rows of interval i - 1 changed."""
    x = x0.copy()
    n = len(K)
    ch = ch[ch >= 1]                                  # x_0 = 0 whatever changed
    _, last = _cluster_ends(ch)
    j = 0
    while j < len(ch):
        a = int(ch[j]) - 1                            # x_a is final
        span = int(last[j]) - a + 64
        bottom = a                                    # x up to bottom is final
        while True:                                   # windows [a, a + span], then 4x as far, continued
            hi = min(n - 1, a + span)
            x[bottom:hi + 1] = _forward(K[bottom:hi + 1], G[bottom:hi], B[bottom:hi], two_h[bottom:hi],
                                        x_start=float(x[bottom]))
            if hi == n - 1 or x[hi] == x0[hi]:
                break                                 # x meets the previous solve: the same above hi
            bottom = hi
            span *= 4
        j = int(np.searchsorted(ch, hi, side="right"))        # the next change above the window
    return x


def _envelope(G: FloatArray, B: FloatArray, x: FloatArray) -> tuple[FloatArray, IntArray]:
    """min_c (G[i, c] + B[i, c] x[i]) (m,), and the row c lowest at both 0 and x[i] (on all of [0, x[i]]), or -1."""
    out = np.empty(len(x))
    line = np.empty(len(x), dtype=np.int64)
    with np.errstate(invalid="ignore", over="ignore"):
        for c0 in range(0, len(x), _CHUNK):
            c1 = c0 + _CHUNK
            v = G[c0:c1] + B[c0:c1] * x[c0:c1, None]
            a1 = v.argmin(axis=1)
            out[c0:c1] = v[np.arange(len(a1)), a1]
            line[c0:c1] = np.where(G[c0:c1].argmin(axis=1) == a1, a1, -1)
    return out, line


def _rows_list(G: FloatArray, B: FloatArray, line: IntArray, c0: int, c1: int) -> tuple[list[Any], ...]:
    """Rows [c0, c1) as Python floats: each row's single line, or -1 - (its index in the lists of all lines)."""
    ln = line[c0:c1]
    r = np.arange(c1 - c0)
    k = np.maximum(ln, 0)
    multi = np.flatnonzero(ln < 0)
    ln = ln.copy()
    ln[multi] = -1 - np.arange(len(multi))
    return (ln.tolist(), G[c0:c1][r, k].tolist(), B[c0:c1][r, k].tolist(), G[c0 + multi].tolist(),
            B[c0 + multi].tolist())


def _envelope_pr(rows: Rows, lo: int, x: FloatArray) -> tuple[FloatArray, IntArray]:
    """:func:`_envelope` of the lines (r, p) of intervals lo, lo + 1, ... at x, made block by block."""
    out = np.empty(len(x))
    line = np.empty(len(x), dtype=np.int64)
    for c0 in range(0, len(x), _CHUNK):
        c1 = min(len(x), c0 + _CHUNK)
        P, R = rows.pr(lo + c0, lo + c1)
        out[c0:c1], line[c0:c1] = _envelope(R, P, x[c0:c1])
    return out, line


def _backward(S: FloatArray, rows: Rows, lo: int = 0) -> FloatArray:
    """Controllable sdot^2 bounds of nodes lo ... lo + len(S) - 1 (P, R: :meth:`Rows.pr` of their intervals):
    K_{n-1} = S_{n-1}, K_i = max(0, min(S_i, min_c P[i,c] K_{i+1} + R[i,c])).
    Vectorised where K stays on S (K_{i+1} = S_{i+1} and its step bound >= S_i); Python floats in the
    deceleration ramps, 512 rows at a time, one line where one is the lowest on all of [0, S_{i+1}]."""
    n = len(S)
    top, line = _envelope_pr(rows, lo, S[1:])
    off = np.flatnonzero(~(top >= S[:-1]))                    # not staying on S at node i
    K = S.copy()
    none: list[Any] = []
    L = P1 = R1 = Pl = Rl = Sl = none
    c0 = n                                                    # rows [c0, c0 + len) are in the lists
    i = n - 2
    while i >= 0:
        t = int(np.searchsorted(off, i, side="right")) - 1   # the last node <= i that leaves S
        if t < 0:
            break
        i = int(off[t])
        k = float(K[i + 1])
        while i >= 0:                                         # off the curve: sequential
            if i < c0:
                c0 = max(0, i - 511)
                P, R = rows.pr(lo + c0, lo + i + 1)
                L, R1, P1, Rl, Pl = _rows_list(R, P, line[c0:i + 1], 0, i + 1 - c0)
                Sl = S[c0:i + 1].tolist()
            j = i - c0
            si = Sl[j]
            if L[j] >= 0:
                b = P1[j] * k + R1[j]
                if b > si:
                    b = si
            else:
                b = si
                for pc, rc in zip(Pl[-1 - L[j]], Rl[-1 - L[j]]):
                    v = pc * k + rc
                    if v < b:
                        b = v
            if b >= si:
                break                                         # back on S at node i
            k = b if b > 0.0 else 0.0
            K[i] = k
            i -= 1
        i -= 1
    return K


def _forward(K: FloatArray, G: FloatArray, B: FloatArray, two_h: FloatArray,
             x_start: float | None = None) -> FloatArray:
    """Greedy forward pass: x_{i+1} = min(K_{i+1}, x_i + 2h_i min_c(G[i,c] + B[i,c] x_i)), x_0 = 0 (or
    x_start), in [0, K]. Vectorised where x rides on K; Python floats in the acceleration ramps below K,
    512 rows at a time, one line where one is the lowest on [0, K_i]."""
    n = len(K)
    low, line = _envelope(G, B, K[:-1])
    off = np.flatnonzero(~(K[:-1] + two_h * low >= K[1:]))   # cannot ride on K from node i
    x = K.copy()
    xi = (0.0 if K[0] > 0.0 else float(K[0])) if x_start is None else x_start
    x[0] = 0.0 if x_start is None else x_start
    none: list[Any] = []
    L = G1 = B1 = Gl = Bl = Kl = hl = none
    c0, c1 = 0, 0                                             # rows [c0, c1) are in the lists
    i = 0
    on = xi >= K[0]
    while i < n - 1:
        if on:
            t = int(np.searchsorted(off, i, side="left"))    # the first node >= i that leaves K
            if t >= len(off):
                break
            i = int(off[t])
            xi = float(K[i])
        if i >= c1:
            c0, c1 = i, min(n - 1, i + 512)
            L, G1, B1, Gl, Bl = _rows_list(G, B, line, c0, c1)
            Kl, hl = K[c0 + 1:c1 + 1].tolist(), two_h[c0:c1].tolist()
        j = i - c0
        th = hl[j]
        kn = Kl[j]
        best = (kn - xi) / th
        if L[j] >= 0:
            v = G1[j] + B1[j] * xi
            if v < best:
                best = v
        else:
            for gc, bc in zip(Gl[-1 - L[j]], Bl[-1 - L[j]]):
                v = gc + bc * xi
                if v < best:
                    best = v
        xn = xi + th * best
        if xn < 0.0:
            xn = 0.0
        on = xn >= kn
        if on:
            xn = kn
        x[i + 1] = xn
        xi = xn
        i += 1
    np.minimum(np.maximum(x, 0.0, out=x), K, out=x)
    return x


def scaled(tp: TimeParameterisation, seg_slices: list[tuple[int, int]],
           factors: list[float]) -> TimeParameterisation:
    """Uniform time scaling of stop-to-stop pieces: x/f^2, u/f^2, dt*f."""
    x, u, dt = tp.x.copy(), tp.u.copy(), tp.dt.copy()
    for (a, b), f in zip(seg_slices, factors):
        if f != 1.0:
            x[a:b + 1] /= f * f
            u[a:b] /= f * f
            dt[a:b] *= f
    return TimeParameterisation(x, u, dt, np.concatenate([[0.0], np.cumsum(dt)]))


def timed_path(s: FloatArray, q: FloatArray, m0: FloatArray, m1: FloatArray, tp: TimeParameterisation,
               dwell_at: dict[int, float]) -> TimedPath:
    """The exact continuous trajectory of the timed path (holds ``dwell_at`` {node: seconds})."""
    return TimedPath(np.asarray(s, float), np.asarray(q, float), m0, m1, tp.x, tp.u, tp.node_times,
                     tuple(sorted((int(w), float(d)) for w, d in dwell_at.items())))


def resample(s: FloatArray, q: FloatArray, m0: FloatArray, m1: FloatArray, tp: TimeParameterisation,
             dwell_at: dict[int, float], sample_dt: float) -> tuple[FloatArray, FloatArray, FloatArray,
                                                                    FloatArray, FloatArray]:
    """Uniform time grid output: (times, joints, velocities, accelerations, node_times_with_dwell), the exact
    trajectory (:meth:`TimedPath.evaluate`) at times spaced <= sample_dt."""
    path = timed_path(s, q, m0, m1, tp, dwell_at)
    T = path.duration
    M = max(2, int(math.ceil(T / sample_dt - 1e-9)) + 1) if T > 0 else 1
    times = np.linspace(0.0, T, M)
    pos, vel, acc = path.evaluate(times)
    pos[-1] = q[-1]
    vel[0] = vel[-1] = 0.0
    return times, pos, vel, acc, path.node_times_with_dwell


#: a requested segment time counts as met within this relative tolerance (smooth mode's final accuracy)
MET_RTOL = 1e-4
