"""Requested segment times on a smooth path ("smooth" interpolation): :func:`smooth_timed` caps the path
speed inside the segments that must be slower, corrected from TOPP runs on one ``timing.Solver`` (only
what changed is re-solved), until every segment takes its target time (within MET_RTOL) or is reported
stretched. Rules and measurements: docs/planning.md (Timing).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from gimbalctl.planning.timing import MET_RTOL, Rows, Solver, TimeParameterisation, topp
from gimbalctl.planning.types import BoolArray, FloatArray, SegmentReport

__all__ = ["smooth_timed", "MET_RTOL"]

_SPILL_RTOL = 5e-4                        # a neighbour this much slower: move the cap's ramp


def smooth_timed(tp: TimeParameterisation, s: FloatArray, joints: FloatArray, m0: FloatArray, m1: FloatArray,
                 V: FloatArray, A: FloatArray, stop: BoolArray, seg_nodes: list[tuple[int, int]],
                 reports: Sequence[SegmentReport], factors: list[float],
                 solver: Solver | None = None) -> TimeParameterisation:
    """Smooth mode: cap sdot inside each segment that must be slower, so it takes its target time
    (``SegmentReport.target_s``: the requested time, or what is left until an absolute t). tp is the
    time-optimal profile; the caps start from it clipped at the cap and are corrected together from TOPP
    runs on ``solver`` (re-solving only what changed): without the interior check to 1e-5, then with it
    (``interior_fix="tighten"``) to MET_RTOL; t_k ~ cap^p with p measured from the last two runs, a segment
    faster than its request capped too, a cap moved inward where its ramp reaches into a slowed neighbour
    (docs/planning.md, Timing). A segment that cannot be brought to its request keeps its measured time:
    the planner reports it and marks it stretched when it is longer than requested.
    """
    req = [r.target_s for r in reports]
    nseg = len(seg_nodes)

    def cappable(k: int) -> bool:
        return req[k] is not None and seg_nodes[k][1] - seg_nodes[k][0] >= 2

    first = [k for k in range(nseg) if factors[k] != 1.0 and cappable(k)]
    if not first:
        return tp
    n = len(s)
    h = np.diff(s)
    free_t = [float(tp.node_times[b] - tp.node_times[a]) for a, b in seg_nodes]
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(joints, axis=0), axis=1))])
    # cheap model, all segments at once: sdot = min(optimal, c_k); bisect log c_k to the requested time
    seg_iv = np.concatenate([np.arange(seg_nodes[k][0], seg_nodes[k][1]) for k in first])
    seg_id = np.concatenate([np.full(seg_nodes[k][1] - seg_nodes[k][0], j) for j, k in enumerate(first)])
    req_arr = np.array([req[k] for k in first], dtype=float)
    sq = np.sqrt(tp.x)
    hs = h[seg_iv]
    lo = np.full(len(first), 1e-9)
    hi = np.maximum(np.array([sq[seg_nodes[k][0]:seg_nodes[k][1] + 1].max() for k in first]), 2e-9)
    for _ in range(50):
        c = np.sqrt(lo * hi)
        cc = c[seg_id]
        v0 = np.minimum(sq[seg_iv], cc)
        v1 = np.minimum(sq[seg_iv + 1], cc)
        t = np.bincount(seg_id, weights=2 * hs / np.maximum(v0 + v1, 1e-300), minlength=len(first))
        slow = t > req_arr
        lo = np.where(slow, c, lo)
        hi = np.where(slow, hi, c)
    caps = {k: float(hi[j]) for j, k in enumerate(first)}
    # nodes of segment k left uncapped at its start and its end (room for the ramps to its neighbours)
    margin = {k: [0, 0] for k in caps}
    last: dict[int, tuple[float, float]] = {}                     # the previous (cap, time) of each segment
    leverage: dict[int, float] = {}                               # d log t / d log cap measured from them

    def capped(k: int) -> tuple[int, int]:
        a, b = seg_nodes[k]
        return a + 1 + margin[k][0], b - margin[k][1]             # capped nodes [i0, i1)

    def x_caps() -> FloatArray:
        x_cap = np.full(n, np.inf)
        for k, c_k in caps.items():
            i0, i1 = capped(k)
            x_cap[i0:i1] = c_k * c_k
        return x_cap

    def correct(run: TimeParameterisation, rtol: float, ramps: bool) -> bool:
        """Update the caps (and with ramps the margins) from one run; False when nothing is left to do."""
        nt = run.node_times
        t = [float(nt[b] - nt[a]) for a, b in seg_nodes]
        changed = False
        binding = {}
        for k, c_k in list(caps.items()):
            r = req[k]
            assert r is not None
            i0, i1 = capped(k)
            peak = float(run.x[i0:i1].max())
            binding[k] = peak >= c_k * c_k * (1 - 1e-6)
            if abs(t[k] - r) <= rtol * r + 1e-9 or (t[k] > r and not binding[k]):
                continue                                          # met, or the cap no longer slows it
            if not binding[k]:                                    # too fast under a cap it does not reach
                c_k = math.sqrt(peak)
                last.pop(k, None)
            # t_k ~ c_k^p: p = -1 when all of the segment is under the cap (less where ramps take a share),
            # measured from the previous run of the same cap layout, clamped to [-1, -0.25]
            prev = last.get(k)
            if prev is not None and abs(math.log(c_k / prev[0])) > 1e-6 and t[k] > 0:
                leverage[k] = math.log(t[k] / prev[1]) / math.log(c_k / prev[0])
            p = min(-0.25, max(-1.0, leverage.get(k, -1.0)))
            last[k] = (c_k, t[k])
            caps[k] = c_k * (t[k] / r) ** (-1.0 / p)
            changed = True
        for k in range(nseg):                                     # faster than requested: cap it too
            r = req[k]
            if k in caps or not cappable(k) or r is None or t[k] >= r * (1 - rtol):
                continue
            a, b = seg_nodes[k]
            caps[k] = float(np.sqrt(run.x[a + 1:b].max())) * t[k] / r
            margin[k] = [0, 0]
            binding[k] = True
            changed = True
        for k in list(caps) if ramps else ():                    # ramps reaching into slowed neighbours
            a, b = seg_nodes[k]
            for side, j, node in ((0, k - 1, a), (1, k + 1, b)):
                if not 0 <= j < nseg or stop[node]:
                    continue
                ja, jb = seg_nodes[j]
                if jb - ja < 1:
                    continue
                rj = req[j]
                want = rj if (j in caps and rj is not None) else free_t[j]
                if t[j] <= want * (1 + _SPILL_RTOL) or (j in caps and leverage.get(j, -1.0) < -0.5):
                    continue                                      # on time, or its own cap can still fix it
                # the ramp: the shared node well below the uncapped profile (1 %: the runs here skip the
                # interior check, which the uncapped profile has), the run rising from it into j (it
                # decelerates into k), and the nodes of j after it that are still well below
                inner = np.arange(node - 1, ja, -1) if side == 0 else np.arange(node + 1, jb)
                xr = run.x[inner]
                if not (len(inner) and run.x[node] < tp.x[node] * 0.99 and xr[0] > run.x[node]):
                    continue
                ok = (xr > np.concatenate([[run.x[node]], xr[:-1]])) & (xr < tp.x[inner] * 0.99)
                m = len(inner) if ok.all() else int(np.argmin(ok))
                far = int(inner[m - 1]) if m else node
                d = abs(float(cum[node] - cum[far]))
                i0, i1 = capped(k)
                if side == 0:
                    need = (cum[i0] - cum[a] + d) * 1.25 + 1e-12
                    new = int(np.searchsorted(cum[a + 1:b], cum[a] + need))   # cap starts at node a + 1 + new
                else:
                    need = (cum[b] - cum[i1 - 1] + d) * 1.25 + 1e-12
                    # the last capped node b - 1 - new: the last node of k with cum <= cum[b] - need
                    new = b - a - int(np.searchsorted(cum[a:b], cum[b] - need, side="right"))
                other = margin[k][1 - side]
                new = min(new, b - a - 3 - other)                 # keep two capped nodes (one interval)
                if new > margin[k][side]:
                    margin[k][side] = new
                    last.pop(k, None)
                    leverage.pop(k, None)
                    changed = True
        return changed

    if solver is None:
        solver = Solver(Rows(s, joints, m0, m1, V, A))
    best = tp
    for _ in range(16):
        best = topp(s, joints, m0, m1, V, A, stop=stop, x_cap=x_caps(), check_interior=False, solver=solver)
        if not correct(best, 1e-5, True):
            break
    # the final profile with the interior limit check, fixed locally; where that moved a segment's time
    # by more than MET_RTOL, a few more corrections with the check on
    final = topp(s, joints, m0, m1, V, A, stop=stop, x_cap=x_caps(), interior_fix="tighten", solver=solver)
    for _ in range(4):
        if not correct(final, MET_RTOL, False):
            break
        final = topp(s, joints, m0, m1, V, A, stop=stop, x_cap=x_caps(), interior_fix="tighten", solver=solver)
    return final
