"""Benchmark: slerp + inverse kinematics with path continuity for 100 000 samples, against scipy
``Slerp`` + ``as_euler("ZYX")`` on the same inputs, in one run.

Run: ``/tmp/venv/bin/python bench/bench_rotation.py [--samples N] [--repeat R]``

Prints both times (minimum of R runs, each run includes building the interpolator), the ratio, and
checks that the answers agree: as rotations for every sample, and as angles (wrapped) for the samples
where both are on branch A (ours chooses turns and branches for continuity, scipy returns principal
angles). Also prints the per-call cost of one scalar solve (a control tick). Exit status 1 if the answers
disagree (the speed target is reported, not enforced: timings on a shared box are noisy).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from gimbalctl import rotation as rt
from gimbalctl.kinematics import GimbalKinematics

TARGET_RATIO = 5.0


def best_of(fn, repeat: int) -> tuple[float, object]:
    best = float("inf")
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=9)
    args = ap.parse_args(argv)
    n = args.samples

    kin = GimbalKinematics()
    # a long slerp from (pan, tilt, roll) = (100, -20, 30) deg to (250, 55, 120) deg: both outer joints
    # turn through large angles, pan crosses 180 deg (scipy's principal angles wrap there, ours stay
    # continuous), tilt stays clear of the pole
    start = np.radians([100.0, -20.0, 30.0])
    q0 = kin.forward(start)
    q1 = kin.forward(np.radians([250.0, 55.0, 120.0]))
    t = np.linspace(0.0, 1.0, n)
    near = start

    def ours():
        return kin.inverse(rt.slerp(q0, q1, t), near=near)

    key_rots = Rotation.from_quat(np.stack((q0, q1)), scalar_first=True)

    def theirs():
        return Slerp([0.0, 1.0], key_rots)(t).as_euler("ZYX")

    ours()
    theirs()  # warm up
    t_ours, j_ours = best_of(ours, args.repeat)
    t_scipy, e_scipy = best_of(theirs, args.repeat)
    ratio = t_scipy / t_ours

    # agreement
    q_ours = kin.forward(j_ours)
    q_scipy = Rotation.from_euler("ZYX", e_scipy).as_quat(scalar_first=True)
    rot_diff = float(np.max(rt.quat_angle(q_ours, q_scipy)))
    branch_a = np.abs(j_ours[:, 1]) <= np.pi / 2
    ang_diff = float(np.max(np.abs((j_ours[branch_a] - e_scipy[branch_a] + np.pi) % (2 * np.pi) - np.pi)))
    step_max = float(np.max(np.abs(np.diff(j_ours, axis=0))))
    step_max_scipy = float(np.max(np.abs(np.diff(e_scipy, axis=0))))

    # per-call (control tick) cost: one quaternion, one solve near the current joints
    qs = rt.slerp(q0, q1, np.linspace(0, 1, 2000))
    t0 = time.perf_counter()
    cur = near
    for q in qs:
        cur = kin.inverse(q, near=cur)
    t_tick = (time.perf_counter() - t0) / len(qs)
    rot1 = Rotation.from_quat(qs, scalar_first=True)
    t0 = time.perf_counter()
    for i in range(len(qs)):
        rot1[i].as_euler("ZYX")
    t_tick_scipy = (time.perf_counter() - t0) / len(qs)

    print(f"samples: {n}, best of {args.repeat} runs")
    print(f"gimbalctl slerp + inverse (continuity): {t_ours * 1e3:8.2f} ms  ({t_ours / n * 1e9:6.1f} ns/sample)")
    print(f"scipy Slerp + as_euler('ZYX'):          {t_scipy * 1e3:8.2f} ms  ({t_scipy / n * 1e9:6.1f} ns/sample)")
    print(f"ratio scipy / gimbalctl: {ratio:.1f}x  (target >= {TARGET_RATIO:.0f}x: "
          f"{'met' if ratio >= TARGET_RATIO else 'NOT met'})")
    print(f"agreement: max rotation difference {rot_diff:.2e} rad; max angle difference on branch A "
          f"({int(branch_a.sum())} samples) {ang_diff:.2e} rad; largest joint step {np.degrees(step_max):.4f} deg "
          f"(scipy's principal angles: {np.degrees(step_max_scipy):.1f} deg)")
    print(f"per call: inverse(q, near) {t_tick * 1e6:.1f} us; scipy single as_euler {t_tick_scipy * 1e6:.1f} us")
    ok = rot_diff < 1e-9 and ang_diff < 1e-9
    if not ok:
        print("FAIL: answers disagree", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
