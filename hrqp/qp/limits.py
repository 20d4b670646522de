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
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp._numba import A2, F1, FLOAT, kernel
from hrqp._validation import per_joint, positive
from hrqp.arm import Arm
from hrqp.errors import ParameterError
from hrqp.kinematics import ChainState

FloatArray = NDArray[np.float64]

__all__ = [
    "AccelerationLimit",
    "BoxLimit",
    "PositionLimit",
    "RowLimit",
    "StepCheck",
    "VelocityLimit",
    "check_step_all",
    "combine_bounds",
]


class BoxLimit(ABC):
    """A per-joint interval on ``qdot``; lower ``priority`` wins when intervals conflict."""

    name: str = "box limit"
    """What the limit is called in a status (``"speed limit"``, ...)."""
    priority: int = 10
    limits_deceleration: bool = False
    """Whether the limit keeps the arm from stopping at once (its braking interval is not all
    of :meth:`compute_bounds`): a controller then checks that braking stays safe."""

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

    def write_bounds(
        self, state: ChainState, dt: float, qdot_prev: FloatArray | None, box: FloatArray
    ) -> None:
        """Narrow ``box`` to this limit's interval: what a controller calls for every box limit.

        ``box`` is ``(2, nv)`` (lower, upper): the interval of the limits of higher priority,
        called before this one. The result, written in place, is their :func:`combine_bounds`
        with :meth:`compute_bounds`: the intersection, pinned to the higher-priority interval's
        nearest end where the two miss. The default clips :meth:`compute_bounds` into ``box``,
        which is exactly that for an interval ``[c, d]`` with ``c <= d`` (every built-in
        limit's): against ``[a, b]``, ``[clip(c, a, b), clip(d, a, b)]`` is ``[max(a, c),
        min(b, d)]`` where they overlap, and pins both ends to ``b`` (``c > b``) or to ``a``
        (``d < a``) where they miss. Limits override it to skip temporaries.
        """
        lower, upper = self.compute_bounds(state, dt, qdot_prev)
        _clip_into(np.stack([lower, upper]), np.zeros(box.shape[1]), 1.0, box)

    def compute_brake_bounds(
        self, state: ChainState, dt: float, qdot_prev: FloatArray | None
    ) -> tuple[FloatArray, FloatArray]:
        """The interval of a safe stop (:class:`~hrqp.qp.QPController`'s ``SAFE_STOP``).

        By default the same as :meth:`compute_bounds`; a limit on how fast the command may
        change (:class:`AccelerationLimit`) narrows it to commands that slow every joint down.
        """
        return self.compute_bounds(state, dt, qdot_prev)


class StepCheck(NamedTuple):
    """What a row limit found on the true step of a command (:meth:`RowLimit.check_step`)."""

    safe: bool
    """Whether the step keeps the limit's guarantee."""
    corrected: bool
    """Whether the limit changed its rows (tightened or added): the caller should solve again."""
    min_distance: float
    """The limit's measure at the end of the step (a clearance in m; ``inf`` if none)."""
    violations: int
    """How many of the limit's constraints the step missed (before any correction)."""


class RowLimit(ABC):
    """``n_rows`` general linear inequalities ``G qdot <= h`` of fixed count.

    A row limit whose rows are a linearisation (a clearance) declares ``checks_steps = True``
    and implements :meth:`check_step`: the controller calls it with each solved command and
    solves again while it corrects its rows.
    """

    n_rows: int
    checks_steps: bool = False
    last_active: int = 0
    """Rows in use after the last call."""
    last_min_distance: float = float("inf")
    """The limit's measure at the last call (a clearance in m; ``inf`` if none)."""

    @abstractmethod
    def compute_qp_inequalities(
        self, state: ChainState, dt: float
    ) -> tuple[FloatArray, FloatArray]:
        """``(n_rows, nv)`` matrix ``G`` and ``(n_rows,)`` vector ``h`` of ``G qdot <= h``.

        The arrays belong to the limit and stay valid until its next call; :meth:`check_step`
        may tighten them in place.
        """

    def check_step(
        self, state: ChainState, after: FloatArray, qdot: FloatArray, dt: float
    ) -> StepCheck:
        """Check the command ``qdot`` on the chain points ``after`` it leads to.

        ``after`` is ``(nv + 1, task_dim)``, the points at ``q + dt qdot``; the limit may
        correct its rows (then :attr:`StepCheck.corrected`).
        """
        return StepCheck(True, False, float("inf"), 0)

    def check_path(self, states: list[ChainState], time: float) -> bool:
        """Whether the limit's guarantee holds along the path ``states``.

        ``time``: when (s from now) the scene is taken, for limits on moving things.
        """
        return True

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Forget what the limit carried from tick to tick."""


class VelocityLimit(BoxLimit):
    """``|qdot_i| <= v_max_i`` (hard: the highest priority).

    Parameters
    ----------
    arm
        The arm; its URDF speed limits are the default.
    limit
        Speed limits (rad/s, m/s): scalar or ``(nv,)``; ``inf`` for none.
    """

    name = "speed limit"
    priority = 0

    def __init__(self, arm: Arm, limit: float | ArrayLike | None = None) -> None:
        v = (
            arm.velocity_limit
            if limit is None
            else per_joint(limit, arm.nv, "limit", allow_inf=True)
        )
        if (v <= 0).any():
            raise ParameterError("velocity limits must be > 0 (inf for none)")
        self.limit = v
        self._interval = np.stack([-v, v])
        self._zeros = np.zeros(arm.nv)

    def compute_bounds(
        self, state: ChainState, dt: float, qdot_prev: FloatArray | None
    ) -> tuple[FloatArray, FloatArray]:
        """``(-v_max, v_max)``."""
        return self._interval[0], self._interval[1]

    def write_bounds(
        self, state: ChainState, dt: float, qdot_prev: FloatArray | None, box: FloatArray
    ) -> None:
        """:meth:`BoxLimit.write_bounds` with the constant interval kept."""
        _clip_into(self._interval, self._zeros, 1.0, box)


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

    name = "position limit"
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
        lo = (
            arm.position_lower
            if lower is None
            else per_joint(lower, arm.nv, "lower", allow_inf=True)
        )
        hi = (
            arm.position_upper
            if upper is None
            else per_joint(upper, arm.nv, "upper", allow_inf=True)
        )
        if (lo > hi).any() or (lo == np.inf).any() or (hi == -np.inf).any():
            raise ParameterError("position limits need lower <= upper (lower < inf, upper > -inf)")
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
        both = self._interval(state, dt)
        return both[0], both[1]

    def write_bounds(
        self, state: ChainState, dt: float, qdot_prev: FloatArray | None, box: FloatArray
    ) -> None:
        """:meth:`BoxLimit.write_bounds`: ``gain (limits - theta) / dt`` clipped in one pass."""
        _clip_into(self.limits, state.theta, self.gain / dt, box)

    def _interval(self, state: ChainState, dt: float) -> FloatArray:
        both = np.subtract(self.limits, state.theta)
        both *= self.gain / dt
        return both


class AccelerationLimit(BoxLimit):
    """``|qdot - qdot_prev| <= a_max dt`` (the lowest priority: yields to position limits).

    A controller starts from rest (``qdot_prev = 0``) unless told the arm's velocity
    (:meth:`QPController.reset`).

    Parameters
    ----------
    arm
        The arm.
    limit
        Acceleration limits (rad/s^2, m/s^2): scalar or ``(nv,)``.
    """

    name = "acceleration limit"
    priority = 2
    limits_deceleration = True

    def __init__(self, arm: Arm, limit: float | ArrayLike) -> None:
        a = per_joint(limit, arm.nv, "limit", allow_inf=True)
        if (a <= 0).any():
            raise ParameterError("acceleration limits must be > 0 (inf for none)")
        self.limit = a

    def compute_bounds(
        self, state: ChainState, dt: float, qdot_prev: FloatArray | None
    ) -> tuple[FloatArray, FloatArray]:
        """``qdot_prev -+ a_max dt`` (from rest when ``qdot_prev`` is ``None``)."""
        if qdot_prev is None:
            qdot_prev = np.zeros_like(self.limit)
        step = self.limit * dt
        return qdot_prev - step, qdot_prev + step

    def compute_brake_bounds(
        self, state: ChainState, dt: float, qdot_prev: FloatArray | None
    ) -> tuple[FloatArray, FloatArray]:
        """Braking: each joint keeps its direction and slows by at most ``a_max dt``.

        ``[max(p - a dt, 0), p]`` for a joint moving at ``p > 0`` (mirrored for ``p < 0``,
        ``[0, 0]`` at rest): never faster, never reversed; its end nearest zero is the fastest
        allowed deceleration.
        """
        if qdot_prev is None:
            qdot_prev = np.zeros_like(self.limit)
        step = self.limit * dt
        lower = np.maximum(qdot_prev - step, np.minimum(qdot_prev, 0.0))
        upper = np.minimum(qdot_prev + step, np.maximum(qdot_prev, 0.0))
        return lower, upper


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


@kernel((A2, F1, FLOAT, A2))
def _clip_into(interval, offset, scale, box) -> None:
    """``box <- clip((interval - offset) scale, box[0], box[1])``, row by row, in one pass.

    ``interval`` and ``box`` are ``(2, nv)``; NaN propagates as through ``np.clip``.
    """
    for side in range(2):
        for j in range(box.shape[1]):
            v = (interval[side, j] - offset[j]) * scale
            box[side, j] = np.minimum(np.maximum(v, box[0, j]), box[1, j])


def check_step_all(
    limits: Sequence[RowLimit], state: ChainState, after: FloatArray, qdot: FloatArray, dt: float
) -> StepCheck:
    """Every checking row limit's :meth:`RowLimit.check_step` on one step, merged.

    Safe if all are, corrected if any is; the smallest measure, the violations summed.
    """
    if len(limits) == 1:
        return limits[0].check_step(state, after, qdot, dt)
    checks = [limit.check_step(state, after, qdot, dt) for limit in limits]
    return StepCheck(
        all(c.safe for c in checks),
        any(c.corrected for c in checks),
        min(c.min_distance for c in checks),
        sum(c.violations for c in checks),
    )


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
