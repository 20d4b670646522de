"""QP solvers compared on scenario files at several arm sizes: metrics, Markdown and plots.

:func:`compare_solvers` runs every (scenario, arm size, solver) combination with the
:class:`~hrqp.qp.QPController` and records, per run, the tick time (median, p95, p99), whether
the run succeeded, limit violations, the minimum clearance, the tracking error and the solver
iterations. A solver that is not installed, raises, or fails every tick is *recorded* (status
``missing``, ``error`` or a run without success), never a crash. :func:`write_report` turns the
records into a Markdown report with tables, a JSON file and one log-log plot of tick time
against the number of links per scenario (``hrqp compare --scenario FILE ...``).

Arm size. :func:`scale_scenario` rescales a scenario's generated arm (``planar``/``snake``) to
``N`` links and keeps

* the total arm length: ``link_length = links * link_length / N``;
* the shape of the initial (and relaxation) configuration: the absolute heading of each link,
  ``cumsum(theta)``, is interpolated linearly in arc length at the new links' midpoints and
  differenced back into joint angles (clipped into the joint limits);
* the joint stiffness ``K`` per joint (an array is resampled). Keeping the chain's bending
  energy instead (``K N / N_0``, since joint angles scale as ``1/N``) makes the null-space
  relaxation rate ``null_gain K`` grow with ``N`` and explicit Euler at the scenario's ``dt``
  unstable at large ``N`` (``null_gain K dt = 1`` at ``N = 1000`` for Example 1);
* the total charge of the arm: each link carries ``link_charge N_0 / N``.

Where a scenario starts at rest (``settle = true``) the equilibrium is computed once per size,
with gradient projection (and its null-space step control, which keeps the settle stable where
the field's curvature grows with ``N``), and every solver starts from it.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hrqp.errors import HrqpError, ScenarioError, SolverError
from hrqp.metrics import LIMIT_TOL, MetricsRecorder, RunMetrics
from hrqp.plotting import plot_tick_times
from hrqp.runner import run_built
from hrqp.scenarios import Built, Scenario, build, make_controller
from hrqp.simulation import Sample

FloatArray = NDArray[np.float64]

__all__ = [
    "DEFAULT_SOLVERS",
    "SolverRun",
    "compare_solvers",
    "machine",
    "prepare_scenario",
    "scale_scenario",
    "write_report",
]

DEFAULT_SOLVERS = ("osqp", "clarabel", "daqp", "proxqp", "quadprog", "piqp")
"""The solvers ``hrqp compare`` tries by default."""

REFERENCE_LAW = "gradient_projection"
"""Name under which the unconstrained law (eq. 11) is listed when asked for."""

SolverEntry = str | tuple[str, Callable[[], Any]]
"""A solver name, or ``(label, factory)`` where ``factory()`` returns a fresh QP backend."""


# ---------------------------------------------------------------------- scaling
def _resample_shape(theta: FloatArray, n_new: int) -> FloatArray:
    """Joint angles of an ``n_new``-link chain with the shape of the chain ``theta``.

    The absolute link headings ``cumsum(theta)`` are interpolated at the new links' midpoints
    (arc length normalised to 1, constant beyond the first and last midpoints).
    """
    n_old = theta.shape[0]
    if n_new == n_old:
        return theta.copy()
    heading = np.cumsum(theta)
    s_old = (np.arange(n_old) + 0.5) / n_old
    s_new = (np.arange(n_new) + 0.5) / n_new
    new_heading = np.interp(s_new, s_old, heading)
    # The base joint sets the first link's heading; the first heading is kept exactly.
    new_heading[0] = heading[0] if n_new > 1 else heading[-1]
    return np.diff(new_heading, prepend=0.0)


def _resample_values(values: FloatArray, n_new: int) -> FloatArray:
    """Per-joint values sampled at the new joints' relative positions (linear interpolation)."""
    n_old = values.shape[0]
    if n_new == n_old:
        return values.copy()
    s_old = (np.arange(n_old) + 0.5) / n_old
    s_new = (np.arange(n_new) + 0.5) / n_new
    return np.interp(s_new, s_old, values)


def scale_scenario(scenario: Scenario, n_links: int) -> Scenario:
    """``scenario`` with its arm rescaled to ``n_links`` links (see the module notes).

    Parameters
    ----------
    scenario
        A scenario whose arm is generated (``kind = "planar"`` or ``"snake"``).
    n_links
        New number of links, >= 1.

    Raises
    ------
    ScenarioError
        The arm comes from a URDF file (its geometry is fixed), or ``n_links < 1``.
    """
    arm = scenario.arm
    if isinstance(n_links, bool) or not isinstance(n_links, int | np.integer) or n_links < 1:
        raise ScenarioError(f"number of links must be an integer >= 1, got {n_links!r}")
    n_links = int(n_links)
    if arm.kind == "urdf":
        raise ScenarioError(f"{scenario.name}: a URDF arm cannot be rescaled to {n_links} links")
    n0 = int(arm.links)
    if n_links == n0:
        return scenario
    lower = -math.inf if arm.lower is None else arm.lower
    upper = math.inf if arm.upper is None else arm.upper

    def shape(value: float | FloatArray) -> FloatArray:
        theta = np.broadcast_to(np.asarray(value, dtype=float), (n0,)).astype(float)
        return np.clip(_resample_shape(theta, n_links), lower, upper)

    initial = shape(arm.initial)
    relaxation = None if scenario.relaxation is None else shape(scenario.relaxation)
    ratio = n_links / n0
    stiffness = scenario.stiffness
    if stiffness is not None:
        k = np.asarray(stiffness, dtype=float)
        if k.ndim == 1:
            stiffness = _resample_values(k, n_links)
        elif k.ndim > 1:
            raise ScenarioError(f"{scenario.name}: a full stiffness matrix cannot be rescaled")
    charge = np.asarray(scenario.link_charge, dtype=float)
    link_charge: float | FloatArray = (
        float(charge) / ratio if charge.ndim == 0 else _resample_values(charge, n_links) / ratio
    )
    new_arm = replace(
        arm, links=n_links, link_length=arm.link_length * n0 / n_links, initial=initial
    )
    return replace(
        scenario,
        arm=new_arm,
        relaxation=relaxation,
        stiffness=stiffness,
        link_charge=link_charge,
    )


def prepare_scenario(scenario: Scenario, n_links: int | None = None) -> Scenario:
    """Rescale (when ``n_links`` is given) and, for ``settle = true``, start at the equilibrium.

    The equilibrium is computed once, as :func:`hrqp.scenarios.build` does, and written into the
    scenario as its initial configuration (``settle = false``, the relaxation configuration kept
    explicitly), so every controller run of the returned scenario starts from the same state.
    """
    sc = scenario if n_links is None else scale_scenario(scenario, n_links)
    if not sc.arm.settle:
        return sc
    relaxation = sc.relaxation
    if relaxation is None:
        n = sc.arm.links
        relaxation = (
            np.broadcast_to(np.asarray(sc.arm.initial, dtype=float), (n,)).astype(float)
            if n is not None
            else None
        )
    probe = replace(sc, controller=replace(sc.controller, law=REFERENCE_LAW))
    built = build(probe)
    theta = built.arm.joint_coordinates(built.q_init)
    if relaxation is None:  # a URDF arm with a scalar initial value
        relaxation = np.broadcast_to(np.asarray(sc.arm.initial, float), theta.shape).copy()
    return replace(sc, arm=replace(sc.arm, initial=theta, settle=False), relaxation=relaxation)


# ---------------------------------------------------------------------- one run
@dataclass(frozen=True)
class SolverRun:
    """One solver on one scenario at one arm size.

    Attributes
    ----------
    scenario, solver, links
        What ran.
    status
        ``"completed"`` (all ticks ran), ``"timeout"`` (stopped at the time budget; metrics over
        the ticks that ran), ``"missing"`` (solver not installed), ``"error"`` (an exception
        during setup or a tick; metrics over the ticks before it).
    message
        Why, for any status but ``completed``.
    metrics
        The run's :class:`~hrqp.metrics.RunMetrics` (``None`` if it never started).
    """

    scenario: str
    solver: str
    links: int
    status: str
    message: str = ""
    metrics: RunMetrics | None = None

    @property
    def success(self) -> bool:
        """Completed, no safe stop, no limit violation and no collision (clearance > 0)."""
        m = self.metrics
        return (
            self.status == "completed"
            and m is not None
            and m.safe_stops == 0
            and m.limit_violations == 0
            and not m.collided
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (non-finite floats as strings)."""
        out: dict[str, Any] = {
            "scenario": self.scenario,
            "solver": self.solver,
            "links": self.links,
            "status": self.status,
            "message": self.message,
            "success": self.success,
        }
        out["metrics"] = None if self.metrics is None else self.metrics.to_dict()
        return out


def _controller(scenario: Scenario, entry: SolverEntry) -> tuple[str, Built, Any]:
    """The run's label, built scenario and controller.

    No fallback backend: the report measures each solver on its own.
    """
    if isinstance(entry, tuple):
        label, factory = entry
        backend: Any = factory()
    else:
        label, backend = entry, entry
    probe = replace(scenario, controller=replace(scenario.controller, law=REFERENCE_LAW))
    built = build(probe)
    if label == REFERENCE_LAW:
        return label, built, built.controller
    spec = replace(scenario.controller, law="qp", solver=backend)
    controller = make_controller(built.arm, built.potential, built.obstacles, spec, fallback=None)
    return label, built, controller


def run_solver(
    scenario: Scenario,
    solver: SolverEntry,
    *,
    time_budget: float | None = None,
) -> SolverRun:
    """Run ``scenario`` (already sized and settled) with one QP solver; never raises.

    Parameters
    ----------
    scenario
        The scenario (see :func:`prepare_scenario`); its controller gains and clearance settings
        are used, its law is replaced by the QP controller (or by gradient projection when
        ``solver`` is ``"gradient_projection"``).
    solver
        A solver name or ``(label, backend factory)``.
    time_budget
        Stop after this many seconds of simulation (status ``timeout``); ``None``: no limit.
    """
    label = solver[0] if isinstance(solver, tuple) else str(solver)
    n_links = int(scenario.arm.links) if scenario.arm.links is not None else -1
    base = {"scenario": scenario.name, "solver": label, "links": n_links}
    try:
        label, built, ctrl = _controller(scenario, solver)
    except SolverError as exc:
        return SolverRun(**base, status="missing", message=str(exc))
    except ScenarioError as exc:
        status = "missing" if isinstance(exc.__cause__, SolverError) else "error"
        return SolverRun(**base, status=status, message=str(exc))
    except Exception as exc:  # a third-party backend's own error types are not known
        return SolverRun(**base, status="error", message=f"{type(exc).__name__}: {exc}")
    base["links"] = built.arm.n_links
    metrics = MetricsRecorder(built.arm, built.obstacles)
    start = time.perf_counter()

    def over_budget(sample: Sample) -> bool:
        return time_budget is not None and time.perf_counter() - start > time_budget

    status, message = "completed", ""
    try:
        end = run_built(replace(built, controller=ctrl), scenario, [metrics], until=over_budget)
        if end.stopped:
            status = "timeout"
            message = (
                f"stopped after {end.ticks} of {scenario.steps} ticks (budget {time_budget:g} s)"
            )
    except Exception as exc:  # keep what ran; name the failure
        kind = "" if isinstance(exc, HrqpError) else f"{type(exc).__name__}: "
        status, message = "error", f"tick {metrics.result().ticks}: {kind}{exc}"
    return SolverRun(**base, status=status, message=message, metrics=metrics.result())


def compare_solvers(
    scenarios: Sequence[Scenario],
    solvers: Sequence[SolverEntry] = DEFAULT_SOLVERS,
    links: Sequence[int] | None = None,
    *,
    duration_factor: float = 1.0,
    time_budget: float | None = None,
    progress: Callable[[SolverRun], None] | None = None,
) -> list[SolverRun]:
    """Every solver on every scenario at every arm size.

    Parameters
    ----------
    scenarios
        Loaded scenarios (:func:`hrqp.scenarios.load_scenario`).
    solvers
        Solver names (any qpsolvers name, ``"osqp"``, ``"clarabel"``; ``"gradient_projection"``
        adds the unconstrained law as a reference) or ``(label, backend factory)`` pairs.
    links
        Arm sizes; ``None``: each scenario's own.
    duration_factor
        Run this fraction of each scenario (:meth:`Scenario.shortened`).
    time_budget
        Seconds per run before it is stopped (status ``timeout``).
    progress
        Called with each :class:`SolverRun` as it finishes.

    Returns
    -------
    list of SolverRun
        In the order scenario, size, solver. A size that cannot be prepared (for example a URDF
        arm, or an arm that does not come to rest) gives one ``error`` record per solver.
    """
    out: list[SolverRun] = []
    for scenario in scenarios:
        sc0 = scenario.shortened(duration_factor) if duration_factor != 1.0 else scenario
        sizes: Sequence[int | None] = [None] if links is None else list(links)
        for n in sizes:
            try:
                sc = prepare_scenario(sc0, n)
            except Exception as exc:  # recorded per solver below
                for entry in solvers:
                    label = entry[0] if isinstance(entry, tuple) else str(entry)
                    run = SolverRun(
                        sc0.name, label, -1 if n is None else int(n), "error", f"setup: {exc}"
                    )
                    out.append(run)
                    if progress is not None:
                        progress(run)
                continue
            for entry in solvers:
                run = run_solver(sc, entry, time_budget=time_budget)
                out.append(run)
                if progress is not None:
                    progress(run)
    return out


# ---------------------------------------------------------------------- report
def machine() -> str:
    """One line describing this machine and the numerical stack."""
    import pinocchio

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if "model name" in line)
    except (OSError, StopIteration):
        pass
    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {np.__version__}, pinocchio {pinocchio.__version__}"
    )


def _fmt(value: float, spec: str) -> str:
    if isinstance(value, float) and math.isnan(value):
        return "n/a"
    if isinstance(value, float) and math.isinf(value):
        return "∞"
    return format(value, spec)


def _table(runs: Sequence[SolverRun]) -> str:
    head = (
        "| solver | N | status | success | ticks | tick median (µs) | p95 (µs) | p99 (µs) "
        "| iterations (median / max) | limit viol. (count) | min clearance (m) | track RMS (m) "
        "| track max (m) | safe stops |\n"
        "|---|---:|---|:-:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    )
    rows = []
    for r in runs:
        m = r.metrics or RunMetrics.empty()
        its = (
            "n/a"
            if math.isnan(m.iterations_median)
            else f"{m.iterations_median:.0f} / {m.iterations_max:.0f}"
        )
        rows.append(
            f"| {r.solver} | {r.links} | {r.status} | {'yes' if r.success else 'no'} | {m.ticks} "
            f"| {_fmt(m.tick_us_median, '.0f')} | {_fmt(m.tick_us_p95, '.0f')} "
            f"| {_fmt(m.tick_us_p99, '.0f')} | {its} | {m.limit_violations} "
            f"| {_fmt(m.min_clearance, '.3f')} | {_fmt(m.rms_tracking_error, '.2e')} "
            f"| {_fmt(m.max_tracking_error, '.2e')} | {m.safe_stops} |"
        )
    return "\n".join([head, *rows])


SCALING_NOTE = (
    "Arm size: each scenario's arm is rescaled to N links keeping the total length "
    "(link_length = total / N) and the shape of the initial and relaxation configurations (link "
    "headings interpolated in arc length); the joint stiffness K stays per joint (scaling it as "
    "K N/N0 to keep the bending energy makes explicit Euler unstable at large N: null_gain K dt "
    "reaches 1 at N = 1000) and each link carries link_charge N0/N (same total charge). A scenario "
    "that starts at rest is settled once per N with gradient projection; every solver starts "
    "there."
)


STEP_CONTROL_NOTE = (
    "Null-space step. Explicit Euler on the null-space flow of eq. 11 is stable only while "
    "null_gain dt lambda_max < 2, lambda_max the largest curvature of V on the task manifold "
    "(P (H - Gamma) P). The electric field's joint-space curvature grows about linearly with N "
    "(Example 1 at its equilibrium: lambda_max ~ 11, 19, 97 and 980 at N = 10, 20, 100 and "
    "1000, and up to ~950 at N = 20 when the links pass a few cm from the charges), so the "
    "fixed step of "
    "eq. 11 at dt = 0.01 s is unstable at N = 1000 (a period-2 oscillation: the settle never "
    "came to rest) and locally near the obstacles at every N. Gradient projection (the settle "
    "and the gradient_projection rows) therefore runs with its null-space step control: one "
    "extra gradient evaluation per tick estimates lambda_max (warm-started power iteration) and "
    "the tick's null-space gain becomes alpha null_gain, alpha = min(1, 1.5 / (null_gain dt "
    "lambda_max)); eq. 11 is unchanged wherever alpha = 1. The QP controller applies the same "
    "control to its null-space term (null_gain grad V in its objective)."
)


def write_report(
    runs: Sequence[SolverRun],
    out: str | Path = "out/compare",
    *,
    name: str = "solver_comparison",
    command: str | None = None,
    notes: str | None = None,
) -> Path:
    """Write ``<name>.md`` (tables, plots), ``<name>.json`` and one PNG per scenario.

    Returns
    -------
    Path
        The Markdown file.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"# QP solver comparison ({name})", "", f"Machine: {machine()}", ""]
    if command:
        lines += ["Command:", "", "```bash", command, "```", ""]
    lines += [SCALING_NOTE, "", STEP_CONTROL_NOTE, ""]
    lines += [
        "Success: every tick ran, no safe stop (failed or infeasible QP), no joint beyond its "
        f"position or speed limit by more than {LIMIT_TOL:g}, and no collision (minimum "
        "clearance > 0). Iterations are n/a where the backend (qpsolvers path) does not report "
        "them. Tick time is the controller's `step` (kinematics, potential, limits, QP).",
        "",
    ]
    if notes:
        lines += [notes, ""]
    for scenario in dict.fromkeys(r.scenario for r in runs):
        sub = [r for r in runs if r.scenario == scenario]
        png = plot_tick_times(sub, out / f"{name}_{scenario}.png", title=scenario)
        lines += [f"## {scenario}", "", f"![tick time against N]({png.name})", "", _table(sub), ""]
        issues = [r for r in sub if r.message]
        if issues:
            lines += ["Notes:", ""]
            lines += [f"- {r.solver}, N = {r.links}: {r.status}: {r.message}" for r in issues]
            lines.append("")
    md = out / f"{name}.md"
    md.write_text("\n".join(lines))
    (out / f"{name}.json").write_text(
        json.dumps({"machine": machine(), "runs": [r.to_dict() for r in runs]}, indent=2) + "\n"
    )
    return md
