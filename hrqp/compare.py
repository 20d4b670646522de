"""Gradient projection (eq. 11) against the QP controller on the same scenario.

:func:`compare_laws` runs one scenario (a TOML file of ``experiments/``, see
:mod:`hrqp.scenarios`) with :class:`~hrqp.laws.GradientProjection` and with
:class:`~hrqp.qp.QPController` for each solver, through the same runner as ``hrqp run``, and
reports limit violations, tracking error, minimum clearance and tick time. ``hrqp compare-laws
experiments/limits10.toml`` prints the table.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from hrqp.errors import HrqpError
from hrqp.metrics import RunMetrics
from hrqp.runner import run_metrics
from hrqp.scenarios import Scenario, load_scenario

__all__ = ["Comparison", "LawReport", "compare_laws"]


@dataclass(frozen=True)
class LawReport:
    """One law on one scenario.

    Attributes
    ----------
    law
        ``"gradient-projection"`` or ``"qp:<solver>"``.
    metrics
        The run's :class:`~hrqp.metrics.RunMetrics`; ``None`` if the run failed.
    error
        The typed error that ended the run (e.g. a link touching a charge), else ``None``.
    """

    law: str
    metrics: RunMetrics | None
    error: str | None = None


_COLUMNS = (
    ("limit viol. (rad)", "max_limit_excess", ".2e"),
    ("speed viol. (rad/s)", "max_speed_excess", ".2e"),
    ("track RMS (m)", "rms_tracking_error", ".2e"),
    ("track final (m)", "final_tracking_error", ".2e"),
    ("min clearance (m)", "min_clearance", ".3f"),
    ("tick median (µs)", "tick_us_median", ".0f"),
    ("tick p99 (µs)", "tick_us_p99", ".0f"),
    ("safe stops", "safe_stops", "d"),
)


@dataclass(frozen=True)
class Comparison:
    """All laws' :class:`LawReport` on one scenario."""

    scenario: str
    reports: tuple[LawReport, ...]

    def table(self) -> str:
        """A Markdown table of the reports (a failed run: its error in the last column)."""
        head = "| law | " + " | ".join(c[0] for c in _COLUMNS) + " | error |"
        rule = "|---|" + "---:|" * len(_COLUMNS) + "---|"
        rows = []
        for r in self.reports:
            m = r.metrics
            cells = [
                "n/a" if m is None else format(getattr(m, field), spec)
                for _, field, spec in _COLUMNS
            ]
            rows.append(f"| {r.law} | " + " | ".join(cells) + f" | {r.error or ''} |")
        return "\n".join([f"scenario: {self.scenario}", "", head, rule, *rows])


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
        A :class:`~hrqp.scenarios.Scenario`, the path of a scenario file or a shipped
        scenario's name.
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
            reports.append(LawReport(name, run_metrics(sc)))
        except HrqpError as exc:
            reports.append(LawReport(name, None, str(exc)))
    return Comparison(base.name, tuple(reports))
