"""The documents gimbalctl answers with, one owner for each: :func:`plan_report` (``gimbalctl plan --json``,
the Zenoh ``plan`` queryable) of a planned trajectory and :func:`status_dict` (``gimbalctl status --json``,
the ``status`` queryable) of a connected Gimbal. Degrees; quaternions scalar-first (w, x, y, z)."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["plan_report", "status_dict", "AXES"]

AXES = ("pan", "tilt", "roll")


def plan_report(traj: Any, spec: Any, config: Any, path: str) -> dict[str, Any]:
    """The ``gimbalctl plan --json`` document of ``traj``, planned from ``spec`` (the file at ``path``)."""
    import numpy as np

    vmax = np.asarray(config.max_velocity_rad_s(), dtype=float)
    amax = np.asarray(config.max_accel_rad_s2(), dtype=float)
    # peaks kept by the plan (its samples are produced on demand, never all held); any other object: its arrays
    peak_v = getattr(traj, "peak_velocity", None)
    peak_a = getattr(traj, "peak_accel", None)
    if peak_v is None or peak_a is None:
        peak_v = np.max(np.abs(traj.joint_velocities), axis=0) if len(traj.times) else np.zeros(3)
        peak_a = np.max(np.abs(traj.joint_accelerations), axis=0) if len(traj.times) else np.zeros(3)
    lock = traj.lock
    segments = []
    for s in traj.segments:
        segments.append({
            "index": int(s.index),
            "requested_s": None if s.requested_s is None else float(s.requested_s),
            "planned_s": float(s.planned_s),
            "stretched": bool(s.stretched),
            "min_feasible_s": (None if getattr(s, "min_feasible_s", None) is None
                               else float(s.min_feasible_s)),
        })
    windows = []
    for w in lock.windows:
        t0, t1, m, rates = w
        windows.append({"t_start_s": float(t0), "t_end_s": float(t1),
                        "min_margin_deg": math.degrees(float(m)),
                        "peak_joint_rates_dps": {n: math.degrees(float(r))
                                                 for n, r in zip(AXES, np.asarray(rates))}})
    return {
        "file": str(path),
        "name": getattr(spec, "name", None),
        "interpolation": getattr(spec, "interpolation", None),
        "waypoints": len(spec.waypoints),
        "duration_s": float(traj.duration),
        "samples": int(len(traj)),
        "segments": segments,
        "peak_joint_rates_dps": {n: math.degrees(float(v)) for n, v in zip(AXES, peak_v)},
        "velocity_limits_dps": {n: math.degrees(float(v)) for n, v in zip(AXES, vmax)},
        "peak_joint_accels_dps2": {n: math.degrees(float(v)) for n, v in zip(AXES, peak_a)},
        "accel_limits_dps2": {n: math.degrees(float(v)) for n, v in zip(AXES, amax)},
        "min_lock_margin_deg": math.degrees(float(lock.min_margin_rad)),
        "min_lock_margin_time_s": float(lock.min_margin_time_s),
        "lock_threshold_deg": math.degrees(float(lock.threshold_rad)),
        "lock_windows": windows,
        "lock_policy": getattr(lock, "policy", None),
        "lock_avoided": bool(getattr(lock, "avoided", False)),
        "lock_max_deviation_deg": math.degrees(float(getattr(lock, "max_deviation_rad", 0.0))),
        "lock_unavoidable_waypoints": [str(x) for x in getattr(lock, "unavoidable", [])],
        "notes": [str(x) for x in traj.report.notes] + list(spec.pan_notes(traj)),
    }


def status_dict(g: Any) -> dict[str, Any]:
    """The ``status --json`` document of a connected Gimbal (degrees; quaternion scalar-first)."""
    import numpy as np

    from gimbalctl.provisioning import turns_known

    raw = g.status()
    axes = {name: dict(raw[name], axis=name, turns_known=turns_known(g.bus, name)) for name in AXES}
    joints = np.asarray(g.joints(), dtype=float)
    q = np.asarray(g.kinematics.forward(joints), dtype=float)
    margin = float(g.kinematics.lock_margin(joints))
    return {
        "port": g.config.port,
        "port_description": getattr(getattr(g.bus, "opened", None), "description", None),
        "axes": axes,
        "joints_deg": {name: math.degrees(float(j)) for name, j in zip(AXES, joints)},
        "quaternion_wxyz": [float(v) for v in q],
        "lock_margin_deg": math.degrees(margin),
    }
