"""The metrics of one closed-loop run: one record, computed in one place.

:class:`MetricsRecorder` watches a run of :func:`hrqp.simulation.run_loop` sample by sample
and :meth:`~MetricsRecorder.result` gives the frozen :class:`RunMetrics` that the runner, the
law comparison, the solver report and the sweep all report.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict, dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from hrqp.arm import Arm
from hrqp.electric import min_clearance
from hrqp.kinematics import ChainState
from hrqp.obstacles import ObstacleSet
from hrqp.selfcollision import close_pairs
from hrqp.simulation import Sample
from hrqp.solids import LinkGeometry, Solid, SolidBounds, min_solid_distance

FloatArray = NDArray[np.float64]

__all__ = ["LIMIT_TOL", "Clearances", "MetricsRecorder", "RunMetrics", "SceneClearance"]

LIMIT_TOL = 1e-9
"""Excess over a position (rad, m) or speed (rad/s, m/s) limit that counts as a violation."""

TIMING_FIELDS = ("tick_us_median", "tick_us_p95", "tick_us_p99")
"""The fields that differ between identical runs (wall time)."""

SELF_REACH = 0.5
"""How far (m, surface to surface) the self-distance is measured; farther pairs read ``inf``."""


class Clearances(NamedTuple):
    """A chain state's smallest distances (m, surfaces; ``inf`` where nothing is near)."""

    obstacles: float
    """To the charged obstacles (points, lines)."""
    solids: float
    """To the solid obstacles (coal)."""
    self_distance: float
    """Between non-adjacent links (``inf`` when not measured or none within ``SELF_REACH``)."""
    self_intersections: int
    """Pairs of non-adjacent links that intersect (surface distance < 0)."""

    @property
    def minimum(self) -> float:
        """The smallest clearance to anything outside the chain."""
        return min(self.obstacles, self.solids)


class SceneClearance:
    """Measures a state's :class:`Clearances`: charges, solids and, if asked, the chain itself.

    Parameters
    ----------
    arm
        The arm.
    obstacles
        The charged obstacles (``None``: none).
    solids
        The solid obstacles.
    link_radius
        The links' half thickness (m), subtracted from every distance.
    self_gap
        Measure pairs of links ``j - i >= self_gap`` (``None``: the chain against itself is not
        measured).
    """

    def __init__(
        self,
        arm: Arm,
        obstacles: ObstacleSet | None = None,
        solids: tuple[Solid, ...] = (),
        link_radius: float = 0.0,
        self_gap: int | None = None,
    ) -> None:
        self.obstacles = obstacles if obstacles is not None and len(obstacles) else None
        self.solids = tuple(solids)
        self.link_radius = float(link_radius)
        self.self_gap = self_gap
        self._geometry = LinkGeometry(arm.link_lengths(), link_radius) if solids else None
        self._bounds = SolidBounds.of(self.solids) if solids else None

    def measure(self, state: ChainState) -> Clearances:
        """The state's clearances."""
        r = self.link_radius
        charged = math.inf
        if self.obstacles is not None:
            charged = min_clearance(state, self.obstacles) - r
        solid = math.inf
        if self._geometry is not None:
            solid = min_solid_distance(state.points, self.solids, self._geometry, self._bounds)
        own, crossing = math.inf, 0
        if self.self_gap is not None:
            near = close_pairs(state.points, SELF_REACH + 2.0 * r, self.self_gap)
            surface = near.distance - 2.0 * r
            own = float(surface.min()) if surface.size else math.inf
            crossing = int((surface < 0.0).sum())
        return Clearances(charged, solid, own, crossing)


@dataclass(frozen=True)
class RunMetrics:
    """What one closed-loop run did.

    Attributes
    ----------
    ticks
        Controller ticks that ran.
    min_clearance
        Smallest link/obstacle surface distance over the samples (m, the obstacles' true size;
        ``inf`` without obstacles; negative: a collision).
    max_tracking_error, rms_tracking_error, final_tracking_error
        Tip against target over the samples (m).
    limit_violations
        Samples with a joint beyond its position limit plus ticks with a joint over its speed
        limit, by more than :data:`LIMIT_TOL` (one per joint and sample or tick).
    max_limit_excess
        Largest excursion beyond a position limit (rad or m; 0 if none).
    max_speed_excess
        Largest joint speed beyond its limit (rad/s or m/s; 0 if none).
    final_config_error
        ``max |theta_end - theta_start|`` (rad) where the task returns to its start, else ``None``.
    tick_us_median, tick_us_p95, tick_us_p99
        The controller's ``step`` wall time (µs; NaN if no tick ran).
    safe_stops
        Ticks whose status was ``SAFE_STOP`` (0 for the laws).
    status_counts
        Ticks per status code (``{"optimal": 1200, ...}``; empty for the laws).
    iterations_median, iterations_max
        Solver iterations per tick (NaN where the controller does not report them).
    max_orientation_error
        Largest orientation error of a pose task over the samples (rad; ``None``: no pose task).
    max_path_deviation
        Largest deviation of the body from a follow-the-leader path (m; ``None``: no such task).
    min_self_distance, self_intersections
        Smallest distance between non-adjacent links (m, within ``SELF_REACH``) and the number
        of (sample, pair) intersections (``None``: the chain against itself not measured).
    """

    ticks: int
    min_clearance: float
    max_tracking_error: float
    rms_tracking_error: float
    final_tracking_error: float
    limit_violations: int
    max_limit_excess: float
    max_speed_excess: float
    final_config_error: float | None
    tick_us_median: float
    tick_us_p95: float
    tick_us_p99: float
    safe_stops: int
    status_counts: dict[str, int]
    iterations_median: float
    iterations_max: float
    max_orientation_error: float | None = None
    max_path_deviation: float | None = None
    min_self_distance: float | None = None
    self_intersections: int | None = None

    @classmethod
    def empty(cls) -> RunMetrics:
        """The metrics of a run in which nothing ran (NaN measures, zero counts)."""
        nan = math.nan
        return cls(0, nan, nan, nan, nan, 0, nan, nan, None, nan, nan, nan, 0, {}, nan, nan)

    @property
    def collided(self) -> bool:
        """Whether a link touched or entered an obstacle (clearance <= 0)."""
        return self.min_clearance <= 0.0

    def outcome(self) -> dict[str, Any]:
        """Every field but the wall times: what two identical runs must agree on."""
        out = self.to_dict()  # NaN as a string, so that equal outcomes compare equal
        for name in TIMING_FIELDS:
            out.pop(name)
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (non-finite floats as strings)."""
        return {key: _json(value) for key, value in asdict(self).items()}


def _json(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


class MetricsRecorder:
    """Accumulates :class:`RunMetrics` from the samples of a run.

    Memory is O(1) in the run's length but for the tick times and tracking errors.

    Parameters
    ----------
    arm
        The arm that runs (its URDF position and speed limits are the ones checked).
    obstacles
        Whose clearance is measured at each sample (``None``: no obstacles).
    return_to_start
        Whether the task returns to its start (then :attr:`RunMetrics.final_config_error`).
    measures
        The controller of a task scenario (:class:`hrqp.tasking.TaskController`), whose
        ``orientation_error(state)`` and ``path_deviation(state)`` are recorded at each sample
        (on the sample's own state).
    scene
        What the clearances are measured to (default: ``obstacles`` alone).
    """

    def __init__(
        self,
        arm: Arm,
        obstacles: ObstacleSet | None = None,
        *,
        return_to_start: bool = False,
        measures: Any = None,
        scene: SceneClearance | None = None,
    ) -> None:
        self.arm = arm
        self.measures = measures
        self._orientation: float | None = None
        self._deviation: float | None = None
        self.scene = SceneClearance(arm, obstacles) if scene is None else scene
        self._self_distance = math.inf
        self._self_intersections = 0
        self.return_to_start = return_to_start
        self._errors: list[float] = []
        self._ticks: list[float] = []
        self._iterations: list[int] = []
        self._codes: Counter[str] = Counter()
        self._clearance = math.inf
        self._violations = 0
        self._position_excess = self._speed_excess = 0.0
        self._theta_first: FloatArray | None = None
        self._theta_last: FloatArray | None = None

    def record(self, sample: Sample) -> None:
        """Take one sample's measures."""
        state, arm = sample.state, self.arm
        target = sample.target[: state.tip_position.shape[0]]  # a pose's position part
        self._errors.append(float(np.linalg.norm(state.tip_position - target)))
        if self.measures is not None:
            self._record_measures(state)
        theta = state.theta
        if self._theta_first is None:
            self._theta_first = theta.copy()
        self._theta_last = theta
        over = np.maximum(theta - arm.position_upper, arm.position_lower - theta)
        self._violations += int((over > LIMIT_TOL).sum())
        self._position_excess = max(self._position_excess, float(over.max(initial=0.0)))
        seen = self.scene.measure(state)
        self._clearance = min(self._clearance, seen.minimum)
        self._self_distance = min(self._self_distance, seen.self_distance)
        self._self_intersections += seen.self_intersections
        if sample.qdot is None:
            return
        self._ticks.append(sample.tick_seconds)
        speed = np.abs(sample.qdot) - arm.velocity_limit
        self._violations += int((speed > LIMIT_TOL).sum())
        self._speed_excess = max(self._speed_excess, float(speed.max(initial=0.0)))
        status = sample.status
        if status is not None:
            self._codes[status.code.value] += 1
            self._iterations.append(int(status.iterations))

    def _record_measures(self, state: ChainState) -> None:
        orientation = self.measures.orientation_error(state)
        if orientation is not None:
            self._orientation = max(self._orientation or 0.0, orientation)
        deviation = self.measures.path_deviation(state)
        if deviation is not None:
            self._deviation = max(self._deviation or 0.0, deviation)

    def result(self) -> RunMetrics:
        """The run's metrics so far."""
        errors = np.asarray(self._errors)
        us = np.asarray(self._ticks) * 1e6
        its = np.asarray(self._iterations, dtype=float)
        reported = its.size > 0 and its.max() > 0
        final_config = None
        if self.return_to_start and self._theta_first is not None:
            final_config = float(np.abs(self._theta_last - self._theta_first).max())
        nan = math.nan
        return RunMetrics(
            ticks=len(self._ticks),
            min_clearance=float(self._clearance),
            max_tracking_error=float(errors.max()) if errors.size else nan,
            rms_tracking_error=float(np.sqrt(np.mean(errors**2))) if errors.size else nan,
            final_tracking_error=float(errors[-1]) if errors.size else nan,
            limit_violations=self._violations,
            max_limit_excess=self._position_excess,
            max_speed_excess=self._speed_excess,
            final_config_error=final_config,
            tick_us_median=float(np.median(us)) if us.size else nan,
            tick_us_p95=float(np.percentile(us, 95)) if us.size else nan,
            tick_us_p99=float(np.percentile(us, 99)) if us.size else nan,
            safe_stops=self._codes.get("safe_stop", 0),
            status_counts=dict(self._codes),
            iterations_median=float(np.median(its)) if reported else nan,
            iterations_max=float(its.max()) if reported else nan,
            max_orientation_error=self._orientation,
            max_path_deviation=self._deviation,
            min_self_distance=self._self_distance if self.scene.self_gap is not None else None,
            self_intersections=(
                self._self_intersections if self.scene.self_gap is not None else None
            ),
        )
