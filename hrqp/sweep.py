"""Randomised cluttered scenes and a sweep runner: success rates of controllers, with CIs.

:func:`generate_scene` draws one scene from a seed (arm size, obstacle count and kinds, target
path) as an ordinary :class:`~hrqp.scenarios.Scenario`; the same seed always gives the same
scene. ``SceneConfig(dim=2)`` (the default) draws planar arms among charged points, walls and
boxes; ``dim=3`` draws a spatial snake among solid boxes and capsules (:mod:`hrqp.solids`, exact
coal distances). :func:`run_sweep` runs several controllers on the same scenes and reports, per
controller, the success rate (target reached, no collision, no limit violation) with a 95 %
Wilson score interval (Clopper-Pearson also given).

Episodes run in local processes by default (``workers`` processes; ``workers=0`` runs them in
this process). ``scheduler="tcp://HOST:PORT"`` sends them to an existing Dask distributed cluster
and ``dask_local=True`` starts a :class:`distributed.LocalCluster`. Either way the episodes go out
in batches (``batch_size`` per task) and BLAS is held to one thread per worker, so a worker
process never oversubscribes its core. Each episode depends only on its seed and controller, so
every backend gives the same results, scene by scene.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import time
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from hrqp.arm import Arm
from hrqp.coulomb import point_segment_distances
from hrqp.errors import ParameterError, SolverError
from hrqp.metrics import RunMetrics
from hrqp.obstacles import box, wall
from hrqp.scenarios import (
    LAWS,
    ArmSpec,
    ControllerSpec,
    ObstacleSpec,
    Scenario,
    SolidSpec,
    TaskSpec,
)
from hrqp.solids import Box, Capsule, LinkGeometry, Solid, min_solid_distance

FloatArray = NDArray[np.float64]

__all__ = [
    "KINDS",
    "KINDS_3D",
    "ControllerSummary",
    "EpisodeResult",
    "SceneConfig",
    "SweepResult",
    "clopper_pearson_interval",
    "generate_scene",
    "generate_scene_3d",
    "plot_sweep",
    "run_episode",
    "run_sweep",
    "wilson_interval",
    "write_sweep",
]

KINDS = ("point", "wall", "box")
"""Obstacle kinds the planar generator draws from."""

KINDS_3D = ("box", "capsule")
"""Solid kinds the 3-D generator draws from: boxes (random size and orientation) and capsules
(beams)."""

LINK_RADIUS_3D = 0.02
"""The 3-D snake's link half thickness (m)."""

D_SAFE_3D, D_INFLUENCE_3D = 0.03, 0.15
"""The QP's clearance rows in 3-D scenes: safety and influence distances (m)."""

ELECTRIC_K_3D = 0.1
"""Coulomb constant of the 3-D scenes' field (solids' surface density 1 C/m^2, link charge 1,
stiffness 0.5): chosen on held-out seeds 1000-1011 (12 links, 6 solids), where it let gradient
projection avoid more solids than the 0.002 of ``experiments/wreckage.toml`` without the speed
violations that 1.0 brings; the QP's outcomes were the same for all of them."""

_BLAS_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")


# ---------------------------------------------------------------------- scenes
@dataclass(frozen=True)
class SceneConfig:
    """What the scene generator draws from.

    Attributes
    ----------
    links
        Links of the arm (planar; in 3-D a snake of alternating yaw/pitch joints, >= 3 links).
    total_length
        Arm length (m); ``link_length = total_length / links``. Default: 5 m in 2-D,
        ``0.1 * links`` in 3-D.
    obstacles
        Obstacles per scene (fewer if they cannot be placed clear of the arm and the path).
    kinds
        Obstacle kinds to draw from: :data:`KINDS` in 2-D, :data:`KINDS_3D` in 3-D (default:
        all of them).
    duration
        Episode length (s): the tip moves for ``duration - hold`` s, then holds the goal.
    hold
        Time at the goal at the end (s).
    dt
        Control tick (s).
    joint_limit
        Joint position limits ``+-joint_limit`` (rad); speed limit ``velocity`` (rad/s).
    velocity
        Joint speed limit (rad/s).
    margin
        Least distance (m) of every obstacle from the initial arm, the target path and the goal
        (in 3-D surface to surface, the links :data:`LINK_RADIUS_3D` thick, and the path at
        least ``margin + LINK_RADIUS_3D`` from every solid). Default: 0.2 m in 2-D,
        ``2 * D_SAFE_3D`` = 0.06 m in 3-D (above the QP's ``d_s``).
    reach_tolerance
        Final tip error (m) below which the target counts as reached.
    dim
        2: planar scenes (the original generator, unchanged: same seed, same scene); 3: a
        spatial snake among solids (:func:`generate_scene_3d`).
    """

    links: int = 10
    total_length: float | None = None
    obstacles: int = 4
    kinds: tuple[str, ...] | None = None
    duration: float = 3.0
    hold: float = 1.0
    dt: float = 0.01
    joint_limit: float = 1.2
    velocity: float = 2.0
    margin: float | None = None
    reach_tolerance: float = 0.02
    dim: int = 2

    def __post_init__(self) -> None:
        if self.dim not in (2, 3):
            raise ParameterError(f"dim must be 2 or 3, got {self.dim!r}")
        planar = self.dim == 2
        defaults = {
            "total_length": 5.0 if planar else self.links / 10,
            "kinds": KINDS if planar else KINDS_3D,
            "margin": 0.2 if planar else 2.0 * D_SAFE_3D,
        }
        for name, value in defaults.items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        object.__setattr__(self, "kinds", tuple(self.kinds))
        if self.links < (1 if planar else 3) or self.obstacles < 0:
            raise ParameterError("links must be >= 1 (>= 3 in 3-D) and obstacles >= 0")
        allowed = KINDS if planar else KINDS_3D
        bad = set(self.kinds) - set(allowed)
        if bad or not self.kinds:
            raise ParameterError(
                f"obstacle kinds must be among {allowed} for dim = {self.dim}, got {self.kinds}"
            )
        if not 0.0 <= self.hold < self.duration:
            raise ParameterError("need 0 <= hold < duration")
        if self.total_length <= 0.0 or self.margin < 0.0:
            raise ParameterError("need total_length > 0 and margin >= 0")


def _polyline_samples(vertices: FloatArray, step: float) -> FloatArray:
    """Points along a polyline, at most ``step`` apart."""
    out = [vertices[:1]]
    for a, b in itertools.pairwise(vertices):
        k = max(1, math.ceil(float(np.linalg.norm(b - a)) / step))
        s = np.linspace(0.0, 1.0, k + 1)[1:, None]
        out.append(a + s * (b - a))
    return np.concatenate(out)


def _edges(kind: str, params: dict[str, Any]) -> list[tuple[FloatArray, FloatArray]]:
    if kind == "wall":
        lines = [wall(params["start"], params["end"])]
    else:
        lines = box(params["center"], params["size"])
    return [(line.start, line.end) for line in lines]


def _clear_of(kind: str, params: dict[str, Any], samples: FloatArray, margin: float) -> bool:
    if kind == "point":
        d = np.linalg.norm(samples - params["position"], axis=1) - params["radius"]
        return bool(d.min() > margin)
    for a, b in _edges(kind, params):
        gap = point_segment_distances(a[None], b[None], samples).distance.min()
        if gap - params["radius"] <= margin:
            return False
    if kind == "box":  # a sample inside the box is not clear either
        lo = params["center"] - 0.5 * params["size"]
        hi = params["center"] + 0.5 * params["size"]
        if np.all((samples > lo) & (samples < hi), axis=1).any():
            return False
    return True


def _random_path(rng: np.random.Generator, start: FloatArray, length: float) -> FloatArray:
    """Start, a via point off the straight line, and a goal inside the workspace (m)."""
    while True:  # a goal inside the workspace, away from the start
        radius = rng.uniform(0.35, 0.8) * length
        angle = math.pi / 2 + rng.uniform(-1.0, 1.0)
        goal = radius * np.array([math.cos(angle), math.sin(angle)])
        if np.linalg.norm(goal - start) > 0.2 * length:
            break
    mid = 0.5 * (start + goal)
    normal = np.array([-(goal - start)[1], (goal - start)[0]]) / np.linalg.norm(goal - start)
    via = mid + normal * rng.uniform(-0.15, 0.15) * length
    return np.array([start, via, goal])


def _random_obstacle(
    rng: np.random.Generator, kind: str, center: FloatArray, length: float
) -> dict[str, Any]:
    """A charged point, wall or box at ``center``, sized to the arm's ``length`` (m)."""
    if kind == "point":
        return {"position": center, "charge": 0.5, "radius": 0.05}
    if kind == "wall":
        half = 0.5 * rng.uniform(0.1, 0.3) * length
        phi = rng.uniform(0.0, math.pi)
        offset = half * np.array([math.cos(phi), math.sin(phi)])
        return {"start": center - offset, "end": center + offset, "density": 0.5, "radius": 0.02}
    size = rng.uniform(0.05, 0.15, 2) * length
    return {"center": center, "size": size, "density": 0.5, "radius": 0.02}


def _place_obstacles(
    rng: np.random.Generator, config: SceneConfig, samples: FloatArray, goal: FloatArray
) -> list[ObstacleSpec]:
    """Up to ``config.obstacles`` obstacles by rejection sampling, clear of ``samples``."""
    length = config.total_length
    lo = np.minimum(samples.min(0), goal) - 0.3 * length
    hi = np.maximum(samples.max(0), goal) + 0.3 * length
    lo[1] = max(lo[1], 0.0)
    specs: list[ObstacleSpec] = []
    for _ in range(50 * config.obstacles):
        if len(specs) == config.obstacles:
            break
        kind = str(rng.choice(config.kinds))
        params = _random_obstacle(rng, kind, rng.uniform(lo, hi), length)
        if _clear_of(kind, params, samples, config.margin):
            specs.append(ObstacleSpec(kind, params))
    return specs


def generate_scene(config: SceneConfig, seed: int) -> Scenario:
    """One random cluttered scene, fully determined by ``config`` and ``seed``.

    ``config.dim = 3``: :func:`generate_scene_3d`. Otherwise (planar) the arm (base at the
    origin, pointing up, a gentle random bend) moves its tip along a minimum-jerk path through
    a random via point to a random goal inside the workspace, then holds the goal. Obstacles
    (points, walls, boxes, all charged) are placed by rejection sampling at least
    ``config.margin`` from the initial arm, the path and the goal; the QP controller gets hard
    clearance rows for them (``d_s = 0.05``, ``d_i = 0.3`` m).

    Parameters
    ----------
    config
        What to draw from.
    seed
        Seed of :func:`numpy.random.default_rng`.
    """
    if config.dim == 3:
        return generate_scene_3d(config, seed)
    rng = np.random.default_rng(seed)
    n, length = config.links, config.total_length
    link = length / n
    theta = np.full(n, rng.uniform(-1.0, 1.0) / max(n - 1, 1))
    theta[0] = math.pi / 2 + rng.uniform(-0.3, 0.3)
    theta = np.clip(theta, -config.joint_limit + 0.05, config.joint_limit - 0.05)
    arm_points = Arm.planar(n, link).points(theta)
    waypoints = _random_path(rng, arm_points[-1], length)
    move = config.duration - config.hold
    times = np.array([0.0, 0.5 * move, move])
    samples = np.vstack(
        [_polyline_samples(arm_points, 0.02 * length), _polyline_samples(waypoints, 0.02 * length)]
    )
    specs = _place_obstacles(rng, config, samples, waypoints[-1])
    return Scenario(
        name=f"scene{seed}",
        description=f"random scene, seed {seed}, {n} links, {len(specs)} obstacles",
        dt=config.dt,
        duration=config.duration,
        arm=_arm_spec("planar", n, link, theta, config),
        task=TaskSpec("waypoints", waypoints, times),
        controller=ControllerSpec(d_safe=0.05, d_influence=0.3, xi=1.0),
        stiffness=1.0,
        link_charge=5.0 / n,
        obstacles=tuple(specs),
    )


def _arm_spec(
    kind: str, n: int, link: float, theta: FloatArray, config: SceneConfig, radius: float = 0.0
) -> ArmSpec:
    """A scene's arm: ``n`` links of ``link`` m starting at ``theta``, the config's limits."""
    return ArmSpec(
        kind=kind,
        links=n,
        link_length=link,
        lower=-config.joint_limit,
        upper=config.joint_limit,
        velocity=config.velocity,
        initial=theta,
        radius=radius,
    )


# ---------------------------------------------------------------------- 3-D scenes
def _curved_start(rng: np.random.Generator, n: int, joint_limit: float) -> FloatArray:
    """A gently curved snake configuration (rad): a random heading, then a bend in each plane.

    The yaw joints (even) and the pitch joints (odd) each share a total bend of 0.8-1.8 rad
    of random sign, with a little noise per joint: never straight (a straight snake is
    singular for its tip along its axis).
    """
    theta = np.empty(n)
    for first in (0, 1):
        count = len(theta[first::2])
        bend = rng.uniform(0.8, 1.8) * rng.choice([-1.0, 1.0])
        theta[first::2] = bend / count + rng.normal(0.0, 0.03, count)
    theta[0] = rng.uniform(-0.5, 0.5)  # heading (yaw) of the first link
    theta[1] = rng.uniform(-0.3, 0.3)  # and its elevation (pitch)
    return np.clip(theta, -joint_limit + 0.05, joint_limit - 0.05)


def _unit(rng: np.random.Generator) -> FloatArray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _random_path_3d(rng: np.random.Generator, start: FloatArray, length: float) -> FloatArray:
    """Start, a via point off the straight line, and a reachable goal ahead of the base (m).

    The goal is 0.45-0.85 of the snake's length from its base, or, one seed in four, at the
    edge of its reach (0.88-0.95 of the length, the snake nearly straight there).
    """
    edge = rng.uniform() < 0.25
    while True:
        radius = (rng.uniform(0.88, 0.95) if edge else rng.uniform(0.45, 0.85)) * length
        azimuth, elevation = rng.uniform(-1.0, 1.0), rng.uniform(-0.6, 0.6)
        goal = radius * np.array(
            [
                math.cos(elevation) * math.cos(azimuth),
                math.cos(elevation) * math.sin(azimuth),
                math.sin(elevation),
            ]
        )
        if np.linalg.norm(goal - start) > 0.2 * length:
            break
    along = (goal - start) / np.linalg.norm(goal - start)
    side = _unit(rng)
    side -= (side @ along) * along
    side /= np.linalg.norm(side)
    via = 0.5 * (start + goal) + side * rng.uniform(0.0, 0.15) * length
    reach = float(np.linalg.norm(via))
    if reach > 0.85 * length:  # keep the via point well inside the reach
        via *= 0.85 * length / reach
    return np.array([start, via, goal])


def _random_solid(
    rng: np.random.Generator, kind: str, center: FloatArray, length: float
) -> SolidSpec:
    """A box (random size and orientation) or a capsule (a beam) at ``center`` (m).

    Sized to the snake's ``length`` (m).
    """
    if kind == "box":
        size = rng.uniform(0.06, 0.25, 3) * length
        rpy = rng.uniform(-math.pi, math.pi, 3)
        return SolidSpec("box", {"center": center, "size": size, "rpy": rpy})
    half = 0.5 * rng.uniform(0.3, 0.8) * length
    axis = _unit(rng)
    radius = rng.uniform(0.015, 0.04) * length
    return SolidSpec(
        "capsule", {"start": center - half * axis, "end": center + half * axis, "radius": radius}
    )


def _solid(spec: SolidSpec) -> Solid:
    """The :mod:`hrqp.solids` object of a box or capsule spec (as :func:`hrqp.scenarios.build`)."""
    import pinocchio as pin

    p = spec.params
    if spec.type == "box":
        return Box(p["center"], p["size"], pin.rpy.rpyToMatrix(p["rpy"]))
    return Capsule(p["start"], p["end"], p["radius"])


def _place_solids(
    rng: np.random.Generator, config: SceneConfig, arm: FloatArray, path: FloatArray
) -> list[SolidSpec]:
    """Up to ``config.obstacles`` solids by rejection sampling, near the arm and the path.

    Each is centred a random 0.05-0.3 of the length from a random point of the initial arm
    (``arm``, its chain points) or of the target path (``path``, its waypoints), and kept only
    if it is more than ``config.margin`` from the arm (surfaces, exact) and more than
    ``config.margin + LINK_RADIUS_3D`` from every point of the path.
    """
    length = config.total_length
    arm_geometry = LinkGeometry(np.linalg.norm(np.diff(arm, axis=0), axis=1), LINK_RADIUS_3D)
    path_geometry = LinkGeometry(np.linalg.norm(np.diff(path, axis=0), axis=1), 0.0)
    anchors = (_polyline_samples(arm, 0.05 * length), _polyline_samples(path, 0.05 * length))
    specs: list[SolidSpec] = []
    for _ in range(100 * config.obstacles):
        if len(specs) == config.obstacles:
            break
        kind = str(rng.choice(config.kinds))
        near = anchors[int(rng.uniform() < 0.6)]
        anchor = near[rng.integers(len(near))]
        center = anchor + _unit(rng) * rng.uniform(0.05, 0.3) * length
        spec = _random_solid(rng, kind, center, length)
        solid = [_solid(spec)]
        if (
            min_solid_distance(arm, solid, arm_geometry) > config.margin
            and min_solid_distance(path, solid, path_geometry) > config.margin + LINK_RADIUS_3D
        ):
            specs.append(spec)
    return specs


def generate_scene_3d(config: SceneConfig, seed: int) -> Scenario:
    """One random 3-D scene of solids, fully determined by ``config`` and ``seed``.

    A snake of ``config.links`` links (alternating yaw/pitch joints, base at the origin,
    pointing along +x, links :data:`LINK_RADIUS_3D` thick) starts gently curved
    (:func:`_curved_start`) and moves its tip along a minimum-jerk path through a random via
    point to a reachable goal (one seed in four at the edge of the reach), then holds it.
    ``config.obstacles`` solids, boxes of random size and orientation and capsules (beams),
    are placed by rejection sampling near the arm and the path, clear of the initial arm and
    of the whole path by ``config.margin`` (exact coal distances). Their surface charges join
    the field; the QP gets hard clearance rows to them (``d_s`` = :data:`D_SAFE_3D`, ``d_i`` =
    :data:`D_INFLUENCE_3D`).

    Parameters
    ----------
    config
        What to draw from (``config.dim`` is not checked: this is the 3-D generator).
    seed
        Seed of :func:`numpy.random.default_rng`.
    """
    rng = np.random.default_rng(seed)
    n, length = config.links, config.total_length
    link = length / n
    theta = _curved_start(rng, n, config.joint_limit)
    snake = Arm.snake(n, link)
    arm_points = snake.points(snake.configuration(theta))
    waypoints = _random_path_3d(rng, arm_points[-1], length)
    move = config.duration - config.hold
    times = np.array([0.0, 0.5 * move, move])
    specs = _place_solids(rng, config, arm_points, waypoints)
    return Scenario(
        name=f"scene3d_{seed}",
        description=f"random 3-D scene, seed {seed}, {n}-link snake, {len(specs)} solids",
        dt=config.dt,
        duration=config.duration,
        arm=_arm_spec("snake", n, link, theta, config, LINK_RADIUS_3D),
        task=TaskSpec("waypoints", waypoints, times),
        controller=ControllerSpec(d_safe=D_SAFE_3D, d_influence=D_INFLUENCE_3D, xi=1.0),
        stiffness=0.5,
        electric_k=ELECTRIC_K_3D,
        link_charge=1.0,
        solids=tuple(specs),
    )


# ---------------------------------------------------------------------- episodes
def _installed_solvers() -> list[str]:
    import qpsolvers

    return sorted({"osqp", "clarabel", *qpsolvers.available_solvers})


def _parse_controller(name: str) -> tuple[str, str | None]:
    """``"qp:osqp"`` -> ``("qp", "osqp")``; a law name -> ``(law, None)``."""
    law, _, solver = name.partition(":")
    if law not in LAWS:
        raise ParameterError(f"controller must be one of {LAWS} or qp:SOLVER, got {name!r}")
    if law == "qp":
        solver = solver or "osqp"
        if solver not in _installed_solvers():
            raise SolverError(
                f"controller {name!r}: QP solver {solver!r} is not installed; available: "
                f"{', '.join(_installed_solvers())}"
            )
        return law, solver
    if solver:
        raise ParameterError(f"only qp takes a solver, got {name!r}")
    return law, None


@dataclass(frozen=True)
class EpisodeResult:
    """Outcome of one controller on one scene.

    Attributes
    ----------
    seed, controller
        What ran.
    obstacles
        Obstacles in the scene (solids in a 3-D scene).
    reached
        Whether the final tip error was below the config's ``reach_tolerance``.
    error
        The error that ended the episode (``"Type: message"``), else ``None``.
    metrics
        The run's :class:`~hrqp.metrics.RunMetrics` (``None`` after an error).
    seconds
        Wall time of the episode (s): with the metrics' tick times, all that differs between
        identical runs.
    """

    seed: int
    controller: str
    obstacles: int
    reached: bool
    error: str | None
    metrics: RunMetrics | None
    seconds: float

    @property
    def collision(self) -> bool:
        """Whether a link touched or entered an obstacle."""
        return self.metrics is not None and self.metrics.collided

    @property
    def violation(self) -> bool:
        """Whether a joint went past a position or speed limit."""
        return self.metrics is not None and self.metrics.limit_violations > 0

    @property
    def success(self) -> bool:
        """Reached, no collision, no limit violation, no error."""
        return self.reached and not self.collision and not self.violation and self.error is None

    def outcome(self) -> tuple[Any, ...]:
        """Everything but the wall times (what must agree between backends)."""
        metrics = None if self.metrics is None else tuple(self.metrics.outcome().items())
        return (self.seed, self.controller, self.obstacles, self.reached, self.error, metrics)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (non-finite floats as strings)."""
        return {
            "seed": self.seed,
            "controller": self.controller,
            "obstacles": self.obstacles,
            "success": self.success,
            "reached": self.reached,
            "collision": self.collision,
            "violation": self.violation,
            "error": self.error,
            "metrics": None if self.metrics is None else self.metrics.to_dict(),
            "seconds": self.seconds,
        }


def run_episode(config: SceneConfig, seed: int, controller: str) -> EpisodeResult:
    """Generate scene ``seed`` and run ``controller`` on it; errors are outcomes, not raised."""
    from hrqp.runner import run_metrics

    law, solver = _parse_controller(controller)
    scene = generate_scene(config, seed).with_controller(law, solver)
    count = len(scene.obstacles) + len(scene.solids)
    start = time.perf_counter()
    try:
        metrics = run_metrics(scene)
    except Exception as exc:  # a contact, a solver error: the episode failed
        error = f"{type(exc).__name__}: {exc}"
        seconds = time.perf_counter() - start
        return EpisodeResult(seed, controller, count, False, error, None, seconds)
    reached = metrics.final_tracking_error < config.reach_tolerance
    seconds = time.perf_counter() - start
    return EpisodeResult(seed, controller, count, reached, None, metrics, seconds)


@contextlib.contextmanager
def single_thread_blas() -> Iterator[None]:
    """Hold BLAS/OpenMP to one thread: threadpoolctl when installed, and the environment.

    The environment variables reach processes started inside the block (and libraries loaded
    after it); threadpoolctl also limits the already loaded BLAS of this process.
    """
    saved = {k: os.environ.get(k) for k in _BLAS_VARS}
    os.environ.update(dict.fromkeys(_BLAS_VARS, "1"))
    try:
        try:
            from threadpoolctl import threadpool_limits
        except ImportError:
            yield
        else:
            with threadpool_limits(limits=1):
                yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def run_batch(config: SceneConfig, episodes: Sequence[tuple[int, str]]) -> list[EpisodeResult]:
    """Run a batch of ``(seed, controller)`` episodes (one task), BLAS on one thread."""
    with single_thread_blas():
        return [run_episode(config, seed, controller) for seed, controller in episodes]


def _warm() -> int:
    """Import the episode code in a worker (so timing excludes it)."""
    import hrqp.runner  # noqa: F401

    return os.getpid()


# ---------------------------------------------------------------------- statistics
def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (``(0, 1)`` when ``n = 0``).

    ``(p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)`` with ``z`` the normal quantile
    of ``(1 + confidence)/2``.
    """
    from scipy.stats import norm

    if n == 0:
        return 0.0, 1.0
    z = float(norm.ppf(0.5 + confidence / 2))
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def clopper_pearson_interval(
    successes: int, n: int, confidence: float = 0.95
) -> tuple[float, float]:
    """Exact (Clopper-Pearson) interval from beta quantiles (``(0, 1)`` when ``n = 0``)."""
    from scipy.stats import beta

    if n == 0:
        return 0.0, 1.0
    alpha = 1 - confidence
    lo = 0.0 if successes == 0 else float(beta.ppf(alpha / 2, successes, n - successes + 1))
    hi = 1.0 if successes == n else float(beta.ppf(1 - alpha / 2, successes + 1, n - successes))
    return lo, hi


# ---------------------------------------------------------------------- sweep
@dataclass(frozen=True)
class ControllerSummary:
    """Success statistics of one controller over the sweep's scenes."""

    controller: str
    episodes: int
    successes: int
    reached: int
    collisions: int
    violations: int
    errors: int
    wilson: tuple[float, float]
    clopper_pearson: tuple[float, float]

    @property
    def rate(self) -> float:
        """Success rate (NaN without episodes)."""
        return self.successes / self.episodes if self.episodes else math.nan


@dataclass
class SweepResult:
    """All episodes of a sweep, in (seed, controller) order, and how they ran."""

    config: SceneConfig
    seeds: list[int]
    controllers: list[str]
    episodes: list[EpisodeResult]
    backend: str
    seconds: float
    batch_size: int
    workers: int
    summaries: list[ControllerSummary] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.summaries:
            self.summaries = [self._summary(c) for c in self.controllers]

    def _summary(self, controller: str) -> ControllerSummary:
        eps = [e for e in self.episodes if e.controller == controller]
        k, n = sum(e.success for e in eps), len(eps)
        return ControllerSummary(
            controller,
            n,
            k,
            sum(e.reached for e in eps),
            sum(e.collision for e in eps),
            sum(e.violation for e in eps),
            sum(e.error is not None for e in eps),
            wilson_interval(k, n),
            clopper_pearson_interval(k, n),
        )

    @property
    def n_episodes(self) -> int:
        """Number of episodes."""
        return len(self.episodes)

    @property
    def throughput(self) -> float:
        """Episodes per second of wall time."""
        return self.n_episodes / self.seconds if self.seconds > 0 else math.inf

    def table(self) -> str:
        """Markdown table of the success rates with 95 % intervals."""
        head = (
            "| controller | episodes | success | rate | 95 % CI (Wilson) | 95 % CI (exact) "
            "| reached | collisions | limit violations | errors |\n"
            "|---|---:|---:|---:|---|---|---:|---:|---:|---:|"
        )
        rows = [
            f"| {s.controller} | {s.episodes} | {s.successes} | {s.rate:.2f} "
            f"| [{s.wilson[0]:.2f}, {s.wilson[1]:.2f}] "
            f"| [{s.clopper_pearson[0]:.2f}, {s.clopper_pearson[1]:.2f}] | {s.reached} "
            f"| {s.collisions} | {s.violations} | {s.errors} |"
            for s in self.summaries
        ]
        return "\n".join([head, *rows])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "config": asdict(self.config),
            "backend": self.backend,
            "workers": self.workers,
            "batch_size": self.batch_size,
            "seconds": self.seconds,
            "episodes_per_second": self.throughput,
            "summaries": [asdict(s) | {"rate": s.rate} for s in self.summaries],
            "episodes": [e.to_dict() for e in self.episodes],
        }  # fmt: skip


def _batches(items: Sequence[tuple[int, str]], size: int) -> list[list[tuple[int, str]]]:
    return [list(items[i : i + size]) for i in range(0, len(items), size)]


def _run_local(
    config: SceneConfig, batches: list[list[tuple[int, str]]], workers: int
) -> tuple[list[EpisodeResult], float]:
    import multiprocessing as mp

    if workers == 0:
        start = time.perf_counter()
        out = [e for b in batches for e in run_batch(config, b)]
        return out, time.perf_counter() - start
    with (
        single_thread_blas(),  # inherited by the spawned workers before they import numpy
        ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool,
    ):
        list(pool.map(_warm_sleep, range(workers)))
        start = time.perf_counter()
        results = list(pool.map(run_batch, [config] * len(batches), batches))
        seconds = time.perf_counter() - start
    return [e for batch in results for e in batch], seconds


def _warm_sleep(_: int) -> int:
    # Long enough that every worker takes one: all of them start and import before timing.
    time.sleep(0.5)
    return _warm()


def _run_dask(
    config: SceneConfig,
    batches: list[list[tuple[int, str]]],
    client: Any,
) -> tuple[list[EpisodeResult], float]:
    client.run(_warm)
    start = time.perf_counter()
    futures = client.map(run_batch, [config] * len(batches), batches, pure=False)
    results = client.gather(futures)
    seconds = time.perf_counter() - start
    return [e for batch in results for e in batch], seconds


class _Ran(NamedTuple):
    """The episodes of a sweep and where they ran."""

    results: list[EpisodeResult]
    seconds: float
    backend: str
    workers: int


def _run_on_dask(
    config: SceneConfig,
    batches: list[list[tuple[int, str]]],
    client: Any,
    scheduler: str | None,
    n_workers: int,
    processes: bool,
) -> _Ran:
    """The batches on a Dask client, a scheduler's cluster or a LocalCluster started here."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:
        raise ParameterError(
            "the Dask backend needs the 'dask' extra: pip install 'hrqp[dask]'"
        ) from exc
    if client is not None:
        results, seconds = _run_dask(config, batches, client)
        workers = len(client.scheduler_info()["workers"])
        return _Ran(results, seconds, f"dask client {client.scheduler.address}", workers)
    if scheduler is not None:
        with Client(scheduler) as own:
            workers = len(own.scheduler_info()["workers"])
            results, seconds = _run_dask(config, batches, own)
        return _Ran(results, seconds, f"dask {scheduler}", workers)
    n_workers = max(1, n_workers)
    with (
        single_thread_blas(),
        LocalCluster(
            n_workers=n_workers, threads_per_worker=1, processes=processes, dashboard_address=None
        ) as cluster,
        Client(cluster) as own,
    ):
        results, seconds = _run_dask(config, batches, own)
    return _Ran(results, seconds, f"dask LocalCluster ({n_workers} workers)", n_workers)


def run_sweep(
    config: SceneConfig,
    seeds: Iterable[int],
    controllers: Sequence[str],
    *,
    workers: int | None = None,
    batch_size: int = 4,
    scheduler: str | None = None,
    dask_local: bool = False,
    client: Any = None,
    processes: bool = True,
) -> SweepResult:
    """Run every controller on every seed's scene.

    Parameters
    ----------
    config
        Scene generator settings.
    seeds
        One scene per seed.
    controllers
        ``"gradient_projection"``, ``"pseudo_inverse"``, ``"impedance"`` or ``"qp:SOLVER"``.
    workers
        Local processes (default: CPU count; 0: this process), or the LocalCluster's workers.
    batch_size
        Episodes per task.
    scheduler
        Address of an existing Dask scheduler (``tcp://HOST:PORT``).
    dask_local
        Start a Dask LocalCluster of ``workers`` single-threaded workers for this sweep.
    client
        An existing ``distributed.Client`` to use instead.
    processes
        LocalCluster workers as processes (``True``) or threads of this process.

    Returns
    -------
    SweepResult
        Episodes sorted by (seed, controller), per-controller summaries, wall time (timing
        starts once the workers are up and have imported hrqp).
    """
    seeds = [int(s) for s in seeds]
    controllers = list(controllers)
    for name in controllers:
        _parse_controller(name)
    if batch_size < 1:
        raise ParameterError("batch_size must be >= 1")
    episodes = [(s, c) for s in seeds for c in controllers]
    batches = _batches(episodes, batch_size)
    n_workers = (os.cpu_count() or 1) if workers is None else int(workers)
    if client is not None or scheduler is not None or dask_local:
        ran = _run_on_dask(config, batches, client, scheduler, n_workers, processes)
    else:
        results, seconds = _run_local(config, batches, n_workers)
        backend = "this process" if n_workers == 0 else f"local processes ({n_workers})"
        ran = _Ran(results, seconds, backend, n_workers)
    results, seconds, backend, n_workers = ran
    order = {key: i for i, key in enumerate(episodes)}
    results.sort(key=lambda e: order[(e.seed, e.controller)])
    return SweepResult(config, seeds, controllers, results, backend, seconds, batch_size, n_workers)


def write_sweep(result: SweepResult, out: str | Path) -> list[Path]:
    """Write ``sweep.json`` (every episode) and ``sweep.md`` (the table) into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    js, md = out / "sweep.json", out / "sweep.md"
    js.write_text(json.dumps(result.to_dict(), indent=2) + "\n")
    md.write_text(
        "\n".join(
            [
                "# Sweep" if result.config.dim == 2 else "# Sweep: 3-D scenes",
                "",
                f"Scenes: {len(result.seeds)} (seeds {result.seeds[0]}..{result.seeds[-1]}), "
                f"config: {asdict(result.config)}",
                "",
                result.table(),
                "",
                f"{result.n_episodes} episodes in {result.seconds:.2f} s on {result.backend} "
                f"(batch size {result.batch_size}): {result.throughput:.2f} episodes/s",
                "",
                *_error_lines(result.episodes),
            ]
        )
    )
    return [js, md]


def _error_lines(episodes: Sequence[EpisodeResult]) -> list[str]:
    """The errors of the failed episodes, one line each (none: no lines)."""
    failed = [e for e in episodes if e.error is not None]
    if not failed:
        return []
    return ["Errors:", "", *(f"- seed {e.seed}, {e.controller}: {e.error}" for e in failed), ""]


def plot_sweep(result: SweepResult, path: str | Path) -> Path:
    """Save a figure of the sweep's success rates (95 % Wilson intervals) and failures.

    The failures per controller: not reached, collisions, limit violations, errors. Returns the
    path (matplotlib is imported here only, without pyplot).
    """
    from matplotlib.figure import Figure

    names = [s.controller for s in result.summaries]
    x = np.arange(len(names))
    rates = np.array([s.rate for s in result.summaries])
    low = rates - np.array([s.wilson[0] for s in result.summaries])
    high = np.array([s.wilson[1] for s in result.summaries]) - rates
    fig = Figure(figsize=(10.0, 3.8))
    ax, bx = fig.subplots(1, 2)
    ax.bar(x, rates, color="tab:blue", alpha=0.8)
    ax.errorbar(x, rates, yerr=[low, high], fmt="none", ecolor="black", capsize=4)
    for i, s in enumerate(result.summaries):
        ax.text(i, 0.02, f"{s.successes}/{s.episodes}", ha="center", color="white", fontsize=8)
    ax.set(ylim=(0.0, 1.05), ylabel="success rate", title="success (95 % Wilson interval)")
    kinds = {
        "not reached": [s.episodes - s.reached for s in result.summaries],
        "collisions": [s.collisions for s in result.summaries],
        "limit violations": [s.violations for s in result.summaries],
        "errors": [s.errors for s in result.summaries],
    }
    width = 0.8 / len(kinds)
    for k, (label, counts) in enumerate(kinds.items()):
        bx.bar(x + (k - 1.5) * width, counts, width, label=label)
    bx.set(ylabel="episodes", title="failures (an episode may count in several)")
    bx.legend(fontsize=7)
    for axis in (ax, bx):
        axis.set_xticks(x, names, rotation=15, fontsize=8)
    fig.suptitle(
        f"{len(result.seeds)} scenes, {result.config.links} links, "
        f"{result.config.obstacles} obstacles, dim {result.config.dim}",
        fontsize=10,
    )
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    return path
