"""Planning: waypoints (orientations or exact joints) -> a time-optimal, limit-respecting joint trajectory.

``types`` (Waypoint, Trajectory, PlanReport, limits), ``paths`` (slerp, squad), ``refine`` and ``jointpath``
(IK along the path, refinement, branches, turns, bridges, detours), ``timing`` and ``smooth`` (the
time-optimal core, requested times), ``output`` (the output grid, produced on demand), ``planner``
(``plan``, ``plan_move``, ``plan_joint_move``). Quaternions scalar-first (w, x, y, z); joints [pan, tilt,
roll] rad.
"""

from gimbalctl.planning.planner import DEFAULT_SAMPLE_DT, plan, plan_joint_move, plan_move
from gimbalctl.planning.timing import TimeParameterisation, topp
from gimbalctl.planning.types import (
    BRIDGE_NEGLIGIBLE_DEG,
    BRIDGE_WARN_DEG,
    LIMIT_RTOL,
    MAX_TRAJECTORY_S,
    Bridge,
    PlanReport,
    PlanWarning,
    SegmentReport,
    TimedPath,
    Trajectory,
    Waypoint,
)

__all__ = ["plan", "plan_move", "plan_joint_move", "topp", "TimeParameterisation", "Waypoint", "Trajectory",
           "TimedPath", "SegmentReport", "Bridge", "PlanReport", "PlanWarning", "MAX_TRAJECTORY_S", "LIMIT_RTOL",
           "BRIDGE_WARN_DEG", "BRIDGE_NEGLIGIBLE_DEG", "DEFAULT_SAMPLE_DT"]
