"""Benchmark: GradientProjection tick (kinematics + stiffness potential + eq. 11) against N.

Run: ``python benchmarks/bench_core.py`` (prints a Markdown table for docs/performance.md).
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
from _timing import loglog_slope, machine, median_us

from hrqp import Arm, GradientProjection, StiffnessPotential

SIZES = [10, 20, 100, 1000]


def tick_us(n: int, kind: str) -> float:
    arm = Arm.planar(n, 10.0 / n) if kind == "planar" else Arm.snake(n, 10.0 / n)
    rng = np.random.default_rng(0)
    q = rng.uniform(-0.1, 0.1, n)
    law = GradientProjection(arm, StiffnessPotential(np.linspace(1, 2, n), np.zeros(n)))
    target = arm.tip_position(q) + 0.01
    return median_us(lambda: law.step(q, target, 0.01), repeat=3000 if n <= 100 else 1000)


def peak_mb(n: int, kind: str) -> float:
    """Peak resident memory of a fresh process that builds the arm and runs 100 ticks."""
    code = (
        "import numpy as np, resource; from hrqp import *;"
        f"arm = Arm.{kind}({n}, 0.01); law = GradientProjection(arm, StiffnessPotential(1.0,"
        f" np.zeros({n}))); q = np.full({n}, 0.01); x = arm.tip_position(q)\n"
        "for _ in range(100): q = q + 0.01 * law.step(q, x, 0.01)\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip())


def main() -> None:
    print(f"machine: {machine()}\n")
    print("| arm | N | tick median (µs) | peak RSS (MB) |")
    print("|---|---:|---:|---:|")
    for kind in ("planar", "snake"):
        times = []
        for n in SIZES:
            t = tick_us(n, kind)
            times.append(t)
            print(f"| {kind} | {n} | {t:.1f} | {peak_mb(n, kind):.0f} |")
        print(f"| {kind} | slope 100->1000 | {loglog_slope(SIZES, times):.2f} | |")


if __name__ == "__main__":
    main()
