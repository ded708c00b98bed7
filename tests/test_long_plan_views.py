"""The plan's pictures (``plan --plot``, the browser view's plan timeline) read a lazily sampled plan
block by block: they never build its full sample arrays, they show what the arrays would show (the same
decimated rows; a plot envelope that keeps every peak), and a short plan is drawn sample for sample.

Quaternions scalar-first (w, x, y, z); joints [pan, tilt, roll] rad.
"""

from __future__ import annotations

import copy
import warnings

import numpy as np

from gimbalctl.cli.plan import plot_series
from gimbalctl.config import load_config
from gimbalctl.kinematics import GimbalKinematics
from gimbalctl.planning import Waypoint, plan
from gimbalctl.view.feed import plan_timeline

CFG = load_config(None)
KIN = GimbalKinematics.from_config(CFG)


def _plan(n_waypoints: int, seed: int = 0, dt: float = 0.01):
    rng = np.random.default_rng(seed)
    wps = [Waypoint(KIN.forward(np.radians([rng.uniform(-170, 170), rng.uniform(-60, 60), rng.uniform(-30, 30)])))
           for _ in range(n_waypoints)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                   # random waypoints: lock warnings and bridges
        return plan(wps, KIN, CFG.max_velocity_rad_s(), CFG.max_accel_rad_s2(), sample_dt=dt)


def test_a_short_plan_is_drawn_sample_for_sample_and_stays_lazy():
    tr = _plan(6)
    assert not tr.materialised
    t, j, v, m = plot_series(tr, KIN)
    assert not tr.materialised
    ref = copy.copy(tr)
    assert np.array_equal(t, ref.times) and np.array_equal(j, np.degrees(ref.joints))
    assert np.array_equal(v, np.degrees(ref.joint_velocities))
    assert np.allclose(m, np.degrees(KIN.lock_margin(ref.joints)))


def test_a_long_plan_is_drawn_as_an_envelope_that_keeps_every_peak():
    tr = _plan(60, seed=1, dt=0.002)
    n = len(tr)
    assert n > 20000
    t, j, v, m = plot_series(tr, KIN, max_points=2000)
    assert not tr.materialised
    assert len(t) <= 2 * 2000 + 64 and np.all(np.diff(t) >= 0)
    full = copy.copy(tr)
    fj, fv = np.degrees(full.joints), np.degrees(full.joint_velocities)
    fm = np.degrees(KIN.lock_margin(full.joints))
    for got, ref in ((j, fj), (v, fv), (m[:, None], fm[:, None])):
        assert np.array_equal(got.max(axis=0), ref.max(axis=0)) and np.array_equal(got.min(axis=0), ref.min(axis=0))
    assert t[0] == full.times[0] and t[-1] == full.times[-1]


def test_the_view_timeline_of_a_lazy_plan_equals_the_one_of_its_arrays():
    tr = _plan(40, seed=2, dt=0.002)
    eager = copy.copy(tr)
    _ = eager.joints                                      # this copy holds its arrays
    assert eager.materialised
    a = plan_timeline(tr, KIN, max_rows=3000)
    assert not tr.materialised
    b = plan_timeline(eager, KIN, max_rows=3000)
    assert a["every"] == b["every"] > 1 and a["source_rows"] == b["source_rows"] == len(tr)
    assert a["rows"] == b["rows"]
    assert a["rows"][-1]["t"] == float(eager.times[-1])


def _pan_move():
    return plan([Waypoint(joints=[0.0, 0.0, 0.0]), Waypoint(joints=[1.0, 0.0, 0.0])], KIN,
                CFG.max_velocity_rad_s(), CFG.max_accel_rad_s2(), sample_dt=0.0002)


def test_a_joint_at_rest_peaks_at_plus_zero():
    """Not -0.0 (max(0.0, -0.0)): the plan report would print 'peak rate -0.0 (-0%)' for a still joint."""
    tr = _pan_move()
    for peaks in (tr.peak_velocity, tr.peak_accel):
        assert peaks[0] > 0 and all(p == 0.0 and not np.signbit(p) for p in peaks[1:])


def test_threads_asking_for_the_arrays_at_once_get_one_materialisation():
    import threading

    tr = _pan_move()
    assert not tr.materialised
    ids: list[int] = []
    barrier = threading.Barrier(4)

    def read():
        barrier.wait()
        ids.append(id(tr.joints))

    threads = [threading.Thread(target=read) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(ids) == 4 and len(set(ids)) == 1


def test_an_array_set_on_a_lazy_plan_replaces_it():
    tr = _pan_move()
    times = tr.times * 2
    tr2 = _pan_move()
    tr2.times = times
    assert tr2.materialised and tr2.times is times and tr2.duration == times[-1]
    assert np.array_equal(tr2.joints, tr.joints)
