"""The main job: reproduce the paper's three examples, write figures, animations and metrics."""

from __future__ import annotations

import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, NamedTuple

from hrqp.errors import ParameterError, ScenarioError
from hrqp.plotting import write_figures
from hrqp.runner import run_scenario, write_outputs
from hrqp.scenarios import Scenario, load_scenario

__all__ = ["EXAMPLES", "reproduce"]

EXAMPLES = ("example1_wiggle", "example2_moving", "example3_corridor")

# (law, solver) variants run for every example, beside the scenario's own controller.
VARIANTS: dict[str, tuple[tuple[str, str | None], ...]] = {
    "example1_wiggle": (("pseudo_inverse", None), ("qp", "osqp"), ("qp", "clarabel")),
    "example2_moving": (("qp", "osqp"), ("qp", "clarabel")),
    "example3_corridor": (("qp", "osqp"), ("qp", "clarabel")),
}

_COLUMNS = (
    "min_clearance",
    "max_tracking_error",
    "rms_tracking_error",
    "limit_violations",
    "final_config_error",
    "tick_us_median",
    "tick_us_p99",
)
_UNITS = {
    "min_clearance": "m",
    "max_tracking_error": "m",
    "rms_tracking_error": "m",
    "limit_violations": "count",
    "final_config_error": "rad",
    "tick_us_median": "µs",
    "tick_us_p99": "µs",
}


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)


class _Job(NamedTuple):
    """One run of the main job: a scenario with one controller, and where its files go."""

    example: str
    label: str
    scenario: Scenario
    folder: Path
    gif: bool
    progress: bool


def _run(job: _Job) -> dict[str, Any]:
    """Run one job, write its files; its row of the summary."""
    result = run_scenario(job.scenario, progress=job.progress)
    write_outputs(result, job.folder)
    write_figures(result, job.folder, gif=job.gif)
    return {"example": job.example, "variant": job.label, **result.summary()}


def _jobs(
    out: Path, experiments: str | Path | None, quick: bool, gif: bool, progress: bool
) -> list[_Job]:
    """Every example's runs: its own controller (with the GIF), then the variants."""
    jobs = []
    for name in EXAMPLES:
        if experiments is None:
            base = load_scenario(name)
        else:
            path = Path(experiments) / f"{name}.toml"
            if not path.is_file():
                raise ScenarioError(f"missing scenario file {path}")
            base = load_scenario(path)
        if quick:
            base = base.shortened(0.25)
        variants = ((base.controller.law, base.controller.solver), *VARIANTS[name])
        for law, solver in variants:
            label = law if law != "qp" else f"qp_{solver}"
            own = gif and law == base.controller.law
            scenario = base.with_controller(law, solver)
            jobs.append(_Job(name, label, scenario, out / name / label, own, progress))
    return jobs


def reproduce(
    out: str | Path,
    *,
    experiments: str | Path | None = None,
    quick: bool = False,
    gif: bool = True,
    jobs: int | None = None,
) -> list[dict[str, Any]]:
    """Run every example and variant; write ``out/<example>/<variant>/`` and ``out/summary.md``.

    Parameters
    ----------
    out
        Output folder.
    experiments
        Folder holding ``example*.toml``; ``None``: the shipped scenario files.
    quick
        Run a quarter of each scenario (for smoke tests).
    gif
        Write the animations.
    jobs
        Runs at a time, each in its own process (``None``: one per CPU core; 1: one after the
        other in this process). The runs are independent; their tick times are measured
        while the others run, which on a loaded machine reads slower.

    Returns
    -------
    list of dict
        The metrics of every run, in the order of the examples and their variants.
    """
    out = Path(out)
    workers = max(1, os.cpu_count() or 1) if jobs is None else int(jobs)
    if workers < 1:
        raise ParameterError(f"jobs must be >= 1, got {jobs!r}")
    todo = _jobs(out, experiments, quick, gif, progress=workers == 1)
    if workers == 1:
        rows = [_report(_run(job)) for job in todo]
    else:
        # The animated runs are the longest: started first, they do not end the job alone.
        order = sorted(range(len(todo)), key=lambda i: not todo[i].gif)
        with ProcessPoolExecutor(min(workers, len(todo))) as pool:
            futures = {i: pool.submit(_run, todo[i]) for i in order}
            rows = [_report(futures[i].result()) for i in range(len(todo))]
    _write_summary(rows, out)
    print(f"summary in {out / 'summary.md'}")
    return rows


def _report(row: dict[str, Any]) -> dict[str, Any]:
    """Print one run's line (what the main job shows as it goes); the row."""
    print(
        f"{row['example']:18s} {row['variant']:20s} "
        + "  ".join(f"{c}={_fmt(row.get(c))}" for c in _COLUMNS[:4])
    )
    return row


def _write_summary(rows: list[dict[str, Any]], out: Path) -> None:
    """``metrics.json`` (every run) and ``summary.md`` (the table, units in the header)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(rows, indent=2) + "\n")
    lines = [
        "| example | controller | " + " | ".join(f"{c} ({_UNITS[c]})" for c in _COLUMNS) + " |",
        "|---|---|" + "---:|" * len(_COLUMNS),
    ]
    for row in rows:
        cells = " | ".join(_fmt(row.get(c)) for c in _COLUMNS)
        lines.append(f"| {row['example']} | {row['variant']} | {cells} |")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
