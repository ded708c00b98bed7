"""The joint path of an exact orientation path: IK along it (branch and turn continuity, the caller's
start joints), refined until the cubic Hermite joint path is accurate (joint steps <= 2 deg, midpoints
within 1e-5 rad of the exact IK), in pieces so that long paths keep bounded temporaries; the path
parameter s and the exact Hermite tangents dq/ds. Joints [pan, tilt, roll] rad; quaternions (w, x, y, z).
Rules: docs/planning.md (Joint path).
"""

from __future__ import annotations

import logging
import math
from typing import cast

import numpy as np

from gimbalctl import rotation as rt
from gimbalctl.errors import UnreachableError
from gimbalctl.kinematics import GimbalKinematics
from gimbalctl.planning.paths import OrientationPath
from gimbalctl.planning.types import BoolArray, FloatArray, IntArray

log = logging.getLogger("gimbalctl.planning.jointpath")

__all__ = ["parameter_and_tangents", "MAX_JOINT_STEP", "MIDPOINT_TOL"]

MAX_JOINT_STEP = math.radians(2.0)       # joint path nodes: <= 2 deg of any joint apart (refined near the pole)
MIDPOINT_TOL = 1e-5                      # rad: Hermite joint path vs exact IK at interval midpoints
_MAX_JOINT_STEP, _MIDPOINT_TOL = MAX_JOINT_STEP, MIDPOINT_TOL


def parameter_and_tangents(path: OrientationPath, kk: IntArray, hh: FloatArray, quats: FloatArray,
                           joints: FloatArray, *, keep: bool = False) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Path parameter s (n,) and per-interval Hermite tangents m0, m1 (n-1, 3) = dq/ds at both ends.

    Orientation-path intervals (both nodes with kk >= 0): s advances by the change of k + h and the
    tangent is J^-1 omega with omega = 2 vec(dq/dh q*) from a central difference in h on the exact path
    (evaluated on the interval's own segment, so corners at waypoints are respected). Bridge intervals
    (a node with kk = -1): straight joint lines, s advances by the joint distance, exact tangent.
    ``keep``: remember the result on ``path`` (paths up to _KEEP_NODES nodes), so a later call with the
    same nodes (the planner's, after a refinement that ended on them) returns copies of it.
    """
    key = (kk.tobytes(), hh.tobytes(), joints.tobytes()) if len(kk) <= _KEEP_NODES else None
    kept = path.kept_tangents
    if key is not None and kept is not None and kept[0] == key:
        return kept[1].copy(), kept[2].copy(), kept[3].copy()
    s, m0, m1 = _parameter_and_tangents(path, kk, hh, quats, joints)
    if keep and key is not None:
        path.kept_tangents = (key, s, m0, m1)
    return s, m0, m1


_KEEP_NODES = 65536


def _parameter_and_tangents(path: OrientationPath, kk: IntArray, hh: FloatArray, quats: FloatArray,
                            joints: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    on_path = kk >= 0
    path_iv = on_path[:-1] & on_path[1:]
    seg = kk[1:].copy()                               # an interval belongs to its right node's segment
    h_left = np.where(kk[:-1] == kk[1:], hh[:-1], 0.0)
    h_right = hh[1:]
    dq = np.diff(joints, axis=0)
    ds = np.where(path_iv, h_right - h_left, np.linalg.norm(dq, axis=1))
    ds = np.maximum(ds, 1e-15)
    s = np.concatenate([[0.0], np.cumsum(ds)])
    m0 = dq / ds[:, None]                             # the straight line; the path's tangents replace it below
    del dq
    m1 = m0.copy()
    for c0 in range(0, len(path_iv), _TANGENT_BLOCK):         # in blocks: bounded temporaries
        c1 = c0 + _TANGENT_BLOCK
        _path_tangents(path, c0 + np.flatnonzero(path_iv[c0:c1]), seg, h_left, h_right, quats, joints, m0, m1)
    return s, m0, m1


_TANGENT_BLOCK = 65536


def _path_tangents(path: OrientationPath, idx: IntArray, seg: IntArray, h_left: FloatArray, h_right: FloatArray,
                   quats: FloatArray, joints: FloatArray, m0: FloatArray, m1: FloatArray) -> None:
    """m0, m1 (the straight line on entry) of the orientation-path intervals idx, in place (see
    :func:`parameter_and_tangents`)."""
    if len(idx):
        k2 = np.concatenate([seg[idx], seg[idx]])
        j2 = np.concatenate([joints[idx], joints[idx + 1]])
        if path.ctrl is None:                 # slerp q0 exp(h l): omega = 2 q0 l q0*, constant per segment
            omega = path.slerp_omega()[k2]
        else:
            eps = 1e-6
            h2 = np.concatenate([h_left[idx], h_right[idx]])
            qc = np.concatenate([quats[idx], quats[idx + 1]])    # the path at the nodes
            qp = path.evaluate(k2, h2 + eps)
            qm = path.evaluate(k2, h2 - eps)
            qp = np.where(np.sum(qp * qc, axis=1, keepdims=True) < 0, -qp, qp)
            qm = np.where(np.sum(qm * qc, axis=1, keepdims=True) < 0, -qm, qm)
            qdot = (qp - qm) / (2 * eps)
            omega = rt.angular_velocity(qc, qdot)
        rates = GimbalKinematics.joint_rates(j2, omega)      # NaN at the pole: the line is used there
        m = len(idx)
        t0, t1 = rates[:m], rates[m:]
        bad0 = cast(BoolArray, np.isnan(t0).any(axis=1))     # (m,): the rows are 2-D
        bad1 = cast(BoolArray, np.isnan(t1).any(axis=1))
        m0[idx] = np.where(bad0[:, None], m0[idx], t0)
        m1[idx] = np.where(bad1[:, None], m1[idx], t1)


def _solve_tagged(kinematics: GimbalKinematics, quats: FloatArray, near: FloatArray, kk: IntArray) -> FloatArray:
    """IK of a run of path samples; an UnreachableError gets ``segment`` = the segment of the sample that
    has no solution (a refined sample can graze a limit that the coarse reachability check missed)."""
    try:
        return np.asarray(kinematics.inverse(quats, near=near), dtype=float).reshape(-1, 3)
    except UnreachableError as err:
        index = getattr(err, "index", None)
        if index is not None and 0 <= index < len(kk) and kk[index] >= 0:
            err.segment = int(kk[index])
        raise


_PIECE_NODES = 4096                      # refine a long path in pieces of about this many coarse nodes


def _build_joint_path(path: OrientationPath, kk: IntArray, hh: FloatArray, kinematics: GimbalKinematics,
                      near: FloatArray, quats0: FloatArray | None = None) -> tuple[FloatArray, FloatArray, IntArray,
                                                                                   FloatArray]:
    """:func:`_refine_piece` of a long path in pieces cut at waypoint nodes (h = 1), each continuing the IK
    from the joints the previous one ended at (its last node is the next one's first, dropped there):
    refinement is per interval, so the temporaries stay bounded by the piece, not the path."""
    n = len(kk)
    ends = np.flatnonzero(hh == 1.0)
    cuts = [0]
    while True:
        j = int(np.searchsorted(ends, cuts[-1] + _PIECE_NODES))
        if j >= len(ends) or ends[j] >= n - 1 - _PIECE_NODES // 2:
            break
        cuts.append(int(ends[j]))
    cuts.append(n - 1)
    if len(cuts) == 2:
        return _refine_piece(path, kk, hh, kinematics, near, quats0)
    Qs, J, K, H = [], [], [], []
    cur = near
    for i, (a, b) in enumerate(zip(cuts[:-1], cuts[1:])):
        q_, j_, k_, h_ = _refine_piece(path, kk[a:b + 1], hh[a:b + 1], kinematics, cur,
                                       None if quats0 is None else quats0[a:b + 1])
        cur = j_[-1]
        d = 0 if i == 0 else 1
        Qs.append(q_[d:])
        J.append(j_[d:])
        K.append(k_[d:])
        H.append(h_[d:])
    return np.concatenate(Qs), np.concatenate(J), np.concatenate(K), np.concatenate(H)


def _refine_piece(path: OrientationPath, kk: IntArray, hh: FloatArray, kinematics: GimbalKinematics,
                  near: FloatArray, quats0: FloatArray | None = None) -> tuple[FloatArray, FloatArray, IntArray,
                                                                               FloatArray]:
    """Evaluate, solve IK as a path, and refine until the joint path is accurate.

    Intervals are bisected/subdivided while (a) any joint steps more than _MAX_JOINT_STEP or (b) the cubic
    Hermite joint path (exact Jacobian tangents) misses the IK solution of the exact orientation at the
    interval midpoint by more than _MIDPOINT_TOL rad (the cubic Hermite error peaks near the midpoint).
    A jump that survives a 1e-7 gap in h is left alone: the IK had to switch branch there (joint limits);
    it is bridged later by a joint-space line. Returns quats, joints, kk, hh.
    """
    quats = path.evaluate(kk, hh) if quats0 is None else quats0
    for _ in range(8):
        joints = _solve_tagged(kinematics, quats, near, kk)
        if len(joints) < 2:
            return quats, joints, kk, hh
        h_prev = np.where(kk[:-1] == kk[1:], hh[:-1], 0.0)
        gap = hh[1:] - h_prev
        step = np.abs(np.diff(joints, axis=0)).max(axis=1)
        splittable = gap > 1e-7
        reps_iv = np.where(step > _MAX_JOINT_STEP * 1.0001,
                           np.minimum(np.ceil(step / _MAX_JOINT_STEP), 400), 1).astype(int)
        reps_iv[~splittable] = 1
        if not (reps_iv > 1).any():
            # midpoint accuracy of the Hermite joint path
            hm = h_prev + 0.5 * gap
            k2 = np.empty(2 * len(kk) - 1, dtype=kk.dtype)
            q2 = np.empty((2 * len(kk) - 1, 4))
            k2[0::2], q2[0::2] = kk, quats
            k2[1::2], q2[1::2] = kk[1:], path.evaluate(kk[1:], hm)
            j2 = _solve_tagged(kinematics, q2, near, k2)
            _, m0, m1 = parameter_and_tangents(path, kk, hh, quats, joints, keep=True)
            herm = 0.5 * (joints[:-1] + joints[1:]) + gap[:, None] * (m0 - m1) / 8.0
            err = np.abs(herm - j2[1::2]).max(axis=1)
            err = np.where(np.isfinite(err), err, np.inf)
            reps_iv = np.where((err > _MIDPOINT_TOL) & splittable, 2, 1)
            if not (reps_iv > 1).any():
                return quats, joints, kk, hh
        reps = np.ones(len(kk), dtype=int)
        reps[1:] = reps_iv
        start = np.concatenate([[hh[0]], h_prev])          # the h each group starts from (exclusive)
        grp = np.repeat(np.arange(len(kk)), reps)
        first = np.cumsum(reps) - reps
        j = np.arange(len(grp)) - first[grp] + 1            # 1..reps within each group
        frac = j / reps[grp]
        hh = np.where(reps[grp] > 1, start[grp] + (hh[grp] - start[grp]) * frac, hh[grp])
        kk = kk[grp]
        split = reps[grp] > 1                            # the nodes of split intervals (new h): evaluated
        quats = quats[grp]
        if split.any():
            quats[split] = path.evaluate(kk[split], hh[split])
    joints = _solve_tagged(kinematics, quats, near, kk)
    log.debug("joint path refinement stopped after 8 rounds")
    return quats, joints, kk, hh


