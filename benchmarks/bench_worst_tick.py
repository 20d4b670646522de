"""Benchmark: the worst tick of the QP controller in closed loop (issue 11, item 4).

Run: ``python benchmarks/bench_worst_tick.py [--quick] [--plot PATH]`` (prints the Markdown
table of docs/performance.md; ``--plot`` also draws the tick-time distributions).

What is timed is what a user runs: ``QPController.step`` whole (kinematics, stiffness plus
electric field in the null space with step control, speed and position limits, clearance rows
with their post-step check, OSQP with its active-set steps, Clarabel fallback, safe stop), with
``q`` changing every tick (explicit Euler). For each arm (planar and snake, N = 20, 100 and
1000 links, 10 m long) ``SCENES`` seeded scenes (:func:`hrqp.audit.clutter_scene`: 12 point
and line obstacles 15 cm or more from the arm) run ``TICKS`` timed ticks each after ``WARMUP``
untimed ones, the tip on a 0.8 m circle, so links approach and leave obstacles and rows come
and go.

The machine's own noise is measured the same way, in the same run: a fixed NumPy workload of
about the tick's median, timed as often as the ticks.
"""

from __future__ import annotations

import argparse
import collections
import math
import time
from typing import NamedTuple

import numpy as np
from _timing import machine

from hrqp.audit import clutter_scene

SIZES = [20, 100, 1000]
KINDS = ["planar", "snake"]
SCENES = 10
TICKS = 300  # timed ticks per scene: 3000 per arm
WARMUP = 20  # untimed ticks per scene (compilation, first workspaces)


def circle(x0: np.ndarray, i: int) -> np.ndarray:
    """Tick ``i``'s target: ``x0`` moved along a 0.8 m circle (in the first two axes)."""
    t = 0.007 * i
    x = x0.copy()
    x[0] += 0.8 * (math.cos(t) - 1.0)
    x[1] += 0.8 * math.sin(t)
    return x


class Run(NamedTuple):
    """The timed ticks of one arm, all scenes together."""

    seconds: np.ndarray
    relative: np.ndarray
    """Each tick's time over its own scene's median."""
    stages: collections.Counter
    codes: collections.Counter
    rows_changed: int


def run(kind: str, n: int, scenes: int, ticks: int) -> Run:
    """Time ``ticks`` closed-loop ticks in each of ``scenes`` scenes."""
    seconds, relative = [], []
    stages, codes, changed = collections.Counter(), collections.Counter(), 0
    for seed in range(scenes):
        start_of_scene = len(seconds)
        clutter = clutter_scene(kind, n, seed)
        arm, q, ctrl = clutter.arm, clutter.q0, clutter.controller()
        x0, active = arm.tip_position(q), -1
        for i in range(WARMUP + ticks):
            target = circle(x0, i)
            start = time.perf_counter()
            qdot = ctrl.step(q, target, 0.01)
            elapsed = time.perf_counter() - start
            q = arm.integrate(q, 0.01 * qdot)
            if i < WARMUP:
                continue
            status = ctrl.status
            seconds.append(elapsed)
            stages[" > ".join(status.stages)] += 1
            codes[status.code.value] += 1
            changed += status.active_rows != active
            active = status.active_rows
        mine = np.array(seconds[start_of_scene:])
        relative.extend(mine / np.median(mine))
    return Run(np.array(seconds), np.array(relative), stages, codes, changed)


def noise(seconds_per_call: float, count: int) -> np.ndarray:
    """Times of a fixed NumPy workload of about ``seconds_per_call``, ``count`` times."""
    a = np.random.default_rng(0).normal(size=(64, 64))
    b = a @ a.T + 64.0 * np.eye(64)

    def work(reps: int) -> None:
        for _ in range(reps):
            np.linalg.solve(b, a)

    start = time.perf_counter()
    work(50)
    reps = max(1, round(seconds_per_call / ((time.perf_counter() - start) / 50)))
    out = np.empty(count)
    for i in range(count):
        start = time.perf_counter()
        work(reps)
        out[i] = time.perf_counter() - start
    return out


def ratios(seconds: np.ndarray) -> tuple[float, float, float, float]:
    """Median (µs), p99/median, max/median and p99.9/median."""
    med = float(np.median(seconds))
    return (
        med * 1e6,
        float(np.percentile(seconds, 99)) / med,
        float(seconds.max()) / med,
        float(np.percentile(seconds, 99.9)) / med,
    )


def plot(results: dict[tuple[str, int], Run], path: str) -> None:
    """Distribution of tick time over median, one curve per arm (survival function)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for (kind, n), r in results.items():
        x = np.sort(r.seconds / np.median(r.seconds))
        survival = 1.0 - np.arange(x.size) / x.size
        ax.step(x, survival, where="post", label=f"{kind} N={n}")
    ax.axvline(2.0, color="grey", ls="--", lw=0.8)
    ax.axvline(10.0, color="grey", ls=":", lw=0.8)
    ax.axhline(0.01, color="grey", ls="--", lw=0.8)
    ax.set(
        xscale="log",
        yscale="log",
        xlabel="tick time / median",
        ylabel="share of ticks slower",
        title="QPController.step in closed loop (3000 ticks per arm)",
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 scenes of 100 ticks per arm")
    parser.add_argument("--plot", help="write the distribution figure here (PNG)")
    args = parser.parse_args()
    scenes, ticks = (2, 100) if args.quick else (SCENES, TICKS)
    print(f"machine: {machine()}\n")
    print(
        "| arm | N | ticks | median (µs) | p99 / median | max / median | p99.9 / median "
        "| per scene: p99 / max | noise: p99 / max | row-set changes | non-optimal ticks "
        "| stages beyond one solve |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    results = {}
    for kind in KINDS:
        for n in SIZES:
            r = results[kind, n] = run(kind, n, scenes, ticks)
            med, p99, worst, p999 = ratios(r.seconds)
            _, n99, nmax, _ = ratios(noise(med * 1e-6, r.seconds.size))
            _, s99, smax, _ = ratios(r.relative)
            other = sum(c for code, c in r.codes.items() if code != "optimal")
            extra = {s: c for s, c in r.stages.items() if s != "osqp"}
            shown = ", ".join(f"{s}: {c}" for s, c in sorted(extra.items(), key=lambda x: -x[1]))
            print(
                f"| {kind} | {n} | {r.seconds.size} | {med:.0f} | {p99:.2f} | {worst:.1f} "
                f"| {p999:.1f} | {s99:.2f} / {smax:.1f} | {n99:.2f} / {nmax:.1f} "
                f"| {r.rows_changed} | {other} "
                f"| {shown[:160]} |"
            )
    if args.plot:
        plot(results, args.plot)


if __name__ == "__main__":
    main()
