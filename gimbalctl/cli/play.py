"""``gimbalctl play``: plan a trajectory file and stream it to the gimbal, with a progress line and an
optional CSV record of commanded and measured samples."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

from gimbalctl.cli.common import (
    UsageError,
    add_common,
    add_on_lock,
    add_trajectory_source,
    check_rate_option,
    check_record_path,
    connect,
    err,
    fmt_deg,
    json_out,
    load_config,
    load_trajectory,
    out,
    plan_spec,
    rate_hz,
    result_dict,
    set_live,
    show_findings,
    show_pan_notes,
    term_width,
    trajectory_file,
    want_json,
)
from gimbalctl.view.options import add_view_options

ORDER = 50
#: where a play points for the findings it printed only the first of
PLAN_ALL = "`gimbalctl plan FILE --all` lists them all"


def register(subs: Any) -> None:
    p = subs.add("play", "plan and stream a trajectory file to the gimbal",
                 "Plan a trajectory file and stream it to the servos. Gimbal-lock warnings are printed "
                 "before anything moves. A progress line (time, segment, lock margin) goes to stderr "
                 "when it is a terminal, or with --progress. At the end: largest tracking error and "
                 "overruns. Exit is non-zero on a fault.",
                 examples=("gimbalctl play --example tour",
                           "gimbalctl play config/trajectories/tour.toml",
                           "gimbalctl play config/trajectories/near_lock.toml --on-lock avoid --record run.csv",
                           "gimbalctl play --example tour --view --view-wait 30",
                           "gimbalctl --port /dev/ttyUSB0 play config/trajectories/figure8.csv --rate 50"))
    add_trajectory_source(p)
    p.add_argument("--rate", metavar="HZ", type=rate_hz, default=None,
                   help="control rate in Hz (default: the config's control_rate_hz)")
    p.add_argument("--record", metavar="OUT.csv", default=None,
                   help="write commanded and measured samples to this CSV file")
    add_on_lock(p)
    add_view_options(p)
    prog = p.add_mutually_exclusive_group()
    prog.add_argument("--progress", dest="progress", action="store_true", default=None,
                      help="show the progress line even when stderr is not a terminal")
    prog.add_argument("--no-progress", dest="progress", action="store_false",
                      help="never show the progress line")
    add_common(p, with_json=True)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    config = load_config(args, on_lock=args.on_lock)
    check_rate_option(args.rate, config)
    path = trajectory_file(args)
    spec = load_trajectory(path)
    if args.record is not None:
        check_record_path(args.record)
    with connect(config) as g:
        start = np.asarray(g.planning_joints(), dtype=float)   # a servo a tick past a limit is on it
        traj = plan_spec(spec, config, start_joints=start)
        if not want_json(args):
            show_findings(traj.report, hint=PLAN_ALL)
            show_pan_notes(spec, traj, hint=PLAN_ALL)
        tty = sys.stderr.isatty()
        show = args.progress if args.progress is not None else tty
        progress = Progress(traj, g.kinematics, bool(show), tty=tty)
        if not want_json(args):
            err(f"playing {path}: {traj.duration:.2f} s, {progress.n_seg} segment(s), "
                f"min lock margin {fmt_deg(traj.lock.min_margin_rad)} deg")
        view = None
        if args.view:          # before anything moves: the URL is printed (--view-wait: wait for a page)
            from gimbalctl.view.options import play_view

            view = play_view(args, config, traj, g, progress, title=path, say=err, usage_error=UsageError)
        kwargs: dict[str, Any] = {"progress": progress if view is None else view.feed}
        if args.rate is not None:
            kwargs["rate_hz"] = args.rate
        if args.record is not None:
            kwargs["record"] = args.record
        try:
            result = g.execute(traj, **kwargs)
        except BaseException:
            progress.finish()
            if view is not None:
                view.close(failed=True)
            if args.record is not None and Path(args.record).is_file():
                err(f"partial record written to {args.record}")
            raise
        progress.finish()
    summary = {"file": path, "planned_duration_s": float(traj.duration),
               "min_lock_margin_deg": math.degrees(float(traj.lock.min_margin_rad)), **result_dict(result)}
    if args.record is not None:
        summary["record"] = args.record
    if want_json(args):
        json_out(summary)
    else:
        out(summary_line(summary), fit=True)
        if args.record is not None:
            out(f"record written to {args.record}")
    if view is not None:
        view.close(result)                 # the end event, --view-hold, the server stops
    if result.verdict.startswith("failed"):
        err(f"gimbalctl: {result.verdict}")
        return 5
    return 0


class Progress:
    """The progress display of ``play`` on stderr, redrawn at most ~10 times a second.

    On a terminal: one line fitted to its width (the bar shrinks first, then the words shorten, then the
    tracking error goes), redrawn in place with a carriage return, cleared before any other message
    (``common.err``) and redrawn at the next update; the pre-move line stays on the screen (with the time it
    took) when playback starts. Not on a terminal (``--progress``): the whole line once a second.
    """

    BAR = 20
    MIN_BAR = 5

    def __init__(self, traj: Any, kinematics: Any, enabled: bool, tty: bool = True) -> None:
        import numpy as np

        self.traj = traj
        self.kin = kinematics
        self.enabled = enabled
        self.wp_times = np.asarray(getattr(traj, "waypoint_times", [0.0, traj.duration]), dtype=float)
        self.n_seg = max(1, len(self.wp_times) - 1)
        self._last_draw = -math.inf
        self._shown = 0            # characters on the terminal line now (0: nothing drawn)
        self._drawn = False
        self._phase: str | None = None
        self._premove_t = 0.0
        self._premove_err: float | None = None
        self.tty = tty
        self.interval_s = 0.1 if tty else 1.0
        self.calls = 0
        if enabled and tty:
            set_live(self)

    def columns(self) -> int:
        """The width the line is fitted to (``common.term_width``: the terminal's less one, at most
        common.MAX_WIDTH)."""
        return term_width(sys.stderr) or 79

    def __call__(self, p: Any) -> None:
        """Called by ``Gimbal.execute`` once per cycle with a ``controller.PlaybackProgress``."""
        self.calls += 1
        if not self.enabled:
            return
        t = float(p.t_s)
        phase = p.phase            # "premove", "play", "settle"
        err_deg = p.tracking_error_deg
        err_deg = float(err_deg) if err_deg is not None and math.isfinite(err_deg) else None
        if phase == "premove":
            self._premove_t, self._premove_err = t, err_deg
        elif self._phase == "premove" and self.tty:
            # keep the pre-move on the screen: its final line, ended, then the playback line below it
            self._draw(self.line("premove", self._premove_t, self._premove_err, done=True))
            sys.stderr.write("\n")
            self._shown, self._drawn = 0, False
            self._last_draw = -math.inf
        self._phase = phase
        now = time.monotonic()
        if now - self._last_draw < self.interval_s and not (phase == "play" and t >= self.traj.duration):
            return
        self._last_draw = now
        self._draw(self.line(phase, t, err_deg))

    def line(self, phase: str, t: float, err_deg: float | None, *, done: bool = False,
             width: int | None = None) -> str:
        """The progress line for a cycle, at most ``width`` characters (default: :meth:`columns` on a
        terminal; the whole line otherwise)."""
        import numpy as np

        if width is None and self.tty:
            width = self.columns()
        maxw = 10_000 if width is None else width
        e_long = [] if err_deg is None else [f"err {err_deg:5.2f} deg"]
        e_short = [] if err_deg is None else [f"err {err_deg:.2f}"]
        if phase == "premove":
            long = ([f"pre-move to the first sample: {t:.2f} s"] if done else
                    ["pre-move to the first sample", f"t {t:6.2f} s"])
            return self._fit(maxw, None, [*long, *e_long], ["pre-move", f"t {t:.1f} s", *e_short],
                             ["pre-move", f"{t:.1f} s"])
        dur = float(self.traj.duration)
        t_play = dur if phase != "play" else min(max(t, 0.0), dur)
        seg = int(np.clip(np.searchsorted(self.wp_times, t_play, side="right"), 1, self.n_seg))
        margin = math.degrees(float(self.kin.lock_margin(self.traj.sample(t_play))))
        frac = 0.0 if dur <= 0 else t_play / dur
        tail = [] if phase == "play" else [f"({phase})"]
        long = [f"t {t_play:7.2f}/{dur:.2f} s", f"segment {seg}/{self.n_seg}", f"lock margin {margin:6.2f} deg",
                *tail, *e_long]
        short = [f"t {t_play:.1f}/{dur:.1f} s", f"seg {seg}/{self.n_seg}", f"margin {margin:.1f} deg", *tail,
                 *e_short]
        return self._fit(maxw, frac, long, short, short[:3])

    def _fit(self, maxw: int, frac: float | None, long: list[str], short: list[str], least: list[str]) -> str:
        """The first that fits ``maxw``: the long fields with a bar (``frac`` not None) of BAR down to MIN_BAR
        characters, the short fields with a bar, the short fields, the fewest, else the fewest cut."""
        for parts in (long, short):
            rest = "  ".join(parts)
            if frac is None:
                if len(rest) <= maxw:
                    return rest
                continue
            bar_w = min(self.BAR, maxw - len(rest) - 3)
            if bar_w >= self.MIN_BAR:
                return f"[{'#' * int(round(frac * bar_w)):<{bar_w}}] {rest}"
        for parts in (short, least):
            rest = "  ".join(parts)
            if len(rest) <= maxw:
                return rest
        return "  ".join(least)[:maxw]

    def _draw(self, line: str) -> None:
        if self.tty:
            sys.stderr.write("\r" + line + " " * max(0, self._shown - len(line)))
            self._shown = len(line)
            self._drawn = True
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()

    def clear(self) -> None:
        """Blank the line on the terminal (before another message); the next update redraws it."""
        if self._drawn:
            sys.stderr.write("\r" + " " * self._shown + "\r")
            sys.stderr.flush()
            self._shown, self._drawn = 0, False
            self._last_draw = -math.inf

    def finish(self) -> None:
        """End the display: the last line stays on the screen."""
        if self._drawn:
            sys.stderr.write("\n")
            sys.stderr.flush()
            self._shown, self._drawn = 0, False
        set_live(None)


def summary_line(s: dict[str, Any]) -> str:
    """One line: what was planned and done, the errors, and the verdict last (ok / degraded / failed)."""
    parts = [f"planned {s['planned_duration_s']:.2f} s"]
    for key, fmt in (("elapsed_s", "took {:.2f} s"), ("premove_s", "pre-move {:.2f} s"),
                     ("cycles", "{} cycles"),
                     ("max_tracking_error_deg", "largest tracking error {:.3f} deg"),
                     ("final_error_deg", "final error {:.3f} deg"),
                     ("overruns", "{} overrun(s)"), ("late_cycles", "host late {} time(s)")):
        v = s.get(key)
        if v is None or isinstance(v, (list, dict)):
            continue
        if key in ("premove_s", "late_cycles") and not v:
            continue
        parts.append(fmt.format(v))
    wp = s.get("waypoint_errors_deg")
    if isinstance(wp, list) and wp and all(v is not None for v in wp):
        parts.append(f"largest waypoint error {max(wp):.3f} deg")
    return ", ".join(parts) + f": {s.get('verdict', 'ok')}"
