"""Benchmark: the worst tick of the QP controller in closed loop (issue 11, item 4).

Run: ``python benchmarks/bench_worst_tick.py [--quick] [--plot PATH]`` (prints the Markdown
table of docs/performance.md; ``--plot`` also draws the tick-time distributions).

What is timed is what a user runs: ``QPController.step`` whole (kinematics, stiffness plus
electric field in the null space with step control, speed and position limits, clearance rows
with their post-step check, OSQP with its active-set steps, Clarabel fallback, safe stop), with
``q`` changing every tick (explicit Euler). For each arm (planar and snake, N = 20, 100 and
1000 links, 10 m long) ``SCENES`` seeded scenes (:func:`hrqp.audit.clutter_scene`: 12 point
and line obstacles 15 cm or more from the arm) run ``TICKS`` timed ticks each after ``WARMUP``
untimed ones, the scenes taking turns tick by tick, the tip on a 0.8 m circle, so links
approach and leave obstacles and rows come and go.

The machine's own noise is measured the same way, in the same run: a fixed NumPy workload of
about the tick's median, timed once per round of the scenes' ticks (so in the same seconds as
the ticks). The machine's speed also drifts over a run (on a shared 2-core machine by up to 2x
for tens of seconds); the "local" column puts each tick over the median of its own scene's
ticks within +-25 ticks of it, which takes the drift out and leaves the tick's own tail.

After the warm-up, the objects made so far (the scenes, their controllers, the imported
modules) are frozen out of the garbage collector (``gc.freeze()``), as ``hrqp serve``'s loop
does and as any real-time loop in Python should: otherwise a full collection over them
(65 to 78 ms with the ten 1000-link scenes) lands in a tick now and then, the interpreter's
pause and not the controller's.
"""

from __future__ import annotations

import argparse
import collections
import gc
import math
import time
from typing import NamedTuple

import numpy as np
from _timing import machine
from numpy.lib.stride_tricks import sliding_window_view

from hrqp.audit import ClutterScene, clutter_scene

SIZES = [20, 100, 1000]
KINDS = ["planar", "snake"]
SCENES = 10
TICKS = 300  # timed ticks per scene: 3000 per arm
WARMUP = 20  # untimed ticks per scene (compilation, first workspaces)
LOCAL = 25  # ticks either side of a tick whose median is its local reference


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
    local: np.ndarray
    """Each tick's time over the median of its scene's ticks within ``LOCAL`` of it."""
    noise: np.ndarray
    """The noise workload's times, one per round of ticks."""
    stages: collections.Counter
    codes: collections.Counter
    rows_changed: int
    probed: np.ndarray
    """Whether each tick ran the step control's curvature probe (a second field evaluation)."""


def run(kind: str, n: int, scenes: int, ticks: int) -> Run:
    """Time ``ticks`` closed-loop ticks in each of ``scenes`` scenes, interleaved.

    The scenes take turns tick by tick, so that the machine's drift over the run falls on all
    of them alike and the pooled ratios compare the scenes' own costs.
    """
    loops = [_Loop(clutter_scene(kind, n, seed)) for seed in range(scenes)]
    for i in range(WARMUP):
        for loop in loops:
            loop.tick(i)
    workload = Noise(np.median([loop.last for loop in loops]))
    noise_times = np.empty(ticks)
    gc.collect()
    gc.freeze()  # what set-up made is never scanned again (as hrqp serve's loop does)
    try:
        for i in range(WARMUP, WARMUP + ticks):
            for loop in loops:
                loop.tick(i, record=True)
            noise_times[i - WARMUP] = workload.time()
    finally:
        gc.unfreeze()
    seconds = np.concatenate([loop.seconds for loop in loops])
    relative = np.concatenate([loop.seconds / np.median(loop.seconds) for loop in loops])
    local = np.concatenate([loop.seconds / local_median(loop.seconds) for loop in loops])
    stages, codes = collections.Counter(), collections.Counter()
    for loop in loops:
        stages.update(loop.stages)
        codes.update(loop.codes)
    changed = sum(loop.changed for loop in loops)
    probed = np.concatenate([np.array(loop.probed, dtype=bool) for loop in loops])
    return Run(seconds, relative, local, noise_times, stages, codes, changed, probed)


def local_median(seconds: np.ndarray) -> np.ndarray:
    """The median of the ticks within ``LOCAL`` of each tick (fewer at the ends)."""
    padded = np.pad(seconds, LOCAL, mode="reflect")
    return np.median(sliding_window_view(padded, 2 * LOCAL + 1), axis=1)


class _Loop:
    """One scene's closed loop: its controller, state and timed ticks."""

    def __init__(self, clutter: ClutterScene) -> None:
        self.arm, self.q, self.ctrl = clutter.arm, clutter.q0, clutter.controller()
        self.x0 = self.arm.tip_position(self.q)
        self.times: list[float] = []
        self.probed: list[bool] = []
        self.stages: collections.Counter = collections.Counter()
        self.codes: collections.Counter = collections.Counter()
        self.changed, self.active = 0, -1
        self.last = math.nan

    @property
    def seconds(self) -> np.ndarray:
        return np.array(self.times)

    def tick(self, i: int, record: bool = False) -> None:
        target = circle(self.x0, i)
        start = time.perf_counter()
        qdot = self.ctrl.step(self.q, target, 0.01)
        elapsed = self.last = time.perf_counter() - start
        self.q = self.arm.integrate(self.q, 0.01 * qdot)
        if not record:
            return
        status = self.ctrl.status
        self.times.append(elapsed)
        self.probed.append(self.ctrl.control is not None and self.ctrl.control.probed)
        self.stages[" > ".join(status.stages)] += 1
        self.codes[status.code.value] += 1
        self.changed += status.active_rows != self.active
        self.active = status.active_rows


class Noise:
    """A fixed NumPy workload of about ``seconds_per_call``, timed call by call."""

    def __init__(self, seconds_per_call: float) -> None:
        a = np.random.default_rng(0).normal(size=(64, 64))
        self._a, self._b = a, a @ a.T + 64.0 * np.eye(64)
        self._reps = 50
        start = time.perf_counter()
        self._work()
        per_rep = (time.perf_counter() - start) / 50
        self._reps = max(1, round(seconds_per_call / per_rep))

    def _work(self) -> None:
        for _ in range(self._reps):
            np.linalg.solve(self._b, self._a)

    def time(self) -> float:
        """One call's time (s)."""
        start = time.perf_counter()
        self._work()
        return time.perf_counter() - start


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
        "| per scene: p99 / max | local: p99 / max | noise: p99 / max | row-set changes "
        "| non-optimal ticks | probing ticks: share / median | stages beyond one solve |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    results = {}
    for kind in KINDS:
        for n in SIZES:
            r = results[kind, n] = run(kind, n, scenes, ticks)
            med, p99, worst, p999 = ratios(r.seconds)
            _, n99, nmax, _ = ratios(r.noise)
            _, s99, smax, _ = ratios(r.relative)
            _, l99, lmax, _ = ratios(r.local)
            other = sum(c for code, c in r.codes.items() if code != "optimal")
            extra = {s: c for s, c in r.stages.items() if s != "osqp"}
            shown = ", ".join(f"{s}: {c}" for s, c in sorted(extra.items(), key=lambda x: -x[1]))
            probing = r.seconds[r.probed]
            probe_med = np.median(probing) * 1e6 / med if probing.size else math.nan
            print(
                f"| {kind} | {n} | {r.seconds.size} | {med:.0f} | {p99:.2f} | {worst:.1f} "
                f"| {p999:.1f} | {s99:.2f} / {smax:.1f} | {l99:.2f} / {lmax:.1f} "
                f"| {n99:.2f} / {nmax:.1f} "
                f"| {r.rows_changed} | {other} "
                f"| {r.probed.mean():.0%} / {probe_med:.2f} "
                f"| {shown[:160]} |"
            )
    if args.plot:
        plot(results, args.plot)


if __name__ == "__main__":
    main()
