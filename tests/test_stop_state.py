"""Where a playback's stop starts from (playback._stop_state): the state the servos are in."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from gimbalctl import playback
from gimbalctl.config import load_config
from gimbalctl.governor import Governor, MotionLimits

PERIOD = 0.01


def _ctx(now: float, measured: list[float], velocity_dps: list[float] | None = None, t_read: float = 0.002):
    cfg = load_config(None)
    gov = Governor(MotionLimits.from_config(cfg), PERIOD)
    gov.start([0.0, 0.0, math.radians(13.2)], 0.0, [0.0, 0.0, math.radians(-230.0)])
    gov.commit([0.0, 0.0, math.radians(11.0)], PERIOD)                  # the last goal: -2.2 deg in a period
    clock = SimpleNamespace(now=lambda: now)
    gimbal = SimpleNamespace(clock=clock, config=cfg, _planning_joints=lambda j: np.asarray(j, float))
    vel = None if velocity_dps is None else np.radians(velocity_dps)
    return SimpleNamespace(gov=gov, gimbal=gimbal, joints=np.asarray(measured, float), velocity=vel,
                           t_read=t_read, period=PERIOD)


def test_a_late_stop_starts_at_the_last_goal_when_the_servo_followed_it():
    """The host was late (the servos reached the last goal and stopped); the last measurement was read a
    period before that goal went out, 0.7 deg behind it at 230 deg/s: the servo followed, so the stop
    starts at the goal, at rest, not back at the stale measurement (a reversal of 0.7 deg)."""
    ctx = _ctx(now=PERIOD + 0.03, measured=[0.0, 0.0, math.radians(11.7)])
    p0, v0 = playback._stop_state(ctx, KeyboardInterrupt())
    assert abs(math.degrees(p0[2]) - 11.0) < 1e-9
    assert v0 == [0.0, 0.0, 0.0]


def test_a_stop_in_time_starts_from_the_commanded_state():
    ctx = _ctx(now=PERIOD + 0.004, measured=[0.0, 0.0, math.radians(11.7)])
    p0, v0 = playback._stop_state(ctx, KeyboardInterrupt())
    assert abs(math.degrees(p0[2]) - 11.0) < 1e-9
    assert abs(math.degrees(v0[2]) + 220.0) < 1e-6


def test_an_axis_that_does_not_follow_and_stands_still_stops_where_it_is():
    """10 deg behind its goal and measured still (blocked): that axis holds at its measured position."""
    for now in (PERIOD + 0.004, PERIOD + 0.03):
        ctx = _ctx(now=now, measured=[0.0, 0.0, math.radians(21.0)], velocity_dps=[0.0, 0.0, 0.0])
        p0, v0 = playback._stop_state(ctx, KeyboardInterrupt())
        assert abs(math.degrees(p0[2]) - 21.0) < 1e-9 and v0[2] == 0.0


def test_a_servo_lagging_at_speed_follows_and_the_stop_does_not_send_it_back():
    """Seen in CI: 230 deg/s, the reading 0.8 deg behind the goal before last, so 3 deg behind the last goal.
    The old test (one step plus 0.5 deg) took it for a servo that does not follow and commanded the stale
    reading at rest: a 3 deg step backwards against a servo running at 230 deg/s."""
    ctx = _ctx(now=PERIOD + 0.004, measured=[0.0, 0.0, math.radians(14.0)], velocity_dps=[0.0, 0.0, -230.0])
    p0, v0 = playback._stop_state(ctx, KeyboardInterrupt())
    assert abs(math.degrees(p0[2]) - 11.0) < 1e-9
    assert abs(math.degrees(v0[2]) + 220.0) < 1e-6


def test_a_lagging_axis_that_is_still_moving_stops_from_its_measured_state():
    """Far behind its goal but moving (a slow servo catching up): the stop starts where it is at the last
    goal's time, moving at its measured velocity, so it is slowed down, never reversed."""
    ctx = _ctx(now=PERIOD + 0.004, measured=[0.0, 0.0, math.radians(30.0)], velocity_dps=[0.0, 0.0, -100.0],
               t_read=0.004)
    p0, v0 = playback._stop_state(ctx, KeyboardInterrupt())
    assert abs(math.degrees(p0[2]) - (30.0 - 100.0 * (PERIOD - 0.004))) < 1e-9
    assert abs(math.degrees(v0[2]) + 100.0) < 1e-9
    late = _ctx(now=PERIOD + 0.03, measured=[0.0, 0.0, math.radians(30.0)], velocity_dps=[0.0, 0.0, -100.0])
    p0, v0 = playback._stop_state(late, KeyboardInterrupt())
    assert v0[2] == 0.0                             # after a gap the governor judges from rest anyway


def test_the_faulted_axis_holds_at_its_measured_position():
    from gimbalctl.errors import ServoFaultError

    ctx = _ctx(now=PERIOD + 0.004, measured=[0.0, 0.0, math.radians(11.5)], velocity_dps=[0.0, 0.0, -230.0])
    exc = ServoFaultError("roll: overload", axis="roll", servo_id=3)
    p0, v0 = playback._stop_state(ctx, exc)
    assert abs(math.degrees(p0[2]) - 11.5) < 1e-9 and v0[2] == 0.0
