"""Benchmark: the realistic tick, side by side with pink (issue 13).

Run: ``python benchmarks/bench_tick.py [--quick]`` (pink needs the ``bench`` extra). Prints the
Markdown table of docs/performance.md.

What a user runs, whole: the stiffness plus the electric field of the obstacles in the null
space (``ElectricPotential(k=0.05)``, the null-space step control on, the default for fields),
the URDF's position and speed limits, and for the QP controller clearance rows on the same
obstacles (``ClearanceLimit(d_s=0.05, d_i=0.3)``) with their post-step check; ``q`` changes
every tick (explicit Euler), the tip follows a 0.5 m circle, dt = 0.01 s, task gain 10/s.
Arms of total length 10 m, planar and snake, N = 20 (8 point obstacles), 100 (8 points and 4
line charges) and 1000 (25 points and 25 line charges), the obstacles 0.3 to 0.6 m beside
evenly spaced links. Pink (``FrameTask`` on the tip + ``PostureTask``, daqp, the URDF's limits;
pink has no field, so it runs without obstacles) on the same URDFs for N <= 100, and the
stiffness-only gradient-projection tick at N = 1000 (the reference of the N = 1000 target).

Timed: the controller step plus the integration, on every side. The loops take turns tick by
tick in one process, so that the machine's drift falls on all of them alike; the ratios are
the figures that carry over between machines. ``--alone`` runs each loop by itself instead,
one after the other (each warm in the caches, as by itself in a control loop).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import math
import time
import warnings
from collections.abc import Callable

import numpy as np
from _timing import machine

from hrqp import Arm, ElectricPotential, GradientProjection, ObstacleSet, StiffnessPotential
from hrqp.obstacles import LineCharge, PointCharge
from hrqp.qp import ClearanceLimit, PositionLimit, QPController, VelocityLimit

DT, GAIN, RADIUS = 0.01, 10.0, 0.5
CASES = {20: (8, 0), 100: (8, 4), 1000: (25, 25)}
"""N: (point obstacles, line charges)."""
TICKS = {20: 400, 100: 300, 1000: 120}
WARMUP = 30


def make_arm(kind: str, n: int) -> tuple[Arm, np.ndarray]:
    """A 10 m arm and its start: a gentle bend (in the plane, or in and out of it)."""
    if kind == "planar":
        arm = Arm.planar(n, 10.0 / n, lower=-np.pi, upper=np.pi, velocity=2.0)
        return arm, np.full(n, 1.0 / n)
    arm = Arm.snake(n, 10.0 / n, lower=-np.pi, upper=np.pi, velocity=2.0)
    return arm, np.full(arm.nv, 1.0 / n)


def obstacles_beside(arm: Arm, q0: np.ndarray, points: int, lines: int) -> ObstacleSet:
    """Point and 0.3 m line obstacles 0.3 to 0.6 m beside evenly spaced links, sides alternating."""
    chain = arm.points(q0)
    n, rng = len(chain) - 1, np.random.default_rng(0)
    found: list[PointCharge | LineCharge] = []
    for i in range(points + lines):
        k = int((i + 0.5) * n / (points + lines))
        along = chain[k + 1] - chain[k]
        along /= np.linalg.norm(along)
        side = np.zeros_like(along)
        side[0], side[1] = -along[1], along[0]  # in the plane, to the link's left or right
        if arm.task_dim == 3 and i % 3 == 2:
            side = np.cross(along, side)  # out of the plane, for the snake
        at = 0.5 * (chain[k] + chain[k + 1]) + (-1) ** i * rng.uniform(0.3, 0.6) * side
        if i < points:
            found.append(PointCharge(at, 1.0))
        else:
            found.append(LineCharge(at - 0.15 * along, at + 0.15 * along, 1.0))
    return ObstacleSet(found)


def circle(x0: np.ndarray, t: float) -> np.ndarray:
    x = x0.copy()
    x[0] += RADIUS * (math.cos(t) - 1.0)
    x[1] += RADIUS * math.sin(t)
    return x


class HrqpLoop:
    """One hrqp controller in closed loop; ``tick`` advances it and returns its time (s)."""

    def __init__(self, arm: Arm, q0: np.ndarray, controller: object) -> None:
        self.arm, self.q, self.ctrl, self.x0 = arm, q0.copy(), controller, arm.tip_position(q0)

    def tick(self, i: int) -> float:
        start = time.perf_counter()
        qdot = self.ctrl.step(self.q, circle(self.x0, i * DT), DT)
        self.q = self.arm.integrate(self.q, DT * qdot)
        return time.perf_counter() - start


class PinkLoop:
    """Pink with daqp on the same URDF, the same task (no obstacles: pink has no field)."""

    def __init__(self, arm: Arm, q0: np.ndarray) -> None:
        warnings.filterwarnings("ignore")  # qpsolvers' dense-to-sparse conversion notice
        import pink
        import pinocchio as pin
        from pink.tasks import FrameTask, PostureTask

        model = pin.buildModelFromXML(arm.urdf)
        self.pin, self.pink, self.arm = pin, pink, arm
        self.config = pink.Configuration(model, model.createData(), q0.copy(), copy_data=False)
        self.task = FrameTask("tip", position_cost=1.0, orientation_cost=0.0, gain=GAIN * DT)
        posture = PostureTask(cost=1e-3)
        posture.set_target(q0)
        self.tasks, self.x0 = [self.task, posture], arm.tip_position(q0)

    def tick(self, i: int) -> float:
        target = self.arm.to_world(circle(self.x0, i * DT))
        self.task.set_target(self.pin.SE3(np.eye(3), target))
        start = time.perf_counter()
        v = self.pink.solve_ik(self.config, self.tasks, DT, solver="daqp", safety_break=False)
        self.config.integrate_inplace(v, DT)
        return time.perf_counter() - start


def loops(kind: str, n: int) -> dict[str, Callable[[int], float]]:
    """The case's loops: hrqp GP and QP with the field, pink (N <= 100)."""
    arm, q0 = make_arm(kind, n)
    obstacles = obstacles_beside(arm, q0, *CASES[n])
    field = StiffnessPotential(1.0, q0, arm) + ElectricPotential(arm, obstacles, k=0.05)
    limits = [
        VelocityLimit(arm),
        PositionLimit(arm),
        ClearanceLimit(arm, obstacles, safety_distance=0.05, influence_distance=0.3),
    ]
    out = {
        "gp": HrqpLoop(arm, q0, GradientProjection(arm, field, task_gain=GAIN)).tick,
        "qp": HrqpLoop(arm, q0, QPController(arm, field, "osqp", limits, task_gain=GAIN)).tick,
    }
    if n <= 100:
        with contextlib.suppress(ImportError):  # pink is in the bench extra only
            out["pink"] = PinkLoop(arm, q0).tick
    if n == 1000:
        stiffness = GradientProjection(arm, StiffnessPotential(1.0, q0, arm), task_gain=GAIN)
        out["gp_stiffness"] = HrqpLoop(arm, q0, stiffness).tick
    return out


def run(kind: str, n: int, ticks: int, alone: bool = False) -> dict[str, np.ndarray]:
    """Each loop's tick times (s), the loops taking turns (``alone``: one loop after the other).

    After the warm-up the objects made so far are frozen out of the garbage collector
    (``gc.freeze()``, as ``hrqp serve``'s loop does), so that a full collection over them does
    not land in a tick: the interpreter's pause, not any controller's. Taking turns, every loop
    runs cache-cold (the others ran in between); alone, each runs as it would by itself in a
    control loop, but the machine's drift no longer falls on all of them alike.
    """
    case = loops(kind, n)
    times = {name: np.empty(ticks) for name in case}
    turns = [list(case.items())] if not alone else [[item] for item in case.items()]
    for turn in turns:
        for i in range(WARMUP + ticks):
            if i == WARMUP:
                gc.collect()
                gc.freeze()
            for name, tick in turn:
                elapsed = tick(i)
                if i >= WARMUP:
                    times[name][i - WARMUP] = elapsed
        gc.unfreeze()
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="40 ticks per case")
    parser.add_argument(
        "--alone", action="store_true", help="each loop by itself, one after the other"
    )
    args = parser.parse_args()
    print(f"machine: {machine()}\n")
    print(
        "| arm | N | obstacles (points + lines) | GP median / p99 (µs) | QP median / p99 (µs) "
        "| pink + daqp median (µs) | GP / pink | QP / pink | QP / stiffness-only GP |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for kind in ("planar", "snake"):
        for n in CASES:
            t = run(kind, n, 40 if args.quick else TICKS[n], args.alone)
            med = {k: float(np.median(v)) * 1e6 for k, v in t.items()}
            p99 = {k: float(np.percentile(v, 99)) * 1e6 for k, v in t.items()}
            print(row(kind, n, med, p99))


def row(kind: str, n: int, med: dict[str, float], p99: dict[str, float]) -> str:
    """One Markdown row: medians and p99 (µs), and the ratios of the same run."""
    pink, stiff = med.get("pink"), med.get("gp_stiffness")
    gp_pink = f"{med['gp'] / pink:.2f}" if pink else ""
    qp_pink = f"{med['qp'] / pink:.2f}" if pink else ""
    qp_stiff = f"{med['qp'] / stiff:.0f} (stiffness-only GP: {stiff:.0f} µs)" if stiff else ""
    return (
        f"| {kind} | {n} | {' + '.join(map(str, CASES[n]))} "
        f"| {med['gp']:.0f} / {p99['gp']:.0f} | {med['qp']:.0f} / {p99['qp']:.0f} "
        f"| {f'{pink:.0f}' if pink else '—'} | {gp_pink} | {qp_pink} | {qp_stiff} |"
    )


if __name__ == "__main__":
    main()
