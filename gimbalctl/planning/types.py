"""Value types of the planner: waypoints, limits, the planned trajectory and its frozen report.

Quaternions are scalar-first (w, x, y, z), unit; joints ``(..., 3)`` = [pan, tilt, roll] rad; times s.
Messages count waypoints from 1, as the trajectory files do; segment k goes from waypoint k to k + 1.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from gimbalctl.errors import GimbalLockWarning
from gimbalctl.lock import LockReport
from gimbalctl.rotation import slerp

__all__ = ["Waypoint", "SegmentReport", "Bridge", "PlanReport", "Trajectory", "SampleBlock", "TimedPath", "PlanWarning",
           "FloatArray",
           "MAX_TRAJECTORY_S", "LIMIT_RTOL", "BRIDGE_WARN_DEG", "BRIDGE_NEGLIGIBLE_DEG", "MoveWaypoints",
           "check_limits", "check_waypoint_times", "check_time", "wp_name", "wp_ref", "seg_name"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

#: Relative tolerance on the output limit check (velocity and acceleration of every output sample).
LIMIT_RTOL = 1e-6
#: A joint-space bridge deviating more than this (deg) from the requested path is announced with a
#: :class:`PlanWarning` naming the segment; smaller ones are only in the report.
BRIDGE_WARN_DEG = 10.0
#: A bridge deviating less than this (deg) from the requested orientation path is not called a deviation
#: in its note: 0.1 deg is the accuracy of the deviation measurement (jointpath._line_deviation) and about one
#: servo tick (360 / 4096 = 0.088 deg), so a smaller value is no deviation the gimbal could show. Typical: an
#: IK branch switch at the pole (pan and roll turned half a turn each, at rest, pointing the same way).
BRIDGE_NEGLIGIBLE_DEG = 0.1
#: Longest trajectory (s) the planner accepts: waypoint times, durations and the planned total (24 h).
MAX_TRAJECTORY_S = 24 * 3600.0


class PlanWarning(UserWarning):
    """A plan leaves the requested orientation path by more than BRIDGE_WARN_DEG (a joint-space bridge)."""


def check_time(value: object, what: str, *, positive: bool) -> float:
    """A time/duration: a real finite number of seconds in [0, MAX_TRAJECTORY_S] (> 0 if positive)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{what} = {value!r}: expected a number of seconds")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{what} = {value!r}: must be finite")
    if positive and not v > 0:
        raise ValueError(f"{what} = {value!r}: must be > 0")
    if v < 0:
        raise ValueError(f"{what} = {value!r}: must be >= 0")
    if v > MAX_TRAJECTORY_S:
        raise ValueError(f"{what} = {value!r}: must be <= MAX_TRAJECTORY_S = {MAX_TRAJECTORY_S:g} s (24 h)")
    return v


class MoveWaypoints(list):  # type: ignore[type-arg]  # list[Waypoint]
    """The [start, target] of a single move (:func:`~gimbalctl.planning.plan_move`, ``gimbalctl goto``): the
    planner's messages call them "the start" and "the target" and the one segment "the move", not
    waypoint and segment numbers (:func:`wp_ref`, :func:`seg_name`)."""


def wp_name(wps: Sequence[Waypoint], i: int) -> str:
    """'3' or "3 ('label')": waypoint index i (from 0) counted from 1, as the files and users count."""
    lab = wps[i].label if i < len(wps) else ""
    return f"{i + 1} ({lab!r})" if lab else f"{i + 1}"


def wp_ref(wps: Sequence[Waypoint], i: int) -> str:
    """"waypoint 3 ('label')", or for a single move (:class:`MoveWaypoints`) "the start" / "the target"."""
    if isinstance(wps, MoveWaypoints):
        return "the start" if i == 0 else "the target"
    return f"waypoint {wp_name(wps, i)}"


def seg_name(wps: Sequence[Waypoint], k: int) -> str:
    """Segment k + 1 (from waypoint k + 1 to k + 2, counted from 1), as Trajectory.segments numbers it; for a
    single move (:class:`MoveWaypoints`) "the move"."""
    if isinstance(wps, MoveWaypoints):
        return "the move"
    return f"segment {k + 1} (waypoint {wp_name(wps, k)} -> {wp_name(wps, k + 1)})"


def check_waypoint_times(wps: Sequence[Waypoint]) -> None:
    """ValueError naming the waypoint (from 1), key and value: t finite, >= 0, increasing past the previous
    waypoint's earliest time; duration finite, > 0, not on the first; nothing beyond MAX_TRAJECTORY_S."""
    earliest: float | None = None
    for i, w in enumerate(wps):
        name = wp_ref(wps, i)
        if w.t is not None and w.duration is not None:
            raise ValueError(f"{name}: both t = {w.t!r} and duration = {w.duration!r}: give at most one")
        if w.t is not None:
            t = check_time(w.t, f"{name}: t", positive=False)
            if earliest is not None and not t > earliest:
                raise ValueError(f"{name}: t = {w.t!r}: times not increasing: the previous waypoint is at "
                                 f"t >= {earliest:g} s")
            earliest = t
        elif w.duration is not None:
            if i == 0:
                raise ValueError(f"{name}: duration = {w.duration!r}: the first waypoint has no previous one; "
                                 f"use t or nothing")
            d = check_time(w.duration, f"{name}: duration", positive=True)
            if earliest is not None:
                earliest += d
                if earliest > MAX_TRAJECTORY_S:
                    raise ValueError(f"{name}: duration = {w.duration!r}: the trajectory would last at least "
                                     f"{earliest:g} s, more than MAX_TRAJECTORY_S = {MAX_TRAJECTORY_S:g} s")
        elif i == 0:
            earliest = 0.0


def check_limits(max_velocity: npt.ArrayLike, max_accel: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """(V, A) as (3,) float arrays [pan, tilt, roll], rad/s and rad/s^2; ValueError unless finite and > 0."""
    V = np.asarray(max_velocity, dtype=float).reshape(-1)
    A = np.asarray(max_accel, dtype=float).reshape(-1)
    if V.shape != (3,) or A.shape != (3,):
        raise ValueError(f"max_velocity and max_accel must have shape (3,) [pan, tilt, roll]; "
                         f"got {V.shape} and {A.shape}")
    if not (np.all(np.isfinite(V)) and np.all(V > 0)):
        raise ValueError(f"max_velocity = {V.tolist()} rad/s: every element must be finite and > 0")
    if not (np.all(np.isfinite(A)) and np.all(A > 0)):
        raise ValueError(f"max_accel = {A.tolist()} rad/s^2: every element must be finite and > 0")
    return V, A


@dataclass
class Waypoint:
    """One waypoint: an orientation ``quat`` (4,) scalar-first (w, x, y, z), unit (normalised on use), or exact
    joint angles ``joints`` (3,) rad [pan, tilt, roll], whole pan turns included: exactly one of the two.

    The planner reaches a joint waypoint at exactly those joints, at rest, by a straight joint-space move
    from the previous waypoint; the orientation segments after it continue from those joints
    (docs/planning.md). t: absolute time (s) from the first waypoint, or duration: seconds after the
    previous waypoint, or neither (as fast as the limits allow). label: free text used in messages.
    """

    quat: npt.ArrayLike | None = None      # as given; a float ndarray (4,) after __post_init__ (or None)
    t: float | None = None
    duration: float | None = None
    label: str = ""
    joints: npt.ArrayLike | None = None    # as given; a float ndarray (3,) after __post_init__ (or None)

    def __post_init__(self) -> None:
        name = f"Waypoint({self.label!r})" if self.label else "Waypoint"
        if self.joints is not None:
            if self.quat is not None:
                raise ValueError(f"{name}: both quat = {self.quat!r} and joints = {self.joints!r}: give exactly "
                                 f"one (an orientation or exact joint angles)")
            try:
                j = np.asarray(self.joints, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"{name}.joints = {self.joints!r}: expected 3 real numbers [pan, tilt, roll] "
                                 f"rad") from None
            if j.shape != (3,) or not np.all(np.isfinite(j)):
                raise ValueError(f"{name}.joints = {self.joints!r}: expected 3 finite angles [pan, tilt, roll] "
                                 f"rad, shape (3,)")
            self.joints = j
            return
        if self.quat is None:
            raise ValueError(f"{name}: expected quat (w, x, y, z) or joints [pan, tilt, roll] rad")
        what = f"{name}.quat"
        try:
            arr = np.asarray(self.quat, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{what} = {self.quat!r}: expected 4 real numbers (w, x, y, z)") from None
        if arr.shape != (4,):
            raise ValueError(f"{what} must be one quaternion, shape (4,) scalar-first (w, x, y, z); "
                             f"got shape {arr.shape}")
        self.quat = arr


@dataclass(frozen=True)
class SegmentReport:
    """Timing of segment ``index`` (from waypoint ``index`` to ``index + 1``, both counted from 1).

    requested_s: what the waypoints ask for, as written: its ``duration``; for an absolute ``t``, t minus
    the previous waypoint's written time (its t, or its t plus durations after it; when the previous
    waypoint has no time at all, the time left after it as planned); None = as fast as possible.
    target_s: what the planner aimed for: requested_s, except for an absolute t: the time left until t
    after the earlier segments as planned (less than requested_s after a stretched segment, the lost time
    made up where it can; <= 0 when already late: as fast as possible). planned_s: measured on the plan.
    stretched: target_s could not be met, the segment takes longer (slerp: exactly its minimum feasible
    time; smooth: planned_s exceeds target_s by more than 0.01 %, and may exceed min_feasible_s where a
    neighbour's requested time slows it). min_feasible_s: the shortest time the planner found for the
    segment at these limits. late_s: for an absolute t, how much later than t the waypoint is reached (0.0:
    on time), else None. joint_space: the segment is the straight joint-space move into a joint waypoint.
    """

    index: int
    requested_s: float | None
    planned_s: float
    stretched: bool
    min_feasible_s: float | None = None
    target_s: float | None = None
    late_s: float | None = None
    joint_space: bool = False


@dataclass(frozen=True)
class Bridge:
    """Where the plan leaves the requested orientation path: a joint-space move in ``segment`` (counted
    from 1; None outside a segment) of ``kind`` "limit" (the path leaves the joint limits), "branch" (the
    limits force an IK branch switch) or "detour" (on_lock = "avoid"), deviating up to ``deviation_rad``."""

    segment: int | None
    kind: Literal["limit", "branch", "detour"]
    deviation_rad: float
    note: str


@dataclass(frozen=True)
class PlanReport:
    """Everything the planner found, by value: the lock report (None for a joint move planned without
    kinematics), the notes in order, the bridges and the per-segment timing."""

    lock: LockReport | None
    notes: tuple[str, ...] = ()
    bridges: tuple[Bridge, ...] = ()
    segments: tuple[SegmentReport, ...] = ()

    @property
    def stretched(self) -> tuple[SegmentReport, ...]:
        """The segments whose requested time could not be met."""
        return tuple(s for s in self.segments if s.stretched)

    def warnings(self) -> list[tuple[type[Warning], str]]:
        """The findings :func:`~gimbalctl.planning.plan` issues as warnings, in order: a
        :class:`~gimbalctl.errors.GimbalLockWarning` near lock, a :class:`PlanWarning` per large bridge
        (not the keyhole detours of "avoid": the lock warning states those)."""
        out: list[tuple[type[Warning], str]] = []
        if self.lock is not None and self.lock.near_lock:
            out.append((GimbalLockWarning, self.lock.warn_message()))
        out += [(PlanWarning, b.note) for b in self.bridges
                if b.kind != "detour" and math.degrees(b.deviation_rad) > BRIDGE_WARN_DEG]
        return out


def _hermite(q0: FloatArray, q1: FloatArray, d0: FloatArray, d1: FloatArray, h: float | FloatArray,
             tau: float | FloatArray, order: int) -> FloatArray:
    """Cubic Hermite piece from q0 to q1 over a parameter interval of length h with end derivatives d0, d1
    (per unit parameter), at tau in [0, 1]: value (order 0), first or second derivative (1, 2) per unit
    parameter. The one Hermite evaluation of the output grid and of Trajectory.sample."""
    t2 = tau * tau
    if order == 0:
        t3 = t2 * tau
        return ((2 * t3 - 3 * t2 + 1) * q0 + (t3 - 2 * t2 + tau) * h * d0 + (-2 * t3 + 3 * t2) * q1
                + (t3 - t2) * h * d1)
    if order == 1:
        return (6 * t2 - 6 * tau) / h * (q0 - q1) + (3 * t2 - 4 * tau + 1) * d0 + (3 * t2 - 2 * tau) * d1
    return (12 * tau - 6) / (h * h) * (q0 - q1) + (6 * tau - 4) / h * d0 + (6 * tau - 2) / h * d1


_EVAL_BLOCK = 32768                      # samples per block of TimedPath.evaluate


@dataclass(frozen=True, eq=False)
class TimedPath:
    """The continuous trajectory behind a plan's output grid: the joint path q(s) (nodes s (n,) strictly
    increasing, joints q (n,3), cubic Hermite tangents dq/ds m0, m1 (n-1,3) at the left and right end of
    each interval) timed by x (n,) = sdot^2 at the nodes and u (n-1,) = sddot on each interval, reached at
    node_times (n,) s; dwell ((node, seconds), ...) holds at rest at those nodes (the output clock then
    runs on while the path time stands still). :meth:`evaluate` is exact (no interpolation between output
    samples): the output grid and :meth:`Trajectory.sample` both come from it."""

    s: FloatArray
    q: FloatArray
    m0: FloatArray
    m1: FloatArray
    x: FloatArray
    u: FloatArray
    node_times: FloatArray
    dwell: tuple[tuple[int, float], ...] = ()

    def at(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """(joints (3,), joint velocities (3,)) at one output-clock time: :meth:`evaluate` of [t_s], bit for
        bit (the same operations in the same order), in scalar arithmetic (a control loop calls it each
        cycle)."""
        t = min(max(float(t_s), 0.0), self.duration)
        last = t >= self.duration
        nt = self.node_times
        n = len(nt)
        if n < 2:
            return np.array(self.q[0], dtype=float), np.zeros(3)
        moving = True
        before = 0.0
        for w, d in self.dwell:                     # holds, in node order
            start = float(nt[w]) + before
            if t < start:
                break
            if t < start + d:
                t, moving = float(nt[w]), False
                break
            before += d
        if moving:
            t = t - before
        t = min(max(t, 0.0), float(nt[-1]))
        i = min(max(int(np.searchsorted(nt, t, side="right")) - 1, 0), n - 2)
        tau_t = t - float(nt[i])
        sd0 = math.sqrt(float(self.x[i]))
        ui = float(self.u[i])
        sdot = max(sd0 + ui * tau_t, 0.0)
        h = float(self.s[i + 1]) - float(self.s[i])
        ds = min(max(sd0 * tau_t + 0.5 * ui * tau_t * tau_t, 0.0), h)
        tau = ds / h
        t2 = tau * tau
        t3 = t2 * tau
        c0, c1, c2, c3 = 2 * t3 - 3 * t2 + 1, (t3 - 2 * t2 + tau) * h, -2 * t3 + 3 * t2, (t3 - t2) * h
        e0, e1, e2 = (6 * t2 - 6 * tau) / h, 3 * t2 - 4 * tau + 1, 3 * t2 - 2 * tau
        end = last or t >= float(nt[-1])
        pos, vel = [], []
        for q0, q1, d0, d1 in zip(self.q[i].tolist(), self.q[i + 1].tolist(), self.m0[i].tolist(),
                                  self.m1[i].tolist()):
            pos.append(c0 * q0 + c1 * d0 + c2 * q1 + c3 * d1)
            vel.append((e0 * (q0 - q1) + e1 * d0 + e2 * d1) * sdot if moving and not end and t > 0.0 else 0.0)
        if end:
            pos = self.q[-1].tolist()
        return np.array(pos), np.array(vel)

    @property
    def node_times_with_dwell(self) -> FloatArray:
        """Output-clock time (n,) s at which each node is reached (its holds before it added)."""
        shift = np.zeros(len(self.node_times))
        for w, d in self.dwell:
            shift[w + 1:] += d
        out: FloatArray = self.node_times + shift
        return out

    @property
    def duration(self) -> float:
        """Total output-clock time (s), holds included."""
        return float(self.node_times[-1]) + sum(d for _, d in self.dwell)

    def _path_time(self, times: FloatArray) -> tuple[FloatArray, BoolArray]:
        """Output-clock times (M,) -> the time on the path's own clock (holds removed), and whether in a hold."""
        if not self.dwell:
            return times, np.zeros(len(times), dtype=bool)
        nodes = np.array([w for w, _ in self.dwell], dtype=np.int64)
        d = np.array([d for _, d in self.dwell])
        before = np.concatenate([[0.0], np.cumsum(d)])          # holds before hold j (and, at j + 1, after)
        start = self.node_times[nodes] + before[:-1]            # output time at which hold j starts
        j = np.searchsorted(start, times, side="right") - 1      # the last hold that started at or before t
        jc = np.maximum(j, 0)
        inside = (j >= 0) & (times < start[jc] + d[jc])
        after = np.where(j >= 0, before[jc + 1], 0.0)           # holds completed by t (outside a hold)
        t_nd = np.where(inside, self.node_times[nodes[jc]], times - after)
        return t_nd, inside

    def evaluate(self, times: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Exact joints, joint velocities and joint accelerations, each (M,3), at output-clock times (M,) s
        (clamped to [0, duration]): the interval i of the path time, s(t) = s_i + sdot_i tau + u_i tau^2 / 2,
        q = H(s), qdot = H'(s) sdot, qddot = H''(s) sdot^2 + H'(s) u_i. At rest in holds and at both ends."""
        t = np.clip(np.asarray(times, dtype=float).reshape(-1), 0.0, self.duration)
        n = len(self.s)
        if n < 2:
            j = np.repeat(self.q[:1], len(t), axis=0)
            return j, np.zeros_like(j), np.zeros_like(j)
        if len(t) > _EVAL_BLOCK:                # in blocks: the temporaries stay small (1e6 samples)
            P, Vl, Ac = (np.empty((len(t), self.q.shape[1])) for _ in range(3))
            for c0 in range(0, len(t), _EVAL_BLOCK):
                c1 = c0 + _EVAL_BLOCK
                P[c0:c1], Vl[c0:c1], Ac[c0:c1] = self.evaluate(t[c0:c1])
            return P, Vl, Ac
        t_nd, in_dwell = self._path_time(t)
        nt = self.node_times
        t_nd = np.clip(t_nd, 0.0, nt[-1])
        i = np.clip(np.searchsorted(nt, t_nd, side="right") - 1, 0, n - 2)
        tau_t = t_nd - nt[i]
        sd0 = np.sqrt(self.x[i])
        ui = self.u[i]
        sdot = np.maximum(sd0 + ui * tau_t, 0.0)
        h = self.s[i + 1] - self.s[i]
        ds = np.clip(sd0 * tau_t + 0.5 * ui * tau_t * tau_t, 0.0, h)
        hh, tt = h[:, None], (ds / h)[:, None]
        q0, q1, a0, a1 = self.q[i], self.q[i + 1], self.m0[i], self.m1[i]
        pos = _hermite(q0, q1, a0, a1, hh, tt, 0)
        d1 = _hermite(q0, q1, a0, a1, hh, tt, 1)
        d2 = _hermite(q0, q1, a0, a1, hh, tt, 2)
        vel = d1 * sdot[:, None]
        acc = d2 * (sdot * sdot)[:, None] + d1 * ui[:, None]
        vel[in_dwell] = 0.0
        acc[in_dwell] = 0.0
        end = (t_nd >= nt[-1]) | (t >= self.duration)            # exact end state
        pos[end] = self.q[-1]
        vel[end | (t_nd <= 0.0)] = 0.0
        return pos, vel, acc


@dataclass(frozen=True)
class SampleBlock:
    """Samples [start, start + len(times)) of a trajectory: times (m,) s, joints, joint_velocities,
    joint_accelerations (m, 3), quats (m, 4) (w, x, y, z) or None when not asked for."""

    start: int
    times: FloatArray
    joints: FloatArray
    joint_velocities: FloatArray
    joint_accelerations: FloatArray
    quats: FloatArray | None = None


_ARRAYS = ("times", "quats", "joints", "joint_velocities", "joint_accelerations")
_MATERIALISE = threading.Lock()           # module-wide (a lock per trajectory would not pickle)


def _field(name: str, doc: str) -> property:
    """A sample array of a Trajectory: materialised when read; a value set replaces it."""
    return property(lambda self: self._array(name), lambda self, v: self._set_array(name, v), doc=doc)


class Trajectory:
    """A planned trajectory on a uniform time grid.

    times (N,) s from 0; quats (N,4) scalar-first (w, x, y, z) = kinematics.forward(joints) (NaN for a
    joint move planned without kinematics); joints (N,3) rad [pan, tilt, roll]; joint_velocities (N,3)
    rad/s; joint_accelerations (N,3) rad/s^2; waypoint_times (M,) s; report: the frozen PlanReport;
    timed: the exact continuous trajectory the grid samples (:class:`TimedPath`; None: :meth:`sample`
    interpolates the grid). Either the five arrays are given, or ``grid`` (an ``output.SampleGrid`` of
    ``timed``, as ``plan`` returns): then :meth:`blocks` produces the samples on demand and the arrays
    are materialised once, when first asked for (``materialised``).
    """

    def __init__(self, times: FloatArray | None = None, quats: FloatArray | None = None,
                 joints: FloatArray | None = None, joint_velocities: FloatArray | None = None,
                 joint_accelerations: FloatArray | None = None, waypoint_times: FloatArray | None = None,
                 report: PlanReport | None = None, max_velocity: FloatArray | None = None,
                 max_accel: FloatArray | None = None, interpolation: str = "slerp", path_nodes: int = 0,
                 timed: TimedPath | None = None, *, grid: Any = None,
                 peaks: tuple[FloatArray, FloatArray] | None = None) -> None:
        given = (times, quats, joints, joint_velocities, joint_accelerations)
        if grid is None and any(a is None for a in given):
            raise TypeError("Trajectory: the five sample arrays, or grid, are required")
        self._arrays: dict[str, FloatArray] | None = (
            None if grid is not None else dict(zip(_ARRAYS, given)))  # type: ignore[arg-type]
        self.grid = grid
        self.waypoint_times = np.zeros(0) if waypoint_times is None else waypoint_times
        self.report = PlanReport(lock=None) if report is None else report
        self.max_velocity, self.max_accel = max_velocity, max_accel
        self.interpolation, self.path_nodes, self.timed = interpolation, path_nodes, timed
        self._peaks = peaks

    def __repr__(self) -> str:
        return (f"Trajectory({len(self)} samples, {self.duration:.6g} s, {self.interpolation}, "
                f"{self.path_nodes} path nodes{'' if self.materialised else ', lazy'})")

    @property
    def materialised(self) -> bool:
        """True when the sample arrays are held (given, or produced by a first access)."""
        return self._arrays is not None

    def _array(self, name: str) -> FloatArray:
        if self._arrays is None:
            with _MATERIALISE:                # two threads asking at once: one builds, both get the same
                if self._arrays is None:
                    self._arrays = dict(zip(_ARRAYS, self.grid.arrays()))
        return self._arrays[name]

    def _set_array(self, name: str, value: FloatArray) -> None:
        self._array(name)
        assert self._arrays is not None
        self._arrays[name] = value

    times = _field("times", "(N,) s")
    quats = _field("quats", "(N, 4) w, x, y, z")
    joints = _field("joints", "(N, 3) rad")
    joint_velocities = _field("joint_velocities", "(N, 3) rad/s")
    joint_accelerations = _field("joint_accelerations", "(N, 3) rad/s^2")

    def blocks(self, size: int = 65536, quats: bool = True) -> Iterator[Any]:
        """The samples in blocks (:class:`SampleBlock`: start, times, joints, joint_velocities,
        joint_accelerations, quats or None), without holding all of them (unless already materialised)."""
        if self._arrays is None:
            yield from self.grid.blocks(size, quats)
            return
        a = self._arrays
        for c0 in range(0, len(a["times"]), size):
            sl = slice(c0, c0 + size)
            yield SampleBlock(c0, a["times"][sl], a["joints"][sl], a["joint_velocities"][sl],
                              a["joint_accelerations"][sl], a["quats"][sl] if quats else None)

    @property
    def duration(self) -> float:
        """Total time (s)."""
        if self._arrays is None:
            return float(self.grid.duration)
        return float(self._arrays["times"][-1])

    @property
    def lock(self) -> LockReport | None:
        """``report.lock``."""
        return self.report.lock

    @property
    def segments(self) -> tuple[SegmentReport, ...]:
        """``report.segments``."""
        return self.report.segments

    def __len__(self) -> int:
        return int(self.grid.count) if self._arrays is None else len(self._arrays["times"])

    def _locate(self, t_s: float) -> tuple[int, float, float]:
        t = min(max(float(t_s), 0.0), self.duration)
        n = len(self)
        if n == 1:
            return 0, 0.0, 1.0
        if self._arrays is None:
            i = self.grid.index(t)
            ti, tj = self.grid.times(min(max(i, 0), n - 2), min(max(i, 0), n - 2) + 2).tolist()
        else:
            i = int(np.searchsorted(self.times, t, side="right")) - 1
        i = min(max(i, 0), n - 2)
        if self._arrays is not None:
            ti, tj = float(self.times[i]), float(self.times[i + 1])
        h = float(tj - ti)
        tau = (t - ti) / h if h > 0 else 0.0
        return i, tau, h

    def sample(self, t_s: float) -> FloatArray:
        """Joints (3,) rad at t_s (clamped to [0, duration]), exact: the planned trajectory itself
        (:meth:`TimedPath.evaluate`), so samples at any rate keep its velocity and acceleration limits.
        Without ``timed``: cubic Hermite between output samples with the stored velocities as tangents (which
        overshoots the acceleration between samples where it switches)."""
        if self.timed is not None:
            return self.timed.at(t_s)[0]
        i, tau, h = self._locate(t_s)
        if len(self.times) == 1:
            return np.array(self.joints[0], dtype=float)
        return np.asarray(_hermite(self.joints[i], self.joints[i + 1], self.joint_velocities[i],
                                   self.joint_velocities[i + 1], h, tau, 0), dtype=float)

    def sample_velocity(self, t_s: float) -> FloatArray:
        """Joint velocities (3,) rad/s at t_s (derivative of :meth:`sample`)."""
        if self.timed is not None:
            return self.timed.at(t_s)[1]
        i, tau, h = self._locate(t_s)
        if len(self.times) == 1:
            return np.zeros(3)
        return np.asarray(_hermite(self.joints[i], self.joints[i + 1], self.joint_velocities[i],
                                   self.joint_velocities[i + 1], h, tau, 1), dtype=float)

    def sample_quat(self, t_s: float) -> FloatArray:
        """Orientation (4,) scalar-first (w, x, y, z) at t_s: slerp between the output samples."""
        i, tau, _ = self._locate(t_s)
        if self._arrays is None:
            q = self.grid.block(i, i + 2).quats
        else:
            q = self.quats[i:i + 2]
        if len(q) == 1:
            return np.array(q[0], dtype=float)
        return np.asarray(slerp(q[0], q[1], np.array(tau), assume_valid=True), dtype=float)

    @property
    def peak_velocity(self) -> FloatArray:
        """Peak |qdot| (3,) rad/s over the output samples."""
        if self._peaks is not None:
            return self._peaks[0]
        return np.abs(self.joint_velocities).max(axis=0) if len(self) else np.zeros(3)

    @property
    def peak_accel(self) -> FloatArray:
        """Peak |qddot| (3,) rad/s^2 over the output samples."""
        if self._peaks is not None:
            return self._peaks[1]
        return np.abs(self.joint_accelerations).max(axis=0) if len(self) else np.zeros(3)

    def limit_ratios(self) -> tuple[FloatArray, FloatArray]:
        """(peak |qdot|/vmax, peak |qddot|/amax), each (3,), over the output samples."""
        assert self.max_velocity is not None and self.max_accel is not None
        return self.peak_velocity / self.max_velocity, self.peak_accel / self.max_accel
