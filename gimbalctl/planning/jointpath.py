"""The joint path of an orientation path: IK along it (branch and turn continuity), refinement until the
cubic Hermite joint path is accurate, and the joint-space pieces where the requested path cannot be
followed: segments that leave the joint limits, IK branch switches forced by the limits, and the keyhole
detours of a lock policy that asks for them. Every such piece is recorded as a
:class:`~gimbalctl.planning.types.Bridge` with its deviation from the requested path.

Joints (..., 3) = [pan, tilt, roll] rad; quaternions scalar-first (w, x, y, z). Rules: docs/planning.md.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from gimbalctl import lock as _lock
from gimbalctl.errors import GimbalLockRefused, UnreachableError
from gimbalctl.kinematics import JOINT_NAMES, GimbalKinematics, tilt_sheet
from gimbalctl.planning.paths import MIN_INTERVALS as _MIN_INTERVALS
from gimbalctl.planning.paths import OrientationPath, initial_samples
from gimbalctl.planning.refine import MAX_JOINT_STEP, _build_joint_path, parameter_and_tangents
from gimbalctl.planning.types import (
    BRIDGE_NEGLIGIBLE_DEG,
    BoolArray,
    Bridge,
    FloatArray,
    IntArray,
    Waypoint,
    seg_name,
    wp_ref,
)

log = logging.getLogger(__name__)

__all__ = ["Findings", "build_joint_path", "joint_path", "parameter_and_tangents", "fit_turns", "check_waypoints",
           "check_joint_waypoints"]

_MAX_JOINT_STEP = MAX_JOINT_STEP        # joint path nodes: <= 2 deg of any joint apart (refined near the pole)
_DEV_SUB = 8                             # deviation: line and reference path refined 8x (<= 0.25 deg)
_SAME_JOINTS_RAD = 1e-9                  # a joint segment shorter than this (rad, every joint) is a hold

#: (a, b, kind, info): path nodes a..b replaced by a joint-space line; kind "limit" (info: the segment and
#: its first unreachable node) or "lock" (a keyhole detour, info None)
_Run = tuple[int, int, str, tuple[int, int] | None]


@dataclass
class Findings:
    """What the joint-path stage found (collected while planning, frozen into the PlanReport)."""

    notes: list[str] = field(default_factory=list)
    bridges: list[Bridge] = field(default_factory=list)
    avoided: bool = False
    max_deviation_rad: float = 0.0

    def bridge(self, segment: int | None, kind: Literal["limit", "branch", "detour"], dev_rad: float,
               note: str, *, note_it: bool = True) -> None:
        if note_it:
            self.notes.append(note)
        self.bridges.append(Bridge(segment, kind, float(dev_rad), note))
        self.max_deviation_rad = max(self.max_deviation_rad, float(dev_rad))

    def mark(self) -> tuple[int, int]:
        return len(self.notes), len(self.bridges)

    def rollback(self, mark: tuple[int, int]) -> None:
        del self.notes[mark[0]:]
        del self.bridges[mark[1]:]


def _fmt_joints(j: Iterable[float]) -> str:
    return "(" + ", ".join(f"{n} {math.degrees(float(v)):.1f}" for n, v in zip(JOINT_NAMES, j)) + ") deg"


def _branch_candidates(kinematics: GimbalKinematics, quat: FloatArray, near: FloatArray) -> list[FloatArray]:
    """IK solutions of one orientation near `near`: the nearest one and its other branch
    (pan + pi, pi - tilt, roll + pi), each turn-unwrapped to `near`, filtered by the joint limits."""
    a = np.asarray(kinematics.inverse(quat[None], near=near), dtype=float).reshape(3)
    b = GimbalKinematics.other_branch(a, near)
    out = [a]
    if bool(np.all(kinematics.within_limits(b))):
        out.append(b)
    return out


def check_joint_waypoints(wps: Sequence[Waypoint], kinematics: GimbalKinematics) -> None:
    """UnreachableError naming the first joint waypoint (index and label) outside the joint limits, with the
    joint, its value and its limits in degrees."""
    for i, w in enumerate(wps):
        if w.joints is None:
            continue
        j = np.asarray(w.joints, dtype=float)
        lo, hi = kinematics.lower_rad, kinematics.upper_rad
        bad = [f"{n} {math.degrees(float(v)):.6g} deg is outside its limits [{math.degrees(a):.4g}, "
               f"{math.degrees(b):.4g}] deg" for n, v, a, b in zip(JOINT_NAMES, j, lo, hi)
               if not a - 1e-9 <= v <= b + 1e-9]                 # 1e-9 rad: a limit written in degrees
        if not bad:
            continue
        err = UnreachableError(f"{wp_ref(wps, i)}: joints {_fmt_joints(j)}: {'; '.join(bad)}", index=i)
        err.waypoint = i
        raise err


def check_waypoints(Q: FloatArray, wps: Sequence[Waypoint], kinematics: GimbalKinematics) -> None:
    """UnreachableError naming the first waypoint (index and label) whose orientation has no IK solution
    within the joint limits, with the distance of the nearest reachable orientation to THAT waypoint. Joint
    waypoints are checked by :func:`check_joint_waypoints` (their joints are a solution)."""
    ok = np.asarray(kinematics.reachable(Q), dtype=bool).reshape(-1)
    ok |= np.array([w.joints is not None for w in wps], dtype=bool)
    bad = np.flatnonzero(~ok)
    if not len(bad):
        return
    i = int(bad[0])
    q = np.array(Q[i], dtype=float)
    more = f" (and {len(bad) - 1} more waypoint(s): {[int(b) + 1 for b in bad[1:]]})" if len(bad) > 1 else ""

    def describe(joints: Iterable[float], dist: float) -> str:
        return (f"; the nearest reachable orientation is {math.degrees(dist):.3f} deg away from it, at joints "
                f"{_fmt_joints(joints)}")

    err = UnreachableError(
        f"{wp_ref(wps, i)}: orientation q = {np.round(q, 9).tolist()} (w, x, y, z) is unreachable "
        f"within the joint limits (deg: {kinematics.limits_text()}){more}", index=i,
        nearest=lambda: kinematics.nearest_reachable(q), describe=describe)
    err.waypoint = i
    raise err


def _violated_joints(kinematics: GimbalKinematics, q: FloatArray, ref: FloatArray) -> list[str]:
    """Names of the joints whose limits the orientation q (4,) breaks, for the IK branch nearest ref."""
    base = np.asarray(GimbalKinematics(lower_rad=(-math.inf,) * 3, upper_rad=(math.inf,) * 3)
                      .inverse(q, near=ref), dtype=float)
    best = None
    for c in (base, GimbalKinematics.other_branch(base, ref)):
        lo, hi = kinematics.lower_rad, kinematics.upper_rad
        # a joint is violated when no whole-turn copy of it fits its limits
        k_lo = np.ceil((lo - c) / (2 * math.pi))
        k_hi = np.floor((hi - c) / (2 * math.pi))
        viol = [JOINT_NAMES[j] for j in range(3) if np.isfinite(lo[j]) or np.isfinite(hi[j])
                if not k_lo[j] <= k_hi[j]]
        cost = float(np.sum((c - ref) ** 2))
        if viol and (best is None or (len(viol), cost) < best[0]):
            best = ((len(viol), cost), viol)
    return best[1] if best else []




def _line_deviation(kinematics: GimbalKinematics, je: FloatArray, jx: FloatArray,
                    ref_quats: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """Interior samples (m-1, 3) of the straight joint line je -> jx (<= _MAX_JOINT_STEP apart), their
    orientations, and the largest orientation deviation (rad) of the line from the requested path
    through ref_quats (R, 4): the largest, over the line refined to <= 0.25 deg joint steps, of the
    angle to the nearest point of the path (its samples refined _DEV_SUB times by normalised lerp,
    which stays on the great arc between two samples), so it is accurate to ~0.1 deg."""
    m = max(_MIN_INTERVALS, int(math.ceil(float(np.abs(jx - je).max()) / _MAX_JOINT_STEP)))
    lam = np.linspace(0.0, 1.0, m + 1)[1:-1, None]
    jd = je + lam * (jx - je)
    qd = np.asarray(kinematics.forward(jd), dtype=float).reshape(-1, 4)
    if not len(jd):
        return jd, qd, 0.0
    fine = np.linspace(0.0, 1.0, _DEV_SUB * m + 1)[1:-1, None]
    qf = np.asarray(kinematics.forward(je + fine * (jx - je)), dtype=float).reshape(-1, 4)
    r0, r1 = ref_quats[:-1], ref_quats[1:]
    r1 = np.where(np.sum(r0 * r1, axis=1, keepdims=True) < 0, -r1, r1)
    t = np.linspace(0.0, 1.0, _DEV_SUB + 1)[:-1, None, None]
    ref = (r0[None] * (1 - t) + r1[None] * t).reshape(-1, 4)
    ref = np.vstack([ref, ref_quats[-1:]])
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    # |<q, r>| largest = angle smallest (in chunks: the product can be large)
    best = np.empty(len(qf))
    for c in range(0, len(qf), 512):
        best[c:c + 512] = np.abs(qf[c:c + 512] @ ref.T).max(axis=1)
    dev = 2.0 * np.arccos(np.clip(best, -1.0, 1.0))
    return jd, qd, float(dev.max())


def _limit_runs(kk: IntArray, hh: FloatArray, quats0: FloatArray, kinematics: GimbalKinematics,
                forced: Iterable[int] = ()) -> list[tuple[int, int, int, int]]:
    """Segments whose orientation path leaves the joint limits between (reachable) waypoints: runs
    (a, b, k) of the nodes a..b strictly inside segment k, whose entry a-1 and exit b+1 are the waypoints.
    ``forced``: segments known to leave the limits between these samples (found during refinement)."""
    reach = np.asarray(kinematics.reachable(quats0), dtype=bool)
    segments = {int(v) for v in kk[~reach]} | {int(k) for k in forced}
    out = []
    for k in sorted(segments):
        idx = np.flatnonzero(kk == k)
        a = int(idx[0]) + 1 if (idx[0] == 0 and hh[idx[0]] == 0.0) else int(idx[0])
        b = int(idx[-1]) - 1
        first_bad = int(idx[np.argmin(reach[idx])]) if not reach[idx].all() else int(idx[len(idx) // 2])
        out.append((a, b, k, first_bad))
    return out


def fit_turns(path: OrientationPath, kk: IntArray, hh: FloatArray, kinematics: GimbalKinematics,
              near: FloatArray, found: Findings) -> FloatArray:
    """Start turn of a multi-turn joint (pan) chosen so the whole path fits its limits, when it can.

    The IK unwraps pan along the path from ``near``; a sweep of more turns than fit above (or below)
    the start would hit a pan limit and need a full-turn joint-space unwind mid-path (a 180-degree
    deviation). When the path's pan span fits the limit range, shift the start by whole turns (the
    fewest) so it fits: the path then starts a turn away from ``near`` (the controller's pre-move does
    the unwind, at rest, before the path) and is followed exactly. Returns the (possibly shifted) seed.
    """
    lo, hi = float(kinematics.lower_rad[0]), float(kinematics.upper_rad[0])
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi - lo < 2 * math.pi:
        return near
    free = GimbalKinematics(lower_rad=(-math.inf, kinematics.lower_rad[1], kinematics.lower_rad[2]),
                            upper_rad=(math.inf, kinematics.upper_rad[1], kinematics.upper_rad[2]),
                            weights=kinematics.weights, pole_tol=kinematics.pole_tol)
    try:
        pan = np.asarray(free.inverse(path.evaluate(kk, hh), near=near), dtype=float)[:, 0]
    except UnreachableError:                     # tilt/roll limits: handled (and reported) later
        return near
    pmin, pmax = float(pan.min()), float(pan.max())
    tol = 1e-9
    if pmin >= lo - tol and pmax <= hi + tol:
        return near
    k_lo = math.ceil((lo - tol - pmin) / (2 * math.pi))
    k_hi = math.floor((hi + tol - pmax) / (2 * math.pi))
    if k_lo > k_hi:                              # more turns than the limits hold: bridges report it
        return near
    k = min(range(k_lo, k_hi + 1), key=abs)
    shifted = np.array(near, dtype=float)
    shifted[0] += 2 * math.pi * k
    note = (f"pan: the path sweeps pan over {math.degrees(pmax - pmin):.1f} deg, which fits the pan limits "
            f"[{math.degrees(lo):.4g}, {math.degrees(hi):.4g}] deg only {abs(k)} turn(s) "
            f"{'lower' if k < 0 else 'higher'} than the start: the path starts at pan "
            f"{math.degrees(pan[0] + 2 * math.pi * k):.1f} deg (the pre-move turns pan by {360 * k:+d} deg "
            f"first, at rest)")
    found.notes.append(note)
    return shifted


def _joint_segment(k: int, je: FloatArray, jx: FloatArray, qx: FloatArray, kinematics: GimbalKinematics,
                   V: FloatArray, A: FloatArray) -> tuple[IntArray, FloatArray, FloatArray, FloatArray]:
    """Nodes (kk, hh, quats, joints) of the straight joint-space move of segment k into joint waypoint k + 1:
    the interior nodes (kk = -1) <= _MAX_JOINT_STEP apart (at least _MIN_INTERVALS intervals) and at the
    switch points of its synchronised trapezoid under the limits V, A (rest to rest, so the time-optimal
    core then times it exactly as planner.plan_joint_move does), then the waypoint node (k, h = 1) at
    exactly jx (orientation qx)."""
    d = np.abs(jx - je)
    m = max(_MIN_INTERVALS, int(math.ceil(float(d.max()) / _MAX_JOINT_STEP)))
    moves = d > 0
    vs = float(np.min(V[moves] / d[moves]))            # the line's speed and acceleration limits (1/s, 1/s^2)
    acc = float(np.min(A[moves] / d[moves]))
    switch = [vs * vs / (2 * acc), 1 - vs * vs / (2 * acc)] if vs * vs / acc < 1.0 else [0.5]
    lam1 = np.linspace(0.0, 1.0, m + 1)[1:-1]
    lam1 = lam1[np.min(np.abs(lam1[:, None] - np.array(switch)[None]), axis=1) > 1e-3 / m]
    lam = np.sort(np.concatenate([lam1, switch]))[:, None]
    jd = je + lam * (jx - je)
    qd = np.asarray(kinematics.forward(jd), dtype=float).reshape(-1, 4)
    kk = np.concatenate([np.full(len(jd), -1, dtype=np.int64), [k]])
    hh = np.concatenate([np.zeros(len(jd)), [1.0]])
    return kk, hh, np.vstack([qd, qx[None]]), np.vstack([jd, jx[None]])


def build_joint_path(path: OrientationPath, Q: FloatArray, wps: Sequence[Waypoint], kinematics: GimbalKinematics,
                     near: FloatArray, moving: BoolArray, policy: _lock.LockPolicy, threshold: float,
                     found: Findings, V: FloatArray, A: FloatArray, *, note_start: bool = True
                     ) -> tuple[IntArray, FloatArray, FloatArray, FloatArray, BoolArray, BoolArray]:
    """The joint path of the whole plan, piece by piece: each run of orientation segments through
    :func:`joint_path` (the first from the IK of waypoint 1 nearest ``near``, after :func:`fit_turns`; a run
    after a joint waypoint from exactly its joints: IK continuity, no other start branch), and each segment
    into a joint waypoint (``Waypoint.joints``) as a straight joint-space line from the joints reached at
    the previous waypoint to exactly those joints, at rest at both ends (V, A: the joint limits, for the
    line's nodes). ``moving`` (M-1,) bool is updated:
    a joint segment is moving unless the joints are already there (then it is a hold).

    Returns kk, hh (joint-segment interiors and bridges have kk = -1; a waypoint reached by a segment k is
    the node (k, h = 1)), quats (n,4), joints (n,3), stop (n,) and moving.
    """
    M = len(Q)
    moving = np.array(moving, dtype=bool)
    joint_wp = [w.joints is not None for w in wps]
    K: list[IntArray] = []
    H: list[FloatArray] = []
    Qs: list[FloatArray] = []
    J: list[FloatArray] = []
    ST: list[BoolArray] = []
    cur: FloatArray | None = np.array(wps[0].joints, dtype=float) if joint_wp[0] else None

    def start_joints() -> FloatArray:            # the first waypoint's IK nearest the seed (a free start)
        return np.asarray(kinematics.inverse(Q[0], near=near), dtype=float).reshape(3)

    k = 0
    while k < M - 1:
        if joint_wp[k + 1]:                      # a joint segment
            jx = np.array(wps[k + 1].joints, dtype=float)
            if cur is None:
                cur = start_joints()
            if float(np.abs(jx - cur).max()) <= _SAME_JOINTS_RAD:
                moving[k] = False                # already there: a hold (its time, if any, is a dwell)
                if J:
                    J[-1][-1] = jx
            else:
                moving[k] = True
                if not J:                        # the plan's first node: the start of this move
                    K.append(np.array([k], dtype=np.int64))
                    H.append(np.zeros(1))
                    Qs.append(Q[k][None].copy())
                    J.append(cur[None].copy())
                    ST.append(np.ones(1, dtype=bool))
                ST[-1][-1] = True                # at rest where it starts ...
                kk_, hh_, q_, j_ = _joint_segment(k, cur, jx, Q[k + 1], kinematics, V, A)
                st = np.zeros(len(kk_), dtype=bool)
                st[-1] = True                    # ... and at the joint waypoint
                K.append(kk_)
                H.append(hh_)
                Qs.append(q_)
                J.append(j_)
                ST.append(st)
            cur = jx
            k += 1
            continue
        k1 = k                                   # orientation segments k..k1 (up to the next joint waypoint)
        while k1 + 1 < M - 1 and not joint_wp[k1 + 2]:
            k1 += 1
        run_moving = np.zeros(M - 1, dtype=bool)
        run_moving[k:k1 + 1] = moving[k:k1 + 1]
        kk, hh, _ = initial_samples(path, run_moving)
        if len(kk):
            free = cur is None
            seed = near if cur is None else cur
            if free:
                seed = fit_turns(path, kk, hh, kinematics, seed, found)
            kk, hh, q_, j_, st = joint_path(path, kk, hh, kinematics, seed, wps, policy, threshold, found,
                                            note_start=note_start and free, fixed_start=not free)
            if cur is not None:                  # from exactly the joint waypoint (the IK there: within 1e-10)
                if J:                            # its node is the last one so far
                    kk, hh, q_, j_, st = kk[1:], hh[1:], q_[1:], j_[1:], st[1:]
                else:
                    j_[0] = cur
            K.append(kk)
            H.append(hh)
            Qs.append(q_)
            J.append(j_)
            ST.append(st)
            cur = j_[-1]
        k = k1 + 1
    if not J:                                    # no motion at all: a hold
        j0 = cur if cur is not None else start_joints()
        return (np.zeros(1, dtype=np.int64), np.zeros(1), Q[:1].copy(), np.asarray(j0, dtype=float)[None].copy(),
                np.ones(1, dtype=bool), moving)
    return (np.concatenate(K), np.concatenate(H), np.concatenate(Qs), np.concatenate(J), np.concatenate(ST),
            moving)


def joint_path(path: OrientationPath, kk: IntArray, hh: FloatArray, kinematics: GimbalKinematics, near: FloatArray,
               wps: Sequence[Waypoint], policy: _lock.LockPolicy, threshold: float,
               found: Findings, *, note_start: bool = True,
               fixed_start: bool = False) -> tuple[IntArray, FloatArray, FloatArray, FloatArray, BoolArray]:
    """:func:`_joint_path_retried` from the IK branch of the first waypoint nearest ``near``; where the joint
    limits then force an IK branch switch mid-path (a joint-space bridge that leaves the requested path,
    typically by 180 deg), the path is planned again from the other branch of the first waypoint, and taken
    when it needs no branch switch and no more of the other bridges: the path is then followed exactly and
    the controller's pre-move, at rest, brings the gimbal to that branch. ``note_start``: say so in a note
    (``near`` is the gimbal's state, not only a seed). ``fixed_start``: the path starts at ``near`` (a joint
    waypoint), no other branch is tried."""
    first = Findings()
    out = _joint_path_retried(path, kk, hh, kinematics, near, wps, policy, threshold, first)
    chosen = first
    if any(b.kind == "branch" for b in first.bridges) and not fixed_start:
        alt = GimbalKinematics.other_branch(out[3][0], near)
        if bool(np.all(kinematics.within_limits(alt))):
            trial = Findings()
            try:
                out2 = _joint_path_retried(path, kk, hh, kinematics, alt, wps, policy, threshold, trial)
            except (UnreachableError, GimbalLockRefused):
                out2 = None
            others = sum(b.kind != "branch" for b in first.bridges)
            if (out2 is not None and not any(b.kind == "branch" for b in trial.bridges)
                    and len(trial.bridges) <= others):
                out, chosen = out2, trial
                if note_start:
                    found.notes.append(
                        f"{wp_ref(wps, 0)}: the path starts on the other IK branch, at joints "
                        f"{_fmt_joints(out2[3][0])}: from the branch nearest the start joints the joint limits "
                        f"would force a branch switch mid-path (a joint-space bridge off the requested path); "
                        f"the pre-move goes there first, at rest")
    found.notes.extend(chosen.notes)
    found.bridges.extend(chosen.bridges)
    found.avoided = found.avoided or chosen.avoided
    found.max_deviation_rad = max(found.max_deviation_rad, chosen.max_deviation_rad)
    return out


def _joint_path_retried(path: OrientationPath, kk: IntArray, hh: FloatArray, kinematics: GimbalKinematics,
                        near: FloatArray, wps: Sequence[Waypoint], policy: _lock.LockPolicy, threshold: float,
                        found: Findings) -> tuple[IntArray, FloatArray, FloatArray, FloatArray, BoolArray]:
    """:func:`_joint_path_once`, retried with a segment moved to joint space when a refined sample of its
    orientation path turns out to leave the joint limits (grazing a limit between coarse samples)."""
    forced: set[int] = set()
    mark = found.mark()
    while True:
        try:
            return _joint_path_once(path, kk, hh, kinematics, near, wps, policy, threshold, found, forced)
        except UnreachableError as err:
            k = getattr(err, "segment", None)
            if k is None or k in forced:
                raise
            forced.add(k)
            found.rollback(mark)                  # the retry records its bridges again


def _joint_path_once(path: OrientationPath, kk: IntArray, hh: FloatArray, kinematics: GimbalKinematics,
                     near: FloatArray, wps: Sequence[Waypoint], policy: _lock.LockPolicy, threshold: float,
                     found: Findings, forced: set[int]) -> tuple[IntArray, FloatArray, FloatArray, FloatArray,
                                                                BoolArray]:
    """Joint path of the dense samples (kk, hh): IK with refinement, joint-space moves for segments whose
    orientation path leaves the joint limits, keyhole detours for "avoid", and straight joint-space bridges
    where the IK has to jump (joint limits forcing a branch switch).

    Returns kk, hh (inserted nodes have kk = -1), quats (n,4), joints (n,3), stop (n,) bool.
    """
    quats0 = path.evaluate(kk, hh)
    wp_nodes0 = [0] + [int(i) for i in np.flatnonzero(hh == 1.0)]
    what = "slerp" if path.ctrl is None else "smooth path"
    # (a, b, kind, info): nodes a..b replaced by a joint-space line from node a-1 to node b+1
    runs: list[_Run] = [(a, b, "limit", (k, fb)) for a, b, k, fb in _limit_runs(kk, hh, quats0, kinematics, forced)]
    if policy.detours:
        margin = GimbalKinematics.orientation_lock_margin(quats0)
        lock_runs = policy.keyhole_runs(margin, threshold, wp_nodes0)
        taken = [(a, b) for a, b, _, _ in runs]
        runs += [(a, b, "lock", None) for a, b in lock_runs
                 if not any(a <= b2 + 1 and a2 - 1 <= b for a2, b2 in taken)]
    runs.sort()
    # pieces of exact path between the runs
    bounds: list[tuple[int, int, _Run | None]] = []
    start = 0
    run: _Run | None                              # a run here; None after the last piece below
    for run in runs:
        bounds.append((start, run[0] - 1, run))
        start = run[1] + 1
    bounds.append((start, len(kk) - 1, None))
    K, H, Qs, J, ST = [], [], [], [], []
    cur = near
    for p0, p1, run in bounds:
        q_, j_, k_, h_ = _build_joint_path(path, kk[p0:p1 + 1], hh[p0:p1 + 1], kinematics, cur,
                                           quats0[p0:p1 + 1])
        K.append(k_)
        H.append(h_)
        Qs.append(q_)
        J.append(j_)
        ST.append(np.zeros(len(k_), dtype=bool))
        cur = j_[-1]
        if run is None:
            continue
        a, b, kind, info = run
        je = cur
        xq = quats0[b + 1]
        ref = quats0[a - 1:b + 2]
        if kind == "limit":
            assert info is not None  # a "limit" run carries (segment, first unreachable node)
            k, fb = info
            jx = np.asarray(kinematics.inverse(xq, near=je), dtype=float).reshape(3)
            jd, qd, dev = _line_deviation(kinematics, je, jx, ref)
            viol = _violated_joints(kinematics, quats0[fb], je)
            note = (f"{seg_name(wps, k)}: the {what} leaves the {' and '.join(viol) or 'joint'} limits; "
                    f"moved in joint space instead, " + (
                        f"deviating up to {math.degrees(dev):.2f} deg from it"
                        if math.degrees(dev) >= BRIDGE_NEGLIGIBLE_DEG else
                        f"which stays within {BRIDGE_NEGLIGIBLE_DEG:g} deg of it"))
            found.bridge(k + 1, "limit", dev, note)
        else:
            cands = [c for c in _branch_candidates(kinematics, xq, je) if tilt_sheet(c[1]) == tilt_sheet(je[1])]
            if not cands:
                raise GimbalLockRefused(_no_exit_message(kinematics, wps, kk, a, b, je, xq, threshold))
            jx = min(cands, key=lambda c: float(np.sum((c - je) ** 2)))
            jd, qd, dev = _line_deviation(kinematics, je, jx, ref)
            found.avoided = True
            found.bridge(int(kk[a]) + 1, "detour", dev,
                         f"{seg_name(wps, int(kk[a]))}: keyhole detour in joint space (on_lock = 'avoid'), "
                         f"deviating up to {math.degrees(dev):.2f} deg from the requested path", note_it=False)
        ST[-1][-1] = True                         # stop at the entry
        K.append(np.full(len(jd), -1))
        H.append(np.zeros(len(jd)))
        Qs.append(qd)
        J.append(jd)
        ST.append(np.zeros(len(jd), dtype=bool))
        cur = jx                                  # the next piece starts at the exit, near jx
    kk, hh = np.concatenate(K), np.concatenate(H)
    quats, joints, stop = np.concatenate(Qs), np.concatenate(J), np.concatenate(ST)
    # run exits are the first nodes of the pieces after a run
    if runs:
        ends = np.cumsum([len(x) for x in K])
        # every run block is followed by a path piece; mark its first node as a stop
        for bi in range(1, len(K), 2):
            stop[ends[bi]] = True
    # remaining jumps: the IK had to leave the branch (limits); bridge them with a joint-space line
    if len(joints) > 1:
        step = np.abs(np.diff(joints, axis=0)).max(axis=1)
        jumps = np.flatnonzero(step > 2.0 * _MAX_JOINT_STEP)
        if len(jumps):
            K2, H2, Q2, J2, S2 = [], [], [], [], []
            prev: int | np.intp = 0
            for i in jumps:
                K2.append(kk[prev:i + 1])
                H2.append(hh[prev:i + 1])
                Q2.append(quats[prev:i + 1])
                J2.append(joints[prev:i + 1])
                S2.append(stop[prev:i + 1].copy())
                S2[-1][-1] = True                 # rest at the bridge entry
                if prev > 0:
                    S2[-1][0] = True              # and at the previous bridge's exit
                jd, qd, dev = _line_deviation(kinematics, joints[i], joints[i + 1], quats[i:i + 2])
                K2.append(np.full(len(jd), -1))
                H2.append(np.zeros(len(jd)))
                Q2.append(qd)
                J2.append(jd)
                S2.append(np.zeros(len(jd), dtype=bool))
                prev = i + 1
                seg = int(kk[i + 1]) if kk[i + 1] >= 0 else int(kk[i])
                where = seg_name(wps, seg) if seg >= 0 else "the path"
                moved = [f"{n} {math.degrees(float(d)):+.1f}" for n, d in
                         zip(JOINT_NAMES, joints[i + 1] - joints[i]) if abs(d) > 2.0 * _MAX_JOINT_STEP]
                if math.degrees(dev) >= BRIDGE_NEGLIGIBLE_DEG:
                    note = (f"{where}: the joint limits force an IK branch switch ({', '.join(moved)} deg); "
                            f"bridged by a joint-space move deviating up to {math.degrees(dev):.2f} deg from "
                            f"the requested path")
                else:                             # at the pole: the orientation stays (BRIDGE_NEGLIGIBLE_DEG)
                    note = (f"{where}: the joint limits force an IK branch switch ({', '.join(moved)} deg), "
                            f"made at rest; the orientation stays within {BRIDGE_NEGLIGIBLE_DEG:g} deg of the "
                            f"requested path meanwhile")
                found.bridge(seg + 1 if seg >= 0 else None, "branch", dev, note)
            K2.append(kk[prev:])
            H2.append(hh[prev:])
            Q2.append(quats[prev:])
            J2.append(joints[prev:])
            s_last = stop[prev:].copy()
            s_last[0] = True
            S2.append(s_last)
            kk, hh = np.concatenate(K2), np.concatenate(H2)
            quats, joints, stop = np.concatenate(Q2), np.concatenate(J2), np.concatenate(S2)
    return kk, hh, quats, joints, stop


def _no_exit_message(kinematics: GimbalKinematics, wps: Sequence[Waypoint], kk: IntArray, a: int, b: int,
                     je: FloatArray, xq: FloatArray, threshold: float) -> str:
    """Why "avoid" cannot detour a keyhole whose exit lies only in the other tilt sheet, and what to do."""
    seg = int(kk[a])
    ja = np.asarray(kinematics.inverse(xq, near=je), dtype=float).reshape(3)
    other = GimbalKinematics.other_branch(ja, je)
    same = ja if tilt_sheet(ja[1]) == tilt_sheet(je[1]) else other
    viol = [f"{n} {math.degrees(float(v)):.1f} outside [{math.degrees(lo):.4g}, {math.degrees(hi):.4g}]"
            for n, v, lo, hi in zip(JOINT_NAMES, same, kinematics.lower_rad, kinematics.upper_rad)
            if not lo <= v <= hi]
    keep = 90.0 - math.degrees(threshold)
    return (f"on_lock = 'avoid': {seg_name(wps, seg)} crosses tilt = +-90 deg (the pole); keeping "
            f"lock_warn_deg = {math.degrees(threshold):.3g} deg of margin needs the keyhole exit in the "
            f"entry's tilt sheet (|tilt| <= {keep:.1f} deg), i.e. joints {_fmt_joints(same)}, but "
            f"{'; '.join(viol) or 'that solution is outside the joint limits'} (limits deg: "
            f"{kinematics.limits_text()}). Without it every joint path to the exit passes tilt = 90 deg. "
            f"To plan it: widen those joint limits; or add waypoints that go around the pole at |tilt| <= "
            f"{keep:.1f} deg; or use on_lock = 'warn' (--on-lock warn), which follows the exact path over "
            f"the top through tilt = 90 deg")


