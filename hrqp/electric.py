"""The electric potential between charged links and charged obstacles (paper section 3).

Links are uniform line charges between consecutive chain points; obstacles are point charges and
line charges of the same polarity (:mod:`hrqp.obstacles`). The Coulomb energy of every
link/obstacle pair comes in closed form from :mod:`hrqp.coulomb`; its gradient with respect to the
chain points is mapped to the joints by the arm's O(N) force mapping (eq. 16, generalised), so one
evaluation costs O(N M) for M obstacles with no Python loop over either.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp import coulomb
from hrqp._validation import positive
from hrqp.arm import Arm
from hrqp.errors import ParameterError, ShapeError
from hrqp.kinematics import ChainState
from hrqp.obstacles import LineCharge, ObstacleSet, PointCharge
from hrqp.potentials import Potential

FloatArray = NDArray[np.float64]

__all__ = ["ClearanceReport", "ElectricPotential", "LinkDistances", "clearances", "link_distances"]


@dataclass(frozen=True)
class ClearanceReport:
    """Link-to-obstacle clearances at one configuration (obstacles' true size subtracted).

    Attributes
    ----------
    to_points
        ``(n_links, M_points)`` distance from each link to each point obstacle's surface (m).
    to_segments
        ``(n_links, M_segments)`` distance from each link to each line obstacle's surface (m).
    minimum
        Smallest of all (``inf`` without obstacles).
    """

    to_points: FloatArray
    to_segments: FloatArray

    @property
    def minimum(self) -> float:
        """Smallest clearance (m)."""
        values = [a.min() for a in (self.to_points, self.to_segments) if a.size]
        return float(min(values)) if values else float("inf")


@dataclass(frozen=True)
class LinkDistances:
    """Every link's distance to every obstacle's surface, with gradients.

    Columns are the point obstacles, then the line obstacles (``ObstacleSet`` order).

    Attributes
    ----------
    distance
        ``(n_links, M)`` surface distances (m): obstacle and link radii subtracted.
    closest_on_link, closest_on_obstacle
        ``(n_links, M, d)`` closest points (m).
    grad_start, grad_end
        ``(n_links, M, d)`` gradients of ``distance`` with respect to each link's start and end
        chain points.
    n_points
        Number of point-obstacle columns.
    """

    distance: FloatArray
    closest_on_link: FloatArray
    closest_on_obstacle: FloatArray
    grad_start: FloatArray
    grad_end: FloatArray
    n_points: int

    def joint_gradient(
        self, state: ChainState, link: NDArray[np.intp], obstacle: NDArray[np.intp]
    ) -> FloatArray:
        """``(P, nv)`` joint-space gradients of the distances of pairs ``(link, obstacle)``.

        Link ``k`` moves with chain points ``k`` and ``k + 1``: ``J_k^T g_start + J_{k+1}^T
        g_end``, O(P N).
        """
        return state.point_gradients(link, self.grad_start[link, obstacle]) + (
            state.point_gradients(link + 1, self.grad_end[link, obstacle])
        )


def link_distances(
    state: ChainState, obstacles: ObstacleSet, link_radius: float = 0.0
) -> LinkDistances:
    """Distances from every link to every obstacle's surface (closest points, gradients).

    Parameters
    ----------
    state
        Chain state (its ``points`` define the links).
    obstacles
        The scene.
    link_radius
        Half thickness of the links (m), subtracted like the obstacles' radii.
    """
    starts, ends = state.points[:-1], state.points[1:]
    parts = []
    if obstacles.n_points:
        parts.append((coulomb._ps_distances(starts, ends, obstacles.points), obstacles.point_radii))
    if obstacles.n_segments:
        parts.append(
            (
                coulomb._ss_distances(starts, ends, obstacles.seg_starts, obstacles.seg_ends),
                obstacles.seg_radii,
            )
        )
    n, d = starts.shape
    if not parts:
        empty = np.empty((n, 0, d))
        return LinkDistances(np.empty((n, 0)), empty, empty, empty, empty, 0)

    def stack(name: str) -> FloatArray:
        return np.concatenate([getattr(r, name) for r, _ in parts], axis=1)

    radii = np.concatenate([radius for _, radius in parts])
    return LinkDistances(
        distance=stack("distance") - radii[None, :] - link_radius,
        closest_on_link=stack("closest_on_segment"),
        closest_on_obstacle=stack("closest_on_obstacle"),
        grad_start=stack("grad_start"),
        grad_end=stack("grad_end"),
        n_points=obstacles.n_points,
    )


def clearances(state: ChainState, obstacles: ObstacleSet) -> ClearanceReport:
    """Distances from every link to every obstacle, minus the obstacles' radii.

    Parameters
    ----------
    state
        Chain state (its ``points`` define the links).
    obstacles
        The scene.
    """
    d = link_distances(state, obstacles).distance
    return ClearanceReport(d[:, : obstacles.n_points], d[:, obstacles.n_points :])


class ElectricPotential(Potential):
    """Coulomb energy of the charged links in the field of charged obstacles (eqs. 12-16).

    ``V_e = k sum_{links l} sum_{obstacles o} integral_l integral_o lambda_l lambda_o / r``, with
    the line integral only over the link for a point obstacle.

    Parameters
    ----------
    arm
        The arm; obstacles must have its task dimension (2-D for a planar arm).
    obstacles
        An :class:`~hrqp.obstacles.ObstacleSet` or a list of obstacles. Moving an obstacle, or
        calling ``obstacles.update(t)``, changes the field at the next evaluation.
    link_charge
        Total charge of each link (one value, or one per link); the density is
        ``link_charge / link length`` (eqs. 13-15).
    k
        Coulomb constant (eq. 12), > 0.

    Raises
    ------
    ContactError
        (at evaluation) a link touches a point charge, where the energy is infinite.
    """

    def __init__(
        self,
        arm: Arm,
        obstacles: ObstacleSet | list[PointCharge | LineCharge],
        link_charge: float | ArrayLike = 1.0,
        k: float = 1.0,
    ) -> None:
        self.arm = arm
        self.nv = arm.nv
        self.obstacles = ObstacleSet.of(obstacles)
        if self.obstacles.dim not in (None, arm.task_dim):
            raise ShapeError(
                f"obstacles are {self.obstacles.dim}-D but the arm's task space is {arm.task_dim}-D"
            )
        charge = np.broadcast_to(np.asarray(link_charge, dtype=float), (arm.n_links,)).copy()
        if not (np.isfinite(charge).all() and (charge >= 0).all()):
            raise ParameterError("link charges must be finite and >= 0")
        self.link_charge = charge
        self.k = positive(k, "k")
        self._cache: dict | None = None

    def _state(self, q: ArrayLike, state: ChainState | None) -> ChainState:
        return state if state is not None else self.arm.kinematics(q)

    def _key(self, state: ChainState) -> tuple:
        """Everything an evaluation depends on (obstacles move in place, so compare contents)."""
        obs = self.obstacles
        return (
            state.points.tobytes(),
            obs.points.tobytes(),
            obs.point_charges.tobytes(),
            obs.seg_starts.tobytes(),
            obs.seg_ends.tobytes(),
            obs.seg_charges.tobytes(),
            self.link_charge.tobytes(),
            self.k,
        )

    def _evaluate(self, state: ChainState, gradient: bool) -> dict:
        """Energy, chain-point gradient and shared work arrays at ``state``, cached per state.

        The control laws ask for the gradient, the value and the singular distance of the
        same state in one tick; the last evaluation is kept and reused while the chain points,
        the obstacles and the charges are unchanged.
        """
        key = self._key(state)
        cache = self._cache
        if (
            cache is not None
            and cache["key"] == key
            and (cache["grad"] is not None or not gradient)
        ):
            return cache
        obs = self.obstacles
        pts = state.points
        n = pts.shape[0]
        energy = 0.0
        grad = np.zeros_like(pts) if gradient else None
        work = None
        if obs.n_points:
            # the chain's links share their end points: the kernel works on the n + 1 nodes
            xt = np.ascontiguousarray(pts.T)
            value, g, work = coulomb._ps_nodes(
                xt,
                slice(0, n - 1),
                slice(1, n),
                obs.points,
                obs.point_charges,
                self.link_charge,
                self.k,
                gradient,
            )
            energy += value
            if gradient:
                grad += g
        if obs.n_segments:
            part = coulomb._ss_energy(
                pts[:-1],
                pts[1:],
                obs.seg_starts,
                obs.seg_ends,
                self.link_charge,
                obs.seg_charges,
                self.k,
                gradient,
            )
            energy += part.value
            if gradient:
                grad[:-1] += part.grad_start
                grad[1:] += part.grad_end
        self._cache = {
            "key": key,
            "value": float(energy),
            "grad": grad,
            "joint": state.joint_torques(grad) if gradient else None,
            "work": work,
        }
        return self._cache

    def point_forces(self, state: ChainState) -> tuple[float, FloatArray]:
        """Energy (J) and its gradient with respect to the chain points ``(n + 1, task_dim)``."""
        cache = self._evaluate(state, True)
        return cache["value"], cache["grad"].copy()

    def value(self, q: ArrayLike, state: ChainState | None = None) -> float:
        """Coulomb energy (J)."""
        return self._evaluate(self._state(q, state), False)["value"]

    def gradient(self, q: ArrayLike, state: ChainState | None = None) -> FloatArray:
        """``(nv,)`` joint-space gradient: ``sum_k J_k^T dV/dp_k`` (eq. 16)."""
        return self._evaluate(self._state(q, state), True)["joint"].copy()

    def value_and_gradient(
        self, q: ArrayLike, state: ChainState | None = None
    ) -> tuple[float, FloatArray]:
        """Coulomb energy (J) and the ``(nv,)`` joint-space gradient in one evaluation."""
        cache = self._evaluate(self._state(q, state), True)
        return cache["value"], cache["joint"].copy()

    def singular_distance(self, q: ArrayLike, state: ChainState | None = None) -> float:
        """Smallest distance from a link to an obstacle's charge (radii not subtracted), m."""
        state = self._state(q, state)
        obs, starts, ends = self.obstacles, state.points[:-1], state.points[1:]
        distance = float("inf")
        if obs.n_points:
            cache = self._cache
            if cache is not None and cache["work"] is not None and cache["key"] == self._key(state):
                # reuse the node-point vectors of this state's field evaluation
                d = coulomb._ps_min_distance(cache["work"], slice(0, starts.shape[0]))
            else:
                d = float(coulomb._ps_distances(starts, ends, obs.points).distance.min())
            distance = min(distance, d)
        if obs.n_segments:
            d = coulomb._ss_distances(starts, ends, obs.seg_starts, obs.seg_ends)
            distance = min(distance, float(d.distance.min()))
        return distance

    def clearances(self, q: ArrayLike, state: ChainState | None = None) -> ClearanceReport:
        """Link-to-obstacle clearances at ``q`` (obstacle radii subtracted)."""
        return clearances(self._state(q, state), self.obstacles)

    def clearance(self, q: ArrayLike, state: ChainState | None = None) -> float:
        """Smallest link-to-obstacle clearance at ``q`` (m)."""
        return self.clearances(q, state).minimum
