"""The Zenoh bridge's payloads without a network: the hand-written CDR layouts against rosbags (the oracle,
both byte orders), the quaternion order at the ROS edge (x, y, z, w there, w, x, y, z here), the JSON
encoding, bad payloads (one ValueError naming the message and what was expected), trajectory payloads,
the endpoint checks and the exit-code classes of the queryables (docs/zenoh.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gimbalctl.bridge.cdr import CdrError
from gimbalctl.bridge.messages import Codec, from_ros_xyzw, to_ros_xyzw
from gimbalctl.quat import chain

rosbags = pytest.importorskip("rosbags.typesys")
TS = rosbags.get_typestore(rosbags.Stores.ROS2_HUMBLE)
T = TS.types
QS, V3S, JS, STR = ("geometry_msgs/msg/QuaternionStamped", "geometry_msgs/msg/Vector3Stamped",
                    "sensor_msgs/msg/JointState", "std_msgs/msg/String")
CDR = Codec("cdr")
JSON = Codec("json")


def header(sec=1, nanosec=2, frame="cam1_base"):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame)


def test_quaternion_stamped_layout_and_order():
    q = chain(math.radians(90), 0.0, 0.0)            # Rz(90): w = z = sqrt(1/2)
    raw = CDR.quaternion_stamped(q, "cam1_base", 1.000000002)
    assert raw[:4] == b"\x00\x01\x00\x00" and len(raw) == 60
    body = raw[4:]
    assert np.frombuffer(body[24:56], "<f8").tolist() == pytest.approx([0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)])
    m = TS.deserialize_cdr(raw, QS)
    assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (1, 2, "cam1_base")
    assert (m.quaternion.x, m.quaternion.y, m.quaternion.z, m.quaternion.w) == pytest.approx(to_ros_xyzw(q))
    assert m.quaternion.w == pytest.approx(q[0]) and m.quaternion.z == pytest.approx(q[3])
    # and back: a ROS message built by rosbags decodes to gimbalctl's (w, x, y, z)
    ros = T[QS](header=header(), quaternion=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sqrt(0.5),
                                                                               w=math.sqrt(0.5)))
    got = CDR.parse_quaternion_stamped(TS.serialize_cdr(ros, QS))
    assert got.value == pytest.approx(q) and got.frame_id == "cam1_base"
    assert from_ros_xyzw(to_ros_xyzw((0.1, 0.2, 0.3, 0.4))) == (0.1, 0.2, 0.3, 0.4)


finite = st.floats(-1e6, 1e6, allow_nan=False)
frames = st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=20)


@settings(max_examples=60, deadline=None)
# sec below 2**31 - 1: the float time sec + nsec * 1e-9 given to vector3_stamped rounds up to the next second
# near the top (2**31 is past builtin_interfaces/Time's int32 sec: found by hypothesis as a struct.error)
@given(st.lists(finite, min_size=3, max_size=3), frames, st.integers(0, 2**31 - 2), st.integers(0, 999_999_999),
       st.booleans())
def test_vector3_stamped_matches_rosbags(v, frame, sec, nsec, little):
    raw = CDR.vector3_stamped(v, frame, sec + nsec * 1e-9)
    m = TS.deserialize_cdr(raw, V3S)
    assert [m.vector.x, m.vector.y, m.vector.z] == v and m.header.frame_id == frame
    ros = T[V3S](header=header(sec, nsec, frame), vector=T["geometry_msgs/msg/Vector3"](x=v[0], y=v[1], z=v[2]))
    ours = TS.serialize_cdr(ros, V3S, little_endian=little)
    got = CDR.parse_vector3_stamped(ours)
    assert list(got.value) == v and (got.frame_id, got.sec, got.nanosec) == (frame, sec, nsec)
    if little:
        assert len(ours) == len(raw)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.text("abcxyz_", min_size=1, max_size=9), max_size=4), st.integers(0, 4), st.booleans())
def test_joint_state_matches_rosbags(names, n, little):
    pos, vel, eff = ([float(i + k) for i in range(n)] for k in (0.5, 1.5, 2.5))
    raw = CDR.joint_state(names, pos, vel, eff, "", 5.0)
    m = TS.deserialize_cdr(raw, JS)
    assert list(m.name) == names and m.position.tolist() == pos and m.effort.tolist() == eff
    ros = T[JS](header=header(5, 0, ""), name=names, position=np.array(pos, float), velocity=np.array(vel, float),
                effort=np.array(eff, float))
    assert TS.serialize_cdr(ros, JS) == raw                     # byte for byte
    got = CDR.parse_joint_state(TS.serialize_cdr(ros, JS, little_endian=little))
    assert (got.name, got.position, got.velocity, got.effort) == (names, pos, vel, eff)


def test_string_and_json_round_trips():
    assert TS.deserialize_cdr(CDR.string("follow-yaw"), STR).data == "follow-yaw"
    assert CDR.parse_string(TS.serialize_cdr(T[STR](data="fpv"), STR)) == "fpv"
    q = chain(0.3, -0.2, 0.1)
    raw = JSON.quaternion_stamped(q, "cam1_base", 3.0)
    assert b'"w"' in raw and JSON.parse_quaternion_stamped(raw).value == pytest.approx(q)
    assert JSON.parse_vector3_stamped(JSON.vector3_stamped((1, 2, 3), "world")).value == (1, 2, 3)
    js = JSON.parse_joint_state(JSON.joint_state(["pan"], [0.1], [0.2], []))
    assert (js.name, js.position, js.effort) == (["pan"], [0.1], [])
    assert JSON.parse_string(b'{"data": "lock"}') == "lock"


@pytest.mark.parametrize("codec, data, words", [
    (CDR, b"", ["0 byte", "encapsulation header"]),
    (CDR, b"garbage!", ["encapsulation header", "expected 00 01 00 00"]),
    (CDR, b"\x00\x01\x00\x00\x01\x00", ["header.stamp.sec"]),
    (CDR, CDR.quaternion_stamped((1, 0, 0, 0), "f", 0.0)[:-8], ["quaternion.w"]),
    (CDR, b"\x00\x01\x00\x00" + b"\x00" * 8 + b"\xff\xff\xff\x7f", ["header.frame_id", "length"]),
    (CDR, CDR.quaternion_stamped((1, 0, 0, 0), "f", 0.0) + b"\x00" * 16, ["unexpected byte"]),
    (JSON, b"{nope", ["not JSON"]),
    (JSON, b'{"quaternion": {"w": 1, "x": 0, "y": 0}}', ["quaternion", '"z": N']),
    (JSON, b'{"quaternion": {"w": 0, "x": 0, "y": 0, "z": 0}}', ["zero quaternion"]),
    (JSON, b'{"quaternion": {"w": 1, "x": 1e308, "y": 1e308, "z": 0}}', ["norm", "unit quaternion"]),
    (JSON, b'{"quaternion": {"w": 1, "x": 0, "y": 0, "z": NaN}}', ["x, y, z, w = [0.0, 0.0, nan, 1.0]"]),
    (JSON, b'{"quaternion": {"w": "1", "x": 0, "y": 0, "z": 0}}', ["quaternion.w", "a number"]),
    (JSON, b'{"header": {"frame_id": 3}, "quaternion": {"w": 1, "x": 0, "y": 0, "z": 0}}', ["frame_id"]),
])
def test_bad_quaternion_payloads_name_what_was_expected(codec, data, words):
    with pytest.raises(ValueError) as info:
        codec.parse_quaternion_stamped(data)
    text = str(info.value)
    assert "QuaternionStamped" in text and all(w in text for w in words), text


def test_non_finite_and_huge_sequences_are_refused():
    nan = CDR.quaternion_stamped((1, 0, 0, 0), "")
    nan = nan[:-8] + np.array([math.nan], "<f8").tobytes()
    with pytest.raises(ValueError, match="finite"):
        CDR.parse_quaternion_stamped(nan)
    huge = b"\x00\x01\x00\x00" + b"\x00" * 8 + b"\x01\x00\x00\x00\x00\x00\x00\x00" + b"\xff\xff\xff\xff"
    with pytest.raises(CdrError, match="at most"):
        CDR.parse_joint_state(huge)
    with pytest.raises(ValueError, match="rotation"):
        CDR.parse_quaternion_stamped(CDR.quaternion_stamped((0, 0, 0, 0), ""))


def test_trajectory_payloads_toml_json_csv():
    from gimbalctl.bridge.node import parse_trajectory
    from gimbalctl.errors import TrajectoryFileError

    toml = b'[trajectory]\nname = "t"\n[[waypoint]]\nquat = [1, 0, 0, 0]\n[[waypoint]]\neuler_deg = [30, 0, 0]\nt = 2\n'
    js = b'{"trajectory": {"name": "t"}, "waypoint": [{"quat": [1, 0, 0, 0]}, {"euler_deg": [30, 0, 0], "t": 2}]}'
    csv = b"t,w,x,y,z\n0,1,0,0,0\n2,0.9659258,0,0,0.2588190\n"
    for data in (toml, js, csv):
        spec = parse_trajectory(data, None, "<zenoh gimbalctl/cam1/plan>")
        assert len(spec.waypoints) == 2
    for bad, fmt, words in ((b"", None, "empty"), (b"\xff\xfe", None, "UTF-8"), (b"[1, 2]", "json", "JSON"),
                            (toml, "yaml", "format"), (b"[[waypoint]]\nquat = [0, 0, 0, 0]\n", None, "waypoint")):
        with pytest.raises(TrajectoryFileError, match=words) as info:
            parse_trajectory(bad, fmt, "<zenoh gimbalctl/cam1/plan>")
        assert "gimbalctl/cam1/plan" in str(info.value)


def test_queryable_exit_codes_are_the_cli_table():
    from gimbalctl import errors as e
    from gimbalctl.cli import exit_code_for
    from gimbalctl.cli.common import MissingDependencyError, UsageError
    from gimbalctl.cli.serve import classify

    for exc in (UsageError("x"), e.TrajectoryFileError("x"), e.ConfigError("x"), e.CommError("x"),
                e.GimbalLockRefused("x"), MissingDependencyError("x"), e.GimbalError("x"), RuntimeError("x"),
                KeyboardInterrupt()):
        assert classify(exc) == exit_code_for(exc), exc


def test_endpoint_checks_and_names():
    from gimbalctl.bridge.session import non_loopback

    assert non_loopback(["tcp/127.0.0.1:7447", "udp/[::1]:1", "tcp/localhost:2"]) == []
    assert non_loopback(["tcp/0.0.0.0:7447", "tcp/[::]:0", "tcp/192.168.1.2:7447"]) == [
        "tcp/0.0.0.0:7447", "tcp/[::]:0", "tcp/192.168.1.2:7447"]
    from gimbalctl.cli import main

    assert main(["serve", "--zenoh", "--name", "a/b", "--port", "sim://"]) == 2
    assert main(["serve", "--port", "sim://"]) == 2


def test_the_queryable_documents_are_the_cli_documents():
    """plan / status answer with what `gimbalctl plan --json` and `status --json` print: one owner,
    gimbalctl.reports, for the CLI and the bridge."""
    from gimbalctl import reports
    from gimbalctl.cli import plan, serve, status

    assert plan.plan_report is reports.plan_report and status.status_dict is reports.status_dict
    src = __import__("inspect").getsource(serve)
    assert "from gimbalctl.reports import plan_report" in src and "from gimbalctl.reports import status_dict" in src


def test_a_time_past_the_int32_seconds_of_ros_time_is_a_clear_error():
    from gimbalctl.bridge.messages import stamp_of

    assert stamp_of(2**31 - 1.5) == (2**31 - 2, 500_000_000)
    with pytest.raises(ValueError, match="outside builtin_interfaces/Time"):
        CDR.vector3_stamped([0.0, 0.0, 0.0], "f", 2.0**31)
