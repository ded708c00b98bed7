"""What every command shares: argument types, the global and ``--on-lock`` options, loading the config and
connecting, and the output helpers (stdout / stderr lines, JSON, the planner's findings).

Conventions at this edge: quaternions are scalar-first ``W,X,Y,Z`` (Hamilton, active, right-handed), the
chain is R = Rz(pan) Ry(tilt) Rx(roll), and every angle typed or shown is in degrees. Only the CLI prints.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from gimbalctl import lock
from gimbalctl.config import BAUD_RATES

AXES = ("pan", "tilt", "roll")

CONVENTION = (
    "Conventions: quaternions are scalar-first W,X,Y,Z (Hamilton product, active rotation, "
    "right-handed frames); the gimbal chain is R = Rz(pan) Ry(tilt) Rx(roll); angles at the "
    "command line are in degrees, durations in seconds, rates in Hz."
)

#: Baud rates an X-series servo can be set to that dynamixel-sdk 4.1.0 can also open (config.BAUD_RATES).
SUPPORTED_BAUDS = BAUD_RATES
#: scan --all-bauds: the same rates, the most likely first.
COMMON_SCAN_BAUDS = tuple(sorted(BAUD_RATES, key=lambda b: (57600, 1_000_000, 115200).index(b)
                                 if b in (57600, 1_000_000, 115200) else 3))


class UsageError(Exception):
    """A command-line value is wrong (bad quaternion, axis, range...); exit code 2 like argparse."""


class InputFileError(Exception):
    """A file named on the command line is missing, a directory or unreadable; exit code 3."""


def existing_file(path: str, what: str, expected: str = "") -> Path:
    """``path`` as a Path if it is a regular file; InputFileError naming ``what`` and why otherwise."""
    p = Path(path)
    hint = f"; expected {expected}" if expected else ""
    if p.is_dir():
        raise InputFileError(f"{what} {path!r}: is a directory{hint}")
    if not p.is_file():
        raise InputFileError(f"{what} {path!r}: " + ("not a regular file" if p.exists() else "no such file") + hint)
    return p


class MissingDependencyError(Exception):
    """An optional dependency (an extra such as ``plot``) is not installed."""


# -- output ----------------------------------------------------------------------------------------
#
# On a terminal every message line is wrapped to its width (at most MAX_WIDTH columns), continuation lines
# indented by two spaces, words (file paths) never broken; to a pipe or a file each message stays one line
# (for grep and logs). A live line (play's progress) is cleared before any other output and redrawn after.

MAX_WIDTH = 100
#: JSON output: floats to this many significant digits (no float noise such as 239.99999999999997).
JSON_DIGITS = 12

_live: list[Any] = []      # the live line on stderr (an object with .clear()), at most one


def set_live(line: Any) -> None:
    """Register the live line (``None``: none) that :func:`err` and :func:`out` clear before writing."""
    _live[:] = [] if line is None else [line]


def _clear_live() -> None:
    for line in _live:
        line.clear()


def term_width(stream: Any) -> int | None:
    """The columns to fit output on ``stream`` to: its terminal's width less one (the last column makes some
    terminals wrap early; $COLUMNS first, as shutil.get_terminal_size; 80 when the terminal reports none), at
    most MAX_WIDTH; None when ``stream`` is not a terminal (nothing is wrapped)."""
    try:
        if not stream.isatty():
            return None
    except (AttributeError, ValueError):
        return None
    import os
    import shutil

    cols = 0
    try:
        cols = int(os.environ.get("COLUMNS", "0"))
    except ValueError:
        pass
    if cols <= 0:
        try:
            cols = os.get_terminal_size(stream.fileno()).columns
        except (AttributeError, OSError, ValueError):
            cols = 0
    if cols <= 0:
        cols = shutil.get_terminal_size((80, 24)).columns
    return max(20, min(cols - 1, MAX_WIDTH))


def wrap(text: str, width: int | None, indent: str = "  ") -> str:
    """``text`` wrapped to ``width`` columns (None: unchanged), each line on its own: continuation lines
    start with ``indent``, and no word is broken (a file path longer than the width stays whole)."""
    if width is None:
        return text
    import textwrap

    lines = []
    for line in text.split("\n"):
        if len(line) <= width:
            lines.append(line)
            continue
        lead = line[:len(line) - len(line.lstrip(" "))]
        lines.extend(textwrap.wrap(line, width, initial_indent="", subsequent_indent=lead + indent,
                                   break_long_words=False, break_on_hyphens=False) or [line])
    return "\n".join(lines)


def out(text: str = "", *, fit: bool = False, indent: str = "  ") -> None:
    """A line on stdout; ``fit``: wrapped to the terminal, continuation lines starting with ``indent``
    (never for JSON or other text a program reads)."""
    if _live and sys.stdout.isatty():
        _clear_live()
    print(wrap(text, term_width(sys.stdout), indent) if fit else text, file=sys.stdout, flush=True)


def err(text: str) -> None:
    """A message on stderr (warning, note, error): wrapped to the terminal, one line otherwise."""
    _clear_live()
    print(wrap(text, term_width(sys.stderr)), file=sys.stderr, flush=True)


def json_out(data: Any) -> None:
    out(json.dumps(jsonable(data), indent=2, allow_nan=False))


def round_float(x: float, digits: int = JSON_DIGITS) -> float:
    """``x`` to ``digits`` significant digits (239.99999999999997 -> 240.0); non-finite values unchanged."""
    return float(f"{x:.{digits}g}") if math.isfinite(x) else x


def jsonable(x: Any) -> Any:
    """numpy scalars/arrays, tuples, paths and non-finite floats as plain JSON values; floats rounded to
    JSON_DIGITS significant digits."""
    import numpy as np

    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.generic):
        return jsonable(x.item())
    if isinstance(x, float):
        return round_float(x) if math.isfinite(x) else None
    if isinstance(x, Path):
        return str(x)
    return x


def want_json(args: argparse.Namespace) -> bool:
    return bool(getattr(args, "json", False))


def fmt_deg(rad: float, prec: int = 2) -> str:
    return f"{math.degrees(float(rad)) + 0.0:.{prec}f}"


def z(v: float) -> float:
    """No negative zero for display: -0.0 -> 0.0."""
    return float(v) + 0.0


def norm_text(text: str) -> str:
    return " ".join(str(text).split())


#: at most this many findings of one kind are printed (a long file can have thousands); --json lists all
FINDINGS_PER_KIND = 5
_KIND = re.compile(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?|'[^']*'|\"[^\"]*\"")


def by_kind(texts: Sequence[str], *, all_rows: bool = False,
            limit: int = FINDINGS_PER_KIND) -> tuple[list[str], list[tuple[int, str]]]:
    """``(shown, left_out)``: ``texts`` in order with at most ``limit`` of each kind (the same text but for
    its numbers and quoted names), and per kind cut short, ``(how many left out, the first of them)``."""
    if all_rows:
        return list(texts), []
    seen: dict[str, int] = {}
    shown: list[str] = []
    first_left: dict[str, str] = {}
    for text in texts:
        key = _KIND.sub("#", text)
        seen[key] = seen.get(key, 0) + 1
        if seen[key] <= limit:
            shown.append(text)
        else:
            first_left.setdefault(key, text)
    return shown, [(seen[k] - limit, t) for k, t in first_left.items()]


def _left_out_line(what: str, n: int, example: str, hint: str) -> str:
    words = norm_text(example).split()
    like = " ".join(words[:8]) + (" ..." if len(words) > 8 else "")
    return f"{what}: ... and {n} more like '{like}' ({hint})"


def show_warnings(report: Any, *, all_rows: bool = False, hint: str = "--json lists them all") -> set[str]:
    """Each warning of a plan report (gimbal lock, large bridges) as one ``warning:`` message on stderr
    (wrapped on a terminal), at most FINDINGS_PER_KIND of a kind unless ``all_rows``; returns all their
    texts."""
    texts = [text for _category, text in report.warnings()]
    shown, left = by_kind(texts, all_rows=all_rows)
    for text in shown:
        err(f"warning: {norm_text(text)}")
    for n, example in left:
        err(_left_out_line("warning", n, example, hint))
    return set(texts)


def show_findings(report: Any, *, notes: bool = True, hint: str = "--json lists them all") -> None:
    """The planner's findings on stderr, before anything moves: each warning of the report (gimbal lock,
    large bridges) as one ``warning:`` message, what "avoid" changed, and the other notes as ``note:``
    messages (each wrapped on a terminal, see :func:`err`; at most FINDINGS_PER_KIND of a kind, then how
    many more)."""
    if report is None:
        return
    warned = show_warnings(report, hint=hint)
    lk = report.lock
    if lk is not None and lk.avoided:
        err(f"on_lock = avoid: detour planned around gimbal lock, largest deviation from the requested path "
            f"{fmt_deg(lk.max_deviation_rad)} deg")
    if notes:
        shown, left = by_kind([note for note in report.notes if note not in warned])
        for note in shown:
            err(f"note: {norm_text(note)}")
        for n, example in left:
            err(_left_out_line("note", n, example, hint))


def result_dict(result: Any) -> dict[str, Any]:
    """A PlaybackResult as JSON-able data, radians converted to degrees."""
    if result is None:
        return {}
    import dataclasses

    import numpy as np

    raw = {f.name: getattr(result, f.name) for f in dataclasses.fields(result)}
    data: dict[str, Any] = {}
    for k, v in raw.items():
        if hasattr(v, "shape") and getattr(v, "size", 0) > 16:
            continue  # sample arrays: not for the summary
        if k.endswith("_rad"):
            data[k[:-4] + "_deg"] = jsonable(np.degrees(v))
        elif k.endswith("_rad_s"):
            data[k[:-6] + "_dps"] = jsonable(np.degrees(v))
        else:
            data[k] = jsonable(v)
    return data


# -- argument types --------------------------------------------------------------------------------

def baud(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"invalid baud rate {text!r}: expected an integer, one of {', '.join(map(str, SUPPORTED_BAUDS))}"
        ) from None
    if value not in SUPPORTED_BAUDS:
        raise argparse.ArgumentTypeError(
            f"invalid baud rate {value}: an X-series servo supports {', '.join(map(str, SUPPORTED_BAUDS))}")
    return value


def positive_float(name: str, *, max_value: float | None = None, unit: str = "") -> Callable[[str], float]:
    def conv(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid {name} {text!r}: expected a number") from None
        if not math.isfinite(value) or value <= 0:
            raise argparse.ArgumentTypeError(f"invalid {name} {text!r}: expected a finite number > 0")
        if max_value is not None and value > max_value:
            raise argparse.ArgumentTypeError(f"invalid {name} {text!r}: expected 0 < {name} <= {max_value:g}"
                                             f"{unit}")
        return value
    conv.__name__ = name
    return conv


def duration_s(text: str) -> float:
    from gimbalctl.planning.types import MAX_TRAJECTORY_S

    return positive_float("duration", max_value=MAX_TRAJECTORY_S, unit=" s (24 h)")(text)


#: the longest time a streaming command's --duration or timeout may name (11.6 days): beyond it is a typo
MAX_SECONDS = 1e6


def seconds(text: str) -> float:
    """A positive number of seconds, at most MAX_SECONDS (``--duration`` of track, mavlink, serve; timeouts)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number of seconds") from None
    if not (v > 0 and math.isfinite(v)) or v > MAX_SECONDS:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive number of seconds, at most {MAX_SECONDS:g}")
    return v


def rate_hz(text: str) -> float:
    return positive_float("rate", max_value=1000.0, unit=" Hz")(text)


def nonneg_float(name: str) -> Callable[[str], float]:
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


def id_range(text: str) -> list[int]:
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


def parse_numbers(text: str, flag: str, names: str, what: str) -> tuple[float, ...]:
    """Comma-separated ``names`` (e.g. "W,X,Y,Z") given to ``flag``, as finite floats."""
    count = names.count(",") + 1
    parts = [p.strip() for p in text.replace(" ", ",").split(",") if p.strip() != ""]
    if len(parts) != count:
        raise UsageError(f"invalid {flag} {text!r}: expected {count} comma-separated {what}, got {len(parts)}")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise UsageError(f"invalid {flag} {text!r}: expected {count} numbers {names}") from None
    if not all(math.isfinite(v) for v in values):
        raise UsageError(f"invalid {flag} {text!r}: {'components' if flag == '--quat' else 'angles'} "
                         f"must be finite (no NaN or inf)")
    return values


def parse_quat(text: str) -> tuple[float, ...]:
    """``W,X,Y,Z`` (scalar first) as four finite floats with a non-zero norm (not normalised here)."""
    values = parse_numbers(text, "--quat", "W,X,Y,Z", "numbers W,X,Y,Z (scalar first)")
    if not any(values):
        raise UsageError(f"invalid --quat {text!r}: a zero quaternion is not a rotation")
    return values


def parse_euler_deg(text: str) -> tuple[float, ...]:
    """``PAN,TILT,ROLL`` in degrees as three finite floats."""
    return parse_numbers(text, "--euler", "PAN,TILT,ROLL", "angles PAN,TILT,ROLL in degrees")


# -- options ---------------------------------------------------------------------------------------

def add_on_lock(p: argparse.ArgumentParser, *, live: bool = False, plans: bool = True) -> None:
    """The --on-lock option; its choices are the lock-policy registry's. The help says what each policy
    does to a plan and/or (``live``) in a live session."""
    parts = []
    for n, pol in lock.POLICIES.items():
        what = [x for x, on in ((pol.help, plans), (pol.live_help, live)) if on and x]
        parts.append(f"{n}: " + ("; live: ".join(what) if plans and live else what[0] if what else ""))
    p.add_argument("--on-lock", choices=lock.POLICY_NAMES, default=None,
                   help="gimbal-lock policy (default: the config's on_lock): " + ". ".join(parts))


def add_common(p: argparse.ArgumentParser, *, with_baud: bool = True, with_json: bool = False) -> None:
    """Options accepted both before and after the subcommand (SUPPRESS keeps the global value)."""
    g = p.add_argument_group("global options (also accepted before the subcommand)")
    g.add_argument("--config", metavar="PATH", default=argparse.SUPPRESS,
                   help="configuration file (default: $GIMBALCTL_CONFIG, else ./config/gimbal.toml, "
                        "else built-in defaults)")
    g.add_argument("--port", metavar="PORT", default=argparse.SUPPRESS,
                   help="serial device or sim:// URL (overrides $GIMBALCTL_PORT and the config)")
    if with_baud:
        g.add_argument("--baud", metavar="N", type=baud, default=argparse.SUPPRESS,
                       help="bus baud rate (overrides the config)")
    g.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                   help="more logging; show tracebacks on errors")
    if with_json:
        g.add_argument("--json", action="store_true", default=argparse.SUPPRESS,
                       help="print the result as JSON on stdout")


# -- plumbing --------------------------------------------------------------------------------------

def load_config(args: argparse.Namespace, *, on_lock: str | None = None) -> Any:
    """The configuration with the precedence of gimbalctl.config, ``--on-lock`` applied when given."""
    from gimbalctl.config import load_config as _load

    config = _load(args.config, port=args.port, baud=args.baud)
    _check_port(config, from_flag=args.port is not None)
    return config if on_lock is None else config.replace(on_lock=on_lock)


def _check_port(config: Any, *, from_flag: bool) -> None:
    """A malformed port string, before anything opens: from --port a usage error (exit 2); from the file or
    GIMBALCTL_PORT a configuration error (3) that says which (gimbalctl.ports.check_port_string)."""
    import os

    from gimbalctl.ports import PortStringError, check_port_string

    try:
        check_port_string(config.port)
    except PortStringError as exc:
        if from_flag:
            raise UsageError(f"--port: {exc}") from None
        where = ("environment GIMBALCTL_PORT" if os.environ.get("GIMBALCTL_PORT") == config.port
                 else f"{config.source or '<built-in defaults>'}: key 'port'")
        raise PortStringError(f"{where}: {exc}") from None


def connect(config: Any, *, activate: bool = True) -> Any:
    """A connected Gimbal; ``activate=False`` only pings and checks models (read-only: no configuration
    writes, no torque change; reaches a servo whose hardware error would make provisioning fail)."""
    import os

    from gimbalctl.controller import Gimbal
    from gimbalctl.errors import PortOpenError

    try:
        return Gimbal.connect(config, activate=activate)
    except PortOpenError as exc:   # say where a port the user did not type came from
        if os.environ.get("GIMBALCTL_PORT") == config.port:
            raise type(exc)(f"{exc} (the port is from the environment: GIMBALCTL_PORT={config.port})") from exc
        raise


def check_rate_option(rate: float | None, config: Any) -> None:
    """A ``--rate`` the streaming loop accepts for ``config`` (playback.check_rate), or UsageError."""
    if rate is None:
        return
    from gimbalctl.playback import check_rate

    try:
        check_rate(rate, config)
    except ValueError as exc:
        raise UsageError(f"invalid --rate: {exc}") from None


def base_file_source(path: str) -> Any:
    """``--base-file``: the base motion of ``path`` replayed on the session clock (``base_source``); when the
    file ends, the base holds its last attitude (said once). ConfigError naming the option for a bad file."""
    from gimbalctl.errors import ConfigError
    from gimbalctl.live import BaseMotion

    try:
        motion = BaseMotion.load(path)
    except ConfigError as exc:
        raise type(exc)(f"--base-file: {exc}") from None
    ended: list[bool] = []

    def source(t: float) -> Any:
        q = motion(t)
        if q is None:                                   # the file ended: the base holds its last attitude
            if not ended:
                ended.append(True)
                err(f"note: --base-file {path}: ended after {motion.duration:.2f} s; the base holds its last "
                    f"attitude")
            return motion.quats[-1]
        return q

    return source


def add_trajectory_source(p: argparse.ArgumentParser) -> None:
    """The trajectory to use: a FILE argument or ``--example NAME`` (a file shipped with gimbalctl)."""
    p.add_argument("file", metavar="FILE", nargs="?", default=None, help="trajectory file (.toml or .csv)")
    p.add_argument("--example", metavar="NAME", default=None,
                   help="an example trajectory shipped with gimbalctl instead of FILE (`gimbalctl examples` "
                        "lists them)")


def trajectory_file(args: argparse.Namespace) -> str:
    """The path given by FILE or ``--example`` (UsageError when neither or both are given, or for an unknown
    example name)."""
    from gimbalctl import shipped
    from gimbalctl.errors import ConfigError

    if (args.file is None) == (args.example is None):
        raise UsageError(f"{args.command}: give a trajectory FILE or --example NAME (one of them)"
                         + ("" if args.file is None else f", not both ({args.file!r} and --example)"))
    if args.example is None:
        return str(args.file)
    try:
        return str(shipped.example_path(args.example))
    except ConfigError as exc:
        raise UsageError(f"--example: {exc}") from None


def show_pan_notes(spec: Any, traj: Any, *, hint: str = "--json lists them all") -> list[str]:
    """The notes of ``spec.pan_notes(traj)`` (euler_deg pans reached more than 180 deg away) on stderr, at
    most FINDINGS_PER_KIND of a kind."""
    notes = list(spec.pan_notes(traj)) if hasattr(spec, "pan_notes") else []
    shown, left = by_kind(notes)
    for note in shown:
        err(f"note: {norm_text(note)}")
    for n, example in left:
        err(_left_out_line("note", n, example, hint))
    return notes


def load_trajectory(path: str) -> Any:
    from gimbalctl.trajfile import load_trajectory as _load

    return _load(path)


def check_record_path(path: str) -> None:
    """A record path that can be written (before connecting): UsageError naming it otherwise."""
    import os

    p = Path(path)
    if p.exists() and not p.is_file():
        raise UsageError(f"--record {path!r}: not a regular file")
    parent = p.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not (parent.is_dir() and os.access(parent, os.W_OK)) or (p.exists() and not os.access(p, os.W_OK)):
        raise UsageError(f"--record {path!r}: cannot be written (directory {str(parent)!r} is not writable); "
                         f"nothing moved")


def plan_spec(spec: Any, config: Any, *, start_joints: Any = None) -> Any:
    """Plan a loaded trajectory file with the config's limits and lock policy."""
    from gimbalctl.kinematics import GimbalKinematics
    from gimbalctl.planning import plan

    kwargs: dict[str, Any] = dict(start_joints=start_joints, on_lock=config.on_lock,
                                  lock_warn_rad=config.lock_warn_rad)
    if getattr(spec, "interpolation", None):
        kwargs["interpolation"] = spec.interpolation
    return plan(spec.waypoints, GimbalKinematics.from_config(config), config.max_velocity_rad_s(),
                config.max_accel_rad_s2(), **kwargs)
