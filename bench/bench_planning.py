"""Benchmark of the planner against TOPP-RA (toppra, benchmark-only dependency), ours and theirs interleaved.

Run:  python bench/bench_planning.py [--repeat N] [--quick] [--no-big]

In one run, on the same sampled paths and limits, each timing taken pair by pair (ours, then toppra, in
the same repetition, so a load change hits both) and reported as medians with the spread (min-max):

1. Paths: slerps between orientations (the docs/planning.md worked example, random ones, and passes at
   10, 5, 2, 1 deg from the pole), each sampled at N = 1000 points in s in [0, 1] and mapped through
   ``GimbalKinematics.inverse`` (path continuity) to joints. The geometric joint path both planners time
   is the SAME C2 cubic spline through those 1000 points (scipy CubicSpline, not-a-knot: what
   ``toppra.SplineInterpolator`` builds); ours is given the spline's tangents at the knots, so its cubic
   Hermite pieces are exactly the spline's pieces. TOPP-RA: ``TOPPRA([JointVelocityConstraint,
   JointAccelerationConstraint], path, parametrizer="ParametrizeConstAccel")`` with its default grid and
   with our grid; ours: ``timing.topp``. Durations and their ratio (target <= 1.02), limit violations of
   both on a 1 kHz sampling of each output (|qdot| or |qddot| beyond the limit by more than 1e-6
   relative), solve times and their ratio.
2. Memory of the core: tracemalloc peak of one solve per path node, ours and toppra's, 6000 and 60 000 nodes.
3. A 60 s trajectory (31 waypoints, 2 s each, 100 Hz output) planned end to end with ``plan()``: slerp,
   "smooth" with a time on every segment (the speed caps), slerp on the default gimbal's limits; each
   timed against toppra timing the plan's own joint path (one TOPP solve, default grid), interleaved.
   Target: < 50 ms (the smooth one: aim <= 35 ms on a quiet machine).
4. plan() output of 1e6 samples (the 60 s slerp trajectory at sample_dt = 60 us): time and peak memory,
   what the plan holds (its timed path: plan() produces samples on demand), and streaming all samples.
5. 10 000 waypoints (random orientations as in 3): as fast as possible, 2 s each (20 000 s, 2e6 output
   samples) and 8.64 s each (24 h, 8.6e6 samples): wall time, then the tracemalloc peak in a second run
   (tracemalloc slows it); what the plan holds per second of trajectory. Targets: < 10 s, < 300 MB.

Every number is measured in this run; nothing is hard-coded. The load average is printed at the start and
the end (2 cores, shared: timings scale with it).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
import tracemalloc
import warnings

import numpy as np

from gimbalctl import rotation as rt
from gimbalctl.errors import GimbalLockWarning
from gimbalctl.kinematics import GimbalKinematics
from gimbalctl.planning import Waypoint, plan
from gimbalctl.planning import timing as TM
from gimbalctl.trajfile import chain_quat_from_euler_rad

VIOL_RTOL = 1e-6


def E(p, t, r):
    return chain_quat_from_euler_rad(*np.radians([p, t, r]))


def qx(a):
    return np.array([math.cos(a / 2), math.sin(a / 2), 0.0, 0.0])


def pole_pass(g_deg, rho_deg=-90.0):
    """Rx(g) Ry(theta) Rx(rho), theta 80 -> 100 deg (docs/gimbal-lock.md), roll offset keeps roll in range."""
    def mk(th):
        return rt.quat_multiply(rt.quat_multiply(qx(math.radians(g_deg)), E(0, th, 0)), qx(math.radians(rho_deg)))

    return mk(80.0), mk(100.0)


def median_time(fn, repeat):
    ts = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), min(ts), out


def paired(fns, repeat):
    """Time the callables in turn, once each per repetition; -> (list of times per callable, last outputs)."""
    ts = [[] for _ in fns]
    outs = [None] * len(fns)
    for _ in range(repeat):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            outs[i] = fn()
            ts[i].append(time.perf_counter() - t0)
    return ts, outs


def spread(ts, scale=1e3):
    """'median (min-max)' of a list of seconds, in ms."""
    return f"{statistics.median(ts) * scale:.2f} ({min(ts) * scale:.2f}-{max(ts) * scale:.2f})"


def peak_bytes(fn):
    fn()
    tracemalloc.start()
    try:
        out = fn()
        return tracemalloc.get_traced_memory()[1], out
    finally:
        tracemalloc.stop()


#: bytes per output sample when the arrays are materialised: times 8, quats 32, joints, velocities,
#: accelerations 24 each (what plan() returned for every sample before its output became lazy)
SAMPLE_BYTES = 8 + 32 + 3 * 24


def held(tr):
    """Bytes a planned trajectory holds (its timed path: nodes, tangents, timing; the waypoint times)."""
    T = tr.timed
    return sum(a.nbytes for a in (T.s, T.q, T.m0, T.m1, T.x, T.u, T.node_times, tr.waypoint_times))


def stream(tr):
    """Every sample of tr in blocks (Trajectory.blocks), as playback's reachability check reads them."""
    n, vmax = 0, np.zeros(3)
    for b in tr.blocks(quats=True):
        n += len(b.times)
        vmax = np.maximum(vmax, np.abs(b.joint_velocities).max(axis=0))
    return n, vmax


def violations(vel, acc, vmax, amax):
    rv = np.abs(vel) / vmax
    ra = np.abs(acc) / amax
    bad = (rv > 1 + VIOL_RTOL).any(axis=1) | (ra > 1 + VIOL_RTOL).any(axis=1)
    return int(bad.sum()), float(rv.max()), float(ra.max())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=7, help="timing repetitions (median reported)")
    ap.add_argument("--quick", action="store_true", help="fewer random paths, no memory runs of the big cases")
    ap.add_argument("--no-big", action="store_true", help="skip the 10 000-waypoint cases")
    args = ap.parse_args(argv)
    load0 = os.getloadavg()

    import toppra
    import toppra.algorithm as algo
    import toppra.constraint as constraint
    from scipy.interpolate import CubicSpline
    toppra.setup_logging("WARNING") if hasattr(toppra, "setup_logging") else None
    import logging
    logging.getLogger("toppra").setLevel(logging.WARNING)

    kin = GimbalKinematics()
    vmax = np.array([3.0, 3.0, 3.0])
    amax = np.array([10.0, 10.0, 10.0])
    N = 1000
    rng = np.random.default_rng(2026)
    paths = [("sec10.3 example", E(-60, 30, 10), E(100, 70, -20))]
    for i in range(3 if args.quick else 8):
        a = E(rng.uniform(-180, 180), rng.uniform(-70, 70), rng.uniform(-60, 60))
        b = E(rng.uniform(-180, 180), rng.uniform(-70, 70), rng.uniform(-60, 60))
        paths.append((f"random {i}", a, b))
    for g in (10, 5, 2, 1):
        paths.append((f"pole pass {g} deg", *pole_pass(g)))

    print(f"limits: vmax {vmax.tolist()} rad/s, amax {amax.tolist()} rad/s^2; {N}-sample paths; "
          f"timings: median of {args.repeat}")
    print(f"{'path':<20} {'ours s':>8} {'toppra s':>8} {'ratio':>6} {'tp(grid) s':>10} {'ratio':>6} "
          f"{'viol ours':>9} {'viol tp':>8} {'max v/a ours':>13} {'max v/a tp':>13} "
          f"{'ours ms':>8} {'tp ms':>7} {'tp(grid) ms':>11} {'tp grid':>7}")
    ratios, ratios_grid, ours_ms, tp_ms, tp_grid_ms, pair_ratio = [], [], [], [], [], []
    viol_ours_total = viol_tp_total = 0
    for name, qa, qb in paths:
        s = np.linspace(0.0, 1.0, N)
        quats = rt.slerp(qa, qb, s)
        joints = kin.inverse(quats, near=np.zeros(3))
        cs = CubicSpline(s, joints, bc_type="not-a-knot")
        d1 = cs(s, 1)
        m0, m1 = d1[:-1], d1[1:]

        def ours():
            return TM.topp(s, joints, m0, m1, vmax, amax)

        def theirs(grid=None):
            path = toppra.SplineInterpolator(s, joints)
            pc_v = constraint.JointVelocityConstraint(np.stack([-vmax, vmax], axis=1))
            pc_a = constraint.JointAccelerationConstraint(np.stack([-amax, amax], axis=1))
            inst = algo.TOPPRA([pc_v, pc_a], path, gridpoints=grid, parametrizer="ParametrizeConstAccel")
            return inst.compute_trajectory(0, 0), inst

        (ts_o, ts_t, ts_g), (tp, (traj, inst), (traj_g, _)) = paired([ours, theirs, lambda: theirs(s)],
                                                                         args.repeat)
        t_ours, t_tp, t_tpg = (statistics.median(x) for x in (ts_o, ts_t, ts_g))
        pair_ratio.extend(a / b for a, b in zip(ts_o, ts_t))
        if traj is None or traj_g is None:
            print(f"{name:<20} toppra returned None (infeasible/degenerate)")
            continue
        # our output at 1 kHz
        _, _, v_o, a_o, _ = TM.resample(s, joints, m0, m1, tp, {}, 1e-3)
        ts = np.linspace(0, traj.duration, max(2, int(math.ceil(traj.duration / 1e-3)) + 1))
        v_t, a_t = traj(ts, 1), traj(ts, 2)
        n_o, rv_o, ra_o = violations(v_o, a_o, vmax, amax)
        n_t, rv_t, ra_t = violations(v_t, a_t, vmax, amax)
        viol_ours_total += n_o
        viol_tp_total += n_t
        r = tp.duration / traj.duration
        rg = tp.duration / traj_g.duration
        ratios.append(r)
        ratios_grid.append(rg)
        ours_ms.append(t_ours * 1e3)
        tp_ms.append(t_tp * 1e3)
        tp_grid_ms.append(t_tpg * 1e3)
        print(f"{name:<20} {tp.duration:8.4f} {traj.duration:8.4f} {r:6.4f} {traj_g.duration:10.4f} {rg:6.4f} "
              f"{n_o:9d} {n_t:8d} {rv_o:6.4f}/{ra_o:6.4f} {rv_t:6.4f}/{ra_t:6.4f} "
              f"{t_ours * 1e3:8.2f} {t_tp * 1e3:7.2f} {t_tpg * 1e3:11.2f} {len(inst.gridpoints):7d}")
    print()
    print(f"duration ours / toppra (default grid): max {max(ratios):.4f}, median {statistics.median(ratios):.4f} "
          f"(target <= 1.02: {'MET' if max(ratios) <= 1.02 else 'NOT MET'})")
    print(f"duration ours / toppra (our 1000-point grid): max {max(ratios_grid):.4f}, "
          f"median {statistics.median(ratios_grid):.4f}")
    print(f"limit violations on 1 kHz samples (rtol {VIOL_RTOL:g}): ours {viol_ours_total}, toppra {viol_tp_total}")
    print(f"solve time per 1000-sample path, median over paths: ours {statistics.median(ours_ms):.2f} ms, "
          f"toppra {statistics.median(tp_ms):.2f} ms (default grid), "
          f"{statistics.median(tp_grid_ms):.2f} ms (1000-point grid); "
          f"ratio ours/toppra {statistics.median(ours_ms) / statistics.median(tp_ms):.2f} (per pair: median "
          f"{statistics.median(pair_ratio):.2f}, {min(pair_ratio):.2f}-{max(pair_ratio):.2f})")

    # ---------------------------------------------------------------- memory of the core per node
    print()
    for nn in (6000, 60000):
        s = np.linspace(0, 1, nn)
        q = np.stack([3 * np.sin(4 * s), np.cos(3 * s), 0.5 * s], axis=1)
        d = np.stack([12 * np.cos(4 * s), -3 * np.sin(3 * s), 0.5 + 0 * s], axis=1)
        m0, m1 = d[:-1].copy(), d[1:].copy()
        pk, _ = peak_bytes(lambda: TM.topp(s, q, m0, m1, vmax, amax))
        line = f"TOPP memory, {nn}-node path: ours {pk / nn:.0f} B per node (target <= 400)"
        if nn <= 6000 or not args.quick:
            def tp_solve():
                path = toppra.SplineInterpolator(s, q)
                pc_v = constraint.JointVelocityConstraint(np.stack([-vmax, vmax], axis=1))
                pc_a = constraint.JointAccelerationConstraint(np.stack([-amax, amax], axis=1))
                return algo.TOPPRA([pc_v, pc_a], path, gridpoints=s,
                                   parametrizer="ParametrizeConstAccel").compute_trajectory(0, 0)
            if nn <= 6000:
                pk_t, _ = peak_bytes(tp_solve)
                line += f", toppra on the same grid {pk_t / nn:.0f} B per node"
        print(line)

    # ---------------------------------------------------------------- a 60 s trajectory at 100 Hz
    print()
    kin_free = GimbalKinematics(lower_rad=(-math.inf, -math.radians(120), -math.inf),
                                upper_rad=(math.inf, math.radians(120), math.inf))
    # the default gimbal's limits (config/gimbal.toml: pan +-720 extended, tilt +-120, roll +-170): the
    # limit checks (reachability, the pan start turn that fits the sweep) run too
    kin_default = GimbalKinematics(lower_rad=np.radians([-720.0, -120.0, -170.0]),
                                   upper_rad=np.radians([720.0, 120.0, 170.0]))
    vcfg = np.radians([240.0, 240.0, 240.0])
    acfg = np.radians([573.0, 573.0, 573.0])

    def waypoints(count, duration=2.0, seed=60):
        r = np.random.default_rng(seed)
        w = [Waypoint(E(0, 0, 0))]
        for _ in range(count):
            w.append(Waypoint(E(r.uniform(-170, 170), r.uniform(-60, 60), r.uniform(-45, 45)), duration=duration))
        return w

    def run_plan(w, kin_cfg, interp, sample_dt=0.01):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", GimbalLockWarning)
            return plan(w, kin_cfg, vcfg, acfg, interpolation=interp, sample_dt=sample_dt)

    def toppra_on(tr):
        """toppra timing the plan's own joint path (the timed path's nodes), default grid."""
        T = tr.timed
        path = toppra.SplineInterpolator(T.s, T.q)
        pc_v = constraint.JointVelocityConstraint(np.stack([-vcfg, vcfg], axis=1))
        pc_a = constraint.JointAccelerationConstraint(np.stack([-acfg, acfg], axis=1))
        return lambda: algo.TOPPRA([pc_v, pc_a], path, parametrizer="ParametrizeConstAccel").compute_trajectory(0, 0)

    wps = waypoints(30)
    for interp, kin_cfg, what in (("slerp", kin_free, "slerp"), ("smooth", kin_free, "smooth, a time on every segment"),
                                  ("slerp", kin_default, "slerp, default gimbal limits")):
        tr = run_plan(wps, kin_cfg, interp)
        (ts_p, ts_t), _ = paired([lambda: run_plan(wps, kin_cfg, interp), toppra_on(tr)], args.repeat)
        med = statistics.median(ts_p)
        rv, ra = tr.limit_ratios()
        iv, ia = TM.interval_peaks(tr.timed.s, tr.timed.q, tr.timed.m0, tr.timed.m1,
                                   TM.TimeParameterisation(tr.timed.x, tr.timed.u, np.diff(tr.timed.node_times),
                                                           tr.timed.node_times), vcfg, acfg)
        worst = max(float(iv.max()), float(ia.max()), float(rv.max()), float(ra.max()))
        aim = f"; aim <= 35 ms: {'MET' if med <= 0.035 else 'NOT MET'}" if interp == "smooth" else ""
        print(f"60 s plan ({what}): duration {tr.duration:.4f} s, {len(tr)} samples, {tr.path_nodes} "
              f"nodes; plan() {spread(ts_p)} ms (target < 50 ms: {'MET' if med < 0.05 else 'NOT MET'}{aim}); toppra "
              f"TOPP alone on its joint path {spread(ts_t)} ms; ratio per pair median "
              f"{statistics.median([a / b for a, b in zip(ts_p, ts_t)]):.2f}; worst |qdot|/vmax, |qddot|/amax "
              f"(samples and every interval) {worst:.7f}; stretched {sum(s.stretched for s in tr.segments)}")

    # ---------------------------------------------------------------- 1e6 output samples
    tr = run_plan(wps, kin_free, "slerp")
    dt_1e6 = tr.duration / 1e6
    (ts_m,), (tr_m,) = paired([lambda: run_plan(wps, kin_free, "slerp", dt_1e6)], max(1, args.repeat // 3))
    pk, _ = peak_bytes(lambda: run_plan(wps, kin_free, "slerp", dt_1e6))
    t0 = time.perf_counter()
    pk_s, (nsamp, vmax_s) = peak_bytes(lambda: stream(tr_m))
    t_stream = (time.perf_counter() - t0) / 2
    assert nsamp == len(tr_m) and not tr_m.materialised
    print(f"plan() output of {len(tr_m)} samples (60 s slerp at {dt_1e6 * 1e6:.0f} us): {spread(ts_m, 1.0)} s, "
          f"tracemalloc peak {pk / 1e6:.0f} MB; the plan holds {held(tr_m) / 1e6:.2f} MB (its samples, if "
          f"materialised: {len(tr_m) * SAMPLE_BYTES / 1e6:.0f} MB); streaming all samples in blocks (what "
          f"playback's check and a report do) {t_stream:.2f} s, peak {pk_s / 1e6:.0f} MB")

    # ---------------------------------------------------------------- 10 000 waypoints
    if not args.no_big:
        for dur, what in ((None, "as fast as possible"), (2.0, "2 s each"), (8.64, "8.64 s each = 24 h")):
            w = waypoints(10000, duration=dur, seed=61)
            t0 = time.perf_counter()
            trb = run_plan(w, kin_free, "slerp")
            t_big = time.perf_counter() - t0
            del trb
            big24 = dur == 8.64
            if args.quick or big24:               # the 24 h case: one traced run (the figure of issue 10)
                tracemalloc.start()
                trb = run_plan(w, kin_free, "slerp")
                pk = tracemalloc.get_traced_memory()[1]
                tracemalloc.stop()
            else:
                pk, trb = peak_bytes(lambda: run_plan(w, kin_free, "slerp"))
            rv, ra = trb.limit_ratios()
            target = "" if big24 else (f" (target < 10 s: {'MET' if t_big < 10 else 'NOT MET'})")
            mem = f"tracemalloc peak {pk / 1e6:.0f} MB" + ("" if big24 else
                                                           f" (target < 300 MB: {'MET' if pk < 300e6 else 'NOT MET'})")
            print(f"10 000 waypoints, slerp, {what}: plan() {t_big:.2f} s{target}, {mem}; the plan holds "
                  f"{held(trb) / 1e6:.0f} MB = {held(trb) / trb.duration:.0f} B per second of trajectory (its "
                  f"samples, if materialised: {len(trb) * SAMPLE_BYTES / 1e6:.0f} MB); duration {trb.duration:.1f} "
                  f"s, {len(trb)} samples, {trb.path_nodes} nodes, peak |qdot|/vmax {rv.max():.6f}, |qddot|/amax "
                  f"{ra.max():.6f}; sample arrays held: {trb.materialised}")
            del trb
    print(f"load average at the start {load0}, at the end {os.getloadavg()} (2 cores; timings scale with it)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
