"""Benchmark: slerp + inverse kinematics with path continuity, against scipy ``Slerp`` + ``as_euler("ZYX")``
on the same inputs, timed interleaved pair by pair in one run.

Run: ``python bench/bench_rotation.py [--samples N] [--pairs P] [--quick]``

* The main figure: N samples (default 100 000) of one long slerp solved as a path. Each pair times one call of
  ours and one of scipy (its interpolator built from the two key rotations in the call, as ours takes the
  keys); the ratio of every pair is kept and the median and the spread (min-max) are printed, with the page
  faults and the kernel time per call (``resource.getrusage``) of each side.
* The batch-size table 1 ... 1e6: median time per call of ours, of scipy building its interpolator per call
  and of scipy with the interpolator built once outside the timing (scipy's best case), and both ratios
  (median of the pairs, min-max), interleaved ours / scipy / scipy-prebuilt.
* The scalar calls of an online loop: ``slerp(q0, q1, t)`` with a float t and ``inverse(q, near)`` of one
  quaternion (targets: 10 us each), next to scipy's ``Slerp(t)`` of one time and ``as_euler`` of one rotation.

Checks that the answers agree (as rotations for every sample, as angles where both are on branch A): exit
status 1 if not. The speed targets are reported, not enforced (timings on a shared box are noisy: the load
average is printed at the start and the end).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import time

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from gimbalctl import rotation as rt
from gimbalctl.kinematics import GimbalKinematics

TARGET_RATIO = 7.0
TARGET_SCALAR_US = 10.0
SIZES = (1, 2, 3, 5, 10, 20, 30, 50, 100, 200, 300, 500, 1000, 3000, 10_000, 30_000, 100_000, 300_000, 1_000_000)


def loadavg() -> str:
    try:
        return " ".join(open("/proc/loadavg").read().split()[:3])
    except OSError:
        return "n/a"


def timed(fn, number: int) -> tuple[float, float, float]:
    """(seconds per call, minor page faults per call, kernel seconds per call) of ``number`` calls of fn."""
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.perf_counter()
    for _ in range(number):
        fn()
    dt = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    return dt / number, (r1.ru_minflt - r0.ru_minflt) / number, (r1.ru_stime - r0.ru_stime) / number


def interleaved(fns, pairs: int, budget_s: float = 0.02):
    """Time the functions in turn, ``pairs`` rounds; each round calls each fn enough times to take about
    budget_s. Returns per fn the lists of (s/call, faults/call, kernel s/call), one entry per round."""
    for fn in fns:  # warm up, and size the number of calls per round from the slowest
        fn()
    t_one = [timed(fn, 1)[0] for fn in fns]
    number = max(1, int(budget_s / max(t_one)))
    res: list[list[tuple[float, float, float]]] = [[] for _ in fns]
    for r in range(pairs):
        order = range(len(fns)) if r % 2 == 0 else reversed(range(len(fns)))  # alternate who goes first
        for k in order:
            res[k].append(timed(fns[k], number))
    return res


def med(xs) -> float:
    return statistics.median(xs)


def ratios(theirs, ours) -> list[float]:
    return [a[0] / b[0] for a, b in zip(theirs, ours)]


def fmt_t(s: float) -> str:
    return f"{s * 1e6:9.1f} us" if s < 1e-3 else f"{s * 1e3:9.2f} ms"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--pairs", type=int, default=15, help="interleaved rounds for the main figure (default 15)")
    ap.add_argument("--quick", action="store_true", help="fewer rounds and batch sizes up to 1e5")
    args = ap.parse_args(argv)
    n = args.samples
    print(f"load average at start: {loadavg()}  ({os.cpu_count()} CPUs); numpy {np.__version__}")

    kin = GimbalKinematics()
    # a long slerp from (pan, tilt, roll) = (100, -20, 30) deg to (250, 55, 120) deg: both outer joints
    # turn through large angles, pan crosses 180 deg (scipy's principal angles wrap there, ours stay
    # continuous), tilt stays clear of the pole
    near = np.radians([100.0, -20.0, 30.0])
    q0 = kin.forward(near)
    q1 = kin.forward(np.radians([250.0, 55.0, 120.0]))
    key_rots = Rotation.from_quat(np.stack((q0, q1)), scalar_first=True)

    def pair(t):
        def ours():
            return kin.inverse(rt.slerp(q0, q1, t), near=near)

        def theirs():
            return Slerp([0.0, 1.0], key_rots)(t).as_euler("ZYX")

        prebuilt = Slerp([0.0, 1.0], key_rots)

        def theirs_prebuilt():
            return prebuilt(t).as_euler("ZYX")

        return ours, theirs, theirs_prebuilt

    # -- the main figure ------------------------------------------------------------------------
    t = np.linspace(0.0, 1.0, n)
    ours, theirs, _ = pair(t)
    res_o, res_s = interleaved([ours, theirs], args.pairs if not args.quick else 5, budget_s=0.0)
    rr = ratios(res_s, res_o)
    print(f"\n== slerp + inverse, {n} samples, {len(rr)} interleaved pairs (one call each) ==")
    for name, res in (("gimbalctl slerp + inverse (continuity)", res_o), ("scipy Slerp + as_euler('ZYX')", res_s)):
        ts = [x[0] for x in res]
        print(f"{name:40s} median {fmt_t(med(ts))} (min {fmt_t(min(ts))}, max {fmt_t(max(ts))}; "
              f"{med(ts) / n * 1e9:6.1f} ns/sample); per call {med([x[1] for x in res]):6.0f} page faults, "
              f"{med([x[2] for x in res]) * 1e3:5.2f} ms kernel time")
    ratio = med(rr)
    print(f"ratio scipy / gimbalctl: median {ratio:.2f}x (min {min(rr):.2f}x, max {max(rr):.2f}x); target >= "
          f"{TARGET_RATIO:.0f}x: {'met' if ratio >= TARGET_RATIO else 'NOT met'} (median), "
          f"{'met' if min(rr) >= TARGET_RATIO else 'not met'} (every pair)")

    # agreement
    j_ours = ours()
    e_scipy = theirs()
    q_ours = kin.forward(j_ours)
    q_scipy = Rotation.from_euler("ZYX", e_scipy).as_quat(scalar_first=True)
    rot_diff = float(np.max(rt.quat_angle(q_ours, q_scipy)))
    branch_a = np.abs(j_ours[:, 1]) <= np.pi / 2
    ang_diff = float(np.max(np.abs((j_ours[branch_a] - e_scipy[branch_a] + np.pi) % (2 * np.pi) - np.pi)))
    step_max = float(np.max(np.abs(np.diff(j_ours, axis=0))))
    step_max_scipy = float(np.max(np.abs(np.diff(e_scipy, axis=0))))
    print(f"agreement: max rotation difference {rot_diff:.2e} rad; max angle difference on branch A "
          f"({int(branch_a.sum())} samples) {ang_diff:.2e} rad; largest joint step {np.degrees(step_max):.4f} deg "
          f"(scipy's principal angles: {np.degrees(step_max_scipy):.1f} deg)")
    ok = rot_diff < 1e-9 and ang_diff < 1e-9

    # -- scalar calls (an online loop) ------------------------------------------------------------
    tau = 0.37
    qm = rt.slerp(q0, q1, tau)
    one_rot = Rotation.from_quat(qm, scalar_first=True)
    prebuilt = Slerp([0.0, 1.0], key_rots)
    fns = [lambda: rt.slerp(q0, q1, tau), lambda: prebuilt(tau),
           lambda: kin.inverse(qm, near=near), lambda: one_rot.as_euler("ZYX")]
    res = interleaved(fns, 11 if not args.quick else 5)
    ts = [med([x[0] for x in r]) for r in res]
    sp = [(min(x[0] for x in r), max(x[0] for x in r)) for r in res]
    print("\n== scalar calls (one quaternion, as in a control tick); median of the rounds (min-max) ==")
    for name, k in (("slerp(q0, q1, t) float t", 0), ("  scipy Slerp (prebuilt) of one t", 1),
                    ("inverse(q (4,), near)", 2), ("  scipy as_euler('ZYX') of one rotation", 3)):
        target = f"  target <= {TARGET_SCALAR_US:.0f} us: {'met' if ts[k] * 1e6 <= TARGET_SCALAR_US else 'NOT met'}" \
            if k in (0, 2) else ""
        print(f"{name:42s} {ts[k] * 1e6:7.2f} us ({sp[k][0] * 1e6:.2f}-{sp[k][1] * 1e6:.2f}){target}")
    ok &= float(np.max(rt.quat_angle(rt.slerp(q0, q1, tau), prebuilt(tau).as_quat(scalar_first=True)))) < 1e-12

    # -- batch sizes --------------------------------------------------------------------------------
    sizes = [s for s in SIZES if not args.quick or s <= 100_000]
    print("\n== batch-size table: slerp + inverse of N samples, median time per call, ratio = scipy / ours "
          "(median of the rounds, min-max) ==")
    print(f"{'N':>8s} {'ours':>12s} {'scipy':>12s} {'prebuilt':>12s}   {'ratio':>18s}   {'ratio prebuilt':>18s}")
    worst = [(float("inf"), 0), (float("inf"), 0)]  # (lowest median ratio, N): as used, prebuilt
    for s in sizes:
        tt = np.linspace(0.0, 1.0, s)
        rounds = 7 if s < 300_000 else 3
        if args.quick:
            rounds = 3
        ro, rs, rp = interleaved(list(pair(tt)), rounds, budget_s=0.01)
        r1, r2 = ratios(rs, ro), ratios(rp, ro)
        worst = [min(worst[0], (med(r1), s)), min(worst[1], (med(r2), s))]
        print(f"{s:8d} {fmt_t(med([x[0] for x in ro]))} {fmt_t(med([x[0] for x in rs]))} "
              f"{fmt_t(med([x[0] for x in rp]))}   {med(r1):6.2f}x ({min(r1):5.2f}-{max(r1):5.2f})   "
              f"{med(r2):6.2f}x ({min(r2):5.2f}-{max(r2):5.2f})")
    for name, (w, at) in zip(("as used (interpolator built per call)", "prebuilt interpolator"), worst):
        print(f"lowest median ratio, {name}: {w:.2f}x at N = {at}; target never below 1x: "
              f"{'MET' if w >= 1.0 else 'NOT MET'}")
    print(f"\nsummary: 1e5 ratio median {ratio:.2f}x (min {min(rr):.2f}x), target >= {TARGET_RATIO:.0f}x: "
          f"{'MET' if ratio >= TARGET_RATIO else 'NOT MET'}; scalar slerp {ts[0] * 1e6:.2f} us, scalar IK "
          f"{ts[2] * 1e6:.2f} us, target <= {TARGET_SCALAR_US:.0f} us: "
          f"{'MET' if max(ts[0], ts[2]) * 1e6 <= TARGET_SCALAR_US else 'NOT MET'}; never below 1x: "
          f"{'MET' if min(worst)[0] >= 1.0 else 'NOT MET'} (lowest {min(worst)[0]:.2f}x at N = {min(worst)[1]})")
    print(f"\nload average at end: {loadavg()}")
    if not ok:
        print("FAIL: answers disagree", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
