"""Benchmark: one 3-servo Sync Write + Sync Read cycle through the real dynamixel-sdk.

Four transports, measured in one run, interleaved in rounds so that machine load affects them
alike:

* ``canned``  - a PortHandler whose serial object replays pre-recorded reply bytes: the
  SDK's own cost, the floor any simulator adds to;
* ``inproc``  - sim.transport.SimPortHandler on a SimulatedBus (servos moving: new goals every
  cycle, clock advanced 10 ms per cycle);
* ``pty``     - the stock PortHandler on the pty of ``python -m sim`` running in a separate
  process (wall clock, servos moving);
* ``bare``    - the same SimPortHandler glue on a bare stand-in for the servo model doing only
  the work this model cannot skip (the CRC check of each request, one profile plan per goal with
  sim.motion.plan_fast, the position evaluated per read, three status packets and their CRCs;
  none of the checks): what any implementation of this model costs at least; it shows how far a
  target is from the model's own floor.

Each cycle: GroupSyncWrite(Goal Position, 4 bytes, ids 1-3).txPacket() then
GroupSyncRead(Present Position, 4 bytes, ids 1-3).txRxPacket().  Prints median and p99 in
microseconds over all cycles, the ratios to the canned floor, the spread of the per-round
ratio (the box may be shared: a round's transports see the same load), and one PASS/MISS
line per target.  Targets: inproc <= 1.5x canned median; pty median <= 300 us.
``--breakdown`` adds where the in-process simulator's time goes, per cycle, inside the loop.

    python bench/bench_sim.py [--cycles N] [--rounds R] [--breakdown]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path

from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sim import SimClock, SimulatedBus  # noqa: E402
from sim.motion import plan_fast  # noqa: E402
from sim.protocol import _UNPACKERS, _WORD_TABLE, crc16, u32_status_prefix  # noqa: E402
from sim.table import ACC_UNIT_TICKS_S2, VEL_UNIT_TICKS_S  # noqa: E402
from sim.transport import SimPortHandler  # noqa: E402

IDS = (1, 2, 3)
_S32 = struct.Struct("<i")
PH = PacketHandler(2.0)


class _CannedSerial:
    """Replays the recorded reply bytes of the sync read; nothing for the sync write."""

    def __init__(self, reply: bytes) -> None:
        self._reply = reply
        self._rx = b""

    def write(self, data) -> int:
        # the sync read instruction is the only request that gets an answer
        self._rx = self._reply if data[7] == 0x82 else b""
        return len(data)

    def read(self, n: int) -> bytes:
        r = self._rx[:n]
        self._rx = self._rx[n:]
        return r

    def reset_input_buffer(self) -> None:
        self._rx = b""

    def close(self) -> None:
        pass

    in_waiting = 0


class CannedPort(PortHandler):
    def __init__(self, reply: bytes) -> None:
        super().__init__("canned://")
        self._reply = reply

    def setupPort(self, cflag_baud):  # noqa: N802
        self.ser = _CannedSerial(self._reply)
        self.is_open = True
        self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
        return True


class BareModel:
    """The irreducible work of the servo model for this cycle, none of its checks (see the docstring).
    ``process(data, baud)`` has the signature of SimulatedBus.process."""

    def __init__(self, clock, pv: int = 200, pa: int = 50) -> None:
        self.clock = clock
        self.segs = {i: [(0.0, 2048.0, 0.0, 0.0)] for i in IDS}
        self.prefix = {i: u32_status_prefix(i, 0) for i in IDS}
        self.vmax, self.amax = pv * VEL_UNIT_TICKS_S, pa * ACC_UNIT_TICKS_S2
        self.crc_pre: dict = {}

    def process(self, data: bytes, baud: int) -> bytes:
        now = self.clock.now()
        w = _WORD_TABLE
        n = len(data)
        pn = 12 - (n & 1)
        st = self.crc_pre.get(data[:pn])  # the header's CRC state, memoised as sim.protocol does
        if st is None:
            c = crc16(data[:pn])
            st = self.crc_pre[data[:pn]] = ((c & 0xFF) << 8) | (c >> 8)
        for word in _UNPACKERS[(n - 2 - pn) >> 1](data, pn):
            st = w[st ^ word]
        if data[7] == 0x83:
            unpack = _S32.unpack_from
            vmax, amax = self.vmax, self.amax
            a2, vv2 = 2 * amax, 2 * vmax * vmax
            for k in range(12, n - 2, 5):
                dev = data[k]
                segs = self.segs[dev]
                i = len(segs) - 1
                while i > 0 and segs[i][0] > now:
                    i -= 1
                t0, p, v, a = segs[i]
                dt = now - t0
                if dt > 0:
                    p, v = p + v * dt + 0.5 * a * dt * dt, v + a * dt
                goal = float(unpack(data, k + 1)[0])
                self.segs[dev] = plan_fast(now, p, v, goal, vmax, amax, a2, vv2)[0]
            return b""
        out = []
        for dev in data[12:n - 2]:
            segs = self.segs[dev]
            i = len(segs) - 1
            while i > 0 and segs[i][0] > now:
                i -= 1
            t0, p, v, a = segs[i]
            dt = now - t0
            u = int(math.floor(p + v * dt + 0.5 * a * dt * dt + 0.5)) & 0xFFFFFFFF
            pc = self.prefix[dev]
            out.append(pc[2] + u.to_bytes(4, "little") + w[w[pc[3] ^ (u & 0xFFFF)] ^ (u >> 16)].to_bytes(2, "big"))
        return b"".join(out)


class Cycle:
    """The Sync Write + Sync Read pair on one port, with goals that change every cycle."""

    def __init__(self, port, on_cycle=None) -> None:
        self.sw = GroupSyncWrite(port, PH, 116, 4)
        self.sr = GroupSyncRead(port, PH, 132, 4)
        for i in IDS:
            self.sw.addParam(i, [0, 8, 0, 0])
            self.sr.addParam(i)
        self.k = 0
        self.failures = 0
        self.on_cycle = on_cycle

    def run(self, n: int) -> list[float]:
        sw, sr = self.sw, self.sr
        out = []
        perf = time.perf_counter_ns
        for _ in range(n):
            self.k += 1
            for j, i in enumerate(IDS):
                g = 2048 + int(600 * math.sin(0.02 * self.k + j))
                sw.changeParam(i, [g & 0xFF, (g >> 8) & 0xFF, 0, 0])
            if self.on_cycle:
                self.on_cycle()
            t0 = perf()
            r1 = sw.txPacket()
            r2 = sr.txRxPacket()
            dt = (perf() - t0) / 1000.0
            if r1 != COMM_SUCCESS or r2 != COMM_SUCCESS:
                self.failures += 1  # a timeout (>= 34 ms): counted, and kept in the samples
            out.append(dt)
        return out


def _torque_on(port) -> None:
    for i in IDS:
        res, err = PH.write1ByteTxRx(port, i, 64, 1)
        if res != COMM_SUCCESS or err:
            raise RuntimeError(f"torque on id {i}: result {res}, error {err}")
        PH.write4ByteTxRx(port, i, 112, 200)
        PH.write4ByteTxRx(port, i, 108, 50)


def _stats(samples: list[float]) -> tuple[float, float]:
    s = sorted(samples)
    return statistics.median(s), s[min(len(s) - 1, int(0.99 * len(s)))]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=8000, help="cycles per transport (default 8000)")
    ap.add_argument("--rounds", type=int, default=16, help="interleaved rounds (default 16)")
    ap.add_argument("--breakdown", action="store_true", help="also time the simulator's parts inside the loop")
    args = ap.parse_args(argv)
    load0 = _load()

    # in-process
    clock = SimClock()
    bus = SimulatedBus(clock=clock)
    sim_port = SimPortHandler(bus)
    sim_port.openPort()
    _torque_on(sim_port)
    inproc = Cycle(sim_port, on_cycle=lambda: clock.advance(0.010))

    # canned: the reply bytes of a real sync read of three servos
    sr = GroupSyncRead(sim_port, PH, 132, 4)
    rec = []
    for i in IDS:
        sr.addParam(i)
    sim_port.ser.tx_log = rec
    sr.txRxPacket()
    sim_port.ser.tx_log = None
    reply = SimulatedBus(clock=SimClock()).process(rec[0], 1_000_000)
    canned_port = CannedPort(reply)
    canned_port.openPort()
    canned = Cycle(canned_port)

    # the bare model, through the same serial glue
    bclock = SimClock()
    bare_port = SimPortHandler(SimulatedBus(clock=bclock))
    bare_port.openPort()
    bare_port.ser._process = BareModel(bclock).process
    bare = Cycle(bare_port, on_cycle=lambda: bclock.advance(0.010))

    # pty, server in its own process
    proc = subprocess.Popen([sys.executable, "-m", "sim"], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        path = proc.stdout.readline().strip()
        pty_port = PortHandler(path)
        if not pty_port.openPort():
            raise RuntimeError(f"cannot open {path}")
        _torque_on(pty_port)
        pty = Cycle(pty_port)

        for c in (canned, inproc, pty, bare):  # warm-up
            c.run(200)
            c.failures = 0
        res = {"canned": [], "inproc": [], "pty": [], "bare": []}
        round_ratio = []  # inproc median / canned median, per round
        bare_ratio = []  # the same for bare
        per = max(1, args.cycles // args.rounds)
        for _ in range(args.rounds):
            c = canned.run(per)
            i = inproc.run(per)
            res["canned"] += c
            res["inproc"] += i
            res["pty"] += pty.run(per)
            b = bare.run(per)
            res["bare"] += b
            bare_ratio.append(statistics.median(b) / statistics.median(c))
            round_ratio.append(statistics.median(i) / statistics.median(c))
        pty_port.closePort()
    finally:
        proc.terminate()
        proc.wait(timeout=5)

    med = {k: _stats(v) for k, v in res.items()}
    fails = {"canned": canned.failures, "inproc": inproc.failures, "pty": pty.failures, "bare": bare.failures}
    floor = med["canned"][0]
    print(f"3-servo Sync Write + Sync Read cycle via dynamixel-sdk "
          f"({len(res['canned'])} cycles each, {args.rounds} interleaved rounds, "
          f"python {sys.version.split()[0]}, {os.cpu_count()} cpus)")
    print(f"load average at the start {load0}, at the end {_load()}")
    print(f"{'transport':10s} {'median us':>10s} {'p99 us':>10s} {'x canned':>9s} {'failed':>7s}")
    for k in ("canned", "inproc", "pty", "bare"):
        m, p = med[k]
        print(f"{k:10s} {m:10.1f} {p:10.1f} {m / floor:9.2f} {fails[k]:7d}")
    rr = sorted(round_ratio)
    print(f"inproc/canned per round: min {rr[0]:.2f}  median {statistics.median(rr):.2f}  "
          f"max {rr[-1]:.2f}; simulator share {med['inproc'][0] - floor:.1f} us/cycle")
    ratio = med["inproc"][0] / floor
    ok_in = ratio <= 1.5
    ok_pty = med["pty"][0] <= 300.0
    print(f"{'PASS' if ok_in else 'MISS'}  inproc median <= 1.5x canned median: {ratio:.2f}x "
          f"({med['inproc'][0]:.1f} us vs {floor:.1f} us)")
    print(f"{'PASS' if ok_pty else 'MISS'}  pty median <= 300 us: {med['pty'][0]:.1f} us")
    br = sorted(bare_ratio)
    print(f"(bare: {med['bare'][0] / floor:.2f}x canned, per round {br[0]:.2f}-{br[-1]:.2f}: the least this "
          f"servo model costs through this glue with none of its checks, the floor under any faster implementation)")
    if args.breakdown:
        breakdown(inproc, sim_port, reply, clock)
    return 0


def _load() -> str:
    try:
        return "{:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    except OSError:
        return "?"


def breakdown(inproc: Cycle, sim_port, reply: bytes, clock, n: int = 2000) -> None:
    """Where the in-process simulator's time goes inside the loop, per cycle (medians over n cycles; each
    timed call carries ~0.1-0.2 us of perf_counter overhead)."""
    ser = sim_port.ser
    process = ser._process
    perf = time.perf_counter_ns
    spans: dict = {0x83: [], 0x82: []}

    def timed(data, baud):
        t0 = perf()
        r = process(data, baud)
        spans[data[7]].append(perf() - t0)
        return r

    def answer(data, baud):  # the serial glue alone: the bus answers with canned bytes
        return reply if data[7] == 0x82 else b""

    ser._process = answer
    glue = statistics.median(inproc.run(n))
    ser._process = timed
    inproc.run(n)
    ser._process = process
    whole = statistics.median(inproc.run(n))
    bus = sim_port.bus
    rec: list = []
    ser.tx_log = rec
    inproc.run(n)
    ser.tx_log = None
    goals = [(bytes(x), PH) for x in rec[0::2]]
    t_feed = []
    for x, _ in goals:
        fresh = type(bus._parser)()
        t0 = perf()
        fresh.feed(x, 0.0)
        t_feed.append(perf() - t0)
    servo = bus.servos[0]
    t_goal, t_pos = [], []
    t = clock.now()
    for k in range(n):
        t += 0.01
        servo._t = t
        g = 2048 + int(600 * math.sin(0.02 * k))
        t0 = perf()
        servo._write_goal_value(g, t)
        t1 = perf()
        servo._present_position_int(t)
        t_pos.append(perf() - t1)
        t_goal.append(t1 - t0)
    med = statistics.median
    print("breakdown, us per cycle (medians):")
    print(f"  cycle through the sim {whole:.1f}; the same with the bus answering canned bytes {glue:.1f} "
          f"(the serial glue; the SDK's floor is the 'canned' line above)")
    print(f"  inside the loop: bus.process(Sync Write) {med(spans[0x83]) / 1000:.1f}, "
          f"bus.process(Sync Read) {med(spans[0x82]) / 1000:.1f}")
    print(f"  outside the loop, one call each: the parser on a new Sync Write {med(t_feed) / 1000:.2f}, "
          f"one goal write with its plan {med(t_goal) / 1000:.2f} (x3), one position {med(t_pos) / 1000:.2f} (x3)")
    clock.advance(0.0)


if __name__ == "__main__":
    sys.exit(main())
