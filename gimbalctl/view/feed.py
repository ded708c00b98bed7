"""What the view shows: the page's description (``meta``), samples from a running ``play`` or ``track`` (handed
to a :class:`~gimbalctl.view.server.ViewServer`, latest wins) and timelines (a planned trajectory, a record).

A sample is a dict: ``t`` (s, the page's time axis), ``t_src`` (the time as the record writes it), ``phase``,
``mode``, ``joints_deg`` (measured [pan, tilt, roll]), ``q`` (measured camera attitude in the world, scalar
first w, x, y, z: base ⊗ Rz(pan) Ry(tilt) Rx(roll)), ``ghost_joints_deg`` / ``ghost_q`` (planned or commanded),
``ref_q``, ``base_q``, ``rates_dps`` (measured joint rates), ``margin_deg`` (of the measured pose),
``ref_margin_deg``, ``tracking_error_deg``, ``world_error_deg``, ``overruns``. Feeds never block: they build
a sample at most ``BUILD_HZ`` times a second of wall time and, on a simulated clock, pace it (``speed``).
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from gimbalctl.live import LIVE_COLUMNS
from gimbalctl.playback import RECORD_COLUMNS
from gimbalctl.quat import chain, conj, mul

__all__ = ["meta_for", "PlayFeed", "TrackFeed", "plan_timeline", "record_timeline", "margin_deg", "BUILD_HZ",
           "MAX_ROWS", "CONVENTIONS"]

BUILD_HZ = 60.0
#: a longer timeline keeps every k-th row (the page says so)
MAX_ROWS = 20000
CONVENTIONS = ("quaternions scalar-first (w, x, y, z), Hamilton, active: camera frame -> world; chain "
               "R = Rz(pan) Ry(tilt) Rx(roll); base frame x forward, y left, z up; angles in degrees, rates "
               "in deg/s, time in s")


def margin_deg(tilt_deg: float) -> float:
    """Distance of the tilt from +-90 deg (mod 180): kinematics.lock_margin in degrees, plain floats."""
    return abs(math.fmod(math.fmod(tilt_deg, 180.0) + 180.0, 180.0) - 90.0)


def _q_deg(j: Sequence[float]) -> tuple[float, float, float, float]:
    return chain(math.radians(j[0]), math.radians(j[1]), math.radians(j[2]))


def meta_for(kind: str, title: str, config: Any, *, has_base: bool = False, rate_hz: float | None = None,
             **extra: Any) -> dict[str, Any]:
    """The page's description: what is shown, the limits it draws, the conventions it states."""
    axes = config.axis_list
    return {"kind": kind, "title": title, "axes": [a.name for a in axes],
            "lock_warn_deg": float(config.lock_warn_deg),
            "velocity_limits_dps": [float(math.degrees(v)) for v in config.max_velocity_rad_s()],
            "joint_limits_deg": [[float(a.min_deg), float(a.max_deg)] for a in axes],
            "rate_hz": float(rate_hz if rate_hz is not None else config.control_rate_hz),
            "has_base": bool(has_base), "conventions": CONVENTIONS, **extra}


class _Pacer:
    """On a simulated clock, hold the loop thread so simulated time runs at ``speed`` x wall time (0: no
    pacing); on a real clock nothing. Also: may a sample be built now (at most BUILD_HZ per wall second)?"""

    def __init__(self, clock: Any, speed: float) -> None:
        self.clock = clock
        virtual = getattr(clock, "advance", None) is not None
        self.speed = float(speed) if virtual and speed > 0 else 0.0
        self.t0: float | None = None
        self.w0 = 0.0
        self.last_build = -math.inf

    def pace(self, t_clock: float) -> None:
        if self.t0 is None:
            self.t0, self.w0 = t_clock, time.monotonic()
            return
        if self.speed:
            ahead = self.w0 + (t_clock - self.t0) / self.speed - time.monotonic()
            if ahead > 0.002:
                time.sleep(ahead)

    def due(self) -> bool:
        now = time.monotonic()
        if now - self.last_build >= 1.0 / BUILD_HZ:
            self.last_build = now
            return True
        return False


class PlayFeed:
    """Wraps ``play``'s progress callback: ``feed(p)`` per cycle (``controller.PlaybackProgress``), then the
    wrapped callback. Ghost: the plan at the cycle's time (its first sample during the pre-move). Overruns:
    cycles that began more than 1.5 periods after the previous one (the count at the end: ``finish``)."""

    def __init__(self, server: Any, traj: Any, clock: Any, period_s: float, *, speed: float = 1.0,
                 inner: Callable[[Any], Any] | None = None) -> None:
        self.server, self.traj, self.clock, self.period = server, traj, clock, float(period_s)
        self.inner = inner
        self.pacer = _Pacer(clock, speed)
        self.overruns = 0
        self._prev: tuple[float, str, Sequence[float]] | None = None
        self._rates: list[float] = [0.0, 0.0, 0.0]
        self._c0: float | None = None
        self._last: tuple[Any, float] | None = None
        self._sent: Any = None

    def __call__(self, p: Any) -> None:
        if self.inner is not None:
            self.inner(p)
        now = self.clock.now()
        if self._c0 is None:
            self._c0 = now
        j = p.joints_deg
        if self._prev is not None:
            t_prev, phase_prev, j_prev = self._prev
            dt = now - t_prev
            if dt > 1.5 * self.period:
                self.overruns += 1
            if dt > 0:
                self._rates = [(a - b) / dt for a, b in zip(j, j_prev)]
        self._prev = (now, p.phase, j)
        self.pacer.pace(now)
        self._last = (p, now)
        if self.pacer.due():
            self._publish(p, now)

    def _publish(self, p: Any, now: float) -> None:
        assert self._c0 is not None
        self._sent = p
        j = p.joints_deg
        tau = float(p.t_s)
        t_plan = 0.0 if p.phase == "premove" else min(max(tau, 0.0), float(self.traj.duration))
        ghost = [math.degrees(float(v)) for v in self.traj.sample(t_plan)]
        err = p.tracking_error_deg
        self.server.publish({
            "t": now - self._c0, "t_src": tau, "phase": p.phase, "mode": None, "cycle": int(p.cycle),
            "joints_deg": list(j), "q": list(_q_deg(j)), "ghost_joints_deg": ghost, "ghost_q": list(_q_deg(ghost)),
            "ref_q": None, "base_q": None, "rates_dps": list(self._rates), "margin_deg": margin_deg(j[1]),
            "ref_margin_deg": margin_deg(ghost[1]), "tracking_error_deg": None if err is None else float(err),
            "world_error_deg": None, "overruns": self.overruns})

    def finish(self, result: Any = None) -> None:
        """The last cycle (if it was not sent), then the end event (the run's overruns and verdict)."""
        if self._last is not None and self._last[0] is not self._sent:
            self._publish(*self._last)
        info: dict[str, Any] = {"overruns": self.overruns}
        if result is not None:
            info = {"overruns": int(result.overruns), "verdict": str(result.verdict),
                    "max_tracking_error_deg": float(result.max_tracking_error_deg)}
        self.server.end(info)


class TrackFeed:
    """``track``'s status callback, called every cycle with a ``live.LiveStatus``; ``session`` (set once the
    session exists) gives the commanded joints and the measured joint rates. The base attitude is
    q ⊗ conj(chain(joints)) (the status's q is base ⊗ chain(joints)); ghost: the commanded joints on it."""

    def __init__(self, server: Any, clock: Any, *, speed: float = 1.0) -> None:
        self.server, self.clock = server, clock
        self.session: Any = None
        self.t0: float | None = None
        self.pacer = _Pacer(clock, speed)
        self._last: Any = None
        self._sent: Any = None

    def __call__(self, s: Any) -> None:
        if self.t0 is None:
            self.t0 = s.t
        self.pacer.pace(s.t)
        self._last = s
        if self.pacer.due():
            self._publish(s)

    def _publish(self, s: Any) -> None:
        assert self.t0 is not None
        self._sent = s
        j = [float(v) for v in s.joints_deg]
        q = tuple(float(v) for v in s.q)
        base = mul(q, conj(_q_deg(j)))          # type: ignore[arg-type]
        sess = self.session
        goal = getattr(getattr(sess, "gov", None), "goal", None)
        ghost = None if goal is None else [math.degrees(float(v)) for v in goal]
        vel = getattr(sess, "measured_velocity", None)
        self.server.publish({
            "t": s.t - self.t0, "t_src": s.t, "phase": None, "mode": s.mode, "cycle": int(s.cycles),
            "joints_deg": j, "q": list(q), "ghost_joints_deg": ghost,
            "ghost_q": None if ghost is None else list(mul(base, _q_deg(ghost))), "ref_q": None,
            "base_q": list(base), "rates_dps": None if vel is None else [math.degrees(float(v)) for v in vel],
            "margin_deg": margin_deg(j[1]), "ref_margin_deg": float(s.lock_margin_deg),
            "tracking_error_deg": None, "world_error_deg": float(s.world_error_deg), "overruns": int(s.late_cycles),
            "stale": list(s.stale)})

    def finish(self, info: dict[str, Any] | None = None) -> None:
        if self._last is not None and self._last is not self._sent:
            self._publish(self._last)
        self.server.end(info)


# -- timelines ---------------------------------------------------------------------------------------------

def plan_timeline(traj: Any, kinematics: Any, max_rows: int = MAX_ROWS) -> dict[str, Any]:
    """The planned trajectory as a timeline (pose = the plan; no ghost, no measured errors)."""
    import numpy as np

    n = len(traj)
    k = max(1, math.ceil(n / max_rows))
    idx = np.arange(0, n, k)
    if n and idx[-1] != n - 1:
        idx = np.append(idx, n - 1)
    # every k-th sample and the last, read block by block (a long plan's samples are never all held)
    picked_t, picked_j, picked_v = [], [], []
    for b in traj.blocks(quats=False):
        sel = idx[(idx >= b.start) & (idx < b.start + len(b.times))] - b.start
        picked_t.append(np.asarray(b.times, float)[sel])
        picked_j.append(np.asarray(b.joints, float)[sel])
        picked_v.append(np.asarray(b.joint_velocities, float)[sel])
    times = np.concatenate(picked_t) if picked_t else np.zeros(0)
    joints_rad = np.concatenate(picked_j) if picked_j else np.zeros((0, 3))
    joints = np.degrees(joints_rad)
    rates = np.degrees(np.concatenate(picked_v) if picked_v else np.zeros((0, 3)))
    quats = np.asarray(kinematics.forward(joints_rad), float).reshape(-1, 4)
    rows = []
    for i, t in enumerate(times):
        j = [float(v) for v in joints[i]]
        rows.append({"t": float(t), "t_src": float(t), "phase": "plan", "mode": None, "joints_deg": j,
                     "q": [float(v) for v in quats[i]], "ghost_joints_deg": None, "ghost_q": None, "ref_q": None,
                     "base_q": None, "rates_dps": [float(v) for v in rates[i]], "margin_deg": margin_deg(j[1]),
                     "ref_margin_deg": None, "tracking_error_deg": None, "world_error_deg": None, "overruns": None})
    return {"kind": "plan", "rows": rows, "every": k, "source_rows": n}


def _rows(path: Path) -> Iterator[tuple[int, list[str]]]:
    with path.open(encoding="utf-8", newline="") as fh:
        yield from enumerate(csv.reader(fh), start=1)


def record_timeline(path: str | Path, max_rows: int = MAX_ROWS) -> dict[str, Any]:
    """A ``play --record`` (playback.RECORD_COLUMNS) or ``track --record`` (live.LIVE_COLUMNS) CSV as a
    timeline; ValueError (one sentence naming the file, the line and what was expected) otherwise."""
    path = Path(path)
    name = str(path)
    try:
        n = sum(1 for _ in _rows(path)) - 1
        it = _rows(path)
        _, header = next(it, (0, []))
        header = [h.strip() for h in header]
        if header[:len(RECORD_COLUMNS)] == RECORD_COLUMNS:
            kind, cols = "play-record", RECORD_COLUMNS
        elif header[:len(LIVE_COLUMNS)] == LIVE_COLUMNS:
            kind, cols = "track-record", LIVE_COLUMNS
        else:
            raise ValueError(f"{name}: not a gimbalctl record: expected the columns of a play --record "
                             f"({','.join(RECORD_COLUMNS[:3])},...) or a track --record "
                             f"({','.join(LIVE_COLUMNS[:3])},...) file, got {','.join(header[:4])[:80]!r}")
        if n < 1:
            raise ValueError(f"{name}: the record has no rows")
        k = max(1, math.ceil(n / max_rows))
        rows = _parse(it, cols, kind, name, k, n)
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(f"{name}: cannot read the record ({type(exc).__name__}: {exc})") from None
    return {"kind": kind, "rows": rows, "every": k, "source_rows": n, "source": name}


def _parse(it: Iterator[tuple[int, list[str]]], cols: list[str], kind: str, name: str, k: int,
           n: int) -> list[dict[str, Any]]:
    at = {c: i for i, c in enumerate(cols)}
    text_col = "phase" if kind == "play-record" else "mode"
    rows: list[dict[str, Any]] = []
    prev: tuple[float, str, list[float]] | None = None
    rates = [0.0, 0.0, 0.0]
    t_first: float | None = None
    for count, (line, raw) in enumerate(it):
        if not raw:
            continue
        if len(raw) < len(cols):
            raise ValueError(f"{name}: line {line}: {len(raw)} fields, expected {len(cols)} ({','.join(cols)})")
        text = raw[at[text_col]].strip()
        try:
            v = {c: float(raw[i]) for c, i in at.items() if c != text_col}
        except ValueError:
            bad = next(c for c, i in at.items() if c != text_col and not _is_float(raw[i]))
            raise ValueError(f"{name}: line {line}: {bad} = {raw[at[bad]][:40]!r}: expected a number") from None
        if not all(math.isfinite(x) for c, x in v.items() if c in _FINITE):      # errors may be NaN
            bad = next(c for c, x in v.items() if c in _FINITE and not math.isfinite(x))
            raise ValueError(f"{name}: line {line}: {bad} = {raw[at[bad]][:40]!r}: expected a finite number")
        t = float(v["t_s"])
        act = [v["act_pan_deg"], v["act_tilt_deg"], v["act_roll_deg"]]
        if prev is not None and prev[1] == text and t > prev[0]:
            rates = [(a - b) / (t - prev[0]) for a, b in zip(act, prev[2])]
        prev = (t, text, act)
        if count % k and count != n - 1:
            continue
        if t_first is None:
            t_first = t
        cmd = [v["cmd_pan_deg"], v["cmd_tilt_deg"], v["cmd_roll_deg"]]
        row: dict[str, Any] = {"t": t, "t_src": t, "joints_deg": act, "ghost_joints_deg": cmd, "rates_dps": rates,
                               "margin_deg": margin_deg(act[1]), "tracking_error_deg": v["tracking_error_deg"],
                               "overruns": None, "line": line}
        if kind == "play-record":
            row.update(phase=text, mode=None, q=list(_q_deg(act)), ghost_q=[v["cmd_w"], v["cmd_x"],
                       v["cmd_y"], v["cmd_z"]], ref_q=None, base_q=None, ref_margin_deg=margin_deg(cmd[1]),
                       world_error_deg=None)
        else:
            base = (v["base_w"], v["base_x"], v["base_y"], v["base_z"])
            row.update(t=t - t_first, phase=None, mode=text, q=list(mul(base, _q_deg(act))),
                       ghost_q=list(mul(base, _q_deg(cmd))), ref_q=[v["ref_w"], v["ref_x"], v["ref_y"], v["ref_z"]],
                       base_q=list(base), ref_margin_deg=v["lock_margin_deg"], world_error_deg=v["world_error_deg"])
        rows.append(row)
    if kind == "play-record":
        _premove_first(rows)
    return rows


def _premove_first(rows: list[dict[str, Any]]) -> None:
    """Pre-move rows (their own time from 0) before play's t = 0: shifted to negative times."""
    pre = [r for r in rows if r["phase"] == "premove"]
    if not pre:
        return
    step = pre[1]["t"] - pre[0]["t"] if len(pre) > 1 else 0.01
    shift = pre[-1]["t"] + max(step, 1e-3)
    for r in pre:
        r["t"] = r["t"] - shift


_FINITE = {"t_s", *(f"{k}_{n}_deg" for k in ("cmd", "act") for n in ("pan", "tilt", "roll")),
           *(f"{k}_{c}" for k in ("cmd", "base") for c in "wxyz")}


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True
