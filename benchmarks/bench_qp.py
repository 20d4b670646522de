"""Benchmark: QPController tick (kinematics + stiffness + limits + 8 obstacles + QP) against N.

Run: ``python benchmarks/bench_qp.py [--quick | --parts | --n20 [--no-check]]`` (prints Markdown
tables for docs/qp.md; ``--parts``: where one N = 20 tick goes; ``--n20``: five medians of the
N = 20 tick, for side-by-side runs of two versions, ``--no-check`` without the post-step check).

Scene: planar arm of N links (total length 10 m), joint limits +-1 rad, 2 rad/s, 8 point
obstacles of radius 0.05 m near the arm (hard clearance rows, d_s = 0.05 m, d_i = 0.3 m), tip
tracking a circle. The timed tick is ``QPController.step``; the potential is the joint stiffness
only, so the numbers are the QP controller's own cost. Each (solver, N) first runs ``WARMUP``
untimed ticks on a second controller (steady state, not a fresh process's first calls).
"""

from __future__ import annotations

import subprocess
import sys
import time
import timeit

import numpy as np
from _timing import loglog_slope, machine

from hrqp import Arm, GradientProjection, StiffnessPotential
from hrqp.obstacles import ObstacleSet, PointCharge
from hrqp.qp import ClearanceLimit, OSQPBackend, PositionLimit, QPController, VelocityLimit

SIZES = [20, 100, 300, 1000]
WARMUP = {20: 3000, 100: 1000, 300: 100, 1000: 30}  # untimed ticks first (see tick_us)


def scene(n: int, solver: str, settings: dict | None = None, **clearance: bool):
    arm = Arm.planar(n, 10.0 / n, lower=-1.0, upper=1.0, velocity=2.0)
    pot = StiffnessPotential(1.0, np.zeros(n), arm)
    grid = [[x, y] for x in (2.0, 4.0, 6.0, 8.0) for y in (0.6, -0.6)]
    obstacles = ObstacleSet([PointCharge(p, 1.0, radius=0.05) for p in grid])
    limits = [
        VelocityLimit(arm),
        PositionLimit(arm),
        ClearanceLimit(arm, obstacles, safety_distance=0.05, influence_distance=0.3, **clearance),
    ]
    ctrl = QPController(arm, pot, solver, limits, solver_settings=settings)
    return arm, pot, ctrl


def circle_target(x0: np.ndarray, i: int) -> np.ndarray:
    """Tick ``i``'s target: the tip's start ``x0`` moved along a circle of 0.8 m."""
    t = i * 0.01
    return x0 + 0.8 * np.array([np.cos(t) - 1.0, np.sin(t)])


def run_untimed(arm, ctrl, ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """``ticks`` ticks of the benchmark's loop from the start; the last ``q`` and target."""
    q = np.full(arm.nv, 0.02)
    x0 = arm.tip_position(q)
    target = x0
    for i in range(ticks):
        target = circle_target(x0, i)
        q = q + 0.01 * ctrl.step(q, target, 0.01)
    return q, target


def tick_us(
    n: int, solver: str, steps: int, settings: dict | None = None, warmup: int = 0
) -> tuple[float, float, np.ndarray, float]:
    """Median tick (µs) over a closed-loop run, the fraction of ticks with rows in use, the
    solver iterations of each tick, and the fraction of solves the active-set steps answered.

    ``warmup`` untimed ticks of a second, identical controller run first: a fresh process runs
    its first ~10^4 numpy calls up to 1.5x slower (measured), and a controller in service has
    long left that phase. The timed run itself starts from scratch (same states, same counts).
    """
    if warmup:
        arm, _, ctrl = scene(n, solver, settings)
        run_untimed(arm, ctrl, warmup)
    arm, _, ctrl = scene(n, solver, settings)
    q = np.full(n, 0.02)
    x0 = arm.tip_position(q)
    samples, active, iterations = np.empty(steps), 0, np.empty(steps)
    for i in range(steps):
        target = circle_target(x0, i)
        start = time.perf_counter()
        qdot = ctrl.step(q, target, 0.01)
        samples[i] = time.perf_counter() - start
        active += ctrl.status.active_rows > 0
        iterations[i] = ctrl.status.iterations
        q = q + 0.01 * qdot
    active_set = getattr(ctrl.backend, "active_set", None)
    # per solve: a tick with corrections solves more than once
    solves = 0 if active_set is None else active_set.accepted + active_set.rejected
    guessed = float("nan") if not solves else active_set.accepted / solves
    return float(np.median(samples[steps // 10 :]) * 1e6), active / steps, iterations, guessed


def peak_mb(n: int, solver: str) -> float:
    """Peak RSS of a fresh process running 50 ticks."""
    code = (
        "import sys, resource, numpy as np; sys.path.insert(0, 'benchmarks');"
        "from bench_qp import scene;"
        f"arm, pot, c = scene({n}, {solver!r}); q = np.full({n}, 0.02); x = arm.tip_position(q)\n"
        "for _ in range(50): q = q + 0.01 * c.step(q, x + 0.1, 0.01)\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip())


def settings_cost(n: int = 20, trials: int = 200) -> None:
    """Accuracy against eq. 11 (no active inequality) and tick time for OSQP settings."""
    rng = np.random.default_rng(0)
    arm = Arm.planar(n, 10.0 / n, lower=-50, upper=50, velocity=1e5)
    pot = StiffnessPotential(np.linspace(0.5, 2, n), rng.uniform(-0.3, 0.3, n), arm)
    gp = GradientProjection(arm, pot)
    qs = rng.uniform(-0.6, 0.6, (trials, n))
    targets = np.array([arm.tip_position(q) for q in qs]) + rng.normal(0, 0.2, (trials, 2))
    variants = {
        "shipped: eps 1e-4 + polishing (+ re-solve at 1e-8 if polish fails)": None,
        "eps 1e-3, no polishing": {
            "eps_abs": 1e-3,
            "eps_rel": 1e-3,
            "polishing": False,
        },
        "eps 1e-3 + polishing": {"eps_abs": 1e-3, "eps_rel": 1e-3},
        "eps 1e-6, no polishing": {"eps_abs": 1e-6, "eps_rel": 1e-6, "polishing": False},
        "eps 1e-8, no polishing": {"eps_abs": 1e-8, "eps_rel": 1e-8, "polishing": False},
        "clarabel (defaults, tol 1e-8)": "clarabel",
    }
    guessed = QPController(arm, pot, "osqp")

    def accuracy(ctrl: QPController) -> tuple[float, float, float]:
        """Largest relative error against eq. 11, median solve (s) and median iterations."""
        errs, secs, its = [], [], []
        for q, target in zip(qs, targets, strict=True):
            ref = gp.step(q, target, 0.01)
            got = ctrl.step(q, target, 0.01)
            errs.append(np.linalg.norm(got - ref) / np.linalg.norm(ref))
            secs.append(ctrl.status.solve_seconds)
            its.append(ctrl.status.iterations)
        return max(errs), float(np.median(secs)), float(np.median(its))

    print(f"\n| settings (N = {n}) | max rel. error vs eq. 11 | median solve (µs) | iterations |")
    print("|---|---:|---:|---:|")
    for label, st in variants.items():
        # OSQP itself on every tick: with the active-set steps on, these independent ticks (no
        # constraint binds) would all be answered by them, whatever the settings.
        solver = "clarabel" if st == "clarabel" else OSQPBackend(st, active_set=False)
        err, sec, its = accuracy(QPController(arm, pot, solver))
        print(f"| {label} | {err:.1e} | {sec * 1e6:.0f} | {its:.0f} |")
    err, sec, its = accuracy(guessed)
    share = guessed.backend.active_set.accepted / trials
    print(
        f"| shipped, with the active-set steps ({share:.0%} of ticks) | {err:.1e} "
        f"| {sec * 1e6:.0f} | {its:.0f} |"
    )


def parts(n: int = 20, ticks: int = 3000) -> None:
    """Where one N = 20 tick goes: each stage of ``QPController.step`` timed alone (µs).

    The controller runs ``ticks`` ticks of the benchmark's loop first; each stage is then timed
    by ``timeit`` on that last state (best of 5), which counts each NumPy call at its lowest
    cost. The running loop costs more than the sum (caches shared by all stages, new arrays).
    """
    arm, pot, ctrl = scene(n, "osqp")
    q, target = run_untimed(arm, ctrl, ticks)
    state = arm.kinematics(q)
    xdot = ctrl.task_velocity(state, target, None)
    jac = state.tip_jacobian()
    grad = pot.gradient(state)
    form = ctrl.formulation
    lower, upper = form.box_lower, form.box_upper  # the step wrote the box there
    G, h = ctrl.rows(state, 0.01)
    stages = {
        "kinematics (input check, forward pass)": lambda: arm.kinematics(q),
        "task velocity": lambda: ctrl.task_velocity(state, target, None),
        "kinematics and tip Jacobian": lambda: arm.kinematics(q).tip_jacobian(),
        "stiffness gradient": lambda: pot.gradient(state),
        "joint-velocity box (speed and position limits)": lambda: ctrl.bounds(state, 0.01),
        "clearance rows (160 pair distances, selection, rows)": lambda: ctrl.rows(state, 0.01),
        "formulation fill": lambda: form.fill(jac, xdot, grad, 100.0, lower, upper, G, h),
        "backend (active-set steps)": lambda: ctrl.backend.solve(form),
        "whole step, same state": lambda: ctrl.step(q, target, 0.01),
    }
    in_use = ctrl.status.active_rows
    print(f"\n| stage (N = {n}, {ctrl.formulation.k} rows, {in_use} in use) | µs |")
    print("|---|---:|")
    for label, fun in stages.items():
        number = 2000
        best = min(timeit.repeat(fun, number=number, repeat=5)) / number
        print(f"| {label} | {best * 1e6:.1f} |")


def n20_medians(clearance: dict[str, bool], runs: int = 5) -> list[float]:
    """Medians (µs) of ``runs`` runs of 1000 ticks of the N = 20 loop, after 2000 warm-up ticks.

    For comparing code versions side by side (``PYTHONPATH`` at another checkout), in fresh
    processes taken in turn.
    """
    arm, _, ctrl = scene(20, "osqp", **clearance)
    run_untimed(arm, ctrl, 2000)
    out = []
    for _ in range(runs):
        arm, _, ctrl = scene(20, "osqp", **clearance)
        q, x0 = np.full(20, 0.02), arm.tip_position(np.full(20, 0.02))
        samples = np.empty(1000)
        for i in range(1000):
            start = time.perf_counter()
            qdot = ctrl.step(q, circle_target(x0, i), 0.01)
            samples[i] = time.perf_counter() - start
            q = q + 0.01 * qdot
        out.append(float(np.median(samples) * 1e6))
    return out


def main() -> None:
    quick = "--quick" in sys.argv
    if "--n20" in sys.argv:  # one line of medians, for side-by-side runs
        clearance = {"check_steps": False} if "--no-check" in sys.argv else {}
        print(" ".join(f"{t:.1f}" for t in n20_medians(clearance)))
        return
    print(f"machine: {machine()}\n")
    if "--parts" in sys.argv:
        parts()
        return
    print(
        "| solver | N | tick median (µs) | ticks with clearance rows | iterations per tick "
        "(median / mean) | solves answered by the active-set steps | peak RSS (MB) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for solver in ("osqp", "clarabel"):
        times = []
        for n in SIZES:
            t, frac, its, guessed = tick_us(
                n, solver, 200 if quick else (1000 if n <= 100 else 300), warmup=WARMUP[n]
            )
            times.append(t)
            mem = peak_mb(n, solver) if n == SIZES[-1] else float("nan")
            share = "" if np.isnan(guessed) else f"{guessed:.0%}"
            print(
                f"| {solver} | {n} | {t:.0f} | {frac:.0%} | {np.median(its):.0f} / "
                f"{its.mean():.1f} | {share} | {mem:.0f} |"
            )
        i100 = SIZES.index(100)
        slope = loglog_slope([SIZES[i100], SIZES[-1]], [times[i100], times[-1]])
        print(f"| {solver} | slope 100->1000 | {slope:.2f} | | | | |")
    settings_cost(trials=50 if quick else 200)


if __name__ == "__main__":
    main()
