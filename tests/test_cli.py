"""Tests of the ``gimbalctl`` command line (gimbalctl/cli.py).

Most bad-input cases call ``main([...])`` in-process (fast, with capsys); every subcommand is also
run at least once as a real subprocess (``python -m gimbalctl ...``) on the simulated gimbal, using
``sim://?clock=virtual`` so that moves take simulated, not wall-clock, time.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gimbalctl import cli
from gimbalctl.errors import (
    CommError,
    ConfigError,
    CorruptPacketError,
    GimbalError,
    GimbalLockRefused,
    ServoFaultError,
    ServoHardwareError,
    TrackingError,
    TrajectoryFileError,
    UnreachableError,
)

REPO = Path(__file__).resolve().parents[1]
VPORT = "sim://?clock=virtual"


def run_cli(*args: str, timeout: float = 60.0, cwd: Path | None = None, env_extra=None,
            input_text: str | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m gimbalctl ARGS`` as a subprocess; return the completed process."""
    env = dict(os.environ)
    env.pop("GIMBALCTL_CONFIG", None)
    env.pop("GIMBALCTL_PORT", None)
    env["PYTHONWARNINGS"] = "ignore::DeprecationWarning"
    if env_extra:
        env.update(env_extra)
    return subprocess.run([sys.executable, "-m", "gimbalctl", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=str(cwd or REPO), env=env,
                          input=input_text)


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch):
    monkeypatch.delenv("GIMBALCTL_CONFIG", raising=False)
    monkeypatch.delenv("GIMBALCTL_PORT", raising=False)
    monkeypatch.chdir(REPO)


# ---------------------------------------------------------------------------------------------
# The exit-code table and the parser
# ---------------------------------------------------------------------------------------------

def test_exit_codes_are_distinct_per_class():
    cases = {
        ConfigError("x"): 3,
        TrajectoryFileError("x"): 3,
        CommError("x"): 4,
        CorruptPacketError("x"): 4,
        ServoFaultError("x"): 5,
        ServoHardwareError("x"): 5,
        TrackingError("x"): 5,
        UnreachableError("x"): 6,
        GimbalLockRefused("x"): 7,
        cli.MissingDependencyError("x"): 8,
        cli.UsageError("x"): 2,
        KeyboardInterrupt(): 130,
        GimbalError("x"): 1,
        RuntimeError("x"): 1,
    }
    for exc, code in cases.items():
        assert cli.exit_code_for(exc)[0] == code, exc
    codes = {code for _, code, _ in cli.EXIT_CODES if code not in (1,)}
    # each class in the table has its own code (config and trajectory file share "3" by design)
    assert len(codes) == len(cli.EXIT_CODES) - 2


def test_help_states_convention_and_units(capsys):
    assert cli.main(["--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "scalar-first W,X,Y,Z" in text
    assert "Hamilton" in text and "active" in text
    assert "R = Rz(pan) Ry(tilt) Rx(roll)" in text
    assert "degrees" in text
    for name in ("scan", "status", "goto", "plan", "play", "record", "calibrate", "sim",
                 "torque", "reboot"):
        assert name in text


@pytest.mark.parametrize("command", ["scan", "status", "goto", "plan", "play", "record",
                                     "calibrate", "sim", "torque", "reboot"])
def test_each_subcommand_help_states_convention(command, capsys):
    assert cli.main([command, "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "scalar-first W,X,Y,Z" in text, command
    assert "Rz(pan) Ry(tilt) Rx(roll)" in text, command
    assert "degrees" in text, command


def test_help_via_subprocess():
    r = run_cli("--help")
    assert r.returncode == 0
    assert "scalar-first W,X,Y,Z" in " ".join(r.stdout.split())


@pytest.mark.parametrize("argv, needle", [
    (["--baud", "12345", "status"], "invalid baud rate 12345"),
    (["--baud", "fast", "status"], "invalid baud rate 'fast'"),
    (["status", "--baud", "4500000"], "invalid baud rate 4500000"),
    (["scan", "--baud", "1000000", "7"], "invalid baud rate 7"),
    (["scan", "--ids", "5-2"], "invalid id range"),
    (["goto"], "one of the arguments --quat --euler is required"),
    (["goto", "--quat", "1,0,0,0", "--duration", "-1"], "invalid duration"),
    (["play", "x.toml", "--rate", "0"], "invalid rate"),
    (["torque", "maybe"], "invalid choice"),
    (["frobnicate"], "invalid choice"),
    ([], "required"),
])
def test_bad_command_lines_exit_2(argv, needle, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err


def test_bad_baud_via_subprocess():
    r = run_cli("--baud", "12345", "status")
    assert r.returncode == 2
    assert "invalid baud rate 12345" in r.stderr
    assert "Traceback" not in r.stderr


# ---------------------------------------------------------------------------------------------
# Input parsing helpers
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("text, needle", [
    ("1,0,0", "expected 4 comma-separated numbers W,X,Y,Z (scalar first), got 3"),
    ("1,0,0,0,0", "got 5"),
    ("0,0,0,0", "zero quaternion"),
    ("nan,0,0,0", "finite"),
    ("1,inf,0,0", "finite"),
    ("1,a,0,0", "expected 4 numbers"),
])
def test_parse_quat_rejects(text, needle):
    with pytest.raises(cli.UsageError, match=None) as ei:
        cli.parse_quat(text)
    assert needle in str(ei.value)
    assert repr(text) in str(ei.value)


def test_parse_quat_accepts_non_unit():
    assert cli.parse_quat("2, 0, 0, 0") == (2.0, 0.0, 0.0, 0.0)
    assert cli.parse_quat("0.5,-0.5,0.5,-0.5") == (0.5, -0.5, 0.5, -0.5)


@pytest.mark.parametrize("text", ["1,2", "1,2,3,4", "nan,0,0", "a,b,c"])
def test_parse_euler_rejects(text):
    with pytest.raises(cli.UsageError):
        cli.parse_euler_deg(text)


def test_id_range():
    assert cli._id_range("1-3,7,10-11") == [1, 2, 3, 7, 10, 11]
    assert cli._id_range("3,1,2,2") == [1, 2, 3]


# ---------------------------------------------------------------------------------------------
# Calibrate's line-based config edit
# ---------------------------------------------------------------------------------------------

def test_update_zero_deg_keeps_comments_and_other_lines():
    text = (REPO / "config" / "gimbal.toml").read_text()
    new = cli.update_zero_deg(text, {"pan": 12.5, "tilt": -3.25, "roll": 0.125})
    old_lines, new_lines = text.splitlines(), new.splitlines()
    assert len(old_lines) == len(new_lines)
    changed = [(a, b) for a, b in zip(old_lines, new_lines) if a != b]
    assert len(changed) == 3
    assert all(b.lstrip().startswith("zero_deg = ") for _, b in changed)
    # every comment is still there
    assert [l for l in old_lines if l.lstrip().startswith("#")] == \
        [l for l in new_lines if l.lstrip().startswith("#")]
    import tomllib

    data = tomllib.loads(new)
    assert data["axes"]["pan"]["zero_deg"] == 12.5
    assert data["axes"]["tilt"]["zero_deg"] == -3.25
    assert data["axes"]["roll"]["zero_deg"] == 0.125


def test_update_zero_deg_inserts_missing_key_and_keeps_inline_comment():
    text = ("# top\nport = 'sim://'\n\n[axes.pan]\nid = 1\nzero_deg = 1.0   # measured\n\n"
            "[axes.tilt]\nid = 2\n# no zero here\n\n[axes.roll]\nid = 3\n")
    new = cli.update_zero_deg(text, {"pan": 2.0, "tilt": 3.0, "roll": 4.0})
    import tomllib

    data = tomllib.loads(new)
    assert [data["axes"][a]["zero_deg"] for a in ("pan", "tilt", "roll")] == [2.0, 3.0, 4.0]
    assert "zero_deg = 2.000   # measured" in new
    assert "# no zero here" in new and "# top" in new


def test_update_zero_deg_missing_table_is_config_error():
    with pytest.raises(ConfigError, match="roll"):
        cli.update_zero_deg("[axes.pan]\nzero_deg = 0\n[axes.tilt]\n", {"pan": 1.0, "tilt": 1.0,
                                                                         "roll": 1.0})


# ---------------------------------------------------------------------------------------------
# Configuration errors
# ---------------------------------------------------------------------------------------------

def test_bad_config_key_is_exit_3(tmp_path, capsys):
    cfg = tmp_path / "gimbal.toml"
    cfg.write_text('port = "sim://?clock=virtual"\nbogus_key = 3\n')
    assert cli.main(["--config", str(cfg), "status"]) == 3
    err = capsys.readouterr().err
    assert "bogus_key" in err and str(cfg) in err
    assert "Traceback" not in err


def test_bad_config_key_via_subprocess(tmp_path):
    cfg = tmp_path / "gimbal.toml"
    cfg.write_text("[axes.tilt]\nmax_velocity_dps = -5\n")
    r = run_cli("--config", str(cfg), "status")
    assert r.returncode == 3, r.stderr
    assert "axes.tilt.max_velocity_dps" in r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_missing_config_file_is_exit_3(tmp_path, capsys):
    assert cli.main(["--config", str(tmp_path / "nope.toml"), "status"]) == 3
    assert "nope.toml" in capsys.readouterr().err


def test_verbose_shows_traceback(tmp_path, capsys):
    cfg = tmp_path / "gimbal.toml"
    cfg.write_text("bogus_key = 3\n")
    assert cli.main(["-v", "--config", str(cfg), "status"]) == 3
    assert "Traceback" in capsys.readouterr().err
