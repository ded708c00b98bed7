"""Trajectory files: load a list of orientation waypoints from TOML or CSV.

TOML (``.toml``)::

    [trajectory]
    name = "tour"                # optional; default: the file stem
    interpolation = "slerp"      # "slerp" (default) or "smooth"
    description = "..."          # optional, free text

    [[waypoint]]
    quat = [1, 0, 0, 0]          # scalar-first (w, x, y, z), Hamilton, active rotation
    t = 0.0                      # absolute time in seconds, or
    [[waypoint]]
    euler_deg = [90, 30, 0]      # [pan, tilt, roll] of the gimbal chain Rz(pan) Ry(tilt) Rx(roll), degrees
    duration = 2.0               # seconds after the previous waypoint; or neither: as fast as the limits allow
    label = "right"              # optional

CSV (``.csv``): a header ``t,w,x,y,z`` (quaternion, scalar-first) or ``t,pan_deg,tilt_deg,roll_deg``, then one
waypoint per line with absolute, strictly increasing times. Blank lines and lines starting with ``#`` are
skipped. CSV trajectories are dense streams: they use "smooth" interpolation (no stop at every sample).

Every waypoint gets exactly one orientation. A quaternion whose norm is within 1e-3 of 1 is normalised
silently; one further off is normalised with a ``UserWarning`` naming the waypoint. Anything else wrong is a
:class:`~gimbalctl.errors.TrajectoryFileError` whose message names the file, the waypoint (1-based, with its
label) or CSV line, the key and the value, and what was expected.
"""

from __future__ import annotations

import csv
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gimbalctl.errors import TrajectoryFileError
from gimbalctl.rotation import euler_to_quat
from gimbalctl.trajectory import MAX_TRAJECTORY_S, NORM_TOLERANCE, Waypoint, unit_quat

__all__ = ["TrajectorySpec", "load_trajectory", "chain_quat_from_euler_rad", "NORM_TOLERANCE",
           "MAX_TRAJECTORY_S"]

# NORM_TOLERANCE (quaternions within it of unit norm are normalised silently) and MAX_TRAJECTORY_S (the
# longest time or duration accepted) come from gimbalctl.trajectory, so files and plan() share one rule.

INTERPOLATIONS = ("slerp", "smooth")
_TRAJECTORY_KEYS = {"name", "interpolation", "description"}
_WAYPOINT_KEYS = {"quat", "euler_deg", "t", "duration", "label"}
_TOP_KEYS = {"trajectory", "waypoint"}


@dataclass
class TrajectorySpec:
    """A loaded trajectory file: ``waypoints`` is a list of :class:`gimbalctl.trajectory.Waypoint`.

    Waypoint quaternions are unit, scalar-first (w, x, y, z). ``interpolation`` is "slerp" or "smooth";
    ``source`` is the path the spec came from.
    """

    name: str
    interpolation: str
    waypoints: list[Waypoint]
    source: Path | None = None
    description: str = ""
    extra: dict = field(default_factory=dict)


def chain_quat_from_euler_rad(pan: float, tilt: float, roll: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of the gimbal chain R = Rz(pan) @ Ry(tilt) @ Rx(roll), angles in radians.

    ``rotation.euler_to_quat([pan, tilt, roll], "ZYX")`` (bit-identical to ``GimbalKinematics.forward``);
    kept as a name for the callers of this module.
    """
    return euler_to_quat(np.array([pan, tilt, roll], dtype=float), "ZYX")


def _fail(path, where: str, msg: str):
    raise TrajectoryFileError(f"{path}: {where}: {msg}")


def _numbers(path, where, key, value, n):
    """Check ``value`` is a list of ``n`` finite real numbers; return a float array."""
    if (not isinstance(value, (list, tuple)) or len(value) != n
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        _fail(path, where, f"key '{key}' = {value!r}: expected a list of {n} numbers")
    arr = np.array(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        _fail(path, where, f"key '{key}' = {value!r}: every element must be finite (no nan/inf)")
    return arr


def _unit_quat(path, where, key, value, raw):
    """Normalise a finite 4-vector read from the file; zero is an error, far from unit warns."""
    if not float(np.linalg.norm(value)) >= 1e-9:
        _fail(path, where, f"key '{key}' = {raw!r}: a zero quaternion is not a rotation")
    # unit_quat -> _unit_quat -> _load_* -> load_trajectory -> the caller
    return unit_quat(value, f"{path}: {where}: key '{key}'", stacklevel=4, shown=raw)


def _number(path, where, key, value, *, positive=False, nonneg=False):
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        _fail(path, where, f"key '{key}' = {value!r}: expected a number of seconds")
    v = float(value)
    if not math.isfinite(v):
        _fail(path, where, f"key '{key}' = {value!r}: must be finite")
    if positive and v <= 0:
        _fail(path, where, f"key '{key}' = {value!r}: must be > 0")
    if nonneg and v < 0:
        _fail(path, where, f"key '{key}' = {value!r}: must be >= 0")
    if v > MAX_TRAJECTORY_S:
        _fail(path, where, f"key '{key}' = {value!r}: must be <= {MAX_TRAJECTORY_S:g} s (24 h, "
                           f"MAX_TRAJECTORY_S)")
    return v


def load_trajectory(path) -> TrajectorySpec:
    """Load a trajectory file (``.toml`` or ``.csv``) into a :class:`TrajectorySpec`.

    Quaternions are scalar-first (w, x, y, z). Raises TrajectoryFileError (naming file, waypoint or line,
    key and value) for malformed files; FileNotFoundError passes through as a TrajectoryFileError too.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".csv"):
        raise TrajectoryFileError(f"{path}: unknown trajectory file type {path.suffix!r}: "
                                  f"expected .toml or .csv")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise TrajectoryFileError(f"{path}: cannot read trajectory file: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise TrajectoryFileError(f"{path}: not a UTF-8 text file (byte {exc.start}: {exc.reason}): expected "
                                  f"a {suffix[1:].upper()} trajectory file") from exc
    if suffix == ".toml":
        return _load_toml(path, text)
    return _load_csv(path, text)


def _load_toml(path: Path, text: str) -> TrajectorySpec:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise TrajectoryFileError(f"{path}: not valid TOML: {exc}") from exc
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        _fail(path, "top level", f"unknown key(s) {unknown}: expected [trajectory] and [[waypoint]] only")
    head = doc.get("trajectory", {})
    if not isinstance(head, dict):
        _fail(path, "top level", f"key 'trajectory' = {head!r}: expected a [trajectory] table")
    unknown = sorted(set(head) - _TRAJECTORY_KEYS)
    if unknown:
        _fail(path, "[trajectory]", f"unknown key(s) {unknown}: expected some of {sorted(_TRAJECTORY_KEYS)}")
    name = head.get("name", path.stem)
    if not isinstance(name, str) or not name:
        _fail(path, "[trajectory]", f"key 'name' = {name!r}: expected a non-empty string")
    interpolation = head.get("interpolation", "slerp")
    if interpolation not in INTERPOLATIONS:
        _fail(path, "[trajectory]", f"key 'interpolation' = {interpolation!r}: expected one of "
                                    f"{list(INTERPOLATIONS)}")
    description = head.get("description", "")
    if not isinstance(description, str):
        _fail(path, "[trajectory]", f"key 'description' = {description!r}: expected a string")

    raw_wps = doc.get("waypoint")
    if raw_wps is None or (isinstance(raw_wps, list) and not raw_wps):
        _fail(path, "top level", "no [[waypoint]] entries: a trajectory needs at least one waypoint")
    if not isinstance(raw_wps, list) or not all(isinstance(w, dict) for w in raw_wps):
        _fail(path, "top level", f"key 'waypoint' = {raw_wps!r}: expected an array of tables [[waypoint]]")

    waypoints: list[Waypoint] = []
    n = len(raw_wps)
    earliest = None   # lower bound on the absolute time of the previous waypoint, when known
    for i, wp in enumerate(raw_wps):
        label = wp.get("label", "")
        where = f"waypoint {i + 1} of {n}" + (f" ({label!r})" if isinstance(label, str) and label else "")
        if not isinstance(label, str):
            _fail(path, where, f"key 'label' = {label!r}: expected a string")
        unknown = sorted(set(wp) - _WAYPOINT_KEYS)
        if unknown:
            bad = unknown[0]
            _fail(path, where, f"unknown key '{bad}' = {wp[bad]!r}: expected some of {sorted(_WAYPOINT_KEYS)}")
        has_q, has_e = "quat" in wp, "euler_deg" in wp
        if has_q and has_e:
            _fail(path, where, f"both 'quat' = {wp['quat']!r} and 'euler_deg' = {wp['euler_deg']!r}: "
                               f"give exactly one orientation")
        if not (has_q or has_e):
            _fail(path, where, "missing orientation: expected key 'quat' = [w, x, y, z] "
                               "or 'euler_deg' = [pan, tilt, roll]")
        if has_q:
            q = _numbers(path, where, "quat", wp["quat"], 4)
            q = _unit_quat(path, where, "quat", q, wp["quat"])
        else:
            e = np.radians(_numbers(path, where, "euler_deg", wp["euler_deg"], 3))
            q = euler_to_quat(e, "ZYX")
        t = duration = None
        if "t" in wp and "duration" in wp:
            _fail(path, where, f"both 't' = {wp['t']!r} and 'duration' = {wp['duration']!r}: give at most one")
        if "t" in wp:
            t = _number(path, where, "t", wp["t"], nonneg=True)
            if earliest is not None and t <= earliest:
                _fail(path, where, f"key 't' = {wp['t']!r}: times not increasing: the previous waypoint "
                                   f"is at t >= {earliest:g} s")
            earliest = t
        elif "duration" in wp:
            if i == 0:
                _fail(path, where, f"key 'duration' = {wp['duration']!r}: the first waypoint has no "
                                   f"previous one; use 't' or nothing")
            duration = _number(path, where, "duration", wp["duration"], positive=True)
            if earliest is not None:
                earliest += duration
                if earliest > MAX_TRAJECTORY_S:
                    _fail(path, where, f"key 'duration' = {wp['duration']!r}: the trajectory would last at "
                                       f"least {earliest:g} s, more than {MAX_TRAJECTORY_S:g} s (24 h, "
                                       f"MAX_TRAJECTORY_S)")
        else:
            if i == 0:
                earliest = 0.0
            # no time: as fast as possible; the earliest time is still >= the previous bound
        waypoints.append(Waypoint(quat=q, t=t, duration=duration, label=label))
    return TrajectorySpec(name=name, interpolation=interpolation, waypoints=waypoints, source=path,
                          description=description)


def _load_csv(path: Path, text: str) -> TrajectorySpec:
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        rows.append((lineno, line))
    if not rows:
        _fail(path, "line 1", "empty file: expected a header 't,w,x,y,z'")
    header_line, header_text = rows[0]
    header = [h.strip().lower() for h in next(csv.reader([header_text]))]
    if header == ["t", "w", "x", "y", "z"]:
        kind = "quat"
    elif header == ["t", "pan_deg", "tilt_deg", "roll_deg"]:
        kind = "euler"
    else:
        _fail(path, f"line {header_line}", f"header {header_text.strip()!r}: expected 't,w,x,y,z' "
                                           f"or 't,pan_deg,tilt_deg,roll_deg'")
    if len(rows) < 2:
        _fail(path, f"line {header_line}", "no data lines after the header")
    ncol = len(header)
    quats: list[np.ndarray] = []
    eulers_deg: list[list[float]] = []
    stamps: list[tuple[float, str]] = []
    prev_t = None
    for lineno, line in rows[1:]:
        where = f"line {lineno}"
        cells = [c.strip() for c in next(csv.reader([line]))]
        if len(cells) != ncol:
            _fail(path, where, f"{line.strip()!r} has {len(cells)} fields: expected {ncol} ({','.join(header)})")
        vals = []
        for key, cell in zip(header, cells):
            try:
                v = float(cell)
            except ValueError:
                _fail(path, where, f"column '{key}' = {cell!r}: expected a number")
            if not math.isfinite(v):
                _fail(path, where, f"column '{key}' = {cell!r}: must be finite")
            vals.append(v)
        t = vals[0]
        if t < 0:
            _fail(path, where, f"column 't' = {cells[0]!r}: must be >= 0")
        if t > MAX_TRAJECTORY_S:
            _fail(path, where, f"column 't' = {cells[0]!r}: must be <= {MAX_TRAJECTORY_S:g} s (24 h, "
                               f"MAX_TRAJECTORY_S)")
        if prev_t is not None and t <= prev_t:
            _fail(path, where, f"column 't' = {cells[0]!r}: times not increasing (previous t = {prev_t:g})")
        prev_t = t
        if kind == "quat":
            quats.append(_unit_quat(path, where, "w,x,y,z", np.array(vals[1:]), ",".join(cells[1:])))
        else:
            eulers_deg.append(vals[1:])
        stamps.append((t, f"line {lineno}"))
    if kind == "euler":
        quats = euler_to_quat(np.radians(eulers_deg), "ZYX")   # [pan, tilt, roll] of every line at once
    waypoints = [Waypoint(quat=q, t=t, label=label) for q, (t, label) in zip(quats, stamps)]
    return TrajectorySpec(name=path.stem, interpolation="smooth", waypoints=waypoints, source=path)
