"""Strict task priorities by recursive null-space projection (Siciliano and Slotine, 1991).

Levels ``1..L`` of tasks (within a level, the tasks' rows stacked and weighted); the potential
``V`` (stiffness plus field) in the null space of all of them (the paper's eq. 11 with many
tasks):

    qdot_0 = 0,   P_0 = I,
    qdot_k = qdot_(k-1) + (J_k P_(k-1))^+ (xdot_k - J_k qdot_(k-1)),
    P_k    = P_(k-1) - (J_k P_(k-1))^+ (J_k P_(k-1)),
    qdot   = qdot_L - alpha P_L grad V.

``P_k`` is never formed (an ``nv x nv`` matrix would make the tick O(nv^2)): it is kept as an
orthonormal basis ``Q`` of the rows it removes, ``P v = v - Q (Q^T v)``, grown by each level's
right singular vectors, so a tick costs O(nv m^2) for ``m`` task rows in all. Each level's
pseudo-inverse is damped adaptively, singular value by singular value (Nakamura and
Hanafusa's damping, per direction): ``sigma / (sigma^2 + lambda^2)`` with ``lambda^2 =
lambda_max^2 (1 - (sigma / epsilon)^2)`` for ``sigma < epsilon`` (in the null space of the
levels above), so only the weak directions near a singularity are damped and the others stay
exact. Directions with ``sigma <= rank_tol`` get no motion and are not added to ``Q``: a level
with more rows than the freedom left to it (a conflict, not a singularity) is met in least
squares, its other directions free for the levels below.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp._numba import F1, F2, FLOAT, I1, kernel
from hrqp._validation import all_finite, positive
from hrqp.arm import Arm
from hrqp.errors import NonFiniteError, ParameterError
from hrqp.kinematics import ChainState
from hrqp.potentials import Potential
from hrqp.pseudoinverse import gram_schmidt, thin_svd
from hrqp.tasks import Task, stack_levels

FloatArray = NDArray[np.float64]

__all__ = [
    "LevelReport",
    "LevelSplit",
    "PriorityProjection",
    "PriorityResult",
    "add_null_term",
    "prioritized_velocity",
    "split_level",
]


class LevelSplit(NamedTuple):
    """A level's weighted rows in the null space of the levels above, decomposed."""

    u: FloatArray
    sigma: FloatArray
    vt: FloatArray
    keep: NDArray[np.bool_]
    """The directions the level moves and passes down (``sigma > rank_tol``)."""
    damping: FloatArray
    """``lambda_i`` per direction (zero where ``sigma >= epsilon``)."""

    @property
    def sigma_min(self) -> float:
        """The smallest singular value (0 for a level with no rows)."""
        return float(self.sigma.min()) if self.sigma.size else 0.0

    @property
    def max_damping(self) -> float:
        """The largest ``lambda`` of a direction the level moves."""
        return float(self.damping[self.keep].max(initial=0.0))


def split_level(
    jac: FloatArray,
    basis: FloatArray,
    epsilon: float = 1e-2,
    max_damping: float = 1e-2,
    rank_tol: float = 1e-9,
) -> LevelSplit:
    """SVD of ``jac (I - basis basis^T)`` and each direction's adaptive damping."""
    projected = jac - (jac @ basis) @ basis.T if basis.shape[1] else jac
    if projected.shape[0] <= projected.shape[1]:
        u, sigma, vt = thin_svd(projected)
    else:
        u, sigma, vt = np.linalg.svd(projected, full_matrices=False)
    lam = max_damping * np.sqrt(np.clip(1.0 - (sigma / epsilon) ** 2, 0.0, 1.0))
    return LevelSplit(u, sigma, vt, sigma > rank_tol, lam)


class LevelReport(NamedTuple):
    """One level's outcome in a tick."""

    sigma_min: float
    """Smallest singular value of the level's weighted Jacobian in the null space above."""
    damping: float
    """Largest ``lambda`` the level's directions were damped with (0: undamped)."""
    residual: float
    """``|W^(1/2) (J qdot - xdot)|`` of the level after the whole command (m/s, rad/s)."""


class PriorityResult(NamedTuple):
    """The prioritized command and what each level got."""

    qdot: FloatArray
    levels: tuple[LevelReport, ...]
    basis: FloatArray
    """``(nv, r)`` orthonormal rows the levels took; ``v - basis (basis^T v)`` is ``P_L v``."""

    def relaxed(self, tolerance: float = 1e-6) -> tuple[int, ...]:
        """The levels (1-based) whose residual is above ``tolerance``: not met.

        A level is not met where it conflicts with the levels above or a singular direction
        of it is damped.
        """
        return tuple(i + 1 for i, level in enumerate(self.levels) if level.residual > tolerance)


@kernel((F2, F1, I1, FLOAT, FLOAT, FLOAT, F1, F2, F2))
def _recursion(jac, xdot, ends, epsilon, max_damping, rank_tol, qdot, rows, report) -> int:
    """The recursion over the stacked levels (level ``k`` is rows ``ends[k-1]:ends[k]``).

    ``qdot`` gets the command, ``rows`` the orthonormal rows the levels took (their count is
    returned), ``report[k]`` the level's smallest singular value, largest damping, residual.
    """
    n = jac.shape[1]
    taken = 0
    start = 0
    qdot[:] = 0.0
    for level in range(ends.shape[0]):
        stop = ends[level]
        block = jac[start:stop].copy()
        if taken:  # in the null space of the levels above
            above = rows[:taken]
            block -= (block @ above.T) @ above
        miss = xdot[start:stop] - jac[start:stop] @ qdot
        report[level, 1] = 0.0
        if block.shape[0] <= n:
            qt, r = gram_schmidt(block)
            u, sigma, wt = np.linalg.svd(r.T)
            report[level, 0] = sigma.min() if sigma.size else 0.0
            if sigma.size and sigma.min() >= max(epsilon, rank_tol):
                # Undamped and of full rank: (block)^+ = Q R^-T, and Q's rows are its basis.
                qdot += np.linalg.solve(r.T, miss) @ qt
                rows[taken : taken + qt.shape[0]] = qt
                taken += qt.shape[0]
                start = stop
                continue
            vt = wt @ qt
        else:
            u, sigma, vt = np.linalg.svd(block, False)
            report[level, 0] = sigma.min() if sigma.size else 0.0
        for d in range(sigma.shape[0]):
            if sigma[d] <= rank_tol:
                continue
            lam2 = max_damping**2 * max(0.0, 1.0 - (sigma[d] / epsilon) ** 2)
            report[level, 1] = max(report[level, 1], math.sqrt(lam2))
            gain = sigma[d] / (sigma[d] ** 2 + lam2) * (u[:, d] @ miss)
            for c in range(n):
                qdot[c] += gain * vt[d, c]
                rows[taken, c] = vt[d, c]
            taken += 1
        start = stop
    start = 0
    for level in range(ends.shape[0]):
        stop = ends[level]
        miss = jac[start:stop] @ qdot - xdot[start:stop]
        report[level, 2] = math.sqrt(miss @ miss)
        start = stop
    return taken


def prioritized_velocity(
    levels: Sequence[Sequence[Task]],
    state: ChainState,
    *,
    epsilon: float = 1e-2,
    max_damping: float = 1e-2,
    rank_tol: float = 1e-9,
) -> PriorityResult:
    """The recursive projection of the module docstring, without the potential term.

    One compiled pass over the stacked levels (:func:`split_level`'s decomposition and damping,
    level after level).
    """
    jac, xdot, ends = stack_levels(levels, state)
    if not all_finite(xdot):
        raise NonFiniteError("a task velocity is not finite (a target or a gain overflowed)")
    nv = jac.shape[1]
    qdot = np.empty(nv)
    rows = np.empty((jac.shape[0], nv))
    report = np.empty((len(levels), 3))
    taken = _recursion(jac, xdot, ends, epsilon, max_damping, rank_tol, qdot, rows, report)
    done = tuple(LevelReport(*map(float, r)) for r in report)
    return PriorityResult(qdot, done, rows[:taken].T)


class PriorityProjection:
    """Strict priorities plus the potential in the null space of all levels: ``step(q, dt)``.

    Parameters
    ----------
    arm
        The arm.
    levels
        Levels of tasks, highest priority first (each a sequence of :class:`~hrqp.tasks.Task`;
        their targets are the tasks' own, reassigned by the caller between ticks).
    potential
        ``V`` (stiffness plus field); ``None`` for none.
    alpha
        Null-space gain (eq. 11's ``alpha``).
    epsilon, max_damping
        The adaptive damping's threshold and largest ``lambda`` (module docstring).

    Attributes
    ----------
    last
        The last tick's :class:`PriorityResult` (``levels`` reports ``sigma_min`` per level).

    Notes
    -----
    Like :class:`~hrqp.laws.GradientProjection` this law ignores joint limits and clearance
    rows (the QP controller is the constrained law).
    """

    def __init__(
        self,
        arm: Arm,
        levels: Sequence[Sequence[Task]],
        potential: Potential | None = None,
        *,
        alpha: float = 1.0,
        epsilon: float = 1e-2,
        max_damping: float = 1e-2,
    ) -> None:
        if not levels or any(not level for level in levels):
            raise ParameterError("levels must be a non-empty list of non-empty task lists")
        self.arm = arm
        self.levels = [list(level) for level in levels]
        self.potential = potential
        self.alpha = positive(alpha, "alpha", allow_zero=True)
        self.epsilon = positive(epsilon, "epsilon")
        self.max_damping = positive(max_damping, "max_damping", allow_zero=True)
        self.last: PriorityResult | None = None

    def command(self, state: ChainState) -> FloatArray:
        """``qdot`` (rad/s) at ``state``: the levels, then ``-alpha P_L grad V``."""
        result = prioritized_velocity(
            self.levels, state, epsilon=self.epsilon, max_damping=self.max_damping
        )
        qdot = result.qdot
        if self.potential is not None and self.alpha > 0.0:
            grad = self.potential.gradient(state)
            add_null_term(qdot, grad, result.basis.T, self.alpha)
        if not all_finite(qdot):
            raise NonFiniteError("the prioritized command is not finite (a task target or gain)")
        self.last = result
        return qdot

    def step(self, q: ArrayLike, dt: float) -> FloatArray:
        """One tick at configuration ``q`` (checked by the kinematics); ``dt`` in s."""
        positive(dt, "dt")
        return self.command(self.arm.kinematics(q))


@kernel((F1, F1, F2, FLOAT))
def add_null_term(qdot, grad, rows, alpha) -> None:
    """``qdot -= alpha (grad - rows^T (rows grad))``: the potential in the levels' null space."""
    qdot -= alpha * (grad - (rows @ grad) @ rows)
