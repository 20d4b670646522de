"""Gradient projection (eq. 11) against the QP controller on the same scenario.

:func:`compare_laws` runs one scenario (a TOML file of ``experiments/``, see
:mod:`hrqp.scenarios`) with :class:`~hrqp.laws.GradientProjection` and with
:class:`~hrqp.qp.QPController` for each solver, through the same runner as ``hrqp run``, and
reports limit violations, tracking error, minimum clearance and tick time. ``hrqp compare-laws
experiments/limits10.toml`` prints the table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from hrqp.errors import HrqpError
from hrqp.runner import run_scenario
from hrqp.scenarios import Scenario, load_scenario

__all__ = ["Comparison", "LawReport", "compare_laws"]


@dataclass(frozen=True)
class LawReport:
    """Metrics of one law on one scenario (see :func:`hrqp.runner.compute_metrics`).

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
    tick_median_us, tick_p99_us
        Median and 99th percentile of the controller's step time (µs).
    safe_stops
        Ticks where the QP returned its safe command (0 for gradient projection).
    error
        The typed error that ended the run (e.g. a link touching a charge), else ``None``; the
        metrics are then NaN.
    """

    law: str
    limit_violation: float
    velocity_violation: float
    tracking_rms: float
    tracking_final: float
    min_clearance: float
    tick_median_us: float
    tick_p99_us: float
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
            "| min clearance (m) | tick median (µs) | tick p99 (µs) | safe stops |\n"
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|"
        )
        rows = [
            f"| {r.law} | {r.limit_violation:.2e} | {r.velocity_violation:.2e} | "
            f"{r.tracking_rms:.2e} | {r.tracking_final:.2e} | {r.min_clearance:.3f} | "
            f"{r.tick_median_us:.0f} | {r.tick_p99_us:.0f} | {r.safe_stops} |"
            + (f" failed: {r.error} |" if r.error else "")
            for r in self.reports
        ]
        return "\n".join([f"scenario: {self.scenario}", "", head, *rows])


def compare_laws(
    scenario: Scenario | str | Path,
    solvers: Sequence[str] = ("osqp", "clarabel"),
    *,
    steps: int | None = None,
) -> Comparison:
    """Run ``scenario`` with gradient projection and with the QP controller for each solver.

    Parameters
    ----------
    scenario
        A :class:`~hrqp.scenarios.Scenario` or the path of a scenario file.
    solvers
        QP backends to run (any installed qpsolvers name).
    steps
        Run only this many ticks (the scenario's timing is kept).

    Returns
    -------
    Comparison
        One :class:`LawReport` per law, gradient projection first.
    """
    base = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if steps is not None:
        base = base.shortened(steps / base.steps)
    variants = [("gradient-projection", base.with_controller("gradient_projection"))]
    variants += [(f"qp:{s}", base.with_controller("qp", s)) for s in solvers]
    reports = []
    for name, sc in variants:
        try:
            m = run_scenario(sc).metrics
        except HrqpError as exc:
            nan = math.nan
            reports.append(LawReport(name, nan, nan, nan, nan, nan, nan, nan, 0, str(exc)))
            continue
        reports.append(
            LawReport(
                law=name,
                limit_violation=m["max_limit_excess"],
                velocity_violation=m["max_speed_excess"],
                tracking_rms=m["rms_tracking_error"],
                tracking_final=m["final_tracking_error"],
                min_clearance=m["min_clearance"],
                tick_median_us=m["tick_us_median"],
                tick_p99_us=m["tick_us_p99"],
                safe_stops=m.get("solver_status", {}).get("safe_stop", 0),
            )
        )
    return Comparison(base.name, tuple(reports))
