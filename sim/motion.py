"""Servo motion: the firmware's velocity- and time-based profiles (trapezoid, triangle, rectangle), the
rest-to-rest move time of the e-manual's formulas, and :class:`MotionMixin`, the part of
:class:`sim.servo.VirtualServo` that evaluates and re-plans its motion as an analytic function of time
(piecewise-constant acceleration segments) and advances it to the clock, handling the Bus Watchdog and
the stall-to-overload events."""

from __future__ import annotations

import math
from typing import Any

from .table import (
    _EPOCH,
    _S32,
    _S32X2,
    _SHAPE_TYPE,
    A_BW,
    A_DRIVE,
    A_GVEL,
    A_PACC,
    A_PVEL,
    A_TORQUE,
    A_VELLIM,
    ACC_UNIT_TICKS_S2,
    HW_ERROR_BITS,
    IN_POSITION_TICKS,
    INF,
    VEL_UNIT_TICKS_S,
)

__all__ = ["plan_segments", "plan_fast", "profile_time_s", "MotionMixin"]


def _sign(x: float) -> float:
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


def plan_segments(t0: float, p0: float, v0: float, goal: float, vmax: float, amax: float):
    """Time-optimal profile from (p0, v0) to rest at ``goal`` with |v| <= vmax, |a| <= amax.

    Returns ``(segments, t_end, shape)``: segments are ``(t_start, p_start, v_start, a)``, the
    last one at rest on the goal; shape is "rect" (amax infinite), "trap" or "tri".
    A motion away from the goal, or one that cannot stop in time, first brakes to rest and
    then runs a rest-to-rest profile (what a trapezoidal generator does on Velocity Override).
    (Signs are written out inline rather than through :func:`_sign`: this runs on every goal.)
    """
    if amax == INF:
        t = t0
        p = float(p0)
        goal = float(goal)
        d = goal - p
        if d == 0:
            return [(t, goal, 0.0, 0.0)], t, "rect"
        dur = abs(d) / vmax
        return [(t, p, vmax if d > 0 else -vmax, 0.0), (t + dur, goal, 0.0, 0.0)], t + dur, "rect"
    segs, t, ptype = plan_fast(t0, float(p0), float(v0), float(goal), vmax, amax, 2 * amax, 2 * vmax * vmax)
    return segs, t, "tri" if ptype == 2 else "trap"


def plan_fast(t: float, p: float, v: float, goal: float, vmax: float, amax: float, a2: float, vv2: float):
    """:func:`plan_segments` for a finite ``amax``, all arguments floats, with ``a2 = 2 * amax`` and
    ``vv2 = 2 * vmax * vmax`` precomputed (the goal hot path keeps them per table epoch):
    ``(segments, t_end, Moving Status profile type)``: 2 triangular, 3 trapezoidal."""
    d = goal - p
    segs = []
    if v != 0.0:
        if v > 0:
            brake = d <= 0 or v * v / a2 > (d if d >= 0 else -d) + 1e-9
        else:
            brake = d >= 0 or v * v / a2 > (d if d >= 0 else -d) + 1e-9
        if brake:  # away from the goal, or an overshoot: brake to rest first
            td = (v if v >= 0 else -v) / amax
            a = -amax if v > 0 else amax
            segs.append((t, p, v, a))
            p += v * td + 0.5 * a * td * td
            t += td
            v = 0.0
            d = goal - p
    if d > 0:
        s = 1.0
        dist = d
    else:
        s = -1.0
        dist = -d
    if dist < 1e-9:
        segs.append((t, goal, 0.0, 0.0))
        return segs, t, 2
    u = v * s
    ptype = 3
    sa = s * amax
    if u > vmax:
        ta = (u - vmax) / amax
        segs.append((t, p, v, -sa))
        p += s * (u * ta - 0.5 * amax * ta * ta)
        t += ta
        peak = vmax
        e = goal - p
        cruise = max(0.0, (e if e >= 0 else -e) - vmax * vmax / a2)
    else:
        full = (vv2 - u * u) / a2
        if full <= dist:
            peak = vmax
            cruise = dist - full
        else:
            peak = math.sqrt((a2 * dist + u * u) / 2)
            cruise = 0.0
            ptype = 2
        ta = (peak - u) / amax
        if ta > 0:
            segs.append((t, p, s * u, sa))
            p += s * (u * ta + 0.5 * amax * ta * ta)
            t += ta
    sp = s * peak
    if cruise > 0:
        segs.append((t, p, sp, 0.0))
        t += cruise / peak
        p += s * cruise
    segs.append((t, p, sp, -sa))
    t += peak / amax
    segs.append((t, goal, 0.0, 0.0))
    return segs, t, ptype


def profile_time_s(delta_ticks: float, pv: int, pa: int, *, time_based: bool = False,
                   velocity_limit: int = 1023) -> float:
    """The e-manual's rest-to-rest move time in seconds, for tests and planning.

    Velocity-based: V = PV x 0.229 rpm, A = PA x 214.577 rev/min^2; trapezoid
    t3 = V/A + |d|/V when |d| >= V^2/A, else triangle 2 sqrt(|d|/A); PA = 0: |d|/V.
    Time-based: t3 = PV ms (PA ms is the acceleration time).
    """
    d = abs(delta_ticks)
    if time_based and pv > 0:
        return pv / 1000.0 if d > 0 else 0.0
    units = min(pv, velocity_limit) if pv > 0 else velocity_limit
    vmax = units * VEL_UNIT_TICKS_S
    if pa == 0:
        return d / vmax
    amax = pa * ACC_UNIT_TICKS_S2
    if d >= vmax * vmax / amax:
        return vmax / amax + d / vmax
    return 2 * math.sqrt(d / amax)


class MotionMixin:
    """Motion state of a servo (``_segs``, ``_prof_end``, ``_prof_type``, ``_t``) and its evolution."""

    mem: bytearray
    spec: Any
    clock: Any
    _segs: list[tuple[float, float, float, float]]

    def _eval(self, t: float):
        segs = self._segs
        i = len(segs) - 1
        while i > 0 and segs[i][0] > t:
            i -= 1
        t0, p0, v0, a = segs[i]
        dt = t - t0
        if dt <= 0:
            return p0, v0
        if a == 0.0:
            return p0 + v0 * dt, v0
        return p0 + v0 * dt + 0.5 * a * dt * dt, v0 + a * dt

    def _hold(self, t: float, p: float) -> None:
        self._segs = [(t, float(p), 0.0, 0.0)]
        self._prof_end = t

    def _freeze(self, t: float) -> None:
        self._hold(t, self._eval(t)[0])

    def _start_position_profile(self, t: float, goal: int) -> None:
        p, v = self._eval(t)
        if self._stalled:
            self._hold(t, p)
            if abs(goal - p) > IN_POSITION_TICKS and self._stall_since is None:
                self._stall_since = t
            return
        mem = self.mem
        pa, pv = _S32X2.unpack_from(mem, A_PACC)
        vl = _S32.unpack_from(mem, A_VELLIM)[0] or self.spec.max_speed_units
        time_based = mem[A_DRIVE] & 0x04
        ptype = None
        if pv == 0:
            vmax = vl * VEL_UNIT_TICKS_S
            amax = pa * ACC_UNIT_TICKS_S2 if (pa and not time_based) else INF
            ptype = 0
        elif time_based:  # PV = total time, PA = acceleration time (ms)
            d = abs(goal - p)
            if d == 0:
                self._hold(t, p)
                return
            t3 = pv / 1000.0
            t1 = min(pa, pv // 2) / 1000.0
            if t1 == 0:
                vmax, amax = d / t3, INF
            else:
                vmax = d / (t3 - t1)
                amax = vmax / t1
        else:
            vmax = (pv if pv < vl else vl) * VEL_UNIT_TICKS_S
            amax = pa * ACC_UNIT_TICKS_S2 if pa else INF
        self._segs, self._prof_end, shape = plan_segments(t, p, v, goal, vmax, amax)
        self._prof_type = _SHAPE_TYPE[shape] if ptype is None else ptype

    def _start_velocity_profile(self, t: float) -> None:
        p, v = self._eval(t)
        if self._stalled:
            self._hold(t, p)
            if self._u32(A_GVEL) != 0 and self._stall_since is None:
                self._stall_since = t
            return
        target = self._u32(A_GVEL) * VEL_UNIT_TICKS_S
        pa = self._u32(A_PACC)
        if pa == 0 or v == target:
            self._segs = [(t, p, target, 0.0)]
            self._prof_end = t
            self._prof_type = 1 if pa == 0 else 3
            return
        amax = pa * ACC_UNIT_TICKS_S2
        ta = abs(target - v) / amax
        a = _sign(target - v) * amax
        self._segs = [(t, p, v, a), (t + ta, p + v * ta + 0.5 * a * ta * ta, target, 0.0)]
        self._prof_end = t + ta
        self._prof_type = 3

    def _next_event(self):
        best = None
        if self.mem[A_TORQUE]:
            bw = self.mem[A_BW]
            if 1 <= bw <= 127:
                best = (self._last_comm + bw * 0.020, "watchdog")
            if self._stalled and self._stall_since is not None:
                te = self._stall_since + self.stall_overload_s
                if best is None or te < best[0]:
                    best = (te, "overload")
        return best

    def advance(self, now: float | None = None) -> None:
        """Bring the servo's state up to ``now`` (default ``clock.now()``), handling events."""
        if now is None:
            now = self.clock.now()
        if now <= self._t:
            return
        mem = self.mem
        while mem[A_TORQUE] and (mem[A_BW] or self._stalled):
            ev = self._next_event()
            if ev is None or ev[0] > now:
                break
            te, kind = ev
            te = max(te, self._t)
            if kind == "watchdog":
                self._freeze(te)
                self.mem[A_BW] = 0xFF
                _S32.pack_into(self.mem, A_PACC, 0)
                _S32.pack_into(self.mem, A_PVEL, 0)
                _EPOCH[0] += 1
            else:
                self._stall_since = None
                self._raise_hw(HW_ERROR_BITS["overload"], te)
                if self.mem[A_TORQUE]:  # overload not in the Shutdown mask: keep trying
                    self._stall_since = te
            self._t = te
        self._t = now
        segs = self._segs
        if len(segs) > 1 and segs[1][0] <= now:
            i = len(segs) - 1
            while segs[i][0] > now:
                i -= 1
            del segs[:i]
