"""The simulated Protocol 2.0 bus: virtual servos behind one byte-in / byte-out entry point.

:meth:`SimulatedBus.process` takes the bytes a host put on the wire and returns the bytes the
servos answer.  Dispatch follows the e-manual:

* Ping (also broadcast: every servo answers, ascending ID), Read, Write, Reg Write, Action,
  Factory Reset (a broadcast with option 0xFF is not executed), Reboot, Clear (multi-turn),
  Sync Read / Fast Sync Read, Sync Write, Bulk Read / Fast Bulk Read, Bulk Write.
* Broadcast Read/Write/Reg Write/Action/Reboot/Factory Reset/Clear: executed, never answered.
* Status Return Level: 0 = Ping only, 1 = Ping and reads, 2 = everything.
* Sync/Bulk Read replies are one status packet per servo, in parameter order; a listed ID
  that is absent is skipped and the later servos still answer (an assumption: undocumented).
* Fast Sync/Bulk Read: one combined unstuffed packet from ID 0xFE (running CRCs).
* A status packet leaves with the ID, baud and Status Return Level the servo had when the
  instruction arrived (an ID, Baud Rate or SRL write takes effect after the reply; the
  e-manual does not say; sim/README.md lists such choices).
* Commands through a Secondary ID are executed without reply and never reach the EEPROM.
* A packet with a bad CRC is never executed; a unicast one to a servo with SRL 2 gets a
  CRC Error (0x03) status.  Status packets (0x55) from other devices are ignored.
* Only servos whose Baud Rate equals the line baud hear anything.
* Return Delay Time and wire time are reported by :meth:`process_timed` (offsets from the end
  of the request) for transports that model time; :meth:`process` answers at once.
"""

from __future__ import annotations

import threading
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .clock import WallClock
from .faults import FaultInjector
from .protocol import (
    _WORD_TABLE,
    BROADCAST_ID,
    ERR_CRC,
    ERR_INSTRUCTION,
    INST_ACTION,
    INST_BULK_READ,
    INST_BULK_WRITE,
    INST_CLEAR,
    INST_FACTORY_RESET,
    INST_FAST_BULK_READ,
    INST_FAST_SYNC_READ,
    INST_PING,
    INST_READ,
    INST_REBOOT,
    INST_REG_WRITE,
    INST_SYNC_READ,
    INST_SYNC_WRITE,
    INST_WRITE,
    MAX_ID,
    CorruptPacket,
    Packet,
    PacketParser,
    build_fast_status,
    build_status,
    build_status_fast,
    build_status_u32,
    u32_status_prefix,
)
from .servo import VirtualServo
from .table import _EPOCH, _S32

__all__ = ["ServoSpec", "SimulatedBus", "DEFAULT_BUS_TOML"]

DEFAULT_BUS_TOML = Path(__file__).resolve().parent.parent / "config" / "sim_bus.toml"
_CLEAR_KEY = b"\x01\x44\x58\x4c\x22"
_GOAL4 = b"\x74\x00\x04\x00"  # Sync Write parameters: address 116 (Goal Position), 4 bytes


@dataclass
class ServoSpec:
    """Description of one servo on the simulated bus.

    ``position_ticks`` is the Present Position at power-on (Homing Offset 0); ``baud`` in bit/s
    must be one of the model's Baud Rate values; ``items`` sets initial control-table values by
    name (written directly, e.g. ``{"Operating Mode": 4}``); ``name`` is a label only.
    """

    id: int
    model: str = "XM430-W350"
    position_ticks: float = 2048
    baud: int = 1_000_000
    name: str = ""
    items: dict = field(default_factory=dict)


def _write_goals(prm: bytes, by_id: dict, now: float) -> None:
    """The Sync Write of Goal Position (4 bytes a servo, no ID shared), the streaming case: each servo's
    ``_write_goal_value`` (its checks and profile plan) straight from the packet's words."""
    unpack = _S32.unpack_from
    get = by_id.get
    for k in range(4, len(prm), 5):
        s = get(prm[k])
        if s is not None:
            s._write_goal_value(unpack(prm, k + 1)[0], now)


class SimulatedBus:
    """A Protocol 2.0 bus of :class:`VirtualServo` objects.

    ``servos=None`` gives three XM430-W350 with IDs 1, 2, 3 at 2048 ticks and 1 Mbps;
    ``clock=None`` uses :class:`sim.clock.WallClock`.
    """

    def __init__(self, servos: list[ServoSpec] | None = None, clock=None) -> None:
        self.clock = clock if clock is not None else WallClock()
        if servos is None:
            servos = [ServoSpec(1), ServoSpec(2), ServoSpec(3)]
        seen = set()
        self._servos: list[VirtualServo] = []
        self.names: dict[int, str] = {}
        for spec in servos:
            if not isinstance(spec, ServoSpec):
                raise TypeError(f"servos must be ServoSpec objects, got {spec!r}")
            if spec.id in seen:
                raise ValueError(f"duplicate servo id {spec.id} on the simulated bus")
            seen.add(spec.id)
            self._servos.append(VirtualServo(spec.model, spec.id, spec.position_ticks, spec.baud,
                                             self.clock, spec.items))
            if spec.name:
                self.names[spec.id] = spec.name
        self.faults = FaultInjector(self)
        #: held by PtyServer while it processes a packet; hold it to inspect or change servos
        #: consistently while a server thread is running
        self.lock = threading.RLock()
        self._parser = PacketParser()
        self.stats = {"rx_packets": 0, "rx_corrupt": 0, "tx_packets": 0}
        #: (baud, epoch, time, listening servos, {id: servo} or None if an ID is shared)
        self._lcache = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_toml(cls, path=None, clock=None) -> SimulatedBus:
        """Build a bus from a TOML description (format: config/sim_bus.toml)."""
        path = Path(path) if path is not None else DEFAULT_BUS_TOML
        specs = cls.specs_from_toml(path)
        try:
            return cls(specs, clock=clock)
        except (ValueError, KeyError) as err:
            raise ValueError(f"{path}: {err}") from None

    @staticmethod
    def specs_from_toml(path) -> list[ServoSpec]:
        """The ServoSpec list a bus file describes (ValueError naming file, entry and key)."""
        path = Path(path)
        try:
            with path.open("rb") as f:
                doc = tomllib.load(f)
        except FileNotFoundError:
            raise FileNotFoundError(f"simulated bus file {str(path)!r} does not exist") from None
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"{path}: invalid TOML: {e}") from None
        default_baud = doc.get("bus", {}).get("baud", 1_000_000)
        entries = doc.get("servo")
        if not isinstance(entries, list) or not entries:
            raise ValueError(f"{path}: expected at least one [[servo]] table")
        specs = []
        allowed = {"id", "model", "position_ticks", "baud", "name", "items"}
        for k, e in enumerate(entries):
            unknown = set(e) - allowed
            if unknown:
                raise ValueError(f"{path}: [[servo]] #{k + 1}: unknown key(s) {sorted(unknown)}; "
                                 f"expected {sorted(allowed)}")
            if "id" not in e or not isinstance(e["id"], int) or not 0 <= e["id"] <= 252:
                raise ValueError(f"{path}: [[servo]] #{k + 1}: 'id' must be an integer 0..252, "
                                 f"got {e.get('id')!r}")
            specs.append(ServoSpec(id=e["id"], model=str(e.get("model", "XM430-W350")),
                                   position_ticks=e.get("position_ticks", 2048),
                                   baud=int(e.get("baud", default_baud)),
                                   name=str(e.get("name", "")), items=dict(e.get("items", {}))))
        return specs

    # ------------------------------------------------------------------ access
    @property
    def servos(self) -> list[VirtualServo]:
        return list(self._servos)

    @property
    def ids(self) -> list[int]:
        """Current IDs (an ID write on a servo changes them), ascending."""
        return sorted(s.id for s in self._servos)

    def servo(self, id: int) -> VirtualServo:
        """The servo that currently has ID ``id``."""
        for s in self._servos:
            if s.id == id:
                return s
        raise KeyError(f"no servo with id {id} on the simulated bus (ids: {self.ids})")

    def reset_rx(self) -> None:
        """Forget any partial packet (as after a long line idle)."""
        self._parser.reset()

    # ------------------------------------------------------------------ processing
    def process(self, data: bytes, baud: int) -> bytes:
        """Feed host->device bytes sent at ``baud``; return the device->host bytes."""
        now = self.clock.now()
        pkts = self._parser.feed(data, now)
        if not pkts:
            return b""
        faults = self.faults
        if len(pkts) == 1 and not faults._drop and not faults._corrupt:
            # the streaming hot path: one broadcast Sync Write or Sync Read, no faults pending
            pkt = pkts[0]
            inst = pkt[1]
            if pkt[0] == BROADCAST_ID and (inst == INST_SYNC_WRITE or inst == INST_SYNC_READ
                                           or inst == INST_FAST_SYNC_READ) and pkt.__class__ is Packet:
                self.stats["rx_packets"] += 1
                c = self._lcache
                if c is None or c[0] != baud or c[1] != _EPOCH[0] or now < c[2]:
                    c = self._listen_cache(baud, now)
                listening = c[3]
                for s in listening:
                    if now > s._t:
                        mem = s.mem
                        if mem[64] and (mem[98] or s._stalled):  # a timed event may be due
                            s.advance(now)
                        else:  # nothing can happen on its own: just the time (advance()
                            s._t = now  # would also trim past segments, an optimisation)
                    s._last_comm = now
                if inst == INST_SYNC_WRITE:
                    prm = pkt[2]
                    by_id = c[4]
                    if by_id is not None and prm[:4] == _GOAL4 and (len(prm) - 4) % 5 == 0:
                        # Goal Position, 4 bytes, no ID shared: the streaming case of _sync_write
                        _write_goals(prm, by_id, now)
                        return b""
                    self._sync_write(prm, listening, now, by_id)
                    return b""
                if inst == INST_FAST_SYNC_READ:             # gimbalctl's cycle: the indirect data block
                    replies: list = []
                    self._group_read(inst, pkt[2], listening, now, replies)
                    if not replies:
                        return b""
                    self.stats["tx_packets"] += 1
                    return replies[0][1]
                return self._sync_read_bytes(pkt[2], now, c[4], listening)
        out = self._run_packets(pkts, baud, now)
        if not out:
            return b""
        faults = self.faults
        if faults._drop or faults._corrupt:
            pkts = []
            for servo, pkt in out:
                pkt = faults.filter(_ids_of(servo, pkt), pkt)
                if pkt is not None:
                    pkts.append(pkt)
        else:
            pkts = [pkt for _, pkt in out]
        self.stats["tx_packets"] += len(pkts)
        return pkts[0] if len(pkts) == 1 else b"".join(pkts)

    def process_timed(self, data: bytes, baud: int) -> list[tuple[float, bytes]]:
        """Like :meth:`process`, but each reply comes with its start time in seconds after
        the end of the request: Return Delay Time, then one servo after the other on the wire."""
        out = self._run(data, baud)
        if not out:
            return []
        timed = []
        cursor = 0.0
        byte_s = 10.0 / baud
        for k, (servo, pkt) in enumerate(out):
            if isinstance(servo, tuple):
                rdt = servo[0].return_delay_s
            else:
                rdt = servo.return_delay_s if servo is not None else 0.0
            start = rdt if k == 0 else cursor + rdt
            pkt = self.faults.filter(_ids_of(servo, pkt), pkt)
            cursor = start + len(pkt) * byte_s if pkt is not None else start
            if pkt is not None:
                self.stats["tx_packets"] += 1
                timed.append((start, pkt))
        return timed

    def _run(self, data: bytes, baud: int) -> list:
        now = self.clock.now()
        return self._run_packets(self._parser.feed(data, now), baud, now)

    def _run_packets(self, pkts, baud: int, now: float) -> list:
        out: list = []
        for pkt in pkts:
            if pkt.__class__ is CorruptPacket:
                self.stats["rx_corrupt"] += 1
                self._on_corrupt(pkt, baud, out)
            else:
                self.stats["rx_packets"] += 1
                self._dispatch(pkt, baud, now, out)
        return out

    def _listen_cache(self, baud: int, now: float):
        """Listening servos and the ID map, cached while no servo's ID, Baud Rate or boot
        silence can have changed (servo._EPOCH) and no disconnect/reconnect happened; not
        cached while a servo is still silent after a reboot."""
        listening = self._listening(baud, now)
        by_id = {s.mem[7]: s for s in listening}
        c = (baud, _EPOCH[0], now, listening, by_id if len(by_id) == len(listening) else None)
        silent = any(now < s.silent_until for s in self._servos)
        self._lcache = None if silent else c
        return c

    def _listening(self, baud: int, now: float):
        disc = self.faults._disconnected
        return [s for s in self._servos
                if s.spec.baud_rates[s.mem[8]] == baud and now >= s.silent_until
                and (not disc or s not in disc)]

    def _on_corrupt(self, pkt: CorruptPacket, baud: int, out: list) -> None:
        if pkt.id > MAX_ID:
            return
        for s in self._listening(baud, self.clock.now()):
            if s.id == pkt.id and s.srl >= 2:
                out.append((s, build_status(s.id, s.error_byte(ERR_CRC))))

    def _dispatch(self, pkt, baud: int, now: float, out: list) -> None:
        pid = pkt.id
        inst = pkt.instruction
        prm = pkt.params
        listening = self._listening(baud, now)
        if not listening:
            return
        if pid == BROADCAST_ID:
            for s in listening:
                s.advance(now)
                s._last_comm = now
            if inst == INST_SYNC_WRITE or inst == INST_SYNC_READ:  # the streaming hot path
                if inst == INST_SYNC_WRITE:
                    self._sync_write(prm, listening, now)
                else:
                    self._sync_read(prm, listening, now, out)
                return
            targets = listening
            shadows = []
        else:
            targets = [s for s in listening if s.id == pid]
            shadows = [s for s in listening if s.shadow_id == pid and s.id != pid]
            for s in targets:
                s.advance(now)
                s._last_comm = now
            for s in shadows:
                s.advance(now)
                s._last_comm = now
        bcast = pid == BROADCAST_ID

        if inst == INST_PING:
            if bcast:
                for s in sorted(listening, key=lambda x: x.id):
                    out.append((s, _ping_reply(s)))
            else:
                for s in targets:
                    out.append((s, _ping_reply(s)))
            return
        if inst == INST_SYNC_WRITE or inst == INST_BULK_WRITE:
            if bcast:
                self._group_write(inst, prm, listening, now)
            return
        if inst in (INST_SYNC_READ, INST_FAST_SYNC_READ, INST_BULK_READ, INST_FAST_BULK_READ):
            if bcast:
                self._group_read(inst, prm, listening, now, out)
            return

        for s, via_shadow in [(s, False) for s in targets] + [(s, True) for s in shadows]:
            sid = s.id
            srl = s.srl  # like ID and baud, a new Status Return Level applies after the reply
            quiet = via_shadow

            def answer(err, params=b"", level=2, s=s, sid=sid, srl=srl, quiet=quiet):
                if not bcast and not quiet and srl >= level:
                    out.append((s, build_status(sid, s.error_byte(err), params)))

            if inst == INST_READ:
                if bcast or len(prm) != 4:
                    if not bcast:
                        answer(ERR_INSTRUCTION, level=1)
                    continue
                err, data = s.read(prm[0] | (prm[1] << 8), prm[2] | (prm[3] << 8), now)
                answer(err, data, level=1)
            elif inst == INST_WRITE or inst == INST_REG_WRITE:
                if len(prm) < 3:
                    answer(ERR_INSTRUCTION)
                    continue
                addr = prm[0] | (prm[1] << 8)
                if inst == INST_WRITE:
                    err = s.write(addr, prm[2:], now, via_shadow)
                else:
                    err = s.reg_write(addr, prm[2:], now)
                answer(err)
            elif inst == INST_ACTION:
                answer(s.action(now))
            elif inst == INST_REBOOT:
                answer(0)
                s.reboot(now)
            elif inst == INST_FACTORY_RESET:
                option = prm[0] if len(prm) == 1 else None
                if option is None:
                    answer(ERR_INSTRUCTION)
                    continue
                if bcast and option == 0xFF:
                    continue
                if via_shadow:
                    continue
                if option not in (0xFF, 0x01, 0x02):
                    answer(4)
                    continue
                answer(0)
                s.factory_reset(option, now)
            elif inst == INST_CLEAR:
                if prm != _CLEAR_KEY:
                    answer(ERR_INSTRUCTION)
                    continue
                answer(s.clear_multi_turn(now))
            else:
                answer(ERR_INSTRUCTION)

    def _sync_write(self, prm: bytes, listening, now: float, by_id=None) -> None:
        """Sync Write to the (already advanced) listening servos; ``by_id`` maps ID -> servo
        when no ID is shared."""
        if len(prm) < 4:
            return
        addr = prm[0] | (prm[1] << 8)
        n = prm[2] | (prm[3] << 8)
        if n == 0 or (len(prm) - 4) % (n + 1):
            return
        if addr == 116 and n == 4 and by_id is not None:  # Goal Position, the streaming case
            _write_goals(prm, by_id, now)
            return
        goal_fast = addr == 116 and n == 4
        for k in range(4, len(prm), n + 1):
            dev_id = prm[k]
            for s in listening:
                if s.mem[7] == dev_id:
                    if goal_fast:  # already advanced to now above
                        s._write_goal_position(prm[k + 1:k + 5], now)
                    else:
                        s.write(addr, prm[k + 1:k + 1 + n], now)

    def _sync_read_bytes(self, prm: bytes, now: float, by_id, listening) -> bytes:
        """Sync Read reply bytes (one status packet per listed servo that answers), for the
        hot path of :meth:`process` (no faults pending)."""
        if len(prm) < 5:
            return b""
        addr = prm[0] | (prm[1] << 8)
        n = prm[2] | (prm[3] << 8)
        out = []
        if addr == 132 and n == 4 and by_id is not None:
            # Present Position (always readable, servos already advanced): evaluated here from
            # the motion segments, packet from a cached header CRC
            get = by_id.get
            w = _WORD_TABLE
            for dev_id in prm[4:]:
                s = get(dev_id)
                if s is None:
                    continue
                mem = s.mem
                if not mem[68]:
                    continue
                pi = s._present_position_int(now)      # (the value also goes into the table)
                err = 0x80 if mem[70] else 0
                u = pi & 0xFFFFFFFF
                if (u & 0xFF00) == 0xFF00 and ((u & 0xFFFFFF) == 0xFDFFFF or (u >> 8) == 0xFDFFFF):  # stuffing
                    out.append(build_status_u32(dev_id, err, pi))
                    continue
                # = build_status_u32, with the header CRC state cached on the servo
                pc = s._sr_prefix
                if pc[0] != dev_id or pc[1] != err:
                    pc = s._sr_prefix = u32_status_prefix(dev_id, err)
                st = w[w[pc[3] ^ (u & 0xFFFF)] ^ (u >> 16)]
                out.append(pc[2] + u.to_bytes(4, "little") + st.to_bytes(2, "big"))
        else:
            pairs: list = []
            self._sync_read(prm, listening, now, pairs)
            out = [r[1] for r in pairs]
        self.stats["tx_packets"] += len(out)
        return b"".join(out)

    def _sync_read(self, prm: bytes, listening, now: float, out: list) -> None:
        if len(prm) < 5:
            return
        addr = prm[0] | (prm[1] << 8)
        n = prm[2] | (prm[3] << 8)
        position_only = addr == 132 and n == 4
        for dev_id in prm[4:]:
            for s in listening:
                if s.mem[7] == dev_id and s.mem[68]:
                    if position_only:  # Present Position: always readable, already advanced
                        out.append((s, build_status_u32(dev_id, 0x80 if s.mem[70] else 0,
                                                        s._present_position_int(now))))
                        continue
                    err, data = s.read(addr, n, now)
                    hes = s.mem[70]
                    out.append((s, build_status_fast(dev_id, (err | 0x80) if hes else err, data)))

    def _group_write(self, inst: int, prm: bytes, listening, now: float) -> None:
        by_id: dict[int, list] = {}
        for s in listening:
            by_id.setdefault(s.id, []).append(s)
        if inst == INST_SYNC_WRITE:
            if len(prm) < 4:
                return
            addr = prm[0] | (prm[1] << 8)
            n = prm[2] | (prm[3] << 8)
            body = prm[4:]
            if n == 0 or len(body) % (n + 1):
                return
            for k in range(0, len(body), n + 1):
                for s in by_id.get(body[k], ()):
                    s.write(addr, body[k + 1:k + 1 + n], now)
        else:
            blocks = []
            k = 0
            while k < len(prm):
                if k + 5 > len(prm):
                    return
                n = prm[k + 3] | (prm[k + 4] << 8)
                if k + 5 + n > len(prm):
                    return
                blocks.append((prm[k], prm[k + 1] | (prm[k + 2] << 8), prm[k + 5:k + 5 + n]))
                k += 5 + n
            for dev_id, addr, data in blocks:
                for s in by_id.get(dev_id, ()):
                    s.write(addr, data, now)

    def _group_read(self, inst: int, prm: bytes, listening, now: float, out: list) -> None:
        by_id: dict[int, list] = {}
        for s in listening:
            by_id.setdefault(s.id, []).append(s)
        requests = []  # (id, addr, length)
        if inst in (INST_SYNC_READ, INST_FAST_SYNC_READ):
            if len(prm) < 5:
                return
            addr = prm[0] | (prm[1] << 8)
            n = prm[2] | (prm[3] << 8)
            requests = [(i, addr, n) for i in prm[4:]]
        else:
            if not prm or len(prm) % 5:
                return
            for k in range(0, len(prm), 5):
                requests.append((prm[k], prm[k + 1] | (prm[k + 2] << 8), prm[k + 3] | (prm[k + 4] << 8)))
            ids = [r[0] for r in requests]
            if len(set(ids)) != len(ids):
                return  # the same ID twice is not allowed: ignore the packet
        fast = inst in (INST_FAST_SYNC_READ, INST_FAST_BULK_READ)
        entries = []
        members = []
        for dev_id, addr, n in requests:
            for s in by_id.get(dev_id, ()):
                if s.srl < 1:
                    continue
                err, data = s.read(addr, n, now)
                if fast:
                    if len(data) != n:
                        data = bytes(n)
                    entries.append((s.error_byte(err), dev_id, data))
                    members.append(s)
                else:
                    out.append((s, build_status(dev_id, s.error_byte(err), data)))
        if fast and entries:
            out.append((tuple(members), build_fast_status(entries)))


def _ping_reply(s: VirtualServo) -> bytes:
    mn = s.model_number
    return build_status(s.id, s.error_byte(0), bytes((mn & 0xFF, mn >> 8, s.spec.firmware_version)))


def _ids_of(servo, pkt: bytes):
    if isinstance(servo, tuple):
        return tuple(s.id for s in servo)
    return (pkt[4],)
