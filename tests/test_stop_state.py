"""Where a playback's stop starts from (playback._stop_state): the state the servos are in."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from gimbalctl import playback
from gimbalctl.config import load_config
from gimbalctl.governor import Governor, MotionLimits

PERIOD = 0.01


def _ctx(now: float, measured: list[float]):
    cfg = load_config(None)
    gov = Governor(MotionLimits.from_config(cfg), PERIOD)
    gov.start([0.0, 0.0, math.radians(13.2)], 0.0, [0.0, 0.0, math.radians(-230.0)])
    gov.commit([0.0, 0.0, math.radians(11.0)], PERIOD)                  # the last goal: -2.2 deg in a period
    clock = SimpleNamespace(now=lambda: now)
    gimbal = SimpleNamespace(clock=clock, config=cfg, _planning_joints=lambda j: np.asarray(j, float))
    return SimpleNamespace(gov=gov, gimbal=gimbal, joints=np.asarray(measured, float), period=PERIOD)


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


def test_an_axis_that_does_not_follow_stops_where_it_is():
    """10 deg behind its goal (blocked, or lagging): that axis holds at its measured position."""
    for now in (PERIOD + 0.004, PERIOD + 0.03):
        ctx = _ctx(now=now, measured=[0.0, 0.0, math.radians(21.0)])
        p0, v0 = playback._stop_state(ctx, KeyboardInterrupt())
        assert abs(math.degrees(p0[2]) - 21.0) < 1e-9 and v0[2] == 0.0
