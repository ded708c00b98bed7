"""Starts (issue: performance, target 5): the wall time of whole commands, from exec to exit.

Each round runs, back to back in one shuffled order, the interpreter floor (``python -c pass``), the
floor plus ``import numpy`` (what every numeric command pays), and three gimbalctl commands:

* ``gimbalctl --help``                                     target < 0.15 s (no numpy before it is needed)
* ``gimbalctl --port 'sim://?clock=virtual' status``       target < 0.4 s
* ``gimbalctl --port 'sim://?clock=virtual' play --example tour --no-progress``   target < 1 s

and prints, per command, the median and range of the rounds and the ratio to the interpreter floor in the
same rounds. Byte-code caches are allowed (as after an install), so run once before timing.

    python bench/bench_starts.py [--rounds 9] [--out bench/results/starts.txt]
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable
VIRTUAL = "sim://?clock=virtual"

CASES: list[tuple[str, list[str], float | None]] = [
    ("python -c pass (floor)", [PY, "-c", "pass"], None),
    ("python -c 'import numpy'", [PY, "-c", "import numpy"], None),
    ("gimbalctl --help", [PY, "-m", "gimbalctl", "--help"], 0.15),
    ("gimbalctl status (virtual sim)", [PY, "-m", "gimbalctl", "--port", VIRTUAL, "status"], 0.4),
    ("gimbalctl play --example tour (virtual clock)",
     [PY, "-m", "gimbalctl", "--port", VIRTUAL, "play", "--example", "tour", "--no-progress"], 1.0),
]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)          # as installed: byte-code caches are used
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env["COLUMNS"] = "100"
    return env


def _time(cmd: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: exit {proc.returncode}: {proc.stderr.strip()[-300:]}")
    return dt


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--out", type=Path, default=None, help="also write the table to this file")
    a = ap.parse_args()
    env = _env()
    for _name, cmd, _target in CASES:                 # warm the byte-code caches and the page cache
        _time(cmd, env)
    load0 = os.getloadavg()
    times: dict[str, list[float]] = {name: [] for name, _c, _t in CASES}
    ratios: dict[str, list[float]] = {name: [] for name, _c, _t in CASES}
    rng = random.Random(1)
    for _r in range(a.rounds):
        order = list(CASES)
        rng.shuffle(order)
        this = {name: _time(cmd, env) for name, cmd, _t in order}
        for name in this:
            times[name].append(this[name])
            ratios[name].append(this[name] / this[CASES[0][0]])
    load1 = os.getloadavg()
    lines = [f"whole-command wall times, {a.rounds} shuffled rounds, python {sys.version.split()[0]}, "
             f"{os.cpu_count()} cpus; load average at start {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}, "
             f"at end {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}",
             f"{'command':48s} {'median s':>9s} {'min s':>7s} {'max s':>7s} {'x floor':>8s}  target"]
    for name, _cmd, target in CASES:
        ts = times[name]
        med = statistics.median(ts)
        verdict = "" if target is None else f"< {target:g} s: {'MET' if med < target else 'NOT MET'} (median)"
        lines.append(f"{name:48s} {med:9.3f} {min(ts):7.3f} {max(ts):7.3f} "
                     f"{statistics.median(ratios[name]):8.2f}  {verdict}")
    text = "\n".join(lines)
    print(text)
    if a.out is not None:
        a.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
