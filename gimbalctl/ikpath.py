"""The path solver behind ``GimbalKinematics.inverse`` of a batch: quaternions (N, 4) (w, x, y, z) -> joints (N, 3)
[pan, tilt, roll] rad, each sample the solution nearest the one before (the first nearest ``near``): the same choices
as solving one sample at a time. Vectorised by stretches inside cache-sized blocks with per-thread workspaces; a
short path sample by sample in plain floats. Branch A of a block (:func:`branch_a_block`) is shared with the
kinematics. The method and its measurements are in docs/kinematics.md."""

from __future__ import annotations

import math
import threading
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from gimbalctl.rotation import _tie_sign, validate_quat

if TYPE_CHECKING:
    from gimbalctl.kinematics import GimbalKinematics

__all__ = ["BLOCK", "SMALL", "branch_a_block", "solve_path"]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
_Solution = tuple[list[float], int]  # (joints [pan, tilt, roll], branch 0 = A / 1 = B)
_Runs = list[tuple[int, int, int]]  # (start, stop, turns k) of a row: the values there are row + 2 pi k
_TWO_PI = 2.0 * math.pi
_PI = math.pi
BLOCK = 8192  # samples per vectorised block (keeps the workspace in cache)
SMALL = 32  # paths up to this long go sample by sample: ~1.5 us a sample against the vector path's 35-50 us
_LOCAL = threading.local()  # per-thread workspace: branch A of one block (11 rows), branch B, steps (3 each)
_ABCD = np.array([[1.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 1.0], [1.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 1.0]])
_SIGN_B = np.array([[1.0], [-1.0], [1.0]])  # branch B = (pan + pi, pi - tilt, roll + pi) = _SIGN_B * A + pi


def branch_a_block(qq: FloatArray, r: FloatArray, full: bool = True) -> None:
    """Branch A (tilt in [-pi/2, pi/2]) of quaternions qq (m, 4), any norm, into the rows of r (11, m): 0 pan,
    1 tilt, 2 roll (pan and roll in (-2 pi, 2 pi), not wrapped), 3 |cos tilt|, 4 hs, 5 hd (the pole half angles:
    up, pan - roll = 2 hd; down, pan + roll = 2 hs), 6 s1 + s2 = 2 |q|^2, 7 s1, 8 n1 = sqrt(s1), 9 s2, 10 n2.
    Rows 3 and 6 only when ``full``."""
    w = qq[:, 0]
    abcd = r[7:11]
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        np.matmul(_ABCD, qq.T, out=abcd)  # exact: each row is one sum or difference of two components
        if not np.minimum.reduce(w) > 0:
            # canonical sign (w > 0, ties by x, y, z): q and -q then give bit-identical joints
            sgn = np.copysign(1.0, w)
            if np.count_nonzero(w) != w.shape[0]:
                sgn = np.where(w == 0, _tie_sign(qq[:, 1], qq[:, 2], qq[:, 3]), sgn)
            abcd *= sgn
        np.arctan2(abcd[1::2], abcd[0::2], out=r[4:6])  # hs = atan2(b, a), hd = atan2(d, c)
        abcd *= abcd
        abcd[0::2] += abcd[1::2]  # s1 = a^2 + b^2 (row 7), s2 = c^2 + d^2 (row 9)
        np.sqrt(r[7::2], out=r[8::2])  # n1, n2
        tilt = r[1]
        np.arctan2(r[10], r[8], out=tilt)
        tilt *= 2.0
        tilt -= 0.5 * np.pi
        np.add(r[4], r[5], out=r[0])
        np.subtract(r[4], r[5], out=r[2])
        if full:
            _cos_rows(r)


def _cos_rows(r: FloatArray) -> None:
    """Rows 6 (s1 + s2) and 3 (|cos tilt| = 2 n1 n2 / (s1 + s2)) of :func:`branch_a_block`."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        np.add(r[7], r[9], out=r[6])
        np.multiply(r[8], r[10], out=r[3])
        r[3] *= 2.0
        r[3] /= r[6]


def solve_path(kin: GimbalKinematics, arr: FloatArray, q: FloatArray, ref0: list[float] | None) -> FloatArray:
    """Greedy path solve of q (N, 4) (``arr``: the caller's array, for messages; ``ref0``: the joints the first
    sample is nearest, None: branch A in scipy's ranges): (N, 3). Raises as the sequential solve would: a bad
    quaternion (ValueError) before an unreachable sample (UnreachableError with its index)."""
    n = q.shape[0]
    if n <= SMALL:
        return _short(kin, arr, q, ref0)
    out = np.empty((n, 3))
    ws = getattr(_LOCAL, "ws", None)
    if ws is None:
        ws = _LOCAL.ws = np.empty((17, BLOCK))
    wl, limited, lo, hi, tol = kin._w, kin._limited, kin._lo, kin._hi, kin.pole_tol
    joints: list[float] = []
    branch, i, chunk = 0, 1, BLOCK
    for bs in range(0, n, BLOCK):
        be = min(n, bs + BLOCK)
        qq, r = q[bs:be], ws[:11, :be - bs]
        branch_a_block(qq, r, full=False)
        # all regular (|cos tilt| >= tol) and finite: from a lower bound (rounding is monotone), else row by row
        (s1, s2), (n1, n2) = np.maximum.reduce(r[7::2], axis=1).tolist(), np.minimum.reduce(r[8::2], axis=1).tolist()
        regular: BoolArray | None = None
        if not (n1 > 0 and n2 > 0 and s1 + s2 < math.inf and n1 * n2 * 2.0 / (s1 + s2) >= tol):
            _cos_rows(r)
            if not (r[6].min() > 0 and r[6].max() < math.inf):
                validate_quat(arr, "q")  # zero quaternions raise
                qq = qq / np.max(np.abs(qq), axis=1, keepdims=True)  # huge or tiny components
                branch_a_block(qq, r)
            regular = r[3] >= tol
        blk = (arr, out, r, qq, bs)
        if bs == 0:
            joints, branch = _sample(kin, blk, 0, ref0)
        while i < be:
            end = min(be, i + chunk)
            m, s0, s1_ = end - i, i - bs, end - bs
            sq = r[0:3, s0:s1_]
            if branch:
                sq = np.multiply(sq, _SIGN_B, out=ws[11:14, :m])
                sq += _PI
            # hypothesis: the same branch along the stretch, each joint turn-unwrapped from the previous joints
            (f0, l0), (f1, l1), (f2, l2) = (sq[:, ::m - 1] if m > 1 else sq[:, (0, 0)]).tolist()
            p0, p1, p2 = joints
            k0 = [round((p0 - f0) / _TWO_PI), round((p1 - f1) / _TWO_PI), round((p2 - f2) / _TWO_PI)]
            kl, runs = k0, dict[int, _Runs]()  # runs: the rows that wrap inside the stretch
            if m > 1:
                steps = ws[14:17, :m - 1]
                np.subtract(sq[:, 1:], sq[:, :-1], out=steps)
                np.abs(steps, out=steps)
                d0, d1, d2 = np.maximum.reduce(steps, axis=1).tolist()
                wrap = (0.0, 0.0)
                if d0 > _PI or d2 > _PI:
                    d0, d2, kl, wrap = _unwrap(sq, steps, k0, runs, d0, d2)
            else:
                d0 = d1 = d2 = 0.0
            # the largest steps, the first one included; the steps of sq and of sq + 2 pi k differ by rounding
            # only: a margin of a few ulps keeps the bounds conservative
            c0, c1, c2 = _TWO_PI * k0[0], _TWO_PI * k0[1], _TWO_PI * k0[2]
            big = _TWO_PI * max(abs(k0[0]), abs(k0[1]), abs(k0[2]), abs(kl[0]), abs(kl[2])) + 10.0
            d0 = max(abs(f0 + c0 - p0), d0 + 1e-15 * big)
            d1 = max(abs(f1 + c1 - p1), d1 + 1e-15 * big)
            d2 = max(abs(f2 + c2 - p2), d2 + 1e-15 * big)
            # the other branch differs by pi in pan and roll: a lower bound on its cost; where it exceeds the
            # upper bound on the cost of staying, every sample stays (the sequential solve decides alike)
            cost_ub = (d0 * d0) * wl[0] + (d1 * d1) * wl[1] + (d2 * d2) * wl[2]
            bound_lb = max(_PI - d0, 0.0) ** 2 * wl[0] + max(_PI - d2, 0.0) ** 2 * wl[2]
            sure = (cost_ub < bound_lb or (branch == 0 and cost_ub == bound_lb)) and (
                regular is None or bool(regular[s0:s1_].all()))
            dst = out[i:end].T  # the hypothesis, into the result (the samples after a failure are solved again)
            np.add(sq, np.array([[c0], [c1], [c2]]), out=dst)
            for j, run in runs.items():
                for a, b, k in run[1:]:  # after a wrap
                    np.add(sq[j, a:b], _TWO_PI * k, out=dst[j, a:b])
            if sure and limited and m > 1:
                sure = _within(dst, steps, wrap, (f0 + c0, f1 + c1, f2 + c2),
                               (l0 + _TWO_PI * kl[0], l1 + _TWO_PI * kl[1], l2 + _TWO_PI * kl[2]), 1e-15 * big,
                               limited, lo, hi)
            if sure:
                joints = [l0 + _TWO_PI * kl[0], l1 + _TWO_PI * kl[1], l2 + _TWO_PI * kl[2]]
                i, chunk = end, min(BLOCK, chunk * 4)
                continue
            f = _stretch_end(kin, dst, joints, branch, r, s0, s1_, regular)
            if f:
                joints = dst[:, f - 1].tolist()
            if f == m:
                i, chunk = end, min(BLOCK, chunk * 4)
                continue
            joints, branch = _sample(kin, blk, i + f, joints)
            i = i + f + 1
            if f < 4:
                # dense trouble: a few samples one by one before trying a vector stretch again
                stop = min(be, i + 16)
                while i < stop:
                    joints, branch = _sample(kin, blk, i, joints)
                    i += 1
                chunk = 32
            else:
                chunk = min(BLOCK, max(32, 2 * f))
    return out


def _unwrap(sq: FloatArray, steps: FloatArray, k0: list[int], runs: dict[int, _Runs], d0: float,
            d2: float) -> tuple[float, float, list[int], tuple[float, float]]:
    """The pan and roll rows of a stretch (sq (3, m); steps: its absolute steps (3, m - 1)) that wrap inside it (a
    step over pi): into ``runs`` each one's (start, stop, k), k0[j] turns at the start and at each wrap the whole
    turns that follow the value before, as the sequential solve does (k exact); their steps there are set to 0.
    Returns the largest pan and roll steps after the unwrap, the turns at the end, and the sums of the pan and
    roll steps at the wraps after the unwrap."""
    tt = np.argmax(steps[0::2], axis=1).tolist()
    at = {j: [t] for j, d, t in ((0, d0, tt[0]), (2, d2, tt[1])) if d > _PI}
    for j, (t,) in at.items():
        steps[j, t] = 0.0
    rest = np.maximum.reduce(steps[0::2], axis=1).tolist()
    if rest[0] > _PI or rest[1] > _PI:  # more than one wrap in a row
        rj, cols = (steps[0::2] > _PI).nonzero()
        for j, t in zip((2 * rj).tolist(), cols.tolist()):
            at.setdefault(j, []).append(t)
            steps[j, t] = 0.0
        rest = np.maximum.reduce(steps[0::2], axis=1).tolist()
    kl, big, total, m = list(k0), [rest[0], 0.0, rest[1]], [0.0, 0.0, 0.0], sq.shape[1]
    for j, ts in at.items():
        a, k, run = 0, k0[j], []
        for t in (sorted(ts) if len(ts) > 1 else ts):
            v0, v1 = sq[j, t:t + 2].tolist()
            k1 = k + round((v0 - v1) * (1.0 / _TWO_PI))
            step = abs((v1 + _TWO_PI * k1) - (v0 + _TWO_PI * k))  # the step, unwrapped
            big[j], total[j] = max(big[j], step), total[j] + step
            run.append((a, t + 1, k))
            a, k = t + 1, k1
        run.append((a, m, k))
        runs[j], kl[j] = run, k
    return (big[0] if 0 in at else d0), (big[2] if 2 in at else d2), kl, (total[0], total[2])


def _within(seq: FloatArray, steps: FloatArray, wrap: tuple[float, float], first: tuple[float, float, float],
            last: tuple[float, float, float], margin: float, limited: list[int], lo: list[float],
            hi: list[float]) -> bool:
    """Every limited joint of the stretch hypothesis seq (3, m) within its limits: first from the total variation
    (the sum of the absolute steps, those at the wraps in ``wrap``, each step's rounding in ``margin``): a value
    v_i is at most (v_0 + v_last + total) / 2 and at least (v_0 + v_last - total) / 2; else the exact range."""
    m = seq.shape[1]
    tv = np.add.reduce(steps, axis=1).tolist()
    tv[0] += wrap[0]
    tv[2] += wrap[1]
    for j in limited:
        half = 0.5 * (tv[j] * (1.0 + 1e-9) + m * margin) + 1e-12
        mid = 0.5 * (first[j] + last[j])
        if not lo[j] <= mid - half <= mid + half <= hi[j]:
            mn, mx = np.minimum.reduce(seq, axis=1).tolist(), np.maximum.reduce(seq, axis=1).tolist()
            return all(lo[j] <= mn[j] <= mx[j] <= hi[j] for j in limited)
    return True


def _stretch_end(kin: GimbalKinematics, seq: FloatArray, joints: list[float], branch: int, r: FloatArray, s0: int,
                 s1: int, regular: BoolArray | None) -> int:
    """The first sample of a stretch (seq (3, m): the hypothesis, branch kept and turn-unwrapped) where the
    sequential solve would choose otherwise (a branch switch, a limit, a pole), m if none: the exact check."""
    m = seq.shape[1]
    wl, wcol = kin._w, (None if kin._w == [1.0, 1.0, 1.0] else kin.weights[:, None])
    dif = np.empty((3, m))
    np.subtract(seq[:, 0], joints, out=dif[:, 0])
    np.subtract(seq[:, 1:], seq[:, :-1], out=dif[:, 1:])
    ok = np.ones(m, dtype=bool) if regular is None else regular[s0:s1].copy()
    for j in kin._limited:
        ok &= (seq[j] >= kin._lo[j]) & (seq[j] <= kin._hi[j])
    dd = dif * dif if wcol is None else dif * dif * wcol
    cost_same = dd[0] + dd[1] + dd[2]
    e = np.maximum(_PI - np.abs(dif[0::2]), 0.0) ** 2
    if wcol is not None:
        e *= wcol[0::2]
    bound = e[0] + e[1]
    unsure = ok & ((cost_same > bound) if branch == 0 else (cost_same >= bound))
    if unsure.any():
        idx = np.flatnonzero(unsure)
        if branch == 0:
            ob = (r[0, s0:s1][idx] + _PI, _PI - r[1, s0:s1][idx], r[2, s0:s1][idx] + _PI)
        else:
            ob = (r[0, s0:s1][idx], r[1, s0:s1][idx], r[2, s0:s1][idx])
        cost_other = np.zeros(idx.shape[0])
        for j in range(3):
            ref = seq[j][idx] - dif[j][idx]
            c = kin._copy_vec(ob[j], ref, j)
            cost_other += wl[j] * (c - ref) ** 2
        cost_other = np.where(np.isnan(cost_other), np.inf, cost_other)
        cs = cost_same[idx]
        ok[idx] = (cs <= cost_other) if branch == 0 else (cs < cost_other)
    return m if ok.all() else int(np.argmin(ok))


def _sample(kin: GimbalKinematics, blk: tuple[FloatArray, FloatArray, FloatArray, FloatArray, int], i: int,
            ref: list[float] | None) -> _Solution:
    """Sample i of :func:`solve_path` in plain floats; blk = (arr, out, branch A rows, q rows, block start)."""
    arr, out, r, qq, bs = blk
    pan, tilt, roll, _, hs, hd, _, s1, n1, s2, n2 = r[:, i - bs].tolist()
    tot = s1 + s2
    res = kin._solve_scalar(pan, tilt, roll, n1 * n2 * 2.0 / tot if tot > 0 else math.nan, hs, hd, ref)
    if res is None:
        validate_quat(arr, "q")  # a bad quaternion further on is reported first
        kin._raise_unreachable(qq[i - bs], i)
    out[i] = res[0]
    return res


def _short(kin: GimbalKinematics, arr: FloatArray, q: FloatArray, ref: list[float] | None) -> FloatArray:
    """:func:`solve_path` of a short path, sample by sample in plain floats. The common sample (w > 0, regular,
    branch A within the limits and nearer than branch B can be) inline, with the arithmetic of
    ``_branch_a_scalar`` and ``_solve_scalar`` (the same answers, bit for bit); any other by those two."""
    rows = []
    branch_a, solve, tol, tp, sqrt, atan2 = kin._branch_a_scalar, kin._solve_scalar, kin.pole_tol, _TWO_PI, \
        math.sqrt, math.atan2
    (lo0, lo1, lo2), (hi0, hi1, hi2), (w0, w1, w2) = kin._lo, kin._hi, kin._w
    for i, v in enumerate(q.tolist()):
        w, x, y, z = v
        if w > 0 and ref is not None:
            a, b, c, d = w - y, x + z, y + w, z - x
            s1, s2 = a * a + b * b, c * c + d * d
            tot = s1 + s2
            n1, n2 = sqrt(s1), sqrt(s2)
            if 0 < tot < math.inf and 2.0 * n1 * n2 / tot >= tol:
                tilt = 2.0 * atan2(n2, n1) - 0.5 * _PI
                hs, hd = atan2(b, a), atan2(d, c)
                pan, roll = hs + hd, hs - hd
                r0, r1, r2 = ref
                a0, a1 = pan + tp * round((r0 - pan) / tp), tilt + tp * round((r1 - tilt) / tp)
                a2 = roll + tp * round((r2 - roll) / tp)
                e0, e2 = abs(a0 - r0), abs(a2 - r2)
                if (lo0 <= a0 <= hi0 and lo1 <= a1 <= hi1 and lo2 <= a2 <= hi2 and e0 < _PI and e2 < _PI
                        and w0 * (a0 - r0) ** 2 + w1 * (a1 - r1) ** 2 + w2 * (a2 - r2) ** 2 + 1e-9
                        < w0 * (_PI - e0) ** 2 + w2 * (_PI - e2) ** 2):
                    rows.append(ref := [a0, a1, a2])
                    continue
        pan, tilt, roll, cos_tilt, hs, hd, tot = branch_a(*v)
        if tot > 0 and tot < math.inf:
            res = solve(pan, tilt, roll, cos_tilt, hs, hd, ref)
        else:
            res = kin._solve_one(arr, q[i], v, ref)
        if res is None:
            validate_quat(arr, "q")  # a bad quaternion further on is reported first
            kin._raise_unreachable(q[i], i)
        rows.append(ref := res[0])
    return np.array(rows, dtype=float).reshape(-1, 3)
