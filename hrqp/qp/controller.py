"""The QP controller: the resolved-rate step of eq. 11 with joint limits and hard clearance.

Each tick solves (see :mod:`hrqp.qp.formulation` and docs/qp.md)

    min 1/2 ||qdot + null_gain grad V||^2 + rho ||s||_1 + W/2 ||s||^2
    s.t. J qdot + s = xdot,  lower <= qdot <= upper,  G qdot <= h,

so that the task has priority over the potential (exactly, while the task is feasible with a
multiplier below ``rho``), and with no active inequality the command is eq. 11's.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hrqp._validation import positive
from hrqp.arm import Arm
from hrqp.kinematics import ChainState
from hrqp.laws import NullSpaceLaw
from hrqp.potentials import Potential
from hrqp.qp.backends import BackendResult, QPBackend, SolveStatus, make_backend
from hrqp.qp.formulation import INFINITY, SparseFormulation
from hrqp.qp.limits import (
    BoxLimit,
    ClearanceLimit,
    PositionLimit,
    RowLimit,
    VelocityLimit,
    clip_interval,
    combine_bounds,
    default_limits,
    split_limits,
)

FloatArray = NDArray[np.float64]

__all__ = ["QPController", "QPStatus", "QPStatusCode"]


class QPStatusCode(enum.Enum):
    """What the last command is.

    ``OPTIMAL``: the QP solution (clipped into the box). ``INACCURATE``: the backend reported an
    inaccurate solution; it was used, clipped into the box. ``TASK_RELAXED``: solved, but the task
    slack is nonzero (unreachable target, singular arm, or limits that forbid the task velocity).
    ``SAFE_STOP``: the solve failed or the QP was infeasible; the command is the safe command
    ``clip(0, lower, upper)`` (zero velocity, or the least motion that the box demands).
    """

    OPTIMAL = "optimal"
    INACCURATE = "inaccurate"
    TASK_RELAXED = "task_relaxed"
    SAFE_STOP = "safe_stop"


class QPStatus:
    """Status of the last :meth:`QPController.step`.

    ``task_residual`` and ``clip`` are evaluated when first read (from the tick's own copies of
    the data), so that a tick whose status is not inspected does not pay for them.

    Attributes
    ----------
    code
        :class:`QPStatusCode`.
    solve
        The backend's :class:`~hrqp.qp.backends.SolveStatus`.
    solver
        Backend name.
    iterations
        Solver iterations.
    solve_seconds
        Wall time of update + solve (s).
    task_residual
        ``||J qdot - xdot||`` of the returned command (m/s).
    clip
        Largest change made by clipping the solution into the box (rad/s).
    active_rows
        Clearance rows in use this tick.
    min_clearance
        Smallest link/obstacle surface distance this tick (m; ``inf`` without obstacles).
    message
        The backend's own status text.
    """

    __slots__ = (
        "_clip",
        "_data",
        "_residual",
        "active_rows",
        "code",
        "iterations",
        "message",
        "min_clearance",
        "solve",
        "solve_seconds",
        "solver",
    )

    def __init__(
        self,
        code: QPStatusCode,
        solve: SolveStatus,
        solver: str,
        iterations: int,
        solve_seconds: float,
        task_residual: float | None,
        clip: float | None,
        active_rows: int,
        min_clearance: float,
        message: str,
        data: tuple[FloatArray, FloatArray, FloatArray, FloatArray | None] | None = None,
    ) -> None:
        self.code = code
        self.solve = solve
        self.solver = solver
        self.iterations = iterations
        self.solve_seconds = solve_seconds
        self.active_rows = active_rows
        self.min_clearance = min_clearance
        self.message = message
        self._residual = task_residual
        self._clip = clip
        # (jacobian, xdot, qdot, raw solution or None): private copies, for the lazy fields.
        self._data = data

    @property
    def task_residual(self) -> float:
        """``||J qdot - xdot||`` of the returned command (m/s)."""
        if self._residual is None:
            jac, xdot, qdot, _ = self._data
            r = jac @ qdot - xdot
            self._residual = math.sqrt(float(r @ r))
        return self._residual

    @property
    def clip(self) -> float:
        """Largest change made by clipping the solution into the box (rad/s)."""
        if self._clip is None:
            _, _, qdot, raw = self._data
            self._clip = 0.0 if raw is None else float(np.abs(qdot - raw).max())
        return self._clip

    @property
    def ok(self) -> bool:
        """Whether the command came from a solution (not the safe stop)."""
        return self.code is not QPStatusCode.SAFE_STOP

    def __repr__(self) -> str:
        fields = ", ".join(f"{name}={getattr(self, name)!r}" for name in _STATUS_FIELDS)
        return f"QPStatus({fields})"


_STATUS_FIELDS = (
    "code",
    "solve",
    "solver",
    "iterations",
    "solve_seconds",
    "task_residual",
    "clip",
    "active_rows",
    "min_clearance",
    "message",
)


class QPController(NullSpaceLaw):
    """Resolved-rate control as a QP with limits: the laws' ``step`` contract.

    Parameters
    ----------
    arm
        The arm.
    potential
        ``V`` whose negative gradient acts in the task's null space (stiffness, field, sum).
    solver
        ``"osqp"`` or ``"clarabel"`` (persistent, warm workspace), any other installed
        qpsolvers backend name (``"daqp"``, ``"proxqp"``, ...), or a
        :class:`~hrqp.qp.backends.QPBackend`.
    limits
        Box and row limits (:mod:`hrqp.qp.limits`); default: the URDF's position and velocity
        limits. Add :class:`~hrqp.qp.limits.AccelerationLimit` and
        :class:`~hrqp.qp.limits.ClearanceLimit` as needed.
    null_gain
        Gain on ``grad V`` (rad/s per N m), as in :class:`~hrqp.laws.GradientProjection`.
    slack_l1
        ``rho`` (rad^2/s^2 per m/s): exact-penalty weight; the slack is exactly zero while the
        task multiplier stays below it.
    slack_weight
        ``W`` (rad^2/s^2 per (m/s)^2): quadratic slack weight, which makes the relaxed task a
        least-squares fit when the task is infeasible.
    solver_settings
        Backend settings overriding the shipped ones (:data:`~hrqp.qp.backends.OSQP_SETTINGS`,
        :data:`~hrqp.qp.backends.CLARABEL_SETTINGS`).
    slack_tolerance
        Slack norm (m/s) above which the status is ``TASK_RELAXED``.
    null_step_limit
        Null-space step control, as in :class:`~hrqp.laws.GradientProjection` (``"auto"``: on
        for electric fields; ``None``: off).
    fallback
        Backend that re-solves a tick whose solve failed, before the safe command is used
        (default Clarabel; ``None`` for none). :attr:`status` names the backend that answered.
    **kwargs
        ``task_gain`` (1/s) of :class:`~hrqp.laws.ResolutionLaw`.

    Attributes
    ----------
    status
        :class:`QPStatus` of the last step (``None`` before the first).
    lower, upper
        The joint-velocity box of the last step (rad/s).
    """

    def __init__(
        self,
        arm: Arm,
        potential: Potential,
        solver: str | QPBackend = "osqp",
        limits: Sequence[BoxLimit | RowLimit] | None = None,
        *,
        null_gain: float = 1.0,
        slack_l1: float = 100.0,
        slack_weight: float = 10.0,
        solver_settings: Mapping[str, Any] | None = None,
        slack_tolerance: float = 1e-6,
        fallback: str | QPBackend | None = "clarabel",
        null_step_limit: float | str | None = "auto",
        **kwargs: float,
    ) -> None:
        super().__init__(
            arm, potential, null_gain=null_gain, null_step_limit=null_step_limit, **kwargs
        )
        self.slack_l1 = positive(slack_l1, "slack_l1")
        self.slack_weight = positive(slack_weight, "slack_weight")
        self.slack_tolerance = positive(slack_tolerance, "slack_tolerance")
        self.limits = list(default_limits(arm) if limits is None else limits)
        self._boxes, self._rows = split_limits(self.limits)
        # The default pair (speed, then position; exact types, so no override can differ) is
        # combined by clipping (see clip_interval): ~4 ufunc calls instead of ~10.
        self._speed_position = len(self._boxes) == 2 and [type(b) for b in self._boxes] == [
            VelocityLimit,
            PositionLimit,
        ]
        self._k = sum(r.n_rows for r in self._rows)
        self._clearance = [r for r in self._rows if isinstance(r, ClearanceLimit)]
        self.backend = make_backend(solver, solver_settings)
        # A second, independent backend for the rare tick where the first fails (OSQP's ADMM
        # can stall at its iteration cap when many clearance rows are active).
        self.fallback = (
            None if fallback is None or fallback == self.backend.name else make_backend(fallback)
        )
        self.formulation = SparseFormulation(arm.nv, arm.task_dim, self._k, self.slack_weight)
        self._free = np.full(arm.nv, np.inf)
        self._qdot_prev: FloatArray | None = None
        self.status: QPStatus | None = None
        # The last box: fresh arrays, or (default limits) the formulation's own box views.
        self._lower = -self._free
        self._upper = self._free.copy()

    @property
    def lower(self) -> FloatArray:
        """Lower side of the joint-velocity box of the last step (rad/s; a copy)."""
        return np.where(self._lower <= -INFINITY, -np.inf, self._lower)

    @property
    def upper(self) -> FloatArray:
        """Upper side of the joint-velocity box of the last step (rad/s; a copy)."""
        return np.where(self._upper >= INFINITY, np.inf, self._upper)

    @property
    def solver(self) -> str:
        """Backend name."""
        return self.backend.name

    def reset(self) -> None:
        """Forget the previous command (acceleration limits) and the solver's warm start."""
        self._qdot_prev = None
        self.backend.reset()
        if self.fallback is not None:
            self.fallback.reset()
        super().reset()
        self.status = None

    def bounds(self, state: ChainState, dt: float) -> tuple[FloatArray, FloatArray]:
        """The combined joint-velocity box (rad/s) of all box limits at ``state``."""
        if not self._boxes:
            return -self._free, self._free
        if self._speed_position:
            speed, position = self._boxes
            return clip_interval(position.stacked_bounds(state, dt), *speed._clip_bounds)
        prev = self._qdot_prev
        return combine_bounds([b.compute_bounds(state, dt, prev) for b in self._boxes])

    def rows(self, state: ChainState, dt: float) -> tuple[FloatArray | None, FloatArray | None]:
        """All row limits stacked: ``(K, nv)`` and ``(K,)``, or ``(None, None)``."""
        if not self._rows:
            return None, None
        if len(self._rows) == 1:
            return self._rows[0].compute_qp_inequalities(state, dt)
        parts = [r.compute_qp_inequalities(state, dt) for r in self._rows]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def command(self, state: ChainState, xdot: FloatArray, dt: float) -> FloatArray:
        """Solve the tick's QP at ``state`` for the task velocity ``xdot`` (m/s)."""
        jac = state.tip_jacobian()
        grad = self.potential.gradient(None, state)
        gain = self.null_gain
        if self.control is not None and gain > 0.0:
            # The same null-space step control as GradientProjection (the QP's null-space term
            # is the same explicit-Euler flow and goes unstable the same way).
            self.null_scale = self.control.scale(state, self.control.project(jac, grad), gain, dt)
            gain *= self.null_scale
        form = self.formulation
        if self._speed_position:
            # bounds() written straight into the QP's box (within +-INFINITY already), which
            # fill then leaves as it is.
            speed, position = self._boxes
            box = position.stacked_bounds(state, dt)
            clip_interval(box, *speed._qp_clip_bounds, out=form.box)
            lower, upper = form.box_lower, form.box_upper
        else:
            lower, upper = self.bounds(state, dt)
        G, h = self.rows(state, dt)
        form.fill(
            jac, xdot, grad if gain == 1.0 else gain * grad, self.slack_l1, lower, upper, G, h
        )
        backend = self.backend
        res = backend.solve(form)
        if not backend.checks_finite:
            res = _finite(res)
        used = backend
        if res.x is None and self.fallback is not None:
            res, used = _finite(self.fallback.solve(form)), self.fallback
        self._lower, self._upper = lower, upper
        x = res.x
        if x is None:
            # Safe command: no motion, except what the box itself demands (limit recovery).
            qdot = np.clip(0.0, lower, upper)
            code = QPStatusCode.SAFE_STOP
            raw = None
        else:
            n = self.arm.nv
            raw = x[:n]
            # Clipping is exact for box bounds: solver tolerance can never exceed a limit.
            qdot = np.minimum(np.maximum(raw, lower), upper)
            slack = x[n:]
            if res.status is SolveStatus.INACCURATE:
                code = QPStatusCode.INACCURATE
            elif slack.dot(slack) > self.slack_tolerance * self.slack_tolerance:
                code = QPStatusCode.TASK_RELAXED
            else:
                code = QPStatusCode.OPTIMAL
        clearance = self._clearance
        if len(clearance) == 1:
            active, min_clear = clearance[0].last_active, clearance[0].last_min_distance
        elif clearance:
            active = sum(r.last_active for r in clearance)
            min_clear = min(r.last_min_distance for r in clearance)
        else:
            active, min_clear = 0, math.inf
        self.status = QPStatus(
            code,
            res.status,
            used.name,
            res.iterations,
            res.seconds,
            None,
            None if raw is not None else 0.0,
            active,
            min_clear,
            res.message,
            # The caller owns qdot (and may change it in place): the status keeps its own.
            (jac, xdot, qdot.copy(), raw),
        )
        self._qdot_prev = qdot
        return qdot


def _finite(res: BackendResult) -> BackendResult:
    """A solution holding NaN or inf is a failed solve (so it can never become a command)."""
    if res.x is None or np.isfinite(res.x).all():
        return res
    return BackendResult(None, SolveStatus.FAILED, res.iterations, res.seconds, "non-finite")
