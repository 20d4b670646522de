"""Constraints of the QP tick, each behind a small contract (as pink's ``compute_qp_inequalities``).

Two kinds, both in *velocity* form (rad/s for ``qdot``, metres and m/s for distances):

:class:`BoxLimit`
    ``compute_bounds(state, dt, qdot_prev) -> (lower, upper)``: a per-joint velocity interval.
    Position limits turn displacement per tick into velocity by dividing by ``dt``.
:class:`RowLimit`
    ``compute_qp_inequalities(state, dt) -> (G, h)`` with ``G qdot <= h``; always ``n_rows`` rows,
    inactive ones zero with ``h = +inf``, so the QP's sparsity pattern never changes.

:func:`combine_bounds` intersects the boxes in priority order (velocity, then position, then
acceleration) and, where an intersection would be empty, keeps the point of the higher-priority
interval nearest to the lower-priority one. The box is therefore never empty: a joint outside its
position limit is driven back at up to its speed limit instead of making the QP infeasible.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp import coulomb
from hrqp._validation import as_vector, positive
from hrqp.arm import Arm
from hrqp.electric import link_distances
from hrqp.errors import ParameterError, ShapeError
from hrqp.kinematics import ChainState
from hrqp.obstacles import LineCharge, ObstacleSet, PointCharge
from hrqp.qp.formulation import INFINITY

FloatArray = NDArray[np.float64]

__all__ = [
    "AccelerationLimit",
    "BoxLimit",
    "ClearanceLimit",
    "PositionLimit",
    "RowLimit",
    "VelocityLimit",
    "combine_bounds",
]


class BoxLimit(ABC):
    """A per-joint interval on ``qdot``; lower ``priority`` wins when intervals conflict."""

    priority: int = 10

    @abstractmethod
    def compute_bounds(
        self, state: ChainState, dt: float, qdot_prev: FloatArray | None
    ) -> tuple[FloatArray, FloatArray]:
        """``(nv,)`` lower and upper joint-velocity bounds (rad/s or m/s); ``+-inf`` if none.

        Parameters
        ----------
        state
            Chain state of this tick.
        dt
            Tick length (s): the command ``qdot`` is held for ``dt``.
        qdot_prev
            The previous tick's command, ``None`` on the first tick.
        """


class RowLimit(ABC):
    """``n_rows`` general linear inequalities ``G qdot <= h`` of fixed count."""

    n_rows: int

    @abstractmethod
    def compute_qp_inequalities(
        self, state: ChainState, dt: float
    ) -> tuple[FloatArray, FloatArray]:
        """``(n_rows, nv)`` matrix ``G`` and ``(n_rows,)`` vector ``h`` of ``G qdot <= h``."""


class VelocityLimit(BoxLimit):
    """``|qdot_i| <= v_max_i`` (hard: the highest priority).

    Parameters
    ----------
    arm
        The arm; its URDF speed limits are the default.
    limit
        Speed limits (rad/s, m/s): scalar or ``(nv,)``; ``inf`` for none.
    """

    priority = 0

    def __init__(self, arm: Arm, limit: float | ArrayLike | None = None) -> None:
        v = (
            arm.velocity_limit
            if limit is None
            else np.broadcast_to(np.asarray(limit, dtype=float), (arm.nv,)).copy()
        )
        if np.isnan(v).any() or (v <= 0).any():
            raise ParameterError("velocity limits must be > 0 (inf for none)")
        self.limit = v
        self._lower = -v
        # Both rows -v_max, both v_max, (2, nv): the bounds of clip_interval; and the same
        # within the QP's +-INFINITY, so that the result needs no clamping for the QP.
        self._clip_bounds = (np.stack([self._lower, self._lower]), np.stack([v, v]))
        lo, hi = np.maximum(self._lower, -INFINITY), np.minimum(v, INFINITY)
        self._qp_clip_bounds = (np.stack([lo, lo]), np.stack([hi, hi]))

    def compute_bounds(
        self, state: ChainState, dt: float, qdot_prev: FloatArray | None
    ) -> tuple[FloatArray, FloatArray]:
        """``(-v_max, v_max)``."""
        return self._lower, self.limit


class PositionLimit(BoxLimit):
    """``q_lo <= theta + dt qdot <= q_hi`` after one tick: ``qdot`` in ``gain (q_lim - theta)/dt``.

    Continuous joints (infinite limits) stay unbounded. Outside a limit the interval lies
    entirely on the side that leads back, and :func:`combine_bounds` clamps it to the speed limit.

    Parameters
    ----------
    arm
        The arm (its URDF position limits).
    gain
        Fraction in ``(0, 1]`` of the distance to a limit that one tick may cover (1: the joint
        may reach its limit in one tick; pink's ``configuration_limit_gain`` is 0.5).
    lower, upper
        Override the URDF limits (rad or m), ``(nv,)``.
    """

    priority = 1

    def __init__(
        self,
        arm: Arm,
        gain: float = 1.0,
        lower: ArrayLike | None = None,
        upper: ArrayLike | None = None,
    ) -> None:
        gain = positive(gain, "gain")
        if gain > 1.0:
            raise ParameterError(f"gain must be in (0, 1], got {gain}")
        self.gain = gain
        lo = arm.position_lower if lower is None else np.asarray(lower, dtype=float)
        hi = arm.position_upper if upper is None else np.asarray(upper, dtype=float)
        if lo.shape != (arm.nv,) or hi.shape != (arm.nv,):
            raise ShapeError(f"position limits must have shape ({arm.nv},)")
        if (lo > hi).any():
            raise ParameterError("position lower limit above upper limit")
        # Both limits in one (2, nv) array: one subtraction gives both sides of the interval.
        self.limits = np.stack([lo, hi])

    @property
    def lower(self) -> FloatArray:
        """``(nv,)`` lower position limits (a view of :attr:`limits`)."""
        return self.limits[0]

    @lower.setter
    def lower(self, value: ArrayLike) -> None:
        self.limits[0] = value

    @property
    def upper(self) -> FloatArray:
        """``(nv,)`` upper position limits (a view of :attr:`limits`)."""
        return self.limits[1]

    @upper.setter
    def upper(self, value: ArrayLike) -> None:
        self.limits[1] = value

    def compute_bounds(
        self, state: ChainState, dt: float, qdot_prev: FloatArray | None
    ) -> tuple[FloatArray, FloatArray]:
        """``gain (q_lo - theta)/dt`` and ``gain (q_hi - theta)/dt`` (rad/s)."""
        both = self.stacked_bounds(state, dt)
        return both[0], both[1]

    def stacked_bounds(self, state: ChainState, dt: float) -> FloatArray:
        """:meth:`compute_bounds` as one fresh ``(2, nv)`` array (lower, upper)."""
        both = np.subtract(self.limits, state.theta)
        both *= self.gain / dt
        return both


class AccelerationLimit(BoxLimit):
    """``|qdot - qdot_prev| <= a_max dt`` (the lowest priority: yields to position limits).

    Parameters
    ----------
    arm
        The arm.
    limit
        Acceleration limits (rad/s^2, m/s^2): scalar or ``(nv,)``.
    """

    priority = 2

    def __init__(self, arm: Arm, limit: float | ArrayLike) -> None:
        a = np.broadcast_to(np.asarray(limit, dtype=float), (arm.nv,)).copy()
        if np.isnan(a).any() or (a <= 0).any():
            raise ParameterError("acceleration limits must be > 0")
        self.limit = a
        self._inf = np.full(arm.nv, np.inf)

    def compute_bounds(
        self, state: ChainState, dt: float, qdot_prev: FloatArray | None
    ) -> tuple[FloatArray, FloatArray]:
        """``qdot_prev -+ a_max dt``; unbounded on the first tick."""
        if qdot_prev is None:
            return -self._inf, self._inf
        step = self.limit * dt
        return qdot_prev - step, qdot_prev + step


def combine_bounds(
    boxes: Iterable[tuple[FloatArray, FloatArray]],
) -> tuple[FloatArray, FloatArray]:
    """Intersect intervals given in priority order; never empty.

    Where the next interval misses the current one, the result is the current interval's end
    nearest to it (a point), so a higher-priority limit is never given up for a lower one.
    """
    it = iter(boxes)
    lower, upper = next(it)
    for lo, hi in it:
        new_lo = np.maximum(lower, lo)
        new_hi = np.minimum(upper, hi)
        empty = new_lo > new_hi
        if np.count_nonzero(empty):  # cheaper than .any() on short arrays
            # lo above the current interval: pin to its top; hi below it: pin to its bottom.
            pin = np.where(lo > upper, upper, lower)
            new_lo = np.where(empty, pin, new_lo)
            new_hi = np.where(empty, pin, new_hi)
        lower, upper = new_lo, new_hi
    return lower, upper


class ClearanceLimit(RowLimit):
    """Velocity damper on each close link/obstacle pair: ``d_dot >= -xi (d - d_s)/(d_i - d_s)``.

    ``d`` is the surface distance of link ``k`` (segment ``points[k] -> points[k + 1]``) from an
    obstacle (point or segment, minus the obstacle's and the link's radius). Pairs with
    ``d < d_i`` get one row ``-grad_q d . qdot <= xi (d - d_s)/(d_i - d_s)``; at most ``max_rows``
    of them, the closest first, the rest of the rows zero with ``h = +inf``.

    Parameters
    ----------
    arm
        The arm.
    obstacles
        The obstacles (an :class:`ObstacleSet` is read live each tick).
    safety_distance
        ``d_s`` (m): the distance never to go below.
    influence_distance
        ``d_i > d_s`` (m): pairs farther than this are not constrained.
    gain
        ``xi`` (m/s): the largest approach speed allowed at ``d_i``. Under explicit Euler
        integration with tick ``dt`` the gap ``d - d_s`` shrinks per tick by at most the factor
        ``1 - xi dt / (d_i - d_s)``, which needs ``xi dt < d_i - d_s`` (checked per tick).
    link_radius
        Half thickness of the links (m).
    max_rows
        Fixed number of rows ``K`` (default ``2 * (number of obstacles) + 4``, at most the number
        of pairs).

    Attributes
    ----------
    last_active
        Rows in use after the last call.
    last_min_distance
        Smallest link/obstacle surface distance at the last call (m; ``inf`` before the first).
    """

    def __init__(
        self,
        arm: Arm,
        obstacles: ObstacleSet | Iterable[PointCharge | LineCharge],
        *,
        safety_distance: float = 0.05,
        influence_distance: float = 0.3,
        gain: float = 1.0,
        link_radius: float = 0.0,
        max_rows: int | None = None,
    ) -> None:
        self.obstacles = ObstacleSet.of(obstacles)
        if self.obstacles.dim not in (None, arm.task_dim):
            raise ShapeError(
                f"obstacles are {self.obstacles.dim}-D, the arm's task space is {arm.task_dim}-D"
            )
        self.safety_distance = positive(safety_distance, "safety_distance", allow_zero=True)
        self.influence_distance = positive(influence_distance, "influence_distance")
        if self.influence_distance <= self.safety_distance:
            raise ParameterError("influence_distance must exceed safety_distance")
        self.gain = positive(gain, "gain")
        self.link_radius = positive(link_radius, "link_radius", allow_zero=True)
        self.nv = arm.nv
        n_obs = self.obstacles.n_points + self.obstacles.n_segments
        pairs = arm.n_links * n_obs
        default = 2 * n_obs + 4
        self.n_rows = int(min(pairs, default if max_rows is None else max_rows))
        if self.n_rows < 0:
            raise ParameterError("max_rows must be >= 0")
        self._G = np.zeros((self.n_rows, arm.nv))
        self._h = np.full(self.n_rows, np.inf)
        self.last_min_distance = np.inf
        self.last_active = 0
        # A planar chain of rigid links among point obstacles: the distances and the rows of
        # the close pairs in one pass (coulomb._planar_separations), without the
        # general LinkDistances bookkeeping.
        self._planar_points = bool(
            arm.is_planar
            and arm.revolute.all()
            and self.obstacles.n_points
            and not self.obstacles.n_segments
        )
        if self._planar_points:
            self._nonzero_lengths = bool((arm.link_lengths() > 0.0).all())  # rigid links
            self._work = coulomb.PlanarWork(arm.n_links, self.obstacles.n_points)

    def compute_qp_inequalities(
        self, state: ChainState, dt: float
    ) -> tuple[FloatArray, FloatArray]:
        """Rows of the closest pairs within ``d_i``; ``(n_rows, nv)`` and ``(n_rows,)``."""
        G, h = self._G, self._h
        d_s, d_i = self.safety_distance, self.influence_distance
        if self.gain * dt >= d_i - d_s:
            raise ParameterError(
                f"clearance gain * dt = {self.gain * dt:g} m must be below d_i - d_s = "
                f"{d_i - d_s:g} m, or the damper overshoots d_s between ticks"
            )
        used = self.last_active  # rows beyond it are still zero with h = inf
        if self.n_rows == 0:
            self.last_min_distance = np.inf
            return G, h
        obs = self.obstacles
        if self._planar_points:
            points = obs.points.view(np.complex128).ravel()
            dist, sep, _ = coulomb._planar_separations(
                state.origins,
                state.links,
                points,
                self._work,
                nonzero_lengths=self._nonzero_lengths,
            )
            dist -= (
                obs.point_radii if self.link_radius == 0.0 else obs.point_radii + self.link_radius
            )
        else:
            distances = link_distances(state, obs, self.link_radius)
            dist = distances.distance
        flat = dist.ravel()
        self.last_min_distance = float(np.minimum.reduce(flat))  # (no ndarray.min wrapper)
        close = np.less(flat, d_i).nonzero()[0]
        if close.size > self.n_rows:  # keep the closest K pairs
            close = close[np.argpartition(flat[close], self.n_rows - 1)[: self.n_rows]]
            # In pair order, so that a pair keeps its row (and its warm-started dual) from one
            # tick to the next as long as the set of pairs does not change.
            close.sort()
        k = close.size
        if used > k:  # rows this tick leaves unused: back to zero with h = inf
            G[k:used] = 0.0
            h[k:used] = np.inf
        # Rows 0..k-1 are rewritten below; should that raise, the next call still clears them.
        self.last_active = k
        if k == 0:
            return G, h
        link, obstacle = np.divmod(close, dist.shape[1])
        if self._planar_points:
            # G = -grad_q d: the attached-point rows of the obstacle points and the unit
            # separations (np.sign of a complex number is z / |z|, and 0 at 0), negated and
            # written straight into G.
            unit = np.sign(sep.ravel()[close])
            state.kernel.attached_rows(
                state, link, points[obstacle], unit.conj(), out=G[:k], negate=True
            )
        else:
            np.negative(distances.joint_gradient(state, link, obstacle), out=G[:k])
        np.multiply(flat[close] - d_s, self.gain / (d_i - d_s), out=h[:k])
        return G, h


def clip_interval(
    inner: FloatArray, lower: FloatArray, upper: FloatArray, out: FloatArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """:func:`combine_bounds` of ``[lower, upper]`` and the next interval ``inner`` ``(2, nv)``.

    ``lower`` and ``upper`` are ``(2, nv)`` as well (each row the same): a broadcast ufunc call
    costs twice a plain one.

    For an interval ``[c, d]`` with ``c <= d`` (every built-in box limit's), the pinned
    intersection with a higher-priority ``[a, b]`` is ``[clip(c, a, b), clip(d, a, b)]``: where
    they overlap that is ``[max(a, c), min(b, d)]``; ``c > b`` clips both ends to ``b`` and
    ``d < a`` both to ``a``, the pins of :func:`combine_bounds`. The result goes to ``out``
    (``(2, nv)``, default ``inner``, which is overwritten in any case); two ufunc calls instead
    of five.
    """
    np.maximum(inner, lower, out=inner)
    if out is None:
        out = inner
    np.minimum(inner, upper, out=out)
    return out[0], out[1]


def default_limits(arm: Arm) -> list[BoxLimit | RowLimit]:
    """Joint position and velocity limits from the arm's URDF."""
    return [VelocityLimit(arm), PositionLimit(arm)]


def split_limits(
    limits: Sequence[BoxLimit | RowLimit],
) -> tuple[list[BoxLimit], list[RowLimit]]:
    """Box limits sorted by priority, and row limits, from one list."""
    boxes = sorted((lim for lim in limits if isinstance(lim, BoxLimit)), key=lambda b: b.priority)
    rows = [lim for lim in limits if isinstance(lim, RowLimit)]
    other = [lim for lim in limits if not isinstance(lim, BoxLimit | RowLimit)]
    if other:
        raise ParameterError(f"not a limit: {other[0]!r}")
    return boxes, rows


def check_velocity(qdot: ArrayLike, nv: int) -> FloatArray:
    """A finite ``(nv,)`` velocity (for ``qdot_prev`` supplied by the caller)."""
    return as_vector(qdot, nv, "qdot_prev")
