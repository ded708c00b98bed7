"""A virtual DYNAMIXEL X-series servo: control-table semantics and profile motion on a clock.

State is advanced lazily, whenever the bus hands the servo a packet or a test calls
:meth:`VirtualServo.read_item`: the motion (:class:`sim.motion.MotionMixin`) is an analytic function of
time, so results do not depend on how often the servo is polled. Positions are ticks (4096 a turn). The
firmware rules modelled (EEPROM lock, error numbers, atomic writes, operating and drive modes, Homing
Offset and rebasing, profiles and Velocity Override, Hardware Error Status and Shutdown, Bus Watchdog,
Reg Write / Action, Reboot, Factory Reset, Clear, indirect addressing) are listed in sim/README.md, from
the ROBOTIS e-manual (X-series control table, Protocol 2.0).
"""

from __future__ import annotations

import math

from .models import Item, ModelSpec, load_model
from .motion import MotionMixin, plan_segments, profile_time_s
from .protocol import (
    ALERT_BIT,
    ERR_ACCESS,
    ERR_DATA_LENGTH,
    ERR_DATA_LIMIT,
    ERR_DATA_RANGE,
    ERR_INSTRUCTION,
    ERR_RESULT_FAIL,
)
from .stream import StreamMixin
from .table import *  # noqa: F403 - the control-table layout: addresses A_*, units, packers (table.__all__)

__all__ = ["VirtualServo", "VEL_UNIT_TICKS_S", "ACC_UNIT_TICKS_S2", "HW_ERROR_BITS", "profile_time_s",
           "plan_segments"]



#: Default cap of a servo's goal and rejected-goal histories (VirtualServo.history_limit).
DEFAULT_HISTORY_LIMIT = 50_000


class VirtualServo(StreamMixin, MotionMixin):
    """One simulated X-series servo with its control table.

    Public: ``id``, ``model``, ``spec``, ``read_item(name_or_addr)``, ``write_item(name, value)``
    (direct, bypasses protocol checks), ``goal_history`` [(time_s, goal_ticks)],
    ``rejected_goals`` [(time_s, goal_ticks, error_code)], ``stall_overload_s``,
    ``boot_time_s`` (silence after Reboot / Factory Reset, default 0).
    """

    def __init__(self, model: str = "XM430-W350", id: int = 1, position_ticks: float = 2048,
                 baud: int = 1_000_000, clock=None, items: dict | None = None) -> None:
        if clock is None:
            from .clock import WallClock
            clock = WallClock()
        self.spec: ModelSpec = load_model(model)
        self.clock = clock
        if not 0 <= int(id) <= 252:
            raise ValueError(f"servo id must be 0..252, got {id!r}")
        t = clock.now()
        self.mem = bytearray(self.spec.table_size)
        self._indirect_plans: dict[tuple, tuple[list[int], list[int], bool]] = {}
        self._reset_eeprom(keep=())
        self.mem[A_ID] = int(id)
        self.mem[A_BAUD] = self.spec.baud_value(baud)
        self._turn = 0
        self._segs = [(t, float(position_ticks), 0.0, 0.0)]
        self._prof_end = t
        self._prof_type = 0
        self._t = t
        self._hot = (-1,)  # see _hot_params
        self._sr_prefix = (-1, -1, b"", 0)  # the bus's Present Position reply header cache
        self.goal_history: list[tuple[float, int]] = []
        self.rejected_goals: list[tuple[float, int, int]] = []
        #: caps both histories (the oldest tenth is dropped when exceeded): memory stays bounded over
        #: long runs (50 000 goals: over 8 minutes at 100 Hz); None keeps every entry
        self.history_limit: int | None = DEFAULT_HISTORY_LIMIT
        self.stall_overload_s = 2.0
        self.boot_time_s = 0.0
        self.silent_until = -INF
        self._stalled = False
        self._stall_since = None
        self._registered = None
        self._boot(t, rebase=False)
        for name, value in (items or {}).items():
            self.write_item(name, value)
        _EPOCH[0] += 1

    # ------------------------------------------------------------------ basics
    @property
    def id(self) -> int:
        return self.mem[A_ID]

    @property
    def model(self) -> str:
        return self.spec.name

    @property
    def model_number(self) -> int:
        return self.spec.model_number

    @property
    def baud(self) -> int:
        """Current line speed in bit/s (from the Baud Rate item)."""
        return self.spec.baud_rates[self.mem[A_BAUD]]

    @property
    def srl(self) -> int:
        return self.mem[A_SRL]

    @property
    def return_delay_s(self) -> float:
        return self.mem[A_RDT] * 2e-6

    @property
    def shadow_id(self) -> int:
        return self.mem[A_SHADOW]

    @property
    def stalled(self) -> bool:
        return self._stalled

    def error_byte(self, err: int) -> int:
        """Status error byte: error number, plus the alert bit while Hardware Error Status != 0."""
        return err | ALERT_BIT if self.mem[A_HES] else err

    def __repr__(self) -> str:
        return f"VirtualServo(id={self.id}, model={self.model!r})"

    def _u32(self, addr: int) -> int:
        return _S32.unpack_from(self.mem, addr)[0]

    def _put_item(self, it: Item, value: int) -> None:
        self.mem[it.addr:it.addr + it.size] = it.encode(value)
        _EPOCH[0] += 1

    def _get(self, addr: int) -> int:
        return self.spec.by_addr[addr].decode(self.mem[addr:addr + self.spec.by_addr[addr].size])

    def _has(self, addr: int) -> bool:
        return addr in self.spec.by_addr

    def _reset_eeprom(self, keep=()) -> None:
        saved = {a: bytes(self.mem[a:a + 1]) for a in keep}
        for it in self.spec.items:
            if it.eeprom:
                self._put_item(it, it.default)
        for a, b in saved.items():
            self.mem[a:a + 1] = b

    def _reset_ram(self) -> None:
        for it in self.spec.items:
            if not it.eeprom:
                self._put_item(it, it.default)
        self._put_item(self.spec.by_addr[A_GPWM], self._get(A_PWMLIM))
        if self._has(A_GCUR):
            self._put_item(self.spec.by_addr[A_GCUR], self._get(A_CURLIM))

    def _boot(self, t: float, rebase: bool = True) -> None:
        p, _ = self._eval(t)
        phys = self._phys_from_present(p)
        self._reset_ram()
        self._boot_t = t
        self._last_comm = t
        self._registered = None
        self._stall_since = None
        self._hold(t, p)
        if rebase:
            self._rebase(t, phys)
        _S32.pack_into(self.mem, A_GPOS, int(math.floor(self._eval(t)[0] + 0.5)))
        if self.mem[A_STARTUP] & 0x01:
            self._torque_on(t)

    # ------------------------------------------------------------------ coordinates
    def _dir(self) -> int:
        return -1 if self.mem[A_DRIVE] & 0x01 else 1

    def _phys_from_present(self, p: float) -> float:
        return self._dir() * (p - self._u32(A_HOMING) + self._turn)

    def _present_from_phys(self, phys: float) -> float:
        return self._dir() * phys - self._turn + self._u32(A_HOMING)

    def _rebase(self, t: float, phys: float | None = None) -> None:
        """Present Position := (raw mod 4096) + Homing Offset (motion is held)."""
        if phys is None:
            phys = self._phys_from_present(self._eval(t)[0])
        raw = self._dir() * phys
        self._turn = int(math.floor(round(raw, 6) / 4096.0)) * 4096
        self._hold(t, self._present_from_phys(phys))

    def _position_mode(self) -> bool:
        return self.mem[A_MODE] in (3, 4, 5)

    def _vel_limit_units(self) -> int:
        vl = self._u32(A_VELLIM)
        return vl if vl > 0 else self.spec.max_speed_units

    def _torque_on(self, t: float) -> None:
        self.mem[A_TORQUE] = 1
        self._last_comm = t
        if self.mem[A_MODE] == 3:
            self._rebase(t)
        p = self._eval(t)[0]
        self._hold(t, p)
        _S32.pack_into(self.mem, A_GPOS, int(math.floor(p + 0.5)))
        if self.mem[A_MODE] == 1 and self._u32(A_GVEL) != 0:
            self._start_velocity_profile(t)

    def _torque_off(self, t: float) -> None:
        self.mem[A_TORQUE] = 0
        self._freeze(t)
        self._stall_since = None

    def _raise_hw(self, bits: int, t: float) -> None:
        self.mem[A_HES] |= bits
        if self.mem[A_HES] & self.mem[A_SHUTDOWN] and self.mem[A_TORQUE]:
            self._torque_off(t)

    def _shutdown_latched(self) -> bool:
        return bool(self.mem[A_HES] & self.mem[A_SHUTDOWN])

    def note_comm(self, t: float) -> None:
        """An instruction packet for this servo arrived (feeds the Bus Watchdog)."""
        self._last_comm = t

    def _refresh(self, t: float, lo: int = DYN_LO, hi: int = DYN_HI) -> None:
        """Write the computed items overlapping [lo, hi) into the table."""
        mem = self.mem
        p, v = self._eval(t)
        pi = int(math.floor(p + 0.5))
        if lo >= A_PPOS and hi <= A_VTRAJ:  # Present Position only: the streaming hot path
            _S32.pack_into(mem, A_PPOS, pi)
            return
        vi = int(math.floor(v / VEL_UNIT_TICKS_S + 0.5))
        _S32.pack_into(mem, A_PPOS, pi)
        _S32.pack_into(mem, A_PTRAJ, pi)
        _S32.pack_into(mem, A_PVELO, vi)
        _S32.pack_into(mem, A_VTRAJ, vi)
        if lo >= A_PVELO:
            return
        ongoing = t < self._prof_end
        torque = mem[A_TORQUE]
        posmode = mem[A_MODE] in (3, 4, 5)
        goal = _S32.unpack_from(mem, A_GPOS)[0]
        err = abs(goal - pi)
        straining = bool(self._stalled and torque and (
            (posmode and err > IN_POSITION_TICKS) or (mem[A_MODE] == 1 and self._u32(A_GVEL) != 0)))
        moving = ongoing or abs(vi) > self._u32(A_MOVTHR) or straining
        mem[A_MOVING] = 1 if moving else 0
        status = 0
        if posmode and torque and err <= IN_POSITION_TICKS and not ongoing:
            status |= 0x01
        if ongoing:
            status |= 0x02
        if straining and posmode:
            status |= 0x08
        status |= (self._prof_type & 0x3) << 4
        mem[A_MSTATUS] = status
        _U16.pack_into(mem, A_TICK, int((t - self._boot_t) * 1000.0 + 1e-6) % 32768)
        if straining:
            load = self._get(A_CURLIM) if self._has(A_CURLIM) else 1000
            _S16.pack_into(mem, A_PCUR, load)
            _S16.pack_into(mem, A_PPWM, self._get(A_PWMLIM))
        else:
            _S16.pack_into(mem, A_PCUR, 0)
            _S16.pack_into(mem, A_PPWM, 0)

    # ------------------------------------------------------------------ protocol access
    def read(self, addr: int, length: int, now: float | None = None):
        """Protocol Read: returns ``(error_number, data)``; data is empty on error."""
        spec = self.spec
        if now is None:
            now = self.clock.now()
        self.advance(now)
        end = addr + length
        if length <= 0:
            return ERR_DATA_LENGTH, b""
        if addr >= spec.table_size or end > spec.table_size or spec.owner[addr] is None:
            return ERR_ACCESS, b""
        if addr < DYN_HI and end > DYN_LO:
            self._refresh(now, addr, end)
        data = bytes(self.mem[addr:end])
        if (addr < 252 and end > 224) or end > 634:
            data = self._indirect_read(addr, data, now)
        return 0, data

    def _present_position_bytes(self, t: float) -> bytes:
        """Present Position (132, 4 bytes) at ``t``, also stored in the table."""
        return _S32.pack(self._present_position_int(t))

    def _indirect_read(self, addr: int, data: bytes, now: float) -> bytes:
        """A read overlapping Indirect Data: each byte from the address its slot maps (the mapping kept per
        slot table: the streaming hot path)."""
        mem = self.mem
        key = (addr, len(data), bytes(mem[168:224]), bytes(mem[578:634]))
        plan = self._indirect_plans.get(key)
        if plan is None:
            plan = ([], [], False)
            for i in range(len(data)):
                a = addr + i
                if not (224 <= a < 252 or 634 <= a < 662):
                    continue
                target = _U16.unpack_from(mem, 168 + 2 * (a - 224) if a < 252 else 578 + 2 * (a - 634))[0]
                plan = (plan[0], plan[1], plan[2] or DYN_LO <= target < DYN_HI)
                if 0 <= target < len(mem) and not (224 <= target < 252 or 634 <= target < 662):
                    plan[0].append(i)
                    plan[1].append(target)
            if len(self._indirect_plans) >= 32:
                self._indirect_plans.clear()
            self._indirect_plans[key] = plan
        if plan[2]:
            self._refresh(now)
        out = bytearray(data)
        for i, target in zip(plan[0], plan[1]):
            out[i] = mem[target]
        return bytes(out)

    def _indirect_write(self, addr: int, data: bytes, now: float, via_shadow: bool) -> int:
        """A write inside one Indirect Data block goes to the mapped target bytes: consecutive
        targets form runs, each run must cover whole items (same checks as a direct write);
        all runs are checked before any is applied."""
        runs: list[list] = []
        for i, b in enumerate(data):
            a = addr + i
            slot = 168 + 2 * (a - 224) if a < 252 else 578 + 2 * (a - 634)
            target = _U16.unpack_from(self.mem, slot)[0]
            if 224 <= target < 252 or 634 <= target < 662:
                return ERR_ACCESS
            if runs and runs[-1][0] + len(runs[-1][1]) == target:
                runs[-1][1].append(b)
            else:
                runs.append([target, bytearray((b,))])
        checked = []
        for target, run in runs:
            err, vals = self.check_write(target, bytes(run), via_shadow)
            if err:
                return err
            checked.append(vals)
        self.mem[addr:addr + len(data)] = data
        for vals in checked:
            self._apply(vals, now)
        return 0

    def check_write(self, addr: int, data: bytes, via_shadow: bool = False):
        """Validate a write without applying it: ``(error_number, [(item, value), ...])``."""
        spec = self.spec
        n = len(data)
        if n == 0:
            return ERR_DATA_LENGTH, None
        end = addr + n
        if addr < 0 or end > spec.table_size:
            return ERR_ACCESS, None
        owner = spec.owner
        first = owner[addr]
        if first is None:
            return ERR_ACCESS, None
        if first.addr != addr:
            return ERR_DATA_LENGTH, None
        last = owner[end - 1]
        if last is not None and last.addr + last.size != end:
            return ERR_DATA_LENGTH, None
        vals = []
        a = addr
        while a < end:
            it = owner[a]
            if it is None:
                a += 1
                continue
            o = a - addr
            vals.append((it, it.decode(data[o:o + it.size])))
            a += it.size
        mem = self.mem
        torque = mem[A_TORQUE]
        for it, _ in vals:
            if not it.writable or (it.eeprom and (torque or via_shadow)):
                return ERR_ACCESS, None
        new = {it.addr: v for it, v in vals}
        bw_tripped = mem[A_BW] == 0xFF and A_BW not in new
        for it, v in vals:
            if v < it.min or v > it.max:
                return ERR_DATA_RANGE, None
            ad = it.addr
            if ad == A_MODE and v not in spec.operating_modes:
                return ERR_DATA_RANGE, None
            if ad == A_DRIVE and v & ~0x0D:
                return ERR_DATA_RANGE, None
            if bw_tripped and ad in GOAL_ADDRS:
                return ERR_DATA_RANGE, None

        def cur(ad):
            return new[ad] if ad in new else self._get(ad)

        for it, v in vals:
            ad = it.addr
            if ad == A_GPOS and cur(A_MODE) == 3:
                if not cur(A_MINPOS) <= v <= cur(A_MAXPOS):
                    return ERR_DATA_LIMIT, None
            elif ad == A_GVEL and abs(v) > cur(A_VELLIM):
                return ERR_DATA_LIMIT, None
            elif ad == A_GCUR and abs(v) > cur(A_CURLIM):
                return ERR_DATA_LIMIT, None
            elif ad == A_GPWM and abs(v) > cur(A_PWMLIM):
                return ERR_DATA_LIMIT, None
            elif ad == A_TORQUE and v == 1 and self._shutdown_latched():
                return ERR_RESULT_FAIL, None
        return 0, vals

    def write(self, addr: int, data: bytes, now: float | None = None, via_shadow: bool = False) -> int:
        """Protocol Write: validate, then apply atomically; returns the error number (0 = ok)."""
        if now is None:
            now = self.clock.now()
        self.advance(now)
        data = bytes(data)
        if addr == A_GPOS and len(data) == 4:
            return self._write_goal_position(data, now)
        end = addr + len(data)
        if (224 <= addr and end <= 252) or (634 <= addr and end <= 662):
            return self._indirect_write(addr, data, now, via_shadow)
        err, vals = self.check_write(addr, data, via_shadow)
        if err:
            if addr <= A_GPOS and addr + len(data) >= A_GPOS + 4:
                o = A_GPOS - addr
                self.rejected_goals.append((now, _S32.unpack(data[o:o + 4])[0], err))
                if self.history_limit is not None and len(self.rejected_goals) > self.history_limit:
                    del self.rejected_goals[:max(1, len(self.rejected_goals) // 10)]
            return err
        self._apply(vals, now)
        return 0

    def _write_goal_position(self, data: bytes, t: float) -> int:
        """Fast path of :meth:`write` for a lone 4-byte Goal Position (the streaming case)."""
        return self._write_goal_value(_S32.unpack(data)[0], t)

    def _apply(self, vals, t: float) -> None:
        mem = self.mem
        p_before = self._eval(t)[0]
        phys = self._phys_from_present(p_before)
        old_mode, old_torque, old_drive = mem[A_MODE], mem[A_TORQUE], mem[A_DRIVE]
        old_homing = self._u32(A_HOMING)
        for it, v in vals:
            self._put_item(it, v)
        addrs = [it.addr for it, _ in vals]
        wrote = set(addrs)
        if (mem[A_DRIVE] & 1) != (old_drive & 1) or self._u32(A_HOMING) != old_homing:
            if old_torque:  # cannot happen through the protocol (EEPROM lock)
                self._freeze(t)
            self._hold(t, self._present_from_phys(phys))
        if A_MODE in wrote and mem[A_MODE] != old_mode:
            _S32.pack_into(mem, A_PVEL, 0)
            _S32.pack_into(mem, A_PACC, 0)
            _EPOCH[0] += 1
            self._put_item(self.spec.by_addr[A_GPWM], self._get(A_PWMLIM))
            if self._has(A_GCUR):
                self._put_item(self.spec.by_addr[A_GCUR], self._get(A_CURLIM))
            if mem[A_MODE] in (3, 4):
                self._rebase(t)
        if A_BW in wrote:
            self._last_comm = t
        if A_TORQUE in wrote:
            if mem[A_TORQUE] and not old_torque:
                mem[A_TORQUE] = 0
                self._torque_on(t)
            elif not mem[A_TORQUE] and old_torque:
                mem[A_TORQUE] = 1
                self._torque_off(t)
        if A_GPOS in wrote:
            goal = _S32.unpack_from(mem, A_GPOS)[0]
            self.goal_history.append((t, goal))
            if self.history_limit is not None and len(self.goal_history) > self.history_limit:
                del self.goal_history[:max(1, len(self.goal_history) // 10)]
            if not mem[A_TORQUE] and mem[A_DRIVE] & 0x08 and not self._shutdown_latched():
                self._torque_on(t)
                _S32.pack_into(mem, A_GPOS, goal)
            if mem[A_TORQUE] and self._position_mode():
                self._start_position_profile(t, goal)
        if A_GVEL in wrote and mem[A_TORQUE] and mem[A_MODE] == 1:
            self._start_velocity_profile(t)

    def reg_write(self, addr: int, data: bytes, now: float | None = None) -> int:
        """Reg Write: validate now, store for Action; sets Registered Instruction (69)."""
        if now is None:
            now = self.clock.now()
        self.advance(now)
        err, _ = self.check_write(addr, bytes(data))
        if err:
            return err
        self._registered = (addr, bytes(data))
        self.mem[A_REG] = 1
        return 0

    def action(self, now: float | None = None) -> int:
        """Action: execute the registered write (Instruction Error if none)."""
        if now is None:
            now = self.clock.now()
        if self._registered is None:
            return ERR_INSTRUCTION
        addr, data = self._registered
        self._registered = None
        self.mem[A_REG] = 0
        return self.write(addr, data, now)

    def reboot(self, now: float | None = None) -> None:
        """Reboot: RAM to defaults, torque off, errors cleared, position rebased, tick from 0."""
        if now is None:
            now = self.clock.now()
        self.advance(now)
        self._freeze(now)
        self._boot(now)
        self.silent_until = now + self.boot_time_s
        _EPOCH[0] += 1

    def factory_reset(self, option: int, now: float | None = None) -> int:
        """Factory Reset (0xFF all, 0x01 all but ID, 0x02 all but ID and baud), then reboot."""
        if option not in (0xFF, 0x01, 0x02):
            return ERR_DATA_RANGE
        if now is None:
            now = self.clock.now()
        self.advance(now)
        p = self._eval(now)[0]
        phys = self._phys_from_present(p)
        keep = {0xFF: (), 0x01: (A_ID,), 0x02: (A_ID, A_BAUD)}[option]
        self._reset_eeprom(keep)
        self._turn = 0
        self._hold(now, self._present_from_phys(phys))
        self.reboot(now)
        return 0

    def clear_multi_turn(self, now: float | None = None) -> int:
        """Clear (0x10): Present Position back into one turn; Result Fail while moving."""
        if now is None:
            now = self.clock.now()
        self.advance(now)
        self._refresh(now)
        if self.mem[A_MOVING]:
            return ERR_RESULT_FAIL
        self._rebase(now)
        if self.mem[A_TORQUE]:
            _S32.pack_into(self.mem, A_GPOS, int(math.floor(self._eval(now)[0] + 0.5)))
        return 0

    # ------------------------------------------------------------------ test / fault API
    def read_item(self, name_or_addr) -> int:
        """Decoded value of one item (signed where signed), at ``clock.now()``."""
        it = self.spec.item(name_or_addr)
        err, data = self.read(it.addr, it.size)
        if err:
            raise KeyError(f"{self.model} id {self.id}: cannot read {it.name!r} (error {err})")
        return it.decode(data)

    def write_item(self, name, value: int) -> None:
        """Set an item directly, bypassing access/range/limit checks (test setup).

        Side effects still apply (torque, mode, goal -> motion).  Special cases:
        "Present Position" teleports the shaft; "Hardware Error Status" raises those bits
        (with shutdown); "Present Temperature" / "Present Input Voltage" set the sensor value and
        raise Overheating / Input Voltage when outside the limits.
        """
        it = self.spec.item(name)
        t = self.clock.now()
        self.advance(t)
        v = int(value)
        if it.addr == A_PPOS:
            self._hold(t, float(v))
            if self.mem[A_TORQUE]:
                _S32.pack_into(self.mem, A_GPOS, v)
            return
        if it.addr == A_HES:
            self._raise_hw(v & 0xFF, t)
            return
        if it.addr == A_PTEMP:
            self.mem[A_PTEMP] = v & 0xFF
            if v > self.mem[A_TEMPLIM]:
                self._raise_hw(HW_ERROR_BITS["overheating"], t)
            return
        if it.addr == A_PVOLT:
            _U16.pack_into(self.mem, A_PVOLT, v & 0xFFFF)
            if not self._get(A_MINV) <= v <= self._get(A_MAXV):
                self._raise_hw(HW_ERROR_BITS["input_voltage"], t)
            return
        if not it.writable:
            self._put_item(it, v)
            return
        self._apply([(it, v)], t)

    def hardware_error(self, kind: str, now: float | None = None) -> None:
        """Raise a hardware error now: kind in HW_ERROR_BITS (shutdown if in the mask)."""
        try:
            bits = HW_ERROR_BITS[kind]
        except KeyError:
            raise ValueError(f"hardware error kind must be one of {sorted(HW_ERROR_BITS)}, got {kind!r}") from None
        if now is None:
            now = self.clock.now()
        self.advance(now)
        if kind == "overheating":
            self.mem[A_PTEMP] = min(255, self.mem[A_TEMPLIM] + 5)
        self._raise_hw(bits, now)

    def set_stalled(self, stalled: bool, now: float | None = None) -> None:
        """Block (or free) the shaft: a blocked axis does not move; trying to move for
        ``stall_overload_s`` raises Overload."""
        if now is None:
            now = self.clock.now()
        self.advance(now)
        stalled = bool(stalled)
        if stalled == self._stalled:
            return
        if stalled:
            self._freeze(now)
            self._stalled = True
            if self.mem[A_TORQUE]:
                if self._position_mode():
                    goal = _S32.unpack_from(self.mem, A_GPOS)[0]
                    if abs(goal - self._eval(now)[0]) > IN_POSITION_TICKS:
                        self._stall_since = now
                elif self.mem[A_MODE] == 1 and self._u32(A_GVEL) != 0:
                    self._stall_since = now
        else:
            self._stalled = False
            self._stall_since = None
            if self.mem[A_TORQUE]:
                if self._position_mode():
                    self._start_position_profile(now, _S32.unpack_from(self.mem, A_GPOS)[0])
                elif self.mem[A_MODE] == 1:
                    self._start_velocity_profile(now)
