"""Benchmark: two task levels against one (issue 14's performance target).

Run: ``python benchmarks/bench_tasks.py [--quick]`` (prints the Markdown table of
docs/performance.md).

A 1000-link snake (10 m, a gentle bend), the stiffness in the null space, dt = 0.01 s, ``q``
changing every tick (explicit Euler), the targets moving along a 0.3 m circle. Four loops take
turns tick by tick in one process:

- single task, gradient projection: :class:`hrqp.GradientProjection` on the tip position;
- two levels, gradient projection: :class:`hrqp.PriorityProjection`, level 1 the tip's pose
  (SE(3)), level 2 the position of the chain's midpoint;
- single task, QP: :class:`hrqp.QPController` (OSQP) on the tip position, the URDF's limits;
- two levels, QP: :class:`hrqp.HierarchicalQP` (Clarabel) on the same two levels and limits.

Timed: the controller's step (the same in every loop: kinematics, tasks, potential, solve).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import pinocchio as pin
from _timing import machine

from hrqp import (
    Arm,
    GradientProjection,
    HierarchicalQP,
    PoseTask,
    PositionTask,
    PriorityProjection,
    QPController,
    StiffnessPotential,
)

DT = 0.01


def _circle(x0: np.ndarray, i: int, radius: float = 0.3) -> np.ndarray:
    t = 0.01 * i
    return x0 + radius * np.array([math.cos(t) - 1.0, math.sin(t), 0.0])


class _Loop:
    """One controller's closed loop: ``set_targets(i)`` then its step, timed."""

    def __init__(self, arm, q0, step, set_targets) -> None:
        self.arm, self.q, self.step, self.set_targets = arm, q0.copy(), step, set_targets
        self.times: list[float] = []

    def tick(self, i: int, record: bool) -> None:
        target = self.set_targets(i)
        start = time.perf_counter()
        qdot = self.step(self.q, target)
        elapsed = time.perf_counter() - start
        self.q = self.arm.integrate(self.q, DT * qdot)
        if record:
            self.times.append(elapsed)


def loops(n: int) -> dict[str, _Loop]:
    arm = Arm.snake(n, 10.0 / n, lower=-np.pi, upper=np.pi, velocity=2.0)
    q0 = arm.configuration(np.full(arm.nv, 1.0 / n))
    state = arm.kinematics(q0)
    stiffness = StiffnessPotential(1.0, arm.joint_coordinates(q0), arm)
    tip0 = state.tip_position.copy()
    start = arm.frame_pose(arm.frame("tip"), state)
    middle0 = state.points[n // 2].copy()
    pose = PoseTask(arm, "tip", gain=10.0)
    middle = PositionTask(arm, n // 2, middle0, gain=5.0)
    levels = [[pose], [middle]]

    def two_levels(i: int) -> None:
        pose.target = pin.SE3(start.rotation, _circle(tip0, i))
        middle.target = _circle(middle0, i, 0.1)

    gp = GradientProjection(arm, stiffness, task_gain=10.0)
    qp = QPController(arm, stiffness, "osqp", task_gain=10.0)
    prio = PriorityProjection(arm, levels, stiffness)
    hqp = HierarchicalQP(arm, levels, stiffness, solver="clarabel")
    return {
        "single task, GP": _Loop(
            arm, q0, lambda q, x: gp.step(q, x, DT), lambda i: _circle(tip0, i)
        ),
        "two levels, GP": _Loop(arm, q0, lambda q, x: prio.step(q, DT), two_levels),
        "single task, QP": _Loop(
            arm, q0, lambda q, x: qp.step(q, x, DT), lambda i: _circle(tip0, i)
        ),
        "two levels, QP": _Loop(arm, q0, lambda q, x: hqp.step(q, DT), two_levels),
    }


def run(n: int, ticks: int, warmup: int = 10) -> dict[str, np.ndarray]:
    runs = loops(n)
    for i in range(warmup + ticks):
        for loop in runs.values():
            loop.tick(i, record=i >= warmup)
    return {name: np.array(loop.times) for name, loop in runs.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N = 100, 30 ticks")
    args = parser.parse_args()
    n, ticks = (100, 30) if args.quick else (1000, 150)
    times = run(n, ticks)
    print(machine())
    print()
    print(f"N = {n}, {ticks} ticks per loop")
    print()
    print("| loop | median (µs) | p99 (µs) | two levels / single task |")
    print("|---|---:|---:|---:|")
    for name, t in times.items():
        law = name.split(", ")[1]
        base = np.median(times[f"single task, {law}"])
        print(
            f"| {name} | {np.median(t) * 1e6:.0f} | {np.percentile(t, 99) * 1e6:.0f} | "
            f"{np.median(t) / base:.2f} |"
        )


if __name__ == "__main__":
    main()
