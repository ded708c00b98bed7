"""The streaming loop behind ``Gimbal.execute``: a planned Trajectory to the wire, through the governor.

One cycle per period on the gimbal's clock: read the servos, check them against what the goals actually
sent let them reach (hardware error, tracking, stall), send the next goal (``PathFollower`` ->
``Governor.admit``). Pre-move to the first sample, play, settle. A cycle past ``LATE_FACTOR`` periods is
host lateness (counted; a stall beyond ``config.host_stall_limit_s`` raises HostLateError), never a servo
fault and never a catch-up. On any exception (a fault, Ctrl-C, SIGTERM, SIGHUP) every axis decelerates
from the state it is in within its acceleration limit (``StopRamp``, inside ``interrupts.protected``),
holds, the record is closed, and the exception is re-raised. Records stream to disk as rows are made.
Memory per cycle is constant. Details and measurements: docs/controller.md, docs/governor.md.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gimbalctl import interrupts
from gimbalctl.clock import steady_gc
from gimbalctl.errors import (
    BusStateError,
    CommError,
    GimbalError,
    HostLateError,
    ServoFaultError,
    StallError,
    TrackingError,
    UnreachableError,
)
from gimbalctl.governor import Approach, Governor, MotionLimits, PathFollower, StopRamp
from gimbalctl.planning import plan_joint_move
from gimbalctl.quat import Quat, angle, chain
from gimbalctl.records import RecordWriter
from gimbalctl.rotation import quat_angle

log = logging.getLogger("gimbalctl.controller")

__all__ = ["PlaybackResult", "PlaybackProgress", "RECORD_COLUMNS", "run", "stop_now", "check_rate", "MIN_RATE_HZ",
           "MAX_STEP_DEG"]

RECORD_COLUMNS = ["t_s", "phase",
                  "cmd_pan_deg", "cmd_tilt_deg", "cmd_roll_deg",
                  "act_pan_deg", "act_tilt_deg", "act_roll_deg",
                  "cmd_w", "cmd_x", "cmd_y", "cmd_z", "tracking_error_deg"]
#: The slowest rate accepted: at ``rate`` Hz one goal step may be max_velocity / rate, which the servo
#: runs as one jump at full speed; at least MIN_RATE_HZ and so that no step exceeds MAX_STEP_DEG.
MIN_RATE_HZ = 10.0
MAX_STEP_DEG = 12.0
MAX_RATE_HZ = 1000.0
SETTLE_S = 1.0
_ON_END_RAD = 1e-6          # a phase's last goal this close to its final sample is on it
#: > half a tick (0.044 deg: a goal off a tick cannot be reached closer) plus margin
SETTLE_TOL_DEG = 0.06


@dataclass
class PlaybackResult:
    """What one execute did; angles in degrees, times in seconds of the gimbal's clock.

    verdict: "ok", "degraded: ..." (the host was late, the trajectory was slowed) or "failed: ..." (a
    waypoint missed by more than the tracking tolerance). late_cycles / worst_late_s: cycles the host ran
    past 1.5 periods and the longest stall beyond one period; guard_clamps: goals the governor had to
    change (0 for a plan that is feasible); scaled_cycles: cycles the trajectory ran slower than planned.
    """

    cycles: int
    overruns: int
    max_tracking_error_deg: float
    waypoint_errors_deg: list[float]
    final_error_deg: float
    record_path: str | None
    rate_hz: float
    elapsed_s: float
    premove_s: float
    late_cycles: int = 0
    worst_late_s: float = 0.0
    guard_clamps: int = 0
    scaled_cycles: int = 0
    aborted: bool = False
    verdict: str = "ok"

    @property
    def max_waypoint_error_deg(self) -> float:
        return max(self.waypoint_errors_deg) if self.waypoint_errors_deg else float("nan")


@dataclass(frozen=True)
class PlaybackProgress:
    """Passed to the ``progress`` callback once per cycle (``t_s`` = trajectory time of the cycle)."""

    t_s: float
    duration_s: float
    phase: str
    cycle: int
    tracking_error_deg: float
    joints_deg: tuple[float, ...]


class _Waypoints:
    """Online waypoint errors: per waypoint, the smallest orientation error of the measured pose over the
    cycles near its trajectory time, and the error of the measured joints interpolated to that time."""

    def __init__(self, trajectory: Any, kinematics: Any, period: float) -> None:
        self.kin = kinematics
        self.times = np.asarray(getattr(trajectory, "waypoint_times", [0.0, trajectory.duration]), float)
        qs = [np.asarray(trajectory.sample_quat(float(t)), float) for t in self.times]
        if any(np.isnan(q).any() for q in qs):  # a joint move planned without kinematics
            qs = [kinematics.forward(trajectory.sample(float(t))) for t in self.times]
        self.q: list[Quat] = [(float(q[0]), float(q[1]), float(q[2]), float(q[3])) for q in qs]
        n = len(self.times)
        self.lo = np.empty(n)
        self.hi = np.empty(n)
        for i, tw in enumerate(self.times):
            before = 0.5 * (tw - self.times[i - 1]) if i > 0 else period
            after = 0.5 * (self.times[i + 1] - tw) if i + 1 < n else math.inf
            self.lo[i] = tw - min(before, 0.5) - 1e-9
            self.hi[i] = tw + min(after, 0.5) + 1e-9 if i + 1 < n else math.inf
        self.best = [math.inf] * n
        self.prev: tuple[float, list[float]] | None = None
        self._t, self._lo, self._hi = self.times.tolist(), self.lo.tolist(), self.hi.tolist()
        self._first = 0           # waypoints before it are done (their windows end before the present)

    def update(self, tau: float, joints: list[float], q_act: Quat) -> None:
        """One cycle's measured joints (rad) and attitude at trajectory time ``tau`` (scalar maths: no
        temporaries; only the waypoints near ``tau`` are looked at)."""
        n = len(self._t)
        while self._first < n and self._hi[self._first] < tau:
            self._first += 1
        i = self._first
        while i < n and self._lo[i] <= tau:
            if tau <= self._hi[i]:
                self.best[i] = min(self.best[i], angle(q_act, self.q[i]))
            i += 1
        if self.prev is not None and self.prev[0] < tau:
            t0, j0 = self.prev
            for i in range(self._first, n):
                tw = self._t[i]
                if tw > tau:
                    break
                if tw >= t0:
                    f = (tw - t0) / (tau - t0)
                    q = chain(*(a + f * (b - a) for a, b in zip(j0, joints)))
                    self.best[i] = min(self.best[i], angle(q, self.q[i]))
        self.prev = (tau, list(joints))

    def errors_deg(self) -> list[float]:
        return [math.degrees(b) for b in self.best if math.isfinite(b)]


@dataclass
class _Run:
    gimbal: Any
    gov: Governor
    period: float
    record: RecordWriter | None
    progress: Callable[[PlaybackProgress], Any] | None
    duration: float
    waypoints: _Waypoints | None = None
    cycles: int = 0
    overruns: int = 0
    max_err_deg: float = 0.0
    final_err_deg: float = float("nan")
    joints: Any = None              # last measured joints
    velocity: Any = None            # last measured joint velocities (rad/s)
    t_read: float = 0.0
    t_base: float = 0.0             # clock time of trajectory time 0 (for record times)
    tau: float = 0.0                # trajectory time of the last cycle
    over_tol: int = 0
    stall_ref: dict[str, tuple[float, float]] = field(default_factory=dict)
    scaled: int = 0


def check_rate(rate: float, config: Any) -> float:
    """The control rate (Hz) to use; ValueError naming the bound and why for one outside it."""
    rate = float(rate)
    vmax = max(a.max_velocity_dps for a in config.axis_list)
    lo = max(MIN_RATE_HZ, vmax / MAX_STEP_DEG)
    if not (math.isfinite(rate) and lo <= rate <= MAX_RATE_HZ):
        raise ValueError(f"rate {rate:g} Hz: expected {lo:g} ... {MAX_RATE_HZ:g} Hz; below {lo:g} Hz one goal step "
                         f"(max_velocity_dps {vmax:g} / rate) exceeds {MAX_STEP_DEG:g} deg, which a servo runs "
                         f"as one jump at full speed")
    return rate


def run(gimbal: Any, trajectory: Any, *, rate_hz: float | None = None, record: str | os.PathLike[str] | None = None,
        progress: Callable[[PlaybackProgress], Any] | None = None) -> PlaybackResult:
    """Stream ``trajectory`` on ``gimbal`` (see the module docstring); returns the PlaybackResult."""
    with steady_gc():
        return _run(gimbal, trajectory, rate_hz, record, progress)


def _run(gimbal: Any, trajectory: Any, rate_hz: float | None, record: str | os.PathLike[str] | None,
         progress: Callable[[PlaybackProgress], Any] | None) -> PlaybackResult:
    cfg = gimbal.config
    rate = check_rate(rate_hz if rate_hz is not None else cfg.control_rate_hz, cfg)
    _check_reachable(gimbal, trajectory)                              # everything checked before anything moves
    writer = RecordWriter(record, RECORD_COLUMNS) if record is not None else None
    limits = MotionLimits.from_config(cfg)
    ctx = _Run(gimbal, Governor(limits, 1.0 / rate), 1.0 / rate, writer, progress, float(trajectory.duration))
    clock = gimbal.clock
    t_start = clock.now()
    premove_s = 0.0
    aborted = False
    try:
        state, joints, vel = gimbal._read()
        gimbal._check_hardware(state)
        ctx.joints, ctx.velocity, ctx.t_read = joints, vel, state.t_s
        start = gimbal._planning_joints(joints)
        ctx.gov.start(start, clock.now())
        first = np.asarray(trajectory.sample(0.0), float)
        if np.max(np.abs(first - start)) > math.radians(0.01):
            pre = plan_joint_move(start, first, limits.max_velocity, limits.max_accel)
            gimbal.check_reachable([start, first], "pre-move")
            t_pre = clock.now()
            _follow(ctx, pre, "premove")
            premove_s = clock.now() - t_pre
        ctx.waypoints = _Waypoints(trajectory, gimbal.kinematics, ctx.period)
        ctx.scaled = 0
        _follow(ctx, trajectory, "play")
        _settle(ctx)
    except BaseException as exc:
        aborted = True
        with interrupts.protected():
            try:
                _stop(ctx, exc)
            except BaseException as stop_exc:    # report, but the original error is what matters
                detail = f"{type(stop_exc).__name__}: {stop_exc or '(no message)'}"
                if isinstance(stop_exc, (CommError, BusStateError)):
                    # nothing reaches the servos (the port failed; a failed port faults the bus): one line, the
                    # details under -v; the port is closed so that closing the gimbal does not try a hold too
                    log.info("the stop after %s failed: %s", type(exc).__name__, detail)
                    log.error("the stop could not be sent: each servo holds the last goal it received")
                    gimbal.bus.close()
                else:
                    log.error("the stop after %s failed: %s", type(exc).__name__, detail)
            if writer is not None:
                writer.close()
        if isinstance(exc, (ServoFaultError, CommError, HostLateError)):
            gimbal.bus.fault(f"{type(exc).__name__}: {exc}")
        raise
    if writer is not None:
        writer.close()
        if writer.error:
            log.warning("record %s is incomplete: %s", writer.path, writer.error)
    errs = ctx.waypoints.errors_deg() if ctx.waypoints is not None else []
    res = PlaybackResult(cycles=ctx.cycles, overruns=ctx.overruns, max_tracking_error_deg=ctx.max_err_deg,
                         waypoint_errors_deg=errs, final_error_deg=ctx.final_err_deg,
                         record_path=str(record) if record is not None else None, rate_hz=rate,
                         elapsed_s=clock.now() - t_start, premove_s=premove_s, late_cycles=ctx.gov.late_cycles,
                         worst_late_s=ctx.gov.worst_late_s, guard_clamps=ctx.gov.clamped, scaled_cycles=ctx.scaled,
                         aborted=aborted)
    res.verdict = _verdict(res, cfg.tracking_tolerance_deg)
    return res


def _check_reachable(gimbal: Any, trajectory: Any) -> None:
    """``gimbal.check_reachable`` of every sample of the trajectory, block by block (a planned trajectory
    produces its samples on demand: they are never all held); a failing block is checked again with all
    samples before it, so the error names the sample's index in the whole trajectory."""
    blocks = getattr(trajectory, "blocks", None)
    if blocks is None or getattr(trajectory, "materialised", True):
        gimbal.check_reachable(trajectory.joints, "trajectory")
        return
    for b in blocks(quats=False):
        try:
            gimbal.check_reachable(b.joints, "trajectory")
        except UnreachableError:
            if b.start == 0:
                raise
            gimbal.check_reachable(np.concatenate([c.joints for c in blocks(quats=False)
                                                   if c.start <= b.start]), "trajectory")
            raise


def _verdict(res: PlaybackResult, tol_deg: float) -> str:
    missed = [(i + 1, e) for i, e in enumerate(res.waypoint_errors_deg) if e > tol_deg]
    if missed:
        worst = max(missed, key=lambda m: m[1])
        return (f"failed: {len(missed)} waypoint(s) missed by more than the tracking tolerance {tol_deg:g} deg "
                f"(waypoint {worst[0]}: {worst[1]:.2f} deg)")
    notes = []
    if res.late_cycles:
        notes.append(f"the host was late {res.late_cycles} time(s), the longest stall {res.worst_late_s:.3f} s; "
                     f"the trajectory was slowed and resumed from rest each time")
    if res.guard_clamps:
        notes.append(f"the governor limited {res.guard_clamps} goal(s)")
    return "degraded: " + "; ".join(notes) if notes else "ok"


def _send(ctx: _Run, goal: list[float], t: float) -> None:
    ctx.gimbal._write_joints(goal)
    ctx.gov.commit(goal, t)


def _cycle(ctx: _Run, phase: str, tau: float) -> None:
    """Read the servos, record the row, run the checks (hardware, tracking against what the goals sent
    let the servos reach, stall), report progress."""
    g = ctx.gimbal
    state, joints_arr, vel = g._read()
    joints = joints_arr.tolist()                 # scalar maths from here: no per-cycle array temporaries
    ctx.joints, ctx.velocity, ctx.t_read, ctx.tau = joints_arr, vel, state.t_s, tau
    ctx.cycles += 1
    cmd = ctx.gov.reachable(state.t_s)
    q_cmd = chain(*cmd)
    q_act = chain(*joints)
    err = math.degrees(angle(q_cmd, q_act))
    ctx.final_err_deg = err
    if ctx.record is not None:
        goal = ctx.gov.goal
        assert goal is not None
        ctx.record.row([tau, phase, *map(math.degrees, goal), *map(math.degrees, joints), *q_cmd, err])
    if phase in ("play", "settle") and ctx.waypoints is not None:
        ctx.waypoints.update(tau, joints, q_act)
    ctx.max_err_deg = max(ctx.max_err_deg, err)
    if ctx.progress is not None:
        ctx.progress(PlaybackProgress(t_s=tau, duration_s=ctx.duration, phase=phase, cycle=ctx.cycles,
                                      tracking_error_deg=err, joints_deg=tuple(map(math.degrees, joints))))
    g._check_hardware(state)
    cfg = g.config
    tol = cfg.tracking_tolerance_deg
    ctx.over_tol = ctx.over_tol + 1 if err > tol else 0
    if ctx.over_tol >= 3 or err > 2 * tol:
        k = max(range(3), key=lambda j: abs(cmd[j] - joints[j]))
        ax = cfg.axis_list[k]
        raise TrackingError(
            f"axis {ax.name!r} (servo id {ax.id}): tracking error {err:.2f} deg > tolerance {tol:g} deg at "
            f"t = {tau:.3f} s ({phase}); it could have reached {math.degrees(cmd[k]):.2f} deg, it is at "
            f"{math.degrees(joints[k]):.2f} deg", axis=ax.name, servo_id=ax.id)
    _check_stall(ctx, cmd, joints, state.t_s)


def _check_stall(ctx: _Run, cmd: list[float], joints: list[float], now: float) -> None:
    cfg = ctx.gimbal.config
    min_rad = math.radians(cfg.stall_min_deg)
    for k, ax in enumerate(cfg.axis_list):
        gap = abs(float(cmd[k]) - float(joints[k]))
        ref = ctx.stall_ref.get(ax.name)
        if gap <= min_rad:
            ctx.stall_ref.pop(ax.name, None)
            continue
        if ref is None or abs(float(joints[k]) - ref[1]) > 0.5 * min_rad:
            ctx.stall_ref[ax.name] = (now, float(joints[k]))
            continue
        if now - ref[0] > cfg.stall_time_s:
            raise StallError(
                f"axis {ax.name!r} (servo id {ax.id}): commanded {math.degrees(cmd[k]):.2f} deg but stuck at "
                f"{math.degrees(joints[k]):.2f} deg for {now - ref[0]:.2f} s (moved less than "
                f"{0.5 * cfg.stall_min_deg:g} deg)", axis=ax.name, servo_id=ax.id)


def _host_check(ctx: _Run, t: float) -> None:
    limit = ctx.gimbal.config.host_stall_limit_s
    stall = t - ctx.gov.t_goal
    if stall > limit:
        raise HostLateError(f"the host stalled {stall:.2f} s between two goals (limit host_stall_limit_s = "
                            f"{limit:g} s); the servos stood at their last goal meanwhile. A loaded or suspended "
                            f"host cannot keep {1.0 / ctx.period:g} Hz: lower the load, or --rate")


def _follow(ctx: _Run, trajectory: Any, phase: str) -> None:
    """Play ``trajectory`` through the governor; where its path asked for more than the limits allow (the
    guard limited a goal, so the goals left the path), finish with an Approach to its final sample, so
    the phase always ends at rest on it."""
    follower = PathFollower(trajectory, ctx.gov)
    source: PathFollower | Approach = follower
    clock = ctx.gimbal.clock
    period = ctx.period
    deadline = clock.now()
    if phase == "play":
        ctx.t_base = clock.now()
    clamped0 = ctx.gov.clamped
    while True:
        clock.sleep_until(deadline)
        _cycle(ctx, phase, follower.tau)
        if source.done:
            end = [float(x) for x in trajectory.sample(follower.duration)]
            assert ctx.gov.goal is not None
            if source is not follower or max(abs(g - e) for g, e in zip(ctx.gov.goal, end)) <= _ON_END_RAD:
                break
            source = Approach(ctx.gov, end)
            log.warning("%s: the goals left the planned path where it asked for more than the limits allow "
                        "(%d goal(s) limited); approaching its end within the limits", phase,
                        ctx.gov.clamped - clamped0)
        t = clock.now()
        _host_check(ctx, t)
        goal = ctx.gov.admit(source.next_goal(t), t)
        _send(ctx, goal, t)
        deadline += period
        now = clock.now()
        if now > deadline:                 # behind: run the next cycle at once, on a new grid (no burst)
            ctx.overruns += 1
            deadline = now
    if phase == "play":
        ctx.scaled += follower.scaled_cycles


def _settle(ctx: _Run) -> None:
    """Hold the final goal until the error is below SETTLE_TOL_DEG (at most SETTLE_S)."""
    clock = ctx.gimbal.clock
    t0 = clock.now()
    k = 1
    while ctx.final_err_deg > SETTLE_TOL_DEG and k * ctx.period <= SETTLE_S:
        clock.sleep_until(t0 + k * ctx.period)
        _cycle(ctx, "settle", ctx.duration + k * ctx.period)
        k += 1


def _stop_state(ctx: _Run, exc: BaseException | None, t_start: float) -> tuple[list[float], list[float]]:
    """(position, velocity) per joint of the servos at ``t_start``, when the stop's first goal goes out.

    Where the servo follows the goals: the commanded state (the last goal, reached a period after it went
    out, and its step velocity; at rest when the host is late, as the servos then reached it and stopped).
    Where it does not (it lags, or is blocked): its measured state carried to ``t_start`` at its measured
    velocity, up to the last goal, where it would stop (so a lagging servo still running is slowed down
    from where it is, not sent back to a stale reading; a blocked one holds). A faulted axis holds at its
    measured position. After a bus failure: the commanded state. docs/governor.md (Stops) has the reasoning.
    """
    gov = ctx.gov
    assert gov.goal is not None
    _h, late = gov.horizon(t_start)
    p0, v0 = list(gov.goal), list(gov.base_velocity(late))
    if ctx.joints is None or isinstance(exc, CommError):
        return p0, v0
    faulted = exc.axis if isinstance(exc, ServoFaultError) else None
    m = ctx.gimbal._planning_joints(np.asarray(ctx.joints, float))
    vm = [0.0, 0.0, 0.0] if ctx.velocity is None else [float(v) for v in ctx.velocity]
    dt = max(t_start - ctx.t_read, 0.0)
    lo, hi, vmax = gov.limits.lower, gov.limits.upper, gov.limits.max_velocity
    for j, ax in enumerate(ctx.gimbal.config.axis_list):
        if ax.name == faulted:
            p0[j], v0[j] = float(m[j]), 0.0
            continue
        # the measurement was read before the last goal went out: a servo that follows is behind that goal by
        # the goal's step plus its own lag (about a period of its measured speed), whether or not it has
        # stopped since (a late host)
        goal, x = gov.goal[j], float(m[j])
        if abs(goal - x) <= (abs(gov.velocity[j]) + abs(vm[j])) * ctx.period + math.radians(0.5):
            continue
        v = min(max(vm[j], -vmax[j]), vmax[j])
        if v * (goal - x) > 0:                        # on its way to the last goal: there by t_start, or not
            x += v * dt
            if (x - goal) * v >= 0:
                x, v = goal, 0.0
        else:                                         # still, or moving away from it (it turns within a period)
            x += v * min(dt, ctx.period)
            if late:
                v = 0.0
        p0[j], v0[j] = min(max(x, lo[j]), hi[j]), v
    return p0, v0


def _stop(ctx: _Run, exc: BaseException | None) -> None:
    """Decelerate every axis to rest within its acceleration limit from the state it is in, then hold.
    Open loop (sync writes); measured positions are recorded unless the bus itself failed."""
    gov, g = ctx.gov, ctx.gimbal
    if gov.goal is None:
        return
    clock = g.clock
    clock.sleep_until(gov.t_goal + ctx.period)           # one goal per period, the stop's first too
    t0 = t_next = clock.now()                            # the first goal goes out now: the state of now
    p0, v0 = _stop_state(ctx, exc, t0)
    gov.start(p0, t0 - ctx.period, v0)                   # the state the first goal is judged against
    ramp = StopRamp(gov, ctx.period)
    read = not isinstance(exc, CommError)
    while True:
        t = clock.now()
        try:
            goal = gov.admit(ramp.next_goal(t), t)
            _send(ctx, goal, t)
        except UnreachableError:
            break
        t_next += ctx.period
        clock.sleep_until(t_next)
        act = [float("nan")] * 3
        err = float("nan")
        if read:
            try:
                state = g.bus.read_state()
                joints = g.kinematics.from_servo(state.position_rad)
                act = list(np.degrees(joints))
                err = math.degrees(float(quat_angle(g.kinematics.forward(goal), g.kinematics.forward(joints))))
            except GimbalError as e:
                log.info("stop: read failed (%s); the rest of the stop is recorded without measured positions", e)
                read = False
        if ctx.record is not None:
            ctx.record.row([ctx.tau + (clock.now() - ctx.t_read), "stop", *np.degrees(goal), *act,
                            *g.kinematics.forward(goal), err])
        if ramp.done:
            break
    log.info("stopped in %.3f s", clock.now() - t0)


def stop_now(gimbal: Any) -> None:
    """Stop an idle gimbal: decelerate from the measured position and velocity within the limits, hold."""
    state, joints, vel = gimbal._read()
    rate = float(gimbal.config.control_rate_hz)
    ctx = _Run(gimbal, Governor(MotionLimits.from_config(gimbal.config), 1.0 / rate), 1.0 / rate, None, None, 0.0)
    p0 = gimbal._planning_joints(joints)
    ctx.gov.start(p0, gimbal.clock.now(), [float(v) for v in vel])
    ctx.joints, ctx.t_read = None, state.t_s
    with interrupts.protected():
        _stop(ctx, None)
