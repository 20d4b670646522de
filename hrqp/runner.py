"""Run a scenario: the closed loop with its moving obstacles, the scene recorded, the metrics.

The runner returns data (:class:`RunResult`); figures and animations of a run are the plotting
layer's (:func:`hrqp.plotting.write_figures`).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from hrqp.electric import min_clearance
from hrqp.metrics import MetricsRecorder, RunMetrics, SceneClearance
from hrqp.obstacles import ObstacleSet
from hrqp.scenarios import Built, Scenario, build
from hrqp.simulation import Recorder, RunEnd, Sample, Trajectory, run_loop
from hrqp.solids import Solid

FloatArray = NDArray[np.float64]

__all__ = [
    "RunResult",
    "SceneRecorder",
    "run_built",
    "run_metrics",
    "run_scenario",
    "write_outputs",
]


@dataclass(frozen=True)
class RunResult:
    """Everything a run recorded.

    Attributes
    ----------
    scenario
        The scenario that ran.
    t, q, qdot, tip, target
        Time series (see :class:`hrqp.simulation.Rollout`); ``qdot`` has one row fewer.
    points
        ``(T, n + 1, task_dim)`` chain points over time (m).
    obstacle_points, obstacle_segments
        ``(T, M, d)`` point-obstacle positions and ``(T, L, 2, d)`` segment ends over time (m).
    point_radii, seg_radii
        ``(M,)`` and ``(L,)`` true sizes of the obstacles (m).
    clearance
        ``(T,)`` smallest link-to-obstacle clearance at each sample (m; obstacles' true size).
    tick_seconds
        ``(T - 1,)`` wall time of each controller tick (s).
    statuses
        Per-tick status codes of the QP controller (empty for the laws).
    metrics
        The run's :class:`~hrqp.metrics.RunMetrics`.
    solids
        The scene's solid obstacles (:mod:`hrqp.solids`; static), included in ``clearance``.
    link_radius
        The links' half thickness (m), as the clearances take it.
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
    metrics: RunMetrics
    solids: tuple[Solid, ...] = ()
    link_radius: float = 0.0

    def summary(self) -> dict[str, object]:
        """What ran and its metrics, JSON-ready (``metrics.json``)."""
        spec = self.scenario.controller
        return {
            "scenario": self.scenario.name,
            "controller": spec.law,
            "solver": spec.solver if spec.law == "qp" else None,
            "links": int(self.points.shape[1] - 1),
            **self.metrics.to_dict(),
        }


class SceneRecorder:
    """Chain points, obstacle positions, clearance and status codes at every sample.

    ``scene`` measures the clearance (default: to ``obstacles`` alone).
    """

    def __init__(self, obstacles: ObstacleSet, scene: SceneClearance | None = None) -> None:
        self.obstacles = obstacles
        self.scene = scene
        self.points: list[FloatArray] = []
        self.obstacle_points: list[FloatArray] = []
        self.obstacle_segments: list[FloatArray] = []
        self.clearance: list[float] = []
        self.statuses: list[str] = []

    def record(self, sample: Sample) -> None:
        """Keep the sample's scene."""
        obstacles, state = self.obstacles, sample.state
        self.points.append(state.points.copy())
        self.obstacle_points.append(obstacles.points.copy())
        self.obstacle_segments.append(np.stack([obstacles.seg_starts, obstacles.seg_ends], 1))
        if self.scene is None:
            self.clearance.append(min_clearance(state, obstacles))
        else:
            self.clearance.append(self.scene.measure(state).minimum)
        status = sample.status
        if sample.qdot is not None and status is not None:
            self.statuses.append(str(status.code.value))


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
    arm, obstacles = built.arm, built.obstacles
    trajectory, scene = Trajectory(), SceneRecorder(obstacles, built.scene)
    metrics = MetricsRecorder(
        arm,
        return_to_start=scenario.task.return_to_start,
        measures=built.measures,
        scene=built.scene,
    )
    recorders: list = [trajectory, scene, metrics]
    with ExitStack() as stack:
        if progress:
            recorders.append(stack.enter_context(_Progress(scenario.name, scenario.steps)))
        run_built(built, scenario, recorders)
    series = trajectory.rollout(arm.nv)
    d = obstacles.dim or arm.task_dim
    segments = np.array(scene.obstacle_segments).reshape(len(series.t), -1, 2, d)
    return RunResult(
        scenario,
        series.t,
        series.q,
        series.qdot,
        series.tip,
        series.target,
        np.array(scene.points),
        np.array(scene.obstacle_points).reshape(len(series.t), -1, d),
        segments,
        obstacles.point_radii.copy(),
        obstacles.seg_radii.copy(),
        np.array(scene.clearance),
        series.tick_seconds,
        scene.statuses,
        metrics.result(),
        built.solids,
        built.link_radius,
    )


def run_metrics(scenario: Scenario) -> RunMetrics:
    """Run ``scenario`` from start to end and keep only its metrics (no time series)."""
    built = build(scenario)
    metrics = MetricsRecorder(
        built.arm,
        return_to_start=scenario.task.return_to_start,
        measures=built.measures,
        scene=built.scene,
    )
    run_built(built, scenario, [metrics])
    return metrics.result()


def run_built(
    built: Built,
    scenario: Scenario,
    recorders: Sequence[Recorder],
    *,
    until: Callable[[Sample], bool] | None = None,
) -> RunEnd:
    """The closed loop of a built scenario (:func:`hrqp.simulation.run_loop`).

    Its controller, start, reference and timing; the obstacles are moved to each tick's time
    before it.
    """
    return run_loop(
        built.controller,
        built.q_init,
        built.reference,
        scenario.dt,
        scenario.steps,
        recorders=recorders,
        before_tick=built.obstacles.update,
        until=until,
    )


class _Progress:
    """A rich progress bar as a recorder (a context manager: the bar is stopped on exit)."""

    def __init__(self, name: str, steps: int) -> None:
        from rich.progress import Progress

        self.bar = Progress(transient=True)
        self.task = self.bar.add_task(name, total=steps)

    def __enter__(self) -> _Progress:
        self.bar.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.bar.stop()

    def record(self, sample: Sample) -> None:
        if sample.qdot is not None:
            self.bar.advance(self.task)


def write_outputs(result: RunResult, out: str | Path) -> list[Path]:
    """Write the run's data: ``trajectory.npz`` and ``metrics.json``.

    Its figures are the plotting layer's (:func:`hrqp.plotting.write_figures`).
    """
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
    written[1].write_text(json.dumps(result.summary(), indent=2) + "\n")
    return written
