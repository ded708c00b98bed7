"""The ``gimbalctl`` command line: the only module of gimbalctl that prints.

Conventions at this edge: quaternions are scalar-first ``W,X,Y,Z`` (Hamilton product, active
rotation, right-handed frames), the gimbal chain is R = Rz(pan) @ Ry(tilt) @ Rx(roll), and every
angle typed or shown here is in degrees (the library works in radians).

Every error class maps to one exit code (``EXIT_CODES`` below); an error is shown as one line on
stderr, with the traceback only under ``-v``. Warnings the library issues (``GimbalLockWarning``
among them) are shown as one line each on stderr as soon as they are issued, which for ``goto``
and ``play`` is while planning, before anything moves.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import math
import os
import re
import signal
import sys
import time
import traceback
import warnings
from pathlib import Path
from typing import Any, Callable, Sequence

from gimbalctl import __version__
from gimbalctl.config import BAUD_RATES
from gimbalctl.errors import (
    CommError,
    ConfigError,
    GimbalError,
    GimbalLockRefused,
    GimbalLockWarning,
    ServoFaultError,
    TrajectoryFileError,
    UnreachableError,
)

log = logging.getLogger(__name__)

AXES = ("pan", "tilt", "roll")

CONVENTION = (
    "Conventions: quaternions are scalar-first W,X,Y,Z (Hamilton product, active rotation, "
    "right-handed frames); the gimbal chain is R = Rz(pan) Ry(tilt) Rx(roll); angles at the "
    "command line are in degrees, durations in seconds, rates in Hz."
)

# Baud rates an X-series servo can be set to that dynamixel-sdk 4.1.0 can also open: the one list,
# gimbalctl.config.BAUD_RATES (the config key accepts the same).
SUPPORTED_BAUDS = BAUD_RATES
# scan --all-bauds: the same rates, the most likely first
COMMON_SCAN_BAUDS = tuple(sorted(BAUD_RATES, key=lambda b: (57600, 1_000_000, 115200).index(b)
                                 if b in (57600, 1_000_000, 115200) else 3))


class UsageError(Exception):
    """A command-line value is wrong (bad quaternion, axis, range...); exit code 2 like argparse."""


class MissingDependencyError(Exception):
    """An optional dependency (an extra such as ``plot``) is not installed."""


# One table: exception class -> (exit code, label). Checked in order, so subclasses come first.
EXIT_OK = 0
EXIT_CODES: tuple[tuple[type[BaseException], int, str], ...] = (
    (UsageError, 2, "usage error"),
    (TrajectoryFileError, 3, "trajectory file error"),
    (ConfigError, 3, "configuration error"),
    (CommError, 4, "communication error"),
    (ServoFaultError, 5, "servo fault"),
    (UnreachableError, 6, "unreachable target"),
    (GimbalLockRefused, 7, "refused (gimbal lock)"),
    (MissingDependencyError, 8, "missing optional dependency"),
    (GimbalError, 1, "error"),
    (KeyboardInterrupt, 130, "interrupted"),
)
EXIT_USAGE = 2  # argparse's own code for a bad command line
EXIT_INTERNAL = 1  # an unexpected exception (a bug): shown with its type


def exit_code_for(exc: BaseException) -> tuple[int, str]:
    """Return ``(exit code, label)`` for an exception, from ``EXIT_CODES``."""
    for cls, code, label in EXIT_CODES:
        if isinstance(exc, cls):
            return code, label
    return EXIT_INTERNAL, "internal error"


# --------------------------------------------------------------------------------------------
# Output helpers (the only printing in gimbalctl)
# --------------------------------------------------------------------------------------------

def _out(text: str = "") -> None:
    print(text, file=sys.stdout, flush=True)


def _err(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _json_out(data: Any) -> None:
    _out(json.dumps(_jsonable(data), indent=2, allow_nan=False))


def _jsonable(x: Any) -> Any:
    """Convert numpy scalars/arrays, tuples and non-finite floats into plain JSON values."""
    try:
        import numpy as np
    except ImportError:  # pragma: no cover - numpy is a hard dependency
        np = None
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if np is not None and isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if np is not None and isinstance(x, np.generic):
        return _jsonable(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, Path):
        return str(x)
    return x


# Library code often both logs and warns the same text; show it once. Texts shown recently, by
# either path, are remembered here (normalised), and the other path skips them.
_RECENT: "collections.deque[str]" = collections.deque(maxlen=32)


def _norm_text(text: str) -> str:
    return " ".join(str(text).split())


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """``warnings.showwarning`` replacement: one clear line per warning on stderr."""
    text = _norm_text(message)
    if text in _RECENT:
        return
    _RECENT.append(text)
    if issubclass(category, GimbalLockWarning) and not text.lower().startswith("gimbal lock"):
        _err(f"warning: gimbal lock: {text}")
    else:
        _err(f"warning: {text}")


_PENDING_ERRORS: list[str] = []


class _LogFilter(logging.Filter):
    """Drop a WARNING record whose text was just shown as a warning (or remember it for the warning).

    Without -v, ERROR records are held back until the command ends: library code often logs the
    error it is about to raise, and the CLI shows that error once, as its last line.
    """

    def __init__(self, hold_errors: bool) -> None:
        super().__init__()
        self.hold_errors = hold_errors

    def filter(self, record: logging.LogRecord) -> bool:
        if self.hold_errors and record.levelno >= logging.ERROR:
            _PENDING_ERRORS.append(_norm_text(record.getMessage()))
            return False
        if record.levelno != logging.WARNING:
            return True
        text = _norm_text(record.getMessage())
        if text in _RECENT:
            return False
        _RECENT.append(text)
        return True


class _LogFormatter(logging.Formatter):
    """Plain ``warning: ...`` / ``error: ...`` lines by default; logger names and levels under -v."""

    def __init__(self, verbose: bool) -> None:
        super().__init__("%(levelname)s %(name)s: %(message)s")
        self.verbose = verbose

    def format(self, record: logging.LogRecord) -> str:
        if self.verbose:
            return super().format(record)
        return f"{record.levelname.lower()}: {record.getMessage()}"


def _fmt_deg(rad: float, prec: int = 2) -> str:
    return f"{math.degrees(float(rad)) + 0.0:.{prec}f}"


def _z(v: float) -> float:
    """Round-trip-free "no negative zero" for display: -0.0 -> 0.0."""
    return float(v) + 0.0


# --------------------------------------------------------------------------------------------
# Argument types
# --------------------------------------------------------------------------------------------

def _baud(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"invalid baud rate {text!r}: expected an integer, one of "
            f"{', '.join(map(str, SUPPORTED_BAUDS))}") from None
    if value not in SUPPORTED_BAUDS:
        raise argparse.ArgumentTypeError(
            f"invalid baud rate {value}: an X-series servo supports "
            f"{', '.join(map(str, SUPPORTED_BAUDS))}")
    return value


def _add_on_lock(p: argparse.ArgumentParser) -> None:
    """The --on-lock option of the commands that plan (goto, plan, play)."""
    p.add_argument("--on-lock", choices=("warn", "error", "avoid"), default=None,
                   help="gimbal-lock policy (default: the config's on_lock)")


def _positive_float(name: str) -> Callable[[str], float]:
    def conv(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid {name} {text!r}: expected a number") from None
        if not math.isfinite(value) or value <= 0:
            raise argparse.ArgumentTypeError(f"invalid {name} {text!r}: expected a finite number > 0")
        from gimbalctl.trajectory import MAX_TRAJECTORY_S

        if name == "duration" and value > MAX_TRAJECTORY_S:
            raise argparse.ArgumentTypeError(f"invalid duration {text!r}: expected 0 < duration <= "
                                             f"{MAX_TRAJECTORY_S:g} s (24 h)")
        return value
    conv.__name__ = name
    return conv


def _rate_hz(text: str) -> float:
    value = _positive_float("rate")(text)
    if value > 1000.0:
        raise argparse.ArgumentTypeError(f"invalid rate {text!r}: expected 0 < HZ <= 1000")
    return value


def _nonneg_float(name: str) -> Callable[[str], float]:
    def conv(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid {name} {text!r}: expected a number") from None
        if not math.isfinite(value) or value < 0:
            raise argparse.ArgumentTypeError(f"invalid {name} {text!r}: expected a finite number >= 0")
        return value
    conv.__name__ = name
    return conv


def _id_range(text: str) -> list[int]:
    """Parse ``1-10,20,30-32`` into sorted unique servo ids in 0..252."""
    ids: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        m = re.fullmatch(r"(\d+)(?:\s*-\s*(\d+))?", part)
        if not m:
            raise argparse.ArgumentTypeError(
                f"invalid id range {text!r}: expected e.g. '1-20' or '1,2,3' or '1-3,10'")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        if lo > hi or hi > 252:
            raise argparse.ArgumentTypeError(
                f"invalid id range {part!r}: ids are 0..252 and the range must be increasing")
        ids.update(range(lo, hi + 1))
    if not ids:
        raise argparse.ArgumentTypeError(f"invalid id range {text!r}: no ids")
    return sorted(ids)


def _parse_numbers(text: str, flag: str, names: str, what: str) -> tuple[float, ...]:
    """Parse comma-separated ``names`` (e.g. "W,X,Y,Z") given to ``flag`` into finite floats."""
    count = names.count(",") + 1
    parts = [p.strip() for p in text.replace(" ", ",").split(",") if p.strip() != ""]
    if len(parts) != count:
        raise UsageError(f"invalid {flag} {text!r}: expected {count} comma-separated {what}, "
                         f"got {len(parts)}")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise UsageError(f"invalid {flag} {text!r}: expected {count} numbers {names}") from None
    if not all(math.isfinite(v) for v in values):
        raise UsageError(f"invalid {flag} {text!r}: {'components' if flag == '--quat' else 'angles'} "
                         f"must be finite (no NaN or inf)")
    return values


def parse_quat(text: str) -> tuple[float, float, float, float]:
    """Parse ``W,X,Y,Z`` (scalar first) into four finite floats; the norm must be non-zero.

    The result is not normalised here; see ``_normalised_quat``.
    """
    values = _parse_numbers(text, "--quat", "W,X,Y,Z", "numbers W,X,Y,Z (scalar first)")
    if math.sqrt(sum(v * v for v in values)) < 1e-9:
        raise UsageError(f"invalid --quat {text!r}: a zero quaternion is not a rotation")
    return values  # type: ignore[return-value]


def parse_euler_deg(text: str) -> tuple[float, float, float]:
    """Parse ``PAN,TILT,ROLL`` in degrees into three finite floats."""
    return _parse_numbers(text, "--euler", "PAN,TILT,ROLL",  # type: ignore[return-value]
                          "angles PAN,TILT,ROLL in degrees")


def _normalised_quat(q: Sequence[float]):
    import numpy as np

    arr = np.asarray(q, dtype=float)
    norm = float(np.linalg.norm(arr))
    if abs(norm - 1.0) > 1e-3:  # the trajectory files' tolerance: 4-decimal input is fine
        _err(f"note: --quat had norm {norm:.6g}; normalised to unit length")
    return arr / norm


# --------------------------------------------------------------------------------------------
# The parser
# --------------------------------------------------------------------------------------------

def _exit_code_help() -> str:
    """The exit codes, in order, as one sentence for --help (built from EXIT_CODES)."""
    labels: dict[int, list[str]] = {0: ["ok"]}
    for _, code, label in EXIT_CODES:
        labels.setdefault(code, [])
        if label not in labels[code]:
            labels[code].append(label)
    labels[EXIT_INTERNAL] = ["other error (including an unexpected one)"]
    return ", ".join(f"{code} {' / '.join(v)}" for code, v in sorted(labels.items()))


EPILOG = (
    CONVENTION + "\n\n"
    "Exit codes: " + _exit_code_help() + ".\n\n"
    "Ports: a serial device path (/dev/ttyUSB0, or the pty `gimbalctl sim` prints), or "
    "'sim://' for the in-process simulated gimbal ('sim://?clock=virtual' runs on simulated time, "
    "'sim://?bus=FILE' loads a simulated bus description)."
)


class _Formatter(argparse.HelpFormatter):
    """Wrap description and epilog paragraph by paragraph (blank lines are kept)."""

    def __init__(self, prog: str) -> None:
        super().__init__(prog, max_help_position=30)

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        import textwrap

        paras = [" ".join(p.split()) for p in text.split("\n\n")]
        return "\n\n".join(textwrap.fill(p, width, initial_indent=indent,
                                          subsequent_indent=indent) for p in paras)


def _add_common(p: argparse.ArgumentParser, *, with_baud: bool = True, with_json: bool = False) -> None:
    """Options accepted both before and after the subcommand (SUPPRESS keeps the global value)."""
    g = p.add_argument_group("global options (also accepted before the subcommand)")
    g.add_argument("--config", metavar="PATH", default=argparse.SUPPRESS,
                   help="configuration file (default: $GIMBALCTL_CONFIG, else ./config/gimbal.toml, "
                        "else built-in defaults)")
    g.add_argument("--port", metavar="PORT", default=argparse.SUPPRESS,
                   help="serial device or sim:// URL (overrides $GIMBALCTL_PORT and the config)")
    if with_baud:
        g.add_argument("--baud", metavar="N", type=_baud, default=argparse.SUPPRESS,
                       help="bus baud rate (overrides the config)")
    g.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                   help="more logging; show tracebacks on errors")
    if with_json:
        g.add_argument("--json", action="store_true", default=argparse.SUPPRESS,
                       help="print the result as JSON on stdout")


def build_parser() -> argparse.ArgumentParser:
    """Build the argparse parser for ``gimbalctl``."""
    parser = argparse.ArgumentParser(
        prog="gimbalctl",
        description="Control a pan-tilt-roll gimbal of three Dynamixel X-series servos "
                    "(Protocol 2.0), or its simulation.\n\n" + CONVENTION,
        epilog=EPILOG,
        formatter_class=_Formatter,
    )
    parser.add_argument("--version", action="version", version=f"gimbalctl {__version__}")
    parser.add_argument("--config", metavar="PATH", default=None,
                        help="configuration file (default: $GIMBALCTL_CONFIG, else "
                             "./config/gimbal.toml, else built-in defaults)")
    parser.add_argument("--port", metavar="PORT", default=None,
                        help="serial device or sim:// URL (overrides $GIMBALCTL_PORT and the config)")
    parser.add_argument("--baud", metavar="N", type=_baud, default=None,
                        help="bus baud rate (overrides the config)")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more logging (-vv for debug); show tracebacks on errors")
    parser.add_argument("--json", action="store_true", default=False,
                        help="print data (scan, status, plan, goto, play, record, calibrate) as JSON")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def add(name: str, help_: str, description: str, **kw) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, description=description + "\n\n" + CONVENTION,
                           formatter_class=_Formatter, **kw)
        return p

    # scan
    p = add("scan", "find servos on the bus (id, model, firmware, baud)",
            "Ping servo ids and list the ones that answer, with model and firmware. "
            "With --all-bauds, try the common baud rates in turn.")
    p.add_argument("--baud", dest="scan_bauds", metavar="N", type=_baud, nargs="+",
                   default=None, help="baud rate(s) to try (default: the configured one)")
    p.add_argument("--all-bauds", action="store_true",
                   help=f"try the common rates {', '.join(map(str, COMMON_SCAN_BAUDS))}")
    p.add_argument("--ids", type=_id_range, metavar="RANGE", default=None,
                   help="ids to ping, e.g. '1-20' or '1,2,3' (default: 0-252 via broadcast ping "
                        "when available, else 1-20)")
    _add_common(p, with_baud=False, with_json=True)
    p.set_defaults(func=cmd_scan)

    # status
    p = add("status", "show per-axis state, the orientation and the lock margin",
            "Per axis: id, model, position (deg), velocity (deg/s), temperature (C), input voltage "
            "(V), torque, decoded hardware errors. Then the orientation as a quaternion W,X,Y,Z and "
            "as pan/tilt/roll (deg), and the gimbal-lock margin (deg from tilt = +-90).")
    _add_common(p, with_json=True)
    p.set_defaults(func=cmd_status)

    # goto
    p = add("goto", "plan a move to one orientation and execute it",
            "Plan a move from the present pose to a target orientation and execute it. Warnings "
            "(gimbal lock) are printed before anything moves. A negative first component must be "
            "written with '=': --quat=-0.7,0,0.7,0.")
    tgt = p.add_mutually_exclusive_group(required=True)
    tgt.add_argument("--quat", metavar="W,X,Y,Z",
                     help="target quaternion, scalar first (normalised if not unit; zero/NaN refused)")
    tgt.add_argument("--euler", metavar="PAN,TILT,ROLL",
                     help="target as pan,tilt,roll in degrees, R = Rz(pan) Ry(tilt) Rx(roll): an "
                          "orientation, reached by the shortest rotation within the limits. With an "
                          "extended-position (multi-turn) pan and |PAN| > 180 these exact joints are the "
                          "target instead (straight line in joint space: --euler 800,0,0 goes to pan "
                          "800, not 80; refused if outside the limits)")
    p.add_argument("--duration", metavar="S", type=_positive_float("duration"), default=None,
                   help="requested duration in seconds (stretched if the servo limits need more)")
    _add_on_lock(p)
    _add_common(p, with_json=True)
    p.set_defaults(func=cmd_goto)

    # plan
    p = add("plan", "dry-run a trajectory file: timing, peak rates, lock margin",
            "Load and plan a trajectory file (TOML or CSV) without moving: duration, per-segment "
            "times, stretched segments, peak joint rates against the limits, minimum lock margin "
            "and the warning windows. --plot draws joint angles, velocities and the lock margin "
            "(needs matplotlib: pip install 'gimbalctl[plot]').")
    p.add_argument("file", metavar="FILE", help="trajectory file (.toml or .csv)")
    p.add_argument("--plot", metavar="OUT.png", default=None, help="write a plot to this image file")
    _add_on_lock(p)
    _add_common(p, with_json=True)
    p.set_defaults(func=cmd_plan)

    # play
    p = add("play", "plan and stream a trajectory file to the gimbal",
            "Plan a trajectory file and stream it to the servos. Gimbal-lock warnings are printed "
            "before anything moves. A progress line (time, segment, lock margin) goes to stderr "
            "when it is a terminal, or with --progress. At the end: largest tracking error and "
            "overruns. Exit is non-zero on a fault.")
    p.add_argument("file", metavar="FILE", help="trajectory file (.toml or .csv)")
    p.add_argument("--rate", metavar="HZ", type=_rate_hz, default=None,
                   help="control rate in Hz (default: the config's control_rate_hz)")
    p.add_argument("--record", metavar="OUT.csv", default=None,
                   help="write commanded and measured samples to this CSV file")
    _add_on_lock(p)
    prog = p.add_mutually_exclusive_group()
    prog.add_argument("--progress", dest="progress", action="store_true", default=None,
                      help="show the progress line even when stderr is not a terminal")
    prog.add_argument("--no-progress", dest="progress", action="store_false",
                      help="never show the progress line")
    _add_common(p, with_json=True)
    p.set_defaults(func=cmd_play)

    # record
    p = add("record", "teach mode: move the gimbal by hand and save a trajectory file",
            "Switch torque off, sample the orientation while you move the gimbal by hand, and "
            "write the samples as waypoints (quaternions W,X,Y,Z with times) to a TOML trajectory "
            "file that `gimbalctl play` accepts. Stops after --duration seconds, or on Ctrl-C.")
    p.add_argument("out", metavar="OUT.toml", help="trajectory file to write")
    p.add_argument("--rate", metavar="HZ", type=_rate_hz, default=10.0,
                   help="sampling rate in Hz (default 10)")
    p.add_argument("--duration", metavar="S", type=_positive_float("duration"), default=None,
                   help="stop after this many seconds (default: until Ctrl-C)")
    p.add_argument("--min-angle-deg", metavar="D", type=_nonneg_float("min-angle-deg"),
                   default=1.0,
                   help="keep a sample only when it is at least D degrees from the last kept one "
                        "(default 1; the first and last samples are always kept)")
    p.add_argument("--name", default=None, help="trajectory name written to the file")
    p.add_argument("--force", action="store_true", help="overwrite OUT.toml if it exists")
    _add_common(p, with_json=True)
    p.set_defaults(func=cmd_record)

    # calibrate
    p = add("calibrate", "set zero offsets: level and forward becomes pan = tilt = roll = 0",
            "Switch torque off; you set the gimbal level and facing forward; the tool reads the "
            "three servo positions and writes zero_deg for each axis into the configuration file "
            "(keeping its comments), or prints the lines to paste with --print.")
    p.add_argument("--print", dest="print_only", action="store_true",
                   help="print the zero_deg lines instead of editing the config file")
    p.add_argument("--yes", "-y", action="store_true",
                   help="do not wait for Enter (the gimbal is already level and forward)")
    _add_common(p, with_json=True)
    p.set_defaults(func=cmd_calibrate)

    # sim
    p = add("sim", "serve the simulated gimbal on a pseudo-terminal",
            "Serve the simulated gimbal (three virtual X-series servos speaking Protocol 2.0) on a "
            "pseudo-terminal, print its device path and a ready-to-copy status command, and serve "
            "until Ctrl-C.")
    p.add_argument("--bus", metavar="FILE", default=None,
                   help="simulated bus description (TOML, e.g. config/sim_bus.toml)")
    _add_common(p)
    p.set_defaults(func=cmd_sim)

    # torque
    p = add("torque", "switch torque on or off on all three axes",
            "Switch torque on or off on all three servos.")
    p.add_argument("state", choices=("on", "off"))
    _add_common(p)
    p.set_defaults(func=cmd_torque)

    # reboot
    p = add("reboot", "reboot one servo (by axis name) or all three",
            "Reboot a servo (clears a latched hardware error; torque comes back off). AXIS is "
            "pan, tilt or roll; without it all three are rebooted.")
    p.add_argument("axis", metavar="AXIS", nargs="?", default=None,
                   help="pan, tilt or roll (default: all)")
    _add_common(p)
    p.set_defaults(func=cmd_reboot)

    return parser


# --------------------------------------------------------------------------------------------
# Shared plumbing
# --------------------------------------------------------------------------------------------

def _load_config(args: argparse.Namespace):
    from gimbalctl.config import load_config

    if args.config is not None and not Path(args.config).is_file():
        raise ConfigError(f"config file {args.config!r} not found")
    return load_config(args.config, port=args.port, baud=args.baud)


def _with_on_lock(config, on_lock: str | None):
    """Return the config with ``on_lock`` overridden (when given); GimbalConfig is frozen."""
    return config if on_lock is None else config.replace(on_lock=on_lock)


def _connect(config, *, configure: bool = True):
    """Connect to the gimbal. ``configure=False`` only pings and checks models: no configuration
    writes and no torque change (for read-only commands, and to reach a servo whose hardware error
    would make configuring it fail)."""
    from gimbalctl.controller import Gimbal

    if configure:
        return Gimbal.connect(config)
    return Gimbal.connect(config, configure=False)


def _load_trajectory(path: str):
    from gimbalctl.trajfile import load_trajectory

    if not Path(path).exists():
        raise TrajectoryFileError(f"trajectory file {path!r} not found")
    if Path(path).is_dir():
        raise TrajectoryFileError(f"trajectory file {path!r} is a directory")
    return load_trajectory(path)


def _plan_notes(traj) -> None:
    """Before moving: say what the lock policy changed, and the planner's notes (stderr)."""
    lock = traj.lock
    if lock is None:
        return
    if getattr(lock, "avoided", False):
        _err(f"on_lock = avoid: detour planned around gimbal lock, largest deviation from the "
             f"requested path {_fmt_deg(getattr(lock, 'max_deviation_rad', 0.0))} deg")
    for note in getattr(lock, "notes", []) or []:
        text = _norm_text(note)
        if text in _RECENT:        # a large joint-space bridge: already shown as a warning line
            continue
        _err(f"note: {text}")


def _plan_spec(spec, config, *, on_lock: str, start_joints=None):
    from gimbalctl.trajectory import plan

    kwargs: dict[str, Any] = dict(start_joints=start_joints, on_lock=on_lock,
                                  lock_warn_rad=config.lock_warn_rad)
    interp = getattr(spec, "interpolation", None)
    if interp:
        kwargs["interpolation"] = interp
    return plan(spec.waypoints, config.kinematics(), config.max_velocity_rad_s(),
                config.max_accel_rad_s2(), **kwargs)


# --------------------------------------------------------------------------------------------
# Commands
# --------------------------------------------------------------------------------------------

def _want_json(args: argparse.Namespace) -> bool:
    return bool(getattr(args, "json", False))


# ---- status ---------------------------------------------------------------------------------

def _fmt_hw(d: dict) -> str:
    names = d.get("hardware_errors") or []
    raw = int(d.get("hardware_error", 0) or 0)
    if not names and not raw:
        return "none"
    return f"0x{raw:02X} " + ",".join(names) if raw else ",".join(names)


# (title, formatter of one per-axis dict from Gimbal.status(), right-aligned?)
_STATUS_COLUMNS: tuple[tuple[str, Callable[[dict], str], bool], ...] = (
    ("axis", lambda d: str(d["axis"]), False),
    ("id", lambda d: str(d["id"]), True),
    ("model", lambda d: str(d["model"]), False),
    ("pos(deg)", lambda d: f"{_z(d['position_deg']):.2f}", True),
    ("vel(deg/s)", lambda d: f"{_z(d['velocity_dps']):.1f}", True),
    ("temp(C)", lambda d: f"{d['temperature_c']:.0f}", True),
    ("volt(V)", lambda d: f"{d['input_voltage_v']:.1f}", True),
    ("torque", lambda d: "on" if d["torque"] else "off", False),
    ("hw errors", _fmt_hw, False),
)


def _status_dict(g) -> dict:
    import numpy as np

    raw = g.status()   # {"pan": {...}, "tilt": {...}, "roll": {...}}
    axes = {name: dict(raw[name], axis=name) for name in AXES}
    joints = np.asarray(g.joints(), dtype=float)
    q = np.asarray(g.orientation(), dtype=float)
    margin = float(g.kinematics.lock_margin(joints))
    return {
        "port": g.config.port,
        "port_description": getattr(getattr(g.bus, "opened", None), "description", None),
        "axes": axes,
        "joints_deg": {name: math.degrees(float(j)) for name, j in zip(AXES, joints)},
        "quaternion_wxyz": [float(v) for v in q],
        "lock_margin_deg": math.degrees(margin),
    }


def cmd_status(args: argparse.Namespace) -> int:
    config = _load_config(args)
    with _connect(config, configure=False) as g:  # read-only: no torque change, works on a faulted servo
        data = _status_dict(g)
    if _want_json(args):
        _json_out(data)
        return EXIT_OK
    _out(f"port {data['port_description'] or data['port']}")
    rows = [[title for title, _, _ in _STATUS_COLUMNS]]
    rows += [[fmt(d) for _, fmt, _ in _STATUS_COLUMNS] for d in data["axes"].values()]
    widths = [max(len(r[i]) for r in rows) for i in range(len(_STATUS_COLUMNS))]
    right = [r for _, _, r in _STATUS_COLUMNS]
    for r in rows:
        _out("  ".join(c.rjust(w) if rj else c.ljust(w)
                       for c, w, rj in zip(r, widths, right)).rstrip())
    q = data["quaternion_wxyz"]
    j = data["joints_deg"]
    _out(f"orientation  quat (w,x,y,z) = {q[0]:.6f},{q[1]:.6f},{q[2]:.6f},{q[3]:.6f}")
    _out(f"             pan {j['pan']:.2f} deg  tilt {j['tilt']:.2f} deg  roll {j['roll']:.2f} deg")
    lock_warn_deg = math.degrees(float(getattr(config, "lock_warn_rad", math.radians(15))))
    flag = "  (within the warning zone)" if data["lock_margin_deg"] < lock_warn_deg else ""
    _out(f"lock margin  {data['lock_margin_deg']:.2f} deg from tilt = +-90{flag}")
    return EXIT_OK


# ---- goto -----------------------------------------------------------------------------------

def _target_quat(args: argparse.Namespace):
    import numpy as np

    if args.quat is not None:
        return _normalised_quat(parse_quat(args.quat))
    pan, tilt, roll = parse_euler_deg(args.euler)
    from gimbalctl.trajfile import chain_quat_from_euler_rad

    # the gimbal chain R = Rz(pan) Ry(tilt) Rx(roll), as in trajectory files' euler_deg
    return np.asarray(chain_quat_from_euler_rad(*np.radians([pan, tilt, roll])), dtype=float)


def _euler_joint_move(g, start, euler_deg, duration, config):
    """--euler with a multi-turn pan: a joint-space move to exactly these joints (whole pan turns kept),
    slowed (velocity / c, acceleration / c^2) to take ``duration`` when that is longer. UnreachableError
    naming the joint if they are outside the limits."""
    import numpy as np

    from gimbalctl.trajectory import plan_joint_move

    target = np.radians(np.asarray(euler_deg, dtype=float))
    kin = g.kinematics
    for k, name in enumerate(AXES):
        if not (kin.lower_rad[k] - 1e-9 <= target[k] <= kin.upper_rad[k] + 1e-9):
            ax = g.config.axes[name]
            raise UnreachableError(f"--euler: {name} = {euler_deg[k]:g} deg is outside the configured "
                                   f"limits {ax.min_deg:g} ... {ax.max_deg:g} deg; nothing was sent")
    vmax, amax = g.config.max_velocity_rad_s(), g.config.max_accel_rad_s2()
    traj = plan_joint_move(start, target, vmax, amax, kinematics=kin)
    if duration is not None and traj.duration < duration and traj.duration > 0:
        c = duration / traj.duration
        traj = plan_joint_move(start, target, vmax / c, amax / (c * c), kinematics=kin)
    lock = getattr(traj, "lock", None)
    if lock is not None and lock.min_margin_rad < config.lock_warn_rad:
        if config.on_lock == "error":
            raise GimbalLockRefused(f"--euler {','.join(f'{v:g}' for v in euler_deg)}: {lock.warn_message()}")
        import warnings

        warnings.warn(lock.warn_message(), GimbalLockWarning, stacklevel=2)
    return traj


def cmd_goto(args: argparse.Namespace) -> int:
    import numpy as np

    target = _target_quat(args)  # usage errors before touching the bus
    config = _with_on_lock(_load_config(args), args.on_lock)
    from gimbalctl.trajectory import plan_move

    with _connect(config) as g:
        start = np.asarray(g.planning_joints(), dtype=float)   # a servo a tick past a limit is on it
        euler = parse_euler_deg(args.euler) if args.euler is not None else None
        if (euler is not None and abs(euler[0]) > 180.0
                and config.axes["pan"].operating_mode == "extended_position"):
            traj = _euler_joint_move(g, start, euler, args.duration, config)
        else:
            traj = plan_move(start, target, g.kinematics, config.max_velocity_rad_s(),
                             config.max_accel_rad_s2(), duration=args.duration,
                             on_lock=config.on_lock, lock_warn_rad=config.lock_warn_rad)
        g.check_reachable(traj.joints, "goto")   # refused before "moving to ..." is printed
        # Any GimbalLockWarning has been printed by now: before the move starts.
        if not _want_json(args):
            _plan_notes(traj)
            end = np.round(np.degrees(traj.joints[-1]), 2) + 0.0
            stretched = ""
            if args.duration is not None and traj.duration > args.duration + 1e-6:
                stretched = (f" (requested {args.duration:g} s: stretched to respect the servo "
                             "limits)")
            _err(f"moving to pan {end[0]:.2f} tilt {end[1]:.2f} roll {end[2]:.2f} deg "
                 f"in {traj.duration:.2f} s{stretched}, min lock margin "
                 f"{_fmt_deg(traj.lock.min_margin_rad)} deg")
        result = g.execute(traj)
        q = np.asarray(g.orientation(), dtype=float)
        joints = np.asarray(g.joints(), dtype=float)
    from gimbalctl.rotation import quat_angle

    err_deg = math.degrees(float(quat_angle(q, target)))
    data = {
        "target_quaternion_wxyz": [float(v) for v in target],
        "planned_duration_s": float(traj.duration),
        "min_lock_margin_deg": math.degrees(float(traj.lock.min_margin_rad)),
        "final_quaternion_wxyz": [float(v) for v in q],
        "final_joints_deg": {n: math.degrees(float(v)) for n, v in zip(AXES, joints)},
        **_result_dict(result),
        "target_error_deg": err_deg,
    }
    if _want_json(args):
        _json_out(data)
    else:
        fj = data["final_joints_deg"]
        _out(f"reached pan {fj['pan']:.2f} tilt {fj['tilt']:.2f} roll {fj['roll']:.2f} deg; "
             f"error from target {err_deg:.3f} deg")
    return EXIT_OK


# ---- plan -----------------------------------------------------------------------------------

def _plan_report(traj, spec, config, path: str) -> dict:
    import numpy as np

    vmax = np.asarray(config.max_velocity_rad_s(), dtype=float)
    amax = np.asarray(config.max_accel_rad_s2(), dtype=float)
    peak_v = np.max(np.abs(traj.joint_velocities), axis=0) if len(traj.times) else np.zeros(3)
    peak_a = np.max(np.abs(traj.joint_accelerations), axis=0) if len(traj.times) else np.zeros(3)
    lock = traj.lock
    if lock is None:  # plan() always reports; only joint-space moves come without one
        from gimbalctl.lock import analyse

        lock = analyse(traj.times, traj.joints, traj.joint_velocities, config.kinematics(),
                       config.lock_warn_rad)
    segments = []
    for s in traj.segments:
        segments.append({
            "index": int(s.index),
            "requested_s": None if s.requested_s is None else float(s.requested_s),
            "planned_s": float(s.planned_s),
            "stretched": bool(s.stretched),
            "min_feasible_s": (None if getattr(s, "min_feasible_s", None) is None
                               else float(s.min_feasible_s)),
        })
    windows = []
    for w in lock.windows:
        t0, t1, m, rates = w
        windows.append({"t_start_s": float(t0), "t_end_s": float(t1),
                        "min_margin_deg": math.degrees(float(m)),
                        "peak_joint_rates_dps": {n: math.degrees(float(r))
                                                 for n, r in zip(AXES, np.asarray(rates))}})
    return {
        "file": str(path),
        "name": getattr(spec, "name", None),
        "interpolation": getattr(spec, "interpolation", None),
        "waypoints": len(spec.waypoints),
        "duration_s": float(traj.duration),
        "samples": int(len(traj.times)),
        "segments": segments,
        "peak_joint_rates_dps": {n: math.degrees(float(v)) for n, v in zip(AXES, peak_v)},
        "velocity_limits_dps": {n: math.degrees(float(v)) for n, v in zip(AXES, vmax)},
        "peak_joint_accels_dps2": {n: math.degrees(float(v)) for n, v in zip(AXES, peak_a)},
        "accel_limits_dps2": {n: math.degrees(float(v)) for n, v in zip(AXES, amax)},
        "min_lock_margin_deg": math.degrees(float(lock.min_margin_rad)),
        "min_lock_margin_time_s": float(lock.min_margin_time_s),
        "lock_threshold_deg": math.degrees(float(lock.threshold_rad)),
        "lock_windows": windows,
        "lock_policy": getattr(lock, "policy", None),
        "lock_avoided": bool(getattr(lock, "avoided", False)),
        "lock_max_deviation_deg": math.degrees(float(getattr(lock, "max_deviation_rad", 0.0))),
        "lock_unavoidable_waypoints": [str(x) for x in getattr(lock, "unavoidable", [])],
        "notes": [str(x) for x in getattr(lock, "notes", [])],
    }


def _print_plan_report(rep: dict) -> None:
    name = f" {rep['name']!r}" if rep.get("name") else ""
    _out(f"trajectory{name} from {rep['file']}: {rep['waypoints']} waypoints, "
         f"interpolation {rep.get('interpolation') or '-'}")
    _out(f"duration     {rep['duration_s']:.3f} s ({rep['samples']} samples)")
    _out("segments     #   requested   planned")
    for s in rep["segments"]:
        req = "-" if s["requested_s"] is None else f"{s['requested_s']:.3f} s"
        mark = "  STRETCHED" if s["stretched"] else ""
        _out(f"             {s['index']:<3d} {req:>9s}   {s['planned_s']:.3f} s{mark}")
    n_str = sum(1 for s in rep["segments"] if s["stretched"])
    if n_str:
        _out(f"             {n_str} segment(s) stretched to respect the servo limits")
    _out("peak rates   " + "   ".join(
        f"{n} {rep['peak_joint_rates_dps'][n]:.1f}/{rep['velocity_limits_dps'][n]:.1f} deg/s "
        f"({100 * rep['peak_joint_rates_dps'][n] / rep['velocity_limits_dps'][n]:.0f}%)"
        if rep["velocity_limits_dps"][n] else f"{n} {rep['peak_joint_rates_dps'][n]:.1f} deg/s"
        for n in AXES))
    _out("peak accels  " + "   ".join(
        f"{n} {rep['peak_joint_accels_dps2'][n]:.1f}/{rep['accel_limits_dps2'][n]:.1f} deg/s^2"
        for n in AXES))
    _out(f"lock margin  min {rep['min_lock_margin_deg']:.2f} deg at t = "
         f"{rep['min_lock_margin_time_s']:.3f} s (warning threshold "
         f"{rep['lock_threshold_deg']:.2f} deg)")
    if rep["lock_windows"]:
        for w in rep["lock_windows"]:
            rates = " ".join(f"{n} {v:.1f}" for n, v in w["peak_joint_rates_dps"].items())
            _out(f"  near lock  t {w['t_start_s']:.3f}-{w['t_end_s']:.3f} s, min margin "
                 f"{w['min_margin_deg']:.2f} deg, peak rates (deg/s) {rates}")
    else:
        _out("             no warning windows")
    if rep.get("lock_avoided"):
        _out(f"             on_lock = avoid: detour planned, largest deviation from the requested "
             f"path {rep['lock_max_deviation_deg']:.2f} deg")
    if rep.get("lock_unavoidable_waypoints"):
        _out("             waypoints inside the threshold (not avoidable): "
             + ", ".join(rep["lock_unavoidable_waypoints"]))
    for note in rep.get("notes", []):
        _out(f"note         {note}")


def _plot_plan(traj, config, out: str) -> None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise MissingDependencyError(
            f"--plot needs matplotlib ({exc}); install the plot extra: pip install 'gimbalctl[plot]'"
        ) from None
    import numpy as np

    kin = config.kinematics()
    t = np.asarray(traj.times)
    margin = np.degrees(np.asarray(kin.lock_margin(traj.joints), dtype=float))
    thr = math.degrees(float(traj.lock.threshold_rad))
    fig, axs = plt.subplots(3, 1, sharex=True, figsize=(9, 8))
    for i, n in enumerate(AXES):
        axs[0].plot(t, np.degrees(traj.joints[:, i]), label=n)
        axs[1].plot(t, np.degrees(traj.joint_velocities[:, i]), label=n)
    vmax = np.degrees(np.asarray(config.max_velocity_rad_s(), dtype=float))
    for i, n in enumerate(AXES):
        axs[1].axhline(vmax[i], ls=":", lw=0.8, color=f"C{i}")
        axs[1].axhline(-vmax[i], ls=":", lw=0.8, color=f"C{i}")
    axs[0].set_ylabel("joint angle (deg)")
    axs[1].set_ylabel("joint rate (deg/s)")
    axs[2].plot(t, margin, color="k", label="lock margin")
    axs[2].axhspan(0, thr, color="tab:red", alpha=0.2, label=f"< {thr:.0f} deg (warn)")
    axs[2].set_ylabel("lock margin (deg)")
    axs[2].set_xlabel("time (s)")
    for w in traj.lock.windows:
        for ax in axs:
            ax.axvspan(float(w[0]), float(w[1]), color="tab:red", alpha=0.08)
    for ax in axs:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    fig.suptitle(f"planned trajectory, {traj.duration:.2f} s")
    fig.tight_layout()
    try:
        fig.savefig(out)
    except OSError as exc:
        raise UsageError(f"--plot {out!r}: cannot write the image: {exc}") from None
    finally:
        plt.close(fig)


def cmd_plan(args: argparse.Namespace) -> int:
    if args.plot is not None:
        # Fail fast (before planning) when the plot extra is missing.
        try:
            import matplotlib  # noqa: F401
        except ImportError as exc:
            raise MissingDependencyError(
                f"--plot needs matplotlib ({exc}); install the plot extra: "
                "pip install 'gimbalctl[plot]'") from None
    config = _with_on_lock(_load_config(args), args.on_lock)
    spec = _load_trajectory(args.file)
    traj = _plan_spec(spec, config, on_lock=config.on_lock)
    rep = _plan_report(traj, spec, config, args.file)
    if args.plot is not None:
        _plot_plan(traj, config, args.plot)
        rep["plot"] = args.plot
    if _want_json(args):
        _json_out(rep)
    else:
        _print_plan_report(rep)
        if args.plot is not None:
            _out(f"plot written to {args.plot}")
    return EXIT_OK


# ---- play -----------------------------------------------------------------------------------

def _result_dict(result) -> dict:
    """Flatten a PlaybackResult (whatever its exact fields) into JSON-able data, degrees."""
    if result is None:
        return {}
    import dataclasses

    if dataclasses.is_dataclass(result):
        raw = {f.name: getattr(result, f.name) for f in dataclasses.fields(result)}
    elif isinstance(result, dict):
        raw = dict(result)
    else:
        raw = {k: v for k, v in vars(result).items() if not k.startswith("_")}
    out: dict[str, Any] = {}
    for k, v in raw.items():
        if hasattr(v, "shape") and getattr(v, "size", 0) > 16:
            continue  # sample arrays: not for the summary
        if k.endswith("_rad"):
            out[k[:-4] + "_deg"] = _jsonable(_deg_any(v))
        elif k.endswith("_rad_s"):
            out[k[:-6] + "_dps"] = _jsonable(_deg_any(v))
        else:
            out[k] = _jsonable(v)
    return out


def _deg_any(v):
    import numpy as np

    if v is None:
        return None
    return np.degrees(np.asarray(v, dtype=float)) if np.ndim(v) else math.degrees(float(v))


class _Progress:
    """The one-line progress display for ``play`` (stderr; redrawn at most ~10 times a second)."""

    def __init__(self, traj, kinematics, enabled: bool, tty: bool = True) -> None:
        import numpy as np

        self.traj = traj
        self.kin = kinematics
        self.enabled = enabled
        self.wp_times = np.asarray(getattr(traj, "waypoint_times", [0.0, traj.duration]), dtype=float)
        self.n_seg = max(1, len(self.wp_times) - 1)
        self._last_draw = -1.0
        self._drawn = False
        self._width = 0
        self.tty = tty
        self.interval_s = 0.1 if tty else 1.0
        self.calls = 0

    def __call__(self, p) -> None:
        """Called by ``Gimbal.execute`` once per cycle with a ``controller.PlaybackProgress``."""
        self.calls += 1
        if not self.enabled:
            return
        t = float(p.t_s)
        phase = p.phase            # "premove", "play", "settle"
        err = p.tracking_error_deg
        now = time.monotonic()
        if now - self._last_draw < self.interval_s and not (phase == "play" and t >= self.traj.duration):
            return
        self._last_draw = now
        import numpy as np

        dur = float(self.traj.duration)
        width = 20
        if phase == "premove":
            line = f"pre-move to the first sample  t {t:6.2f} s"
        else:
            t_play = dur if phase != "play" else min(max(t, 0.0), dur)
            seg = int(np.clip(np.searchsorted(self.wp_times, t_play, side="right"), 1, self.n_seg))
            margin = float(self.kin.lock_margin(self.traj.sample(t_play)))
            frac = 0.0 if dur <= 0 else t_play / dur
            bar = "#" * int(round(frac * width))
            line = (f"[{bar:<{width}}] t {t_play:7.2f}/{dur:.2f} s  segment {seg}/{self.n_seg}"
                    f"  lock margin {math.degrees(margin):6.2f} deg")
            if phase != "play":
                line += f"  ({phase})"
        if err is not None and math.isfinite(err):
            line += f"  err {err:5.2f} deg"
        if self.tty:
            sys.stderr.write("\r" + line.ljust(self._width) + " ")
            self._width = max(self._width, len(line))
            self._drawn = True
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()

    def finish(self) -> None:
        if self._drawn:
            sys.stderr.write("\n")
            sys.stderr.flush()
            self._drawn = False


def cmd_play(args: argparse.Namespace) -> int:
    import numpy as np

    config = _with_on_lock(_load_config(args), args.on_lock)
    spec = _load_trajectory(args.file)
    with _connect(config) as g:
        start = np.asarray(g.planning_joints(), dtype=float)   # a servo a tick past a limit is on it
        traj = _plan_spec(spec, config, on_lock=config.on_lock, start_joints=start)
        # Warnings (gimbal lock) were printed while planning, before anything moves.
        if not _want_json(args):
            _plan_notes(traj)
        tty = sys.stderr.isatty()
        show = args.progress if args.progress is not None else tty
        progress = _Progress(traj, g.kinematics, bool(show), tty=tty)
        if not _want_json(args):
            _err(f"playing {args.file}: {traj.duration:.2f} s, {progress.n_seg} segment(s), "
                 f"min lock margin {_fmt_deg(traj.lock.min_margin_rad)} deg")
        kwargs: dict[str, Any] = {"progress": progress}
        if args.rate is not None:
            kwargs["rate_hz"] = args.rate
        if args.record is not None:
            kwargs["record"] = args.record
        try:
            result = g.execute(traj, **kwargs)
        except BaseException:
            progress.finish()
            if args.record is not None and Path(args.record).is_file():
                _err(f"partial record written to {args.record}")
            raise
        progress.finish()
    summary = {"file": args.file, "planned_duration_s": float(traj.duration),
               "min_lock_margin_deg": math.degrees(float(traj.lock.min_margin_rad)),
               **_result_dict(result)}
    if args.record is not None:
        summary["record"] = args.record
    if _want_json(args):
        _json_out(summary)
    else:
        _out(_summary_line(summary))
        if args.record is not None:
            _out(f"record written to {args.record}")
    return EXIT_OK


def _summary_line(s: dict) -> str:
    parts = [f"done: planned {s['planned_duration_s']:.2f} s"]
    for key, fmt in (("elapsed_s", "took {:.2f} s"), ("premove_s", "pre-move {:.2f} s"),
                     ("cycles", "{} cycles"),
                     ("max_tracking_error_deg", "largest tracking error {:.3f} deg"),
                     ("final_error_deg", "final error {:.3f} deg"),
                     ("overruns", "{} overrun(s)"), ("skipped_cycles", "{} skipped cycle(s)")):
        v = s.get(key)
        if v is None or isinstance(v, (list, dict)):
            continue
        if key in ("premove_s", "skipped_cycles") and not v:
            continue
        parts.append(fmt.format(v))
    wp = s.get("waypoint_errors_deg")
    if isinstance(wp, list) and wp and all(v is not None for v in wp):
        parts.append(f"largest waypoint error {max(wp):.3f} deg")
    return ", ".join(parts)


# ---- record ---------------------------------------------------------------------------------

def _select_samples(times, quats, min_angle_rad: float):
    """Keep the first sample, every sample >= min_angle from the last kept one, and the last."""
    import numpy as np

    from gimbalctl.rotation import quat_angle

    keep = [0]
    for i in range(1, len(times)):
        if float(quat_angle(quats[keep[-1]], quats[i])) >= min_angle_rad:
            keep.append(i)
    if len(times) > 1 and keep[-1] != len(times) - 1:
        keep.append(len(times) - 1)
    return np.asarray(times)[keep], np.asarray(quats)[keep]


def _format_toml_trajectory(name: str, times, quats, *, rate_hz: float) -> str:
    import numpy as np

    from gimbalctl.rotation import quat_canonical

    lines = [
        f"# Recorded by `gimbalctl record` at {rate_hz:g} Hz on "
        f"{time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime())} UTC.",
        "# Quaternions are scalar-first [w, x, y, z] (Hamilton, active); t in seconds from the start.",
        "[trajectory]",
        f"name = {json.dumps(name)}",
        'interpolation = "slerp"',
        f"description = {json.dumps(f'taught by hand, {len(times)} waypoints')}",
        "",
    ]
    prev = None
    for i, (t, q) in enumerate(zip(times, quats)):
        q = np.asarray(q, dtype=float)
        q = q / np.linalg.norm(q)
        # keep hemisphere continuity along the path (q and -q are the same rotation)
        if prev is None:
            q = np.asarray(quat_canonical(q), dtype=float)
        elif float(np.dot(prev, q)) < 0:
            q = -q
        prev = q
        lines.append("[[waypoint]]")
        lines.append("quat = [" + ", ".join(f"{v:.9f}" for v in q) + "]")
        lines.append(f"t = {float(t):.4f}")
        lines.append(f'label = "sample {i}"')
        lines.append("")
    return "\n".join(lines)


def cmd_record(args: argparse.Namespace) -> int:
    import numpy as np

    out = Path(args.out)
    if out.exists() and not args.force:
        raise UsageError(f"{args.out!r} exists; pass --force to overwrite it")
    if not out.parent.exists():
        raise UsageError(f"cannot write {args.out!r}: directory {str(out.parent)!r} does not exist")
    config = _load_config(args)
    period = 1.0 / args.rate
    times: list[float] = []
    quats: list = []
    interrupted = False
    # configure=False: nothing but Torque Enable is written, and close() leaves torque off.
    with _connect(config, configure=False) as g:
        g.torque(False)
        clock = g.clock
        _err("teach mode: torque is off; move the gimbal by hand"
             + (f" (recording {args.duration:g} s)" if args.duration else "; Ctrl-C to stop"))
        t0 = clock.now()
        k = 0
        try:
            while True:
                t = clock.now() - t0
                quats.append(np.asarray(g.orientation(), dtype=float))
                times.append(t)
                if args.duration is not None and t >= args.duration - 1e-9:
                    break
                k += 1
                deadline = t0 + k * period
                if args.duration is not None:
                    deadline = min(deadline, t0 + args.duration)
                clock.sleep_until(deadline)
        except KeyboardInterrupt:
            interrupted = True
    if len(times) < 2:
        raise UsageError("record: fewer than two samples were taken; record for longer")
    kept_t, kept_q = _select_samples(times, np.asarray(quats), math.radians(args.min_angle_deg))
    if len(kept_t) < 2:  # a single sample: hold it for the recorded time
        kept_t = np.asarray([times[0], times[-1]])
        kept_q = np.asarray([quats[0], quats[-1]])
    name = args.name or out.stem
    text = _format_toml_trajectory(name, kept_t - kept_t[0], kept_q, rate_hz=args.rate)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, out)
    data = {"file": str(out), "samples": len(times), "waypoints": int(len(kept_t)),
            "duration_s": float(kept_t[-1] - kept_t[0]), "interrupted": interrupted}
    if _want_json(args):
        _json_out(data)
    else:
        _out(f"recorded {len(times)} samples over {data['duration_s']:.2f} s; wrote "
             f"{data['waypoints']} waypoints to {out} (play it with: gimbalctl play {out})")
        _err("torque is still off (`gimbalctl torque on` holds the gimbal where it is)")
    return EXIT_OK


# ---- calibrate ------------------------------------------------------------------------------

_TABLE_RE = re.compile(r"^\s*\[\s*(?:axes\s*\.\s*|axis\s*\.\s*)?\"?(pan|tilt|roll)\"?\s*\]\s*(#.*)?$")
_ANY_TABLE_RE = re.compile(r"^\s*\[")
_ZERO_RE = re.compile(r"^(\s*zero_deg\s*=\s*)([^#\n]*?)(\s*(#.*)?)$")


def update_zero_deg(text: str, zeros_deg: dict[str, float]) -> str:
    """Set ``zero_deg = ...`` inside each ``[axes.<name>]`` (or ``[<name>]``) table of a TOML text.

    Line-based: comments and every other line are kept; a missing ``zero_deg`` key is inserted
    after the table's last key line. Raises ConfigError when a table is missing.
    """
    lines = text.splitlines(keepends=True)
    current: str | None = None
    done: set[str] = set()
    last_key_line: dict[str, int] = {}
    for i, line in enumerate(lines):
        m = _TABLE_RE.match(line.rstrip("\r\n"))
        if m:
            current = m.group(1)
            last_key_line[current] = i
            continue
        if _ANY_TABLE_RE.match(line):
            current = None
            continue
        if current is None or current not in zeros_deg:
            continue
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            last_key_line[current] = i
        mz = _ZERO_RE.match(line.rstrip("\r\n"))
        if mz:
            eol = line[len(line.rstrip("\r\n")):]
            lines[i] = f"{mz.group(1)}{zeros_deg[current]:.3f}{mz.group(3)}{eol}"
            done.add(current)
    missing = [a for a in zeros_deg if a not in last_key_line]
    if missing:
        raise ConfigError(f"config file has no table for axis {', '.join(missing)} "
                          f"(expected [axes.{missing[0]}])")
    # insert the key where it is missing, from the bottom so indices stay valid
    for axis in sorted((a for a in zeros_deg if a not in done),
                       key=lambda a: last_key_line[a], reverse=True):
        i = last_key_line[axis]
        if lines and not lines[i].endswith("\n"):
            lines[i] += "\n"
        lines.insert(i + 1, f"zero_deg = {zeros_deg[axis]:.3f}\n")
    return "".join(lines)


def cmd_calibrate(args: argparse.Namespace) -> int:
    import numpy as np

    config = _load_config(args)
    source = getattr(config, "source", None)
    if not args.print_only and source is None:
        raise ConfigError("no configuration file to write (built-in defaults in use); pass "
                          "--config PATH, or use --print to see the lines to paste")
    with _connect(config, configure=False) as g:
        g.torque(False)
        if not args.yes:
            _err("torque is off. Set the gimbal level and facing forward, then press Enter "
                 "(Ctrl-C to abort).")
            try:
                sys.stdin.readline() if sys.stdin is not None else None
            except EOFError:
                pass
        joints = np.asarray(g.joints(), dtype=float)
        servo_rad = np.asarray(g.kinematics.to_servo(joints), dtype=float)
    zeros = {n: round(math.degrees(float(v)), 3) for n, v in zip(AXES, servo_rad)}
    lines = {n: f"zero_deg = {zeros[n]:.3f}" for n in AXES}
    if args.print_only:
        if _want_json(args):
            _json_out({"zero_deg": zeros})
        else:
            _out("# paste into each axis table of the config file")
            for n in AXES:
                _out(f"[axes.{n}]")
                _out(lines[n])
                _out("")
        return EXIT_OK
    path = Path(source)
    old = path.read_text()
    new = update_zero_deg(old, zeros)
    # Validate the edited file before it replaces the old one (the new zeros must keep the joint
    # limits inside the servo's range, and the file must still parse and say what we wrote).
    from gimbalctl.config import load_config

    tmp = path.with_name(path.name + ".calibrate.tmp")
    tmp.write_text(new)
    try:
        try:
            check = load_config(str(tmp), port=args.port, baud=args.baud)
        except ConfigError as exc:
            raise ConfigError(f"{path} not changed: the measured zeros "
                              f"({', '.join(f'{n} {zeros[n]:.3f}' for n in AXES)} deg) make it "
                              f"invalid: {str(exc).replace(str(tmp), str(path))}") from None
        for n in AXES:
            got = float(check.axes[n].zero_deg)
            if abs(got - zeros[n]) > 1e-6:
                raise ConfigError(f"{path} not changed: zero_deg of [axes.{n}] reads back as "
                                  f"{got}, expected {zeros[n]}")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    if _want_json(args):
        _json_out({"file": str(path), "zero_deg": zeros})
    else:
        _out(f"wrote zero_deg to {path}: " + ", ".join(f"{n} {zeros[n]:.3f}" for n in AXES))
        _err("torque is still off (`gimbalctl torque on` holds the gimbal where it is)")
    return EXIT_OK


# ---- sim ------------------------------------------------------------------------------------

def _sim_bus_for(config, bus_file: str | None, clock):
    """The simulated bus `gimbalctl sim` serves: the same one ``sim://`` builds in-process
    (:func:`gimbalctl.ports.build_sim_bus`: from ``bus_file``, else from the gimbal config)."""
    from gimbalctl.ports import build_sim_bus

    return build_sim_bus(config, clock, bus_file)[0]


def cmd_sim(args: argparse.Namespace) -> int:
    import threading

    import sim
    from sim.pty_server import PtyServer

    config = _load_config(args)
    bus = _sim_bus_for(config, args.bus, sim.WallClock())
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    in_main = threading.current_thread() is threading.main_thread()
    old = {}
    if in_main:
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, on_signal)
    try:
        with PtyServer(bus) as server:
            path = server.device_path
            ids = list(bus.ids)
            if _want_json(args):
                _json_out({"device_path": path, "ids": ids,
                           "command": f"gimbalctl --port {path} status"})
            else:
                _out(path)
                _out(f"gimbalctl --port {path} status")
            desc = ", ".join(f"id {s.id} {s.model}" for s in (bus.servo(i) for i in ids))
            _err(f"simulated gimbal serving on {path} ({desc}); Ctrl-C to stop")
            while not stop.wait(0.5):
                pass
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    _err("simulated gimbal stopped")
    return EXIT_OK


# ---- torque / reboot ------------------------------------------------------------------------

def cmd_torque(args: argparse.Namespace) -> int:
    config = _load_config(args)
    # configure=False: only Torque Enable (and, for "on", goal = present position) is written, and
    # closing leaves torque as set (a configured connection would hold/release per on_exit).
    with _connect(config, configure=False) as g:
        g.torque(args.state == "on")
    _out(f"torque {args.state}: {', '.join(AXES)}")
    return EXIT_OK


def cmd_reboot(args: argparse.Namespace) -> int:
    axes = AXES if args.axis is None else (args.axis.strip().lower(),)
    for a in axes:
        if a not in AXES:
            raise UsageError(f"unknown axis {args.axis!r}: expected pan, tilt or roll")
    config = _load_config(args)
    # configure=False: connecting must not fail on the very hardware error the reboot is to clear.
    with _connect(config, configure=False) as g:
        for a in axes:
            g.reboot(a)
            _out(f"rebooted {a} (id {config.axes[a].id}); torque is off until switched on")
    return EXIT_OK


# ---- scan -----------------------------------------------------------------------------------

def _open_scan_bus(config, baud: int):
    """A ServoBus with only the port open at ``baud`` (no configured id need answer): ServoBus.open_raw."""
    from gimbalctl.bus import ServoBus

    return ServoBus.open_raw(config, baud=baud)


def cmd_scan(args: argparse.Namespace) -> int:
    from gimbalctl.config import MODELS

    config = _load_config(args)
    if args.scan_bauds:
        bauds = list(dict.fromkeys(args.scan_bauds))
    elif args.all_bauds:
        bauds = list(COMMON_SCAN_BAUDS)
    else:
        bauds = [config.baud]
    ids = args.ids if args.ids is not None else list(range(0, 253))
    names = {m.model_number: m.name for m in MODELS.values()}
    axis_of = {a.id: a.name for a in config.axis_list}
    found: list[dict] = []
    t0 = time.monotonic()
    for baud in bauds:
        if not _want_json(args):
            _err(f"scanning {config.port} at {baud} bps, ids {ids[0]}..{ids[-1]} ({len(ids)} ids)")
        bus = _open_scan_bus(config, baud)
        try:
            answered = bus.scan(ids)
            for dxl_id, model_number in sorted(answered.items()):
                try:
                    firmware = bus.read(dxl_id, "Firmware Version")
                except GimbalError as exc:
                    log.info("id %d: firmware read failed: %s", dxl_id, exc)
                    firmware = None
                found.append({"id": dxl_id, "model_number": model_number,
                              "model": names.get(model_number, "unknown"),
                              "firmware": firmware, "baud": baud,
                              "axis": axis_of.get(dxl_id)})
        finally:
            bus.close()
    elapsed = time.monotonic() - t0
    if _want_json(args):
        _json_out({"port": config.port, "bauds": bauds, "servos": found, "elapsed_s": elapsed})
        return EXIT_OK
    if not found:
        tried = ", ".join(map(str, bauds))
        hint = "" if set(COMMON_SCAN_BAUDS) <= set(bauds) else "; try --all-bauds"
        raise CommError(f"no servo answered on {config.port} at {tried} bps (ids {ids[0]}..{ids[-1]})"
                        f"{hint}")
    _out(f"{'id':>3}  {'model':<12} {'number':>6}  {'firmware':>8}  {'baud':>8}  configured as")
    for f in found:
        fw = "-" if f["firmware"] is None else str(f["firmware"])
        _out(f"{f['id']:>3}  {f['model']:<12} {f['model_number']:>6}  {fw:>8}  {f['baud']:>8}  "
             f"{f['axis'] or '-'}")
    _err(f"{len(found)} servo(s) found in {elapsed:.1f} s")
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------------------------

def _setup_logging(verbosity: int) -> Callable[[], None]:
    """Route gimbalctl's and sim's log records to stderr for this run; returns the undo function
    (main() may run several times in one process, e.g. in tests)."""
    level = logging.WARNING if verbosity <= 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    root = logging.getLogger()
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_LogFormatter(verbose=verbosity > 0))
    handler.addFilter(_LogFilter(hold_errors=verbosity <= 0))
    _PENDING_ERRORS.clear()
    _RECENT.clear()
    root.addHandler(handler)
    loggers = [logging.getLogger("gimbalctl"), logging.getLogger("sim")]
    saved = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(level)

    def undo() -> None:
        root.removeHandler(handler)
        for lg, lvl in zip(loggers, saved):
            lg.setLevel(lvl)

    return undo


def _flush_pending_errors(final_message: str) -> None:
    """Show held-back library error logs, except those the final error line repeats."""
    while _PENDING_ERRORS:
        text = _PENDING_ERRORS.pop(0)
        if text and text not in final_message:
            _err(f"error: {text}")


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``gimbalctl`` with ``argv`` (default ``sys.argv[1:]``); return the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help/--version exit 0, errors exit 2
        return int(exc.code) if isinstance(exc.code, int) else EXIT_USAGE
    undo_logging = _setup_logging(args.verbose)

    with warnings.catch_warnings():
        warnings.simplefilter("always", GimbalLockWarning)
        warnings.showwarning = _show_warning
        try:
            return int(args.func(args) or 0)
        except KeyboardInterrupt as exc:
            code, _ = exit_code_for(exc)
            _err("interrupted")
            return code
        except BrokenPipeError:
            # stdout closed early (e.g. piped into `head`): not an error worth a traceback.
            try:
                sys.stdout = open(os.devnull, "w")
            except OSError:
                pass
            return EXIT_OK
        except Exception as exc:  # noqa: BLE001 - the CLI's one place that turns errors into codes
            code, label = exit_code_for(exc)
            if args.verbose:
                traceback.print_exc(file=sys.stderr)
            msg = _norm_text(str(exc)) or type(exc).__name__
            _flush_pending_errors(msg)
            if code == EXIT_INTERNAL and not isinstance(exc, GimbalError):
                _err(f"gimbalctl: internal error: {type(exc).__name__}: {msg}"
                     + ("" if args.verbose else " (run with -v for the traceback)"))
            else:
                if label.endswith("(gimbal lock)") and msg.lower().startswith("gimbal lock: "):
                    msg = msg[len("gimbal lock: "):]
                _err(f"gimbalctl: {label}: {msg}")
            return code
        finally:
            _flush_pending_errors("")
            undo_logging()


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
