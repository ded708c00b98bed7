"""Trajectory planning: orientation waypoints -> a time-optimal, limit-respecting joint trajectory.

Conventions: quaternions scalar-first (w, x, y, z), Hamilton product, unit norm, active rotations; joints
(..., 3) = [pan, tilt, roll] in radians of the chain R = Rz(pan) @ Ry(tilt) @ Rx(roll); times in seconds.

Pipeline of :func:`plan`:

1. **Geometric path.** Waypoint signs are canonicalised against the previous one (q and -q plan the same,
   every segment takes the short arc). "slerp": one slerp per segment, at rest at every waypoint.
   "smooth": squad through the waypoints (tangent continuous), not stopping at interior waypoints. The
   path is parameterised by s = segment index + local parameter h, first sampled at <= 2 deg per sample.
2. **Joint path.** The samples go through ``kinematics.inverse(path, near=start_joints)`` (branch and turn
   continuity). Intervals whose largest joint step exceeds 2 deg (near the pole), or where the cubic
   Hermite joint path (tangents dq/ds = J^-1 omega, exact) misses the IK of the exact orientation at the
   interval midpoint by more than 1e-5 rad, are subdivided and re-solved, so q(s) is dense where it
   moves fast and accurate everywhere. Pieces meet with a stop where the joint path has a corner.
   Where the IK must jump (joint limits force a branch switch) the jump is bridged by a straight
   joint-space move, reported in ``lock.notes`` with the segment and the orientation deviation it
   costs (a UserWarning too past ``BRIDGE_WARN_DEG``). Every waypoint must be reachable (else
   UnreachableError naming the waypoint and its distance to the nearest reachable orientation); a
   segment whose orientation path leaves the joint limits between them (e.g. the short arc through
   roll 180 deg with roll limits +-170) is moved in joint space from waypoint to waypoint instead,
   reported the same way. A multi-turn pan sweep that fits the pan limits only from another start turn
   starts there (the controller's pre-move unwinds, at rest), so it is not bridged mid-path.
3. **Lock policy** (gimbalctl.lock): "avoid" replaces every stretch of path inside ``lock_warn_rad`` by a
   straight joint-space line from the keyhole entry to an exit solution in the same tilt sheet (so
   |tilt| stays <= 90 deg - threshold), and reports the largest orientation deviation it accepted.
   (The other IK branch "over the top" cannot keep the margin: the margin is a property of the
   orientation, the same in both branches, and an exact joint path can only change tilt sheet by
   passing exactly through the pole. With tilt limits past 90 deg the nearest-branch IK still goes
   over the top by itself when the path passes through the pole, and "warn" keeps that exact path.)
4. **Time parameterisation** (:func:`topp`): time-optimal along the path with |qdot_j| <= vmax_j and
   |qddot_j| <= amax_j, by reachability on the discretised path (the TOPP-RA formulation of
   gimbal-math.md section 10: a backward pass of controllable sdot^2 bounds, then a greedy forward pass;
   each step is a closed-form 2-variable problem, the constraint rows are the exact accelerations of
   the Hermite joint path at both ends of each interval; the interior of every interval is checked at
   1/4, 1/2, 3/4 and the limits tightened locally where it bulges). Requested times are honoured when
   feasible (slerp: the segment, at rest at both ends, is slowed uniformly in time, which is exact;
   smooth: a path-speed cap inside the segment, corrected from a few TOPP runs) and otherwise stretched
   to the minimum feasible time, as reported in ``Trajectory.segments``.
5. **Output** on a uniform time grid (spacing <= sample_dt) with joints, velocities and accelerations
   evaluated analytically from q(s) and s(t), verified against the limits (and replanned with slightly
   reduced limits if the discretisation let a sample exceed them by more than 1e-6 relative).

Inputs are checked first (ValueError naming the waypoint, the key and the value): every quat a finite,
non-zero 4-vector (normalised; a UserWarning when its norm is more than NORM_TOLERANCE from 1, the rule
the trajectory files and ``Gimbal.move_to`` share through :func:`unit_quat`); t finite, >= 0 and
increasing; duration finite and > 0, not on the first waypoint; no time, duration or planned total beyond
MAX_TRAJECTORY_S (24 h). Messages count waypoints from 1 as the files do, and segment k goes from
waypoint k to waypoint k + 1.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from gimbalctl import lock as _lock
from gimbalctl import rotation as rt
from gimbalctl.errors import GimbalLockRefused, GimbalLockWarning, UnreachableError
from gimbalctl.kinematics import JOINT_NAMES, GimbalKinematics

log = logging.getLogger(__name__)

__all__ = ["Waypoint", "SegmentReport", "Trajectory", "plan", "plan_move", "plan_joint_move", "topp",
           "TimeParameterisation", "LIMIT_RTOL", "BRIDGE_WARN_DEG"]

#: Relative tolerance on the output limit check (velocity and acceleration of every output sample).
LIMIT_RTOL = 1e-6
_MAX_ANGLE_STEP = math.radians(2.0)      # path samples: <= 2 deg of rotation apart
_MAX_JOINT_STEP = math.radians(2.0)      # and <= 2 deg of any joint apart (refined near the pole)
_MIDPOINT_TOL = 1e-5                     # rad: Hermite joint path vs exact IK at interval midpoints
_MIN_INTERVALS = 4                       # per segment / piece between stops
_DEFAULT_SAMPLE_DT = 0.01
_BIG = 1e300                             # "no bound" that keeps 0 * bound finite
_PAIRS = {c: np.triu_indices(c, 1) for c in (2, 4, 6, 8)}
#: A joint-space bridge (IK branch switch forced by the joint limits, or a segment whose orientation path
#: leaves the joint limits) that deviates more than this from the requested path is announced with a
#: UserWarning naming the segment (smaller ones only go into ``Trajectory.lock.notes`` and the log).
BRIDGE_WARN_DEG = 10.0

#: Longest trajectory (s) the planner accepts: waypoint times, durations and the planned total. A longer
#: one is a typo (1e9 s would need a 745 GiB sample grid), refused with a ValueError naming the waypoint.
MAX_TRAJECTORY_S = 24 * 3600.0

#: Quaternions whose norm differs from 1 by at most this are normalised without a warning (waypoints,
#: trajectory files and ``Gimbal.move_to`` alike).
NORM_TOLERANCE = 1e-3


def unit_quat(q, what: str, *, stacklevel: int = 2, shown=None) -> np.ndarray:
    """Return the quaternion q (4,) scalar-first (w, x, y, z) normalised to unit norm.

    ``what`` names it in messages (e.g. "waypoint 2 ('b'): quat"). Raises ValueError for a wrong shape,
    NaN/inf or a zero quaternion (via :func:`rotation.validate_quat`); issues a UserWarning naming ``what``
    and the norm when the norm is further than NORM_TOLERANCE from 1. The one place this rule lives.
    shown: the value as the user wrote it, for the messages (default: the array's values).
    """
    arr = rt.validate_quat(q, name=what)
    if arr.shape != (4,):
        raise ValueError(f"{what} must be one quaternion, shape (4,) scalar-first (w, x, y, z); "
                         f"got shape {arr.shape}")
    norm = float(np.linalg.norm(arr))
    if not norm >= 1e-9:
        raise ValueError(f"{what} = {arr.tolist()}: norm {norm:.3g} is not a rotation; expected a unit "
                         f"quaternion (w, x, y, z)")
    if abs(norm - 1.0) > NORM_TOLERANCE:
        warnings.warn(f"{what} = {arr.tolist() if shown is None else shown!r} has norm {norm:.6g}, not within {NORM_TOLERANCE:g} of 1; "
                      f"normalised", UserWarning, stacklevel=stacklevel + 1)
    return arr / norm


def _check_time(value, what: str, *, positive: bool) -> float:
    """A waypoint time/duration: a real finite number of seconds in [0, MAX_TRAJECTORY_S] (> 0 if positive)."""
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


def _check_waypoint_times(wps):
    """ValueError naming the waypoint (from 1), key and value: t finite, >= 0 and strictly increasing past
    the previous waypoint's earliest time; duration finite and > 0 (not on the first waypoint); nothing
    beyond MAX_TRAJECTORY_S."""
    earliest = None
    for i, w in enumerate(wps):
        name = f"waypoint {_wp_name(wps, i)}"
        if w.t is not None and w.duration is not None:
            raise ValueError(f"{name}: both t = {w.t!r} and duration = {w.duration!r}: give at most one")
        if w.t is not None:
            t = _check_time(w.t, f"{name}: t", positive=False)
            if earliest is not None and not t > earliest:
                raise ValueError(f"{name}: t = {w.t!r}: times not increasing: the previous waypoint is at "
                                 f"t >= {earliest:g} s")
            earliest = t
        elif w.duration is not None:
            if i == 0:
                raise ValueError(f"{name}: duration = {w.duration!r}: the first waypoint has no previous one; "
                                 f"use t or nothing")
            d = _check_time(w.duration, f"{name}: duration", positive=True)
            if earliest is not None:
                earliest += d
                if earliest > MAX_TRAJECTORY_S:
                    raise ValueError(f"{name}: duration = {w.duration!r}: the trajectory would last at least "
                                     f"{earliest:g} s, more than MAX_TRAJECTORY_S = {MAX_TRAJECTORY_S:g} s")
        elif i == 0:
            earliest = 0.0


# --------------------------------------------------------------------------------------------- data types
@dataclass
class Waypoint:
    """One orientation waypoint: quat (4,) scalar-first (w, x, y, z), unit (normalised on use).

    t: absolute time (s) from the first waypoint, or duration: seconds after the previous waypoint, or
    neither (as fast as the limits allow). label: free text used in messages.
    """

    quat: np.ndarray
    t: float | None = None
    duration: float | None = None
    label: str = ""

    def __post_init__(self):
        what = f"Waypoint({self.label!r}).quat" if self.label else "Waypoint.quat"
        try:
            arr = np.asarray(self.quat, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{what} = {self.quat!r}: expected 4 real numbers (w, x, y, z)") from None
        if arr.shape != (4,):
            raise ValueError(f"{what} must be one quaternion, shape (4,) scalar-first (w, x, y, z); "
                             f"got shape {arr.shape}")
        self.quat = arr


@dataclass
class SegmentReport:
    """Timing of segment ``index`` (from waypoint ``index`` to ``index + 1``, both counted from 1, as in every
    message; i.e. ``waypoints[index - 1] -> waypoints[index]``): requested_s (None = as fast as possible),
    planned_s (the time it takes in the plan), stretched (True when the requested time was infeasible and
    the segment takes its minimum feasible time instead)."""

    index: int
    requested_s: float | None
    planned_s: float
    stretched: bool
    min_feasible_s: float | None = None


@dataclass
class Trajectory:
    """A planned trajectory on a uniform time grid.

    times (N,) s from 0; quats (N,4) scalar-first (w, x, y, z) = kinematics.forward(joints); joints (N,3)
    rad [pan, tilt, roll]; joint_velocities (N,3) rad/s; joint_accelerations (N,3) rad/s^2; duration s;
    waypoint_times (M,) s; segments: list of SegmentReport; lock: lock.LockReport (or None).
    """

    times: np.ndarray
    quats: np.ndarray
    joints: np.ndarray
    joint_velocities: np.ndarray
    joint_accelerations: np.ndarray
    waypoint_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    segments: list = field(default_factory=list)
    lock: object = None
    max_velocity: np.ndarray | None = None
    max_accel: np.ndarray | None = None
    interpolation: str = "slerp"
    path_nodes: int = 0                    # nodes of the discretised path the timing was computed on

    @property
    def duration(self) -> float:
        """Total time (s)."""
        return float(self.times[-1])

    def __len__(self):
        return len(self.times)

    def _locate(self, t_s):
        t = float(np.clip(t_s, 0.0, self.duration))
        n = len(self.times)
        if n == 1:
            return 0, 0.0, 1.0
        i = int(np.searchsorted(self.times, t, side="right")) - 1
        i = min(max(i, 0), n - 2)
        h = self.times[i + 1] - self.times[i]
        tau = (t - self.times[i]) / h if h > 0 else 0.0
        return i, tau, h

    def sample(self, t_s: float) -> np.ndarray:
        """Joints (3,) rad at time t_s (clamped to [0, duration]): cubic Hermite between output samples,
        using the stored joint velocities as tangents (so it is consistent with them)."""
        i, tau, h = self._locate(t_s)
        if len(self.times) == 1:
            return self.joints[0].copy()
        return _hermite(self.joints[i], self.joints[i + 1], self.joint_velocities[i],
                        self.joint_velocities[i + 1], h, tau, 0)

    def sample_velocity(self, t_s: float) -> np.ndarray:
        """Joint velocities (3,) rad/s at t_s (derivative of :meth:`sample`)."""
        i, tau, h = self._locate(t_s)
        if len(self.times) == 1:
            return np.zeros(3)
        return _hermite(self.joints[i], self.joints[i + 1], self.joint_velocities[i],
                        self.joint_velocities[i + 1], h, tau, 1)

    def sample_quat(self, t_s: float) -> np.ndarray:
        """Orientation (4,) scalar-first (w, x, y, z) at t_s: slerp between the output samples."""
        i, tau, _ = self._locate(t_s)
        if len(self.times) == 1:
            return self.quats[0].copy()
        # stored quats are kinematics.forward output (unit) or NaN placeholders: no re-validation
        return rt.slerp(self.quats[i], self.quats[i + 1], np.array(tau), assume_valid=True)

    def limit_ratios(self):
        """(peak |qdot|/vmax, peak |qddot|/amax), each (3,), over the output samples."""
        v = np.abs(self.joint_velocities).max(axis=0) / self.max_velocity
        a = np.abs(self.joint_accelerations).max(axis=0) / self.max_accel
        return v, a


# ------------------------------------------------------------------------------ time parameterisation
@dataclass
class TimeParameterisation:
    """Result of :func:`topp`: x (N,) = sdot^2 at the path nodes, u (N-1,) = sddot on each interval,
    dt (N-1,) interval durations (s), node_times (N,) s."""

    x: np.ndarray
    u: np.ndarray
    dt: np.ndarray
    node_times: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.node_times[-1])


def _hermite_rows(s, q, m0, m1):
    """Per-interval constraint coefficients of the Hermite joint path: q' at both ends and q'' at both ends."""
    h = np.diff(s)[:, None]
    dq = q[1:] - q[:-1]
    # H''(0) and H''(1) of the cubic Hermite with tangents m0 (left), m1 (right), per unit s
    d2_0 = (6.0 * dq / h - 4.0 * m0 - 2.0 * m1) / h
    d2_1 = (-6.0 * dq / h + 2.0 * m0 + 4.0 * m1) / h
    return d2_0, d2_1


def topp(s, q, m0, m1, max_velocity, max_accel, *, stop=None, x_cap=None,
         check_interior=True, interior_fix="auto") -> TimeParameterisation:
    """Time-optimal parameterisation of a joint path along a fixed geometric path.

    s (N,) strictly increasing path parameter; q (N,D) joints at the nodes; m0, m1 (N-1,D) dq/ds at the
    left and right ends of each interval (the Hermite tangents, so corners are allowed at stop nodes);
    max_velocity, max_accel (D,) > 0. stop (N,) bool forces sdot = 0 at those nodes (both ends always stop);
    x_cap (N,) optional upper bound on sdot^2 at the nodes.

    Discretisation (as TOPP-RA): state x_i = sdot^2 at node i, control u_i = sddot constant on interval i,
    x_{i+1} = x_i + 2 u_i (s_{i+1} - s_i). Constraints per interval: |m0 u + H''(0) x_i| <= amax and
    |(m1 + 2 h H''(1)) u + H''(1) x_i| <= amax (the joint accelerations at both ends of the interval),
    |m0| sqrt(x_i) <= vmax and |m1| sqrt(x_{i+1}) <= vmax. A backward pass computes the largest
    controllable x at each node in closed form; a forward pass takes the largest admissible u.

    The constraint rows hold at the interval ends; with check_interior the velocity and acceleration
    are also evaluated at 1/4, 1/2 and 3/4 of every interval. Where an interior exceeds a limit (by more
    than 2e-7 relative): interior_fix "scale" slows each rest-to-rest piece uniformly in time by the
    factor that brings its worst interval back (exact: velocities scale by 1/f, accelerations by
    1/f^2; no re-solve); "tighten" scales that limit down locally and re-solves (at most 4 times, keeps
    the timing elsewhere); "auto" scales when the excess is below 0.2 % and tightens otherwise.
    """
    n = len(s)
    sv = np.ones(max(n - 1, 0))
    sa = np.ones(max(n - 1, 0))
    tp = _topp_once(s, q, m0, m1, max_velocity, max_accel, stop, x_cap, sv, sa)
    if not check_interior or n < 2:
        return tp
    V = np.asarray(max_velocity, dtype=float)
    A = np.asarray(max_accel, dtype=float)
    s_arr, q_arr = np.asarray(s, float), np.asarray(q, float)
    for _ in range(5):
        rv, ra = _interval_peaks(s_arr, q_arr, m0, m1, tp, V, A)
        bad_v, bad_a = rv > 1 + 2e-7, ra > 1 + 2e-7
        if not (bad_v.any() or bad_a.any()):
            break
        excess = max(float(rv.max()), float(ra.max()))
        if interior_fix == "scale" or (interior_fix == "auto" and excess <= 1.002):
            return _scale_rest_pieces(tp, np.maximum(rv, np.sqrt(ra)))
        sv[bad_v] /= rv[bad_v] ** 3 * (1 + 2e-6)     # over-correct: the interior responds weakly
        sa[bad_a] /= ra[bad_a] ** 3 * (1 + 2e-6)
        tp = _topp_once(s, q, m0, m1, max_velocity, max_accel, stop, x_cap, sv, sa)
    return tp


def _scale_rest_pieces(tp, need):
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


def _interval_peaks(s, q, m0, m1, tp, V, A, probes=(0.25, 0.5, 0.75)):
    """Largest |qdot|/vmax and |qddot|/amax (each (n-1,)) at interior points of every interval."""
    h = np.diff(s)[:, None]
    dq = q[1:] - q[:-1]
    x0 = tp.x[:-1, None]
    u = tp.u[:, None]
    rv = np.zeros(len(h))
    ra = np.zeros(len(h))
    for t in probes:
        xt = np.maximum(x0 + 2.0 * u * (t * h), 0.0)
        d1 = (6 * t * t - 6 * t) * (-dq) / h + (3 * t * t - 4 * t + 1) * m0 + (3 * t * t - 2 * t) * m1
        d2 = (12 * t - 6) * (-dq) / (h * h) + (6 * t - 4) / h * m0 + (6 * t - 2) / h * m1
        rv = np.maximum(rv, (np.abs(d1) * np.sqrt(xt) / V).max(axis=1))
        ra = np.maximum(ra, (np.abs(d2 * xt + d1 * u) / A).max(axis=1))
    return rv, ra


def _topp_once(s, q, m0, m1, max_velocity, max_accel, stop, x_cap, scale_v, scale_a):
    """One reachability pass of :func:`topp`; scale_v, scale_a (n-1,) scale the limits per interval."""
    s = np.asarray(s, dtype=float)
    q = np.asarray(q, dtype=float)
    n = len(s)
    V = np.asarray(max_velocity, dtype=float)
    A = np.asarray(max_accel, dtype=float)
    if n < 2:
        z = np.zeros(max(n, 1))
        return TimeParameterisation(z, np.zeros(0), np.zeros(0), z.copy())
    h = np.diff(s)
    if np.any(h <= 0):
        raise ValueError("topp: path parameter s must be strictly increasing")
    d2_0, d2_1 = _hermite_rows(s, q, m0, m1)
    two_h = 2.0 * h

    # Node velocity bounds from the tangents on both sides.
    with np.errstate(divide="ignore"):
        Vi = V[None, :] * scale_v[:, None]
        lim0 = np.min((Vi / np.abs(m0)) ** 2, axis=1)         # node i from the interval on its right
        lim1 = np.min((Vi / np.abs(m1)) ** 2, axis=1)         # node i+1 from the interval on its left
    xmax = np.full(n, np.inf)
    xmax[:-1] = np.minimum(xmax[:-1], lim0)
    xmax[1:] = np.minimum(xmax[1:], lim1)
    if x_cap is not None:
        xmax = np.minimum(xmax, np.asarray(x_cap, dtype=float))
    xmax[0] = xmax[-1] = 0.0
    if stop is not None:
        xmax[np.asarray(stop, dtype=bool)] = 0.0

    # Constraint rows: e u + f x in [-A, A], (n-1, C): joint accelerations at both interval ends.
    D = q.shape[1]
    e = np.concatenate([m0, m1 + two_h[:, None] * d2_1], axis=1)
    f = np.concatenate([d2_0, d2_1], axis=1)
    Ar = np.concatenate([A, A])[None, :] * scale_a[:, None]
    tiny = 1e-12
    ae = np.abs(e)
    moving = ae > tiny
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv_ae = np.where(moving, 1.0 / ae, 0.0)
        beta = -f * np.sign(e) * inv_ae                       # lo = -gamma + beta x, hi = gamma + beta x
        gamma = np.where(moving, Ar * inv_ae, _BIG)
        # pure x bounds from rows with e ~ 0: |f| x <= A
        if moving.all():
            xb = np.full(n - 1, np.inf)
        else:
            xb = np.where(~moving & (np.abs(f) > 0), Ar / np.abs(f), np.inf).min(axis=1)
        # lo_c(x) <= hi_d(x) for all row pairs c < d: |beta_c - beta_d| x <= gamma_c + gamma_d
        iu, ju = _PAIRS[2 * D]
        pair = ((gamma[:, iu] + gamma[:, ju]) / np.abs(beta[:, iu] - beta[:, ju])).min(axis=1)
        # hi_d(x) >= -x / (2h) (x_{i+1} >= 0 reachable): (beta_d + 1/(2h)) x >= -gamma_d
        c2 = beta + (1.0 / two_h)[:, None]
        pos = c2 > 0
        neg = c2 < 0
        nonneg = np.where(neg, gamma / np.where(neg, -c2, 1.0), np.inf).min(axis=1)
        # lo_c(x) <= (K - x)/(2h):  (beta_c + 1/(2h)) x <= K/(2h) + gamma_c  ->  x <= p K + r
        inv_c2 = np.where(pos, 1.0 / c2, 0.0)
        p = inv_c2 / two_h[:, None]
        r = np.where(pos, gamma * inv_c2, _BIG)
    static = np.minimum(np.minimum(xmax[:-1], xb), np.minimum(pair, nonneg))
    static = np.clip(static, 0.0, _BIG)                       # x = 0 is always admissible
    # Backward pass (controllable sets), then the greedy forward pass, both on the exact rows.
    S = np.concatenate([static, [xmax[-1]]])
    K = _backward(S, p, r)
    x = _forward(K, gamma, beta, two_h)
    x = np.minimum(np.maximum(x, 0.0), K)
    u = np.diff(x) / two_h
    xa, ua = x, u
    sq = np.sqrt(xa)
    denom = sq[:-1] + sq[1:]
    with np.errstate(divide="ignore"):
        dt = np.where(denom > 0, two_h / np.where(denom > 0, denom, 1.0), np.inf)
    if not np.all(np.isfinite(dt)):
        raise ValueError("topp: the path cannot be traversed (zero admissible speed on an interval): "
                         "a corner without a stop, or a degenerate path")
    node_times = np.concatenate([[0.0], np.cumsum(dt)])
    return TimeParameterisation(xa, ua, dt, node_times)


def _backward(S, P, R):
    """Controllable sdot^2 bounds: K_{n-1} = S_{n-1}, K_i = max(0, min(S_i, min_c P[i,c] K_{i+1} + R[i,c])).

    Vectorised where the bound stays on the static curve S (the common case: K_{i+1} = S_{i+1} and
    the step bound at S_{i+1} is >= S_i, so K_i = S_i); pure-Python floats only where it leaves it
    (deceleration ramps).
    """
    n = len(S)
    with np.errstate(invalid="ignore", over="ignore"):
        on_s = np.min(P * S[1:, None] + R, axis=1) >= S[:-1]  # (n-1,) staying on S at node i
    idx = np.where(~on_s, np.arange(n - 1), -1)
    last_off = np.maximum.accumulate(idx)                     # last index <= i where on_s is False
    K = S.copy()
    Sl = S.tolist()
    lo = last_off.tolist()
    Pl = Rl = None
    c0 = n                                                    # rows [c0, c0 + len) are in Pl / Rl
    i = n - 2
    while i >= 0:
        j = lo[i]                                             # nodes j+1..i stay on S
        if j < 0:
            break
        i = j
        k = Sl[j + 1]
        while i >= 0:                                         # off the curve: sequential
            if i < c0:                                        # convert rows lazily, 512 at a time
                c0 = max(0, i - 511)
                Pl = P[c0:i + 1].tolist()
                Rl = R[c0:i + 1].tolist()
            b = Sl[i]
            for pc, rc in zip(Pl[i - c0], Rl[i - c0]):
                v = pc * k + rc
                if v < b:
                    b = v
            if b >= Sl[i]:
                break                                         # back on S at node i
            k = b if b > 0.0 else 0.0
            K[i] = k
            i -= 1
        i -= 1
    return K


def _forward(K, G, B, two_h):
    """Greedy forward pass: x_{i+1} = min(K_{i+1}, x_i + 2h_i min_c(G[i,c] + B[i,c] x_i)), x_0 = 0.

    Vectorised where the state rides on K (reaching K_{i+1} from K_i is admissible); sequential only in
    the acceleration ramps below K.
    """
    n = len(K)
    with np.errstate(invalid="ignore", over="ignore"):
        on_k = K[:-1] + two_h * np.min(G + B * K[:-1, None], axis=1) >= K[1:]
    idx = np.where(~on_k, np.arange(n - 1), n)
    next_off = np.minimum.accumulate(idx[::-1])[::-1]         # first index >= i where on_k is False
    x = K.copy()
    x[0] = 0.0
    Kl = K.tolist()
    hl = two_h.tolist()
    nx = next_off.tolist()
    xl = x.tolist()
    Gl = Bl = None
    c0, c1 = 0, 0                                             # rows [c0, c1) are in Gl / Bl
    i = 0
    xi = 0.0 if Kl[0] > 0.0 else Kl[0]
    on = xi >= Kl[0]
    while i < n - 1:
        if on:
            j = nx[i]                                         # nodes i+1..j ride on K
            if j >= n - 1:
                break
            i = j
            xi = Kl[j]
        if i >= c1:                                           # convert rows lazily, 512 at a time
            c0, c1 = i, min(n - 1, i + 512)
            Gl = G[c0:c1].tolist()
            Bl = B[c0:c1].tolist()
        th = hl[i]
        best = (Kl[i + 1] - xi) / th
        for gc, bc in zip(Gl[i - c0], Bl[i - c0]):
            v = gc + bc * xi
            if v < best:
                best = v
        xn = xi + th * best
        if xn < 0.0:
            xn = 0.0
        on = xn >= Kl[i + 1]
        if on:
            xn = Kl[i + 1]
        xl[i + 1] = xn
        xi = xn
        i += 1
    # stretches that rode on K keep x = K (already in the copy); write back the sequential values
    out = np.array(xl)
    return out


# ------------------------------------------------------------------------------------- path building
def _parameter_and_tangents(path, kk, hh, quats, joints):
    """Path parameter s (n,) and per-interval Hermite tangents m0, m1 (n-1, 3) = dq/ds at both ends.

    Orientation-path intervals (both nodes with kk >= 0): s advances by the change of k + h and the
    tangent is J^-1 omega with omega = 2 vec(dq/dh q*) from a central difference in h on the exact path
    (evaluated on the interval's own segment, so corners at waypoints are respected). Bridge intervals
    (a node with kk = -1): straight joint lines, s advances by the joint distance, exact tangent.
    """
    n = len(kk)
    on_path = kk >= 0
    path_iv = on_path[:-1] & on_path[1:]
    seg = kk[1:].copy()                               # an interval belongs to its right node's segment
    h_left = np.where(kk[:-1] == kk[1:], hh[:-1], 0.0)
    h_right = hh[1:]
    dq = np.diff(joints, axis=0)
    ds = np.where(path_iv, h_right - h_left, np.linalg.norm(dq, axis=1))
    ds = np.maximum(ds, 1e-15)
    s = np.concatenate([[0.0], np.cumsum(ds)])
    line = dq / ds[:, None]
    m0 = line.copy()
    m1 = line.copy()
    idx = np.flatnonzero(path_iv)
    if len(idx):
        eps = 1e-6
        k2 = np.concatenate([seg[idx], seg[idx]])
        h2 = np.concatenate([h_left[idx], h_right[idx]])
        j2 = np.concatenate([joints[idx], joints[idx + 1]])
        qc = path.evaluate(k2, h2)
        qp = path.evaluate(k2, h2 + eps)
        qm = path.evaluate(k2, h2 - eps)
        qp = np.where(np.sum(qp * qc, axis=1, keepdims=True) < 0, -qp, qp)
        qm = np.where(np.sum(qm * qc, axis=1, keepdims=True) < 0, -qm, qm)
        qdot = (qp - qm) / (2 * eps)
        omega = rt.angular_velocity(qc, qdot)
        rates = GimbalKinematics.joint_rates(j2, omega)      # NaN at the pole: the line is used there
        m = len(idx)
        t0, t1 = rates[:m], rates[m:]
        bad0, bad1 = np.isnan(t0).any(axis=1), np.isnan(t1).any(axis=1)
        m0[idx] = np.where(bad0[:, None], line[idx], t0)
        m1[idx] = np.where(bad1[:, None], line[idx], t1)
    return s, m0, m1


class _Path:
    """Dense geometric path: per node the segment index k and local parameter h in [0, 1]."""

    def __init__(self, quats_wp, interpolation):
        self.q = quats_wp                      # (M, 4) canonicalised waypoints
        self.interpolation = interpolation
        M = len(quats_wp)
        self.angles = rt.quat_angle(quats_wp[:-1], quats_wp[1:]) if M > 1 else np.zeros(0)
        if interpolation == "smooth" and M > 2:
            qi = quats_wp
            ctrl = qi.copy()
            inv = rt.quat_conjugate(qi[1:-1])
            l_next = rt.quat_log(rt.quat_multiply(inv, qi[2:]))
            l_prev = rt.quat_log(rt.quat_multiply(inv, qi[:-2]))
            ctrl[1:-1] = rt.quat_multiply(qi[1:-1], rt.quat_exp(-(l_next + l_prev) / 4.0))
            self.ctrl = ctrl
        else:
            self.ctrl = None

    def evaluate(self, k, h):
        """Orientations (n,4) at segment indices k (n,) and local parameters h (n,).

        The waypoints and control points are unit and finite (checked in :func:`plan`), and this runs
        in the refinement loops, so the slerps skip re-validation (``assume_valid``).
        """
        q0, q1 = self.q[k], self.q[k + 1]
        h = np.asarray(h, dtype=float)
        base = rt.slerp(q0, q1, h, assume_valid=True)
        if self.ctrl is None:
            return base
        # squad: the inner slerps must not flip sign, or the curve jumps where an angle passes 90 deg
        inner = rt.slerp(self.ctrl[k], self.ctrl[k + 1], h, shortest=False, assume_valid=True)
        return rt.slerp(base, inner, 2.0 * h * (1.0 - h), shortest=False, assume_valid=True)


def _initial_samples(path: _Path, moving):
    """Node (k, h) arrays: every moving segment sampled at <= _MAX_ANGLE_STEP, shared waypoint nodes."""
    ks, hs = [], []
    wp_nodes = [0]
    first = True
    for k, ang in enumerate(path.angles):
        if not moving[k]:
            wp_nodes.append(wp_nodes[-1])
            continue
        m = max(_MIN_INTERVALS, int(math.ceil(ang * (1.3 if path.ctrl is not None else 1.0) / _MAX_ANGLE_STEP)))
        h = np.linspace(0.0, 1.0, m + 1)
        if not first:
            h = h[1:]
        ks.append(np.full(len(h), k))
        hs.append(h)
        wp_nodes.append(wp_nodes[-1] + (m if not first else m))
        first = False
    if not ks:
        return np.zeros(0, dtype=int), np.zeros(0), wp_nodes
    return np.concatenate(ks), np.concatenate(hs), wp_nodes


# ------------------------------------------------------------------------------------------- planning
def _check_limits(max_velocity, max_accel):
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


def _solve_tagged(kinematics, quats, near, kk):
    """IK of a run of path samples; an UnreachableError gets ``segment`` = the segment of the sample that
    has no solution (a refined sample can graze a limit that the coarse reachability check missed)."""
    try:
        return np.asarray(kinematics.inverse(quats, near=near), dtype=float).reshape(-1, 3)
    except UnreachableError as err:
        index = getattr(err, "index", None)
        if index is not None and 0 <= index < len(kk) and kk[index] >= 0:
            err.segment = int(kk[index])
        raise


def _build_joint_path(path, kk, hh, kinematics, near):
    """Evaluate, solve IK as a path, and refine until the joint path is accurate.

    Intervals are bisected/subdivided while (a) any joint steps more than _MAX_JOINT_STEP or (b) the cubic
    Hermite joint path (exact Jacobian tangents) misses the IK solution of the exact orientation at the
    interval midpoint by more than _MIDPOINT_TOL rad (the cubic Hermite error peaks near the midpoint).
    A jump that survives a 1e-7 gap in h is left alone: the IK had to switch branch there (joint limits);
    it is bridged later by a joint-space line. Returns quats, joints, kk, hh.
    """
    for _ in range(8):
        quats = path.evaluate(kk, hh)
        joints = _solve_tagged(kinematics, quats, near, kk)
        if len(joints) < 2:
            return quats, joints, kk, hh
        h_prev = np.where(kk[:-1] == kk[1:], hh[:-1], 0.0)
        gap = hh[1:] - h_prev
        step = np.abs(np.diff(joints, axis=0)).max(axis=1)
        splittable = gap > 1e-7
        reps_iv = np.where(step > _MAX_JOINT_STEP * 1.0001,
                           np.minimum(np.ceil(step / _MAX_JOINT_STEP), 400), 1).astype(int)
        reps_iv[~splittable] = 1
        if not (reps_iv > 1).any():
            # midpoint accuracy of the Hermite joint path
            hm = h_prev + 0.5 * gap
            k2 = np.empty(2 * len(kk) - 1, dtype=kk.dtype)
            h2 = np.empty(2 * len(kk) - 1)
            k2[0::2], h2[0::2] = kk, hh
            k2[1::2], h2[1::2] = kk[1:], hm
            j2 = _solve_tagged(kinematics, path.evaluate(k2, h2), near, k2)
            _, m0, m1 = _parameter_and_tangents(path, kk, hh, quats, joints)
            herm = 0.5 * (joints[:-1] + joints[1:]) + gap[:, None] * (m0 - m1) / 8.0
            err = np.abs(herm - j2[1::2]).max(axis=1)
            err = np.where(np.isfinite(err), err, np.inf)
            reps_iv = np.where((err > _MIDPOINT_TOL) & splittable, 2, 1)
            if not (reps_iv > 1).any():
                return quats, joints, kk, hh
        reps = np.ones(len(kk), dtype=int)
        reps[1:] = reps_iv
        start = np.concatenate([[hh[0]], h_prev])          # the h each group starts from (exclusive)
        grp = np.repeat(np.arange(len(kk)), reps)
        first = np.cumsum(reps) - reps
        j = np.arange(len(grp)) - first[grp] + 1            # 1..reps within each group
        frac = j / reps[grp]
        hh = np.where(reps[grp] > 1, start[grp] + (hh[grp] - start[grp]) * frac, hh[grp])
        kk = kk[grp]
    quats = path.evaluate(kk, hh)
    joints = _solve_tagged(kinematics, quats, near, kk)
    log.debug("joint path refinement stopped after 8 rounds")
    return quats, joints, kk, hh


def _branch_candidates(kinematics, quat, near):
    """IK solutions of one orientation near `near`: the nearest one and its other branch
    (pan + pi, pi - tilt, roll + pi), each turn-unwrapped to `near`, filtered by the joint limits."""
    a = np.asarray(kinematics.inverse(quat[None], near=near), dtype=float).reshape(3)
    b = GimbalKinematics.other_branch(a, near)
    out = [a]
    if bool(np.all(kinematics.within_limits(b))):
        out.append(b)
    return out


def _sheet(tilt):
    """Index of the tilt 'sheet' between consecutive singularities (tilt = pi/2 + k pi)."""
    return np.floor((np.asarray(tilt) + math.pi / 2) / math.pi)


def _inside_runs(margin, threshold, wp_nodes):
    """Maximal runs [a, b] of nodes with margin < threshold; returns (avoidable runs, unavoidable nodes)."""
    inside = margin < threshold
    n = len(margin)
    runs, bad = [], []
    i = 0
    while i < n:
        if not inside[i]:
            i += 1
            continue
        a = i
        while i < n and inside[i]:
            i += 1
        b = i - 1
        wps_in = [j for j in wp_nodes if a <= j <= b]
        if wps_in or a == 0 or b == n - 1:
            bad.extend(wps_in)
        else:
            runs.append((a, b))
    return runs, bad


def _wp_name(wps, i):
    """'3' or "3 ('label')": waypoint index i (from 0) for messages, counted from 1 as the trajectory files
    and the user count them ("waypoint 2 of 2")."""
    lab = wps[i].label if i < len(wps) else ""
    return f"{i + 1} ({lab!r})" if lab else f"{i + 1}"


def _seg_name(wps, k):
    """Segment k + 1 (from waypoint k + 1 to k + 2, all counted from 1), as Trajectory.segments numbers it."""
    return f"segment {k + 1} (waypoint {_wp_name(wps, k)} -> {_wp_name(wps, k + 1)})"


def _limits_text(kinematics):
    return ", ".join(f"{n} [{math.degrees(lo):.4g}, {math.degrees(hi):.4g}]"
                     for n, lo, hi in zip(JOINT_NAMES, kinematics.lower_rad, kinematics.upper_rad))


def _fmt_joints(j):
    return "(" + ", ".join(f"{n} {math.degrees(float(v)):.1f}" for n, v in zip(JOINT_NAMES, j)) + ") deg"


def _check_waypoints(Q, wps, kinematics):
    """UnreachableError naming the first waypoint (index and label) whose orientation has no IK solution
    within the joint limits, with the distance of the nearest reachable orientation to THAT waypoint."""
    ok = np.asarray(kinematics.reachable(Q), dtype=bool).reshape(-1)
    bad = np.flatnonzero(~ok)
    if not len(bad):
        return
    i = int(bad[0])
    joints, dist = kinematics.nearest_reachable(Q[i])
    more = f" (and {len(bad) - 1} more waypoint(s): {[int(b) + 1 for b in bad[1:]]})" if len(bad) > 1 else ""
    msg = (f"waypoint {_wp_name(wps, i)}: orientation q = {np.round(Q[i], 9).tolist()} (w, x, y, z) is "
           f"unreachable within the joint limits (deg: {_limits_text(kinematics)}); the nearest reachable "
           f"orientation is {math.degrees(dist):.3f} deg away from it, at joints {_fmt_joints(joints)}{more}")
    err = UnreachableError(msg)
    err.distance_rad = float(dist)
    err.nearest_joints = np.asarray(joints, dtype=float)
    err.index = i
    err.waypoint = i
    raise err


def _violated_joints(kinematics, q, ref):
    """Names of the joints whose limits the orientation q (4,) breaks, for the IK branch nearest ref."""
    base = np.asarray(GimbalKinematics(lower_rad=(-math.inf,) * 3, upper_rad=(math.inf,) * 3)
                      .inverse(q, near=ref), dtype=float)
    best = None
    for c in (base, GimbalKinematics.other_branch(base, ref)):
        lo, hi = kinematics.lower_rad, kinematics.upper_rad
        # a joint is violated when no whole-turn copy of it fits its limits
        k_lo = np.ceil((lo - c) / (2 * math.pi))
        k_hi = np.floor((hi - c) / (2 * math.pi))
        viol = [JOINT_NAMES[j] for j in range(3) if np.isfinite(lo[j]) or np.isfinite(hi[j])
                if not k_lo[j] <= k_hi[j]]
        cost = float(np.sum((c - ref) ** 2))
        if viol and (best is None or (len(viol), cost) < best[0]):
            best = ((len(viol), cost), viol)
    return best[1] if best else []


_DEV_SUB = 8                              # deviation: line and reference path refined 8x (<= 0.25 deg)


def _line_deviation(kinematics, je, jx, ref_quats):
    """Interior samples (m-1, 3) of the straight joint line je -> jx (<= _MAX_JOINT_STEP apart), their
    orientations, and the largest orientation deviation (rad) of the line from the requested path
    through ref_quats (R, 4): the largest, over the line refined to <= 0.25 deg joint steps, of the
    angle to the nearest point of the path (its samples refined _DEV_SUB times by normalised lerp,
    which stays on the great arc between two samples), so it is accurate to ~0.1 deg."""
    m = max(_MIN_INTERVALS, int(math.ceil(float(np.abs(jx - je).max()) / _MAX_JOINT_STEP)))
    lam = np.linspace(0.0, 1.0, m + 1)[1:-1, None]
    jd = je + lam * (jx - je)
    qd = np.asarray(kinematics.forward(jd), dtype=float).reshape(-1, 4)
    if not len(jd):
        return jd, qd, 0.0
    fine = np.linspace(0.0, 1.0, _DEV_SUB * m + 1)[1:-1, None]
    qf = np.asarray(kinematics.forward(je + fine * (jx - je)), dtype=float).reshape(-1, 4)
    r0, r1 = ref_quats[:-1], ref_quats[1:]
    r1 = np.where(np.sum(r0 * r1, axis=1, keepdims=True) < 0, -r1, r1)
    t = np.linspace(0.0, 1.0, _DEV_SUB + 1)[:-1, None, None]
    ref = (r0[None] * (1 - t) + r1[None] * t).reshape(-1, 4)
    ref = np.vstack([ref, ref_quats[-1:]])
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    # |<q, r>| largest = angle smallest (in chunks: the product can be large)
    best = np.empty(len(qf))
    for c in range(0, len(qf), 512):
        best[c:c + 512] = np.abs(qf[c:c + 512] @ ref.T).max(axis=1)
    dev = 2.0 * np.arccos(np.clip(best, -1.0, 1.0))
    return jd, qd, float(dev.max())


def _bridge_note(extra, note, dev_rad):
    """Record a joint-space bridge: always a note and a log record; a UserWarning past BRIDGE_WARN_DEG."""
    extra["notes"].append(note)
    if math.degrees(dev_rad) > BRIDGE_WARN_DEG:
        log.warning("%s", note)
        warnings.warn(note, UserWarning, stacklevel=4)
    else:
        log.info("%s", note)


def _limit_runs(kk, hh, quats0, kinematics, forced=()):
    """Segments whose orientation path leaves the joint limits between (reachable) waypoints: runs
    (a, b, k) of the nodes a..b strictly inside segment k, whose entry a-1 and exit b+1 are the waypoints.
    ``forced``: segments known to leave the limits between these samples (found during refinement)."""
    reach = np.asarray(kinematics.reachable(quats0), dtype=bool)
    segments = {int(v) for v in kk[~reach]} | {int(k) for k in forced}
    out = []
    for k in sorted(segments):
        idx = np.flatnonzero(kk == k)
        a = int(idx[0]) + 1 if (idx[0] == 0 and hh[idx[0]] == 0.0) else int(idx[0])
        b = int(idx[-1]) - 1
        first_bad = int(idx[np.argmin(reach[idx])]) if not reach[idx].all() else int(idx[len(idx) // 2])
        out.append((a, b, k, first_bad))
    return out


def _fit_turns(path, kk, hh, kinematics, near, extra):
    """Start turn of a multi-turn joint (pan) chosen so the whole path fits its limits, when it can.

    The IK unwraps pan along the path from ``near``; a sweep of more turns than fit above (or below)
    the start would hit a pan limit and need a full-turn joint-space unwind mid-path (a 180-degree
    deviation). When the path's pan span fits the limit range, shift the start by whole turns (the
    fewest) so it fits: the path then starts a turn away from ``near`` (the controller's pre-move does
    the unwind, at rest, before the path) and is followed exactly. Returns the (possibly shifted) seed.
    """
    lo, hi = float(kinematics.lower_rad[0]), float(kinematics.upper_rad[0])
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi - lo < 2 * math.pi:
        return near
    free = GimbalKinematics(lower_rad=(-math.inf, kinematics.lower_rad[1], kinematics.lower_rad[2]),
                            upper_rad=(math.inf, kinematics.upper_rad[1], kinematics.upper_rad[2]),
                            weights=kinematics.weights, pole_tol=kinematics.pole_tol)
    try:
        pan = np.asarray(free.inverse(path.evaluate(kk, hh), near=near), dtype=float)[:, 0]
    except UnreachableError:                     # tilt/roll limits: handled (and reported) later
        return near
    pmin, pmax = float(pan.min()), float(pan.max())
    tol = 1e-9
    if pmin >= lo - tol and pmax <= hi + tol:
        return near
    k_lo = math.ceil((lo - tol - pmin) / (2 * math.pi))
    k_hi = math.floor((hi + tol - pmax) / (2 * math.pi))
    if k_lo > k_hi:                              # more turns than the limits hold: bridges report it
        return near
    k = min(range(k_lo, k_hi + 1), key=abs)
    shifted = np.array(near, dtype=float)
    shifted[0] += 2 * math.pi * k
    note = (f"pan: the path sweeps pan over {math.degrees(pmax - pmin):.1f} deg, which fits the pan limits "
            f"[{math.degrees(lo):.4g}, {math.degrees(hi):.4g}] deg only {abs(k)} turn(s) "
            f"{'lower' if k < 0 else 'higher'} than the start: the path starts at pan "
            f"{math.degrees(pan[0] + 2 * math.pi * k):.1f} deg (the pre-move turns pan by {360 * k:+d} deg "
            f"first, at rest)")
    log.info("%s", note)
    extra["notes"].append(note)
    return shifted


def _joint_path(path, kk, hh, kinematics, near, wps, on_lock, threshold, extra):
    """:func:`_joint_path_once`, retried with a segment moved to joint space when a refined sample of its
    orientation path turns out to leave the joint limits (grazing a limit between coarse samples)."""
    forced: set[int] = set()
    n_notes = len(extra["notes"])
    while True:
        try:
            return _joint_path_once(path, kk, hh, kinematics, near, wps, on_lock, threshold, extra, forced)
        except UnreachableError as err:
            k = getattr(err, "segment", None)
            if k is None or k in forced:
                raise
            forced.add(k)
            del extra["notes"][n_notes:]          # the retry notes its bridges again


def _joint_path_once(path, kk, hh, kinematics, near, wps, on_lock, threshold, extra, forced):
    """Joint path of the dense samples (kk, hh): IK with refinement, joint-space moves for segments whose
    orientation path leaves the joint limits, keyhole detours for "avoid", and straight joint-space bridges
    where the IK has to jump (joint limits forcing a branch switch).

    Returns kk, hh (inserted nodes have kk = -1), quats (n,4), joints (n,3), stop (n,) bool.
    """
    quats0 = path.evaluate(kk, hh)
    wp_nodes0 = [0] + [int(i) for i in np.flatnonzero(hh == 1.0)]
    what = "slerp" if path.ctrl is None else "smooth path"
    # (a, b, kind, info): nodes a..b replaced by a joint-space line from node a-1 to node b+1
    runs = [(a, b, "limit", (k, fb)) for a, b, k, fb in _limit_runs(kk, hh, quats0, kinematics, forced)]
    if on_lock == "avoid":
        margin = _lock.orientation_lock_margin(quats0)
        lock_runs, bad = _inside_runs(margin, threshold, wp_nodes0)
        taken = [(a, b) for a, b, _, _ in runs]
        runs += [(a, b, "lock", None) for a, b in lock_runs
                 if not any(a <= b2 + 1 and a2 - 1 <= b for a2, b2 in taken)]
    runs.sort()
    # pieces of exact path between the runs
    bounds = []
    start = 0
    for run in runs:
        bounds.append((start, run[0] - 1, run))
        start = run[1] + 1
    bounds.append((start, len(kk) - 1, None))
    K, H, Qs, J, ST = [], [], [], [], []
    cur = near
    max_dev = 0.0
    avoided = False
    for p0, p1, run in bounds:
        q_, j_, k_, h_ = _build_joint_path(path, kk[p0:p1 + 1], hh[p0:p1 + 1], kinematics, cur)
        K.append(k_); H.append(h_); Qs.append(q_); J.append(j_); ST.append(np.zeros(len(k_), dtype=bool))
        cur = j_[-1]
        if run is None:
            continue
        a, b, kind, info = run
        je = cur
        xq = quats0[b + 1]
        ref = quats0[a - 1:b + 2]
        if kind == "limit":
            k, fb = info
            jx = np.asarray(kinematics.inverse(xq, near=je), dtype=float).reshape(3)
            jd, qd, dev = _line_deviation(kinematics, je, jx, ref)
            viol = _violated_joints(kinematics, quats0[fb], je)
            note = (f"{_seg_name(wps, k)}: the {what} leaves the {' and '.join(viol) or 'joint'} limits; "
                    f"moved in joint space instead, deviating up to {math.degrees(dev):.2f} deg from it")
            _bridge_note(extra, note, dev)
        else:
            cands = [c for c in _branch_candidates(kinematics, xq, je) if _sheet(c[1]) == _sheet(je[1])]
            if not cands:
                raise GimbalLockRefused(_no_exit_message(kinematics, wps, kk, a, b, je, xq, threshold))
            jx = min(cands, key=lambda c: float(np.sum((c - je) ** 2)))
            jd, qd, dev = _line_deviation(kinematics, je, jx, ref)
            avoided = True
        max_dev = max(max_dev, dev)
        ST[-1][-1] = True                         # stop at the entry
        K.append(np.full(len(jd), -1)); H.append(np.zeros(len(jd))); Qs.append(qd); J.append(jd)
        ST.append(np.zeros(len(jd), dtype=bool))
        cur = jx                                  # the next piece starts at the exit, near jx
    kk, hh = np.concatenate(K), np.concatenate(H)
    quats, joints, stop = np.concatenate(Qs), np.concatenate(J), np.concatenate(ST)
    # run exits are the first nodes of the pieces after a run
    if runs:
        ends = np.cumsum([len(x) for x in K])
        # every run block is followed by a path piece; mark its first node as a stop
        for bi in range(1, len(K), 2):
            stop[ends[bi]] = True
        extra["avoided"] = avoided
        extra["max_deviation_rad"] = max_dev
    # remaining jumps: the IK had to leave the branch (limits); bridge them with a joint-space line
    if len(joints) > 1:
        step = np.abs(np.diff(joints, axis=0)).max(axis=1)
        jumps = np.flatnonzero(step > 2.0 * _MAX_JOINT_STEP)
        if len(jumps):
            K2, H2, Q2, J2, S2 = [], [], [], [], []
            prev = 0
            for i in jumps:
                K2.append(kk[prev:i + 1]); H2.append(hh[prev:i + 1]); Q2.append(quats[prev:i + 1])
                J2.append(joints[prev:i + 1]); S2.append(stop[prev:i + 1].copy())
                S2[-1][-1] = True
                jd, qd, dev = _line_deviation(kinematics, joints[i], joints[i + 1], quats[i:i + 2])
                K2.append(np.full(len(jd), -1)); H2.append(np.zeros(len(jd))); Q2.append(qd); J2.append(jd)
                S2.append(np.zeros(len(jd), dtype=bool))
                prev = i + 1
                seg = int(kk[i + 1]) if kk[i + 1] >= 0 else int(kk[i])
                where = _seg_name(wps, seg) if seg >= 0 else "the path"
                moved = [f"{n} {math.degrees(float(d)):+.1f}" for n, d in
                         zip(JOINT_NAMES, joints[i + 1] - joints[i]) if abs(d) > 2.0 * _MAX_JOINT_STEP]
                note = (f"{where}: the joint limits force an IK branch switch ({', '.join(moved)} deg); "
                        f"bridged by a joint-space move deviating up to {math.degrees(dev):.2f} deg from "
                        f"the requested path")
                _bridge_note(extra, note, dev)
                extra["max_deviation_rad"] = max(extra["max_deviation_rad"], dev)
            K2.append(kk[prev:]); H2.append(hh[prev:]); Q2.append(quats[prev:]); J2.append(joints[prev:])
            s_last = stop[prev:].copy()
            s_last[0] = True
            S2.append(s_last)
            kk, hh = np.concatenate(K2), np.concatenate(H2)
            quats, joints, stop = np.concatenate(Q2), np.concatenate(J2), np.concatenate(S2)
    return kk, hh, quats, joints, stop


def _no_exit_message(kinematics, wps, kk, a, b, je, xq, threshold):
    """Why "avoid" cannot detour a keyhole whose exit lies only in the other tilt sheet, and what to do."""
    seg = int(kk[a])
    ja = np.asarray(kinematics.inverse(xq, near=je), dtype=float).reshape(3)
    other = GimbalKinematics.other_branch(ja, je)
    same = ja if _sheet(ja[1]) == _sheet(je[1]) else other
    viol = [f"{n} {math.degrees(float(v)):.1f} outside [{math.degrees(lo):.4g}, {math.degrees(hi):.4g}]"
            for n, v, lo, hi in zip(JOINT_NAMES, same, kinematics.lower_rad, kinematics.upper_rad)
            if not lo <= v <= hi]
    keep = 90.0 - math.degrees(threshold)
    return (f"on_lock = 'avoid': {_seg_name(wps, seg)} crosses tilt = +-90 deg (the pole); keeping "
            f"lock_warn_deg = {math.degrees(threshold):.3g} deg of margin needs the keyhole exit in the "
            f"entry's tilt sheet (|tilt| <= {keep:.1f} deg), i.e. joints {_fmt_joints(same)}, but "
            f"{'; '.join(viol) or 'that solution is outside the joint limits'} (limits deg: "
            f"{_limits_text(kinematics)}). Without it every joint path to the exit passes tilt = 90 deg. "
            f"To plan it: widen those joint limits; or add waypoints that go around the pole at |tilt| <= "
            f"{keep:.1f} deg; or use on_lock = 'warn' (--on-lock warn), which follows the exact path over "
            f"the top through tilt = 90 deg")


def _scaled_tp(tp, seg_slices, factors):
    """Uniform time scaling of stop-to-stop pieces: x/f^2, u/f^2, dt*f."""
    x, u, dt = tp.x.copy(), tp.u.copy(), tp.dt.copy()
    for (a, b), f in zip(seg_slices, factors):
        if f != 1.0:
            x[a:b + 1] /= f * f
            u[a:b] /= f * f
            dt[a:b] *= f
    return TimeParameterisation(x, u, dt, np.concatenate([[0.0], np.cumsum(dt)]))


def _hermite(q0, q1, d0, d1, h, tau, order):
    """Cubic Hermite piece from q0 to q1 over a parameter interval of length h with end derivatives d0,
    d1 (per unit of the parameter), at tau in [0, 1]: the value (order 0) or its first / second
    derivative per unit of the parameter (order 1 / 2). Shapes broadcast. The one Hermite evaluation
    of the output: the uniform grid (_resample) and Trajectory.sample / sample_velocity between its
    samples, so positions and velocities stay consistent."""
    t2 = tau * tau
    if order == 0:
        t3 = t2 * tau
        return ((2 * t3 - 3 * t2 + 1) * q0 + (t3 - 2 * t2 + tau) * h * d0 + (-2 * t3 + 3 * t2) * q1
                + (t3 - t2) * h * d1)
    if order == 1:
        return (6 * t2 - 6 * tau) / h * (q0 - q1) + (3 * t2 - 4 * tau + 1) * d0 + (3 * t2 - 2 * tau) * d1
    return (12 * tau - 6) / (h * h) * (q0 - q1) + (6 * tau - 4) / h * d0 + (6 * tau - 2) / h * d1


def _resample(s, q, m0, m1, tp, dwell_at, sample_dt):
    """Uniform time grid output: (times, joints, velocities, accelerations, node_times_with_dwell)."""
    n = len(s)
    node_t = tp.node_times.copy()
    # dwell windows: at node w, hold for d seconds
    dw_nodes = sorted(dwell_at.items())
    shift = np.zeros(n)
    for w, d in dw_nodes:
        shift[w + 1:] += d
    node_t_dw = node_t + shift
    T = float(node_t_dw[-1]) + (dwell_at.get(n - 1, 0.0) if n > 0 else 0.0)
    M = max(2, int(math.ceil(T / sample_dt - 1e-9)) + 1) if T > 0 else 1
    times = np.linspace(0.0, T, M)
    # map output times back to the no-dwell time axis
    t_nd = times.copy()
    in_dwell = np.zeros(M, dtype=bool)
    for w, d in dw_nodes:
        start = node_t_dw[w]
        after = times >= start + d
        inside = (times >= start) & ~after
        in_dwell |= inside
        t_nd = np.where(inside, node_t[w] + 0.0 * times, t_nd)
    # undo the shifts for times after each dwell
    tot = np.zeros(M)
    for w, d in dw_nodes:
        tot += np.where(times >= node_t_dw[w] + d, d, 0.0)
    t_nd = np.where(in_dwell, t_nd, times - tot)
    if n < 2:
        j = np.repeat(q[:1], M, axis=0)
        z = np.zeros_like(j)
        return times, j, z, z.copy(), node_t_dw
    t_nd = np.clip(t_nd, 0.0, node_t[-1])
    i = np.clip(np.searchsorted(node_t, t_nd, side="right") - 1, 0, n - 2)
    tau_t = t_nd - node_t[i]
    sd0 = np.sqrt(tp.x[i])
    ui = tp.u[i]
    sdot = np.maximum(sd0 + ui * tau_t, 0.0)
    h = s[i + 1] - s[i]
    ds = np.clip(sd0 * tau_t + 0.5 * ui * tau_t * tau_t, 0.0, h)
    tau = ds / h
    q0, q1 = q[i], q[i + 1]
    a0, a1 = m0[i], m1[i]
    hh, tt = h[:, None], tau[:, None]
    pos = _hermite(q0, q1, a0, a1, hh, tt, 0)
    d1 = _hermite(q0, q1, a0, a1, hh, tt, 1)
    d2 = _hermite(q0, q1, a0, a1, hh, tt, 2)
    vel = d1 * sdot[:, None]
    acc = d2 * (sdot * sdot)[:, None] + d1 * ui[:, None]
    vel[in_dwell] = 0.0
    acc[in_dwell] = 0.0
    # exact end states
    pos[-1] = q[-1]
    vel[0] = vel[-1] = 0.0
    return times, pos, vel, acc, node_t_dw


def plan(waypoints, kinematics, max_velocity, max_accel, *, start_joints=None, interpolation="slerp",
         on_lock="warn", lock_warn_rad=math.radians(15.0), sample_dt=_DEFAULT_SAMPLE_DT) -> Trajectory:
    """Plan a trajectory through orientation waypoints (list of :class:`Waypoint`, quats (w, x, y, z)).

    kinematics: a GimbalKinematics (forward / inverse / lock_margin / within_limits); max_velocity (3,) rad/s
    and max_accel (3,) rad/s^2 per joint [pan, tilt, roll]; start_joints (3,) rad seeds the IK (branch and
    turn continuity; default zeros); interpolation "slerp" (rest at every waypoint) or "smooth" (squad,
    continuous angular velocity); on_lock "warn" | "error" | "avoid"; lock_warn_rad threshold on the lock
    margin; sample_dt: the output grid spacing is <= this (s).

    Returns a Trajectory at rest at both ends whose every output sample satisfies the limits; a
    GimbalLockWarning is issued (and logged) before returning when the plan comes within lock_warn_rad of
    tilt = +-90 deg. Raises GimbalLockRefused for on_lock="error", UnreachableError from the kinematics,
    ValueError for bad arguments.
    """
    if interpolation not in ("slerp", "smooth"):
        raise ValueError(f"interpolation = {interpolation!r}: expected 'slerp' or 'smooth'")
    if on_lock not in _lock.ON_LOCK_POLICIES:
        raise ValueError(f"on_lock = {on_lock!r}: expected one of {list(_lock.ON_LOCK_POLICIES)}")
    if not (sample_dt > 0 and math.isfinite(sample_dt)):
        raise ValueError(f"sample_dt = {sample_dt!r}: expected a positive number of seconds")
    V, A = _check_limits(max_velocity, max_accel)
    wps = list(waypoints)
    if not wps:
        raise ValueError("plan: waypoints is empty; at least one waypoint is needed")
    Q = np.empty((len(wps), 4))
    for i, w in enumerate(wps):
        Q[i] = unit_quat(w.quat, f"quat of waypoint {_wp_name(wps, i)}", stacklevel=2)
    _check_waypoint_times(wps)
    nz = Q[0][np.flatnonzero(np.abs(Q[0]) > 1e-15)[0]]
    if Q[0, 0] < 0 or (Q[0, 0] == 0 and nz < 0):   # canonical first sign: q and -q plan bit-identically
        Q[0] = -Q[0]
    for i in range(1, len(Q)):                # q and -q: the same target, the short arc
        if np.dot(Q[i - 1], Q[i]) < 0:
            Q[i] = -Q[i]
    near = np.zeros(3) if start_joints is None else np.asarray(start_joints, dtype=float).reshape(3)
    _check_waypoints(Q, wps, kinematics)

    M = len(Q)
    path = _Path(Q, interpolation)
    moving = path.angles > 1e-9
    kk, hh, _ = _initial_samples(path, moving)
    extra = dict(avoided=False, max_deviation_rad=0.0, unavoidable=[], notes=[])
    wp_margin = _lock.orientation_lock_margin(Q)
    extra["unavoidable"] = [_wp_name(wps, i) for i in np.flatnonzero(wp_margin < lock_warn_rad)]
    if len(kk):
        near = _fit_turns(path, kk, hh, kinematics, near, extra)
    if len(kk) == 0:                             # no motion at all: a hold
        kk, hh = np.zeros(1, dtype=int), np.zeros(1)
        quats = Q[:1].copy()
        joints = np.asarray(kinematics.inverse(quats, near=near), dtype=float).reshape(-1, 3)
        stop = np.ones(1, dtype=bool)
    else:
        kk, hh, quats, joints, stop = _joint_path(path, kk, hh, kinematics, near, wps, on_lock,
                                                  lock_warn_rad, extra)
    n = len(kk)
    # waypoint node indices: waypoint 0 is node 0, waypoint k+1 the node (k, h = 1) (or, for a segment
    # without rotation, the node of waypoint k)
    wp_idx = [0]
    end_nodes = {int(k): int(i) for i, (k, h) in enumerate(zip(kk, hh)) if h == 1.0 and k >= 0}
    for k in range(M - 1):
        wp_idx.append(end_nodes.get(k, wp_idx[-1]))
    # path parameter s: k + h on the orientation path (one unit per segment: squad is C1 in h), the joint
    # distance (rad) on joint-space bridges; exact Hermite tangents dq/ds from the Jacobian
    if n > 1:
        s, m0, m1 = _parameter_and_tangents(path, kk, hh, quats, joints)
    else:
        s = np.zeros(1)
        m0 = m1 = np.zeros((0, 3))
    stop[0] = stop[-1] = True
    for k in range(M - 1):
        if not moving[k]:
            stop[wp_idx[k + 1]] = True
    if interpolation == "slerp":
        stop[wp_idx] = True
    lock_report_extra = extra

    # --- timing
    tt0 = wps[0].t if wps[0].t is not None else 0.0
    # interval index ranges of the segments
    seg_nodes = [(wp_idx[k], wp_idx[k + 1]) for k in range(M - 1)]
    Vp, Ap = V.copy(), A.copy()
    for attempt in range(6):
        tp = topp(s, joints, m0, m1, Vp, Ap, stop=stop) if n > 1 else \
            TimeParameterisation(np.zeros(1), np.zeros(0), np.zeros(0), np.zeros(1))
        min_t = [float(tp.node_times[b] - tp.node_times[a]) for a, b in seg_nodes]
        tp, dwell_at, reports = _apply_requested_times(
            wps, tt0, seg_nodes, min_t, tp, s, joints, m0, m1, Vp, Ap, stop, interpolation, moving)
        total_s = float(tp.node_times[-1]) + sum(dwell_at.values())
        if total_s > MAX_TRAJECTORY_S:
            raise ValueError(f"plan: the trajectory would take {total_s:.6g} s, more than MAX_TRAJECTORY_S = "
                             f"{MAX_TRAJECTORY_S:g} s (24 h) at these joint limits; split it or raise the limits")
        times, pos, vel, acc, node_t = _resample(s, joints, m0, m1, tp, dwell_at, sample_dt)
        rv = np.abs(vel).max(axis=0) / V
        ra = np.abs(acc).max(axis=0) / A
        worst = max(float(rv.max()), float(ra.max()))
        if worst <= 1.0 + LIMIT_RTOL:
            break
        log.debug("plan: output peaks %s / %s x the limits", rv, ra)
        log.debug("plan: output sample at %.6f x the limits; replanning with reduced limits", worst)
        Vp = Vp / np.maximum(rv, 1.0) * (1 - 1e-6)
        Ap = Ap / np.maximum(ra, 1.0) * (1 - 1e-6)
    else:
        log.warning("plan: output still exceeds the limits by a factor %.6f after replanning", worst)
    wp_times = np.array([node_t[i] for i in wp_idx])
    # dwell segments: the waypoint time is the end of the hold
    for k in range(M - 1):
        if not moving[k]:
            wp_times[k + 1] = wp_times[k] + (reports[k].planned_s)
    quats_out = np.asarray(kinematics.forward(pos), dtype=float).reshape(-1, 4)

    traj = Trajectory(times=times, quats=quats_out, joints=pos, joint_velocities=vel,
                      joint_accelerations=acc, waypoint_times=wp_times, segments=reports,
                      max_velocity=V, max_accel=A, interpolation=interpolation, path_nodes=n)
    # lock analysis on the dense path nodes (exact velocities there) and the output grid
    _finish_lock(traj, kinematics, lock_warn_rad, on_lock, lock_report_extra,
                 dense=(node_t, joints, _node_velocities(tp, m0, m1) if n > 1 else None))
    return traj


def _node_velocities(tp, m0, m1):
    """Joint velocities (n,3) at the path nodes: dq/ds * sdot (the outgoing tangent; the last node's
    incoming one)."""
    d = np.vstack([m0, m1[-1:]])
    return d * np.sqrt(tp.x)[:, None]


def _apply_requested_times(wps, tt0, seg_nodes, min_t, tp, s, joints, m0, m1, V, A, stop, interpolation,
                           moving):
    """Honour requested segment times; returns (tp, dwell_at {node: seconds}, [SegmentReport])."""
    reports = []
    dwell_at: dict[int, float] = {}
    factors = [1.0] * len(seg_nodes)
    planned_clock = 0.0             # planned time of the previous waypoint (slerp: sequential)
    for k, (a, b) in enumerate(seg_nodes):
        w = wps[k + 1]
        if w.duration is not None:
            req = float(w.duration)
        elif w.t is not None:
            req = float(w.t) - tt0 - planned_clock
        else:
            req = None
        mt = min_t[k]
        if not moving[k]:
            planned = max(req, 0.0) if req is not None else 0.0
            dwell_at[b] = dwell_at.get(b, 0.0) + planned
            reports.append(SegmentReport(k + 1, req, planned, bool(req is not None and req < 0), 0.0))
            planned_clock += planned
            continue
        stretched = False
        planned = mt
        if req is not None:
            if req >= mt * (1 + 1e-9):
                planned = req
                factors[k] = req / mt if mt > 0 else 1.0
            else:
                stretched = req < mt * (1 - 1e-6)
        reports.append(SegmentReport(k + 1, req, planned, stretched, mt))
        planned_clock += planned
    if interpolation == "slerp" or all(f == 1.0 for f in factors):
        tp = _scaled_tp(tp, seg_nodes, factors)
    else:
        tp = _smooth_timed(tp, s, joints, m0, m1, V, A, stop, seg_nodes, reports, factors)
    for k, (a, b) in enumerate(seg_nodes):
        if moving[k]:
            reports[k].planned_s = float(tp.node_times[b] - tp.node_times[a])
    return tp, dwell_at, reports


def _smooth_timed(tp, s, joints, m0, m1, V, A, stop, seg_nodes, reports, factors):
    """Smooth mode: cap sdot inside each segment that must be slower, so it takes its requested time.

    The caps start from a cheap model (the time-optimal profile clipped at the cap), then all segments
    are corrected together from full TOPP runs with a multiplicative update (segment time ~ 1/cap),
    a handful of runs in all. Neighbouring segments keep their own speeds; their times may grow a
    little where the ramps into a cap reach them (reported, since planned_s is measured).
    """
    targets = [(k, r.requested_s) for k, r in enumerate(reports)
               if factors[k] != 1.0 and r.requested_s is not None and seg_nodes[k][1] - seg_nodes[k][0] >= 2]
    if not targets:
        return tp
    n = len(s)
    h = np.diff(s)
    # cheap model, all segments at once: sdot = min(optimal, c_k); bisect log c_k to the requested time
    seg_iv = np.concatenate([np.arange(seg_nodes[k][0], seg_nodes[k][1]) for k, _ in targets])
    seg_id = np.concatenate([np.full(seg_nodes[k][1] - seg_nodes[k][0], j) for j, (k, _) in enumerate(targets)])
    req_arr = np.array([r for _, r in targets])
    sq = np.sqrt(tp.x)
    hs = h[seg_iv]
    lo = np.full(len(targets), 1e-9)
    hi = np.maximum(np.array([sq[seg_nodes[k][0]:seg_nodes[k][1] + 1].max() for k, _ in targets]), 2e-9)
    for _ in range(50):
        c = np.sqrt(lo * hi)
        cc = c[seg_id]
        v0 = np.minimum(sq[seg_iv], cc)
        v1 = np.minimum(sq[seg_iv + 1], cc)
        t = np.bincount(seg_id, weights=2 * hs / np.maximum(v0 + v1, 1e-300), minlength=len(targets))
        slow = t > req_arr
        lo = np.where(slow, c, lo)
        hi = np.where(slow, hi, c)
    caps = {k: float(hi[j]) for j, (k, _) in enumerate(targets)}
    best = tp
    for _ in range(12):
        x_cap = np.full(n, np.inf)
        for k, _req in targets:
            a, b = seg_nodes[k]
            x_cap[a + 1:b] = caps[k] ** 2
        best = topp(s, joints, m0, m1, V, A, stop=stop, x_cap=x_cap, check_interior=False)
        done = True
        for k, req in targets:
            a, b = seg_nodes[k]
            t = float(best.node_times[b] - best.node_times[a])
            if abs(t - req) > 1e-6 * req + 1e-6:
                done = False
                caps[k] *= t / req
        if done:
            break
    # the final profile with the interior limit check, fixed locally so the segment times stay put
    return topp(s, joints, m0, m1, V, A, stop=stop, x_cap=x_cap, interior_fix="tighten")


def _finish_lock(traj, kinematics, threshold, on_lock, extra, dense):
    rep = _lock.analyse(traj.times, traj.joints, traj.joint_velocities, kinematics, threshold)
    if dense is not None and dense[2] is not None:
        node_t, nj, nv = dense
        rep_d = _lock.analyse(node_t, nj, nv, kinematics, threshold)
        # the minimum over both sample sets, reported at the first time either comes within
        # MIN_MARGIN_TOL_RAD of it (equal passes: the first, not the one a grid hit a hair closer)
        rep.min_margin_rad, rep.min_margin_time_s = _lock.first_time_near_min(
            np.concatenate([traj.times, node_t]),
            np.concatenate([kinematics.lock_margin(traj.joints), kinematics.lock_margin(nj)]))
        if rep_d.windows:
            rep.windows = rep_d.windows if len(rep_d.windows) >= len(rep.windows) else rep.windows
            # peak rates: the larger of dense-node and output estimates in each window
    rep.policy = on_lock
    rep.avoided = extra["avoided"]
    rep.max_deviation_rad = extra["max_deviation_rad"]
    rep.unavoidable = extra["unavoidable"]
    rep.notes = list(extra.get("notes", []))
    rep.tilt_limits_rad = (float(kinematics.lower_rad[1]), float(kinematics.upper_rad[1]))
    traj.lock = rep
    if rep.near_lock:
        msg = rep.warn_message()
        if on_lock == "error":
            log.error("%s", msg)
            raise GimbalLockRefused(msg + " (on_lock = 'error': plan refused)")
        log.warning("%s", msg)
        warnings.warn(msg, GimbalLockWarning, stacklevel=3)


def plan_move(start_joints, target_quat, kinematics, max_velocity, max_accel, *, duration=None,
              on_lock="warn", lock_warn_rad=math.radians(15.0), sample_dt=_DEFAULT_SAMPLE_DT) -> Trajectory:
    """Slerp from the orientation of start_joints (3,) rad to target_quat (4,) (w, x, y, z), for goto/move_to.

    duration (s): requested time (stretched and reported if infeasible). See :func:`plan`.
    """
    start = np.asarray(start_joints, dtype=float).reshape(3)
    q0 = np.asarray(kinematics.forward(start), dtype=float).reshape(4)
    wps = [Waypoint(q0, t=0.0, label="start"), Waypoint(target_quat, duration=duration, label="target")]
    traj = plan(wps, kinematics, max_velocity, max_accel, start_joints=start, interpolation="slerp",
                on_lock=on_lock, lock_warn_rad=lock_warn_rad, sample_dt=sample_dt)
    return traj


def plan_joint_move(start_joints, target_joints, max_velocity, max_accel, *, sample_dt=_DEFAULT_SAMPLE_DT,
                    kinematics=None) -> Trajectory:
    """Straight line in joint space, time-optimal synchronised trapezoid (or triangle) under per-joint limits.

    start_joints, target_joints (3,) rad; max_velocity (3,) rad/s; max_accel (3,) rad/s^2. Along the line
    q = q0 + s D, s in [0, 1], the limits become sdot <= min_j vmax_j/|D_j| and sddot <= min_j amax_j/|D_j|,
    so the optimum is the 1-D trapezoid in s. quats are filled when `kinematics` is given (else NaN).
    The returned Trajectory has no lock report (lock = None) unless kinematics is given.
    """
    V, A = _check_limits(max_velocity, max_accel)
    q0 = np.asarray(start_joints, dtype=float).reshape(3)
    q1 = np.asarray(target_joints, dtype=float).reshape(3)
    D = q1 - q0
    absd = np.abs(D)
    if not np.any(absd > 0):
        T = 0.0
        times = np.zeros(1)
        s = np.zeros(1)
        sd = np.zeros(1)
        sdd = np.zeros(1)
    else:
        with np.errstate(divide="ignore"):
            vs = float(np.min(V / absd))
            as_ = float(np.min(A / absd))
        if vs * vs / as_ < 1.0:           # trapezoid: accelerate to vs, cruise, decelerate
            ta = vs / as_
            T = 1.0 / vs + ta
        else:                             # triangle
            ta = math.sqrt(1.0 / as_)
            vs = as_ * ta
            T = 2.0 * ta
        if not T <= MAX_TRAJECTORY_S:
            raise ValueError(f"plan_joint_move: the move would take {T:.6g} s, more than MAX_TRAJECTORY_S = "
                             f"{MAX_TRAJECTORY_S:g} s (24 h): max_velocity = {V.tolist()} rad/s, max_accel = "
                             f"{A.tolist()} rad/s^2 are too small for this move")
        M = max(2, int(math.ceil(T / sample_dt - 1e-9)) + 1)
        times = np.linspace(0.0, T, M)
        t = times
        s = np.where(t < ta, 0.5 * as_ * t * t,
                     np.where(t <= T - ta, 0.5 * as_ * ta * ta + vs * (t - ta),
                              1.0 - 0.5 * as_ * (T - t) ** 2))
        sd = np.where(t < ta, as_ * t, np.where(t <= T - ta, vs, as_ * (T - t)))
        sdd = np.where(t < ta, as_, np.where(t <= T - ta, 0.0, -as_))
        s[-1] = 1.0
        sd[0] = sd[-1] = 0.0
    joints = q0 + s[:, None] * D
    vel = sd[:, None] * D
    acc = sdd[:, None] * D
    if kinematics is not None:
        quats = np.asarray(kinematics.forward(joints), dtype=float).reshape(-1, 4)
    else:
        quats = np.full((len(times), 4), np.nan)
    traj = Trajectory(times=times, quats=quats, joints=joints, joint_velocities=vel, joint_accelerations=acc,
                      waypoint_times=np.array([0.0, float(times[-1])]),
                      segments=[SegmentReport(1, None, float(times[-1]), False, float(times[-1]))],
                      max_velocity=V, max_accel=A, interpolation="joint")
    if kinematics is not None:
        traj.lock = _lock.analyse(times, joints, vel, kinematics, math.radians(15.0))
    return traj
