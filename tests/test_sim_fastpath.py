"""The simulator's streaming fast paths (sim/stream.py, the hot paths of sim/bus.py and the parser's
memoised header) against the general paths they shortcut: the same bytes on the wire and the same servo
state, step by step, through goal changes, profile and limit writes at the same instant, torque off,
a stalled shaft, hardware errors and a tripped Bus Watchdog."""

from __future__ import annotations

import math
import struct

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim import SimClock, SimulatedBus
from sim.motion import plan_fast
from sim.protocol import _PREFIX_INFO, PacketParser, build_instruction, destuff
from sim.table import _SHAPE_TYPE

BAUD = 1_000_000
IDS = (1, 2, 3)


def _wr(i, addr, data):
    return build_instruction(i, 0x03, bytes((addr & 0xFF, addr >> 8)) + bytes(data), stuffed=False)


def _sync_write(addr, n, rows):
    prm = bytes((addr & 0xFF, addr >> 8, n, 0))
    for i, data in rows:
        prm += bytes((i,)) + data
    return build_instruction(0xFE, 0x83, prm, stuffed=False)


def _sync_read(addr, n, ids=IDS):
    return build_instruction(0xFE, 0x82, bytes((addr & 0xFF, addr >> 8, n, 0)) + bytes(ids), stuffed=False)


def _statuses(data):
    """(id, error, de-stuffed parameters) of each status packet in ``data``."""
    out = []
    while data:
        n = 7 + (data[5] | (data[6] << 8))
        out.append((data[4], data[8], destuff(data[9:n - 2])))
        data = data[n:]
    return out


class Pair:
    """Two identical buses: ``fast`` gets goals as a Goal Position Sync Write and is read by a Present
    Position Sync Read (the hot paths); ``ref`` gets each goal with its Profile Velocity as one 8-byte
    Sync Write (validated and applied by the general write, planned by plan_segments) and is read by a
    Sync Read of 128..135 (the general read)."""

    def __init__(self):
        self.clock = SimClock()
        self.fast = SimulatedBus(clock=self.clock)
        self.ref = SimulatedBus(clock=self.clock)
        self.both(_sync_write(64, 1, [(i, b"\x01") for i in IDS]))
        self.both(_sync_write(112, 4, [(i, struct.pack("<i", 200)) for i in IDS]))
        self.both(_sync_write(108, 4, [(i, struct.pack("<i", 50)) for i in IDS]))

    def both(self, pkt):
        a = self.fast.process(pkt, BAUD)
        b = self.ref.process(pkt, BAUD)
        assert a == b
        return a

    def goals(self, goals):
        self.fast.process(_sync_write(116, 4, [(i, struct.pack("<i", g)) for i, g in zip(IDS, goals)]), BAUD)
        rows = []
        for s, g in zip(self.ref.servos, goals):
            rows.append((s.id, bytes(s.mem[112:116]) + struct.pack("<i", g)))
        self.ref.process(_sync_write(112, 8, rows), BAUD)

    def check(self):
        a = self.fast.process(_sync_read(132, 4), BAUD)
        b = self.ref.process(_sync_read(128, 8), BAUD)
        # one status per servo, Present Position against Present Velocity + Position
        assert [(i, e, prm) for i, e, prm in _statuses(a)] == [(i, e, prm[4:]) for i, e, prm in _statuses(b)]
        for s, r in zip(self.fast.servos, self.ref.servos):
            assert (s._segs, s._prof_end, s._prof_type) == (r._segs, r._prof_end, r._prof_type)
            assert s.goal_history == r.goal_history and s.rejected_goals == r.rejected_goals
            assert s.mem[:120] == r.mem[:120] and s.mem[132:136] == r.mem[132:136]
        return a


def test_goal_stream_same_bytes_and_state_as_the_general_path():
    p = Pair()
    moving = 0
    for k in range(400):
        p.clock.advance(0.010)
        p.goals([2048 + (k * 37 + 300 * j) % 900 - 450 for j in range(3)])
        reply = p.check()
        moving += reply != p.check()  # a second read at the same instant: the same bytes
    assert moving == 0
    assert p.fast.servo(1).read_item("Present Position") != 2048  # the servos did move


def test_fast_paths_are_taken():
    """The hot paths must actually run in the streaming case (else the tests above compare the
    general path with itself)."""
    p = Pair()
    p.clock.advance(0.01)
    s = p.fast.servo(1)
    p.goals([2100, 2200, 2300])
    assert s._hot[0] != -1 and s._hot[5] == 2 * s._hot[4]  # planned by the hot path (its cache is set)
    assert p.ref.servo(1)._hot == (-1,)  # never by the general path


EVENTS = st.sampled_from(["none", "none", "pv", "pa", "both_profiles", "torque_off", "torque_on",
                          "stall", "unstall", "overload", "watchdog", "limits", "time_based", "same_goal"])


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.lists(st.integers(-150, 150), min_size=3, max_size=3),
                          st.sampled_from([0.0, 0.0005, 0.01, 0.01, 0.05, 0.3, 2.5]), EVENTS),
                min_size=1, max_size=40))
def test_hypothesis_fast_path_invalidates_like_the_general_path(steps):
    """Whatever happens between two goals, including at the same instant (dt 0): a profile write, the
    Position Limits, torque off/on, a blocked shaft, an overload, a tripped watchdog."""
    p = Pair()
    goals = [2048, 2048, 2048]
    for deltas, dt, event in steps:
        p.clock.advance(dt)
        if event == "pv":
            p.both(_wr(1, 112, struct.pack("<i", 80)))
        elif event == "pa":
            p.both(_wr(2, 108, struct.pack("<i", 0)))
        elif event == "both_profiles":
            p.both(_sync_write(108, 8, [(i, struct.pack("<ii", 20, 300)) for i in IDS]))
        elif event == "torque_off":
            p.both(_wr(3, 64, b"\x00"))
        elif event == "torque_on":
            p.both(_wr(3, 64, b"\x01"))
        elif event in ("stall", "unstall"):
            for bus in (p.fast, p.ref):
                bus.servo(2).set_stalled(event == "stall")
        elif event == "overload":
            for bus in (p.fast, p.ref):
                bus.servo(1).hardware_error("overload")
        elif event == "watchdog":
            p.both(_wr(2, 98, b"\x01"))  # 20 ms: trips at the next long gap
        elif event == "limits":
            p.both(_wr(1, 64, b"\x00"))
            p.both(_wr(1, 48, struct.pack("<ii", 2300, 1800)))
            p.both(_wr(1, 64, b"\x01"))
        elif event == "time_based":
            p.both(_wr(3, 64, b"\x00"))
            p.both(_wr(3, 10, b"\x04"))
            p.both(_wr(3, 64, b"\x01"))
        if event != "same_goal":
            goals = [g + d for g, d in zip(goals, deltas)]
        p.goals(goals)
        p.check()


def test_hot_params_follow_each_item_written_at_the_same_instant():
    """The goal hot path keeps the limits per table epoch: each item it depends on, written between
    two goals at the same time, must change the next plan exactly as on the general path."""
    for addr, data, torque_off in ((112, struct.pack("<i", 33), False), (108, struct.pack("<i", 7), False),
                                   (44, struct.pack("<i", 60), True), (48, struct.pack("<i", 2200), True),
                                   (52, struct.pack("<i", 2000), True), (10, b"\x04", True)):
        p = Pair()
        p.clock.advance(0.01)
        p.goals([2100, 2100, 2100])
        if torque_off:
            p.both(_wr(1, 64, b"\x00"))
        p.both(_wr(1, addr, data))
        if torque_off:
            p.both(_wr(1, 64, b"\x01"))
        p.goals([2600, 2600, 2600])
        p.check()
        p.clock.advance(0.2)
        p.check()


def _plan_finite(t: float, p: float, v: float, goal: float, vmax: float, amax: float):
    """The finite-amax profile planner as it was written plainly (before sim.motion.plan_fast replaced it):
    the reference the planner must equal to the last bit."""
    d = goal - p
    segs = []
    if v != 0.0:
        sv = 1.0 if v > 0 else -1.0
        if (d * sv <= 0) or v * v / (2 * amax) > abs(d) + 1e-9:  # away from the goal, or overshoot
            td = abs(v) / amax
            a = -sv * amax
            segs.append((t, p, v, a))
            p += v * td + 0.5 * a * td * td
            t += td
            v = 0.0
            d = goal - p
    if abs(d) < 1e-9:
        segs.append((t, goal, 0.0, 0.0))
        return segs, t, "tri"
    if d > 0:
        s = 1.0
        dist = d
    else:
        s = -1.0
        dist = -d
    u = v * s
    shape = "trap"
    if u > vmax:
        ta = (u - vmax) / amax
        segs.append((t, p, v, -s * amax))
        p += s * (u * ta - 0.5 * amax * ta * ta)
        t += ta
        peak = vmax
        cruise = max(0.0, abs(goal - p) - vmax * vmax / (2 * amax))
    else:
        full = (2 * vmax * vmax - u * u) / (2 * amax)
        if full <= dist:
            peak = vmax
            cruise = dist - full
        else:
            peak = math.sqrt((2 * amax * dist + u * u) / 2)
            cruise = 0.0
            shape = "tri"
        ta = (peak - u) / amax
        if ta > 0:
            segs.append((t, p, s * u, s * amax))
            p += s * (u * ta + 0.5 * amax * ta * ta)
            t += ta
    if cruise > 0:
        segs.append((t, p, s * peak, 0.0))
        t += cruise / peak
        p += s * cruise
    segs.append((t, p, s * peak, -s * amax))
    t += peak / amax
    segs.append((t, goal, 0.0, 0.0))
    return segs, t, shape


@given(st.floats(0, 1e3), st.floats(-1e5, 1e5), st.floats(-5e3, 5e3),
       st.one_of(st.integers(-10**6, 10**6), st.floats(-1e5, 1e5)), st.floats(1.0, 2e4), st.floats(1.0, 2e5))
@settings(max_examples=3000, deadline=None)
def test_plan_fast_is_plan_finite(t, p, v, goal, vmax, amax):
    """Every branch: from rest, towards the goal, braking first (away from it, or an overshoot), faster
    than vmax, a goal within 1e-9."""
    goal = float(goal)
    segs, t_end, shape = _plan_finite(t, p, v, goal, vmax, amax)
    got = plan_fast(t, p, v, goal, vmax, amax, 2 * amax, 2 * vmax * vmax)
    assert repr(got) == repr((segs, t_end, _SHAPE_TYPE[shape]))


def test_plan_fast_edge_cases():
    for args in ((0.0, 10.0, 0.0, 10.0), (0.0, 10.0, 0.0, 10.0 + 1e-10), (1.0, 0.0, 500.0, 1.0),
                 (1.0, 0.0, 500.0, -100.0), (1.0, 0.0, -500.0, 100.0), (0.0, 0.0, 5000.0, 1e5),
                 (0.0, 0.0, -5000.0, -1e5), (0.0, 0.0, 3000.0, 0.0), (0.0, -0.0, -0.0, 0.0)):
        t, p, v, goal = args
        segs, t_end, shape = _plan_finite(t, p, v, goal, 3126.0, 12206.0)
        assert repr(plan_fast(t, p, v, goal, 3126.0, 12206.0, 2 * 12206.0, 2 * 3126.0 * 3126.0)) == \
            repr((segs, t_end, _SHAPE_TYPE[shape]))


@given(st.integers(0, 0xFE), st.sampled_from([0x02, 0x03, 0x55, 0x82, 0x83, 0x8A]),
       st.binary(min_size=0, max_size=40), st.integers(-1, 60), st.integers(0, 255))
@settings(max_examples=800, deadline=None)
def test_parser_fast_path_is_the_byte_stream_parser(dev_id, inst, params, flip, xor):
    """A whole packet at once (the memoised fast path) parses as the same bytes fed one at a time (the
    general framing loop), corrupted or not; the header memo never vouches for another packet."""
    pkt = bytearray(build_instruction(dev_id, inst, params, stuffed=False))
    if 0 <= flip < len(pkt) and xor:
        pkt[flip] ^= xor
    pkt = bytes(pkt)
    slow = PacketParser()
    want = []
    for k in range(len(pkt)):
        want += slow.feed(pkt[k:k + 1])
    assert PacketParser().feed(pkt) == want
    assert PacketParser().feed(pkt) == want  # memoised now
    if len(pkt) >= 18:
        assert pkt[:12 - (len(pkt) & 1)] in _PREFIX_INFO


def test_a_write_to_any_item_between_two_goals_at_the_same_instant():
    """Every writable item of the model (EEPROM ones with torque off), written between two goals at the
    same time, leaves the hot path where the general path is."""
    spec = SimulatedBus(clock=SimClock()).servos[0].spec
    skip = {7, 8, 64}  # ID and Baud Rate would take servo 1 off this stream; torque is toggled here
    items = [it for it in spec.items if it.writable and it.addr not in skip and it.addr < 224]
    assert len(items) > 20
    for it in items:
        p = Pair()
        p.clock.advance(0.01)
        p.goals([2100, 2100, 2100])
        value = it.min if it.min != int.from_bytes(p.fast.servo(1).mem[it.addr:it.addr + it.size], "little",
                                                      signed=it.min < 0) else it.max
        data = value.to_bytes(it.size, "little", signed=value < 0)
        if it.eeprom:
            p.both(_wr(1, 64, b"\x00"))
        p.both(_wr(1, it.addr, data))
        if it.eeprom:
            p.both(_wr(1, 64, b"\x01"))
        p.goals([2600, 1500, 2600])
        p.check()
        p.clock.advance(0.05)
        p.goals([2300, 1800, 2400])
        p.check()
