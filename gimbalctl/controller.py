"""Gimbal: the orientation controller (connect, read, move, stream a trajectory, stop, close).

Quaternions are scalar-first ``(w, x, y, z)``, Hamilton, unit norm, active; joints are ``[pan, tilt,
roll]`` radians with R = Rz(pan) @ Ry(tilt) @ Rx(roll). Servo-space conversion (directions, zero
offsets) is done only by ``self.kinematics.to_servo`` / ``from_servo``; ticks only by the bus.

The streaming loop (:meth:`Gimbal.execute`), one cycle at each absolute deadline
``t0 + k / rate_hz`` on the injected clock (``Gimbal.clock``, from the port: a ``sim.SimClock`` for
``sim://?clock=virtual``, so tests run on simulated time):

1. sync-read the present state (position, velocity, current, Hardware Error Status);
2. compare it with the command that was due now (sent one cycle earlier), record the row, run the
   checks: Hardware Error Status non-zero -> ``ServoHardwareError``; tracking error (the geodesic angle
   between commanded and actual orientation) above ``tracking_tolerance_deg`` on 3 consecutive cycles,
   or above twice it once -> ``TrackingError``; an
   axis commanded away from its present position by more than ``stall_min_deg`` that has not moved
   that much for ``stall_time_s`` -> ``StallError``; each naming the axis;
3. sync-write the goal for the next deadline (the trajectory sampled at ``t + 1/rate``: one period of
   look-ahead compensates the read-to-write transport delay);
4. sleep until the next deadline. A cycle whose work ends after the next deadline is an overrun; if the
   loop falls more than a whole period behind, it skips the missed deadlines (trajectory time stays
   tied to the clock: no drift).

Before the trajectory, a pre-move (``trajectory.plan_joint_move``: straight line in joint space,
speed and acceleration bounded) brings the gimbal from wherever it is to the first sample; after it,
a short settle phase holds the final goal until the error is below ``settle_tol_deg`` (at most
``settle_s``). On KeyboardInterrupt or any fault: the healthy axes decelerate from their present
velocity within the acceleration limits and hold, a faulted axis holds where it is, the record (if
asked) is saved, and the exception is re-raised. While streaming, "present velocity" is the commanded
one (the last goal step / period), continued from the last goal sent: Present Velocity of a servo
following 10 ms goal steps is jumpy, and starting from the present position (one look-ahead step
behind) would jerk the axis backwards. The stop is open loop (sync writes only), so it also works when
a servo has stopped answering.

Safety: every goal is checked before anything moves (the whole trajectory, the pre-move and each stop
sample against the joint limits and the servo-space tick limits); a target that would need a goal
outside them raises ``UnreachableError`` with nothing sent, and the bus refuses any out-of-limit goal as
a final guard.
"""

from __future__ import annotations

import csv
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from gimbalctl.bus import ServoBus, decode_hardware_error
from gimbalctl.config import GimbalConfig, load_config
from gimbalctl.errors import GimbalError, ServoFaultError, StallError, TrackingError, UnreachableError
from gimbalctl.rotation import quat_angle

log = logging.getLogger(__name__)

__all__ = ["Gimbal", "PlaybackResult", "PlaybackProgress", "RECORD_COLUMNS"]

RECORD_COLUMNS = ["t_s", "phase",
                  "cmd_pan_deg", "cmd_tilt_deg", "cmd_roll_deg",
                  "act_pan_deg", "act_tilt_deg", "act_roll_deg",
                  "cmd_w", "cmd_x", "cmd_y", "cmd_z", "tracking_error_deg"]


@dataclass
class PlaybackResult:
    """What one :meth:`Gimbal.execute` did. Angles in degrees, times in seconds (of the injected clock)."""

    cycles: int
    overruns: int
    max_tracking_error_deg: float
    waypoint_errors_deg: list[float]
    final_error_deg: float
    record_path: str | None
    rate_hz: float
    elapsed_s: float
    premove_s: float
    skipped_cycles: int = 0
    aborted: bool = False

    @property
    def max_waypoint_error_deg(self) -> float:
        return max(self.waypoint_errors_deg) if self.waypoint_errors_deg else float("nan")


@dataclass
class PlaybackProgress:
    """Passed to the ``progress`` callback once per cycle (``t_s`` = trajectory time of the cycle)."""

    t_s: float
    duration_s: float
    phase: str
    cycle: int
    tracking_error_deg: float
    joints_deg: tuple[float, float, float]


class _JointMove:
    """Straight line in joint space with a synchronised trapezoid (fallback when trajectory.py is absent).

    Duck-types the parts of ``trajectory.Trajectory`` the loop needs: duration, sample(t), joints, times.
    """

    def __init__(self, start, target, vmax, amax, kinematics):
        self.start = np.asarray(start, float)
        self.delta = np.asarray(target, float) - self.start
        self.kin = kinematics
        d = np.abs(self.delta)
        with np.errstate(divide="ignore"):
            vs = np.min(np.where(d > 0, vmax / np.where(d > 0, d, 1), np.inf))
            as_ = np.min(np.where(d > 0, amax / np.where(d > 0, d, 1), np.inf))
        if not np.isfinite(vs):
            self.vs, self.as_, self.ta, self.duration = 1.0, 1.0, 0.0, 0.0
        else:
            ta = vs / as_
            if as_ * ta * ta >= 1.0:   # triangle
                ta = math.sqrt(1.0 / as_)
                vs = as_ * ta
                self.duration = 2 * ta
            else:
                self.duration = 2 * ta + (1.0 - as_ * ta * ta) / vs
            self.vs, self.as_, self.ta = vs, as_, ta
        self.times = np.array([0.0, self.duration])
        self.joints = np.stack([self.start, self.start + self.delta])
        self.waypoint_times = self.times

    def _s(self, t):
        t = min(max(t, 0.0), self.duration)
        if self.duration == 0:
            return 1.0
        ta, a, v, T = self.ta, self.as_, self.vs, self.duration
        if t < ta:
            return 0.5 * a * t * t
        if t > T - ta:
            r = T - t
            return 1.0 - 0.5 * a * r * r
        return 0.5 * a * ta * ta + v * (t - ta)

    def sample(self, t):
        return self.start + self._s(t) * self.delta

    def sample_quat(self, t):
        return self.kin.forward(self.sample(t))


class _Stop:
    """Decelerate every joint from v0 to rest, synchronised, each within its acceleration limit."""

    def __init__(self, p0, v0, amax, lower, upper):
        self.p0, self.v0 = np.asarray(p0, float), np.asarray(v0, float)
        t_i = np.abs(self.v0) / np.asarray(amax, float)
        self.duration = float(np.max(t_i)) if t_i.size else 0.0
        self.lower, self.upper = lower, upper

    def sample(self, t):
        if self.duration <= 0:
            return self.p0.copy()
        t = min(max(t, 0.0), self.duration)
        a = self.v0 / self.duration
        return np.clip(self.p0 + self.v0 * t - 0.5 * a * t * t, self.lower, self.upper)


@dataclass
class _Ctx:
    period: float
    rows: list = field(default_factory=list)
    cycles: int = 0
    overruns: int = 0
    skipped: int = 0
    max_err_deg: float = 0.0
    play_t: list = field(default_factory=list)
    play_q: list = field(default_factory=list)
    play_j: list = field(default_factory=list)
    last_state: Any = None
    last_joints: Any = None
    last_vel: Any = None
    last_goal: Any = None
    prev_goal: Any = None
    progress: Callable | None = None
    duration: float = 0.0
    stall_ref: dict = field(default_factory=dict)
    over_tol: int = 0


class Gimbal:
    """The gimbal: a ServoBus, the kinematics and the config. Use ``Gimbal.connect(config)``.

    Context manager; ``close()`` is idempotent and holds or releases torque per ``config.on_exit``.
    """

    def __init__(self, bus: ServoBus, config: GimbalConfig):
        self.bus = bus
        self.config = config
        self.kinematics = config.kinematics()
        self.clock = bus.clock
        self._vmax = config.max_velocity_rad_s()
        self._amax = config.max_accel_rad_s2()
        self._lower = self.kinematics.lower_rad
        self._upper = self.kinematics.upper_rad
        self._signs = np.array([a.direction for a in config.axis_list], dtype=float)
        self._closed = False
        self.settle_s = 1.0
        self.settle_tol_deg = 0.02

    # -- lifecycle ---------------------------------------------------------------------------------
    @classmethod
    def connect(cls, config: GimbalConfig | None = None, **bus_kwargs) -> "Gimbal":
        """Open the bus (ping, model check, configure, torque on) and return the Gimbal."""
        if config is None:
            config = load_config()
        bus = ServoBus(config, **bus_kwargs)
        bus.open()
        return cls(bus, config)

    def close(self) -> None:
        """Hold (torque stays on) or release (torque off) per ``config.on_exit``, then close the port."""
        if self._closed:
            return
        self._closed = True
        try:
            # A read-only connection (configure=False, e.g. `gimbalctl status`) leaves torque alone.
            if self.bus.handler is not None and self.bus.configured:
                if self.config.on_exit == "release":
                    self.bus.torque(False)
                else:
                    self.bus.hold()
        except GimbalError as exc:
            log.warning("close: could not %s the servos: %s", self.config.on_exit, exc)
        finally:
            self.bus.close()

    def __enter__(self) -> "Gimbal":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def sim_bus(self):
        """The sim.SimulatedBus behind a ``sim://`` port (for tests and fault injection), else None."""
        return self.bus.sim_bus

    # -- state -------------------------------------------------------------------------------------
    def _read(self):
        state = self.bus.read_state()
        joints = self.kinematics.from_servo(state.position_rad)
        vel = self._signs * state.velocity_rad_s
        return state, joints, vel

    def joints(self) -> np.ndarray:
        """Present joint angles (3,) rad [pan, tilt, roll]."""
        return self._read()[1]

    def orientation(self) -> np.ndarray:
        """Present orientation, quaternion (4,) scalar-first (w, x, y, z): forward kinematics of joints()."""
        return self.kinematics.forward(self.joints())

    def status(self) -> dict[str, dict]:
        """Per-axis dicts: id, model, position_deg, velocity_dps, temperature_c, input_voltage_v, torque,
        hardware_error (raw), hardware_errors (names), moving."""
        state, joints, vel = self._read()
        out = {}
        for k, ax in enumerate(self.config.axis_list):
            out[ax.name] = {
                "axis": ax.name, "id": ax.id, "model": ax.model,
                "position_deg": math.degrees(float(joints[k])),
                "velocity_dps": math.degrees(float(vel[k])),
                "temperature_c": self.bus.read(ax.id, "Present Temperature"),
                "input_voltage_v": self.bus.read(ax.id, "Present Input Voltage") / 10.0,
                "torque": bool(self.bus.read(ax.id, "Torque Enable")),
                "hardware_error": int(state.hardware_error[k]),
                "hardware_errors": list(decode_hardware_error(int(state.hardware_error[k]))),
                "moving": bool(self.bus.read(ax.id, "Moving")),
            }
        return out

    def torque(self, on: bool) -> None:
        """Torque on (goal = present position first, so nothing jumps) or off, all axes."""
        self.bus.torque(on)

    def reboot(self, axis: str) -> None:
        """Reboot one axis's servo (clears a hardware error); its torque is off afterwards."""
        self.bus.reboot(axis, torque_on=False)

    # -- limits ------------------------------------------------------------------------------------
    def _check_reachable(self, joints, what: str) -> None:
        """Raise UnreachableError (nothing sent) if any joint sample (..., 3) needs a goal outside the limits."""
        j = np.asarray(joints, float).reshape(-1, 3)
        tol = 1e-9
        bad_joint = (j < self._lower - tol) | (j > self._upper + tol)
        bad_tick = ~self.bus.servo_rad_within_limits(self.kinematics.to_servo(j))
        bad = bad_joint | bad_tick
        if bad.any():
            i, k = map(int, np.argwhere(bad)[0])
            ax = self.config.axis_list[k]
            raise UnreachableError(
                f"{what}: sample {i} needs {ax.name} = {math.degrees(j[i, k]):.3f} deg, outside the "
                f"configured limits {ax.min_deg:g} ... {ax.max_deg:g} deg; nothing was sent")

    # -- moves -------------------------------------------------------------------------------------
    def _plan_joint_move(self, start, target):
        try:
            from gimbalctl.trajectory import plan_joint_move
        except ImportError:
            return _JointMove(start, target, self._vmax, self._amax, self.kinematics)
        return plan_joint_move(np.asarray(start, float), np.asarray(target, float), self._vmax, self._amax)

    def move_to(self, q, duration: float | None = None, **execute_kwargs) -> "PlaybackResult":
        """Move to orientation ``q`` (w, x, y, z): a planned slerp move (trajectory.plan_move), streamed.

        Raises UnreachableError before anything moves if ``q`` needs joints outside the limits.
        """
        q = np.asarray(q, float)
        start = self.joints()
        try:
            from gimbalctl.trajectory import plan_move
        except ImportError:
            target = self.kinematics.inverse(q, near=start)
            traj = _JointMove(start, target, self._vmax, self._amax, self.kinematics)
            if duration is not None and duration > traj.duration:
                scale = traj.duration / duration
                traj = _JointMove(start, target, self._vmax * scale, self._amax * scale ** 2,
                                  self.kinematics)
        else:
            traj = plan_move(start, q, self.kinematics, self._vmax, self._amax, duration=duration,
                             on_lock=self.config.on_lock, lock_warn_rad=self.config.lock_warn_rad)
        return self.execute(traj, **execute_kwargs)

    def stop(self) -> None:
        """Decelerate from the present velocity within the acceleration limits, then hold."""
        ctx = _Ctx(period=1.0 / self.config.control_rate_hz)
        state, joints, vel = self._read()
        ctx.last_state, ctx.last_joints, ctx.last_vel = state, joints, vel
        self._stop(ctx, faulted=())

    # -- the streaming loop ------------------------------------------------------------------------
    def execute(self, trajectory, *, rate_hz: float | None = None, record: str | os.PathLike | None = None,
                progress: Callable[[PlaybackProgress], Any] | None = None) -> PlaybackResult:
        """Stream ``trajectory`` (a trajectory.Trajectory) at ``rate_hz`` (default config.control_rate_hz).

        Pre-move to the first sample, play, settle; returns a PlaybackResult. ``record``: CSV path
        (columns RECORD_COLUMNS; written even when aborted). ``progress(PlaybackProgress)`` is called
        every cycle; an exception it raises (e.g. KeyboardInterrupt) aborts like Ctrl-C: decelerate,
        hold, save, re-raise.
        """
        rate = float(rate_hz if rate_hz is not None else self.config.control_rate_hz)
        if not (0 < rate <= 2000):
            raise ValueError(f"rate_hz = {rate!r}: expected 0 < rate <= 2000")
        ctx = _Ctx(period=1.0 / rate, progress=progress, duration=float(trajectory.duration))
        # Everything is checked before anything moves.
        self._check_reachable(trajectory.joints, "trajectory")
        t_start = self.clock.now()
        premove_s = 0.0
        aborted = False
        try:
            state, joints, vel = self._read()
            self._check_hardware(state)
            ctx.last_state, ctx.last_joints, ctx.last_vel = state, joints, vel
            first = np.asarray(trajectory.sample(0.0), float)
            if np.max(np.abs(first - joints)) > math.radians(0.01):
                pre = self._plan_joint_move(joints, first)
                self._check_reachable([joints, first], "pre-move")
                t_pre = self.clock.now()
                self._stream(pre, "premove", ctx)
                premove_s = self.clock.now() - t_pre
            self._stream(trajectory, "play", ctx, record_play=True)
            self._settle(ctx)
        except BaseException as exc:
            aborted = True
            faulted = (exc.axis,) if isinstance(exc, ServoFaultError) and exc.axis else ()
            try:
                self._stop(ctx, faulted=faulted)
            except BaseException as stop_exc:  # report, but the original error is what matters
                log.error("stop after %s failed: %s", type(exc).__name__, stop_exc)
            raise
        finally:
            if record is not None:
                self._save_record(record, ctx.rows)
        errs = self._waypoint_errors(trajectory, ctx)
        final = ctx.rows[-1][-1] if ctx.rows else float("nan")
        return PlaybackResult(cycles=ctx.cycles, overruns=ctx.overruns, max_tracking_error_deg=ctx.max_err_deg,
                              waypoint_errors_deg=errs, final_error_deg=float(final),
                              record_path=str(record) if record is not None else None, rate_hz=rate,
                              elapsed_s=self.clock.now() - t_start, premove_s=premove_s,
                              skipped_cycles=ctx.skipped, aborted=aborted)

    def _stream(self, motion, phase: str, ctx: _Ctx, *, record_play: bool = False) -> None:
        period = ctx.period
        dur = float(motion.duration)
        clock = self.clock
        t0 = clock.now()
        goal = np.asarray(motion.sample(0.0), float)
        cmd_due = goal              # the command due at this cycle's deadline
        k = 0
        while True:
            t_traj = min(k * period, dur)
            clock.sleep_until(t0 + k * period)
            state, joints, vel = self._read()
            ctx.last_state, ctx.last_joints, ctx.last_vel = state, joints, vel
            self._cycle_checks(ctx, phase, t_traj, cmd_due, joints, state, motion, record_play)
            if t_traj >= dur:
                break
            # goal for the next deadline
            k_next = k + 1
            t_next = min(k_next * period, dur)
            goal = np.asarray(motion.sample(t_next), float)
            self._write_goal(goal, ctx)
            cmd_due = goal
            # overrun bookkeeping on absolute deadlines
            now = clock.now()
            if now > t0 + k_next * period:
                ctx.overruns += 1
                behind = int((now - t0) / period) - k_next
                if behind >= 1:
                    ctx.skipped += behind
                    k_next += behind
                    goal = np.asarray(motion.sample(min(k_next * period, dur)), float)
                    self._write_goal(goal, ctx)
                    cmd_due = goal
            k = k_next

    def _write_goal(self, joints, ctx: _Ctx) -> None:
        self.bus.write_goals(self.kinematics.to_servo(joints))
        ctx.prev_goal = ctx.last_goal
        ctx.last_goal = np.asarray(joints, float)

    def _settle(self, ctx: _Ctx) -> None:
        """Hold the final goal until the orientation error is below settle_tol_deg (at most settle_s)."""
        if ctx.last_goal is None:
            return
        goal = ctx.last_goal
        t0 = self.clock.now()
        k = 1
        while ctx.rows and ctx.rows[-1][-1] > self.settle_tol_deg and k * ctx.period <= self.settle_s:
            self.clock.sleep_until(t0 + k * ctx.period)
            state, joints, vel = self._read()
            ctx.last_state, ctx.last_joints, ctx.last_vel = state, joints, vel
            self._cycle_checks(ctx, "settle", ctx.duration + k * ctx.period, goal, joints, state, None, True)
            k += 1

    def _cycle_checks(self, ctx: _Ctx, phase, t_traj, cmd, joints, state, motion, record_play) -> None:
        ctx.cycles += 1
        q_cmd = self.kinematics.forward(cmd)
        q_act = self.kinematics.forward(joints)
        err_deg = math.degrees(float(quat_angle(q_cmd, q_act)))
        ctx.rows.append([round(t_traj, 6), phase, *np.degrees(cmd), *np.degrees(joints), *q_cmd, err_deg])
        if record_play:
            ctx.play_t.append(t_traj)
            ctx.play_q.append(q_act)
            ctx.play_j.append(np.asarray(joints, float))
        ctx.max_err_deg = max(ctx.max_err_deg, err_deg)
        if ctx.progress is not None:
            ctx.progress(PlaybackProgress(t_s=t_traj, duration_s=ctx.duration, phase=phase, cycle=ctx.cycles,
                                          tracking_error_deg=err_deg,
                                          joints_deg=tuple(float(v) for v in np.degrees(joints))))
        self._check_hardware(state)
        # Debounced: one late cycle on a loaded host can put a fast axis a few degrees behind; a real
        # fault (blocked, slipping, wrong zero) persists. Fault on 3 consecutive cycles over the
        # tolerance, or at once beyond twice the tolerance.
        tol = self.config.tracking_tolerance_deg
        ctx.over_tol = ctx.over_tol + 1 if err_deg > tol else 0
        if ctx.over_tol >= 3 or err_deg > 2 * tol:
            k = int(np.argmax(np.abs(np.asarray(cmd) - joints)))
            ax = self.config.axis_list[k]
            raise TrackingError(
                f"axis {ax.name!r} (servo id {ax.id}): tracking error {err_deg:.2f} deg > tolerance "
                f"{self.config.tracking_tolerance_deg:g} deg at t = {t_traj:.3f} s ({phase}); "
                f"commanded {math.degrees(cmd[k]):.2f} deg, actual {math.degrees(joints[k]):.2f} deg",
                axis=ax.name, servo_id=ax.id)
        self._check_stall(ctx, cmd, joints, state.t_s)

    def _check_hardware(self, state) -> None:
        for k, status in enumerate(state.hardware_error):
            if status:
                self.bus.raise_if_hardware_error(self.config.axis_list[k].id, int(status))

    def _check_stall(self, ctx: _Ctx, cmd, joints, now: float) -> None:
        min_rad = math.radians(self.config.stall_min_deg)
        for k, ax in enumerate(self.config.axis_list):
            gap = abs(float(cmd[k]) - float(joints[k]))
            ref = ctx.stall_ref.get(ax.name)
            if gap <= min_rad:
                ctx.stall_ref.pop(ax.name, None)
                continue
            if ref is None or abs(float(joints[k]) - ref[1]) > 0.5 * min_rad:
                ctx.stall_ref[ax.name] = (now, float(joints[k]))
                continue
            if now - ref[0] > self.config.stall_time_s:
                raise StallError(
                    f"axis {ax.name!r} (servo id {ax.id}): commanded {math.degrees(cmd[k]):.2f} deg but "
                    f"stuck at {math.degrees(joints[k]):.2f} deg for {now - ref[0]:.2f} s (moved less than "
                    f"{0.5 * self.config.stall_min_deg:g} deg)", axis=ax.name, servo_id=ax.id)

    def _stop(self, ctx: _Ctx, faulted=()) -> None:
        """Decelerate healthy axes from their velocity to rest within limits; hold; faulted axes hold.

        Open loop (sync writes only), so it also works when a servo stopped answering.
        """
        if ctx.last_joints is None:
            return
        present = np.asarray(ctx.last_joints, float)
        if ctx.last_goal is not None and ctx.prev_goal is not None:
            # Streaming: continue from the goal the servos are heading to, at the commanded velocity
            # (the goal stream's last step; Present Velocity of a servo following 10 ms steps is jumpy).
            p0 = ctx.last_goal.copy()
            v0 = (ctx.last_goal - ctx.prev_goal) / ctx.period
        else:
            p0 = present.copy()
            v0 = np.asarray(ctx.last_vel, float).copy()
        idx = [k for k, ax in enumerate(self.config.axis_list) if ax.name in faulted]
        v0[idx] = 0.0
        p0[idx] = present[idx]
        stop = _Stop(p0, v0, self._amax, self._lower, self._upper)
        t0 = self.clock.now()
        k = 1
        goal = stop.sample(0.0)
        while True:
            t = min(k * ctx.period, stop.duration)
            goal = stop.sample(t)
            try:
                self._write_goal(goal, ctx)
            except UnreachableError:
                break
            ctx.rows.append([round(ctx.duration, 6), "stop", *np.degrees(goal), *np.degrees(p0),
                             *self.kinematics.forward(goal), float("nan")])
            if t >= stop.duration:
                break
            self.clock.sleep_until(t0 + k * ctx.period)
            k += 1
        log.info("stopped in %.3f s (faulted axes: %s)", stop.duration, ", ".join(faulted) or "none")

    # -- results -----------------------------------------------------------------------------------
    def _waypoint_errors(self, trajectory, ctx: _Ctx) -> list[float]:
        """Per waypoint: how close the actual orientation came to it, in degrees.

        The smaller of (a) the error of the actual joints interpolated linearly to the waypoint's time
        between the two cycles around it (a waypoint passed at speed falls between samples: at 240 deg/s
        a 10 ms sample grid alone would misjudge it by up to 1.2 deg), and (b) the smallest error over
        the cycles near it (up to halfway to the neighbouring waypoints, at most 0.5 s either side; the
        last waypoint's window includes settling), for a servo that arrives slightly late.
        """
        wt = np.asarray(getattr(trajectory, "waypoint_times", [0.0, trajectory.duration]), float)
        if not ctx.play_t:
            return []
        t = np.asarray(ctx.play_t)
        q = np.asarray(ctx.play_q)
        j = np.asarray(ctx.play_j)
        out = []
        for i, tw in enumerate(wt):
            qw = trajectory.sample_quat(float(tw))
            before = 0.5 * (tw - wt[i - 1]) if i > 0 else ctx.period
            after = 0.5 * (wt[i + 1] - tw) if i + 1 < len(wt) else np.inf
            lo, hi = tw - min(before, 0.5) - 1e-9, tw + min(after, 0.5) + 1e-9
            if i + 1 == len(wt):
                hi = np.inf
            m = (t >= lo) & (t <= hi)
            if not m.any():
                m = np.abs(t - tw) == np.min(np.abs(t - tw))
            best = float(np.min(quat_angle(q[m], qw)))
            if t[0] <= tw <= t[-1] and len(t) > 1:
                j_at = np.array([np.interp(tw, t, j[:, a]) for a in range(3)])
                best = min(best, float(quat_angle(self.kinematics.forward(j_at), qw)))
            out.append(math.degrees(best))
        return out

    @staticmethod
    def _save_record(path, rows) -> None:
        path = Path(path)
        if path.parent and not path.parent.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(RECORD_COLUMNS)
            for r in rows:
                w.writerow([r[0], r[1]] + [f"{v:.6f}" for v in r[2:]])
        os.replace(tmp, path)
