"""The planner: orientation waypoints -> a time-optimal, limit-respecting joint trajectory, with its report.

:func:`plan` canonicalises and checks the waypoints, builds the orientation path (paths), the joint path
(jointpath: IK, bridges, the lock policy's detours), times it (timing: time-optimal, requested segment
times honoured or stretched; at rest at every corner of the joint path), resamples it on a uniform grid,
verifies the samples and every path interval against the limits, and returns a
:class:`~gimbalctl.planning.types.Trajectory` whose frozen ``report`` holds every finding. It raises only
for refusals (bad input, an unreachable waypoint, a lock policy that refuses). It issues each finding
that needs attention exactly once, here, as a warning (``PlanReport.warnings``): ``GimbalLockWarning``
near lock, ``PlanWarning`` for a large joint-space bridge. :func:`plan_move` is one slerp from a joint
state; :func:`plan_joint_move` a straight line in joint space. Pipeline and rules: docs/planning.md.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from gimbalctl import lock as _lock
from gimbalctl.kinematics import GimbalKinematics
from gimbalctl.planning import output, smooth, timing
from gimbalctl.planning.jointpath import (
    Findings,
    build_joint_path,
    check_joint_waypoints,
    check_waypoints,
    parameter_and_tangents,
)
from gimbalctl.planning.paths import INTERPOLATIONS, OrientationPath
from gimbalctl.planning.types import (
    LIMIT_RTOL,
    MAX_TRAJECTORY_S,
    BoolArray,
    FloatArray,
    MoveWaypoints,
    PlanReport,
    SegmentReport,
    TimedPath,
    Trajectory,
    Waypoint,
    check_limits,
    check_waypoint_times,
    wp_name,
    wp_ref,
)
from gimbalctl.rotation import unit_quat

log = logging.getLogger(__name__)

__all__ = ["plan", "plan_move", "plan_joint_move", "DEFAULT_SAMPLE_DT"]

DEFAULT_SAMPLE_DT = 0.01
_DEFAULT_LOCK_WARN_RAD = math.radians(15.0)


def _issue(report: PlanReport, stacklevel: int) -> None:
    """The one place the planner's findings become warnings (see the module docstring)."""
    for category, text in report.warnings():
        warnings.warn(text, category, stacklevel=stacklevel + 1)


def plan(waypoints: Sequence[Waypoint], kinematics: GimbalKinematics, max_velocity: npt.ArrayLike,
         max_accel: npt.ArrayLike, *, start_joints: npt.ArrayLike | None = None, interpolation: str = "slerp",
         on_lock: str = "warn", lock_warn_rad: float = _DEFAULT_LOCK_WARN_RAD,
         sample_dt: float = DEFAULT_SAMPLE_DT) -> Trajectory:
    """Plan a trajectory through waypoints: orientations (quats scalar-first (w, x, y, z)) or exact joints.

    kinematics: the gimbal's GimbalKinematics; max_velocity (3,) rad/s and max_accel (3,) rad/s^2 per
    joint [pan, tilt, roll]; start_joints (3,) rad seeds the IK (branch and turn continuity; default
    zeros); interpolation "slerp" (rest at every waypoint) or "smooth" (squad, continuous angular
    velocity); on_lock a registered lock policy (``gimbalctl.lock.POLICIES``); lock_warn_rad the lock
    margin threshold; sample_dt the largest output grid spacing (s). A joint waypoint (``Waypoint.joints``)
    is reached at exactly its joints, at rest, by a straight joint-space move from the previous waypoint;
    the orientation segments after it continue from those joints (docs/planning.md).

    Returns a Trajectory at rest at both ends that satisfies the limits: every output sample, and the
    exact trajectory between them (``Trajectory.sample`` at any time: the velocity and acceleration peaks
    of every path interval are checked in closed form, ``timing.interval_peaks``). Raises
    GimbalLockRefused when the policy refuses, UnreachableError naming an unreachable waypoint,
    ValueError for bad arguments.
    """
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation = {interpolation!r}: expected 'slerp' or 'smooth'")
    policy = _lock.policy(on_lock)
    if not (sample_dt > 0 and math.isfinite(sample_dt)):
        raise ValueError(f"sample_dt = {sample_dt!r}: expected a positive number of seconds")
    V, A = check_limits(max_velocity, max_accel)
    wps = MoveWaypoints(waypoints) if isinstance(waypoints, MoveWaypoints) else list(waypoints)
    if not wps:
        raise ValueError("plan: waypoints is empty; at least one waypoint is needed")
    Q = np.empty((len(wps), 4))
    for i, w in enumerate(wps):
        if w.joints is not None:
            Q[i] = np.asarray(kinematics.forward(w.joints), dtype=float).reshape(4)
        else:
            Q[i] = unit_quat(w.quat, f"quat of {wp_ref(wps, i)}", stacklevel=2)
    check_waypoint_times(wps)
    check_joint_waypoints(wps, kinematics)
    nz = Q[0][np.flatnonzero(np.abs(Q[0]) > 1e-15)[0]]
    if Q[0, 0] < 0 or (Q[0, 0] == 0 and nz < 0):   # canonical first sign: q and -q plan bit-identically
        Q[0] = -Q[0]
    for i in range(1, len(Q)):                # q and -q: the same target, the short arc
        if np.dot(Q[i - 1], Q[i]) < 0:
            Q[i] = -Q[i]
    near = np.zeros(3) if start_joints is None else np.asarray(start_joints, dtype=float).reshape(3)
    check_waypoints(Q, wps, kinematics)

    M = len(Q)
    joint_wp = np.array([w.joints is not None for w in wps], dtype=bool)
    joint_seg = joint_wp[1:]                      # segment k goes into a joint waypoint: a joint-space move
    # squad ends where the orientation path does: at joint waypoints and where a joint segment starts
    path = OrientationPath(Q, interpolation, breaks=joint_wp | np.append(joint_seg, False))
    moving = (path.angles > 1e-9) & ~joint_seg    # joint segments: decided by build_joint_path
    found = Findings()
    wp_margin = GimbalKinematics.orientation_lock_margin(Q)
    unavoidable = tuple(wp_name(wps, int(i)) for i in np.flatnonzero(wp_margin < lock_warn_rad))
    kk, hh, quats, joints, stop, moving = build_joint_path(path, Q, wps, kinematics, near, moving, policy,
                                                           lock_warn_rad, found, V, A,
                                                           note_start=start_joints is not None)
    n = len(kk)
    # waypoint node indices: waypoint 0 is node 0, waypoint k+1 the node (k, h = 1) (or, for a segment
    # without rotation, the node of waypoint k)
    wp_idx = [0]
    ends = np.flatnonzero((hh == 1.0) & (kk >= 0))
    end_nodes = dict(zip(kk[ends].tolist(), ends.tolist()))    # the last node of each k
    for k in range(M - 1):
        wp_idx.append(end_nodes.get(k, wp_idx[-1]))
    # path parameter s: k + h on the orientation path (one unit per segment: squad is C1 in h), the joint
    # distance (rad) on joint-space bridges; exact Hermite tangents dq/ds from the Jacobian
    if n > 1:
        s, m0, m1 = parameter_and_tangents(path, kk, hh, quats, joints)
    else:
        s = np.zeros(1)
        m0 = m1 = np.zeros((0, 3))
    del kk, hh, quats                            # not needed further: ~50 B per path node
    stop[0] = stop[-1] = True
    if n > 1:
        stop |= timing.corners(m0, m1)           # a turn of the joint path (bridge ends): at rest there
    for k in range(M - 1):
        if not moving[k]:
            stop[wp_idx[k + 1]] = True
    if interpolation == "slerp":
        stop[wp_idx] = True
    for j in np.flatnonzero(joint_seg).tolist():  # a joint segment is rest to rest (so are holds)
        stop[wp_idx[j]] = stop[wp_idx[j + 1]] = True

    # --- timing
    tt0 = wps[0].t if wps[0].t is not None else 0.0
    seg_nodes = [(wp_idx[k], wp_idx[k + 1]) for k in range(M - 1)]
    Vp, Ap = V.copy(), A.copy()
    for _attempt in range(6):
        solver = timing.Solver(timing.Rows(s, joints, m0, m1, Vp, Ap)) if n > 1 else None
        tp = timing.topp(s, joints, m0, m1, Vp, Ap, stop=stop, solver=solver) if n > 1 else \
            timing.TimeParameterisation(np.zeros(1), np.zeros(0), np.zeros(0), np.zeros(1))
        min_t = [float(tp.node_times[b] - tp.node_times[a]) for a, b in seg_nodes]
        tp, dwell_at, reports = _apply_requested_times(
            wps, tt0, seg_nodes, min_t, tp, s, joints, m0, m1, Vp, Ap, stop, interpolation, moving, solver)
        del solver                               # its rows: ~240 B per path node
        total_s = float(tp.node_times[-1]) + sum(dwell_at.values())
        if total_s > MAX_TRAJECTORY_S:
            raise ValueError(f"plan: the trajectory would take {total_s:.6g} s, more than MAX_TRAJECTORY_S = "
                             f"{MAX_TRAJECTORY_S:g} s (24 h) at these joint limits; split it or raise the limits")
        timed = timing.timed_path(s, joints, m0, m1, tp, dwell_at)
        grid = output.SampleGrid(timed, output.grid_size(timed.duration, sample_dt), kinematics)
        peak_v, peak_a, margins = output.verify(grid, margins=True)    # one pass, in blocks: no sample arrays
        rv, ra = peak_v / V, peak_a / A
        if n > 1:                                # and between the samples: sample() is exact at any time
            iv, ia = timing.interval_peaks(s, joints, m0, m1, tp, V, A)
            rv, ra = np.maximum(rv, iv.max(axis=0)), np.maximum(ra, ia.max(axis=0))
            del iv, ia
        worst = max(float(rv.max()), float(ra.max()))
        if worst <= 1.0 + LIMIT_RTOL:
            break
        log.debug("plan: output sample at %.6f x the limits; replanning with reduced limits", worst)
        # the output peak responds to the limit by about half of a change (the interior checks and the
        # resampling): the square of the excess, so one replan usually suffices
        Vp = Vp / np.maximum(rv, 1.0) ** 2 * (1 - 1e-6)
        Ap = Ap / np.maximum(ra, 1.0) ** 2 * (1 - 1e-6)
    else:
        log.warning("plan: output still exceeds the limits by a factor %.6f after replanning", worst)
    node_t = timed.node_times_with_dwell
    wp_times = np.array([node_t[i] for i in wp_idx])
    # dwell segments: the waypoint time is the end of the hold
    for k in range(M - 1):
        if not moving[k]:
            wp_times[k + 1] = wp_times[k] + (reports[k].planned_s)
    for k in range(M - 1):                       # an absolute t: how late the waypoint is reached
        t_k = wps[k + 1].t
        if t_k is not None:
            late = float(wp_times[k + 1]) - (float(t_k) - tt0)
            reports[k] = replace(reports[k], late_s=late if late > 1e-9 else 0.0)
    # lock analysis on the output grid and the dense path nodes (exact velocities there)
    assert margins is not None
    dense = None
    dense_windows: tuple[_lock.LockWindow, ...] = ()
    if n > 1:
        rep_d = _lock.analyse(node_t, joints, _node_velocities(tp, m0, m1), kinematics, lock_warn_rad)
        dense, dense_windows = (node_t, np.asarray(kinematics.lock_margin(joints), dtype=float)), rep_d.windows
    lock_rep = output.grid_lock_report(grid, margins, lock_warn_rad, dense, dense_windows)
    del margins
    lock_rep = lock_rep.replace(policy=policy.name, avoided=found.avoided,
                                max_deviation_rad=found.max_deviation_rad, unavoidable=unavoidable,
                                tilt_limits_rad=(float(kinematics.lower_rad[1]), float(kinematics.upper_rad[1])))
    report = PlanReport(lock=lock_rep, notes=tuple(found.notes), bridges=tuple(found.bridges),
                        segments=tuple(reports))
    policy.judge(lock_rep)                       # raises for a refusing policy, before anything is returned
    _issue(report, stacklevel=2)
    return Trajectory(grid=grid, peaks=(peak_v, peak_a), waypoint_times=wp_times, report=report, max_velocity=V,
                      max_accel=A, interpolation=interpolation, path_nodes=n, timed=timed)


def _node_velocities(tp: timing.TimeParameterisation, m0: FloatArray, m1: FloatArray) -> FloatArray:
    """Joint velocities (n,3) at the path nodes: dq/ds * sdot (the outgoing tangent; the last node's
    incoming one)."""
    d = np.vstack([m0, m1[-1:]])
    out: FloatArray = d * np.sqrt(tp.x)[:, None]
    return out


def _apply_requested_times(wps: Sequence[Waypoint], tt0: float, seg_nodes: list[tuple[int, int]],
                           min_t: list[float], tp: timing.TimeParameterisation, s: FloatArray, joints: FloatArray,
                           m0: FloatArray, m1: FloatArray, V: FloatArray, A: FloatArray, stop: BoolArray,
                           interpolation: str, moving: BoolArray, solver: timing.Solver | None = None
                           ) -> tuple[timing.TimeParameterisation, dict[int, float], list[SegmentReport]]:
    """Honour requested segment times; returns (tp, dwell_at {node: seconds}, [SegmentReport])."""
    reports: list[SegmentReport] = []
    dwell_at: dict[int, float] = {}
    factors = [1.0] * len(seg_nodes)
    planned_clock = 0.0             # planned time of the previous waypoint (slerp: sequential)
    written: float | None = tt0     # the previous waypoint's time as written (None: the file gives none)
    for k, (_a, b) in enumerate(seg_nodes):
        w = wps[k + 1]
        req: float | None           # as written
        target: float | None        # what is aimed for: an absolute t makes up earlier stretching
        if w.duration is not None:
            req = target = float(w.duration)
            written = None if written is None else written + req
        elif w.t is not None:
            target = float(w.t) - tt0 - planned_clock
            req = target if written is None else float(w.t) - written
            written = float(w.t)
        else:
            req = target = written = None
        mt = min_t[k]
        joint = w.joints is not None
        if not moving[k]:
            planned = max(target, 0.0) if target is not None else 0.0
            dwell_at[b] = dwell_at.get(b, 0.0) + planned
            reports.append(SegmentReport(k + 1, req, planned, bool(target is not None and target < 0), 0.0,
                                         target_s=target, joint_space=joint))
            planned_clock += planned
            continue
        stretched = False
        planned = mt
        if target is not None:
            if target >= mt * (1 + 1e-9):
                planned = target
                factors[k] = target / mt if mt > 0 else 1.0
            else:
                stretched = target < mt * (1 - 1e-6)
        reports.append(SegmentReport(k + 1, req, planned, stretched, mt, target_s=target, joint_space=joint))
        planned_clock += planned
    capped = not (interpolation == "slerp" or all(f == 1.0 for f in factors))
    if capped:
        tp = smooth.smooth_timed(tp, s, joints, m0, m1, V, A, stop, seg_nodes, reports, factors, solver)
    else:
        tp = timing.scaled(tp, seg_nodes, factors)
    for k, (a, b) in enumerate(seg_nodes):
        if not moving[k]:
            continue
        r = reports[k]
        planned = float(tp.node_times[b] - tp.node_times[a])
        if capped and r.target_s is not None:
            # the segments of a smooth path are timed together (speed caps, interior checks): judge the
            # measured time. Within smooth.MET_RTOL the target is met; longer is stretched; and a
            # feasible time below the uncapped profile's estimate is a smaller minimum feasible time.
            req = r.target_s
            stretched = planned > req * (1 + smooth.MET_RTOL)
            mf = r.min_feasible_s if r.min_feasible_s is None else min(r.min_feasible_s, planned)
            reports[k] = replace(r, planned_s=planned, stretched=stretched, min_feasible_s=mf)
        else:
            reports[k] = replace(r, planned_s=planned)
    return tp, dwell_at, reports


def plan_move(start_joints: npt.ArrayLike, target_quat: npt.ArrayLike, kinematics: GimbalKinematics,
              max_velocity: npt.ArrayLike, max_accel: npt.ArrayLike, *, duration: float | None = None,
              on_lock: str = "warn", lock_warn_rad: float = _DEFAULT_LOCK_WARN_RAD,
              sample_dt: float = DEFAULT_SAMPLE_DT) -> Trajectory:
    """Slerp from the orientation of start_joints (3,) rad to target_quat (4,) (w, x, y, z), for goto/move_to.

    duration (s): requested time (stretched and reported if infeasible). See :func:`plan`. Messages name the
    two waypoints "the start" and "the target" and the segment "the move" (:class:`MoveWaypoints`).
    """
    start = np.asarray(start_joints, dtype=float).reshape(3)
    q0 = np.asarray(kinematics.forward(start), dtype=float).reshape(4)
    wps = MoveWaypoints([Waypoint(q0, t=0.0, label="start"),                # messages: "the start", "the target"
                         Waypoint(target_quat, duration=duration, label="target")])
    return plan(wps, kinematics, max_velocity, max_accel, start_joints=start, interpolation="slerp",
                on_lock=on_lock, lock_warn_rad=lock_warn_rad, sample_dt=sample_dt)


def plan_joint_move(start_joints: npt.ArrayLike, target_joints: npt.ArrayLike, max_velocity: npt.ArrayLike,
                    max_accel: npt.ArrayLike, *, sample_dt: float = DEFAULT_SAMPLE_DT,
                    kinematics: GimbalKinematics | None = None, on_lock: str = "warn",
                    lock_warn_rad: float = _DEFAULT_LOCK_WARN_RAD, duration: float | None = None) -> Trajectory:
    """Straight line in joint space, time-optimal synchronised trapezoid (or triangle) under per-joint limits.

    start_joints, target_joints (3,) rad; max_velocity (3,) rad/s; max_accel (3,) rad/s^2. Along q = q0 + s D,
    s in [0, 1], the limits become sdot <= min_j vmax_j/|D_j| and sddot <= min_j amax_j/|D_j|: the optimum
    is the 1-D trapezoid in s. ``duration``: a longer requested time slows it uniformly (velocity / c,
    acceleration / c^2). With ``kinematics`` the quats are filled and the lock policy ``on_lock`` judges
    the move as :func:`plan` does (warning or refusal); without it quats are NaN and there is no lock report.
    """
    V, A = check_limits(max_velocity, max_accel)
    policy = _lock.policy(on_lock)
    q0 = np.asarray(start_joints, dtype=float).reshape(3)
    q1 = np.asarray(target_joints, dtype=float).reshape(3)
    timed = _trapezoid(q0, q1, V, A)
    if duration is not None and 0 < timed.duration < duration:
        c = duration / timed.duration
        timed = _trapezoid(q0, q1, V / c, A / (c * c))
    T = timed.duration
    times = np.linspace(0.0, T, max(2, int(math.ceil(T / sample_dt - 1e-9)) + 1)) if T > 0 else np.zeros(1)
    joints, vel, acc = timed.evaluate(times)
    seg = SegmentReport(1, duration, float(times[-1]), bool(duration is not None and duration < times[-1] - 1e-9),
                        float(times[-1]), target_s=duration, joint_space=True)
    if kinematics is None:
        quats = np.full((len(times), 4), np.nan)
        report = PlanReport(lock=None, segments=(seg,))
    else:
        quats = np.asarray(kinematics.forward(joints), dtype=float).reshape(-1, 4)
        lock_rep = _lock.analyse(times, joints, vel, kinematics, lock_warn_rad).replace(
            policy=policy.name,
            tilt_limits_rad=(float(kinematics.lower_rad[1]), float(kinematics.upper_rad[1])))
        report = PlanReport(lock=lock_rep, segments=(seg,))
        policy.judge(lock_rep)
        _issue(report, stacklevel=2)
    return Trajectory(times=times, quats=quats, joints=joints, joint_velocities=vel, joint_accelerations=acc,
                      waypoint_times=np.array([0.0, float(times[-1])]), report=report,
                      max_velocity=V, max_accel=A, interpolation="joint", path_nodes=len(timed.s), timed=timed)


def _trapezoid(q0: FloatArray, q1: FloatArray, V: FloatArray, A: FloatArray) -> TimedPath:
    """The time-optimal rest-to-rest move s: 0 -> 1 along the joint line q0 + s (q1 - q0), exactly: a path
    of straight intervals (accelerate at the limit, cruise at it, decelerate; or a triangle)."""
    D = q1 - q0
    absd = np.abs(D)
    if not np.any(absd > 0):
        z = np.zeros(1)
        return TimedPath(z, q0[None].copy(), np.zeros((0, 3)), np.zeros((0, 3)), z.copy(), np.zeros(0), z.copy())
    with np.errstate(divide="ignore"):
        vs = float(np.min(V / absd))
        as_ = float(np.min(A / absd))
    if vs * vs / as_ < 1.0:           # trapezoid: accelerate to vs, cruise, decelerate
        ta = vs / as_
        T = 1.0 / vs + ta
        sa = 0.5 * vs * ta
        s = np.array([0.0, sa, 1.0 - sa, 1.0])
        x, u, dt = np.array([0.0, vs * vs, vs * vs, 0.0]), np.array([as_, 0.0, -as_]), [ta, T - 2 * ta, ta]
    else:                             # triangle
        ta = math.sqrt(1.0 / as_)
        T = 2.0 * ta
        s = np.array([0.0, 0.5, 1.0])
        x, u, dt = np.array([0.0, as_, 0.0]), np.array([as_, -as_]), [ta, ta]
    if not T <= MAX_TRAJECTORY_S:
        raise ValueError(f"plan_joint_move: the move would take {T:.6g} s, more than MAX_TRAJECTORY_S = "
                         f"{MAX_TRAJECTORY_S:g} s (24 h): max_velocity = {V.tolist()} rad/s, max_accel = "
                         f"{A.tolist()} rad/s^2 are too small for this move")
    q = q0 + s[:, None] * D
    q[-1] = q1
    m = np.tile(D, (len(s) - 1, 1))
    return TimedPath(s, q, m, m.copy(), x, u, np.concatenate([[0.0], np.cumsum(dt)]))
