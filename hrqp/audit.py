"""Closed-loop safety audit: seeded random scenes, every guarantee checked tick by tick.

:func:`random_scene` draws a scene from a seed: a planar arm or a spatial snake, point and line
obstacles near its links, static or moving at a bounded constant speed, a reachable, an
unreachable or a moving target, with or without an acceleration limit. :func:`audit` runs the
QP controller on it in closed loop (explicit Euler, ``q <- q (+) dt qdot``) and counts, against
an independent oracle (:mod:`hrqp.coulomb`'s closed-form distances, not the controller's own
kernels), what the controller promises never to do:

* a NaN or inf command;
* a joint past its position or speed limit (by more than ``1e-9``);
* a tick after which the arm's clearance (its smallest link/obstacle surface distance) is
  below ``min(before, d_s) - 1e-6``: one that loses ``d_s``, or, already below it, loses more;
  and of those the *unflagged* ones, after which the controller's status claimed the clearance
  (not ``CLEARANCE_RELAXED`` or ``SAFE_STOP``, and a predicted ``step_clearance`` that keeps
  it).

The audit sits on top of the core (it builds controllers and scenes); nothing imports it.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from hrqp.arm import Arm
from hrqp.coulomb import point_segment_distances, segment_segment_distances
from hrqp.electric import ElectricPotential
from hrqp.errors import HrqpError
from hrqp.obstacles import LineCharge, ObstacleSet, PointCharge
from hrqp.potentials import Potential, StiffnessPotential
from hrqp.qp import (
    AccelerationLimit,
    ClearanceLimit,
    PositionLimit,
    QPBackend,
    QPController,
    QPStatusCode,
    VelocityLimit,
)
from hrqp.qp.clearance import GUARANTEE_TOL
from hrqp.simulation import Sample, rollout

FloatArray = NDArray[np.float64]

__all__ = ["AuditResult", "AuditScene", "audit", "random_scene"]

Target = Literal["reachable", "unreachable", "moving"]


@dataclass(frozen=True)
class AuditScene:
    """One seeded scene of the audit.

    Attributes
    ----------
    name
        ``"scene<seed>"``.
    arm, q0
        The arm and its start.
    obstacles
        Built fresh for each :func:`audit` (a set belongs to one controller's limits).
    velocities
        ``(len(obstacles), d)`` constant velocities (m/s; zero rows for static obstacles).
    given_velocity
        Whether the controller is told the velocities (else it estimates them).
    target
        What the tip follows, and ``goal``/``centre`` for it (m).
    acceleration
        Joint acceleration limit (rad/s^2) or ``None``.
    dt, ticks
        Tick (s) and number of ticks.
    """

    name: str
    arm: Arm
    q0: FloatArray
    points: FloatArray
    segments: FloatArray
    velocities: FloatArray
    given_velocity: bool
    target: Target
    goal: FloatArray
    acceleration: float | None
    dt: float = 0.01
    ticks: int = 80

    @property
    def moving(self) -> bool:
        """Whether any obstacle moves."""
        return bool(np.any(self.velocities != 0.0))

    def build_obstacles(self) -> ObstacleSet:
        """A fresh set of the scene's obstacles at their start (radius 2 cm, charge 0.5)."""
        items: list[PointCharge | LineCharge] = []
        for i, p in enumerate(self.points):
            v = self.velocities[i] if self.given_velocity else None
            items.append(PointCharge(p, 0.5, radius=0.02, velocity=v))
        for j, (a, b) in enumerate(self.segments):
            v = self.velocities[len(self.points) + j] if self.given_velocity else None
            items.append(LineCharge(a, b, 0.5, radius=0.02, velocity=v))
        return ObstacleSet(items)

    def reference_at(self, t: float) -> FloatArray:
        """The tip target at time ``t`` (s)."""
        if self.target != "moving":
            return self.goal
        x = self.goal.copy()
        x[0] += 0.4 * (math.cos(t) - 1.0)
        x[1] += 0.4 * math.sin(t)
        return x


def _clear_of(arm: Arm, q: FloatArray, points: FloatArray, segments: FloatArray) -> float:
    """Smallest centre-line distance of the obstacles from the arm at ``q`` (m)."""
    pts = arm.points(q)
    low = math.inf
    if len(points):
        low = point_segment_distances(pts[:-1], pts[1:], points).distance.min()
    if len(segments):
        d = segment_segment_distances(pts[:-1], pts[1:], segments[:, 0], segments[:, 1])
        low = min(low, d.distance.min())
    return float(low)


def _obstacles_near(rng, arm, q, count) -> tuple[FloatArray, FloatArray]:
    """Points and segments 12 to 40 cm (centre line) from random links, never nearer."""
    pts_chain = arm.points(q)
    d = arm.task_dim
    points, segments = [], []
    for _ in range(50 * count):
        if len(points) + len(segments) == count:
            break
        k = int(rng.integers(1, arm.n_links))
        base = pts_chain[k] + rng.random() * (pts_chain[k + 1] - pts_chain[k])
        direction = rng.normal(size=d)
        centre = base + direction / np.linalg.norm(direction) * rng.uniform(0.12, 0.4)
        if rng.random() < 0.6:
            candidate_p, candidate_s = np.array([centre]), np.zeros((0, 2, d))
        else:
            u = rng.normal(size=d)
            half = rng.uniform(0.05, 0.3) * u / np.linalg.norm(u)
            candidate_p, candidate_s = np.zeros((0, d)), np.array([[centre - half, centre + half]])
        if _clear_of(arm, q, candidate_p, candidate_s) > 0.11:
            points.extend(candidate_p)
            segments.extend(candidate_s)
    return np.array(points).reshape(-1, d), np.array(segments).reshape(-1, 2, d)


def random_scene(
    seed: int,
    *,
    spatial: bool | None = None,
    moving: bool | None = None,
    max_speed: float = 0.05,
    accelerated: bool | None = None,
    target: Target | None = None,
    ticks: int = 80,
) -> AuditScene:
    """A scene drawn from ``seed``; the keyword arguments pin what would otherwise be drawn.

    Planar arms have 10 to 30 links and spatial snakes 8 to 20, 4 m long, joint limits
    +-1.2 rad and 2 rad/s, starting in a gentle bend; 3 to 7 obstacles. A moving obstacle
    keeps a constant velocity of at most ``max_speed`` (m/s).
    """
    rng = np.random.default_rng(seed)
    spatial = bool(rng.random() < 0.35) if spatial is None else spatial
    n = int(rng.integers(8, 21) if spatial else rng.integers(10, 31))
    kind = Arm.snake if spatial else Arm.planar
    arm = kind(n, 4.0 / n, lower=-1.2, upper=1.2, velocity=2.0)
    q0 = arm.configuration(rng.uniform(-0.3, 0.3, n) * (3.0 / n))
    points, segments = _obstacles_near(rng, arm, q0, int(rng.integers(3, 8)))
    moving = bool(rng.random() < 0.5) if moving is None else moving
    count = len(points) + len(segments)
    velocities = np.zeros((count, arm.task_dim))
    if moving:
        directions = rng.normal(size=velocities.shape)
        speeds = rng.uniform(0.0, max_speed, count)
        velocities = (
            directions / np.linalg.norm(directions, axis=1, keepdims=True) * speeds[:, None]
        )
    target = target or str(rng.choice(["reachable", "unreachable", "moving"]))
    tip = arm.tip_position(q0)
    if target == "reachable":
        goal = tip + 0.6 * rng.normal(size=arm.task_dim)
    elif target == "unreachable":
        direction = rng.normal(size=arm.task_dim)
        goal = 6.0 * direction / np.linalg.norm(direction)
    else:
        goal = tip
    accelerated = bool(rng.random() < 0.3) if accelerated is None else accelerated
    return AuditScene(
        name=f"scene{seed}",
        arm=arm,
        q0=q0,
        points=points,
        segments=segments,
        velocities=velocities,
        given_velocity=bool(rng.random() < 0.5),
        target=target,
        goal=goal,
        acceleration=20.0 if accelerated else None,
        ticks=ticks,
    )


class ClutterScene(NamedTuple):
    """A long arm in clutter (:func:`clutter_scene`): what a worst-tick run controls."""

    arm: Arm
    q0: FloatArray
    obstacles: ObstacleSet
    potential: Potential
    limits: list

    def controller(self, solver: str | QPBackend = "osqp", **options: object) -> QPController:
        """A QP controller of the scene (``options`` go to :class:`QPController`)."""
        return QPController(self.arm, self.potential, solver, self.limits, **options)


def clutter_scene(kind: str, n: int, seed: int) -> ClutterScene:
    """A 10 m planar arm or snake of ``n`` links, in a gentle bend, among 12 obstacles.

    Point obstacles (radius 3 cm) and 30 cm line obstacles (radius 2 cm) are drawn near the
    outer four fifths of the arm, 15 cm or more from its centre line. The potential is the
    joint stiffness plus the field (link charge ``5 / n``, ``k = 0.05``); the limits are the
    speed and position limits (+-1 rad, 2 rad/s) and the clearance rows (``d_s = 0.05`` m,
    ``d_i = 0.3`` m).
    """
    rng = np.random.default_rng(seed)
    make = Arm.snake if kind == "snake" else Arm.planar
    arm = make(n, 10.0 / n, lower=-1.0, upper=1.0, velocity=2.0)
    q0 = arm.configuration(rng.uniform(-0.3, 0.3, n) * (4.0 / n))
    chain = arm.points(q0)
    found: list[PointCharge | LineCharge] = []
    while len(found) < 12:
        centre = chain[rng.integers(n // 5, n)] + 0.25 * rng.normal(size=arm.task_dim)
        candidate: PointCharge | LineCharge = PointCharge(centre, 0.5, radius=0.03)
        probes = centre[None]
        if len(found) % 3 == 2:
            u = rng.normal(size=arm.task_dim)
            u *= 0.15 / np.linalg.norm(u)
            candidate = LineCharge(centre - u, centre + u, 0.5, radius=0.02)
            probes = np.array([centre - u, centre, centre + u])
        if point_segment_distances(chain[:-1], chain[1:], probes).distance.min() > 0.15:
            found.append(candidate)
    obstacles = ObstacleSet(found)
    potential = StiffnessPotential(1.0, q0, arm) + ElectricPotential(
        arm, obstacles, link_charge=5.0 / n, k=0.05
    )
    limits = [
        VelocityLimit(arm),
        PositionLimit(arm),
        ClearanceLimit(arm, obstacles, safety_distance=0.05, influence_distance=0.3),
    ]
    return ClutterScene(arm, q0, obstacles, potential, limits)


@dataclass(frozen=True)
class AuditResult:
    """What one closed-loop run of :func:`audit` found."""

    scene: str
    solver: str
    ticks: int
    nan_commands: int
    """Commands holding NaN or inf."""
    position_excess: float
    """Largest excess over a position limit (rad)."""
    speed_excess: float
    """Largest excess over a speed limit (rad/s)."""
    violations: int
    """Ticks that left the clearance below ``min(before, d_s) - 1e-6`` (m)."""
    unflagged: int
    """Of those, the ones after which the status claimed the clearance."""
    min_clearance: float
    """Smallest link/obstacle surface distance of the run (m)."""
    codes: dict[str, int] = field(default_factory=dict)
    """Status codes, tick by tick, counted."""
    error: str | None = None
    """An exception that ended the run (``None`` if it ran to the end)."""


def scene_controller(
    scene: AuditScene,
    obstacles: ObstacleSet,
    solver: str | QPBackend = "osqp",
    *,
    safety_distance: float = 0.05,
    influence_distance: float = 0.3,
    fallback: str | QPBackend | None = "clarabel",
) -> QPController:
    """The audited controller for ``scene``.

    Stiffness plus field in the null space; speed, position and clearance limits (gain 1); the
    scene's acceleration limit if it has one.
    """
    arm = scene.arm
    potential = StiffnessPotential(1.0, scene.q0, arm) + ElectricPotential(
        arm, obstacles, link_charge=4.0 / arm.n_links, k=0.05
    )
    clearance = ClearanceLimit(
        arm,
        obstacles,
        safety_distance=safety_distance,
        influence_distance=influence_distance,
        gain=1.0,
    )
    limits = [VelocityLimit(arm), PositionLimit(arm), clearance]
    if scene.acceleration is not None:
        limits.append(AccelerationLimit(arm, scene.acceleration))
    return QPController(arm, potential, solver, limits, fallback=fallback)


def audit(
    scene: AuditScene,
    solver: str = "osqp",
    *,
    safety_distance: float = 0.05,
    influence_distance: float = 0.3,
) -> AuditResult:
    """Run the QP controller on ``scene`` in closed loop and count what it must never do."""
    arm = scene.arm
    obstacles = scene.build_obstacles()
    controller = scene_controller(
        scene,
        obstacles,
        solver,
        safety_distance=safety_distance,
        influence_distance=influence_distance,
    )
    watch = _Watch(scene, obstacles, safety_distance)
    error = None
    try:
        run = rollout(
            controller,
            scene.q0,
            lambda t: (scene.reference_at(t), None),
            scene.dt,
            scene.ticks,
            before_tick=lambda t: _move(obstacles, scene.velocities, scene.dt, t),
            recorders=[watch],
        )
        theta = np.array([arm.joint_coordinates(q) for q in run.q])
        lower, upper = arm.position_lower, arm.position_upper
        position = float(np.maximum(theta - upper, lower - theta).max(initial=0.0))
        speed = float((np.abs(run.qdot) - arm.velocity_limit).max(initial=0.0))
    except HrqpError as exc:
        error = f"{type(exc).__name__}: {exc}"
        position = speed = math.nan
    return AuditResult(
        scene=scene.name,
        solver=solver,
        ticks=scene.ticks,
        nan_commands=watch.nan,
        position_excess=max(position, 0.0) if not math.isnan(position) else position,
        speed_excess=max(speed, 0.0) if not math.isnan(speed) else speed,
        violations=watch.violations,
        unflagged=watch.unflagged,
        min_clearance=watch.low,
        codes=dict(watch.codes),
        error=error,
    )


def _move(obstacles: ObstacleSet, velocities: FloatArray, dt: float, t: float) -> None:
    """Each obstacle one tick along its constant velocity (from the second sample on)."""
    if t <= 0.0:
        return
    for obstacle, v in zip(obstacles, velocities, strict=True):
        if isinstance(obstacle, PointCharge):
            obstacle.position = obstacle.position + dt * v
        else:
            obstacle.start, obstacle.end = obstacle.start + dt * v, obstacle.end + dt * v


class _Watch:
    """The audit's recorder: each tick's command and the clearance it leads to (the oracle)."""

    def __init__(self, scene: AuditScene, obstacles: ObstacleSet, safety_distance: float) -> None:
        self.scene, self.obstacles, self.d_s = scene, obstacles, safety_distance
        zero = np.zeros_like(scene.velocities)
        self.clearance = clearance_after(scene.arm, scene.q0, obstacles, zero)
        self.low = math.inf
        self.codes: Counter[str] = Counter()
        self.violations = self.unflagged = self.nan = 0

    def record(self, sample: Sample) -> None:
        """Count the tick's NaN command, its status and whether it lost clearance."""
        if sample.qdot is None:
            return
        scene, status, qdot = self.scene, sample.status, sample.qdot
        self.codes[status.code.value] += 1
        self.nan += not np.isfinite(qdot).all()
        q_next = scene.arm.integrate(sample.q, scene.dt * qdot)
        before = self.clearance
        after = clearance_after(scene.arm, q_next, self.obstacles, scene.dt * scene.velocities)
        self.clearance, self.low = after, min(self.low, after)
        floor = min(before, self.d_s) - GUARANTEE_TOL
        if after < floor:
            self.violations += 1
            claimed = status.code not in (QPStatusCode.CLEARANCE_RELAXED, QPStatusCode.SAFE_STOP)
            self.unflagged += claimed and status.step_clearance >= floor


def clearance_after(
    arm: Arm, q_next: FloatArray, obstacles: ObstacleSet, step: FloatArray
) -> float:
    """The clearance a tick led to: the arm at ``q_next``, the obstacles moved by ``step``.

    The oracle: the closed forms of :mod:`hrqp.coulomb`, radii subtracted.
    """
    pts = arm.points(q_next)
    low = math.inf
    m = obstacles.n_points
    if m:
        d = point_segment_distances(pts[:-1], pts[1:], obstacles.points + step[:m]).distance
        low = float((d - obstacles.point_radii).min())
    if obstacles.n_segments:
        shift = step[m:]
        d = segment_segment_distances(
            pts[:-1], pts[1:], obstacles.seg_starts + shift, obstacles.seg_ends + shift
        ).distance
        low = min(low, float((d - obstacles.seg_radii).min()))
    return low
