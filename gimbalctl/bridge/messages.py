"""The ROS 2 messages of the Zenoh bridge, encoded as CDR (the ROS 2 type layouts, ``cdr.py``) or as JSON
with the same field names (rosbridge style): ``geometry_msgs/QuaternionStamped``,
``geometry_msgs/Vector3Stamped``, ``sensor_msgs/JointState``, ``std_msgs/String``.

Quaternion order: gimbalctl is scalar-first (w, x, y, z); ROS ``geometry_msgs/Quaternion`` is x, y, z, w
(scalar last). :func:`to_ros_xyzw` / :func:`from_ros_xyzw` are the only place the order changes; every
function here takes and returns gimbalctl's (w, x, y, z). A :class:`Codec` encodes and decodes one encoding
("cdr" or "json"); decoding a bad payload raises ValueError naming the message and what was expected."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from gimbalctl.bridge.cdr import CdrError, Reader, Writer

__all__ = ["ENCODINGS", "Codec", "Stamped", "JointStateMsg", "to_ros_xyzw", "from_ros_xyzw", "stamp_of",
           "QUATERNION_STAMPED", "VECTOR3_STAMPED", "JOINT_STATE", "STRING"]

ENCODINGS = ("cdr", "json")
QUATERNION_STAMPED = "geometry_msgs/msg/QuaternionStamped"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"
JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"
#: a JSON payload longer than this is refused unread
MAX_JSON = 65536


def to_ros_xyzw(q_wxyz: Sequence[float]) -> tuple[float, float, float, float]:
    """gimbalctl (w, x, y, z) -> ROS (x, y, z, w)."""
    w, x, y, z = (float(v) for v in q_wxyz)
    return (x, y, z, w)


def from_ros_xyzw(q_xyzw: Sequence[float]) -> tuple[float, float, float, float]:
    """ROS (x, y, z, w) -> gimbalctl (w, x, y, z)."""
    x, y, z, w = (float(v) for v in q_xyzw)
    return (w, x, y, z)


def stamp_of(t: float | None = None) -> tuple[int, int]:
    """``builtin_interfaces/Time`` (sec, nanosec) of ``t`` seconds since the epoch (default now)."""
    ns = time.time_ns() if t is None else int(round(float(t) * 1e9))
    sec = ns // 1_000_000_000
    if not -2**31 <= sec < 2**31:
        raise ValueError(f"time {t if t is not None else ns * 1e-9!r} s: outside builtin_interfaces/Time, whose sec is "
                         f"an int32 (-2**31 ... 2**31 - 1 s from the epoch)")
    return sec, ns % 1_000_000_000


@dataclass
class Stamped:
    """A decoded stamped message: ``value`` a quaternion (w, x, y, z) or a vector (x, y, z), the header's
    ``frame_id`` and stamp (sec, nanosec)."""

    value: tuple[float, ...]
    frame_id: str = ""
    sec: int = 0
    nanosec: int = 0


@dataclass
class JointStateMsg:
    name: list[str]
    position: list[float]
    velocity: list[float]
    effort: list[float]
    frame_id: str = ""
    sec: int = 0
    nanosec: int = 0


def _finite(vals: Sequence[float], what: str, expected: str) -> tuple[float, ...]:
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{what}: {list(vals)!r}: expected {expected}, all finite")
    return tuple(vals)


#: a message quaternion whose norm is off 1 by more than this is refused (a ROS publisher normalises; a far
#: norm is a bug or garbage: x = y = 1e308 drove a roll to its limit)
NORM_TOLERANCE = 0.01


def _unit_quat(q_wxyz: tuple[float, ...], what: str) -> tuple[float, ...]:
    shown = list(to_ros_xyzw(q_wxyz))               # as the sender wrote it: x, y, z, w
    if not all(math.isfinite(v) for v in q_wxyz):
        raise ValueError(f"{what}: x, y, z, w = {shown!r}: expected a unit quaternion x, y, z, w, all finite")
    scale = max(abs(v) for v in q_wxyz)
    n = scale * math.sqrt(sum((v / scale) ** 2 for v in q_wxyz)) if scale else 0.0
    if n < 1e-9:
        raise ValueError(f"{what}: x, y, z, w = {shown!r}: a zero quaternion is not a rotation; expected a unit "
                         f"quaternion")
    if abs(n - 1.0) > NORM_TOLERANCE:
        raise ValueError(f"{what}: x, y, z, w = {shown!r}: norm {n:.6g}; expected a unit quaternion (norm 1 "
                         f"+- {NORM_TOLERANCE:g})")
    return tuple(v / n for v in q_wxyz)


class Codec:
    """Encode/decode the bridge's messages in one ``encoding`` ("cdr": ROS 2 CDR little-endian; "json")."""

    def __init__(self, encoding: str = "cdr") -> None:
        if encoding not in ENCODINGS:
            raise ValueError(f"encoding = {encoding!r}: expected one of {', '.join(ENCODINGS)}")
        self.encoding = encoding
        #: the Zenoh encoding of the payloads
        self.mime = "application/cdr" if encoding == "cdr" else "application/json"

    # -- encoders ----------------------------------------------------------------------------------------
    def quaternion_stamped(self, q_wxyz: Sequence[float], frame_id: str, t: float | None = None) -> bytes:
        sec, nsec = stamp_of(t)
        x, y, z, w = to_ros_xyzw(q_wxyz)
        if self.encoding == "json":
            return _json({"header": _header(sec, nsec, frame_id), "quaternion": {"x": x, "y": y, "z": z, "w": w}})
        wr = _header_cdr(sec, nsec, frame_id)
        for v in (x, y, z, w):
            wr.float64(v)
        return wr.bytes()

    def vector3_stamped(self, v_xyz: Sequence[float], frame_id: str, t: float | None = None) -> bytes:
        sec, nsec = stamp_of(t)
        x, y, z = (float(v) for v in v_xyz)
        if self.encoding == "json":
            return _json({"header": _header(sec, nsec, frame_id), "vector": {"x": x, "y": y, "z": z}})
        wr = _header_cdr(sec, nsec, frame_id)
        for c in (x, y, z):
            wr.float64(c)
        return wr.bytes()

    def joint_state(self, names: Sequence[str], position: Sequence[float], velocity: Sequence[float],
                    effort: Sequence[float], frame_id: str = "", t: float | None = None) -> bytes:
        sec, nsec = stamp_of(t)
        pos, vel, eff = ([float(v) for v in seq] for seq in (position, velocity, effort))
        if self.encoding == "json":
            return _json({"header": _header(sec, nsec, frame_id), "name": list(names),
                          "position": pos, "velocity": vel, "effort": eff})
        wr = _header_cdr(sec, nsec, frame_id)
        wr.string_seq(list(names))
        for seq in (pos, vel, eff):
            wr.float64_seq(seq)
        return wr.bytes()

    def string(self, text: str) -> bytes:
        if self.encoding == "json":
            return _json({"data": text})
        wr = Writer()
        wr.string(text)
        return wr.bytes()

    # -- decoders (ValueError naming the message and what was expected) -----------------------------------
    def parse_quaternion_stamped(self, data: bytes) -> Stamped:
        what = f"{QUATERNION_STAMPED} ({self.encoding})"
        if self.encoding == "json":
            obj = _obj(data, what)
            frame, sec, nsec = _json_header(obj, what)
            q = _json_fields(obj, "quaternion", ("x", "y", "z", "w"), what)
            return Stamped(_unit_quat(from_ros_xyzw(q), what), frame, sec, nsec)
        rd = Reader(data, what)
        sec, nsec, frame = _read_header(rd)
        x, y, z, w = (rd.float64(f"quaternion.{c}") for c in "xyzw")
        rd.done()
        return Stamped(_unit_quat((w, x, y, z), what), frame, sec, nsec)

    def parse_vector3_stamped(self, data: bytes) -> Stamped:
        what = f"{VECTOR3_STAMPED} ({self.encoding})"
        if self.encoding == "json":
            obj = _obj(data, what)
            frame, sec, nsec = _json_header(obj, what)
            v = _json_fields(obj, "vector", ("x", "y", "z"), what)
        else:
            rd = Reader(data, what)
            sec, nsec, frame = _read_header(rd)
            v = tuple(rd.float64(f"vector.{c}") for c in "xyz")
            rd.done()
        return Stamped(_finite(v, what, "a vector x, y, z"), frame, sec, nsec)

    def parse_joint_state(self, data: bytes) -> JointStateMsg:
        what = f"{JOINT_STATE} ({self.encoding})"
        if self.encoding == "json":
            obj = _obj(data, what)
            frame, sec, nsec = _json_header(obj, what)
            names = obj.get("name", [])
            if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
                raise ValueError(f"{what}: name = {names!r}: expected a list of strings")
            pos, vel, eff = (_json_numbers(obj.get(k, []), f"{what}: {k}") for k in ("position", "velocity", "effort"))
            return JointStateMsg(names, pos, vel, eff, frame_id=frame, sec=sec, nanosec=nsec)
        rd = Reader(data, what)
        sec, nsec, frame = _read_header(rd)
        names = rd.string_seq("name")
        pos, vel, eff = (rd.float64_seq(k) for k in ("position", "velocity", "effort"))
        rd.done()
        return JointStateMsg(names, pos, vel, eff, frame, sec, nsec)

    def parse_string(self, data: bytes) -> str:
        what = f"{STRING} ({self.encoding})"
        if self.encoding == "json":
            obj = _obj(data, what)
            v = obj.get("data")
            if not isinstance(v, str) or set(obj) - {"data"}:
                raise ValueError(f"{what}: {_short(data)}: expected {{\"data\": \"TEXT\"}}")
            return v
        rd = Reader(data, what)
        s = rd.string("data")
        rd.done()
        return s


# -- helpers -----------------------------------------------------------------------------------------------
def _json(obj: Any) -> bytes:
    return json.dumps(obj, allow_nan=False, separators=(",", ":")).encode("utf-8")


def _header(sec: int, nsec: int, frame_id: str) -> dict[str, Any]:
    return {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame_id}


def _header_cdr(sec: int, nsec: int, frame_id: str) -> Writer:
    wr = Writer()
    wr.int32(sec)
    wr.uint32(nsec)
    wr.string(frame_id)
    return wr


def _read_header(rd: Reader) -> tuple[int, int, str]:
    sec = rd.int32("header.stamp.sec")
    nsec = rd.uint32("header.stamp.nanosec")
    return sec, nsec, rd.string("header.frame_id")


def _short(data: bytes, n: int = 60) -> str:
    text = bytes(data[:n]).decode("utf-8", errors="replace")
    return repr(text + ("..." if len(data) > n else ""))


def _obj(data: bytes, what: str) -> dict[str, Any]:
    if len(data) > MAX_JSON:
        raise ValueError(f"{what}: {len(data)} bytes; expected a JSON object of at most {MAX_JSON} bytes")
    try:
        obj = json.loads(bytes(data).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        raise ValueError(f"{what}: {_short(data)} is not JSON; expected a JSON object with the ROS field "
                         f"names") from None
    if not isinstance(obj, dict):
        raise ValueError(f"{what}: {_short(data)}: expected a JSON object with the ROS field names")
    return obj


def _json_header(obj: dict[str, Any], what: str) -> tuple[str, int, int]:
    h = obj.get("header", {})
    if not isinstance(h, dict):
        raise ValueError(f"{what}: header = {h!r}: expected {{\"stamp\": {{\"sec\": S, \"nanosec\": N}}, "
                         f"\"frame_id\": \"...\"}}")
    frame = h.get("frame_id", "")
    if not isinstance(frame, str):
        raise ValueError(f"{what}: header.frame_id = {frame!r}: expected a string")
    st = h.get("stamp", {})
    sec, nsec = (st.get("sec", 0), st.get("nanosec", 0)) if isinstance(st, dict) else (None, None)
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in (sec, nsec)):
        raise ValueError(f"{what}: header.stamp = {st!r}: expected {{\"sec\": S, \"nanosec\": N}} (integers)")
    return frame, int(sec), int(nsec)                  # type: ignore[arg-type]


def _json_numbers(v: Any, what: str) -> list[float]:
    if not isinstance(v, list) or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
        raise ValueError(f"{what} = {v!r}: expected a list of numbers")
    return [float(x) for x in v]


def _json_fields(obj: dict[str, Any], key: str, names: tuple[str, ...], what: str) -> tuple[float, ...]:
    d = obj.get(key)
    expected = "{" + ", ".join(f'"{n}": N' for n in names) + "}"
    if not isinstance(d, dict) or set(d) != set(names):
        raise ValueError(f"{what}: {key} = {d!r}: expected {expected}")
    vals = []
    for n in names:
        x = d[n]
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise ValueError(f"{what}: {key}.{n} = {x!r}: expected a number")
        vals.append(float(x))
    return tuple(vals)


__all__ += ["CdrError"]
