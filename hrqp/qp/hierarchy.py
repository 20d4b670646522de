"""Strict task priorities under limits: a hierarchy of QPs (one per level, then the potential).

Level ``k`` of tasks (weighted rows ``J_k``, task velocities ``xdot_k``; :mod:`hrqp.tasks`) is
solved in the set that the levels above left, under the joint box and the row limits:

    x_k = argmin |s|^2 + rho |qdot|^2   s.t.  W^(1/2) (J_k qdot - xdot_k) = s,
                                            B^T qdot = B^T x_(k-1),  box,  G qdot <= h,

``B`` an orthonormal basis of the rows of ``J_1 .. J_(k-1)`` (so the levels above keep what
they achieved; a basis rather than the raw rows, which are redundant when levels conflict).
The potential (stiffness plus field) then moves in what is left:

    qdot = argmin 1/2 |qdot + alpha grad V|^2   s.t.  B^T qdot = B^T x_L,  box,  G qdot <= h.

With no inequality active this is the recursive projection of :mod:`hrqp.priorities`: the
last QP's solution is ``A^+ b + P (-alpha grad V)``, ``A`` the stacked rows and ``P`` the
projector onto their null space, and ``rho`` (a tie-break that makes each level's QP strictly
convex) only moves the achieved task velocities by ``O(rho / sigma^2)``. Near a singularity each
level's weak directions (singular value ``sigma_i < epsilon`` in the null space above) are
damped one by one, ``lambda_i^2 (v_i^T qdot)^2`` added to its cost, as the projection law damps
them: without it a nearly singular level asks for the box's corners and the command chatters.
Each QP has its slack free, so it is feasible whenever the limits are; a level whose residual
stays above ``tolerance`` is reported as relaxed. The QPs are sparse (``nv + m`` variables,
``m`` rows per level) and solved by qpsolvers with Clarabel (default) or OSQP.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import qpsolvers
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from hrqp._validation import all_finite, as_vector, positive
from hrqp.arm import Arm
from hrqp.errors import NonFiniteError, ParameterError
from hrqp.kinematics import ChainState
from hrqp.potentials import Potential
from hrqp.priorities import add_null_term, prioritized_velocity, split_level
from hrqp.qp.controller import MAX_CORRECTIONS, SHRINK_FACTORS
from hrqp.qp.limits import (
    BoxLimit,
    RowLimit,
    StepCheck,
    check_step_all,
    combine_bounds,
    default_limits,
    split_limits,
)
from hrqp.tasks import Task, stack_level

FloatArray = NDArray[np.float64]

__all__ = ["HierarchicalQP", "HierarchyStatus", "LevelOutcome"]

RANK_TOL = 1e-9
"""Singular values below which a level's row direction is not kept by the levels below."""


class LevelOutcome(NamedTuple):
    """One level's outcome in a tick."""

    residual: float
    """``|W^(1/2) (J qdot - xdot)|`` after the whole command."""
    met: bool
    """Whether the residual is within the hierarchy's ``tolerance``."""
    sigma_min: float
    """Smallest singular value of the level's rows in the null space of the levels above."""
    damping: float
    """Largest ``lambda`` its directions were damped with (0: undamped)."""


class HierarchyStatus(NamedTuple):
    """What the last tick did."""

    levels: tuple[LevelOutcome, ...]
    relaxed: tuple[int, ...]
    """The levels (1-based) that could not be met: the limits or the levels above took them."""
    message: str


class HierarchicalQP:
    """Strict priorities with joint limits and clearance rows: ``step(q, dt)``.

    Parameters
    ----------
    arm
        The arm.
    levels
        Levels of tasks, highest priority first.
    potential
        ``V`` (stiffness plus field) in the null space of all levels; ``None`` for none.
    limits
        Box and row limits (default: the URDF's speed and position limits).
    alpha
        Null-space gain.
    solver
        ``"clarabel"`` (default) or ``"osqp"`` (qpsolvers' name).
    regularization
        ``rho``, the tie-break on ``|qdot|^2`` in each level's QP.
    tolerance
        Residual below which a level counts as met.
    epsilon, max_damping
        The adaptive damping of each level's weak directions, as in
        :class:`~hrqp.priorities.PriorityProjection` (so both laws agree near singularities).
    projection_first
        Try the projection law first and keep its command when no limit binds (the same
        solution, :meth:`command`); ``False`` solves the QPs every tick.
    """

    def __init__(
        self,
        arm: Arm,
        levels: Sequence[Sequence[Task]],
        potential: Potential | None = None,
        limits: Sequence[BoxLimit | RowLimit] | None = None,
        *,
        alpha: float = 1.0,
        solver: str = "clarabel",
        regularization: float = 1e-10,
        tolerance: float = 1e-6,
        epsilon: float = 1e-2,
        max_damping: float = 1e-2,
        projection_first: bool = True,
    ) -> None:
        if not levels or any(not level for level in levels):
            raise ParameterError("levels must be a non-empty list of non-empty task lists")
        if solver not in ("clarabel", "osqp"):
            raise ParameterError(f"solver must be 'clarabel' or 'osqp', got {solver!r}")
        self.arm = arm
        self.levels = [list(level) for level in levels]
        self.potential = potential
        self._boxes, self._rows = split_limits(default_limits(arm) if limits is None else limits)
        self._checking = [limit for limit in self._rows if limit.checks_steps]
        self.alpha = positive(alpha, "alpha", allow_zero=True)
        self.solver = solver
        self.regularization = positive(regularization, "regularization")
        self.tolerance = positive(tolerance, "tolerance")
        self.epsilon = positive(epsilon, "epsilon")
        self.max_damping = positive(max_damping, "max_damping", allow_zero=True)
        self.projection_first = bool(projection_first)
        self.status: HierarchyStatus | None = None
        self._qdot_prev: FloatArray | None = None
        self._row_arrays: list[tuple[FloatArray, FloatArray]] = []

    def _constraints(self, state: ChainState, dt: float):
        lower, upper = combine_bounds(
            [b.compute_bounds(state, dt, self._qdot_prev) for b in self._boxes]
        )
        # The limits' own arrays: a step check tightens them in place (_rows_in_use).
        self._row_arrays = [r.compute_qp_inequalities(state, dt) for r in self._rows]
        return (lower, upper, *self._rows_in_use())

    def _rows_in_use(self) -> tuple[FloatArray | None, FloatArray | None]:
        """The row limits' rows now (unused rows have ``h = inf``), stacked."""
        parts = [(G[np.isfinite(h)], h[np.isfinite(h)]) for G, h in self._row_arrays]
        if not parts or sum(p[1].size for p in parts) == 0:
            return None, None
        return np.vstack([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def _checked(self, state, dt, qdot, grad, lower, upper) -> tuple[FloatArray, str]:
        """The clearance rows' check of the true step, as in :class:`~hrqp.qp.QPController`.

        While :meth:`RowLimit.check_step` tightens rows, the QPs run again (at most
        ``MAX_CORRECTIONS`` times); a step that still falls short is shortened towards the
        box's point nearest zero, and failing that the arm stops (that point).
        """
        if not self._checking:
            return qdot, ""
        for _ in range(MAX_CORRECTIONS):
            check = self._check(state, qdot, dt)
            if check.safe or not check.corrected:
                break
            G, h = self._rows_in_use()
            qdot = self._hierarchy(state, grad, lower, upper, G, h)
        else:
            check = self._check(state, qdot, dt)
        if check.safe:
            return qdot, ""
        base = np.clip(0.0, lower, upper)
        for alpha in SHRINK_FACTORS:
            shorter = base + alpha * (qdot - base)
            if self._check(state, shorter, dt).safe:
                return shorter, "; step shortened for clearance"
        return base, "; stopped: no step keeps the clearance"

    def _check(self, state: ChainState, qdot: FloatArray, dt: float) -> StepCheck:
        after = self.arm.advanced_points(state, dt * qdot)
        return check_step_all(self._checking, state, after, qdot, dt)

    def _solve(self, P, q, G, h, A, b, lower, upper) -> FloatArray | None:
        return qpsolvers.solve_qp(
            P, q, G, h, A, b, lower, upper, solver=self.solver, **_SETTINGS[self.solver]
        )

    def command(self, state: ChainState, dt: float) -> FloatArray:
        """``qdot`` (rad/s) at ``state`` for a tick of ``dt`` s.

        The projection law first: where its command keeps every limit, no inequality is
        active and it *is* the hierarchy's solution (each level's unconstrained optimum is
        feasible, hence its constrained one), so the QPs run only when a limit binds.
        """
        lower, upper, G, h = self._constraints(state, dt)
        grad = None
        if self.potential is not None and self.alpha > 0.0:
            grad = self.potential.gradient(state)
        free = prioritized_velocity(
            self.levels, state, epsilon=self.epsilon, max_damping=self.max_damping
        )
        qdot = free.qdot
        if grad is not None:
            add_null_term(qdot, grad, free.basis.T, self.alpha)
        # The projection's own residuals stand for its command: the potential's term lies in
        # the null space of every level.
        residuals = [level.residual for level in free.levels]
        solved_by = "projection (no limit active)"
        if not self.projection_first or not _within(qdot, lower, upper, G, h):
            qdot = self._hierarchy(state, grad, lower, upper, G, h)
            solved_by = "QP hierarchy"
        if not all_finite(qdot):
            raise NonFiniteError(
                "the hierarchy's command is not finite (a task target, gain or the potential)"
            )
        qdot, checked = self._checked(state, dt, qdot, grad, lower, upper)
        solved_by += checked
        if solved_by != "projection (no limit active)":
            residuals = [_residual(tasks, state, qdot) for tasks in self.levels]
        self._qdot_prev = qdot
        self.status = self._report(free.levels, residuals, solved_by)
        return qdot

    def _hierarchy(self, state, grad, lower, upper, G, h) -> FloatArray:
        """The levels' QPs and the potential's, when a limit binds."""
        basis = np.zeros((self.arm.nv, 0))
        x = np.clip(0.0, lower, upper)
        for tasks in self.levels:
            jac, xdot = stack_level(tasks, state)
            # The level's Jacobian in the null space of the levels above: its weak directions
            # are damped, its others held for the levels below (as an orthonormal basis).
            split = split_level(jac, basis, self.epsilon, self.max_damping, RANK_TOL)
            weak = split.keep & (split.damping > 0.0)
            damping = split.damping[weak, None] * split.vt[weak]
            x = self._level(jac, xdot, damping, basis, x, lower, upper, G, h)
            basis = np.hstack([basis, split.vt[split.keep].T])
        qdot = self._null(grad, basis, x, lower, upper, G, h)
        return np.minimum(np.maximum(qdot, lower), upper)  # exact box: no solver tolerance

    def _level(self, jac, xdot, damping, basis, x, lower, upper, G, h) -> FloatArray:
        """One level's QP in ``(qdot, s, t)``; the previous ``x`` if it fails.

        ``t = damping qdot`` are the damped directions' terms (``lambda_i v_i^T qdot``), so the
        level is damped direction by direction, as :mod:`hrqp.priorities` damps it.
        """
        nv, m, d = self.arm.nv, jac.shape[0], damping.shape[0]
        extra = m + d
        P = sp.block_diag([self.regularization * sp.eye(nv), sp.eye(extra)], format="csc")
        A = sp.hstack([sp.csc_matrix(np.vstack([jac, damping])), -sp.eye(extra)], format="csc")
        b = np.concatenate([xdot, np.zeros(d)])
        if basis.shape[1]:
            held = sp.hstack([sp.csc_matrix(basis.T), sp.csc_matrix((basis.shape[1], extra))])
            A = sp.vstack([A, held], format="csc")
            b = np.concatenate([b, basis.T @ x])
        Gs = None
        if G is not None:
            Gs = sp.hstack([sp.csc_matrix(G), sp.csc_matrix((G.shape[0], extra))])
        big = np.full(extra, np.inf)
        solution = self._solve(
            P,
            np.zeros(nv + extra),
            None if Gs is None else Gs.tocsc(),
            h,
            A,
            b,
            np.concatenate([lower, -big]),
            np.concatenate([upper, big]),
        )
        return x if solution is None else solution[:nv]

    def _null(self, grad, basis, x, lower, upper, G, h) -> FloatArray:
        """The potential's QP in what the levels left; the last level's ``x`` if it fails."""
        nv = self.arm.nv
        target = np.zeros(nv) if grad is None else -self.alpha * grad
        A = sp.csc_matrix(basis.T) if basis.shape[1] else None
        b = basis.T @ x if basis.shape[1] else None
        solution = self._solve(
            sp.eye(nv, format="csc"),
            -target,
            None if G is None else sp.csc_matrix(G),
            h,
            A,
            b,
            lower,
            upper,
        )
        return x if solution is None else solution

    def _report(self, levels, residuals, solved_by) -> HierarchyStatus:
        outcomes = [
            LevelOutcome(residual, residual <= self.tolerance, level.sigma_min, level.damping)
            for level, residual in zip(levels, residuals, strict=True)
        ]
        relaxed = tuple(i + 1 for i, o in enumerate(outcomes) if not o.met)
        message = (
            "all levels met"
            if not relaxed
            else "relaxed: "
            + ", ".join(f"level {i} ({outcomes[i - 1].residual:.3g})" for i in relaxed)
        )
        return HierarchyStatus(tuple(outcomes), relaxed, f"{message}; {solved_by}")

    def step(self, q: ArrayLike, dt: float) -> FloatArray:
        """One tick at configuration ``q`` (``dt`` in s, checked positive)."""
        dt = positive(dt, "dt")
        q = as_vector(q, self.arm.nq, "q")
        return self.command(self.arm.kinematics(q), dt)


_SETTINGS = {
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True, "max_iter": 20000},
}


def _within(qdot, lower, upper, G, h) -> bool:
    """Whether ``qdot`` keeps the box and the rows (exactly: no tolerance)."""
    if np.any(qdot < lower) or np.any(qdot > upper):
        return False
    return G is None or bool(np.all(G @ qdot <= h))


def _residual(tasks: Sequence[Task], state: ChainState, qdot: FloatArray) -> float:
    """``|W^(1/2) (J qdot - xdot)|`` of one level."""
    jac, xdot = stack_level(tasks, state)
    return float(np.linalg.norm(jac @ qdot - xdot))
