"""Where a playback's stop starts from (playback._stop_state): the state the servos are in."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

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


def _state(ctx, exc):
    """_stop_state at the time _stop sends its first goal: now, or a period after the last goal."""
    p0, v0 = playback._stop_state(ctx, exc, max(ctx.gimbal.clock.now(), ctx.gov.t_goal + PERIOD))
    return [math.degrees(x) for x in p0], [math.degrees(v) for v in v0]


def test_a_late_stop_starts_at_the_last_goal_when_the_servo_followed_it():
    """The host was late (the servos reached the last goal and stopped); the last measurement was read a
    period before that goal went out, 0.7 deg behind it at 230 deg/s: the servo followed, so the stop
    starts at the goal, at rest, not back at the stale measurement (a reversal of 0.7 deg)."""
    p0, v0 = _state(_ctx(now=PERIOD + 0.03, measured=[0.0, 0.0, math.radians(11.7)]), KeyboardInterrupt())
    assert abs(p0[2] - 11.0) < 1e-9
    assert v0 == [0.0, 0.0, 0.0]


def test_a_stop_in_time_starts_from_the_commanded_state():
    p0, v0 = _state(_ctx(now=PERIOD + 0.004, measured=[0.0, 0.0, math.radians(11.7)]), KeyboardInterrupt())
    assert abs(p0[2] - 11.0) < 1e-9
    assert abs(v0[2] + 220.0) < 1e-6


def test_an_axis_that_does_not_follow_and_stands_still_stops_where_it_is():
    """10 deg behind its goal and measured still (blocked): that axis holds at its measured position."""
    for now in (PERIOD + 0.004, PERIOD + 0.03):
        p0, v0 = _state(_ctx(now=now, measured=[0.0, 0.0, math.radians(21.0)], velocity_dps=[0.0, 0.0, 0.0]),
                        KeyboardInterrupt())
        assert abs(p0[2] - 21.0) < 1e-9 and v0[2] == 0.0


def test_a_servo_lagging_at_speed_follows_and_the_stop_does_not_send_it_back():
    """Seen in CI: 230 deg/s, the reading 0.8 deg behind the goal before last, so 3 deg behind the last goal.
    The old test (one step plus 0.5 deg) took it for a servo that does not follow and commanded the stale
    reading at rest: a 3 deg step backwards against a servo running at 230 deg/s."""
    p0, v0 = _state(_ctx(now=PERIOD + 0.004, measured=[0.0, 0.0, math.radians(14.0)],
                         velocity_dps=[0.0, 0.0, -230.0]), KeyboardInterrupt())
    assert abs(p0[2] - 11.0) < 1e-9
    assert abs(v0[2] + 220.0) < 1e-6


def test_a_lagging_axis_that_is_still_moving_stops_from_where_it_is_when_the_stop_begins():
    """Far behind its goal (11 deg) but moving toward it at 100 deg/s (a slow servo): the stop starts where
    the servo is when its first goal goes out, moving at its measured velocity, so it is slowed down,
    never reversed; a late host changes only how far it has got, and once it would have reached the last
    goal it is there, at rest."""
    measured, vel = [0.0, 0.0, math.radians(30.0)], [0.0, 0.0, -100.0]
    for now, t_first in ((PERIOD + 0.004, 2 * PERIOD), (PERIOD + 0.03, PERIOD + 0.03)):
        p0, v0 = _state(_ctx(now=now, measured=measured, velocity_dps=vel, t_read=0.004), KeyboardInterrupt())
        assert abs(p0[2] - (30.0 - 100.0 * (t_first - 0.004))) < 1e-9, (now, p0)
        assert abs(v0[2] + 100.0) < 1e-9
    p0, v0 = _state(_ctx(now=0.3, measured=measured, velocity_dps=vel, t_read=0.004), KeyboardInterrupt())
    assert abs(p0[2] - 11.0) < 1e-9 and v0[2] == 0.0


def test_an_axis_moving_away_from_its_goal_is_carried_one_period_at_most():
    """It turns back toward its goal within a period: carried that far; after a gap it has turned, so it
    holds there (a stop that kept the away velocity drove it 2.5 deg further toward a limit: review)."""
    p0, v0 = _state(_ctx(now=PERIOD + 0.004, measured=[0.0, 0.0, math.radians(21.0)],
                         velocity_dps=[0.0, 0.0, 50.0]), KeyboardInterrupt())
    assert abs(p0[2] - 21.5) < 1e-9 and abs(v0[2] - 50.0) < 1e-9
    p0, v0 = _state(_ctx(now=PERIOD + 0.3, measured=[0.0, 0.0, math.radians(21.0)],
                         velocity_dps=[0.0, 0.0, 50.0]), KeyboardInterrupt())
    assert abs(p0[2] - 21.5) < 1e-9 and v0[2] == 0.0


def test_the_faulted_axis_holds_at_its_measured_position():
    from gimbalctl.errors import ServoFaultError

    ctx = _ctx(now=PERIOD + 0.004, measured=[0.0, 0.0, math.radians(11.5)], velocity_dps=[0.0, 0.0, -230.0])
    p0, v0 = _state(ctx, ServoFaultError("roll: overload", axis="roll", servo_id=3))
    assert abs(p0[2] - 11.5) < 1e-9 and v0[2] == 0.0


@pytest.mark.parametrize("late_s, overshoot_s", [(0.0, 0.0), (0.012, 0.0), (0.05, 0.0), (0.0, 0.006),
                                                 (0.012, 0.02)])
def test_a_stop_of_a_lagging_servo_never_commands_it_backwards(late_s, overshoot_s):
    """The whole path on the simulated gimbal: pan's Profile Velocity caps it at ~180 deg/s under 240 deg/s
    goals, so it lags; Ctrl-C once it is 6 deg behind, the host ``late_s`` late, and the stop's first sleep
    ``overshoot_s`` long. Every stop goal is ahead of the servo in its direction of motion (found by review:
    1-6 deg backwards before), and the servo ends at rest no further back than where the interrupt found
    it."""
    from conftest import GIMBAL_TOML, attach_sim

    from gimbalctl.controller import Gimbal
    from gimbalctl.kinematics import chain_quat

    tick = 2 * math.pi / 4096
    cfg, simbus = attach_sim(load_config(GIMBAL_TOML, env={}))
    with Gimbal.connect(cfg) as g:
        pan = simbus.servo(cfg.axis_list[0].id)
        pan.write_item("Profile Velocity", 131)              # 131 x 0.229 rpm = 180 deg/s
        sent: list[tuple[float, float, float]] = []          # (time, goal, servo position) per goal, rad
        write = g._write_joints

        def spy(goal):
            t = g.clock.now()
            sent.append((t, float(goal[0]), (pan._eval(t)[0] - 2048) * tick))
            return write(goal)

        g._write_joints = spy
        at: dict[str, float] = {}
        sleep = g.clock.sleep_until

        def late_sleep(t):
            sleep(t)
            if at and not at.get("overshot"):            # the stop's first sleep (a preempted host)
                at["overshot"] = 1.0
                g.clock.advance(overshoot_s)

        g.clock.sleep_until = late_sleep

        def progress(p):
            if p.phase == "play" and not at and sent and math.degrees(sent[-1][1]) - p.joints_deg[0] > 6.0:
                at.update(t=g.clock.now(), servo=(pan._eval(g.clock.now())[0] - 2048) * tick)
                g.clock.advance(late_s)
                raise KeyboardInterrupt

        with pytest.raises(KeyboardInterrupt):
            g.move_to(chain_quat(*np.radians([170.0, 0.0, 0.0])), progress=progress)
        stop = [e for e in sent if e[0] > at["t"]]
        assert stop
        behind = [math.degrees(goal - servo) for _t, goal, servo in stop if goal < servo - tick]
        assert not behind, behind
        g.clock.advance(1.0)
        final = float(g.joints()[0])
    assert final >= at["servo"] - tick
    assert abs(final - stop[-1][1]) <= 2 * tick
