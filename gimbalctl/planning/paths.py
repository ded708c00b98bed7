"""Orientation paths through waypoints: slerp (at rest at every waypoint) or squad ("smooth", tangent
continuous), parameterised per node by the segment index k and the local parameter h in [0, 1].

Quaternions are scalar-first (w, x, y, z), unit, sign-canonicalised against the previous waypoint.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from gimbalctl import rotation as rt
from gimbalctl.planning.types import BoolArray, FloatArray, IntArray

__all__ = ["OrientationPath", "initial_samples", "MAX_ANGLE_STEP", "MIN_INTERVALS"]

MAX_ANGLE_STEP = math.radians(2.0)      # initial path samples: <= 2 deg of rotation apart
MIN_INTERVALS = 4                       # per segment / piece between stops
INTERPOLATIONS = ("slerp", "smooth")


class OrientationPath:
    """Dense geometric path through the waypoints ``quats_wp`` (M, 4), unit, canonicalised."""

    def __init__(self, quats_wp: FloatArray, interpolation: str, breaks: BoolArray | None = None) -> None:
        """``breaks`` (M,) bool: waypoints where the orientation path ends and starts again (next to a joint
        segment): squad treats them as path ends (its control point is the waypoint itself)."""
        self.q = quats_wp
        self.interpolation = interpolation
        M = len(quats_wp)
        self.angles: FloatArray = rt.quat_angle(quats_wp[:-1], quats_wp[1:]) if M > 1 else np.zeros(0)
        self.ctrl: FloatArray | None = None
        self._omega: FloatArray | None = None
        #: (key, s, m0, m1) of the last refinement's tangents (``refine.parameter_and_tangents``)
        self.kept_tangents: tuple[tuple[bytes, bytes, bytes], FloatArray, FloatArray, FloatArray] | None = None
        if interpolation == "smooth" and M > 2:
            qi = quats_wp
            ctrl = qi.copy()
            inv = rt.quat_conjugate(qi[1:-1])
            l_next = rt.quat_log(rt.quat_multiply(inv, qi[2:]))
            l_prev = rt.quat_log(rt.quat_multiply(inv, qi[:-2]))
            ctrl[1:-1] = rt.quat_multiply(qi[1:-1], rt.quat_exp(-(l_next + l_prev) / 4.0))
            if breaks is not None:
                ctrl[np.asarray(breaks, dtype=bool)] = qi[np.asarray(breaks, dtype=bool)]
            self.ctrl = ctrl

    def slerp_omega(self) -> FloatArray:
        """(M-1, 3) world-frame angular velocity per unit h of each slerp segment q0 exp(h l),
        l = log(q0* q1): omega = 2 q0 l q0*, the same all along the segment."""
        if self._omega is None:
            q0, q1 = self.q[:-1], self.q[1:]
            q1 = np.where(np.sum(q0 * q1, axis=1, keepdims=True) < 0, -q1, q1)    # slerp's short arc
            lg = rt.quat_log(rt.quat_multiply(rt.quat_conjugate(q0), q1))
            self._omega = rt.quat_rotate(q0, 2.0 * lg)
        return self._omega

    def evaluate(self, k: IntArray, h: npt.ArrayLike) -> FloatArray:
        """Orientations (n,4) at segment indices k (n,) and local parameters h (n,).

        The waypoints and control points are unit and finite (checked by ``plan``), and this runs in the
        refinement loops, so the slerps skip re-validation (``assume_valid``).
        """
        q0, q1 = self.q[k], self.q[k + 1]
        h = np.asarray(h, dtype=float)
        base: FloatArray = rt.slerp(q0, q1, h, assume_valid=True)
        if self.ctrl is None:
            return base
        # squad: the inner slerps must not flip sign, or the curve jumps where an angle passes 90 deg
        inner = rt.slerp(self.ctrl[k], self.ctrl[k + 1], h, shortest=False, assume_valid=True)
        out: FloatArray = rt.slerp(base, inner, 2.0 * h * (1.0 - h), shortest=False, assume_valid=True)
        return out


def initial_samples(path: OrientationPath, moving: BoolArray) -> tuple[IntArray, FloatArray, list[int]]:
    """Node (k, h) arrays: every moving segment sampled at <= MAX_ANGLE_STEP, waypoint nodes shared;
    and the node index of every waypoint."""
    ks: list[IntArray] = []
    hs: list[FloatArray] = []
    wp_nodes = [0]
    first = True
    for k, ang in enumerate(path.angles):
        if not moving[k]:
            wp_nodes.append(wp_nodes[-1])
            continue
        m = max(MIN_INTERVALS, int(math.ceil(ang * (1.3 if path.ctrl is not None else 1.0) / MAX_ANGLE_STEP)))
        h = np.linspace(0.0, 1.0, m + 1)
        if not first:
            h = h[1:]
        ks.append(np.full(len(h), k, dtype=np.int64))
        hs.append(h)
        wp_nodes.append(wp_nodes[-1] + m)
        first = False
    if not ks:
        return np.zeros(0, dtype=np.int64), np.zeros(0), wp_nodes
    return np.concatenate(ks), np.concatenate(hs), wp_nodes
