"""Run a scenario: closed-loop rollout with moving obstacles, metrics, figures and animation."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hrqp.electric import clearances
from hrqp.scenarios import Scenario, build

FloatArray = NDArray[np.float64]

__all__ = ["RunResult", "run_scenario", "write_outputs"]

LIMIT_TOL = 1e-9  # rad (or m, rad/s): what counts as a limit violation


@dataclass
class RunResult:
    """Everything a run recorded.

    Attributes
    ----------
    scenario
        The scenario that ran.
    t, q, qdot, tip, target
        Time series (see :class:`hrqp.simulation.Rollout`); ``qdot`` has one row fewer.
    points
        ``(T, n + 1, task_dim)`` chain points over time.
    obstacle_points, obstacle_segments
        ``(T, M, d)`` point-obstacle positions and ``(T, L, 2, d)`` segment ends over time.
    point_radii, seg_radii
        ``(M,)`` and ``(L,)`` true sizes of the obstacles (m).
    clearance
        ``(T,)`` smallest link-to-obstacle clearance at each sample (m; obstacles' true size).
    tick_seconds
        ``(T - 1,)`` wall time of each controller tick (s).
    statuses
        Per-tick solver status strings for the QP controller (empty for the laws).
    metrics
        Summary numbers (see :func:`compute_metrics`).
    """

    scenario: Scenario
    t: FloatArray
    q: FloatArray
    qdot: FloatArray
    tip: FloatArray
    target: FloatArray
    points: FloatArray
    obstacle_points: FloatArray
    obstacle_segments: FloatArray
    point_radii: FloatArray
    seg_radii: FloatArray
    clearance: FloatArray
    tick_seconds: FloatArray
    statuses: list[str]
    metrics: dict[str, Any]


def run_scenario(scenario: Scenario, *, progress: bool = False) -> RunResult:
    """Run ``scenario`` from start to end.

    Parameters
    ----------
    scenario
        The scenario (``scenario.with_controller(...)`` swaps the law).
    progress
        Show a progress bar (rich).
    """
    built = build(scenario)
    arm, obstacles, controller = built.arm, built.obstacles, built.controller
    steps, dt = scenario.steps, scenario.dt
    n_t = steps + 1
    q = built.q_init.copy()
    qs = np.empty((n_t, arm.nq))
    qdots = np.empty((steps, arm.nv))
    tips = np.empty((n_t, arm.task_dim))
    targets = np.empty((n_t, arm.task_dim))
    points = np.empty((n_t, arm.n_points, arm.task_dim))
    d = obstacles.dim or arm.task_dim
    obs_pts = np.empty((n_t, obstacles.n_points, d))
    obs_segs = np.empty((n_t, obstacles.n_segments, 2, d))
    clear = np.full(n_t, np.inf)
    ticks = np.empty(steps)
    statuses: list[str] = []

    bar = None
    if progress:
        from rich.progress import Progress

        bar = Progress(transient=True)
        bar.start()
        task_id = bar.add_task(scenario.name, total=steps)
    try:
        for i in range(n_t):
            t = i * dt
            obstacles.update(t)
            target, velocity = built.reference(t)
            state = arm.kinematics(q)
            qs[i], tips[i], targets[i], points[i] = q, state.tip_position, target, state.points
            obs_pts[i] = obstacles.points
            obs_segs[i, :, 0], obs_segs[i, :, 1] = obstacles.seg_starts, obstacles.seg_ends
            if len(obstacles):
                clear[i] = clearances(state, obstacles).minimum
            if i == steps:
                break
            start = time.perf_counter()
            qdot = controller.step(q, target, dt, velocity)
            ticks[i] = time.perf_counter() - start
            status = getattr(controller, "status", None)
            if status is not None:
                statuses.append(str(getattr(getattr(status, "code", status), "value", status)))
            qdots[i] = qdot
            q = arm.integrate(q, dt * qdot)
            if bar is not None:
                bar.advance(task_id)
    finally:
        if bar is not None:
            bar.stop()
    result = RunResult(
        scenario,
        np.arange(n_t) * dt,
        qs,
        qdots,
        tips,
        targets,
        points,
        obs_pts,
        obs_segs,
        obstacles.point_radii.copy(),
        obstacles.seg_radii.copy(),
        clear,
        ticks,
        statuses,
        {},
    )
    result.metrics = compute_metrics(result, built.arm)
    return result


def compute_metrics(result: RunResult, arm: Any) -> dict[str, Any]:
    """Summary numbers of a run.

    ``min_clearance`` (m, links against obstacles' true size), ``max_tracking_error`` and
    ``rms_tracking_error`` (m, tip against target), ``limit_violations`` (samples of a joint
    outside its position limit, or ticks of a joint over its speed limit, by more than 1e-9),
    ``max_limit_excess`` (rad), ``final_config_error`` (rad, where the scenario returns to its
    start), ``tick_us_median`` and ``tick_us_p99`` (µs).
    """
    theta = np.array([arm.joint_coordinates(q) for q in result.q])
    lower, upper, vmax = arm.position_lower, arm.position_upper, arm.velocity_limit
    excess_pos = np.maximum(theta - upper, lower - theta)
    excess_vel = np.abs(result.qdot) - vmax
    error = np.linalg.norm(result.tip - result.target, axis=1)
    metrics: dict[str, Any] = {
        "scenario": result.scenario.name,
        "controller": result.scenario.controller.law,
        "solver": result.scenario.controller.solver
        if result.scenario.controller.law == "qp"
        else None,
        "links": arm.n_links,
        "ticks": len(result.tick_seconds),
        "min_clearance": float(result.clearance.min()),
        "max_tracking_error": float(error.max()),
        "rms_tracking_error": float(np.sqrt(np.mean(error**2))),
        "final_tracking_error": float(error[-1]),
        "limit_violations": int((excess_pos > LIMIT_TOL).sum() + (excess_vel > LIMIT_TOL).sum()),
        "max_limit_excess": float(max(excess_pos.max(), 0.0)),
        "max_speed_excess": float(max(excess_vel.max(), 0.0)),
        "final_config_error": float(np.abs(theta[-1] - theta[0]).max())
        if result.scenario.task.return_to_start
        else None,
        "tick_us_median": float(np.median(result.tick_seconds) * 1e6),
        "tick_us_p99": float(np.percentile(result.tick_seconds, 99) * 1e6),
    }
    if result.statuses:
        values, counts = np.unique(result.statuses, return_counts=True)
        metrics["solver_status"] = {str(v): int(c) for v, c in zip(values, counts, strict=True)}
    return metrics


def write_outputs(result: RunResult, out: str | Path, *, gif: bool = True) -> list[Path]:
    """Write ``trajectory.npz``, ``metrics.json``, the figure and (optionally) the GIF."""
    from hrqp.plotting import animate_run, plot_run

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = [out / "trajectory.npz", out / "metrics.json"]
    np.savez_compressed(
        written[0],
        t=result.t,
        q=result.q,
        qdot=result.qdot,
        tip=result.tip,
        target=result.target,
        points=result.points,
        obstacle_points=result.obstacle_points,
        obstacle_segments=result.obstacle_segments,
        clearance=result.clearance,
    )
    written[1].write_text(json.dumps(result.metrics, indent=2) + "\n")
    written.append(plot_run(result, out / f"{result.scenario.name}.png"))
    if gif:
        written.append(animate_run(result, out / f"{result.scenario.name}.gif"))
    return written
