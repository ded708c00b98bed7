"""The servo model's streaming hot paths: a lone Goal Position write (what every Sync Write of goals does)
and the velocity-based profile it starts, and the Present Position a Sync Read answers.

Same checks, effects and floating-point arithmetic (operation for operation) as the general paths of
:class:`sim.servo.VirtualServo` and :func:`sim.motion.plan_segments`; only fewer interpreter steps: the
range a goal must be in and the profile limits kept per table epoch, the velocity-based profile planned
by :func:`sim.motion.plan_fast` (the general path plans with it too), other profiles by the general
path. Tests compare both paths step by step (tests/test_sim_fastpath.py).
"""

from __future__ import annotations

from math import floor

from .motion import plan_fast
from .protocol import ERR_DATA_LIMIT, ERR_DATA_RANGE
from .table import (
    _EPOCH,
    _S32,
    _S32X2,
    A_DRIVE,
    A_MAXPOS,
    A_PACC,
    A_VELLIM,
    ACC_UNIT_TICKS_S2,
    VEL_UNIT_TICKS_S,
)

__all__ = ["StreamMixin"]

_pack_s32 = _S32.pack_into


class StreamMixin:
    """The goal write of the streaming case, mixed into :class:`sim.servo.VirtualServo`."""

    def _hot_params(self):
        """``(epoch, lo, hi, vmax, amax, 2 amax, 2 vmax^2)`` for the goal hot path: a goal is accepted
        iff ``lo <= goal <= hi`` (the Goal Position range, the Position Limits in position mode,
        nothing while the Bus Watchdog is tripped); for a velocity-based profile with Profile
        Velocity and Acceleration both set, its limits in ticks/s and ticks/s^2 (else four None).
        Valid while ``_EPOCH`` is unchanged: every store to Operating Mode, Drive Mode, the limits,
        the profile and the Bus Watchdog bumps it (a tripped watchdog too)."""
        mem = self.mem
        hi, lo = _S32X2.unpack_from(mem, A_MAXPOS)  # Max (48) then Min (52) Position Limit
        if mem[98] == 0xFF:
            lo, hi = 1, 0
        elif mem[11] == 3:
            lo, hi = max(lo, -1048575), min(hi, 1048575)
        else:
            lo, hi = -1048575, 1048575
        pa, pv = _S32X2.unpack_from(mem, A_PACC)
        if pv and pa and not mem[A_DRIVE] & 0x04:
            vl = _S32.unpack_from(mem, A_VELLIM)[0] or self.spec.max_speed_units
            vmax, amax = (pv if pv < vl else vl) * VEL_UNIT_TICKS_S, pa * ACC_UNIT_TICKS_S2
            self._hot = hot = (_EPOCH[0], lo, hi, vmax, amax, 2 * amax, 2 * vmax * vmax)
        else:
            self._hot = hot = (_EPOCH[0], lo, hi, None, None, None, None)
        return hot

    def _write_goal_value(self, goal: int, t: float) -> int:
        """Goal Position := ``goal`` (already decoded) at ``t``, the servo advanced to ``t``:
        the same checks and effects as the general path of :meth:`write`."""
        mem = self.mem
        hot = self._hot
        if hot[0] != _EPOCH[0]:
            hot = self._hot_params()
        if not hot[1] <= goal <= hot[2]:
            # Bus Watchdog tripped or out of range (Data Range Error), else beyond the Position Limits
            # in position mode (Data Limit Error)
            err = ERR_DATA_RANGE if mem[98] == 0xFF or not -1048575 <= goal <= 1048575 else ERR_DATA_LIMIT
            rej = self.rejected_goals
            rej.append((t, goal, err))
            if self.history_limit is not None and len(rej) > self.history_limit:
                del rej[:max(1, len(rej) // 10)]
            return err
        _pack_s32(mem, 116, goal)
        hist = self.goal_history
        hist.append((t, goal))
        lim = self.history_limit
        if lim is not None and len(hist) > lim:
            del hist[:max(1, len(hist) // 10)]
        if not mem[64]:  # torque off
            if not (mem[A_DRIVE] & 0x08) or self._shutdown_latched():
                return 0
            self._torque_on(t)
            _pack_s32(mem, 116, goal)
            hot = self._hot_params()
        mode = mem[11]
        if mode == 3 or mode == 4 or mode == 5:
            # the segment in force at t (segments are in time order; the list need not have
            # been trimmed by advance())
            segs = self._segs
            n = len(segs)
            i = 1
            while i < n and segs[i][0] <= t:
                i += 1
            t0, p, v, a = segs[i - 1]
            amax = hot[4]
            if amax is None or self._stalled:
                self._start_position_profile(t, goal)
                return 0
            # velocity-based trapezoid from the present state (Velocity Override), the state
            # evaluated as MotionMixin._eval does (the general path's numbers to the last bit)
            dt = t - t0
            if dt > 0:
                if a == 0.0:
                    p = p + v * dt
                else:
                    p, v = p + v * dt + 0.5 * a * dt * dt, v + a * dt
            self._segs, self._prof_end, self._prof_type = plan_fast(t, p, v, float(goal), hot[3], amax,
                                                                    hot[5], hot[6])
        return 0

    def _present_position_int(self, t: float) -> int:
        """Present Position at ``t`` (ticks, int; :meth:`_eval` inline), also stored in the table."""
        segs = self._segs
        n = len(segs)
        i = 0  # the last segment begun by t, searched from the start: where a new plan is
        while i + 1 < n and segs[i + 1][0] <= t:
            i += 1
        t0, p0, v0, a = segs[i]
        dt = t - t0
        if dt > 0:
            p0 = p0 + v0 * dt if a == 0.0 else p0 + v0 * dt + 0.5 * a * dt * dt
        pi = int(floor(p0 + 0.5))
        _pack_s32(self.mem, 132, pi)
        return pi
