"""Gradient projection (eq. 11) against the QP controller on the same task.

:func:`compare_laws` runs one scenario with :class:`~hrqp.laws.GradientProjection` and with
:class:`~hrqp.qp.QPController` for each solver, and reports limit violations, tracking error,
minimum clearance and tick time. A few named scenarios are built in (:data:`SCENARIOS`) for
``hrqp compare-laws NAME``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hrqp.arm import Arm
from hrqp.errors import HrqpError, ParameterError
from hrqp.laws import GradientProjection
from hrqp.obstacles import ObstacleSet, PointCharge, wall
from hrqp.potentials import Potential, StiffnessPotential
from hrqp.qp.controller import QPController, QPStatusCode
from hrqp.qp.limits import ClearanceLimit, PositionLimit, VelocityLimit
from hrqp.simulation import Reference, rollout

FloatArray = NDArray[np.float64]

__all__ = ["SCENARIOS", "Comparison", "LawReport", "LawScenario", "compare_laws"]


@dataclass
class LawScenario:
    """One task for the comparison.

    Attributes
    ----------
    name
        Scenario name.
    arm
        The arm (its URDF limits are the limits checked).
    potential
        ``V`` shared by both laws.
    q0
        Initial configuration.
    reference
        End-effector reference ``t -> (target, target_velocity)``.
    dt, steps
        Tick (s) and number of ticks.
    obstacles
        Obstacles (the QP gets hard clearance constraints for them).
    safety_distance, influence_distance, clearance_gain
        ``d_s``, ``d_i`` (m) and ``xi`` (m/s) of the clearance constraints.
    null_gain, task_gain
        Gains shared by both laws.
    """

    name: str
    arm: Arm
    potential: Potential
    q0: FloatArray
    reference: Reference
    dt: float = 0.01
    steps: int = 400
    obstacles: ObstacleSet = field(default_factory=ObstacleSet)
    safety_distance: float = 0.05
    influence_distance: float = 0.3
    clearance_gain: float = 1.0
    null_gain: float = 1.0
    task_gain: float = 10.0


@dataclass(frozen=True)
class LawReport:
    """Metrics of one law on one scenario.

    Attributes
    ----------
    law
        ``"gradient-projection"`` or ``"qp:<solver>"``.
    limit_violation
        Largest excursion beyond a joint position limit over the run (rad or m; 0 if none).
    velocity_violation
        Largest joint speed beyond its limit (rad/s; 0 if none).
    tracking_rms, tracking_final
        RMS and final tip position error (m).
    min_clearance
        Smallest link/obstacle surface distance over the run (m; ``inf`` without obstacles).
    tick_median_us, tick_p95_us
        Median and 95th percentile of the controller's step time (µs).
    safe_stops
        Ticks where the QP returned its safe command (0 for gradient projection).
    error
        The typed error that ended the run early (e.g. a link touching a line charge, where the
        field's force diverges), else ``None``; the metrics are then NaN.
    """

    law: str
    limit_violation: float
    velocity_violation: float
    tracking_rms: float
    tracking_final: float
    min_clearance: float
    tick_median_us: float
    tick_p95_us: float
    safe_stops: int
    error: str | None = None


@dataclass(frozen=True)
class Comparison:
    """All laws' :class:`LawReport` on one scenario."""

    scenario: str
    reports: tuple[LawReport, ...]

    def table(self) -> str:
        """A Markdown table of the reports."""
        head = (
            "| law | limit viol. (rad) | speed viol. (rad/s) | track RMS (m) | track final (m) "
            "| min clearance (m) | tick median (µs) | tick p95 (µs) | safe stops |\n"
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|"
        )
        rows = [
            f"| {r.law} | {r.limit_violation:.2e} | {r.velocity_violation:.2e} | "
            f"{r.tracking_rms:.2e} | {r.tracking_final:.2e} | {r.min_clearance:.3f} | "
            f"{r.tick_median_us:.0f} | {r.tick_p95_us:.0f} | {r.safe_stops} |"
            + (f" failed: {r.error} |" if r.error else "")
            for r in self.reports
        ]
        return "\n".join([f"scenario: {self.scenario}", "", head, *rows])


def _min_clearance(arm: Arm, q: FloatArray, obstacles: ObstacleSet) -> float:
    if len(obstacles) == 0:
        return math.inf
    from hrqp.electric import clearances

    return min(clearances(arm.kinematics(qi), obstacles).minimum for qi in q)


def compare_laws(
    scenario: LawScenario | str,
    solvers: Sequence[str] = ("osqp", "clarabel"),
    *,
    steps: int | None = None,
) -> Comparison:
    """Run ``scenario`` with gradient projection and with the QP controller for each solver.

    Parameters
    ----------
    scenario
        A :class:`LawScenario` or the name of a built-in one (:data:`SCENARIOS`).
    solvers
        QP backends to run (any installed qpsolvers name).
    steps
        Override the scenario's number of ticks.

    Returns
    -------
    Comparison
        One :class:`LawReport` per law, gradient projection first.
    """
    if isinstance(scenario, str):
        if scenario not in SCENARIOS:
            raise ParameterError(f"unknown scenario {scenario!r}; built in: {sorted(SCENARIOS)}")
        scenario = SCENARIOS[scenario]()
    sc = scenario
    arm = sc.arm
    n_steps = sc.steps if steps is None else int(steps)
    gains = {"null_gain": sc.null_gain, "task_gain": sc.task_gain}
    laws: list[tuple[str, object]] = [
        ("gradient-projection", GradientProjection(arm, sc.potential, **gains))
    ]
    for solver in solvers:
        limits: list = [VelocityLimit(arm), PositionLimit(arm)]
        if len(sc.obstacles):
            limits.append(
                ClearanceLimit(
                    arm,
                    sc.obstacles,
                    safety_distance=sc.safety_distance,
                    influence_distance=sc.influence_distance,
                    gain=sc.clearance_gain,
                )
            )
        laws.append((f"qp:{solver}", QPController(arm, sc.potential, solver, limits, **gains)))
    lo, hi, vmax = arm.position_lower, arm.position_upper, arm.velocity_limit
    reports = []
    for name, law in laws:
        stops = 0
        if isinstance(law, QPController):

            def count(_t: float, law: QPController = law) -> None:
                nonlocal stops
                if law.status is not None and law.status.code is QPStatusCode.SAFE_STOP:
                    stops += 1

            before: Callable[[float], None] | None = count
        else:
            before = None
        try:
            run = rollout(law, sc.q0, sc.reference, sc.dt, n_steps, before_tick=before)
        except HrqpError as exc:
            nan = math.nan
            reports.append(LawReport(name, nan, nan, nan, nan, nan, nan, nan, stops, str(exc)))
            continue
        if isinstance(law, QPController) and law.status.code is QPStatusCode.SAFE_STOP:
            stops += 1  # the last tick's status
        theta = np.array([arm.joint_coordinates(qi) for qi in run.q])
        over = np.maximum(theta - hi, lo - theta)
        err = np.linalg.norm(run.tip - run.target, axis=1)
        ticks = run.tick_seconds * 1e6
        reports.append(
            LawReport(
                law=name,
                limit_violation=float(max(over[np.isfinite(over)].max(initial=0.0), 0.0)),
                velocity_violation=float(max((np.abs(run.qdot) - vmax).max(), 0.0)),
                tracking_rms=float(np.sqrt(np.mean(err**2))),
                tracking_final=float(err[-1]),
                min_clearance=_min_clearance(arm, run.q, sc.obstacles),
                tick_median_us=float(np.median(ticks)),
                tick_p95_us=float(np.percentile(ticks, 95)),
                safe_stops=stops,
            )
        )
    return Comparison(sc.name, tuple(reports))


# ---------------------------------------------------------------------------------- scenarios
def _limits10() -> LawScenario:
    """10-link planar arm (links 0.5 m, limits +-0.4 rad, 2 rad/s) reaching a curled target.

    The stiffness grows 2500-fold from base to tip, so eq. 11 bends the soft base joints
    past their limits (by 0.3 rad); the target is reachable inside the limits.
    """
    arm = Arm.planar(10, 0.5, lower=-0.4, upper=0.4, velocity=2.0)
    q0 = np.full(10, 0.1)
    start = arm.tip_position(q0)
    goal = np.array([2.0, 3.0])

    def reference(t: float) -> tuple[FloatArray, FloatArray | None]:
        s = min(t / 2.0, 1.0)
        return start + s * (goal - start), None

    potential = StiffnessPotential(np.geomspace(0.02, 50.0, 10), np.zeros(10), arm)
    return LawScenario("limits10", arm, potential, q0, reference)


def _wall10() -> LawScenario:
    """10-link planar arm pushed by its tip target toward a line-charge wall at y = 1.2 m."""
    from hrqp.electric import ElectricPotential

    arm = Arm.planar(10, 0.5, lower=-2.5, upper=2.5, velocity=3.0)
    obstacles = ObstacleSet([wall([0.5, 1.2], [4.5, 1.2], density=0.05)])
    q0 = np.zeros(10)
    start = arm.tip_position(q0)
    goal = np.array([3.0, 2.0])  # beyond the wall: the tip must swing around its end

    def reference(t: float) -> tuple[FloatArray, FloatArray | None]:
        s = min(t / 3.0, 1.0)
        return start + s * (goal - start), None

    potential = StiffnessPotential(0.5, np.zeros(10), arm) + ElectricPotential(arm, obstacles, 0.05)
    return LawScenario(
        "wall10",
        arm,
        potential,
        q0,
        reference,
        steps=500,
        obstacles=obstacles,
        safety_distance=0.1,
        influence_distance=0.4,
    )


def _obstacles20() -> LawScenario:
    """The paper's 20-link arm (links 0.5 m) among 8 point obstacles, with limits +-1 rad."""
    from hrqp.electric import ElectricPotential

    arm = Arm.planar(20, 0.5, lower=-1.0, upper=1.0, velocity=2.0)
    grid = [[x, y] for x in (2.0, 3.0, 4.0, 5.0) for y in (0.5, -0.5)]
    obstacles = ObstacleSet([PointCharge(p, 0.05, radius=0.05) for p in grid])
    q0 = np.zeros(20)
    start = arm.tip_position(q0)

    def reference(t: float) -> tuple[FloatArray, FloatArray | None]:
        w = 0.5
        target = start + np.array([-1.5 * (1 - math.cos(w * t)), 1.0 * math.sin(w * t)])
        velocity = np.array([-1.5 * w * math.sin(w * t), 1.0 * w * math.cos(w * t)])
        return target, velocity

    potential = StiffnessPotential(1.0, np.zeros(20), arm) + ElectricPotential(arm, obstacles, 0.05)
    return LawScenario(
        "obstacles20",
        arm,
        potential,
        q0,
        reference,
        steps=400,
        obstacles=obstacles,
        safety_distance=0.05,
        influence_distance=0.3,
    )


SCENARIOS: dict[str, Callable[[], LawScenario]] = {
    "limits10": _limits10,
    "wall10": _wall10,
    "obstacles20": _obstacles20,
}
"""Built-in scenarios for ``hrqp compare-laws`` (until scenario TOML files exist)."""
