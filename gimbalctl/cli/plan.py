"""``gimbalctl plan``: dry-run a trajectory file (timing, peak rates, lock margin and windows; ``--plot``).

The text report fits 80 columns (file paths aside); long tables (segments, lock windows) show their first
and last rows and a "... N more" line unless ``--all``; ``--json`` always has every row."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from gimbalctl.cli.common import (
    AXES,
    MissingDependencyError,
    UsageError,
    add_common,
    add_on_lock,
    add_trajectory_source,
    by_kind,
    err,
    json_out,
    load_config,
    load_trajectory,
    norm_text,
    out,
    plan_spec,
    show_warnings,
    trajectory_file,
    want_json,
)
from gimbalctl.reports import plan_report
from gimbalctl.view.options import add_view_options

ORDER = 40
#: A table of more than TABLE_MAX rows shows its first and last TABLE_HEAD rows (``--all``: every row).
TABLE_MAX = 20
TABLE_HEAD = 5
INDENT = " " * 13


def register(subs: Any) -> None:
    p = subs.add("plan", "dry-run a trajectory file: timing, peak rates, lock margin",
                 "Load and plan a trajectory file (TOML or CSV) without moving: duration, per-segment "
                 "times, stretched segments, peak joint rates against the limits, minimum lock margin "
                 "and the warning windows. --plot draws joint angles, velocities and the lock margin "
                 "(needs matplotlib: pip install 'gimbalctl[plot]').",
                 examples=("gimbalctl plan config/trajectories/tour.toml", "gimbalctl plan --example near_lock",
                           "gimbalctl plan config/trajectories/near_lock.toml --plot near_lock.png",
                           "gimbalctl plan --example near_lock --view",
                           "gimbalctl plan config/trajectories/figure8.csv --all"))
    add_trajectory_source(p)
    p.add_argument("--plot", metavar="OUT.png", default=None, help="write a plot to this image file")
    p.add_argument("--all", dest="all_rows", action="store_true",
                   help=f"list every segment and lock window (default: the first and last "
                        f"{TABLE_HEAD} when there are more than {TABLE_MAX})")
    add_on_lock(p)
    add_view_options(p, live=False)
    add_common(p, with_json=True)
    p.set_defaults(func=run)


def collapsed(rows: list[Any], *, all_rows: bool = False) -> tuple[list[Any], int, list[Any]]:
    """``(head, hidden, tail)`` of a table: every row in ``head`` when ``all_rows`` or at most TABLE_MAX rows,
    else the first and the last TABLE_HEAD rows and the number left out."""
    if all_rows or len(rows) <= TABLE_MAX:
        return list(rows), 0, []
    return list(rows[:TABLE_HEAD]), len(rows) - 2 * TABLE_HEAD, list(rows[-TABLE_HEAD:])


def _pct(v: float, limit: float) -> str:
    return f"({100 * v / limit:.0f}%)" if limit else ""


def print_plan_report(rep: dict[str, Any], *, all_rows: bool = False) -> None:
    """The report as text, fitted to 80 columns (a long file path aside; notes wrapped to the terminal)."""
    name = f" {rep['name']!r}" if rep.get("name") else ""
    out(f"trajectory{name} from {rep['file']}")
    out(f"{INDENT}{rep['waypoints']} waypoints, interpolation {rep.get('interpolation') or '-'}")
    out(f"duration     {rep['duration_s']:.3f} s ({rep['samples']} samples)")
    out("segments     #   requested   planned")

    def seg_row(s: dict[str, Any]) -> None:
        req = "-" if s["requested_s"] is None else f"{s['requested_s']:.3f} s"
        mark = "  STRETCHED" if s["stretched"] else ""
        out(f"{INDENT}{s['index']:<3d} {req:>9s}   {s['planned_s']:.3f} s{mark}")

    head, hidden, tail = collapsed(rep["segments"], all_rows=all_rows)
    for s in head:
        seg_row(s)
    if hidden:
        n_hidden_str = sum(1 for s in rep["segments"][TABLE_HEAD:-TABLE_HEAD] if s["stretched"])
        out(f"{INDENT}... {hidden} more segment(s)"
            + (f", {n_hidden_str} of them stretched" if n_hidden_str else "") + " (--all lists them)")
    for s in tail:
        seg_row(s)
    n_str = sum(1 for s in rep["segments"] if s["stretched"])
    if n_str:
        out(f"{INDENT}{n_str} segment(s) stretched to respect the servo limits")
    out(f"{INDENT}" + "".join(f"{n:<17s}" for n in AXES).rstrip())
    v, vl = rep["peak_joint_rates_dps"], rep["velocity_limits_dps"]
    a, al = rep["peak_joint_accels_dps2"], rep["accel_limits_dps2"]
    out("peak rate    " + "".join(f"{f'{v[n]:.1f} {_pct(v[n], vl[n])}':<17s}" for n in AXES) + "deg/s")
    out("rate limit   " + "".join(f"{f'{vl[n]:.1f}':<17s}" for n in AXES) + "deg/s")
    out("peak accel   " + "".join(f"{f'{a[n]:.1f} {_pct(a[n], al[n])}':<17s}" for n in AXES) + "deg/s^2")
    out("accel limit  " + "".join(f"{f'{al[n]:.1f}':<17s}" for n in AXES) + "deg/s^2")
    out(f"lock margin  min {rep['min_lock_margin_deg']:.2f} deg at t = {rep['min_lock_margin_time_s']:.3f} s "
        f"(warning threshold {rep['lock_threshold_deg']:.2f} deg)")
    head, hidden, tail = collapsed(rep["lock_windows"], all_rows=all_rows)
    for i, w in enumerate(head + tail):
        if hidden and i == len(head):
            out(f"  ... {hidden} more window(s) near lock (--all lists them)")
        rates = ", ".join(f"{n} {v:.1f}" for n, v in w["peak_joint_rates_dps"].items())
        out(f"  near lock  t {w['t_start_s']:.3f}-{w['t_end_s']:.3f} s, min margin {w['min_margin_deg']:.2f} deg")
        out(f"{INDENT}peak rates {rates} deg/s")
    if not rep["lock_windows"]:
        out(f"{INDENT}no warning windows")
    if rep.get("lock_avoided"):
        out(f"{INDENT}on_lock = avoid: detour planned, largest deviation from the requested path "
            f"{rep['lock_max_deviation_deg']:.2f} deg", fit=True)
    if rep.get("lock_unavoidable_waypoints"):
        out(f"{INDENT}waypoints inside the threshold (not avoidable): "
            + ", ".join(rep["lock_unavoidable_waypoints"]), fit=True)
    shown, left = by_kind(rep.get("notes", []), all_rows=all_rows)
    for note in shown:
        out(f"note         {norm_text(note)}", fit=True, indent=INDENT)
    for n, example in left:
        words = norm_text(example).split()
        out(f"note         ... and {n} more like '{' '.join(words[:8])} ...' (--all lists them)", fit=True,
            indent=INDENT)


#: a plot draws at most about this many points per line; longer plans are drawn as their envelope
PLOT_POINTS = 20000


def plot_series(traj: Any, kin: Any, max_points: int = PLOT_POINTS) -> tuple[Any, Any, Any, Any]:
    """``(t, joints_deg, rates_deg_s, lock_margin_deg)`` to draw, read from the plan's sample blocks (a
    long plan's samples are never all held): every sample when there are at most ``max_points``, else the
    lowest and the highest value of each bucket of k samples (k a power of two), so peaks stay drawn."""
    import numpy as np

    n = len(traj)
    k = 1                                 # 2 points a bucket of k: at most max_points in all
    while n > max_points and 2 * n > k * max_points and k < 65536:
        k *= 2
    parts: list[Any] = []
    for b in traj.blocks(65536, quats=False):
        cols = np.column_stack([np.degrees(b.joints), np.degrees(b.joint_velocities),
                                np.degrees(np.asarray(kin.lock_margin(b.joints), dtype=float))])
        if k == 1:
            parts.append((np.asarray(b.times, float), cols))
            continue
        starts = np.arange(0, len(b.times), k)
        ends = np.minimum(starts + k, len(b.times)) - 1
        lo, hi = np.minimum.reduceat(cols, starts, axis=0), np.maximum.reduceat(cols, starts, axis=0)
        t2 = np.column_stack([b.times[starts], b.times[ends]]).ravel()
        parts.append((t2, np.stack([lo, hi], axis=1).reshape(-1, cols.shape[1])))
    t = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0)
    c = np.concatenate([p[1] for p in parts]) if parts else np.zeros((0, 7))
    return t, c[:, 0:3], c[:, 3:6], c[:, 6]


def plan_figure(traj: Any, config: Any, source: str = "") -> Any:
    """The --plot figure (matplotlib, Agg): joint angles, joint rates with the velocity limits, the lock
    margin with the warning threshold as configured; ``source`` (the trajectory file) in the title."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise MissingDependencyError(
            f"--plot needs matplotlib ({exc}); install the plot extra: pip install 'gimbalctl[plot]'"
        ) from None
    import numpy as np

    from gimbalctl.kinematics import GimbalKinematics

    kin = GimbalKinematics.from_config(config)
    t, joints, rates, margin = plot_series(traj, kin)
    thr = math.degrees(float(traj.lock.threshold_rad))
    fig, axs = plt.subplots(3, 1, sharex=True, figsize=(9, 8))
    for i, n in enumerate(AXES):
        axs[0].plot(t, joints[:, i], label=n)
        axs[1].plot(t, rates[:, i], label=n)
    vmax = np.degrees(np.asarray(config.max_velocity_rad_s(), dtype=float))
    same = bool(np.allclose(vmax, vmax[0]))
    for i, n in enumerate(AXES):
        label = (f"limit +-{vmax[i]:.1f} deg/s" if same and i == 0 else
                 None if same else f"{n} limit +-{vmax[i]:.1f} deg/s")
        color = "k" if same else f"C{i}"
        axs[1].axhline(vmax[i], ls=":", lw=0.8, color=color, label=label)
        axs[1].axhline(-vmax[i], ls=":", lw=0.8, color=color)
    axs[0].set_ylabel("joint angle (deg)")
    axs[1].set_ylabel("joint rate (deg/s)")
    axs[2].plot(t, margin, color="k", label="lock margin")
    axs[2].axhspan(0, thr, color="tab:red", alpha=0.2, label=f"< {thr:.4g} deg (lock_warn_deg)")
    axs[2].set_ylabel("lock margin (deg)")
    axs[2].set_xlabel("time (s)")
    for w in traj.lock.windows:
        for ax in axs:
            ax.axvspan(float(w[0]), float(w[1]), color="tab:red", alpha=0.08)
    for ax in axs:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    name = Path(source).name if source else "planned trajectory"
    fig.suptitle(f"{name}: planned, {traj.duration:.2f} s, min lock margin "
                 f"{math.degrees(float(traj.lock.min_margin_rad)):.2f} deg")
    fig.tight_layout()
    return fig


def plot_plan(traj: Any, config: Any, out_path: str, source: str = "") -> None:
    """Write the --plot figure to ``out_path``."""
    fig = plan_figure(traj, config, source)
    import matplotlib.pyplot as plt

    try:
        fig.savefig(out_path)
    except OSError as exc:
        raise UsageError(f"--plot {out_path!r}: cannot write the image: {exc}") from None
    finally:
        plt.close(fig)


def run(args: argparse.Namespace) -> int:
    if args.plot is not None:
        # Fail fast (before planning) when the plot extra is missing.
        try:
            import matplotlib  # noqa: F401
        except ImportError as exc:
            raise MissingDependencyError(
                f"--plot needs matplotlib ({exc}); install the plot extra: "
                "pip install 'gimbalctl[plot]'") from None
    config = load_config(args, on_lock=args.on_lock)
    path = trajectory_file(args)
    spec = load_trajectory(path)
    traj = plan_spec(spec, config)
    show_warnings(traj.report, all_rows=args.all_rows, hint="--all or --json lists them all")
    rep = plan_report(traj, spec, config, path)
    if args.plot is not None:
        plot_plan(traj, config, args.plot, source=path)
        rep["plot"] = args.plot
    if want_json(args):
        json_out(rep)
    else:
        print_plan_report(rep, all_rows=args.all_rows)
        if args.plot is not None:
            out(f"plot written to {args.plot}")
    if args.view:              # an animated preview in the browser; nothing moves
        from gimbalctl.view.options import plan_view

        return plan_view(args, config, traj, path, say=err, usage_error=UsageError)
    return 0
