"""The output grid of a plan, produced on demand: :class:`SampleGrid` evaluates the exact timed path
(:class:`~gimbalctl.planning.types.TimedPath`) on the uniform grid block by block, so a plan holds its
timing knots, not its samples; a block is bit for bit the slice of the full arrays (``Trajectory.times``,
``joints``, ... materialise them once when asked). :func:`verify` streams the grid once for the limit
check (sample peaks) and the lock margins; :func:`grid_lock_report` is ``lock.analyse`` of the grid
without its arrays. Quaternions scalar-first (w, x, y, z); joints [pan, tilt, roll] rad. docs/planning.md.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from gimbalctl import lock as _lock
from gimbalctl.kinematics import GimbalKinematics
from gimbalctl.planning.types import FloatArray, SampleBlock, TimedPath

__all__ = ["SampleGrid", "SampleBlock", "BLOCK", "grid_size", "verify", "grid_lock_report", "first_time_near_min",
           "SortedTimes"]

#: samples per block (a multiple of TimedPath.evaluate's own block: the same evaluation as one full call)
BLOCK = 65536


def grid_size(duration: float, sample_dt: float) -> int:
    """Samples of the uniform grid of a trajectory of ``duration`` s spaced <= sample_dt (both ends in)."""
    return max(2, int(math.ceil(duration / sample_dt - 1e-9)) + 1) if duration > 0 else 1


class SampleGrid:
    """The uniform grid of M samples over [0, duration] of ``timed`` (times np.linspace(0, duration, M),
    exactly), evaluated on demand; quats = kinematics.forward(joints) (NaN without kinematics)."""

    def __init__(self, timed: TimedPath, count: int, kinematics: Any = None) -> None:
        self.timed = timed
        self.count = int(count)
        self.duration = float(timed.duration) if self.count > 1 else 0.0
        self.kinematics = kinematics
        self._step = self.duration / (self.count - 1) if self.count > 1 else 0.0

    def times(self, c0: int = 0, c1: int | None = None) -> FloatArray:
        """times[c0:c1]: the values of np.linspace(0, duration, count) (i * step, the last one = duration)."""
        c1 = self.count if c1 is None else min(int(c1), self.count)
        c0 = max(0, min(int(c0), c1))
        if self.count == 1:
            return np.zeros(c1 - c0)
        t: FloatArray = np.arange(c0, c1, dtype=float) * self._step
        if c1 == self.count and c1 > c0:
            t[-1] = self.duration
        return t

    def index(self, t: float) -> int:
        """searchsorted(times, t, side="right") - 1 without the full array."""
        if not t >= 0.0:
            return -1
        if self.count == 1:
            return 0
        i0 = int(min(t / self._step, self.count)) if self._step > 0 else 0
        lo = max(0, i0 - 2)
        w = self.times(lo, i0 + 3)
        return lo + int(np.searchsorted(w, t, side="right")) - 1

    def search(self, t: float, side: str) -> int:
        """searchsorted(times, t, side) without the full array."""
        i = self.index(t) + 1                                # side "right"
        if side == "left" and i > 0 and self.times(i - 1, i)[0] == t:
            i -= 1
        return i

    def block(self, c0: int, c1: int, quats: bool = True) -> SampleBlock:
        """Samples [c0, c1) (any range; see :class:`SampleBlock`)."""
        t = self.times(c0, c1)
        c0 = max(0, min(int(c0), self.count))
        pos, vel, acc = self.timed.evaluate(t)
        last = self.count - 1
        if len(t) and c0 + len(t) - 1 == last:
            pos[-1] = self.timed.q[-1]
            vel[-1] = 0.0
        if len(t) and c0 == 0:
            vel[0] = 0.0
        q = None
        if quats:
            if self.kinematics is None:
                q = np.full((len(t), 4), np.nan)
            else:
                q = np.asarray(self.kinematics.forward(pos), dtype=float).reshape(-1, 4)
        return SampleBlock(c0, t, pos, vel, acc, q)

    def blocks(self, size: int = BLOCK, quats: bool = True) -> Iterator[SampleBlock]:
        """Every sample, in blocks of ``size`` (aligned at multiples of it)."""
        for c0 in range(0, self.count, size):
            yield self.block(c0, c0 + size, quats)

    def arrays(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """(times, quats, joints, joint_velocities, joint_accelerations), all of them (the full arrays)."""
        M = self.count
        T, P, Vl, Ac, Q = np.empty(M), np.empty((M, 3)), np.empty((M, 3)), np.empty((M, 3)), np.empty((M, 4))
        for b in self.blocks():
            sl = slice(b.start, b.start + len(b.times))
            T[sl], P[sl], Vl[sl], Ac[sl] = b.times, b.joints, b.joint_velocities, b.joint_accelerations
            assert b.quats is not None
            Q[sl] = b.quats
        return T, Q, P, Vl, Ac


def verify(grid: SampleGrid, margins: bool) -> tuple[FloatArray, FloatArray, FloatArray | None]:
    """One pass over the grid: the peak |qdot| and |qddot| (3,) over the samples and, with ``margins``,
    the lock margin of every sample (M,) rad (``GimbalKinematics.lock_margin``)."""
    pv, pa = np.zeros(3), np.zeros(3)
    m = np.empty(grid.count) if margins else None
    for b in grid.blocks(quats=False):
        v, a = b.joint_velocities, b.joint_accelerations
        pv = np.maximum(pv, np.maximum(v.max(axis=0), -v.min(axis=0)))
        pa = np.maximum(pa, np.maximum(a.max(axis=0), -a.min(axis=0)))
        if m is not None:
            m[b.start:b.start + len(b.times)] = GimbalKinematics.lock_margin(b.joints)
    return pv + 0.0, pa + 0.0, m          # + 0.0: a joint at rest peaks at 0.0, not max(0.0, -0.0) = -0.0


def grid_lock_report(grid: SampleGrid, m: FloatArray, threshold_rad: float,
                     dense: tuple[FloatArray, FloatArray] | None,
                     dense_windows: tuple[_lock.LockWindow, ...] = ()) -> _lock.LockReport:
    """``lock.analyse`` of the grid from its margins m (M,) (the windows' joint rates evaluated where they
    are), merged with the dense path nodes (node times, margins) as the planner does: the minimum over both
    sample sets at the first time either comes within MIN_MARGIN_TOL_RAD of it; the dense windows when
    there are at least as many."""
    inside = m < threshold_rad
    windows = []
    t_of = grid.times
    if inside.any():                          # the runs of inside (as lock.analyse finds them, no int copies)
        change = np.flatnonzero(inside[1:] != inside[:-1]) + 1
        starts = change[inside[change]]
        ends = change[~inside[change]] - 1
        if inside[0]:
            starts = np.concatenate([[0], starts])
        if inside[-1]:
            ends = np.concatenate([ends, [len(inside) - 1]])
        for a, b in zip(starts.tolist(), ends.tolist()):
            lo_i, hi_i = max(a - 1, 0), min(b + 2, len(m))
            t = t_of(lo_i, hi_i)
            ta = t[a - lo_i]
            if a > 0 and m[a - 1] != m[a]:
                ta = t[0] + (t[1] - t[0]) * (m[a - 1] - threshold_rad) / (m[a - 1] - m[a])
            tb = t[b - lo_i]
            if b + 1 < len(m) and m[b + 1] != m[b]:
                tb = t[b - lo_i] + (t[b - lo_i + 1] - t[b - lo_i]) * (threshold_rad - m[b]) / (m[b + 1] - m[b])
            v = np.abs(grid.block(lo_i, hi_i, quats=False).joint_velocities)
            windows.append(_lock.LockWindow(float(ta), float(tb), float(m[a:b + 1].min()), v.max(axis=0)))
    win = tuple(windows)
    node_t, node_m = dense if dense is not None else (np.zeros(0), np.zeros(0))
    lo, t_lo = first_time_near_min(grid, m, node_t, node_m)
    if dense is not None and dense_windows and len(dense_windows) >= len(win):
        win = dense_windows
    return _lock.LockReport(min_margin_rad=lo, min_margin_time_s=t_lo, windows=win, threshold_rad=threshold_rad)


class SortedTimes:
    """Sorted times (an array) as :func:`first_time_near_min` reads them (a SampleGrid reads the same way)."""

    def __init__(self, t: FloatArray) -> None:
        self.t = t
        self.count = len(t)

    def times(self, c0: int, c1: int) -> FloatArray:
        return self.t[c0:c1]

    def search(self, t: float, side: str) -> int:
        return int(np.searchsorted(self.t, t, side=side))  # type: ignore[call-overload]


def first_time_near_min(grid: Any, mg: FloatArray, tn: FloatArray, mn: FloatArray,
                        tol: float = _lock.MIN_MARGIN_TOL_RAD) -> tuple[float, float]:
    """``lock.first_time_near_min`` of the grid's samples (times ``grid.times``, margins mg) and the nodes
    (sorted times tn, margins mn) together, without merging them: the same result (the merged order puts a
    grid sample before a node at the same time, as the stable sort of [grid, nodes] does)."""
    thr_lo = min(float(mg.min()) if len(mg) else math.inf, float(mn.min()) if len(mn) else math.inf)
    thr = thr_lo + tol
    M, N = len(mg), len(mn)

    def t_g(i: int) -> float:
        return float(grid.times(i, i + 1)[0])

    def first(mask_src: FloatArray, start: int, near: bool) -> int:   # first index >= start (not) near
        sel = np.flatnonzero((mask_src[start:] <= thr) == near)
        return start + int(sel[0]) if len(sel) else len(mask_src)

    ga, na = first(mg, 0, True), first(mn, 0, True)
    if na == N or (ga < M and t_g(ga) <= float(tn[na])):             # the run starts at grid sample ga
        gi0, ni0 = ga, grid_search_left(tn, t_g(ga))
    else:                                                              # ... at node na
        gi0, ni0 = grid.search(float(tn[na]), "right"), na
    gb, nb = first(mg, gi0, False), first(mn, ni0, False)              # the first samples after it not near
    if gb < M and (nb == N or t_g(gb) <= float(tn[nb])):
        gend, nend = gb, grid_search_left(tn, t_g(gb))
    elif nb < N:
        gend, nend = grid.search(float(tn[nb]), "right"), nb
    else:
        gend, nend = M, N
    low = min(float(mg[gi0:gend].min()) if gend > gi0 else math.inf,
              float(mn[ni0:nend].min()) if nend > ni0 else math.inf)
    ig = gi0 + int(np.argmax(mg[gi0:gend] == low)) if gend > gi0 and mg[gi0:gend].min() == low else -1
    jn = ni0 + int(np.argmax(mn[ni0:nend] == low)) if nend > ni0 and mn[ni0:nend].min() == low else -1
    if ig >= 0 and (jn < 0 or t_g(ig) <= float(tn[jn])):
        return thr_lo, t_g(ig)
    return thr_lo, float(tn[jn])


def grid_search_left(t: FloatArray, value: float) -> int:
    """searchsorted(t, value, side="left") of sorted node times."""
    return int(np.searchsorted(t, value, side="left"))
