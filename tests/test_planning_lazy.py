"""A planned trajectory produces its samples on demand (planning.output.SampleGrid): every lazily produced
sample, block or attribute is bit for bit what the eager output grid was (the exact timed path evaluated
on np.linspace(0, T, M), quats = kinematics.forward of the joints), the plan's lock report and peaks are
those of the full arrays, and playback checks every sample's reachability without holding them all.

Quaternions scalar-first (w, x, y, z); joints [pan, tilt, roll] rad.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gimbalctl import lock as _lock
from gimbalctl.config import load_config
from gimbalctl.errors import GimbalLockWarning, UnreachableError
from gimbalctl.kinematics import GimbalKinematics
from gimbalctl.planning import Trajectory, Waypoint, plan, timing
from gimbalctl.reports import plan_report
from gimbalctl.trajfile import load_trajectory

CFG = load_config(None)
KIN = GimbalKinematics.from_config(CFG)
V, A = CFG.max_velocity_rad_s(), CFG.max_accel_rad_s2()


def eager_reference(tr: Trajectory, sample_dt: float):
    """The output grid as the planner produced it before it was lazy: timing.resample of the timed path
    (one evaluate over np.linspace(0, T, M)), quats = forward of the joints in 65536-sample blocks, and
    the lock analysis of those arrays merged with the path nodes (planner._lock_report as it was)."""
    T = tr.timed
    assert T is not None
    tp = timing.TimeParameterisation(T.x, T.u, np.diff(T.node_times), T.node_times)
    times, pos, vel, acc, node_t = timing.resample(T.s, T.q, T.m0, T.m1, tp, dict(T.dwell), sample_dt)
    quats = np.empty((len(pos), 4))
    for c0 in range(0, len(pos), 65536):
        quats[c0:c0 + 65536] = np.asarray(KIN.forward(pos[c0:c0 + 65536]), dtype=float).reshape(-1, 4)
    rep = _lock.analyse(times, pos, vel, KIN, tr.lock.threshold_rad)
    if len(T.s) > 1:
        nv = np.vstack([T.m0, T.m1[-1:]]) * np.sqrt(T.x)[:, None]
        rep_d = _lock.analyse(node_t, T.q, nv, KIN, tr.lock.threshold_rad)
        lo, t_lo = _lock.first_time_near_min(np.concatenate([times, node_t]),
                                             np.concatenate([KIN.lock_margin(pos), KIN.lock_margin(T.q)]))
        windows = rep_d.windows if rep_d.windows and len(rep_d.windows) >= len(rep.windows) else rep.windows
        rep = rep.replace(min_margin_rad=lo, min_margin_time_s=t_lo, windows=windows)
    return times, quats, pos, vel, acc, rep


def same_windows(a, b):
    assert len(a) == len(b)
    for wa, wb in zip(a, b):
        assert (wa[0], wa[1], wa[2]) == (wb[0], wb[1], wb[2])
        assert np.array_equal(np.asarray(wa[3]), np.asarray(wb[3]))


waypoint = st.tuples(st.floats(-170, 170), st.floats(-80, 80), st.floats(-90, 90),
                     st.sampled_from(["none", "duration", "t", "joints"]), st.floats(0.2, 2.0))


def write_file(tmp_path, points, interpolation, name):
    lines = ["[trajectory]", f'name = "{name}"', f'interpolation = "{interpolation}"', ""]
    t = 0.0
    for i, (p, ti, r, key, d) in enumerate(points):
        lines.append("[[waypoint]]")
        if key == "joints" and i > 0:
            lines.append(f"joints_deg = [{p:.6f}, {ti:.6f}, {r:.6f}]")
        else:
            lines.append(f"euler_deg = [{p:.6f}, {ti:.6f}, {r:.6f}]")
        if i == 0:
            lines.append("t = 0.0")
        elif key == "duration":
            t += d                                   # the file's clock: times written must increase
            lines.append(f"duration = {d:.6f}")
        elif key == "t":
            t += d
            lines.append(f"t = {t:.6f}")
        lines.append("")
    path = tmp_path / f"{name}.toml"
    path.write_text("\n".join(lines))
    return path


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(points=st.lists(waypoint, min_size=2, max_size=5), interpolation=st.sampled_from(["slerp", "smooth"]),
       sample_dt=st.sampled_from([0.01, 0.004, 0.0007]), block=st.sampled_from([1, 97, 4096, 65536]),
       probes=st.lists(st.floats(-0.5, 30.0), min_size=1, max_size=8))
def test_lazy_samples_are_the_eager_samples(tmp_path, points, interpolation, sample_dt, block, probes):
    spec = load_trajectory(write_file(tmp_path, points, interpolation, "random"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tr = plan(spec.waypoints, KIN, V, A, interpolation=interpolation, sample_dt=sample_dt)
    assert not tr.materialised                         # plan() holds no sample arrays
    times, quats, pos, vel, acc, rep = eager_reference(tr, sample_dt)
    assert len(tr) == len(times) and tr.duration == float(times[-1])
    # blocks of any size are slices of the eager arrays, bit for bit
    n = 0
    for b in tr.blocks(block):
        sl = slice(b.start, b.start + len(b.times))
        assert b.start == n
        n += len(b.times)
        for got, ref in ((b.times, times), (b.joints, pos), (b.joint_velocities, vel),
                         (b.joint_accelerations, acc), (b.quats, quats)):
            assert np.array_equal(got, ref[sl])
    assert n == len(times)
    # what plan() computed from the stream: the peaks, the lock report of the full arrays
    assert np.array_equal(tr.peak_velocity, np.abs(vel).max(axis=0))
    assert np.array_equal(tr.peak_accel, np.abs(acc).max(axis=0))
    assert np.all(tr.peak_velocity <= V * (1 + 1e-6)) and np.all(tr.peak_accel <= A * (1 + 1e-6))
    assert (tr.lock.min_margin_rad, tr.lock.min_margin_time_s) == (rep.min_margin_rad, rep.min_margin_time_s)
    same_windows(tr.lock.windows, rep.windows)
    # per-time samples: the same on the lazy trajectory and on one built from the eager arrays
    eager = Trajectory(times=times, quats=quats, joints=pos, joint_velocities=vel, joint_accelerations=acc,
                       waypoint_times=tr.waypoint_times, report=tr.report, max_velocity=V, max_accel=A,
                       interpolation=tr.interpolation, path_nodes=tr.path_nodes, timed=tr.timed)
    for t in probes + [0.0, tr.duration] + tr.waypoint_times.tolist():
        for fn in ("sample", "sample_velocity", "sample_quat"):
            assert np.array_equal(getattr(tr, fn)(t), getattr(eager, fn)(t)), (fn, t)
    assert np.array_equal(tr.limit_ratios()[0], eager.limit_ratios()[0])
    assert np.array_equal(tr.limit_ratios()[1], eager.limit_ratios()[1])
    rep_doc = plan_report(tr, spec, CFG, "random.toml")
    assert rep_doc == plan_report(eager, spec, CFG, "random.toml")
    assert not tr.materialised                         # the plan report needs no arrays either
    # the attributes: materialised once, equal to the eager arrays
    for name, ref in (("times", times), ("quats", quats), ("joints", pos), ("joint_velocities", vel),
                      ("joint_accelerations", acc)):
        assert np.array_equal(getattr(tr, name), ref), name
    assert tr.materialised and tr.joints is tr.joints


def test_grid_times_are_linspace():
    from gimbalctl.planning.output import SampleGrid

    tr = plan([Waypoint([1, 0, 0, 0]), Waypoint(np.array([0.9, 0.1, 0.3, 0.2]) / np.linalg.norm([0.9, 0.1, 0.3, 0.2]), duration=1.7)], KIN, V, A)
    for M in (1, 2, 3, 1000, 70001):
        g = SampleGrid(tr.timed, M, KIN)
        ref = np.linspace(0.0, tr.timed.duration, M) if M > 1 else np.zeros(1)
        assert np.array_equal(g.times(), ref)
        assert np.array_equal(g.times(M // 3, M // 2 + 1), ref[M // 3:M // 2 + 1])
        for t in np.concatenate([ref[:50], ref[-50:], [-1.0, 0.0, tr.timed.duration, 1e9]]):
            assert g.index(float(t)) == int(np.searchsorted(ref, t, side="right")) - 1


def test_playback_checks_every_sample_in_blocks_and_names_the_sample(virtual_config):
    """A planned trajectory beyond the gimbal's pan limit far into it (sample > 65536): refused before
    anything moves, naming the same sample as a check of the full array, without materialising it."""
    from gimbalctl.controller import Gimbal

    free = GimbalKinematics(lower_rad=(-math.inf, -2.0, -3.0), upper_rad=(math.inf, 2.0, 3.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GimbalLockWarning)
        tr = plan([Waypoint(joints=[0.0, 0.0, 0.0]), Waypoint(joints=[math.radians(760.0), 0.0, 0.0])],
                  free, V, A, sample_dt=2e-5)
    assert len(tr) > 65536 + 1000
    with Gimbal.connect(virtual_config) as g:
        with pytest.raises(UnreachableError) as lazy_err:
            g.execute(tr)
        assert not tr.materialised
        with pytest.raises(UnreachableError) as full_err:
            g.check_reachable(tr.joints, "trajectory")
    assert str(lazy_err.value) == str(full_err.value)
    i = int(str(full_err.value).split("sample ")[1].split()[0])
    assert i > 65536


sorted_times = st.lists(st.integers(0, 12), min_size=0, max_size=25).map(lambda v: np.sort(np.array(v, float)) * 0.5)


@settings(max_examples=300, deadline=None)
@given(tg=sorted_times.filter(len), tn=sorted_times, data=st.data())
def test_first_time_near_min_without_merging_is_the_merged_one(tg, tn, data):
    """The lock report's first pass at the minimum margin, from the grid and the path nodes kept apart
    (no arrays of the grid's size merged), equals lock.first_time_near_min of the merged samples: ties in
    time and in margin, runs across both sets."""
    from gimbalctl.planning.output import SortedTimes, first_time_near_min

    margin = st.sampled_from([0.0, 3e-6, 1e-5, 2e-5, 0.5, 1.0])
    mg = np.array(data.draw(st.lists(margin, min_size=len(tg), max_size=len(tg))), float)
    mn = np.array(data.draw(st.lists(margin, min_size=len(tn), max_size=len(tn))), float)
    want = _lock.first_time_near_min(np.concatenate([tg, tn]), np.concatenate([mg, mn]))
    assert first_time_near_min(SortedTimes(tg), mg, tn, mn) == want


def test_grid_search_is_searchsorted():
    from gimbalctl.planning.output import SampleGrid

    tr = plan([Waypoint([1, 0, 0, 0]), Waypoint([0.0, 0.0, 0.0, 1.0], duration=1.3)], KIN, V, A)
    g = SampleGrid(tr.timed, 1301, KIN)
    ref = g.times()
    for t in np.concatenate([ref[:20], ref[-20:], ref[:20] + 1e-12, [-1.0, 5.0]]):
        for side in ("left", "right"):
            assert g.search(float(t), side) == int(np.searchsorted(ref, t, side=side))
