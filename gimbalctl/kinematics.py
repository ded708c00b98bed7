"""Kinematics of the pan-tilt-roll gimbal, the owner of the chain R = Rz(pan) @ Ry(tilt) @ Rx(roll).

Joint arrays are ``(..., 3)`` = ``[pan, tilt, roll]`` radians in joint space; :meth:`GimbalKinematics.to_servo`
/ :meth:`~GimbalKinematics.from_servo` apply the axis signs and zero offsets (the only place). Quaternions
are scalar-first ``(w, x, y, z)``, Hamilton, active. :data:`CHAIN` is the sequence in rotation's Euler
notation, :func:`chain_quat` the quaternion of joint angles, :func:`tilt_sheet` the tilt sheet between
two poles. :meth:`GimbalKinematics.inverse` solves both IK branches, turn-unwrapped to a reference, within
the joint limits, least weighted motion first; an ``(N, 4)`` batch is a continuous path. No solution ->
:class:`~gimbalctl.errors.UnreachableError`, whose nearest-reachable search runs only when asked for.
The branch rules, the pole split and the measurements are in docs/kinematics.md.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, NoReturn

import numpy as np
import numpy.typing as npt

# rotation._tie_sign: the canonical-sign rule for w == 0, shared with quat_canonical
from gimbalctl.errors import ConfigError, UnreachableError
from gimbalctl.ikpath import BLOCK, branch_a_block, solve_path
from gimbalctl.rotation import _tie_sign, quat_angle, quat_conjugate, quat_multiply, quat_to_rotvec, validate_quat
from gimbalctl.units import joint_to_servo, servo_to_joint

if TYPE_CHECKING:
    from gimbalctl.config import GimbalConfig

__all__ = ["GimbalKinematics", "keyhole_half_angle_rad", "JOINT_NAMES", "CHAIN", "chain_quat", "tilt_sheet"]

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
_BranchA = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]  # see _branch_a
_BranchAScalar = tuple[float, float, float, float, float, float, float]
_Solution = tuple[list[float], int]  # (joints [pan, tilt, roll], branch 0 = A / 1 = B)
JOINT_NAMES = ("pan", "tilt", "roll")
_TWO_PI = 2.0 * math.pi
_PI = math.pi
_LIMIT_TOL = 1e-12  # rad: a value this close outside a limit is clipped onto it

#: The chain as an Euler sequence of :mod:`gimbalctl.rotation` (scipy notation): intrinsic z-y'-x'',
#: R = Rz(pan) @ Ry(tilt) @ Rx(roll). The one place this string is written.
CHAIN = "ZYX"


def chain_quat(pan: npt.ArrayLike, tilt: npt.ArrayLike, roll: npt.ArrayLike) -> FloatArray:
    """Quaternions ``(..., 4)`` (w, x, y, z) of Rz(pan) Ry(tilt) Rx(roll) (rad, broadcasting), as ``forward``."""
    j = np.stack(np.broadcast_arrays(np.asarray(pan, float), np.asarray(tilt, float), np.asarray(roll, float)), axis=-1)
    return GimbalKinematics.forward_unchecked(j)


def tilt_sheet(tilt: npt.ArrayLike) -> FloatArray:
    """Index of the tilt 'sheet' between consecutive poles (tilt = pi/2 + k pi): 0 for |tilt| < 90 deg.
    Two joint states in different sheets cannot be joined by a path that keeps away from the pole."""
    return np.floor((np.asarray(tilt) + _PI / 2) / _PI)


def _fmt_joints_deg(j: Iterable[float]) -> str:
    return "(" + ", ".join(f"{n}={math.degrees(float(v)):.4g}" for n, v in zip(JOINT_NAMES, j)) + ") deg"


class GimbalKinematics:
    """Forward and inverse kinematics of the pan-tilt-roll chain, with limits, signs and offsets.

    Each ``(3,)`` [pan, tilt, roll]: signs +-1 (servo = sign * joint + zero_offset), zero_offsets_rad (servo
    angle at joint 0), lower_rad / upper_rad joint limits (default pan unlimited, tilt and roll [-pi, pi]),
    weights of the squared joint motion ranking IK candidates; pole_tol: |cos tilt| below which a rotation is
    exactly singular. Bad values raise ``ConfigError``."""

    def __init__(self, signs: npt.ArrayLike = (1, 1, 1), zero_offsets_rad: npt.ArrayLike = (0.0, 0.0, 0.0),
                 lower_rad: npt.ArrayLike = (-math.inf, -math.pi, -math.pi),
                 upper_rad: npt.ArrayLike = (math.inf, math.pi, math.pi), *,
                 weights: npt.ArrayLike = (1.0, 1.0, 1.0), pole_tol: float = 1e-12) -> None:
        self.signs = self._vec3(signs, "signs")
        if not np.all(np.isin(self.signs, (-1.0, 1.0))):
            raise ConfigError(f"signs must each be +1 or -1; got {self.signs.tolist()}")
        self.zero_offsets_rad = self._vec3(zero_offsets_rad, "zero_offsets_rad")
        if not np.all(np.isfinite(self.zero_offsets_rad)):
            raise ConfigError(f"zero_offsets_rad must be finite; got {self.zero_offsets_rad.tolist()}")
        self.lower_rad = self._vec3(lower_rad, "lower_rad")
        self.upper_rad = self._vec3(upper_rad, "upper_rad")
        for i, name in enumerate(JOINT_NAMES):
            lo, hi = self.lower_rad[i], self.upper_rad[i]
            if math.isnan(lo) or math.isnan(hi) or not lo <= hi or lo == math.inf or hi == -math.inf:
                raise ConfigError(f"{name} limits must satisfy lower_rad <= upper_rad (finite or -inf/+inf); "
                                  f"got lower_rad[{i}] = {lo}, upper_rad[{i}] = {hi}")
        self.weights = self._vec3(weights, "weights")
        if not np.all(np.isfinite(self.weights)) or np.any(self.weights <= 0):
            raise ConfigError(f"weights must be finite and > 0; got {self.weights.tolist()}")
        if not (pole_tol >= 0 and math.isfinite(pole_tol)):
            raise ConfigError(f"pole_tol must be a finite number >= 0; got {pole_tol!r}")
        self.pole_tol = float(pole_tol)
        # plain-float copies for the scalar solver
        self._lo = [float(v) for v in self.lower_rad]
        self._hi = [float(v) for v in self.upper_rad]
        self._w = [float(v) for v in self.weights]
        self._lo_finite, self._hi_finite = [math.isfinite(v) for v in self._lo], [math.isfinite(v) for v in self._hi]
        self._unlimited = [not (a or b) for a, b in zip(self._lo_finite, self._hi_finite)]
        self._limited = [j for j in range(3) if not self._unlimited[j]]

    @staticmethod
    def _vec3(v: npt.ArrayLike, name: str) -> FloatArray:
        try:
            arr = np.asarray(v, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{name} must be 3 numbers [pan, tilt, roll]; got {v!r}") from exc
        if arr.shape != (3,):
            raise ConfigError(f"{name} must be 3 numbers [pan, tilt, roll]; got {v!r}")
        return arr

    def __repr__(self) -> str:
        return (f"GimbalKinematics(signs={self.signs.tolist()}, zero_offsets_rad={self.zero_offsets_rad.tolist()}, "
                f"lower_rad={self.lower_rad.tolist()}, upper_rad={self.upper_rad.tolist()})")

    # -- joints <-> servos, limits, singularity measure -------------------------------------
    @staticmethod
    def _joints(joints: npt.ArrayLike, name: str = "joints", what: str = "[pan, tilt, roll] rad") -> FloatArray:
        """Finite float array (..., 3); a ValueError names ``name``, ``what`` and the first bad row."""
        try:
            j = np.asarray(joints, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name} must be an array (..., 3) of {what}; got {joints!r}") from exc
        if j.ndim == 0 or j.shape[-1] != 3:
            raise ValueError(f"{name} must have shape (..., 3) {what}; got shape {j.shape}")
        if not np.all(np.isfinite(j)):
            bad = ~np.isfinite(j).all(axis=-1)
            i = int(np.flatnonzero(bad.reshape(-1))[0])
            raise ValueError(f"{name} must be finite; got {name} row {i} = {j.reshape(-1, 3)[i].tolist()}")
        return j

    def to_servo(self, joints: npt.ArrayLike) -> FloatArray:
        """Servo shaft angles (rad, ``(..., 3)``) = sign * joint + zero_offset."""
        j = self._joints(joints)
        out: FloatArray = joint_to_servo(j, self.signs, self.zero_offsets_rad)
        return out

    def from_servo(self, servo_rad: npt.ArrayLike) -> FloatArray:
        """Joint angles (rad, ``(..., 3)``) from servo shaft angles: (servo - zero_offset) * sign."""
        s = self._joints(servo_rad, "servo_rad")
        out: FloatArray = servo_to_joint(s, self.signs, self.zero_offsets_rad)
        return out

    def within_limits(self, joints: npt.ArrayLike) -> BoolArray:
        """Boolean array ``(...)``: every joint of ``joints`` (``(..., 3)`` rad) within [lower, upper]."""
        j = self._joints(joints)
        out: BoolArray = np.all((j >= self.lower_rad) & (j <= self.upper_rad), axis=-1)
        return out

    @staticmethod
    def lock_margin(joints: npt.ArrayLike) -> FloatArray:
        """Distance (rad, ``(...)``) of the tilt of ``joints`` (``(..., 3)`` rad) from +-90 deg (mod 360 deg):
        0 at gimbal lock, pi/2 when level. Equals asin(|cos tilt|), computed without asin (exact at the pole)."""
        j = GimbalKinematics._joints(joints)
        tilt = j[..., 1]
        return np.abs(np.mod(tilt, np.pi) - 0.5 * np.pi)

    @staticmethod
    def other_branch(joints: npt.ArrayLike, near: npt.ArrayLike | None = None) -> FloatArray:
        """The other IK branch of the same rotation, ``(pan + pi, pi - tilt, roll + pi)`` ``(..., 3)`` rad, each
        joint moved by whole turns nearest ``near`` (rad, broadcasting; None: no move). No joint limits."""
        j = GimbalKinematics._joints(joints)
        b = np.stack((j[..., 0] + _PI, _PI - j[..., 1], j[..., 2] + _PI), axis=-1)
        if near is not None:
            ref = GimbalKinematics._joints(near, "near")
            b = b + _TWO_PI * np.round((ref - b) / _TWO_PI)
        return b

    @staticmethod
    def orientation_lock_margin(q: npt.ArrayLike) -> FloatArray:
        """:meth:`lock_margin` (rad, ``(...)``) of the IK solutions of ``q`` (``(..., 4)`` (w, x, y, z), any norm),
        the same for both branches and all turns: pi/2 - |tilt| of branch A, no IK. ``ValueError`` for a bad q."""
        arr = validate_quat(q, "q")
        flat = arr.reshape(-1, 4)
        flat = flat / np.max(np.abs(flat), axis=1, keepdims=True)  # homogeneous: no overflow
        tilt = GimbalKinematics._branch_a(flat)[1]
        return (0.5 * np.pi - np.abs(tilt)).reshape(arr.shape[:-1])

    def jacobian(self, joints: npt.ArrayLike) -> FloatArray:
        """World-frame Jacobian ``(..., 3, 3)`` at ``joints`` (``(..., 3)`` rad): omega = J @ joint_rates, columns
        the pan, tilt and roll axes in the world frame (docs/kinematics.md); det J = -cos(tilt)."""
        j = self._joints(joints)
        flat = j.reshape(-1, 3)
        return self._jacobian(flat).reshape(j.shape[:-1] + (3, 3))

    @staticmethod
    def joint_rates(joints: npt.ArrayLike, omega: npt.ArrayLike, *, singular_tol: float = 1e-9) -> FloatArray:
        """Joint rates ``(..., 3)`` rad/s giving the world-frame angular velocities ``omega`` (``(..., 3)`` rad/s)
        at ``joints`` (``(..., 3)`` rad, broadcasting): ``jacobian(joints) @ rates = omega`` solved in closed
        form (docs/kinematics.md). NaN rows where ``|cos tilt| <= singular_tol`` (gimbal lock)."""
        j = GimbalKinematics._joints(joints)
        w = GimbalKinematics._joints(omega, "omega", "world-frame angular velocity, rad/s")
        p, t = j[..., 0], j[..., 1]
        cp, sp, ct, st = np.cos(p), np.sin(p), np.cos(t), np.sin(t)
        wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
        ok = np.abs(ct) > singular_tol
        ct_s = np.where(ok, ct, 1.0)
        r = (cp * wx + sp * wy) / ct_s          # (cos p, sin p, 0) . omega = r cos t
        q_t = -sp * wx + cp * wy                # tilt rate: (-sin p, cos p, 0) . omega
        pz = wz + r * st                        # pan rate: omega_z = pdot - r sin t
        out = np.stack(np.broadcast_arrays(pz, q_t, r), axis=-1)
        if not ok.all():
            out = np.where(ok[..., None], out, np.nan)
        return out

    # -- forward ----------------------------------------------------------------------------
    def forward(self, joints: npt.ArrayLike) -> FloatArray:
        """Unit quaternions ``(..., 4)`` (w, x, y, z) of Rz(pan) Ry(tilt) Rx(roll) at ``joints`` (``(..., 3)`` rad),
        as ``euler_to_quat(joints, CHAIN)`` (bit-identical); not sign-canonicalised: continuous joints, continuous q."""
        return self.forward_unchecked(self._joints(joints))

    @staticmethod
    def forward_unchecked(j: FloatArray) -> FloatArray:
        """:meth:`forward` of a finite float array ``(..., 3)`` already validated by the caller."""
        h = 0.5 * j
        c = np.cos(h)
        s = np.sin(h)
        cp, ct, cr = c[..., 0], c[..., 1], c[..., 2]
        sp, st, sr = s[..., 0], s[..., 1], s[..., 2]
        return np.stack((cp * ct * cr + sp * st * sr,
                         cp * ct * sr - sp * st * cr,
                         cp * st * cr + sp * ct * sr,
                         sp * ct * cr - cp * st * sr), axis=-1)

    # -- inverse ----------------------------------------------------------------------------
    @staticmethod
    def _branch_a(q: FloatArray) -> _BranchA:
        """Branch A (tilt in [-pi/2, pi/2]) of quaternions q (N, 4), any norm: pan, tilt, roll (pan and roll in
        (-2 pi, 2 pi), not wrapped), |cos tilt|, the pole half angles hs, hd (up: pan - roll = 2 hd; down:
        pan + roll = 2 hs) and 2 |q|^2, each (N,). In cache-sized blocks (about 2x faster)."""
        res = np.empty((11, q.shape[0]))
        for s in range(0, q.shape[0], BLOCK):
            branch_a_block(q[s:s + BLOCK], res[:, s:s + BLOCK])
        return res[0], res[1], res[2], res[3], res[4], res[5], res[6]

    @staticmethod
    def _branch_a_scalar(w: float, x: float, y: float, z: float) -> _BranchAScalar:
        """Scalar (math module) version of :meth:`_branch_a` for one quaternion."""
        if w < 0 or (w == 0 and float(_tie_sign(x, y, z)) < 0):
            w, x, y, z = -w, -x, -y, -z
        a, b, c, d = w - y, x + z, y + w, z - x
        s1, s2 = a * a + b * b, c * c + d * d
        n1, n2 = math.sqrt(s1), math.sqrt(s2)
        tilt = 2.0 * math.atan2(n2, n1) - 0.5 * _PI
        hs, hd, tot = math.atan2(b, a), math.atan2(d, c), s1 + s2
        cos_tilt = 2.0 * n1 * n2 / tot if tot > 0 else math.nan
        return hs + hd, tilt, hs - hd, cos_tilt, hs, hd, tot

    @staticmethod
    def _wrap(a: float) -> float:
        """Wrap to [-pi, pi) (scipy's range)."""
        return (a + _PI) % _TWO_PI - _PI

    def _copy_scalar(self, a: float, ref: float, i: int) -> float | None:
        """The copy a + 2 pi k nearest ref within joint i's limits, or None."""
        k = round((ref - a) / _TWO_PI)
        v = a + _TWO_PI * k
        lo, hi = self._lo[i], self._hi[i]
        if lo <= v <= hi:  # the common case (always true for an unlimited joint)
            return v
        if self._lo_finite[i]:
            k = max(k, math.ceil((lo - _LIMIT_TOL - a) / _TWO_PI))
        if self._hi_finite[i]:
            k = min(k, math.floor((hi + _LIMIT_TOL - a) / _TWO_PI))
        v = a + _TWO_PI * k
        if v < lo - _LIMIT_TOL or v > hi + _LIMIT_TOL:
            return None
        return min(max(v, lo), hi)

    def _cost(self, c: Sequence[float], ref: Sequence[float]) -> float:
        w = self._w
        return w[0] * (c[0] - ref[0]) ** 2 + w[1] * (c[1] - ref[1]) ** 2 + w[2] * (c[2] - ref[2]) ** 2

    def _candidate(self, base: Sequence[float], ref: Sequence[float]) -> list[float] | None:
        """The turn copies of the joints ``base`` nearest ``ref`` within the limits, or None."""
        (b0, b1, b2), (r0, r1, r2), lo, hi, tp = base, ref, self._lo, self._hi, _TWO_PI
        out = [b0 + tp * round((r0 - b0) / tp), b1 + tp * round((r1 - b1) / tp), b2 + tp * round((r2 - b2) / tp)]
        if lo[0] <= out[0] <= hi[0] and lo[1] <= out[1] <= hi[1] and lo[2] <= out[2] <= hi[2]:
            return out  # the common case: as _copy_scalar's first guess
        for i in range(3):
            if not lo[i] <= out[i] <= hi[i]:
                c = self._copy_scalar(base[i], ref[i], i)
                if c is None:
                    return None
                out[i] = c
        return out

    def _solve_scalar(self, pan: float, tilt: float, roll: float, cos_tilt: float, hs: float, hd: float,
                      ref: list[float] | None) -> _Solution | None:
        """One sample near ``ref`` (3 floats; None: principal branch A): (joints, branch 0/1), None if none fits."""
        if cos_tilt < self.pole_tol:
            return self._solve_pole(tilt, hs, hd, ref)
        if ref is None:
            base_a = (self._wrap(pan), tilt, self._wrap(roll))
            cand = self._candidate(base_a, base_a)
            if cand is not None:
                return cand, 0
            ref = [0.0, 0.0, 0.0]
        # each joint of both branches at its turn copy nearest ref (as _candidate, inline: a control tick's cost)
        (r0, r1, r2), tp, lo, hi, w = ref, _TWO_PI, self._lo, self._hi, self._w
        a0, a1 = pan + tp * round((r0 - pan) / tp), tilt + tp * round((r1 - tilt) / tp)
        a2 = roll + tp * round((r2 - roll) / tp)
        ca: list[float] | None = [a0, a1, a2]
        if lo[0] <= a0 <= hi[0] and lo[1] <= a1 <= hi[1] and lo[2] <= a2 <= hi[2]:
            # branch B differs by pi in pan and roll: its cost is at least this bound (with a margin for rounding)
            e0, e2 = abs(a0 - r0), abs(a2 - r2)
            if (e0 < _PI and e2 < _PI and w[0] * (a0 - r0) ** 2 + w[1] * (a1 - r1) ** 2 + w[2] * (a2 - r2) ** 2 + 1e-9
                    < w[0] * (_PI - e0) ** 2 + w[2] * (_PI - e2) ** 2):
                return ca, 0  # type: ignore[return-value]
        else:
            ca = self._candidate((pan, tilt, roll), ref)
        b0, b1, b2 = pan + _PI, _PI - tilt, roll + _PI
        cb: list[float] | None = [b0 + tp * round((r0 - b0) / tp), b1 + tp * round((r1 - b1) / tp),
                                  b2 + tp * round((r2 - b2) / tp)]
        if not (lo[0] <= cb[0] <= hi[0] and lo[1] <= cb[1] <= hi[1] and lo[2] <= cb[2] <= hi[2]):  # type: ignore[index]
            cb = self._candidate((b0, b1, b2), ref)
        if ca is None:
            return None if cb is None else (cb, 1)
        if cb is None or (w[0] * (ca[0] - r0) ** 2 + w[1] * (ca[1] - r1) ** 2 + w[2] * (ca[2] - r2) ** 2
                          <= w[0] * (cb[0] - r0) ** 2 + w[1] * (cb[1] - r1) ** 2 + w[2] * (cb[2] - r2) ** 2):
            return ca, 0
        return cb, 1

    def _solve_pole(self, tilt: float, hs: float, hd: float, ref: list[float] | None) -> _Solution | None:
        """Exactly singular sample: only s = pan -+ roll is defined; keep pan (else keep roll)."""
        if ref is None:
            ref = [0.0, 0.0, 0.0]
        up = tilt > 0
        s = 2.0 * hd if up else 2.0 * hs  # up: s = pan - roll; down: s = pan + roll
        # tilt candidates: branch A value and branch B value (equal mod 2 pi up to 1e-12)
        best_t: float | None = None
        for t in (tilt, _PI - tilt):
            v = self._copy_scalar(t, ref[1], 1)
            if v is not None and (best_t is None or abs(v - ref[1]) < abs(best_t - ref[1])):
                best_t = v
        if best_t is None:
            return None
        cands: list[list[float]] = []
        p: float | None  # keep pan
        p = min(max(ref[0], self._lo[0]), self._hi[0])
        r = self._copy_scalar((p - s) if up else (s - p), ref[2], 2)
        if r is not None:
            cands.append([p, best_t, r])
        # keep roll
        r = min(max(ref[2], self._lo[2]), self._hi[2])
        p = self._copy_scalar((s + r) if up else (s - r), ref[0], 0)
        if p is not None:
            cands.append([p, best_t, r])
        if not cands:
            return None
        best = min(cands, key=lambda c: self._cost(c, ref))  # min keeps the first on a tie
        return best, (0 if math.cos(best_t) >= 0 else 1)

    def _copy_vec(self, a: FloatArray, ref: FloatArray | float, i: int) -> FloatArray:
        """Vectorised nearest in-limit copies of a (M,) to ref (M,) or scalar; NaN where none fits."""
        k = np.round((ref - a) / _TWO_PI)
        v = a + _TWO_PI * k
        if self._unlimited[i]:
            return v
        lo, hi = self._lo[i], self._hi[i]
        k_lo = np.ceil((lo - _LIMIT_TOL - a) / _TWO_PI)
        k_hi = np.floor((hi + _LIMIT_TOL - a) / _TWO_PI)
        k = np.minimum(np.maximum(k, k_lo), k_hi)
        v = np.clip(a + _TWO_PI * k, lo, hi)
        return np.where(k_lo <= k_hi, v, np.nan)

    def reachable(self, q: npt.ArrayLike) -> BoolArray:
        """Boolean ``(...)``: each orientation ``q`` (``(..., 4)`` (w, x, y, z), any norm) alone has an IK solution in
        the limits (either branch, any turn; within ``pole_tol`` of the pole: yes). ``ValueError`` for a bad q."""
        arr = validate_quat(q, "q")
        flat = arr.reshape(-1, 4)
        flat = flat / np.max(np.abs(flat), axis=1, keepdims=True)
        pan, tilt, roll, cos_tilt, *_ = self._branch_a(flat)
        ok_a = np.ones(len(flat), dtype=bool)
        ok_b = np.ones(len(flat), dtype=bool)
        for i, (va, vb) in enumerate(((pan, pan + _PI), (tilt, _PI - tilt), (roll, roll + _PI))):
            if self._unlimited[i]:
                continue
            ok_a &= ~np.isnan(self._copy_vec(va, 0.0, i))
            ok_b &= ~np.isnan(self._copy_vec(vb, 0.0, i))
        out = ok_a | ok_b | (cos_tilt < self.pole_tol)
        return out.reshape(arr.shape[:-1])

    def inverse(self, q: npt.ArrayLike, near: npt.ArrayLike | None = None) -> FloatArray:
        """Joint angles [pan, tilt, roll] (rad) of quaternions ``q`` (w, x, y, z), any norm; ``-q`` gives the same.

        ``(4,)`` -> ``(3,)``; ``(N, 4)`` (or more dims, C order) is a PATH -> ``(N, 3)``, each sample near the
        previous one, the first near ``near`` (``(3,)`` rad; None: branch A in scipy's ``as_euler("ZYX")``
        ranges if within the limits, else nearest the zero pose; pan = 0 at an exact pole). Raises
        ``UnreachableError`` when no candidate is within the limits, ``ValueError`` for a bad q or near.
        """
        try:
            arr = np.asarray(q, dtype=float)
        except (TypeError, ValueError):
            arr = validate_quat(q, "q")  # raises with the standard message
        ref0 = None if near is None else self._near(near)
        if arr.shape == (4,):
            # one quaternion: plain-float fast path (a control tick)
            res = self._solve_one(arr, arr, arr.tolist(), ref0)
            if res is None:
                self._raise_unreachable(arr, None)
            return np.array(res[0])
        if arr.ndim == 0 or arr.shape[-1] != 4 or not math.isfinite(np.add.reduce(arr, axis=None)):
            validate_quat(arr, "q")  # raises with the standard message (a finite sum: no NaN / inf)
        flat = arr.reshape(-1, 4)
        return solve_path(self, arr, flat, ref0).reshape(arr.shape[:-1] + (3,))

    def _solve_one(self, arr: FloatArray, row: FloatArray, v: list[float], ref: list[float] | None) -> _Solution | None:
        """One quaternion (``row``; 4 floats ``v``; ``arr`` for messages) near ``ref`` in plain floats, or None."""
        pan, tilt, roll, cos_tilt, hs, hd, tot = self._branch_a_scalar(*v)
        if not (tot > 0 and math.isfinite(tot)):
            validate_quat(arr, "q")  # raises for NaN, inf, zero; else huge or tiny components: rescale, retry
            pan, tilt, roll, cos_tilt, hs, hd, tot = self._branch_a_scalar(*(row / np.max(np.abs(row))).tolist())
        return self._solve_scalar(pan, tilt, roll, cos_tilt, hs, hd, ref)

    def _near(self, near: npt.ArrayLike) -> list[float]:
        try:
            vals = np.asarray(near, dtype=float)
        except (TypeError, ValueError):
            vals = self._joints(near, "near")
        if vals.shape != (3,):
            self._joints(vals, "near")
            raise ValueError(f"near must have shape (3,) [pan, tilt, roll] rad; got shape {vals.shape}")
        ref: list[float] = vals.tolist()
        if not (math.isfinite(ref[0]) and math.isfinite(ref[1]) and math.isfinite(ref[2])):
            self._joints(vals, "near")
        return ref

    # -- unreachable targets ----------------------------------------------------------------
    def nearest_reachable(self, q: npt.ArrayLike) -> tuple[FloatArray, float]:
        """(joints (3,) rad, distance_rad) of the reachable orientation nearest the rotation ``q`` (4,) (w, x, y, z):
        projected Gauss-Newton on the joint box (docs/kinematics.md) from both branches and their turn
        neighbours. The distance is an upper bound, 0 (to rounding) when ``q`` is reachable."""
        u = validate_quat(q, "q").reshape(4)
        u = u / np.max(np.abs(u)); u = u / np.linalg.norm(u)  # noqa: E702 (scaled first: huge or tiny q)
        pan, tilt, roll, *_ = self._branch_a(u[None, :])
        base_a = np.array([pan[0], tilt[0], roll[0]])
        bases = [base_a, self.other_branch(base_a)]
        lo, hi = self.lower_rad, self.upper_rad
        mid = np.array([0.5 * (a + b) if (fa and fb) else (a if fa else (b if fb else 0.0))
                        for a, b, fa, fb in zip(self._lo, self._hi, self._lo_finite, self._hi_finite)])
        starts: list[FloatArray] = []
        for b in bases:
            start = b + _TWO_PI * np.round((mid - b) / _TWO_PI)
            starts.append(start)
            for i in range(3):
                for dk in (-1.0, 1.0):
                    s2 = start.copy()
                    s2[i] += dk * _TWO_PI
                    starts.append(s2)
        j = np.clip(np.array(starts), lo, hi)
        d = self._angle_to(j, u)
        eye = 1e-12 * np.eye(3)
        for _ in range(60):
            if d.min() < 1e-13:
                break
            e = self._world_error(j, u)                       # (S, 3)
            jac = self._jacobian(j)                            # (S, 3, 3)
            step = self._gn_step(jac, e, eye)
            # freeze joints at a limit whose step points outwards, and re-solve for the others
            active = ((j <= lo) & (step < 0)) | ((j >= hi) & (step > 0))
            if active.any():
                jac = np.where(active[:, None, :], 0.0, jac)
                step = np.where(active, 0.0, self._gn_step(jac, e, eye))
            new_j, new_d = j, d
            improved = np.zeros(len(j), dtype=bool)
            for scale in (1.0, 0.5, 0.25, 0.1, 0.03):
                cand = np.clip(j + scale * step, lo, hi)
                dc = self._angle_to(cand, u)
                better = (dc < new_d - 1e-15) & ~improved
                if better.any():
                    new_j = np.where(better[:, None], cand, new_j)
                    new_d = np.where(better, dc, new_d)
                    improved |= better
            if not improved.any():
                break
            gain = float(np.max(d - new_d))
            j, d = new_j, new_d
            if gain < 1e-12:  # every start has converged (or stalled)
                break
        i = int(np.argmin(d))
        return j[i].copy(), float(d[i])

    def _angle_to(self, joints: FloatArray, u: FloatArray) -> FloatArray:
        return quat_angle(self.forward(joints), u)

    def _world_error(self, joints: FloatArray, u: FloatArray) -> FloatArray:
        """Rotation vectors e (world frame) with target = exp(e) * R(joints)."""
        return quat_to_rotvec(quat_multiply(u, quat_conjugate(self.forward(joints))))

    @staticmethod
    def _jacobian(joints: FloatArray) -> FloatArray:
        """World-frame joint axes as columns (docs/kinematics.md), (S, 3, 3)."""
        p, t = joints[:, 0], joints[:, 1]
        sp, cp, st, ct = np.sin(p), np.cos(p), np.sin(t), np.cos(t)
        jac = np.zeros((len(joints), 3, 3))
        jac[:, 2, 0] = 1.0
        jac[:, 0, 1] = -sp
        jac[:, 1, 1] = cp
        jac[:, 0, 2] = cp * ct
        jac[:, 1, 2] = sp * ct
        jac[:, 2, 2] = -st
        return jac

    @staticmethod
    def _gn_step(jac: FloatArray, e: FloatArray, eye: FloatArray) -> npt.NDArray[np.floating]:
        jt = np.swapaxes(jac, 1, 2)
        a = jt @ jac + eye
        g = (jt @ e[:, :, None])
        return np.linalg.solve(a, g)[:, :, 0]

    def _raise_unreachable(self, u: npt.ArrayLike, index: int | None) -> NoReturn:
        u = np.array(u, dtype=float)
        where = "" if index is None else f" (path sample {index})"
        limits = self.limits_text()
        raise UnreachableError(f"orientation q = {np.round(u, 9).tolist()} (w, x, y, z){where} is unreachable "
                               f"within the joint limits (deg: {limits})", index=index,
                               nearest=lambda: self.nearest_reachable(u), describe=describe_nearest)

    def limits_text(self) -> str:
        """The joint limits for messages: ``pan [-720, 720], tilt [-120, 120], roll [-170, 170]`` (deg)."""
        return ", ".join(f"{n} [{math.degrees(lo):.4g}, {math.degrees(hi):.4g}]"
                         for n, lo, hi in zip(JOINT_NAMES, self._lo, self._hi))

    @classmethod
    def from_config(cls, config: GimbalConfig) -> GimbalKinematics:
        """The kinematics of a ``GimbalConfig`` (reads ``axis_list``: direction, zero_deg, min_deg, max_deg)."""
        axes = config.axis_list
        return cls(signs=tuple(a.direction for a in axes),
                   zero_offsets_rad=tuple(math.radians(a.zero_deg) for a in axes),
                   lower_rad=tuple(math.radians(a.min_deg) for a in axes),
                   upper_rad=tuple(math.radians(a.max_deg) for a in axes))


def describe_nearest(joints: Iterable[float], distance_rad: float) -> str:
    """The suffix of an :class:`UnreachableError` message: where the nearest reachable pose is."""
    return (f"; the nearest reachable orientation is {math.degrees(distance_rad):.3f} deg away, at joints "
            f"{_fmt_joints_deg(joints)}")


def keyhole_half_angle_rad(rate_rad_s: npt.ArrayLike, max_velocity_rad_s: npt.ArrayLike,
                           max_accel_rad_s2: npt.ArrayLike) -> float | FloatArray:
    """Half-angle (rad) of the cone around the pan axis that a constant-rate pass at ``|rate_rad_s|`` cannot
    enter within the pan joint's limits: max(asin(min(1, rate / v_max)), rate * sqrt(0.65 / a_max))
    (docs/gimbal-lock.md). Broadcasts (a float for scalars); ``ValueError`` for non-finite or <= 0 limits."""
    rate = np.abs(np.asarray(rate_rad_s, dtype=float))
    v = np.asarray(max_velocity_rad_s, dtype=float)
    a = np.asarray(max_accel_rad_s2, dtype=float)
    if not np.all(np.isfinite(rate)):
        raise ValueError(f"rate_rad_s must be finite; got {rate_rad_s!r}")
    if not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise ValueError(f"max_velocity_rad_s must be finite and > 0; got {max_velocity_rad_s!r}")
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise ValueError(f"max_accel_rad_s2 must be finite and > 0; got {max_accel_rad_s2!r}")
    out = np.maximum(np.arcsin(np.minimum(1.0, rate / v)), rate * np.sqrt(0.65 / a))
    return float(out) if out.ndim == 0 else out
