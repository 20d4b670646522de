"""Benchmark: self-collision in a cluttered 3-D scene (issue 15's performance target).

Run: ``python benchmarks/bench_self.py [--quick]`` (prints the Markdown table of
docs/performance.md).

A snake of N = 20, 100 and 1000 links (10 m, in a seeded 3-D wiggle whose distant links come
within about 0.25 m of one another, inside the self-collision cut-off of 0.3 m) among 10 boxes
and 5 capsules placed around its body, its tip on a 0.3 m circle,
dt = 0.01 s, ``q`` changing every tick (explicit Euler). Two QP loops (OSQP) take turns tick by
tick in one process:

- without self-collision: the stiffness and the solids' charges in the null space, the URDF's
  limits, the solids' clearance rows (coal, d_s = 0.03 m);
- with self-collision: the same, plus the self-repulsion in the null space and the
  self-clearance rows (d_s = 0.02 m), both through the broadphase of :mod:`hrqp.selfcollision`.

Timed: the controller's whole step. Reported: median and p99 per loop, their ratio, and the
broadphase's pairs (within the cut-off) and candidates (measured exactly) per tick.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from _timing import machine

from hrqp import Arm, StiffnessPotential
from hrqp.electric import ElectricPotential
from hrqp.obstacles import ObstacleSet
from hrqp.potentials import Field
from hrqp.qp import (
    PositionLimit,
    QPController,
    SelfClearanceLimit,
    SolidClearanceLimit,
    VelocityLimit,
)
from hrqp.self_field import SelfRepulsion
from hrqp.selfcollision import close_pairs
from hrqp.solids import Box, Capsule, LinkGeometry, min_solid_distance

DT, LINK_RADIUS, LENGTH, CUTOFF = 0.01, 0.01, 10.0, 0.3


def _wiggle(arm: Arm) -> np.ndarray:
    """Joint angles of a 3-D wiggle (a seeded sine of the joints plus noise) whose far links
    come within about 0.25 m of one another (N = 100 and 1000)."""
    n, rng = arm.nv, np.random.default_rng(0)
    wave = np.sin(np.arange(n) * 2.0 * math.pi / max(n / 8.0, 2.0))
    return 0.6 * wave * math.sqrt(2.0 / max(n / 10.0, 1.0)) + rng.normal(scale=0.05, size=n)


def _scene(arm: Arm, q: np.ndarray, seed: int = 0) -> list:
    """10 boxes and 5 capsules near the body, none closer than 0.1 m to it."""
    rng, points = np.random.default_rng(seed), arm.points(q)
    geometry, solids = LinkGeometry(arm.link_lengths(), LINK_RADIUS), []
    while len(solids) < 15:
        near = points[rng.integers(len(points))] + rng.normal(scale=0.4, size=3)
        if len(solids) < 10:
            solid = Box(near, rng.uniform(0.1, 0.4, 3))
        else:
            solid = Capsule(near, near + rng.normal(scale=0.5, size=3), 0.05)
        if min_solid_distance(points, [solid], geometry) > 0.1:
            solids.append(solid)
    return solids


class _Loop:
    def __init__(self, arm, q0, controller, target) -> None:
        self.arm, self.q, self.ctrl, self.target = arm, q0.copy(), controller, target
        self.times: list[float] = []
        self.pairs: list[int] = []
        self.candidates: list[int] = []

    def tick(self, i: int, record: bool, cutoff: float | None, gap: int) -> None:
        start = time.perf_counter()
        qdot = self.ctrl.step(self.q, self.target(i), DT)
        elapsed = time.perf_counter() - start
        if record:
            self.times.append(elapsed)
            if cutoff is not None:
                found = close_pairs(self.arm.points(self.q), cutoff, gap)
                self.pairs.append(len(found.pairs))
                self.candidates.append(found.candidates)
        self.q = self.arm.integrate(self.q, DT * qdot)


def loops(n: int) -> tuple[dict[str, _Loop], float, int]:
    arm = Arm.snake(n, LENGTH / n, lower=-math.pi, upper=math.pi, velocity=2.0)
    q0 = arm.configuration(_wiggle(arm))
    solids = _scene(arm, q0)
    charges = ObstacleSet([c for s in solids for c in s.charges(1.0)])
    base = [StiffnessPotential(1.0, q0, arm), ElectricPotential(arm, charges, 1.0, 1e-4)]
    # Links nearer along the chain than the cut-off are always within it of one another (a
    # straight run): their repulsion would only stiffen the chain, so the pairs start there.
    gap = math.ceil(CUTOFF / (LENGTH / n)) + 1
    repulsion = SelfRepulsion(arm, 1e-4, 1.0, cutoff=CUTOFF, min_gap=gap)

    def limits(with_self: bool) -> list:
        rows = [VelocityLimit(arm), PositionLimit(arm)]
        rows.append(
            SolidClearanceLimit(
                arm, solids, safety_distance=0.03, influence_distance=0.15, link_radius=LINK_RADIUS
            )
        )
        if with_self:
            rows.append(
                SelfClearanceLimit(
                    arm,
                    safety_distance=0.02,
                    influence_distance=0.1,
                    link_radius=LINK_RADIUS,
                    min_gap=gap,
                )
            )
        return rows

    tip0 = arm.tip_position(q0)

    def circle(i: int) -> np.ndarray:
        t = 0.01 * i
        return tip0 + 0.3 * np.array([math.cos(t) - 1.0, math.sin(t), 0.0])

    off = QPController(arm, Field(base), "osqp", limits(False), task_gain=10.0)
    on = QPController(arm, Field([*base, repulsion]), "osqp", limits(True), task_gain=10.0)
    runs = {"without": _Loop(arm, q0, off, circle), "with": _Loop(arm, q0, on, circle)}
    return runs, repulsion.cutoff, gap


def run(n: int, ticks: int, warmup: int = 10) -> dict[str, _Loop]:
    runs, cutoff, gap = loops(n)
    for i in range(warmup + ticks):
        runs["without"].tick(i, i >= warmup, None, gap)
        runs["with"].tick(i, i >= warmup, cutoff, gap)
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N = 20 and 100, 30 ticks")
    args = parser.parse_args()
    sizes, ticks = ((20, 100), 30) if args.quick else ((20, 100, 1000), 300)
    print(machine())
    print()
    print(f"{ticks} ticks per loop")
    print()
    print(
        "| N | without: median / p99 (µs) | with: median / p99 (µs) | with / without "
        "(median) | pairs in cut-off (median / max) | candidates measured (median) |"
    )
    print("|---:|---:|---:|---:|---:|---:|")
    for n in sizes:
        runs = run(n, ticks if n < 1000 else ticks // 2)
        off, on = (np.array(runs[k].times) * 1e6 for k in ("without", "with"))
        pairs, cand = np.array(runs["with"].pairs), np.array(runs["with"].candidates)
        print(
            f"| {n} | {np.median(off):.0f} / {np.percentile(off, 99):.0f} | "
            f"{np.median(on):.0f} / {np.percentile(on, 99):.0f} | "
            f"{np.median(on) / np.median(off):.2f} | {np.median(pairs):.0f} / {pairs.max()} | "
            f"{np.median(cand):.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
