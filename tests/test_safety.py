"""Safe on a real host (the motion governor at the wire): host stalls, stops, signals, the exclusive port,
streamed records. The goal stream the simulator receives is the truth checked here.

The goal-stream invariant (docs/governor.md): within a run of on-time goals (no gap beyond 1.5 periods),
every step is at most max_velocity x period and the step velocities change by at most max_accel x period
(judged over 1 and 4 periods, allowing the bus's rounding to whole ticks); after a gap (the host was late,
the servos stopped at their last goal) the stream restarts from rest.
"""

from __future__ import annotations

import csv
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import GIMBAL_TOML, attach_sim
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gimbalctl.config import load_config
from gimbalctl.controller import Gimbal
from gimbalctl.errors import HostLateError, ServoFaultError
from gimbalctl.governor import LATE_FACTOR
from gimbalctl.kinematics import chain_quat
from gimbalctl.planning import Waypoint, plan

REPO = Path(__file__).resolve().parents[1]
TICK = 2 * math.pi / 4096
IDS = (1, 2, 3)


def goal_streams(simbus, since: float = -math.inf):
    """Per servo id: (times (N,), servo positions rad (N,)) of every goal it received since ``since``."""
    out = {}
    for i in IDS:
        hist = [(t, g) for t, g in simbus.servo(i).goal_history if t >= since]
        out[i] = (np.array([t for t, _ in hist]), (np.array([g for _, g in hist], float) - 2048) * TICK)
    return out


def check_goal_stream(t, x, vmax, amax, period, *, margin=1.02):
    """The goal-stream invariant of the module docstring, for one servo."""
    if len(t) < 2:
        return
    dt = np.diff(t)
    late = dt > LATE_FACTOR * period + 1e-9
    runs = np.split(np.arange(len(t)), np.flatnonzero(late) + 1)
    for k, run in enumerate(runs):
        xs = x[run]
        steps = np.diff(xs)
        # every step is executed within one period at <= vmax (+ the rounding of both ends to ticks)
        assert np.all(np.abs(steps) <= vmax * period + 1.01 * TICK), (k, math.degrees(np.abs(steps).max()))
        if k > 0:
            # a restart from rest: the first step after the gap is one step of max_accel from rest
            first = abs(xs[0] - x[run[0] - 1]) if len(xs) else 0.0
            assert first <= amax * period * period * margin + 1.01 * TICK, math.degrees(first)
        for m in (1, 4):
            if len(xs) < 2 * m + 1:
                continue
            acc = (xs[2 * m:] - 2 * xs[m:-m] + xs[:-2 * m]) / (m * period) ** 2
            bound = amax * margin + 2.02 * TICK / (m * period) ** 2
            assert np.max(np.abs(acc)) <= bound, (k, m, math.degrees(np.max(np.abs(acc))), math.degrees(bound))


def assert_streams_within_limits(g, simbus, since=-math.inf, skip=()):
    """Every axis's goal stream within its limits; ``skip``: axes whose torque a fault switched off (their
    goals are not executed and the stop holds them where they are)."""
    cfg = g.config
    period = 1.0 / cfg.control_rate_hz
    for ax, (t, x) in zip(cfg.axis_list, goal_streams(simbus, since).values()):
        if ax.name in skip:
            continue
        lo, hi = ax.servo_limits_ticks()
        ticks = np.rint(x / TICK + 2048)
        assert ticks.min() >= lo and ticks.max() <= hi, (ax.name, ticks.min(), ticks.max(), lo, hi)
        check_goal_stream(t, x, math.radians(ax.max_velocity_dps), math.radians(ax.max_accel_dps2), period)
    assert not any(simbus.servo(i).rejected_goals for i in IDS)


EULER = st.tuples(st.floats(-170, 170), st.floats(-60, 60), st.floats(-90, 90))


@settings(deadline=None, max_examples=25, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(points=st.lists(EULER, min_size=2, max_size=3),
       stalls=st.lists(st.tuples(st.integers(5, 250), st.floats(0.02, 2.0)), min_size=1, max_size=3))
def test_goal_stream_within_limits_through_host_stalls(points, stalls):
    """Host stalls of 0.02-2 s at random cycles of random trajectories: every goal the simulated servos
    receive is within the joint limits and the velocity and acceleration limits of the previous goals for
    the time that really elapsed; a stall beyond host_stall_limit_s ends the run with HostLateError (and a
    stop that keeps the same limits), never a servo fault."""
    cfg, simbus = attach_sim(load_config(GIMBAL_TOML, env={}))      # a fresh gimbal per example
    g = Gimbal.connect(cfg)
    try:
        wps = [Waypoint(chain_quat(*np.radians(p))) for p in points]
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            traj = plan(wps, g.kinematics, cfg.max_velocity_rad_s(), cfg.max_accel_rad_s2(),
                        start_joints=g.planning_joints(), lock_warn_rad=cfg.lock_warn_rad)
        at = dict(stalls)                                # one stall per cycle number
        period = 1.0 / cfg.control_rate_hz
        n = {"cycle": 0}

        phases = {}

        def progress(p):
            n["cycle"] += 1
            phases[n["cycle"]] = p.phase
            if n["cycle"] in at:
                g.clock.advance(at[n["cycle"]])          # the host stalls inside this cycle

        t0 = g.clock.now()
        try:
            res = g.execute(traj, progress=progress)
            # a stall beyond half a period makes the next goal late (more than 1.5 periods after the last)
            # when one follows: a cycle of the pre-move or the play that is not the last of its phase
            followed = [c for c, s in at.items() if s > 0.005 and phases.get(c) in ("premove", "play")
                        and phases.get(c + 1) == phases[c]]
            assert res.late_cycles >= len(followed)
            if res.late_cycles:
                assert res.verdict.startswith("degraded")
        except HostLateError:
            # the stall measured between two goals: the clock's advance plus the cycle's own period
            assert max(s for c, s in at.items() if c <= n["cycle"]) + period > cfg.host_stall_limit_s
        assert_streams_within_limits(g, simbus, since=t0)
    finally:
        g.close()


@pytest.mark.parametrize("cause", ["interrupt", "overload", "sigterm"])
@pytest.mark.parametrize("at_cycle", [25, 60, 110])
def test_a_stop_never_moves_an_axis_more_than_its_stopping_distance(virtual_config, cause, at_cycle):
    """A stop (Ctrl-C, a signal, or a hardware fault on tilt) starts from the state the servos are in: each
    axis travels at most its stopping distance v^2 / 2a (plus the step already under way), the faulted
    axis holds where it is, and the goal stream keeps its limits."""
    from gimbalctl.interrupts import Interrupted

    cfg, simbus = attach_sim(virtual_config)
    with Gimbal.connect(cfg) as g:
        period = 1.0 / cfg.control_rate_hz
        st_ = {"n": 0}

        def progress(p):
            if p.phase != "play":
                return
            st_["n"] += 1
            if st_["n"] == at_cycle:
                st_["joints"] = np.radians(p.joints_deg)
                st_["t"] = g.clock.now()
                st_["v"] = [(simbus.servo(i).goal_history[-1][1] - simbus.servo(i).goal_history[-2][1])
                            * TICK / period for i in IDS]
                if cause == "interrupt":
                    raise KeyboardInterrupt
                if cause == "sigterm":
                    raise Interrupted(signal.SIGTERM)
                simbus.faults.hardware_error(2, "overload")

        t0 = g.clock.now()
        with pytest.raises(ServoFaultError if cause == "overload" else KeyboardInterrupt):
            g.move_to(chain_quat(*np.radians([160.0, 50.0, -90.0])), progress=progress)
        g.clock.advance(1.0)
        final = g.joints()
        amax = cfg.max_accel_rad_s2()
        vmax = cfg.max_velocity_rad_s()
        for k, ax in enumerate(cfg.axis_list):
            v = abs(st_["v"][k])
            travel = abs(final[k] - st_["joints"][k])
            if cause == "overload" and ax.name == "tilt":
                assert travel <= vmax[k] * period + 2 * TICK, (ax.name, math.degrees(travel))
                continue
            bound = v * v / (2 * amax[k]) + (v + amax[k] * period) * period * 2 + 3 * TICK
            assert travel <= bound, (ax.name, math.degrees(travel), math.degrees(bound))
        assert_streams_within_limits(g, simbus, since=t0, skip=("tilt",) if cause == "overload" else ())


def test_rate_below_the_bound_is_refused_naming_why(sim_gimbal):
    traj = sim_gimbal.plan_to(chain_quat(0.3, 0.1, 0.0))
    with pytest.raises(ValueError, match=r"rate 1 Hz: expected 20 \.\.\. 1000 Hz.*max_velocity_dps 240.*one jump"):
        sim_gimbal.execute(traj, rate_hz=1.0)
    with pytest.raises(ValueError, match=r"rate 1e-09 Hz"):
        sim_gimbal.execute(traj, rate_hz=1e-9)


def test_unwritable_record_is_refused_before_anything_moves(sim_gimbal, simbus, tmp_path):
    from gimbalctl.errors import ConfigError

    blocker = tmp_path / "file"
    blocker.write_text("x")
    n = len(simbus.servo(1).goal_history)
    with pytest.raises(ConfigError, match=r"record file .*cannot be written.*nothing moved"):
        sim_gimbal.move_to(chain_quat(1.0, 0.0, 0.0), record=blocker / "sub" / "rec.csv")
    assert len(simbus.servo(1).goal_history) == n


def test_record_streams_to_disk_while_playing(sim_gimbal, tmp_path):
    """Rows reach the file while the run is on (flushed at least every second), not at the end."""
    import gimbalctl.records as records

    rec = tmp_path / "live.csv"
    seen = []

    def progress(p):
        if p.cycle == 60:
            seen.append(len(rec.read_text().splitlines()))

    old = records.FLUSH_INTERVAL_S
    records.FLUSH_INTERVAL_S = 0.0             # virtual time runs faster than the wall: flush every row
    try:
        sim_gimbal.move_to(chain_quat(2.5, 0.3, 0.0), record=rec, progress=progress)
    finally:
        records.FLUSH_INTERVAL_S = old
    assert seen and seen[0] >= 55
    rows = list(csv.reader(open(rec)))
    assert len(rows) > seen[0]


def test_memory_does_not_grow_with_the_cycles(sim_gimbal, simbus):
    """No per-cycle growth: a playback of 1500 cycles keeps no per-cycle state (the record streams, the
    waypoint errors are computed online); the old per-cycle lists grew ~1.1 KB a cycle. The simulator's
    own goal history (bounded, 50 000 by default) is cut to 10 here so that it does not count."""
    import tracemalloc

    for i in IDS:
        simbus.servo(i).history_limit = 10
    traj = sim_gimbal.plan_to(chain_quat(3.0, 0.5, 0.2), duration=2.0)
    sim_gimbal.execute(traj, rate_hz=500.0)         # warm-up: caches, lazy imports
    back = sim_gimbal.plan_to(chain_quat(0.0, 0.0, 0.0), duration=3.0)
    tracemalloc.start()
    base = tracemalloc.take_snapshot()
    res = sim_gimbal.execute(back, rate_hz=500.0)
    # allocations made by gimbalctl and still alive (the simulator's packet memo, bounded at 512, is its own)
    grown = sum(s.size_diff for s in tracemalloc.take_snapshot().compare_to(base, "filename")
                if "gimbalctl" in str(s.traceback))
    tracemalloc.stop()
    assert res.cycles >= 1500
    assert grown < 30_000, grown


# ---------------------------------------------------------------------------------------------------
# Over a pseudo-terminal, in real processes: signals, the exclusive port, SIGKILL and the record
# ---------------------------------------------------------------------------------------------------

def _env():
    env = dict(os.environ)
    env.pop("GIMBALCTL_CONFIG", None)
    env.pop("GIMBALCTL_PORT", None)
    env["PYTHONWARNINGS"] = "ignore::DeprecationWarning"
    return env


@pytest.fixture
def served_sim():
    """``gimbalctl sim`` in its own process: yields the pty path."""
    proc = subprocess.Popen([sys.executable, "-m", "gimbalctl", "sim"], cwd=str(REPO), env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), path
        yield path
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


def _play(pty, record, *extra):
    return subprocess.Popen([sys.executable, "-m", "gimbalctl", "--port", pty, "play",
                             str(REPO / "config" / "trajectories" / "tour.toml"), "--record", str(record),
                             "--no-progress", *extra], cwd=str(REPO), env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _wait_for_rows(record: Path, n: int, timeout_s: float = 20.0) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if record.exists() and sum(1 for line in record.read_text().splitlines() if ",play," in line) >= n:
            return
        time.sleep(0.05)
    raise AssertionError(f"{record} did not get {n} play rows in {timeout_s} s")


def _wait_for_speed(record: Path, step_deg: float, timeout_s: float = 20.0) -> None:
    """Until the last two play rows of ``record`` are at least ``step_deg`` apart on some axis."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if record.exists():
            rows = [ln.split(",") for ln in record.read_text().splitlines() if ",play," in ln][-2:]
            try:
                if len(rows) == 2 and max(abs(float(a) - float(b)) for a, b in zip(rows[0][2:5], rows[1][2:5])) \
                        >= step_deg:
                    return
            except ValueError:              # a row being written
                pass
        time.sleep(0.01)
    raise AssertionError(f"{record}: no play step of {step_deg} deg in {timeout_s} s")


def _stop_rows(record: Path):
    rows = list(csv.DictReader(open(record)))
    return rows, [r for r in rows if r["phase"] == "stop"]


def _assert_decelerated(rows, stop_rows, period=0.01):
    """The stop rows' commanded positions decelerate to rest, end there and never reverse the motion the
    play rows before them had. One stop row is right when the host was late at the stop (the servos had
    reached their last goal, a step on from the last play row's, and stopped)."""
    assert stop_rows, "no stop rows"
    axes = ("pan", "tilt", "roll")
    cmd = np.array([[float(r[f"cmd_{a}_deg"]) for a in axes] for r in stop_rows])
    play = np.array([[float(r[f"cmd_{a}_deg"]) for a in axes] for r in rows if r["phase"] != "stop"][-2:])
    last_step = play[-1] - play[0]
    first = cmd[0] - play[-1]
    # no reversal at the start (within the velocity change of one step: the path itself may turn there)
    assert np.all(first * np.sign(last_step) >= -2 * 573 * period * period), (first, last_step)
    # the last goal sent (one step on, not recorded) and the stop's first step from it
    assert np.all(np.abs(first) <= 2 * np.abs(last_step) + 2 * 573 * period * period + 1e-6), (first, last_step)
    if len(cmd) == 1:
        return
    steps = np.abs(np.diff(cmd, axis=0))
    assert np.all(steps[-1] < 1e-6), "the stop must end at rest"
    speed = steps.max(axis=1) / period
    assert np.all(np.diff(speed) <= 573 * period + 1e-6), speed       # never speeds up by more than amax


@pytest.mark.pty
@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_sigterm_and_sighup_decelerate_hold_and_save_the_record(served_sim, tmp_path, sig, code):
    rec = tmp_path / "rec.csv"
    proc = _play(served_sim, rec)
    _wait_for_rows(rec, 80)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == code, err
    assert f"interrupted by {signal.Signals(sig).name}" in err
    assert "Traceback" not in err
    rows, stop = _stop_rows(rec)
    _assert_decelerated(rows, stop)


@pytest.mark.pty
def test_a_second_ctrl_c_waits_for_the_stop(served_sim, tmp_path):
    rec = tmp_path / "rec.csv"
    proc = _play(served_sim, rec)
    _wait_for_speed(rec, 1.0)               # moving >= 100 deg/s: the stop ramp takes >= 0.17 s
    proc.send_signal(signal.SIGINT)
    time.sleep(0.03)                         # well inside the stop
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err       # whenever the second signal came: never killed by it
    assert "interrupted by SIGINT" in err
    rows, stop = _stop_rows(rec)
    _assert_decelerated(rows, stop)
    # a loaded host can be late at the first signal: the servos then stood at their last goal and the stop
    # was over in a cycle or two, before the second signal; when the stop ran past it, it was deferred
    if len(stop) * 0.01 >= 0.1:
        assert "the stop finishes first" in err, err


@pytest.mark.pty
def test_the_port_is_exclusive_and_the_running_play_is_not_disturbed(served_sim, tmp_path):
    rec = tmp_path / "rec.csv"
    proc = _play(served_sim, rec)
    try:
        _wait_for_rows(rec, 50)
        second = subprocess.run([sys.executable, "-m", "gimbalctl", "--port", served_sim, "status"],
                                cwd=str(REPO), env=_env(), capture_output=True, text=True, timeout=30)
        assert second.returncode == 4, second.stderr
        assert f"port '{served_sim}' is in use (by PID {proc.pid})" in second.stderr
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    rows = list(csv.DictReader(open(rec)))
    assert max(float(r["tracking_error_deg"]) for r in rows if r["phase"] == "play") < 2.0


@pytest.mark.pty
def test_sigkill_leaves_a_parseable_record_prefix(served_sim, tmp_path):
    rec = tmp_path / "rec.csv"
    proc = _play(served_sim, rec)
    _wait_for_rows(rec, 120)
    proc.kill()
    proc.communicate(timeout=10)
    lines = rec.read_text().splitlines()
    header = lines[0].split(",")
    assert header[:2] == ["t_s", "phase"]
    rows = list(csv.reader(lines[1:]))
    assert len(rows) >= 120
    assert all(len(r) == len(header) for r in rows), "a torn row"
    assert all(np.isfinite([float(v) for v in r[2:]]).all() for r in rows if r[1] == "play")


def test_a_second_signal_right_after_the_first_is_deferred_even_if_no_stop_ran():
    """Between raising Interrupted and the stop's protected section, or after a stop that was over at once
    (a late host: the servos stood still), a second signal within RAISE_GRACE_S is remembered, not raised."""
    import os

    from gimbalctl import interrupts

    with interrupts.handle_signals():
        with pytest.raises(interrupts.Interrupted):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)
        os.kill(os.getpid(), signal.SIGINT)               # deferred: no exception here
        time.sleep(0.05)
        assert interrupts.pending() == [signal.SIGINT]
        time.sleep(interrupts.RAISE_GRACE_S)
        with pytest.raises(interrupts.Interrupted):       # later, a new signal interrupts again
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)


def test_the_process_keeps_deferring_a_second_signal_after_the_interrupted_run_ends():
    """The CLI process (main() without argv) keeps the handler after an interrupt: a later Ctrl-C while it
    reports and exits, however late, is remembered, never raised nor the default action (a raw SIGINT would kill it: returncode -2)."""
    import os

    from gimbalctl import interrupts

    old = {s: signal.getsignal(s) for s in interrupts.SIGNALS}
    try:
        with pytest.raises(interrupts.Interrupted):
            with interrupts.handle_signals(keep_after=True):
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.5)
        assert signal.getsignal(signal.SIGINT) is interrupts._handler
        os.kill(os.getpid(), signal.SIGINT)               # deferred: no exception here
        time.sleep(0.05)
        assert interrupts.pending() == [signal.SIGINT]
        time.sleep(interrupts.RAISE_GRACE_S)             # long after the first: still only remembered
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
        assert interrupts.pending() == [signal.SIGINT, signal.SIGINT]
        for s, h in old.items():
            signal.signal(s, h)
        with pytest.raises(interrupts.Interrupted):       # the library default: restored after the block
            with interrupts.handle_signals():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.5)
        assert signal.getsignal(signal.SIGINT) is old[signal.SIGINT]
        with interrupts.handle_signals(keep_after=True):  # a command that ended without a signal
            pass
        os.kill(os.getpid(), signal.SIGINT)               # during its report and exit: only remembered
        time.sleep(0.05)
        assert interrupts.pending() == [signal.SIGINT]
    finally:
        interrupts._exiting = False
        for s, h in old.items():
            signal.signal(s, h)


@pytest.mark.parametrize("thread", [False, True])
@pytest.mark.parametrize("block", [True, False])
def test_a_signal_after_the_interrupted_report_cannot_change_the_exit_code(block, thread):
    """block_for_exit: once the stop is done and reported, one more signal (even during the interpreter's
    exit, where the default actions are back) leaves the exit code the process chose (130), where it
    would otherwise kill it by the signal (returncode -2). With another thread alive (the record writer,
    the port's reader) the kernel may deliver the signal to that thread: blocking it in the main thread
    alone did not cover that (seen in CI)."""
    code = ("import os, signal, sys, threading, time\n"
            "from gimbalctl import interrupts\n"
            + ("threading.Thread(target=time.sleep, args=(30,), daemon=True).start()\n" if thread else "")
            + f"{'interrupts.block_for_exit()' if block else 'pass'}\n"
            "os.kill(os.getpid(), signal.SIGINT)\n"
            "time.sleep(0.05)\n"
            "sys.exit(130)\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=str(REPO), env=_env(), capture_output=True, text=True)
    assert proc.returncode == (130 if block else -signal.SIGINT), proc.stderr


def test_signals_during_the_whole_exit_of_an_interrupted_run_leave_130():
    """The CLI's own exit path with gimbalctl's handler kept (past its grace) and a second thread alive: a
    burst of signals from outside while the process reports and exits never turns into returncode -2."""
    code = ("import signal, sys, threading, time\n"
            "from gimbalctl import interrupts\n"
            "threading.Thread(target=time.sleep, args=(30,), daemon=True).start()\n"
            "try:\n"
            "    with interrupts.handle_signals(keep_after=True):\n"
            "        print('ready', flush=True)\n"
            "        time.sleep(30)\n"
            "except KeyboardInterrupt:\n"
            "    time.sleep(0.6)\n"                    # past RAISE_GRACE_S: the kept handler would raise again
            "    interrupts.block_for_exit()\n"
            "    print('reported', flush=True)\n"
            "    time.sleep(0.2)\n"
            "    sys.exit(130)\n")
    for _ in range(3):
        proc = subprocess.Popen([sys.executable, "-c", code], cwd=str(REPO), env=_env(), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready"
        proc.send_signal(signal.SIGINT)
        t_end = time.monotonic() + 10
        while proc.poll() is None and time.monotonic() < t_end:
            proc.send_signal(signal.SIGINT)
            time.sleep(0.002)
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 130, err
        assert "reported" in out


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_during_the_cli_start_up_gives_its_exit_code_and_one_line(sig, code):
    """The process installs the handler first thing in main(): a signal while it parses its command line
    (here: sent from inside the parser's construction) is an interrupted run, not a traceback (SIGINT) or
    a death by the signal (SIGTERM, returncode -15)."""
    script = ("import os, signal, sys\n"
              "from gimbalctl import cli\n"
              "orig = cli.build_parser\n"
              "def build():\n"
              f"    os.kill(os.getpid(), {int(sig)})\n"
              "    return orig()\n"
              "cli.build_parser = build\n"
              "sys.argv = ['gimbalctl', '--port', 'sim://?clock=virtual', 'status']\n"
              "raise SystemExit(cli.main())\n")
    proc = subprocess.run([sys.executable, "-c", script], cwd=str(REPO), env=_env(), capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == code, proc.stderr
    assert proc.stderr.strip() == f"interrupted by {signal.Signals(sig).name}"
