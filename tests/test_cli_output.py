"""What gimbalctl prints, for a new user in an 80-column terminal (issue "output that fits").

The progress line of ``play`` fitted to the terminal and redrawn in place; warnings, notes and errors
wrapped to the terminal (at most 100 columns; one line each to a pipe); a lost bus as one error and one line
about the stop; ``--help`` (the conventions once, examples for every command); negative values
(``--euler -90,0,0``); JSON floats rounded; ``-vv``; "did you mean" for unknown keys; ``plan`` (long tables
collapsed, the --plot legend and title). Most tests run in-process (``run_cli``, or ``run_tty`` with a stream
that is a terminal); the 80-column checks run gimbalctl in a real pseudo-terminal of 80 columns.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from test_cli import REPO, VPORT, _read_lines, cli_config, run_cli

from gimbalctl import cli
from gimbalctl.cli import common
from gimbalctl.cli import plan as cli_plan
from gimbalctl.cli import play as cli_play

TOUR = "config/trajectories/tour.toml"
NEAR_LOCK = "config/trajectories/near_lock.toml"


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch):
    for k in ("GIMBALCTL_CONFIG", "GIMBALCTL_PORT", "COLUMNS", "LINES"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.chdir(REPO)


class _Terminal(io.StringIO):
    """A captured stream that says it is a terminal (its width: $COLUMNS)."""

    def isatty(self) -> bool:
        return True


def run_tty(*args: str, columns: int = 80) -> subprocess.CompletedProcess:
    """``gimbalctl ARGS`` in-process with stdout and stderr on a (captured) terminal of ``columns``."""
    out, err = _Terminal(), _Terminal()
    saved = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(columns)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = cli.main(list(args))
    finally:
        if saved is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = saved
    return subprocess.CompletedProcess(["gimbalctl", *args], code, out.getvalue(), err.getvalue())


def _fits(text: str, width: int) -> list[str]:
    """The lines of ``text`` (each piece between carriage returns and newlines) longer than ``width``
    that are not long only because of a file path (a word with a '/')."""
    bad = []
    for piece in re.split(r"[\r\n]", text):
        if len(piece) > width and not any("/" in w and len(w) > 20 for w in piece.split()):
            bad.append(piece)
    return bad


# ---------------------------------------------------------------------------------------------
# 1. The progress line of `play`
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tour_plan():
    from gimbalctl.kinematics import GimbalKinematics
    from gimbalctl.trajfile import load_trajectory

    config = cli_config()
    return common.plan_spec(load_trajectory(REPO / TOUR), config), GimbalKinematics.from_config(config)


@pytest.mark.parametrize("width", [30, 40, 60, 79, 99])
def test_progress_line_fits_every_width(tour_plan, width):
    traj, kin = tour_plan
    p = cli_play.Progress(traj, kin, enabled=False, tty=True)
    for t in (0.0, 3.3, 7.77, traj.duration):
        for phase in ("premove", "play", "settle"):
            line = p.line(phase, t, 0.123, width=width)
            assert len(line) <= width, (width, line)
            assert line.startswith("pre-move" if phase == "premove" else ("[", "t "))
    # the whole line (not a terminal) is the 91 characters it was; at 80 columns the words stay, the bar shrinks
    whole = cli_play.Progress(traj, kin, enabled=False, tty=False).line("play", 3.3, 0.123)
    assert len(whole) > 80 and whole.startswith("[" + "#" * 4)
    at80 = p.line("play", 3.3, 0.123, width=79)
    assert re.fullmatch(r"\[#* *\] t +3\.30/15\.00 s  segment 3/9  lock margin +45\.00 deg  err +0\.12 deg", at80)


def test_progress_redraws_in_place_keeps_the_premove_and_clears_before_messages(tour_plan, monkeypatch):
    traj, kin = tour_plan
    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    monkeypatch.setenv("COLUMNS", "80")
    p = cli_play.Progress(traj, kin, enabled=True, tty=True)
    p.interval_s = 0.0                   # draw every update

    def update(phase, t):
        p(SimpleNamespace(t_s=t, phase=phase, tracking_error_deg=0.05, duration_s=traj.duration))

    update("premove", 0.0)
    update("premove", 0.42)
    update("play", 0.0)
    update("play", 1.0)
    common.err("warning: something happened mid-play")
    update("play", 2.0)
    p.finish()
    text = term.getvalue()
    assert not _fits(text, 79), text
    # the pre-move stays on the screen: its last line, ended, before the first playback line
    assert re.search(r"\rpre-move to the first sample: 0\.42 s  err  0\.05 deg *\n\r\[", text), text
    # the line is blanked before the warning and redrawn after it
    blank = re.search(r"\r( +)\rwarning: something happened mid-play\n\r\[", text)
    assert blank and len(blank.group(1)) == len(re.findall(r"\r(\[[^\r\n]*)", text)[1])
    assert text.count("\n") == 3          # the pre-move line, the warning, the end of the progress line
    assert common._live == []            # finish() unregisters the live line


# ---------------------------------------------------------------------------------------------
# 2. Warnings, notes and errors wrapped to the terminal
# ---------------------------------------------------------------------------------------------

def test_wrap_keeps_the_first_words_indents_continuations_and_never_breaks_a_path():
    path = "/home/someone/a-rather-long-directory-name/with-more/trajectories/near_lock-v2.toml"
    text = f"warning: gimbal lock: planned path from {path} comes within 3.000 deg of tilt = +-90 deg " * 2
    lines = common.wrap(text.strip(), 60).splitlines()
    assert lines[0].startswith("warning: gimbal lock: planned path")
    assert all(ln.startswith("  ") and not ln.startswith("   ") for ln in lines[1:])
    assert all(len(ln) <= 60 or path in ln for ln in lines)
    assert sum(path in ln for ln in lines) == 2                # whole, twice
    assert " ".join(" ".join(lines).split()) == " ".join(text.split())
    assert common.wrap(text, None) == text                   # not a terminal: unchanged


def test_term_width_is_the_terminal_less_one_at_most_100(monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    assert common.term_width(_Terminal()) == 79
    monkeypatch.setenv("COLUMNS", "250")
    assert common.term_width(_Terminal()) == common.MAX_WIDTH == 100
    assert common.term_width(io.StringIO()) is None           # a pipe or a file: one line per message


def test_gimbal_lock_warning_and_refusal_wrapped_on_a_terminal():
    r = run_tty("plan", NEAR_LOCK)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert lines[0].startswith("warning: gimbal lock: planned path comes within 3.000 deg")
    assert len(lines) >= 5 and all(ln.startswith("  ") for ln in lines[1:])
    assert max(map(len, lines)) <= 79
    assert not _fits(r.stdout, 79), r.stdout

    r = run_tty("--port", VPORT, "play", NEAR_LOCK, "--on-lock", "error")
    assert r.returncode == 7
    first = [i for i, ln in enumerate(r.stderr.splitlines()) if not ln.startswith("  ")][-1]
    assert r.stderr.splitlines()[first].startswith("gimbalctl: refused (gimbal lock): planned path comes")
    assert max(map(len, r.stderr.splitlines())) <= 79

    r = run_tty("--port", VPORT, "play", NEAR_LOCK, "--on-lock", "error", columns=200)   # at most 100
    assert 90 < max(map(len, r.stderr.splitlines())) <= 100
    r = run_cli("--port", VPORT, "play", NEAR_LOCK, "--on-lock", "error")              # a pipe: one line
    assert len(r.stderr.strip().splitlines()) == 1 and len(r.stderr) > 400


def test_turn_count_log_warning_and_bridge_warning_wrapped(monkeypatch, tmp_path):
    import dataclasses

    from gimbalctl import ports

    sim_opener = ports._SCHEMES["sim://"]
    monkeypatch.setitem(ports._SCHEMES, "sim://", lambda *a: dataclasses.replace(
        sim_opener(*a), turn_count_known=False))
    f = tmp_path / "rollwrap.toml"
    f.write_text('[[waypoint]]\nlabel = "a"\neuler_deg = [0, 0, -60]\n'
                 '[[waypoint]]\nlabel = "b"\neuler_deg = [0, 0, 170]\n')
    r = run_tty("--port", VPORT, "play", str(f), "--no-progress")
    assert r.returncode == 0, r.stderr
    starts = [ln for ln in r.stderr.splitlines() if not ln.startswith("  ")]
    assert any(ln.startswith("warning: axis 'pan' (servo id 1, extended position): powered up") for ln in starts)
    assert any(ln.startswith("warning: segment 1 (waypoint 1 ('a') -> 2 ('b'))") for ln in starts)
    assert len(r.stderr.splitlines()) > len(starts) + 3            # wrapped, not single long lines
    assert not _fits(r.stderr, 79) and not _fits(r.stdout, 79), r.stderr + r.stdout
    assert r.stdout.strip().endswith(": ok")                        # the verdict still ends the summary


# ---------------------------------------------------------------------------------------------
# 3. A lost bus: one error, one line about the stop; the SDK's words only under -v
# ---------------------------------------------------------------------------------------------

@pytest.fixture
def pty_sim():
    import sim
    from sim.pty_server import PtyServer

    with PtyServer(sim.SimulatedBus(clock=sim.WallClock())) as server:
        yield server


def _play_and_lose_the_port(server, monkeypatch, *flags):
    calls = {"n": 0}
    orig = cli_play.Progress.__call__

    def progress(self, p):
        calls["n"] += 1
        if calls["n"] == 25:
            server.close()                 # the peer of the pty is gone, as when `gimbalctl sim` is killed
        return orig(self, p)

    monkeypatch.setattr(cli_play.Progress, "__call__", progress)
    return run_cli(*flags, "--port", server.device_path, "play", TOUR)


@pytest.mark.pty
def test_lost_bus_is_one_error_and_one_line_about_the_stop(pty_sim, monkeypatch):
    r = _play_and_lose_the_port(pty_sim, monkeypatch)
    assert r.returncode == 4, r.stderr
    lines = r.stderr.strip().splitlines()
    after = lines[[i for i, ln in enumerate(lines) if ln.startswith("playing ")][0] + 1:]
    assert after == ["error: the stop could not be sent: each servo holds the last goal it received",
                     f"gimbalctl: communication error: lost the port {pty_sim.device_path} (Input/output error): "
                     f"check that the `gimbalctl sim` serving it still runs, then "
                     f"`gimbalctl --port {pty_sim.device_path} status`"], r.stderr
    for internal in ("dynamixel-sdk", "termios", "(5, ", "Traceback", "FAULTED", "close: could not"):
        assert internal not in r.stderr


@pytest.mark.pty
def test_lost_bus_sdk_details_under_verbose(pty_sim, monkeypatch):
    r = _play_and_lose_the_port(pty_sim, monkeypatch, "-v")
    assert r.returncode == 4
    assert "Traceback" in r.stderr and "termios.error: (5, 'Input/output error')" in r.stderr
    assert "the stop after CommError failed" in r.stderr          # the stop's own failure, at INFO
    assert r.stderr.strip().splitlines()[-1].startswith("gimbalctl: communication error: lost the port")


# ---------------------------------------------------------------------------------------------
# 80 columns for real: gimbalctl in a pseudo-terminal of 80 columns (isatty true, no $COLUMNS)
# ---------------------------------------------------------------------------------------------

def _screen(data: str, width: int = 80) -> list[str]:
    """The rows a terminal of ``width`` columns shows for ``data`` (CR to column 0, autowrap at the width)."""
    rows: list[list[str]] = [[]]
    col = 0
    for c in data:
        if c == "\r":
            col = 0
        elif c == "\n":
            rows.append([])
            col = 0
        else:
            if col >= width:
                rows.append([])
                col = 0
            row = rows[-1]
            row.extend(" " * (col - len(row)))
            if col < len(row):
                row[col] = c
            else:
                row.append(c)
            col += 1
    return ["".join(r).rstrip() for r in rows]


def run_in_terminal(*args: str, columns: int = 80, during=None, timeout: float = 60.0) -> tuple[int, str]:
    """``python -m gimbalctl ARGS`` with stdout and stderr on a pseudo-terminal of ``columns`` x 24 (read as it
    runs); ``during(output)`` runs meanwhile (``output()``: what the terminal received so far). Returns (exit
    code, everything the terminal received)."""
    import fcntl
    import struct
    import termios

    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, columns, 0, 0))
    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES", "GIMBALCTL_CONFIG",
                                                             "GIMBALCTL_PORT")}
    chunks: list[bytes] = []

    def drain():
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:          # EIO: the other side is closed and drained
                return
            if not chunk:
                return
            chunks.append(chunk)

    reader = threading.Thread(target=drain, daemon=True)
    try:
        proc = subprocess.Popen([sys.executable, "-m", "gimbalctl", *args], stdout=slave, stderr=slave,
                                stdin=subprocess.DEVNULL, cwd=str(REPO), env=env)
        os.close(slave)
        slave = -1
        reader.start()
        if during is not None:
            during(lambda: b"".join(chunks).decode(errors="replace"))
        code = proc.wait(timeout=timeout)
        reader.join(timeout=5)
    finally:
        if slave >= 0:
            os.close(slave)
        os.close(master)
    return code, b"".join(chunks).decode(errors="replace")


def _check_80(data: str) -> list[str]:
    rows = _screen(data)
    assert max(map(len, rows)) <= 80
    assert not _fits(data, 79), [ln for ln in _fits(data, 79)]
    return rows


@pytest.mark.pty
def test_80_columns_play_plan_and_gimbal_lock():
    code, data = run_in_terminal("--port", VPORT, "play", TOUR)
    assert code == 0, data
    rows = _check_80(data)
    assert len(rows) <= 8, rows          # the progress redrawn in place, not a row per update
    assert "\r[" in data and "segment 9/9" in data and rows[-2].endswith(": ok")

    code, data = run_in_terminal("plan", NEAR_LOCK)
    assert code == 0
    rows = _check_80(data)
    assert rows[0].startswith("warning: gimbal lock:") and rows[1].startswith("  ")

    code, data = run_in_terminal("--port", VPORT, "play", NEAR_LOCK, "--on-lock", "avoid")
    assert code == 0, data
    rows = _check_80(data)
    assert any(r.startswith("pre-move to the first sample: ") for r in rows), rows     # kept visible


@pytest.mark.pty
def test_80_columns_lost_bus_with_the_pty_simulator_killed():
    """The reproduction of the issue: `gimbalctl sim` in one process, `play` over its pty in an 80-column
    terminal, the simulator killed mid-play."""
    sim_proc = subprocess.Popen([sys.executable, "-m", "gimbalctl", "sim"], cwd=str(REPO),
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    try:
        path = _read_lines(sim_proc, 1, 10.0)[0]

        def kill_sim(output):
            deadline = time.monotonic() + 20
            while "segment 2/9" not in output() and time.monotonic() < deadline:   # mid-play
                time.sleep(0.05)
            sim_proc.send_signal(signal.SIGKILL)

        code, data = run_in_terminal("--port", path, "play", TOUR, during=kill_sim)
    finally:
        sim_proc.kill()
        sim_proc.wait()
    assert code == 4, data
    rows = _check_80(data)
    text = " ".join(" ".join(r.split()) for r in rows)
    msgs = [r for r in rows if r and not r.startswith("  ") and not r.startswith("[")]
    assert msgs[-1].startswith("gimbalctl: communication error: ") and text.count("gimbalctl: ") == 1
    assert "Traceback" not in data
    if "stopped answering" in msgs[-1]:
        return    # a host so loaded that the simulator missed its reply deadline before it was killed
    for internal in ("dynamixel-sdk", "termios", "close: could not"):
        assert internal not in data
    # the pty's peer gone: EIO from tcflush, or pyserial's "returned no data (device disconnected ...)"
    assert text.count("lost the port") == 1
    assert re.search(rf"lost the port {path} \((Input/output error|device disconnected)\): check", text), text
    assert msgs[-2] == "error: the stop could not be sent: each servo holds the last goal it received"


# ---------------------------------------------------------------------------------------------
# 4. --help: the conventions once, examples for every command
# ---------------------------------------------------------------------------------------------

def _subcommands() -> list[str]:
    parser = cli.build_parser()
    return sorted(next(a for a in parser._actions if isinstance(a.choices, dict)).choices)


def test_top_level_help_states_the_conventions_once(capsys):
    assert cli.main(["--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert text.count("scalar-first W,X,Y,Z") == 1
    assert "examples: gimbalctl plan config/trajectories/tour.toml" in text


@pytest.mark.parametrize("command", _subcommands())
def test_each_subcommand_help_has_examples_that_parse(command, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    assert cli.main([command, "--help"]) == 0
    out = capsys.readouterr().out
    assert max(map(len, out.splitlines())) <= 100                 # at most 100 columns, however wide
    text = " ".join(out.split())
    conventions = "scalar-first W,X,Y,Z" in text
    assert conventions == (command in cli.CONVENTION_COMMANDS), command
    assert text.count("scalar-first W,X,Y,Z") <= 1
    examples = out[re.search(r"^examples?:$", out, re.M).end():].splitlines()
    lines = [ln.strip() for ln in examples if ln.startswith("  gimbalctl ")]
    assert lines and len(lines) == len([ln for ln in examples if ln.strip()]), out
    parser = cli.build_parser()
    for line in lines:
        argv = shlex.split(line.split(" > ")[0])[1:]
        argv = cli.attach_negative_values(argv, cli._value_options(parser))
        parser.parse_args(argv)                                    # SystemExit (a bad example) fails the test


# ---------------------------------------------------------------------------------------------
# 5. Negative numbers as option values
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("argv, joints", [
    (["goto", "--euler", "-90,0,0"], (-90.0, 0.0, 0.0)),
    (["goto", "--eul", "-90,-20,0"], (-90.0, -20.0, 0.0)),          # an abbreviation, as argparse allows
    (["goto", "--quat", "-1,0,0,0"], (0.0, 0.0, 0.0)),
    (["goto", "--joints", "-.5,-30,-1e1"], (-0.5, -30.0, -10.0)),
])
def test_negative_values_after_an_option(argv, joints, capsys):
    assert cli.main(["--port", VPORT, "--json", *argv]) == 0, capsys.readouterr().err
    got = json.loads(capsys.readouterr().out)["final_joints_deg"]
    assert [got[a] for a in ("pan", "tilt", "roll")] == pytest.approx(joints, abs=0.1)


def test_attach_negative_values_only_for_options_that_take_one():
    opts = {"--euler", "--quat", "--port", "-x"}
    assert cli.attach_negative_values(["goto", "--euler", "-90,0,0"], opts) == ["goto", "--euler=-90,0,0"]
    assert cli.attach_negative_values(["-x", "-1"], opts) == ["-x-1"]
    assert cli.attach_negative_values(["--json", "-1"], opts) == ["--json", "-1"]          # a flag
    assert cli.attach_negative_values(["--euler=-1,0,0"], opts) == ["--euler=-1,0,0"]
    assert cli.attach_negative_values(["--", "--euler", "-1"], opts) == ["--", "--euler", "-1"]
    assert cli.attach_negative_values(["--port", "-dev"], opts) == ["--port", "-dev"]      # not a number
    assert "--joints" in cli._value_options(cli.build_parser())


def test_negative_duration_still_refused(capsys):
    assert cli.main(["--port", VPORT, "goto", "--euler", "-10,0,0", "--duration", "-1"]) == 2
    assert "invalid duration '-1'" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# 6. JSON floats, -vv
# ---------------------------------------------------------------------------------------------

def test_jsonable_rounds_float_noise():
    import numpy as np

    assert common.jsonable(239.99999999999997) == 240.0
    assert common.jsonable(np.float64(0.1) + np.float64(0.2)) == 0.3
    assert common.jsonable({"a": np.array([1 / 3, math.nan]), "b": (True, 7, 1e-17)}) == \
        {"a": [0.333333333333, None], "b": [True, 7, 1e-17]}


def test_json_output_has_no_float_noise(capsys):
    assert cli.main(["--json", "plan", TOUR]) == 0
    text = capsys.readouterr().out
    floats = re.findall(r"-?\d+\.\d+(?:e-?\d+)?", text)
    assert floats and all(len(re.sub(r"[-.]|e.*", "", f).lstrip("0")) <= 12 for f in floats), text


def test_vv_adds_debug_bus_transactions(capsys):
    assert cli.main(["-v", "--port", VPORT, "goto", "--euler", "10,0,0"]) == 0
    v = capsys.readouterr().err
    assert cli.main(["-vv", "--port", VPORT, "goto", "--euler", "10,0,0"]) == 0
    vv = capsys.readouterr().err
    assert "DEBUG" not in v and "INFO gimbalctl" in v
    assert re.search(r"^DEBUG \d+\.\d{3} gimbalctl\.bus: ping id 1: ok$", vv, re.M), vv[:2000]
    assert re.search(r"^DEBUG \d+\.\d{3} gimbalctl\.bus: sync write Goal Position: ok$", vv, re.M)


# ---------------------------------------------------------------------------------------------
# 7. "did you mean" for unknown keys
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("text, needle", [
    ('contol_rate_hz = 100\n', "unknown key 'contol_rate_hz' = 100; did you mean 'control_rate_hz'?"),
    ('[axes.tilt]\nmax_velocity = 100\n', "did you mean 'axes.tilt.max_velocity_dps'?"),
    ('[axes.tlit]\nzero_deg = 1\n', "unknown axis table 'axes.tlit'; did you mean 'axes.tilt'?"),
])
def test_unknown_config_key_suggests(text, needle, tmp_path):
    cfg = tmp_path / "gimbal.toml"
    cfg.write_text(text)
    r = run_cli("--config", str(cfg), "status")
    assert r.returncode == 3 and needle in r.stderr and str(cfg) in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("text, needle", [
    ("[[waypoints]]\nquat = [1, 0, 0, 0]\n", "unknown key(s) ['waypoints']: did you mean 'waypoint'?"),
    ("[[waypoint]]\nquaternion = [1, 0, 0, 0]\n", "unknown key 'quaternion' = [1, 0, 0, 0]: did you mean 'quat'?"),
    ('[trajectory]\ninterp = "slerp"\n[[waypoint]]\nquat = [1, 0, 0, 0]\n', "did you mean 'interpolation'?"),
])
def test_unknown_trajectory_key_suggests(text, needle, tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    r = run_cli("plan", str(f))
    assert r.returncode == 3 and needle in r.stderr and "bad.toml" in r.stderr, r.stderr


def test_no_suggestion_for_a_key_like_no_other(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[[waypoint]]\nquat = [1, 0, 0, 0]\nbogus = 1\n")
    r = run_cli("plan", str(f))
    assert r.returncode == 3 and "unknown key 'bogus'" in r.stderr and "did you mean" not in r.stderr


# ---------------------------------------------------------------------------------------------
# 8. plan: long tables collapsed, the text within 80 columns, the plot
# ---------------------------------------------------------------------------------------------

@pytest.fixture
def long_csv(tmp_path) -> Path:
    rows = ["t,pan_deg,tilt_deg,roll_deg"]
    for i in range(1000):
        t = i * 0.05
        rows.append(f"{t:.3f},{40 * math.sin(t / 2):.4f},{20 * math.sin(t * 0.3):.4f},{10 * math.sin(t * 0.7):.4f}")
    p = tmp_path / "long.csv"
    p.write_text("\n".join(rows) + "\n")
    return p


def test_plan_collapses_a_long_table(long_csv):
    r = run_cli("plan", str(long_csv))
    assert r.returncode == 0, r.stderr
    row = re.compile(r" {13}\d+ +(-|\d+\.\d+ s) +\d+\.\d+ s")
    rows = [ln for ln in r.stdout.splitlines() if row.match(ln)]
    assert [int(ln.split()[0]) for ln in rows] == [1, 2, 3, 4, 5, 995, 996, 997, 998, 999]
    assert "             ... 989 more segment(s) (--all lists them)" in r.stdout.splitlines()
    assert len(r.stdout.splitlines()) < 30
    r = run_cli("plan", str(long_csv), "--all")
    assert len([ln for ln in r.stdout.splitlines() if row.match(ln)]) == 999
    assert "more segment" not in r.stdout
    r = run_cli("--json", "plan", str(long_csv))
    assert len(json.loads(r.stdout)["segments"]) == 999


@pytest.mark.parametrize("name", sorted(p.name for p in (REPO / "config" / "trajectories").iterdir()))
def test_plan_text_fits_80_columns(name):
    r = run_tty("plan", f"config/trajectories/{name}")
    assert r.returncode == 0, r.stderr
    assert not _fits(r.stdout, 79) and not _fits(r.stderr, 79), r.stdout + r.stderr


def test_plan_plot_legend_threshold_limit_line_and_title(tmp_path):
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from gimbalctl.trajfile import load_trajectory

    config = cli_config()
    assert config.lock_warn_deg == 14.6
    traj = common.plan_spec(load_trajectory(REPO / NEAR_LOCK), config)
    fig = cli_plan.plan_figure(traj, config, NEAR_LOCK)
    try:
        legends = [[t.get_text() for t in ax.get_legend().get_texts()] for ax in fig.axes]
        assert "< 14.6 deg (lock_warn_deg)" in legends[2]
        assert not any("15 deg" in t for t in legends[2])
        assert "limit +-239.1 deg/s" in legends[1]
        assert fig._suptitle.get_text().startswith("near_lock.toml: planned, ")
    finally:
        plt.close(fig)


# ---------------------------------------------------------------------------------------------
# 9. --example NAME and euler_deg pan notes
# ---------------------------------------------------------------------------------------------

def test_example_by_name_and_unknown_names(capsys):
    assert cli.main(["--json", "plan", "--example", "tour"]) == 0
    assert json.loads(capsys.readouterr().out)["file"].endswith("tour.toml")
    assert cli.main(["plan", "--example", "tuor"]) == 2
    e = capsys.readouterr().err
    assert "--example" in e and "did you mean 'tour'" in e and len(e.strip().splitlines()) == 1
    assert cli.main(["plan"]) == 2
    assert "FILE or --example" in capsys.readouterr().err
    assert cli.main(["plan", str(REPO / "config/trajectories/tour.toml"), "--example", "tour"]) == 2
    assert "not both" in capsys.readouterr().err


def test_plan_notes_an_euler_pan_reached_the_short_way(tmp_path, capsys):
    f = tmp_path / "pan.toml"
    f.write_text('[[waypoint]]\neuler_deg = [0, 0, 0]\n[[waypoint]]\neuler_deg = [350, 0, 0]\nt = 3\n')
    assert cli.main(["--json", "plan", str(f)]) == 0
    notes = json.loads(capsys.readouterr().out)["notes"]
    assert any("euler_deg pan 350" in n and "-10.0 deg" in n for n in notes), notes
    f.write_text('[[waypoint]]\njoints_deg = [0, 0, 0]\n[[waypoint]]\njoints_deg = [350, 0, 0]\nt = 3\n')
    assert cli.main(["--json", "plan", str(f)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert not any("euler_deg" in n for n in rep["notes"])


@pytest.mark.parametrize("argv, needle", [
    (["track", "--input", "/tmp"], "--input '/tmp': is a directory"),
    (["track", "--input", "/nonexistent/x.ndjson"], "no such file"),
    (["view", "/nonexistent/run.csv"], "record '/nonexistent/run.csv': no such file"),
    (["fleet", "play", "/nonexistent/t.toml", "--to", "cam1"], "no such file"),
])
def test_a_missing_or_directory_file_is_a_file_error_exit_3(argv, needle, capsys):
    assert cli.main(["--port", VPORT, *argv]) == 3
    e = capsys.readouterr().err
    assert needle in e and len(e.strip().splitlines()) == 1, e


@pytest.mark.parametrize("argv, code, needle", [
    (["fleet", "play", "config/trajectories/pan_sweep.toml", "--to", "cam1,,bad name"], 2, "not a gimbal name"),
    (["examples", "--show", "tuor"], 2, "did you mean 'tour'"),
    (["serve", "--zenoh", "--zenoh-config", "/nonexistent/z.json5"], 3, "no such file"),
])
def test_names_and_files_typed_on_the_command_line(argv, code, needle, capsys):
    assert cli.main(["--port", VPORT, *argv]) == code
    assert needle in capsys.readouterr().err


def test_findings_of_one_kind_are_cut_to_a_few_with_the_count_left_out():
    from gimbalctl.cli.common import FINDINGS_PER_KIND, by_kind

    texts = [f"waypoint {i}: euler_deg pan {i * 1.5:g} is an orientation, reached as pan {i + 360:.1f} deg"
             for i in range(12)] + ["gimbal lock: planned path comes within 0.5 deg", "segment 'a' bridged"]
    shown, left = by_kind(texts)
    assert shown == texts[:FINDINGS_PER_KIND] + texts[-2:]
    assert left == [(12 - FINDINGS_PER_KIND, texts[FINDINGS_PER_KIND])]
    assert by_kind(texts, all_rows=True) == (texts, [])
    assert by_kind(["segment 'a' bridged", "segment 'b' bridged"], limit=1)[1] == [(1, "segment 'b' bridged")]


def test_a_long_file_prints_a_few_notes_of_a_kind_and_plan_all_prints_every_one(tmp_path, capsys):
    """60 euler_deg waypoints whose pans are reached a turn away: 58 notes of one kind, not 58 lines."""
    from gimbalctl.cli.common import FINDINGS_PER_KIND

    path = tmp_path / "long.toml"
    lines = ['[trajectory]', 'name = "long"']
    for i in range(60):
        pan = (i * 100 + 180) % 360 - 180                   # 100 deg a waypoint: reached as a growing pan
        lines += ["[[waypoint]]", f"euler_deg = [{pan}, 0, 0]"] + (["duration = 1.0"] if i else [])
    path.write_text("\n".join(lines) + "\n")
    assert cli.main(["plan", str(path)]) == 0
    out = capsys.readouterr().out
    notes = [ln for ln in out.splitlines()
             if ln.startswith("note ") and "is an orientation" in ln and "more like" not in ln]
    more = [ln for ln in out.splitlines() if "more like 'waypoint" in ln]
    assert len(notes) == FINDINGS_PER_KIND and len(more) == 1, out
    n_all = int(more[0].split("and ")[1].split()[0]) + FINDINGS_PER_KIND
    assert cli.main(["plan", str(path), "--all"]) == 0
    out_all = capsys.readouterr().out
    assert sum("is an orientation" in ln for ln in out_all.splitlines()) == n_all > 20
    assert "more like" not in out_all
    # play prints the same few before anything moves, and names plan --all for the rest
    assert cli.main(["--port", "sim://?clock=virtual", "play", str(path), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert sum("is an orientation" in ln for ln in err.splitlines()) == FINDINGS_PER_KIND + 1
    assert "gimbalctl plan FILE --all" in err
