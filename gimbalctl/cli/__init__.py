"""The ``gimbalctl`` command line: ``main(argv)``, the exit-code table and the parser.

Each command group is one module of this package with ``register(subparsers)`` (adding its subcommands,
each with ``set_defaults(func=...)``) and an ``ORDER`` for the help listing; the modules are found by
name, so a new subcommand is one new file. ``common`` holds what they share. Every error class maps to
one exit code (:data:`EXIT_CODES`) and is shown as one message on stderr (the traceback only under ``-v``),
wrapped to the terminal like every warning and note (``common.err``). The planner's findings are rendered
from the plan's report before anything moves; other library warnings are shown one message each. The
conventions paragraph is in the top-level help and in the help of the commands that take or show
quaternions or angles (:data:`CONVENTION_COMMANDS`); every command's help ends in examples.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import pkgutil
import re
import signal
import sys
import time
import traceback
import warnings
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

from gimbalctl._version import __version__
from gimbalctl.cli.common import (
    CONVENTION,
    MAX_WIDTH,
    InputFileError,
    MissingDependencyError,
    UsageError,
    err,
    set_live,
)
from gimbalctl.errors import (
    CommError,
    ConfigError,
    GimbalError,
    GimbalLockRefused,
    GimbalLockWarning,
    HostLateError,
    PortOpenError,
    ServoFaultError,
    TrajectoryFileError,
    UnreachableError,
)
from gimbalctl.interrupts import Interrupted, block_for_exit, handle_signals, install_handler, pending

__all__ = ["main", "build_parser", "EXIT_CODES", "exit_code_for", "UsageError", "MissingDependencyError"]

log = logging.getLogger(__name__)

# One table: exception class -> (exit code, label). Checked in order, so subclasses come first.
EXIT_OK = 0
EXIT_CODES: tuple[tuple[type[BaseException], int, str], ...] = (
    (UsageError, 2, "usage error"),
    (InputFileError, 3, "file error"),
    (TrajectoryFileError, 3, "trajectory file error"),
    (ConfigError, 3, "configuration error"),
    (PortOpenError, 4, "port error"),
    (CommError, 4, "communication error"),
    (ServoFaultError, 5, "servo fault"),
    (UnreachableError, 6, "unreachable target"),
    (GimbalLockRefused, 7, "refused (gimbal lock)"),
    (MissingDependencyError, 8, "missing optional dependency"),
    (HostLateError, 9, "host too late"),
    (GimbalError, 1, "error"),
    (KeyboardInterrupt, 130, "interrupted"),
)
EXIT_USAGE = 2  # argparse's own code for a bad command line
EXIT_INTERNAL = 1  # an unexpected exception (a bug): shown with its type


def exit_code_for(exc: BaseException) -> tuple[int, str]:
    """``(exit code, label)`` for an exception, from :data:`EXIT_CODES` (a signal: 128 + its number)."""
    if isinstance(exc, Interrupted):
        return exc.exit_code, f"interrupted by {exc.name}"
    for cls, code, label in EXIT_CODES:
        if isinstance(exc, cls):
            return code, label
    return EXIT_INTERNAL, "internal error"


def _exit_code_help() -> str:
    labels: dict[int, list[str]] = {0: ["ok"]}
    for _, code, label in EXIT_CODES:
        labels.setdefault(code, [])
        if label not in labels[code]:
            labels[code].append(label)
    labels[EXIT_INTERNAL] = ["other error (including an unexpected one)"]
    return ", ".join(f"{code} {' / '.join(v)}" for code, v in sorted(labels.items()))


EPILOG = (
    "examples:\n"
    "  gimbalctl plan config/trajectories/tour.toml\n"
    "  gimbalctl play config/trajectories/tour.toml\n"
    "  gimbalctl goto --euler -90,30,0 --duration 2\n"
    "  gimbalctl --port /dev/ttyUSB0 status\n\n"
    "Exit codes: " + _exit_code_help() + ".\n\n"
    "Ports: a serial device path (/dev/ttyUSB0, or the pty `gimbalctl sim` prints), or "
    "'sim://' for the in-process simulated gimbal ('sim://?clock=virtual' runs on simulated time, "
    "'sim://?bus=FILE' loads a simulated bus description)."
)

#: The commands whose help repeats the conventions paragraph: they take or show quaternions or angles.
CONVENTION_COMMANDS = frozenset({"goto", "plan", "play", "record", "status", "track", "mavlink", "serve", "fleet",
                                 "view"})

#: Examples for the commands whose module gives no ``epilog`` (every command's help ends in examples).
EXAMPLES: dict[str, tuple[str, ...]] = {
    "scan": ("gimbalctl --port /dev/ttyUSB0 scan", "gimbalctl --port /dev/ttyUSB0 scan --all-bauds --ids 1-10"),
    "torque": ("gimbalctl torque off", "gimbalctl --port /dev/ttyUSB0 torque on"),
    "reboot": ("gimbalctl reboot tilt", "gimbalctl --port /dev/ttyUSB0 reboot"),
    "status": ("gimbalctl status", "gimbalctl --port /dev/ttyUSB0 status --json"),
    "calibrate": ("gimbalctl --port /dev/ttyUSB0 calibrate", "gimbalctl --port /dev/ttyUSB0 calibrate --print"),
    "ports": ("gimbalctl ports", "gimbalctl ports --json"),
}


def examples_epilog(lines: Sequence[str]) -> str:
    """An ``epilog`` of example command lines (kept verbatim by :class:`Formatter`)."""
    return "examples:\n" + "\n".join(f"  {line}" for line in lines)


class Formatter(argparse.HelpFormatter):
    """Wrap description and epilog paragraph by paragraph (blank lines are kept) to the terminal, at most
    MAX_WIDTH columns; a paragraph whose lines after the first are indented (``examples:`` and command
    lines) is kept as it is."""

    def __init__(self, prog: str) -> None:
        import shutil

        width = min(shutil.get_terminal_size().columns, MAX_WIDTH) - 2
        super().__init__(prog, max_help_position=30, width=max(width, 40))

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        import textwrap

        paras = []
        for para in text.strip("\n").split("\n\n"):
            lines = para.split("\n")
            if len(lines) > 1 and all(line.startswith("  ") for line in lines[1:]):
                paras.append("\n".join(indent + line for line in lines))
            else:
                paras.append(textwrap.fill(" ".join(para.split()), width, initial_indent=indent,
                                           subsequent_indent=indent))
        return "\n\n".join(paras)


class Parser(argparse.ArgumentParser):
    """argparse's parser; a bad command line is one error line like every other (``common.err``: wrapped on
    a terminal) that points to --help, without argparse's usage block."""

    def error(self, message: str) -> NoReturn:
        err(f"{self.prog}: error: {message} (`{self.prog} --help` shows the usage)")     # one line
        raise SystemExit(EXIT_USAGE)


class Subcommands:
    """What a command module's ``register`` gets: ``add(name, help, description)`` -> the subparser.

    ``examples``: command lines shown at the end of the help (default: an ``epilog`` given, else
    :data:`EXAMPLES`); ``conventions``: whether the help states the conventions paragraph (default: the
    command is in :data:`CONVENTION_COMMANDS`)."""

    def __init__(self, sub: Any) -> None:
        self._sub = sub

    def add(self, name: str, help_: str, description: str, *, examples: Sequence[str] | None = None,
            conventions: bool | None = None, **kw: Any) -> argparse.ArgumentParser:
        if conventions is None:
            conventions = name in CONVENTION_COMMANDS
        if conventions:
            description += "\n\n" + CONVENTION
        if examples is None and "epilog" not in kw:
            examples = EXAMPLES.get(name)
        if examples:
            kw["epilog"] = examples_epilog(examples)
        p: argparse.ArgumentParser = self._sub.add_parser(name, help=help_, description=description,
                                                          formatter_class=Formatter, **kw)
        return p


def _command_modules() -> list[Any]:
    """The command modules of this package (every module but ``common``), in their ``ORDER``."""
    mods = []
    for info in pkgutil.iter_modules(__path__):
        if info.name.startswith("_") or info.name == "common":
            continue
        mods.append(importlib.import_module(f"{__name__}.{info.name}"))
    return sorted(mods, key=lambda m: (getattr(m, "ORDER", 100), m.__name__))


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser for ``gimbalctl``."""
    from gimbalctl.cli.common import baud

    parser = Parser(
        prog="gimbalctl",
        description="Control a pan-tilt-roll gimbal of three Dynamixel X-series servos "
                    "(Protocol 2.0), or its simulation.\n\n" + CONVENTION,
        epilog=EPILOG, formatter_class=Formatter)
    parser.add_argument("--version", action="version", version=f"gimbalctl {__version__}")
    parser.add_argument("--config", metavar="PATH", default=None,
                        help="configuration file (default: $GIMBALCTL_CONFIG, else "
                             "./config/gimbal.toml, else built-in defaults)")
    parser.add_argument("--port", metavar="PORT", default=None,
                        help="serial device or sim:// URL (overrides $GIMBALCTL_PORT and the config)")
    parser.add_argument("--baud", metavar="N", type=baud, default=None,
                        help="bus baud rate (overrides the config)")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more logging (-vv for debug); show tracebacks on errors")
    parser.add_argument("--json", action="store_true", default=False,
                        help="print data (scan, status, plan, goto, play, record, calibrate) as JSON")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    subs = Subcommands(sub)
    for mod in _command_modules():
        mod.register(subs)
    return parser


def _show_warning(message: Any, category: type[Warning], filename: str, lineno: int, file: Any = None,
                  line: Any = None) -> None:
    """``warnings.showwarning`` replacement: one clear message per warning on stderr (wrapped on a terminal)."""
    err(f"warning: {' '.join(str(message).split())}")


class _LogFormatter(logging.Formatter):
    """Plain ``warning: ...`` / ``error: ...`` messages by default; logger names and levels under -v; under
    -vv the seconds since the start too."""

    def __init__(self, verbose: bool, timed: bool = False) -> None:
        super().__init__("%(levelname)s %(seconds).3f %(name)s: %(message)s" if timed
                         else "%(levelname)s %(name)s: %(message)s")
        self.verbose = verbose
        self.timed = timed
        self.t0 = time.monotonic()

    def format(self, record: logging.LogRecord) -> str:
        if self.verbose:
            record.seconds = time.monotonic() - self.t0
            return super().format(record)
        return f"{record.levelname.lower()}: {' '.join(record.getMessage().split())}"


class _ErrHandler(logging.Handler):
    """Log records to stderr through ``common.err`` (wrapped to the terminal, the live line cleared)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            err(self.format(record))
        except Exception:  # noqa: BLE001 - logging must not raise
            self.handleError(record)


def _setup_logging(verbosity: int) -> Callable[[], None]:
    """Route gimbalctl's and sim's log records to stderr for this run (-v: INFO, -vv: DEBUG, e.g. every bus
    transaction and retry); returns the undo function (main() may run several times in one process, e.g. in
    tests)."""
    level = logging.WARNING if verbosity <= 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    root = logging.getLogger()
    handler = _ErrHandler()
    handler.setFormatter(_LogFormatter(verbose=verbosity > 0, timed=verbosity > 1))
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


_NEGATIVE = re.compile(r"-\.?\d")


def _value_options(parser: argparse.ArgumentParser) -> set[str]:
    """The option strings that take a value, in ``parser`` and its subcommands (argparse lists its actions in
    the private ``_actions`` only)."""
    found: set[str] = set()
    for action in getattr(parser, "_actions", ()):
        if isinstance(action.choices, dict):            # the subcommands
            for sub in action.choices.values():
                if isinstance(sub, argparse.ArgumentParser):
                    found |= _value_options(sub)
        elif action.option_strings and action.nargs != 0:
            found.update(action.option_strings)
    return found


def attach_negative_values(argv: Sequence[str], value_options: set[str]) -> list[str]:
    """``--euler -90,0,0`` as ``--euler=-90,0,0`` (``-x -1`` as ``-x-1``) for every option that takes a
    value: argparse reads a word that starts with '-' as an option unless it is a plain negative number, so
    a value such as ``-90,0,0`` or ``-1,0,0,0`` would be "expected one argument". A value starts with '-'
    and a digit or '.'; a long option may be abbreviated as argparse allows; nothing after ``--`` changes."""
    out: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        a = args[i]
        if a == "--":
            out.extend(args[i:])
            break
        nxt = args[i + 1] if i + 1 < len(args) else ""
        if _NEGATIVE.match(nxt) and a.startswith("-") and "=" not in a and a not in ("-", "--"):
            if a.startswith("--") and any(o.startswith(a) for o in value_options if o.startswith("--")):
                out.append(f"{a}={nxt}")
                i += 2
                continue
            if not a.startswith("--") and a in value_options:
                out.append(a + nxt)
                i += 2
                continue
        out.append(a)
        i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``gimbalctl`` with ``argv`` (default ``sys.argv[1:]``: the process's own command line); return the
    exit code."""
    if argv is not None:
        return _main(argv, process=False)
    # the process itself (the console script, python -m gimbalctl): a signal from here on gives its exit code
    # (128 + signum) and one line, during start-up too, and none can change the code once it is chosen
    install_handler()
    try:
        return _main(sys.argv[1:], process=True)
    except KeyboardInterrupt as exc:       # before the command ran (parsing, logging set-up)
        code, label = exit_code_for(exc)
        err(label)
        return code
    finally:
        block_for_exit()


def _main(argv: Sequence[str], process: bool) -> int:
    parser = build_parser()
    argv = attach_negative_values(argv, _value_options(parser))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help/--version exit 0, errors exit 2
        return int(exc.code) if isinstance(exc.code, int) else EXIT_USAGE
    undo_logging = _setup_logging(args.verbose)
    with warnings.catch_warnings():
        from gimbalctl.planning.types import PlanWarning

        # the planner's findings are rendered from the plan's report (common.show_findings), not twice
        warnings.simplefilter("ignore", GimbalLockWarning)
        warnings.simplefilter("ignore", PlanWarning)
        warnings.showwarning = _show_warning
        try:
            # main() without argv is the process itself (the console script, python -m gimbalctl): once the
            # command is over it keeps the handler, raising no more, then ignores the signals until it exits
            # (block_for_exit), so a late Ctrl-C never kills it mid-report nor changes its exit code
            with handle_signals(keep_after=process):
                return int(args.func(args) or 0)
        except KeyboardInterrupt as exc:
            code, label = exit_code_for(exc)
            late = [signal.Signals(s).name for s in pending()]
            err(label + (f" (then {', '.join(late)} during the stop, which finished first)" if late else ""))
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
            msg = " ".join(str(exc).split()) or type(exc).__name__
            if code == EXIT_INTERNAL and not isinstance(exc, GimbalError):
                err(f"gimbalctl: internal error: {type(exc).__name__}: {msg}"
                    + ("" if args.verbose else " (run with -v for the traceback)"))
            else:
                if label.endswith("(gimbal lock)") and msg.lower().startswith("gimbal lock: "):
                    msg = msg[len("gimbal lock: "):]
                err(f"gimbalctl: {label}: {msg}")
            return code
        finally:
            set_live(None)
            undo_logging()
