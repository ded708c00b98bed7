"""Gimbal-lock analysis of planned trajectories, and the joint-space keyhole detour used by ``on_lock="avoid"``.

The lock margin of a joint state is ``kinematics.lock_margin(joints)`` = pi/2 - |tilt| (tilt folded into
[-pi/2, pi/2]): the angle between the roll axis and the pan axis, 0 at gimbal lock (tilt = +-90 deg). The
margin of an *orientation* is the same number and does not depend on the IK branch:
``orientation_lock_margin(q)`` = pi/2 - |tilt| of IK branch A, quaternions scalar-first (w, x, y, z)
(``GimbalKinematics.orientation_lock_margin``: the tilt formula lives in the kinematics only).

``analyse(times, joints, velocities, ...)`` gives a :class:`LockReport`: the minimum margin, when it happens,
every window of time spent inside ``threshold_rad`` with its minimum margin and peak joint rates.
``LockReport.warn_message()`` states them in degrees and seconds; the planner issues it as a
:class:`~gimbalctl.errors.GimbalLockWarning` (and a log record) before returning a plan.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from gimbalctl.kinematics import GimbalKinematics

log = logging.getLogger(__name__)

__all__ = ["LockReport", "LockWindow", "analyse", "orientation_lock_margin", "ON_LOCK_POLICIES"]

ON_LOCK_POLICIES = ("warn", "error", "avoid")


def orientation_lock_margin(quats) -> np.ndarray:
    """Lock margin (rad) of orientations (..., 4) scalar-first (w, x, y, z): pi/2 - |tilt| of either IK
    branch (see ``GimbalKinematics.orientation_lock_margin``)."""
    return GimbalKinematics.orientation_lock_margin(quats)


@dataclass
class LockWindow:
    """A stretch of time inside the lock threshold: times in s, margin in rad, rates (3,) rad/s [pan, tilt, roll]."""

    t_start_s: float
    t_end_s: float
    min_margin_rad: float
    peak_joint_rates: np.ndarray

    # Behave like the (t_start_s, t_end_s, min_margin_rad, peak_joint_rates) tuple of the brief.
    def __iter__(self):
        return iter((self.t_start_s, self.t_end_s, self.min_margin_rad, self.peak_joint_rates))

    def __getitem__(self, i):
        return tuple(self)[i]

    def __len__(self):
        return 4


@dataclass
class LockReport:
    """Gimbal-lock analysis of one plan.

    min_margin_rad: smallest lock margin along the plan (rad); min_margin_time_s: when (s from start): the
    FIRST time the plan comes within MIN_MARGIN_TOL_RAD of that minimum (a path that passes equally close
    twice reports the first pass, not whichever sample happens to be a hair closer);
    windows: list of LockWindow (t_start_s, t_end_s, min_margin_rad, peak_joint_rates (3,) rad/s) inside
    threshold_rad; policy: the on_lock policy applied; avoided: True when "avoid" replanned a detour;
    max_deviation_rad: largest orientation deviation from the requested path that the detour accepted
    between waypoints (0 when none); unavoidable: labels of waypoints that themselves lie inside the
    threshold (they cannot be avoided without moving them, which the planner never does); notes: other
    findings (e.g. joint limits forcing an IK branch switch bridged by a joint-space move); they are not
    part of :meth:`warn_message` (the planner logs them and warns for large deviations; the CLI prints
    them); tilt_limits_rad: (lower, upper) of the tilt joint, used by :meth:`hint`.
    """

    min_margin_rad: float
    min_margin_time_s: float
    windows: list = field(default_factory=list)
    threshold_rad: float = math.radians(15.0)
    policy: str = "warn"
    avoided: bool = False
    max_deviation_rad: float = 0.0
    unavoidable: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    tilt_limits_rad: tuple | None = None

    def hint(self) -> str:
        """The ways around the lock that apply to this plan and gimbal ("" when not near lock): a
        waypoint inside the threshold has to move; otherwise "avoid" (unless already applied), a waypoint
        that keeps |tilt| below 90 deg - threshold, and, when the tilt limits stop at +-90 deg, allowing
        tilt past 90 deg so the path can go over the top."""
        if not self.near_lock:
            return ""
        keep = 90.0 - math.degrees(self.threshold_rad)
        opts = []
        if self.unavoidable:
            opts.append(f"move waypoint(s) {', '.join(map(str, self.unavoidable))} to |tilt| <= {keep:.1f} deg "
                        f"(no plan keeps the margin at a waypoint inside it)")
        # windows away from those waypoints (at most one window per waypoint inside the threshold)
        if len(self.windows) > len(self.unavoidable) or not self.windows:
            if self.policy != "avoid":
                opts.append('--on-lock avoid (on_lock = "avoid") replans with a joint-space detour')
            if not self.avoided:
                opts.append(f"add a waypoint that keeps |tilt| below {keep:.1f} deg")
            lim = self.tilt_limits_rad
            if lim is not None and lim[1] <= math.pi / 2 + 1e-9 and lim[0] >= -math.pi / 2 - 1e-9:
                opts.append("allow tilt past 90 deg (tilt min_deg / max_deg) so the path can go over the top")
        return "to avoid: " + "; or ".join(opts) if opts else ""

    @property
    def near_lock(self) -> bool:
        """True when the plan comes within the threshold anywhere."""
        return self.min_margin_rad < self.threshold_rad

    def warn_message(self) -> str:
        """Human-readable summary: margins in degrees, windows in seconds, peak rates in deg/s."""
        head = (f"gimbal lock: planned path comes within {math.degrees(self.min_margin_rad):.3f} deg of "
                f"tilt = +-90 deg at t = {self.min_margin_time_s:.3f} s "
                f"(threshold lock_warn_deg = {math.degrees(self.threshold_rad):.3g} deg)")
        parts = []
        for w in self.windows:
            rates = ", ".join(f"{n} {math.degrees(r):.1f}" for n, r in zip(("pan", "tilt", "roll"),
                                                                         w.peak_joint_rates))
            parts.append(f"[{w.t_start_s:.3f} s .. {w.t_end_s:.3f} s] min margin "
                         f"{math.degrees(w.min_margin_rad):.3f} deg, peak joint rates deg/s: {rates}")
        msg = head
        if parts:
            msg += "; windows inside the threshold: " + "; ".join(parts)
        if self.unavoidable:
            msg += ("; waypoint(s) " + ", ".join(map(str, self.unavoidable)) +
                    " lie inside the threshold themselves and cannot be avoided")
        if self.avoided:
            msg += (f"; avoid: joint-space detour accepted up to "
                    f"{math.degrees(self.max_deviation_rad):.2f} deg of orientation deviation")
        hint = self.hint()
        if hint:
            msg += "; " + hint
        return msg


#: Margins within this (rad, 0.0006 deg: below the 0.001 deg the messages show) of the minimum count as
#: reaching it, for min_margin_time_s.
MIN_MARGIN_TOL_RAD = 1e-5


def first_time_near_min(times, margins, tol_rad: float = MIN_MARGIN_TOL_RAD):
    """(min margin, time of the first pass at it) of samples times (N,) s, margins (N,) rad, in any order.

    The first pass is the earliest run of consecutive samples (in time) within tol_rad of the minimum; its
    time is that of the run's smallest margin (the bottom of the first approach, not its leading edge)."""
    t = np.asarray(times, dtype=float).reshape(-1)
    m = np.asarray(margins, dtype=float).reshape(-1)
    order = np.argsort(t, kind="stable")
    t, m = t[order], m[order]
    lo = float(m.min())
    near = m <= lo + tol_rad
    a = int(np.argmax(near))
    b = a + (int(np.argmin(near[a:])) if not near[a:].all() else len(near) - a)
    return lo, float(t[a + int(np.argmin(m[a:b]))])


def analyse(times, joints, joint_velocities, kinematics, threshold_rad: float) -> LockReport:
    """Lock analysis of a sampled plan: times (N,) s, joints (N,3) rad, joint_velocities (N,3) rad/s.

    Uses ``kinematics.lock_margin``. A window is a maximal run of samples with margin < threshold_rad; its
    ends are interpolated linearly to where the margin crosses the threshold.
    """
    t = np.asarray(times, dtype=float)
    m = np.asarray(kinematics.lock_margin(np.asarray(joints, dtype=float)), dtype=float)
    v = np.abs(np.asarray(joint_velocities, dtype=float))
    lo, t_lo = first_time_near_min(t, m)
    report = LockReport(min_margin_rad=lo, min_margin_time_s=t_lo, threshold_rad=threshold_rad)
    inside = m < threshold_rad
    if not inside.any():
        return report
    edges = np.diff(np.concatenate([[0], inside.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    for a, b in zip(starts, ends):
        ta = t[a]
        if a > 0 and m[a - 1] != m[a]:
            ta = t[a - 1] + (t[a] - t[a - 1]) * (m[a - 1] - threshold_rad) / (m[a - 1] - m[a])
        tb = t[b]
        if b + 1 < len(t) and m[b + 1] != m[b]:
            tb = t[b] + (t[b + 1] - t[b]) * (threshold_rad - m[b]) / (m[b + 1] - m[b])
        lo, hi = max(a - 1, 0), min(b + 2, len(t))
        report.windows.append(LockWindow(float(ta), float(tb), float(m[a:b + 1].min()),
                                         v[lo:hi].max(axis=0)))
    return report
