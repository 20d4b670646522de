"""The main job: reproduce the paper's three examples, write figures, animations and metrics."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from hrqp.errors import ScenarioError
from hrqp.plotting import write_figures
from hrqp.runner import run_scenario, write_outputs
from hrqp.scenarios import load_scenario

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


def reproduce(
    out: str | Path,
    *,
    experiments: str | Path | None = None,
    quick: bool = False,
    gif: bool = True,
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

    Returns
    -------
    list of dict
        The metrics of every run.
    """
    out = Path(out)
    rows: list[dict[str, Any]] = []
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
            scenario = base.with_controller(law, solver)
            label = law if law != "qp" else f"qp_{solver}"
            result = run_scenario(scenario, progress=True)
            folder = out / name / label
            write_outputs(result, folder)
            write_figures(result, folder, gif=gif and law == base.controller.law)
            rows.append({"example": name, "variant": label, **result.summary()})
            print(
                f"{name:18s} {label:20s} "
                + "  ".join(f"{c}={_fmt(rows[-1].get(c))}" for c in _COLUMNS[:4])
            )
    _write_summary(rows, out)
    print(f"summary in {out / 'summary.md'}")
    return rows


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
