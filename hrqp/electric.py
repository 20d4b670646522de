"""The electric potential between charged links and charged obstacles (paper section 3).

Links are uniform line charges between consecutive chain points; obstacles are point charges and
line charges of the same polarity (:mod:`hrqp.obstacles`). The Coulomb energy of every
link/obstacle pair comes in closed form from :mod:`hrqp.coulomb`; its gradient with respect to the
chain points is mapped to the joints by the arm's O(N) force mapping (eq. 16, generalised), so one
evaluation costs O(N M) for M obstacles with no Python loop over either.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp import coulomb
from hrqp._validation import per_joint, positive
from hrqp.arm import Arm
from hrqp.distance import min_link_distance, min_surface_distance
from hrqp.errors import ParameterError, ShapeError
from hrqp.kinematics import ChainState
from hrqp.obstacles import LineCharge, ObstacleSet, PointCharge
from hrqp.potentials import Potential

FloatArray = NDArray[np.float64]

__all__ = [
    "ClearanceReport",
    "ElectricPotential",
    "LinkDistances",
    "clearances",
    "link_distances",
    "min_clearance",
]

ZERO_LENGTH = 1e-12
"""Relative link length (of the longest) below which a link is a point and carries no charge."""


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


class LinkDistances:
    """Every link's distance to every obstacle's surface, with gradients.

    Columns are the point obstacles, then the line obstacles (``ObstacleSet`` order). Only
    ``distance`` is computed up front; the ``(n_links, M, d)`` arrays are built when read, and
    :meth:`joint_gradient` evaluates the gradients of the requested pairs only.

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

    __slots__ = ("_parts", "_starts", "distance", "n_points")

    def __init__(
        self,
        distance: FloatArray,
        parts: list[tuple[int, coulomb.Distances]],
        n_points: int,
        starts: FloatArray,
    ) -> None:
        self.distance = distance
        self._parts = parts  # (first column, raw distances) per obstacle kind
        self.n_points = n_points
        self._starts = starts

    def _stack(self, name: str) -> FloatArray:
        parts = self._parts
        if not parts:
            n, d = self._starts.shape
            return np.empty((n, 0, d))
        if len(parts) == 1:
            return getattr(parts[0][1], name)
        return np.concatenate([getattr(r, name) for _, r in parts], axis=1)

    @property
    def closest_on_link(self) -> FloatArray:
        """``(n_links, M, d)`` closest points on the links (m)."""
        return self._stack("closest_on_segment")

    @property
    def closest_on_obstacle(self) -> FloatArray:
        """``(n_links, M, d)`` closest points on the obstacles (m)."""
        return self._stack("closest_on_obstacle")

    @property
    def grad_start(self) -> FloatArray:
        """``(n_links, M, d)`` gradients with respect to each link's start point."""
        return self._stack("grad_start")

    @property
    def grad_end(self) -> FloatArray:
        """``(n_links, M, d)`` gradients with respect to each link's end point."""
        return self._stack("grad_end")

    def _per_pair(
        self, name: str, link: NDArray[np.intp], obstacle: NDArray[np.intp]
    ) -> tuple[FloatArray, FloatArray]:
        """Two ``(P, d)`` arrays of method ``name`` of the raw distances, pair by pair."""
        parts = self._parts
        if len(parts) == 1:
            return getattr(parts[0][1], name)(link, obstacle)
        p, d = link.shape[0], self._starts.shape[1]
        first_out, second_out = np.empty((p, d)), np.empty((p, d))
        split = self.n_points
        for first, part in parts:
            sel = obstacle >= split if first else obstacle < split
            if sel.any():
                first_out[sel], second_out[sel] = getattr(part, name)(
                    link[sel], obstacle[sel] - first
                )
        return first_out, second_out

    def pair_gradients(
        self, link: NDArray[np.intp], obstacle: NDArray[np.intp]
    ) -> tuple[FloatArray, FloatArray]:
        """``(P, d)`` gradients of the pairs' distances with respect to link start and end."""
        return self._per_pair("pair_gradients", link, obstacle)

    def pair_contacts(
        self, link: NDArray[np.intp], obstacle: NDArray[np.intp]
    ) -> tuple[FloatArray, FloatArray]:
        """``(P, d)`` closest points on the obstacles and unit separations (obstacle to link)."""
        return self._per_pair("pair_contacts", link, obstacle)

    def joint_gradient(
        self, state: ChainState, link: NDArray[np.intp], obstacle: NDArray[np.intp]
    ) -> FloatArray:
        """``(P, nv)`` joint-space gradients of the distances of pairs ``(link, obstacle)``.

        With rigid links (revolute joints), turning a link is turning the obstacle the other
        way, so a row is the Jacobian transpose of the obstacle's closest point, attached to the
        link, applied to the unit separation (:meth:`ChainState.attached_point_gradients`).
        Otherwise link ``k`` moves with chain points ``k`` and ``k + 1``:
        ``J_k^T g_start + J_{k+1}^T g_end`` (:meth:`ChainState.segment_gradients`). O(P N).
        """
        link = np.asarray(link, dtype=np.intp)
        obstacle = np.asarray(obstacle, dtype=np.intp)
        if state.rigid_links:
            return state.attached_point_gradients(link, *self.pair_contacts(link, obstacle))
        return state.segment_gradients(link, *self.pair_gradients(link, obstacle))


def _ps_raw(state: ChainState, obstacles: ObstacleSet) -> coulomb.Distances:
    """Link/point-obstacle distances of ``state``, computed once per state and obstacle layout."""
    return _memo(state, obstacles, "ps", lambda a, b: coulomb.ps_distances(a, b, obstacles.points))


def _ss_raw(state: ChainState, obstacles: ObstacleSet) -> coulomb.Distances:
    """Link/segment-obstacle distances of ``state``, computed once per state and layout."""
    return _memo(
        state,
        obstacles,
        "ss",
        lambda a, b: coulomb.ss_distances(a, b, obstacles.seg_starts, obstacles.seg_ends),
    )


def _memo(
    state: ChainState,
    obstacles: ObstacleSet,
    kind: str,
    compute: Callable[[FloatArray, FloatArray], coulomb.Distances],
) -> coulomb.Distances:
    if kind == "ps":
        layout = obstacles.points.tobytes()
    else:
        layout = obstacles.seg_starts.tobytes() + obstacles.seg_ends.tobytes()
    entry = state.memo.get((kind, id(obstacles)))
    # The obstacles may have moved in place since (the same state reused across a move).
    if entry is not None and entry[0] == layout:
        return entry[1]
    result = compute(state.points[:-1], state.points[1:])
    state.memo[kind, id(obstacles)] = (layout, result)
    return result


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
    starts = state.points[:-1]
    n_points, n_segments = obstacles.n_points, obstacles.n_segments
    if n_points and not n_segments:  # the common case: one kernel, nothing to stack
        raw = _ps_raw(state, obstacles)
        distance = raw.distance - obstacles.point_radii
        if link_radius:
            distance -= link_radius
        return LinkDistances(distance, [(0, raw)], n_points, starts)
    parts: list[tuple[int, coulomb.Distances]] = []
    radii = []
    if n_points:
        parts.append((0, _ps_raw(state, obstacles)))
        radii.append(obstacles.point_radii)
    if n_segments:
        parts.append((n_points, _ss_raw(state, obstacles)))
        radii.append(obstacles.seg_radii)
    if not parts:
        return LinkDistances(np.empty((starts.shape[0], 0)), parts, 0, starts)
    if len(parts) == 1:
        distance = parts[0][1].distance - radii[0]
    else:
        distance = np.concatenate([r.distance for _, r in parts], axis=1) - np.concatenate(radii)
    if link_radius:
        distance -= link_radius
    return LinkDistances(distance, parts, n_points, starts)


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


def min_clearance(state: ChainState, obstacles: ObstacleSet) -> float:
    """:func:`clearances`' minimum in one compiled pass, without the arrays (m; ``inf`` if none)."""
    n_obs = obstacles.n_points + obstacles.n_segments
    return min_surface_distance(state.points, obstacles.position_rows, obstacles.radii, n_obs, 0.0)


class _FieldKey(NamedTuple):
    """Everything one field evaluation depends on, as bytes (compared, never read back)."""

    points: bytes
    obstacle_positions: bytes
    """The point obstacles, then the segments' starts and ends (:attr:`ObstacleSet.positions`)."""
    obstacle_charges: bytes
    """The point charges, then the segments' (:attr:`ObstacleSet.charges`)."""
    link_charge: bytes
    k: float


class _RigidPlan(NamedTuple):
    """The fused point kernel's constants, and what they were built for."""

    constants: tuple[bytes, bytes, float]
    """Point charges, link charges and ``k`` the chain was built for."""
    chain: coulomb.RigidChain


class _Evaluation(NamedTuple):
    """The last field evaluation: its value and joint gradient."""

    key: _FieldKey
    value: float | None
    joint: FloatArray | None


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

    stiff = True  # -ln d near a point charge: the curvature is unbounded
    thread_safe = True  # an evaluation's scratch is its own; the kept one is replaced whole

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
        charge = per_joint(link_charge, arm.n_links, "link_charge")
        if not (charge >= 0).all():
            raise ParameterError("link_charge must be >= 0")
        self.link_charge = charge
        self.k = positive(k, "k")
        self._cache: _Evaluation | None = None
        # A link of zero length (consecutive joints sharing an origin, as on most 7-DoF arms) is
        # a point of the chain: it carries no line charge (the limit of one is a point charge,
        # which the links beside it already account for), so the kernels see only the others.
        lengths = arm.link_lengths()
        self.charged = np.flatnonzero(lengths > ZERO_LENGTH * max(1.0, float(lengths.max())))
        """Indices of the links that carry charge (those of nonzero length)."""
        n = arm.n_links
        every = self.charged.size == n
        self._ends = (slice(0, n), slice(1, n + 1)) if every else (self.charged, self.charged + 1)
        # Chains with revolute joints only have rigid links: the fused point-charge kernels
        # apply when every link has a charge.
        self._rigid = bool(arm.revolute.all()) and every
        self._lengths: FloatArray | None = lengths if self._rigid else None
        self._plan: _RigidPlan | None = None

    def _key(self, state: ChainState) -> _FieldKey:
        """Everything an evaluation depends on (obstacles move in place, so compare contents)."""
        obs = self.obstacles
        return _FieldKey(
            state.points.tobytes(),
            obs.positions.tobytes(),
            obs.charges.tobytes(),
            self.link_charge.tobytes(),
            self.k,
        )

    def _rigid_plan(self, key: _FieldKey) -> _RigidPlan | None:
        """The fused kernel's constants, or ``None``.

        The fused kernels (:func:`hrqp.coulomb.ps_rigid_planar`, ``ps_rigid_spatial``) need
        links of fixed, nonzero length: revolute joints only. Their constants are rebuilt only
        when the charges or the number of point obstacles change.
        """
        if not self._rigid:
            return None
        plan = self._plan
        constants = (key.obstacle_charges, key.link_charge, key.k)
        if plan is None or plan.constants != constants:
            chain = coulomb.RigidChain.build(
                self._lengths, self.link_charge, self.k, self.obstacles.point_charges
            )
            plan = self._plan = _RigidPlan(constants, chain)
        return plan

    def _evaluate(self, state: ChainState, energy: bool, gradient: bool) -> _Evaluation:
        """Energy and/or joint gradient at ``state``, cached per state.

        The control laws ask for the gradient and the value of the same state in one tick;
        the last evaluation is kept and reused while the chain points,
        the obstacles and the charges are unchanged, and only what it lacks is computed (a
        control tick asks for the gradient alone, which skips the energy's logarithms). The
        obstacles' state is checked first: an edit in place (``obstacle.position[0] = nan``)
        raises here, at its first use.
        """
        self.obstacles.check()
        key = self._key(state)
        cache = self._cache
        if cache is None or cache.key != key:
            cache = None
        else:
            energy = energy and cache.value is None
            gradient = gradient and cache.joint is None
            if not (energy or gradient):
                return cache
        value, joint = self._compute(state, key, energy, gradient)
        if cache is not None:
            value = value if energy else cache.value
            joint = joint if gradient else cache.joint
        self._cache = _Evaluation(key, value, joint)
        return self._cache

    def _compute(
        self, state: ChainState, key: _FieldKey, energy: bool, gradient: bool
    ) -> tuple[float | None, FloatArray | None]:
        """The energy and the joint gradient, each ``None`` unless asked for."""
        obs = self.obstacles
        value, joint, grad = 0.0, None, None  # grad: on the chain points
        if obs.n_points:
            value, joint, grad = self._point_part(state, key, energy, gradient)
        # uncharged lines (parked slots) add 0; count_nonzero is cheaper than .any() on short arrays
        if obs.n_segments and np.count_nonzero(obs.seg_charges):
            lines, g = self._segment_nodes(state, gradient, energy)
            value += lines
            if gradient:
                grad = g if grad is None else grad + g
        if gradient and grad is not None:
            torques = state.joint_torques(grad)
            joint = torques if joint is None else joint + torques
        elif gradient and joint is None:
            joint = np.zeros(self.nv)
        return (float(value) if energy else None), joint

    def _point_part(
        self, state: ChainState, key: _FieldKey, energy: bool, gradient: bool
    ) -> tuple[float, FloatArray | None, FloatArray | None]:
        """The point charges' energy, and their joint or chain-point gradient.

        The fused kernels (rigid chains) give the joint gradient directly; the general kernels
        (any chain, or a pair near contact, where the fused kernel raises ContactError) give
        the chain-point gradient.
        """
        obs = self.obstacles
        plan = self._rigid_plan(key)
        result = None
        if plan is not None and self.arm.is_planar:
            result = coulomb.ps_rigid_planar(
                state.points.view(np.complex128).ravel(),
                state.axes,
                obs.points.view(np.complex128).ravel(),
                plan.chain,
                gradient,
                energy,
            )
        elif plan is not None:
            result = coulomb.ps_rigid_spatial(
                np.ascontiguousarray(state.points.T),
                state.axes,
                state.origins,
                np.ascontiguousarray(obs.points.T),
                plan.chain,
                gradient,
                energy,
            )
        if result is None:
            value, grad = self._point_nodes(state, gradient)
            return value, None, grad
        return result.value, result.joint_gradient, None

    def _point_nodes(self, state: ChainState, gradient: bool) -> tuple:
        """The general point-charge kernel on the chain's nodes (any chain, exact contact test)."""
        obs = self.obstacles
        if not self.charged.size:
            return 0.0, np.zeros_like(state.points) if gradient else None
        return coulomb.ps_nodes(
            np.ascontiguousarray(state.points.T),
            *self._ends,
            obs.points,
            obs.point_charges,
            self.link_charge[self.charged],
            self.k,
            gradient,
        )

    def _segment_nodes(self, state: ChainState, gradient: bool, energy: bool = True) -> tuple:
        """Line obstacles: far pairs by Gauss-Legendre, the links of the others in closed form.

        :func:`hrqp.coulomb.far_field.ss_far_chain` takes every pair it can meet its proven
        error bound for; the links with a pair closer than that (about two link lengths) go to
        the closed-form kernel (:func:`hrqp.coulomb.ss_nodes`) against every obstacle.
        """
        obs = self.obstacles
        points = state.points
        grad = np.zeros_like(points)
        if not self.charged.size:
            return 0.0, grad if gradient else None
        starts, ends = obs.seg_starts, obs.seg_ends
        q1, q2 = self.link_charge[self.charged], np.ascontiguousarray(obs.seg_charges)
        near = np.empty(self.charged.size, dtype=bool)  # the links the far rule leaves out
        value = coulomb.ss_far_chain(
            points, self.charged, starts, ends, q1, q2, self.k, gradient, grad, near, energy
        )
        if np.count_nonzero(near):
            links = self.charged[near]
            s = links.size
            xt = np.ascontiguousarray(np.concatenate([points[links], points[links + 1]]).T)
            close, g = coulomb.ss_nodes(
                xt, slice(0, s), slice(s, 2 * s), starts, ends, q1[near], q2, self.k, gradient
            )
            value += close
            if gradient:
                grad[links] += g[:s]
                grad[links + 1] += g[s:]
        return value, grad if gradient else None

    def point_forces(self, state: ChainState) -> tuple[float, FloatArray]:
        """Energy (J) and its gradient with respect to the chain points ``(n + 1, task_dim)``.

        Computed with the general kernels (the control ticks need the joint gradient only).
        """
        obs = self.obstacles
        energy, grad = 0.0, np.zeros_like(state.points)
        if obs.n_points:
            value, g = self._point_nodes(state, True)
            energy += value
            grad += g
        if obs.n_segments:
            value, g = self._segment_nodes(state, True)
            energy += value
            grad += g
        return float(energy), grad

    def value(self, state: ChainState) -> float:
        """Coulomb energy (J)."""
        return self._evaluate(state, True, False).value

    def gradient(self, state: ChainState) -> FloatArray:
        """``(nv,)`` joint-space gradient: ``sum_k J_k^T dV/dp_k`` (eq. 16)."""
        return self._evaluate(state, False, True).joint.copy()

    def value_and_gradient(self, state: ChainState) -> tuple[float, FloatArray]:
        """Coulomb energy (J) and the ``(nv,)`` joint-space gradient in one evaluation."""
        cache = self._evaluate(state, True, True)
        return cache.value, cache.joint.copy()

    def singular_distance(self, state: ChainState) -> float:
        """Smallest distance from a charged link to an obstacle's charge (radii not subtracted)."""
        obs = self.obstacles
        n_obs = obs.n_points + obs.n_segments
        return min_link_distance(state.points, self.charged, obs.position_rows, n_obs)

    def clearances(self, state: ChainState) -> ClearanceReport:
        """Link-to-obstacle clearances at ``q`` (obstacle radii subtracted)."""
        return clearances(state, self.obstacles)

    def clearance(self, state: ChainState) -> float:
        """Smallest link-to-obstacle clearance at ``q`` (m)."""
        return min_clearance(state, self.obstacles)
