"""The QP controller: the resolved-rate step of eq. 11 with joint limits and hard clearance.

Each tick solves (see :mod:`hrqp.qp.formulation` and docs/qp.md)

    min 1/2 ||qdot + null_gain grad V||^2 + rho ||s||_1 + W/2 ||s||^2
    s.t. J qdot + s = xdot,  lower <= qdot <= upper,  G qdot <= h,

so that the task has priority over the potential (exactly, while the task is feasible with a
multiplier below ``rho``), and with no active inequality the command is eq. 11's.

Around that solve, each tick makes its guarantees hold on the true step, not to first order:

1. the command is checked on the state it leads to (:meth:`RowLimit.check_step`: the true
   link/obstacle distances at ``q + dt qdot``); rows that fell short are tightened by the
   measured shortfall and the QP is solved again (at most :data:`MAX_CORRECTIONS` times);
2. a step that still misses the clearance is shortened towards the safe command;
3. hard rows that cannot all be met (an obstacle that pushes in faster than the arm can
   retreat) give way to the elastic QP, which violates them least (``CLEARANCE_RELAXED``);
4. when nothing is solved within the tick's budget, the safe stop brakes
   (:meth:`BoxLimit.compute_brake_bounds`) while keeping what clearance braking can keep.
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp._numba import A1, F1, F2, kernel, row_dot
from hrqp._validation import all_finite, as_vector, positive
from hrqp.arm import Arm
from hrqp.errors import NonFiniteError
from hrqp.kinematics import ChainState
from hrqp.laws import NullSpaceLaw
from hrqp.potentials import Potential
from hrqp.qp.backends import BackendResult, ClarabelBackend, QPBackend, SolveStatus, make_backend
from hrqp.qp.formulation import INFINITY, SparseFormulation
from hrqp.qp.limits import (
    BoxLimit,
    RowLimit,
    StepCheck,
    check_step_all,
    combine_bounds,
    default_limits,
    split_limits,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["MAX_CORRECTIONS", "SHRINK_FACTORS", "QPController", "QPStatus", "QPStatusCode"]

MAX_CORRECTIONS = 3
"""Re-solves per tick after the post-step check tightened rows."""

CORRECTION_ITERATIONS = 50
"""Iterations a solve after a correction may take in the backend (OSQP), without the fallback.

A corrected QP starts warm from the step just solved with a few rows tightened; over the
worst-tick benchmark's 18 000 ticks its solves took at most 43 iterations but once, where the
tightened rows left OSQP 1400 iterations (12 ms) short of converging. The tick then has a
solved step already: it shortens that one (:meth:`QPController._solve_checked`)."""

MAX_BRAKING_TICKS = 1000
"""Longest braking trajectory a step's check follows (ticks)."""

CAP_MARGIN = 0.9
"""The travel cap scales the QP's demands by its factor times this (a margin below the cap, so
that the next tick's prediction usually holds)."""

SHRINK_FACTORS = (0.5, 0.25, 0.125, 0.0625, 0.03125, 0.015625)
"""Fractions of a step that missed the clearance tried, towards the safe command."""

TASK_SPEED_CAP = 100.0
"""Task speed (m/s) above which the commanded task velocity is scaled down (direction kept) to
ten times the fastest tip speed the speed limits allow (at least this): beyond that the QP's
data would only lose precision, the relaxed solution is the same."""

ROW_PENALTY = (1e4, 1e2)
"""``(rho_r, W_r)`` of the elastic QP's row slacks: far above the task's ``rho``, so that the
rows' total violation is minimised first."""


class QPStatusCode(enum.Enum):
    """What the last command is.

    ``OPTIMAL``: the QP solution (clipped into the box), checked on the true step.
    ``INACCURATE``: the backend reported an inaccurate solution; it was used, clipped and
    checked. ``TASK_RELAXED``: solved, but the task slack is nonzero (unreachable target,
    singular arm, limits that forbid the task velocity), or the step was shortened to keep the
    clearance. ``CLEARANCE_RELAXED``: the clearance rows could not all be met (an obstacle
    pushing in faster than the arm can retreat, or a start inside ``d_s``); the command violates
    them least, retreating as fast as the limits allow. ``SAFE_STOP``: nothing was solved within
    the tick's budget (or no solved command was safe); the command brakes (zero without an
    acceleration limit).
    """

    OPTIMAL = "optimal"
    INACCURATE = "inaccurate"
    TASK_RELAXED = "task_relaxed"
    CLEARANCE_RELAXED = "clearance_relaxed"
    SAFE_STOP = "safe_stop"


class StatusData(NamedTuple):
    """The tick's own copies behind :attr:`QPStatus.task_residual` and :attr:`QPStatus.clip`."""

    jacobian: FloatArray
    xdot: FloatArray
    qdot: FloatArray
    raw: FloatArray | None


class QPStatus(NamedTuple):
    """Status of the last :meth:`QPController.step`.

    ``task_residual`` and ``clip`` are computed when read (from :attr:`data`), so that a tick
    whose status is not inspected does not pay for them.
    """

    code: QPStatusCode
    """What the command is (:class:`QPStatusCode`)."""
    solve: SolveStatus
    """The last backend solve's outcome."""
    solver: str
    """Name of the backend that answered (``"brake"`` for a safe stop without a solve)."""
    iterations: int
    """Solver iterations of the tick, all solves together."""
    solve_seconds: float
    """Wall time of the tick's solves and checks (s)."""
    active_rows: int
    """Clearance rows in use this tick."""
    min_clearance: float
    """Smallest link/obstacle surface distance at the tick's state (m; ``inf`` if none)."""
    step_clearance: float
    """Smallest surface distance at the end of the step (m; a lower bound, exact near ``d_s``)."""
    resolves: int
    """Solves after the first (post-step corrections, fallback, elastic QP, brake)."""
    stages: tuple[str, ...]
    """What the tick went through, in order (``"osqp"``, ``"corrected"``, ``"clarabel"``, ...)."""
    budget_spent: bool
    """Whether the tick's budget ran out: a solve stopped on its iteration or time budget, or
    the tick's solves and checks ended past ``time_budget``."""
    message: str
    """What happened, in words."""
    binding: tuple[str, ...] = ()
    """Where the task was relaxed: the constraints at their bound under the command
    (``"speed limit at joints 3, 7"``, ``"clearance (2 rows)"``, ``"travel cap"``)."""
    data: StatusData | None = None
    """The arrays behind the lazy fields."""

    @property
    def task_residual(self) -> float:
        """``||J qdot - xdot||`` of the returned command (m/s)."""
        jac, xdot, qdot, _ = self.data
        r = jac @ qdot - xdot
        return math.sqrt(float(r @ r))

    @property
    def clip(self) -> float:
        """Largest change made by clipping the solution into the box (rad/s)."""
        _, _, qdot, raw = self.data
        return 0.0 if raw is None else float(np.abs(qdot - raw).max())

    @property
    def ok(self) -> bool:
        """Whether the command came from a solution (not the safe stop)."""
        return self.code is not QPStatusCode.SAFE_STOP


class _Outcome(NamedTuple):
    """One stage's answer: the command, how it was found, and its post-step check."""

    qdot: FloatArray | None
    raw: FloatArray | None
    result: BackendResult
    solver: str
    check: StepCheck

    def checked(self, check: StepCheck) -> _Outcome:
        """The same answer with ``check`` (``_replace``, at half its cost)."""
        return _Outcome(self.qdot, self.raw, self.result, self.solver, check)


_NO_CHECK = StepCheck(True, False, math.inf, 0)


class _Tick:
    """Bookkeeping of one tick: deadline, stages, iterations and solves."""

    __slots__ = (
        "box_scale",
        "budget_spent",
        "corrected",
        "deadline",
        "demand_scaled",
        "iterations",
        "solves",
        "stages",
        "start",
        "task",
    )

    def __init__(self, budget: float, task: tuple[FloatArray, FloatArray, FloatArray]) -> None:
        self.task = task  # the tick's Jacobian, task velocity and gradient term
        self.start = time.perf_counter()
        self.deadline = self.start + budget
        self.stages: list[str] = []
        self.iterations = 0
        self.solves = 0
        self.budget_spent = False
        self.box_scale = 1.0  # the travel cap's box shrink, once the rows needed one
        self.demand_scaled = False  # whether the travel cap scaled the demands this tick
        self.corrected = False  # whether the step check tightened rows this tick

    def record(self, result: BackendResult, name: str) -> None:
        self.stages.append(name if result.x is not None else f"{name}:{result.status.value}")
        self.iterations += result.iterations
        self.solves += 1
        self.budget_spent |= result.status is SolveStatus.BUDGET

    def late(self) -> bool:
        late = time.perf_counter() >= self.deadline
        self.budget_spent |= late
        return late


def _better(check: StepCheck, than: StepCheck) -> bool:
    """Whether a step's check beats another's: a safe step first, then the larger clearance."""
    if check.safe != than.safe:
        return check.safe
    return check.min_distance > than.min_distance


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
        :class:`~hrqp.qp.ClearanceLimit` as needed.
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
        :data:`~hrqp.qp.backends.CLARABEL_SETTINGS`); checked here (``SolverError``).
    slack_tolerance
        Slack norm (m/s) above which the status is ``TASK_RELAXED``.
    null_step_limit
        Null-space step control, as in :class:`~hrqp.laws.GradientProjection` (``"auto"``: on
        for electric fields; ``None``: off).
    fallback
        Backend that re-solves a tick whose solve failed, before the elastic QP and the safe
        stop (default Clarabel; ``None`` for none). :attr:`status` names the backend that
        answered.
    time_budget
        Wall time (s) one tick may spend solving (all solves and checks together); no new
        solve starts after it, and the backends stop inside a solve at it. Default: ``dt``.
        OSQP's iteration budget is its ``max_iter`` setting (the re-solve included).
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
        time_budget: float | None = None,
        **kwargs: float,
    ) -> None:
        super().__init__(
            arm, potential, null_gain=null_gain, null_step_limit=null_step_limit, **kwargs
        )
        self.slack_l1 = positive(slack_l1, "slack_l1")
        self.slack_weight = positive(slack_weight, "slack_weight")
        self.slack_tolerance = positive(slack_tolerance, "slack_tolerance")
        self.time_budget = None if time_budget is None else positive(time_budget, "time_budget")
        self.limits = list(default_limits(arm) if limits is None else limits)
        self._boxes, self._rows = split_limits(self.limits)
        self._k = sum(r.n_rows for r in self._rows)
        self._checking = [r for r in self._rows if r.checks_steps]
        self._brakes = any(b.limits_deceleration for b in self._boxes)
        self._row_arrays: list[tuple[FloatArray, FloatArray]] = []
        self.backend = make_backend(solver, solver_settings)
        # A second, independent backend for the rare tick where the first fails (OSQP's ADMM
        # can stall at its iteration cap when many clearance rows are active).
        self.fallback = (
            None if fallback is None or fallback == self.backend.name else make_backend(fallback)
        )
        self.formulation = SparseFormulation(arm.nv, arm.task_dim, self._k, self.slack_weight)
        self._elastic: SparseFormulation | None = None  # built on first need
        self._rescue: ClarabelBackend | None = None
        self._brake_form: SparseFormulation | None = None
        self._brake_backend: ClarabelBackend | None = None
        self._budget: float | None = None
        self._free = np.full(arm.nv, np.inf)
        self._qp_free = np.stack([np.full(arm.nv, -INFINITY), np.full(arm.nv, INFINITY)])
        self._zero_task = np.zeros(arm.task_dim)
        self._rest = np.zeros(arm.nv)  # the arm starts at rest
        self._qdot_prev: FloatArray = self._rest
        self._cap = 1.0  # the travel cap's last factor on the QP's demands
        self._demand = 1.0  # the factor on this tick's demands
        self.status: QPStatus | None = None
        # The last box: fresh arrays, or (default limits) the formulation's own box views.
        self._lower = -self._free
        self._upper = self._free.copy()

    # ------------------------------------------------------------------------ properties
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

    def reset(self, velocity: ArrayLike | None = None) -> None:
        """Forget the previous command, the solvers' warm starts and the limits' memory.

        Parameters
        ----------
        velocity
            The arm's joint velocity now (rad/s), the "previous command" that acceleration
            limits start from; default: at rest.
        """
        self._qdot_prev = (
            self._rest if velocity is None else as_vector(velocity, self.arm.nv, "velocity").copy()
        )
        for backend in self._backends():
            backend.reset()
        for limit in self._rows:
            limit.reset()
        super().reset()
        self._cap = 1.0
        self.status = None

    def _backends(self) -> list[QPBackend]:
        found = (self.backend, self.fallback, self._rescue, self._brake_backend)
        return [b for b in found if b is not None]

    # ------------------------------------------------------------------------ the QP data
    def bounds(self, state: ChainState, dt: float) -> tuple[FloatArray, FloatArray]:
        """The combined joint-velocity box (rad/s) of all box limits at ``state``."""
        box = np.stack([-self._free, self._free])
        return self._write_box(state, dt, box)

    def _write_box(
        self, state: ChainState, dt: float, box: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Every box limit's interval written into the free ``(2, nv)`` ``box``, by priority."""
        prev = self._qdot_prev
        for limit in self._boxes:
            limit.write_bounds(state, dt, prev, box)
        return box[0], box[1]

    def brake_bounds(self, state: ChainState, dt: float) -> tuple[FloatArray, FloatArray]:
        """The box of the safe stop: every limit's braking interval, in priority order."""
        if not self._boxes:
            return np.zeros(self.arm.nv), np.zeros(self.arm.nv)
        prev = self._qdot_prev
        return combine_bounds([b.compute_brake_bounds(state, dt, prev) for b in self._boxes])

    def rows(self, state: ChainState, dt: float) -> tuple[FloatArray | None, FloatArray | None]:
        """All row limits stacked: ``(K, nv)`` and ``(K,)``, or ``(None, None)``."""
        self._row_arrays = [r.compute_qp_inequalities(state, dt) for r in self._rows]
        return self._current_rows()

    def _current_rows(self) -> tuple[FloatArray | None, FloatArray | None]:
        """The row limits' arrays of this tick as they are now (after a correction), stacked."""
        parts = self._row_arrays
        if not parts:
            return None, None
        if len(parts) == 1:
            return parts[0]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def limit_step(self, state: ChainState, qdot: FloatArray, dt: float) -> FloatArray:
        """The command as it is: :meth:`command` already applied the travel cap, in the QP."""
        return qdot

    def _capped_solve(
        self, state: ChainState, solved: _Outcome, dt: float, tick: _Tick
    ) -> _Outcome:
        """The laws' per-tick travel cap (``max_point_step``, ``clearance_fraction``), in the QP.

        When the solution's fastest chain point would travel farther than allowed, the QP is
        solved again with its demands (task velocity and null-space term) scaled down by that
        factor, the box and the rows as they are, so that no new bound becomes active; the
        factor (with a margin) also starts the next ticks (:meth:`_predict_cap`), so that an
        arm pulled fast near obstacles, tick after tick, is solved once per tick. If the rows
        themselves demand the travel (a retreat from an obstacle that closes in), the QP is
        solved once more in its box shrunk by the factor towards its point nearest zero. Within
        a tick the demands are scaled once. After a correction (tighter rows, solved in the
        full box) the step itself is shortened by the factor towards the box's point nearest
        zero, for the step check to judge, instead of a solve in a shrunk box. When a capped
        QP has no solution, the uncapped one stands. A capped tick's task is relaxed.
        """
        room = self.step_room(state, solved.qdot, dt)
        if room >= 1.0:
            self._cap = min(1.0, self._cap * room * CAP_MARGIN)
            return solved
        if tick.late():
            return solved
        if not tick.demand_scaled:
            tick.demand_scaled = True
            self._cap *= room * CAP_MARGIN
            self._demand *= room * CAP_MARGIN
            self.formulation.scale_demand(room * CAP_MARGIN)
            solved = self._solve_capped(solved, tick, tick.box_scale)
            room = self.step_room(state, solved.qdot, dt)
            if room >= 1.0 or tick.late():
                return solved
        # The demands scaled, the travel is the rows' (or, after a correction, the tighter
        # rows'): only a smaller box caps it. After a correction a shrunk box can leave the
        # tightened rows no step (an infeasible QP, which OSQP certifies only after most of its
        # budget): the step itself is shortened instead.
        if tick.corrected:
            base = self._safe_command(self._lower, self._upper)
            tick.stages.append("scaled")
            return solved._replace(qdot=base + room * (solved.qdot - base))
        tick.box_scale *= room
        return self._solve_capped(solved, tick, tick.box_scale)

    def _solve_capped(self, solved: _Outcome, tick: _Tick, box_scale: float) -> _Outcome:
        """Solve again in the box shrunk by ``box_scale``; ``solved`` stands if that fails."""
        capped = self._solve_in_box(box_scale, tick)
        if capped.qdot is None:
            return solved
        tick.stages.append("capped")
        return capped.checked(solved.check)

    def _solve_in_box(self, box_scale: float, tick: _Tick) -> _Outcome:
        """Solve with the box shrunk by ``box_scale`` towards its point nearest zero.

        The command is clipped into that box: clipping is exact for box bounds, so solver
        tolerance can never exceed a limit.
        """
        form = self.formulation
        box = form.box
        full = box.copy() if box_scale < 1.0 else box
        if box_scale < 1.0:
            base = np.clip(0.0, box[0], box[1])
            np.add(base, box_scale * (full - base), out=box)
        res, used = self._solve_once(form, tick)
        qdot = None
        if res.x is not None:
            raw = res.x[: self.arm.nv]
            qdot = np.minimum(np.maximum(raw, box[0]), box[1])
        if box_scale < 1.0:
            box[...] = full
        return _Outcome(qdot, None if qdot is None else raw, res, used, _NO_CHECK)

    def _predict_cap(self) -> None:
        """Scale the QP's demands by the travel cap's last factor before the first solve."""
        self._demand = self._cap
        if self._cap < 1.0:
            self.formulation.scale_demand(self._cap)

    def _gradient(self, state: ChainState) -> FloatArray:
        """``grad V`` at ``state`` (:meth:`NullSpaceLaw._gradient`), checked finite."""
        grad = super()._gradient(state)
        if not all_finite(grad):
            raise NonFiniteError(
                "the potential's gradient is not finite (K, the charges or an obstacle state "
                "overflowed or holds NaN/inf)"
            )
        return grad

    def _null_gradient(
        self, state: ChainState, jac: FloatArray, grad: FloatArray, dt: float
    ) -> FloatArray:
        """``null_gain alpha grad V``: the QP's linear cost, with the null-space step control."""
        gain = self.null_gain
        if self.control is not None and gain > 0.0:
            # The same null-space step control as GradientProjection (the QP's null-space term
            # is the same explicit-Euler flow and goes unstable the same way).
            self.null_scale = self.control.scale(state, self.control.split(jac, grad), gain, dt)
            gain *= self.null_scale
        return grad if gain == 1.0 else gain * grad

    def _task_velocity(self, jac: FloatArray, xdot: FloatArray) -> FloatArray:
        """``xdot``, scaled down (direction kept) when beyond any speed the tip can reach."""
        square = xdot.dot(xdot)
        if square <= TASK_SPEED_CAP * TASK_SPEED_CAP:
            return xdot
        speed = math.sqrt(float(square))
        if not math.isfinite(speed):
            raise NonFiniteError(
                "the task velocity is not finite: task_gain times the tip error overflowed"
            )
        reach = float(np.linalg.norm(jac, axis=0) @ np.minimum(self.arm.velocity_limit, 1e12))
        cap = max(TASK_SPEED_CAP, 10.0 * reach)
        return xdot * (cap / speed) if speed > cap else xdot

    # ------------------------------------------------------------------------ the tick
    def command(self, state: ChainState, xdot: FloatArray, dt: float) -> FloatArray:
        """Solve the tick's QP at ``state`` for the task velocity ``xdot`` (m/s)."""
        jac = state.tip_jacobian()
        grad = self._gradient(state)
        xdot = self._task_velocity(jac, xdot)
        form = self.formulation
        # The limits write straight into the QP's box, free within +-INFINITY to start with;
        # fill then leaves it as it is.
        np.copyto(form.box, self._qp_free)
        lower, upper = self._write_box(state, dt, form.box)
        G, h = self.rows(state, dt)
        # The step control last, its term written into the filled QP: a probe on the second
        # thread has had the box, the rows and the filling's time.
        form.fill(jac, xdot, form.gradient_term, self.slack_l1, lower, upper, G, h)
        self._lower, self._upper = lower, upper
        budget = dt if self.time_budget is None else self.time_budget
        if budget != self._budget:
            self._budget = budget
            for backend in self._backends():
                backend.set_time_limit(budget)
        gradient_term = self._null_gradient(state, jac, grad, dt)
        form.gradient_term[...] = gradient_term
        self._predict_cap()
        tick = _Tick(budget, (jac, xdot, gradient_term))
        outcome, code = self._solve_tick(state, dt, tick)
        qdot = outcome.qdot
        binding = ()
        if code in (QPStatusCode.TASK_RELAXED, QPStatusCode.CLEARANCE_RELAXED):
            binding = self._binding(state, dt, qdot, tick)
        self._qdot_prev = qdot
        self.status = self._status(
            tick, outcome, code, binding, (jac, xdot, qdot.copy(), outcome.raw)
        )
        return qdot

    def _binding(
        self, state: ChainState, dt: float, qdot: FloatArray, tick: _Tick
    ) -> tuple[str, ...]:
        """The constraints at their bound under ``qdot``: why the task was relaxed."""
        found = []
        if "capped" in tick.stages or "shortened" in tick.stages:
            found.append("travel cap")
        for limit in self._boxes:
            lower, upper = limit.compute_bounds(state, dt, self._qdot_prev)
            at = _joints_at_bounds(qdot, np.asarray(lower, float), np.asarray(upper, float))
            if at.size:
                shown = ", ".join(str(j) for j in at[:6]) + (", ..." if at.size > 6 else "")
                found.append(f"{limit.name} at joint{'s' if at.size > 1 else ''} {shown}")
        G, h = self._current_rows()
        if G is not None:
            # rows not in use this tick have h = inf
            tight = _tight_rows(np.ascontiguousarray(G, float), np.asarray(h, float), qdot)
            if tight:
                found.append(f"clearance ({tight} row{'s' if tight > 1 else ''})")
        return tuple(found)

    def _solve_tick(self, state: ChainState, dt: float, tick: _Tick) -> tuple[_Outcome, Any]:
        """The tick's stages (module docstring), until one gives a safe command.

        When none is safe (an obstacle pushing in faster than the arm can retreat), the
        candidate that keeps the most clearance is taken.
        """
        found = self._solve_checked(state, dt, tick)
        if found.qdot is not None and found.check.safe:
            if tick.stages[-1] == "shortened":
                return found, QPStatusCode.TASK_RELAXED
            return found, self._solved_code(found)
        unsafe: list[tuple[_Outcome, QPStatusCode]] = []
        if found.qdot is not None:
            shrunk = self._shrink(state, found, dt)
            if shrunk is not None:
                tick.stages.append("shortened")
                return shrunk, QPStatusCode.TASK_RELAXED
            unsafe.append((found, QPStatusCode.CLEARANCE_RELAXED))
        elif found.result.status is SolveStatus.INFEASIBLE and not tick.late():
            relaxed = self._solve_elastic(state, dt, tick)
            if relaxed is not None and relaxed.check.safe:
                return relaxed, self._relaxed_code(relaxed)
            if relaxed is not None:
                unsafe.append((relaxed, QPStatusCode.CLEARANCE_RELAXED))
        stop = self._brake(state, dt, tick)
        unsafe.append((stop, QPStatusCode.SAFE_STOP))
        if stop.check.safe:
            return stop, QPStatusCode.SAFE_STOP
        return max(unsafe, key=lambda pair: pair[0].check.min_distance)

    def _relaxed_code(self, relaxed: _Outcome) -> QPStatusCode:
        sigma = relaxed.result.x[self.formulation.nz :]
        if sigma.size and float(sigma.max()) > self.slack_tolerance:
            return QPStatusCode.CLEARANCE_RELAXED
        return self._solved_code(relaxed)

    def _solve_once(self, form: SparseFormulation, tick: _Tick) -> tuple[BackendResult, str]:
        """The backend, then the fallback, on ``form``'s current data."""
        res = self.backend.solve(form)
        if not self.backend.checks_finite:
            res = _finite(res)
        tick.record(res, self.backend.name)
        failed = res.x is None and res.status is not SolveStatus.INFEASIBLE
        if failed and self.fallback is not None and not (tick.corrected or tick.late()):
            res = _finite(self.fallback.solve(form))
            tick.record(res, self.fallback.name)
            return res, self.fallback.name
        return res, self.backend.name

    def _solve_checked(self, state: ChainState, dt: float, tick: _Tick) -> _Outcome:
        """Solve, check the step, and solve again while the check tightens rows.

        The corrections go on (at most :data:`MAX_CORRECTIONS`) until a step passes, past one
        correction that leaves the step worse (its smallest distance lower): among many pairs
        near ``d_s`` a correction for one pair may move the shortfall to another, which the
        next correction takes in (stopping there left an arm pressed against an obstacle
        standing in ``SAFE_STOP``, tick after tick). A second worse step shows the step is
        beyond the rows' first order (a far joint swinging far in one tick), and more solves
        would only lengthen the tick. A corrected step that falls short again is most often
        beyond the rows' first order: half and then a quarter of the best step are checked
        before another solve, and the first that passes is returned (stage ``shortened``).
        Otherwise the best step seen is returned (:func:`_better`); shortening an unsafe one
        is left to :meth:`_shrink`. The solves after a correction are bounded by
        :data:`CORRECTION_ITERATIONS`.
        """
        try:
            return self._corrected_solves(state, dt, tick)
        finally:
            self.backend.set_iteration_limit(None)

    def _corrected_solves(self, state: ChainState, dt: float, tick: _Tick) -> _Outcome:
        """:meth:`_solve_checked`'s loop.

        A corrected attempt's solves get :data:`CORRECTION_ITERATIONS` and no fallback: the
        tick has a solved step already, which the caller shortens where it is unsafe.
        """
        form = self.formulation
        best: _Outcome | None = None
        worse = 0
        for attempt in range(MAX_CORRECTIONS + 1):
            solved = self._solve_in_box(tick.box_scale, tick)
            if solved.qdot is None:
                return best or solved
            found = self._capped_solve(state, solved, dt, tick)
            found = found.checked(self._check(state, found.qdot, dt))
            if best is None or _better(found.check, best.check):
                best = found
            else:
                worse += 1
            if found.check.safe or not found.check.corrected or worse > 1:
                return best
            if attempt == MAX_CORRECTIONS or tick.late():
                return best
            if attempt > 0:
                # A corrected step that falls short again is usually beyond the rows' first
                # order, which falls as the square of the step: half and a quarter of the best
                # step, two checks, cost less than another solve.
                shrunk = self._shrink(state, best, dt, SHRINK_FACTORS[:2])
                if shrunk is None and found is not best:
                    # the corrected step retreats at first order where the best may not: a
                    # fraction of it can clear a pair that no fraction of the best does
                    shrunk = self._shrink(state, found, dt, SHRINK_FACTORS[:2])
                if shrunk is not None:
                    tick.stages.append("shortened")
                    return shrunk
            tick.stages.append("corrected")
            tick.corrected = True
            self.backend.set_iteration_limit(CORRECTION_ITERATIONS)
            # The tightened rows are solved in the full box (a shrunk one can leave them no
            # step: an infeasible QP, which OSQP certifies only after most of its budget); the
            # travel cap then shortens the step itself (:meth:`_capped_solve`).
            tick.box_scale = 1.0
            form.write_rows(*self._current_rows())
        raise AssertionError("unreachable")

    def _check(self, state: ChainState, qdot: FloatArray, dt: float) -> StepCheck:
        """Every checking row limit's verdict on the step ``qdot``, merged.

        Under a limit on deceleration the step is safe only if braking from it is, too: the
        arm cannot stop at once, so a step is accepted only when the braking that would follow
        it keeps the clearance (and braking from an accepted step is then always safe).
        """
        checking = self._checking
        if not checking:
            return _NO_CHECK
        displacement = dt * qdot
        after = self.arm.advanced_points(state, displacement)
        check = check_step_all(checking, state, after, qdot, dt)
        if check.safe and self._brakes:
            after_state = self.arm.advance(state, displacement)
            if not self._braking_clear(after_state, qdot, dt):
                check = check._replace(safe=False)
        return check

    def _braking_clear(self, after: ChainState, qdot: FloatArray, dt: float) -> bool:
        """Whether braking from ``after`` (moving at ``qdot``) keeps every checked guarantee."""
        states, velocity, state = [after], qdot, after
        for _ in range(MAX_BRAKING_TICKS):
            lower, upper = combine_bounds(
                [b.compute_brake_bounds(state, dt, velocity) for b in self._boxes]
            )
            velocity = np.clip(0.0, lower, upper)
            if not velocity.any():
                break
            state = self.arm.advance(state, dt * velocity)
            states.append(state)
        if len(states) == 1:
            return True
        # The obstacles as they will be at the end of this tick: braking is the backup against
        # the scene the arm moves into; an obstacle that keeps moving is the next ticks' rows'
        # (retreating from it, not stopping, is what keeps clear of it).
        return all(limit.check_path(states, dt) for limit in self._checking)

    def _solved_code(self, found: _Outcome) -> QPStatusCode:
        if found.result.status is SolveStatus.INACCURATE:
            return QPStatusCode.INACCURATE
        if self._demand < 1.0:  # the travel cap scaled the task down
            return QPStatusCode.TASK_RELAXED
        n, m = self.arm.nv, self.arm.task_dim
        slack = found.result.x[n : n + 2 * m]
        if slack.dot(slack) > self.slack_tolerance * self.slack_tolerance:
            return QPStatusCode.TASK_RELAXED
        return QPStatusCode.OPTIMAL

    def _safe_command(self, lower: FloatArray, upper: FloatArray) -> FloatArray:
        """The box's point nearest zero: no motion, or the least the box demands."""
        return np.clip(0.0, lower, upper)

    def _shrink(
        self,
        state: ChainState,
        found: _Outcome,
        dt: float,
        factors: tuple[float, ...] = SHRINK_FACTORS,
    ) -> _Outcome | None:
        """A fraction of an unsafe step, towards the safe command, that passes the check."""
        base = self._safe_command(self._lower, self._upper)
        for alpha in factors:
            qdot = base + alpha * (found.qdot - base)
            check = self._check(state, qdot, dt)
            if check.safe:
                return found._replace(qdot=qdot, check=check)
        return None

    def _solve_elastic(self, state: ChainState, dt: float, tick: _Tick) -> _Outcome | None:
        """The tick's QP with elastic rows (least total violation), on a robust backend."""
        if not self._rows:
            return None
        form = self.formulation
        if self._elastic is None:
            nv, m = self.arm.nv, self.arm.task_dim
            self._elastic = SparseFormulation(nv, m, self._k, self.slack_weight, ROW_PENALTY)
            self._rescue = ClarabelBackend()
            self._rescue.set_time_limit(self._budget)
        elastic = self._elastic
        G, h = self._current_rows()
        jac, xdot, gradient_term = tick.task
        elastic.fill(jac, xdot, gradient_term, self.slack_l1, form.box_lower, form.box_upper, G, h)
        res = self._rescue.solve(elastic)
        tick.record(res, "elastic")
        if res.x is None:
            return None
        raw = res.x[: self.arm.nv]
        qdot = np.minimum(np.maximum(raw, self._lower), self._upper)
        return _Outcome(qdot, raw, res, "clarabel", self._check(state, qdot, dt))

    def _brake(self, state: ChainState, dt: float, tick: _Tick) -> _Outcome:
        """The safe stop: brake as fast as allowed, keeping what clearance braking can keep.

        The fastest braking (each joint towards zero by its deceleration limit; zero without
        one) continues the braking trajectory that the last accepted step was checked against,
        so it keeps the clearance unless an obstacle moved. A braking command that also meets
        the clearance rows (the elastic brake QP) is preferred where it is safe.
        """
        lower, upper = self.brake_bounds(state, dt)
        target = self._safe_command(lower, upper)
        tick.stages.append("brake")
        self._lower, self._upper = lower, upper
        nothing = BackendResult(None, SolveStatus.FAILED, 0, 0.0, "safe stop: braking")
        fastest = _Outcome(target, None, nothing, "brake", self._check(state, target, dt))
        if fastest.check.safe or not self._rows or not target.any() or tick.late():
            return fastest
        res = self._brake_solve(target, lower, upper, tick)
        if res is None:
            return fastest
        raw = res.x[: self.arm.nv]
        qdot = np.minimum(np.maximum(raw, lower), upper)
        kept = _Outcome(qdot, raw, res, "brake:clarabel", self._check(state, qdot, dt))
        better = kept.check.safe or kept.check.min_distance > fastest.check.min_distance
        return kept if better else fastest

    def _brake_solve(
        self, target: FloatArray, lower: FloatArray, upper: FloatArray, tick: _Tick
    ) -> BackendResult | None:
        """``min ||qdot - target||`` in the braking box under the elastic clearance rows."""
        if self._brake_form is None:
            nv, m = self.arm.nv, self.arm.task_dim
            self._brake_form = SparseFormulation(nv, m, self._k, self.slack_weight, ROW_PENALTY)
            self._brake_backend = ClarabelBackend()
            self._brake_backend.set_time_limit(self._budget)
        form = self._brake_form
        G, h = self._current_rows()
        jac = np.zeros((self.arm.task_dim, self.arm.nv))
        form.fill(jac, self._zero_task, -target, self.slack_l1, lower, upper, G, h)
        res = self._brake_backend.solve(form)
        tick.record(res, "brake")
        return res if res.x is not None else None

    def _status(
        self,
        tick: _Tick,
        found: _Outcome,
        code: QPStatusCode,
        binding: tuple[str, ...],
        data: tuple,
    ) -> QPStatus:
        rows = self._rows
        if len(rows) == 1:
            active, min_clear = rows[0].last_active, rows[0].last_min_distance
        else:
            active = sum(r.last_active for r in rows)
            min_clear = min((r.last_min_distance for r in rows), default=math.inf)
        res = found.result
        message = res.message
        if len(tick.stages) > 1:
            message = f"{message} [{' > '.join(tick.stages)}]"
        if binding:
            message += f"; task relaxed by: {'; '.join(binding)}"
        if not found.check.safe:
            message += f"; clearance not kept: {found.check.min_distance:.4g} m after the step"
        return QPStatus(
            code=code,
            solve=res.status,
            solver=found.solver,
            iterations=tick.iterations,
            solve_seconds=time.perf_counter() - tick.start,
            active_rows=active,
            min_clearance=min_clear,
            step_clearance=found.check.min_distance,
            resolves=max(0, tick.solves - 1),
            stages=tuple(tick.stages),
            budget_spent=tick.late(),
            message=message,
            binding=binding,
            data=StatusData(*data),
        )


_BINDING_ABS, _BINDING_REL = 1e-9, 1e-6
"""A bound or a row counts as binding within ``_BINDING_ABS + _BINDING_REL |value|`` of it."""


@kernel((F1, A1, A1))
def _joints_at_bounds(qdot, lower, upper) -> IntArray:
    """Joints whose ``qdot`` lies at ``lower`` or ``upper``: the status's binding limits."""
    found = np.empty(qdot.shape[0], dtype=np.int64)
    count = 0
    for j in range(qdot.shape[0]):
        tol = _BINDING_ABS + _BINDING_REL * abs(qdot[j])
        if qdot[j] <= lower[j] + tol or qdot[j] >= upper[j] - tol:
            found[count] = j
            count += 1
    return found[:count].copy()


@kernel((F2, A1, F1))
def _tight_rows(G, h, qdot) -> int:
    """How many rows in use (finite ``h``) hold ``G qdot <= h`` with equality: the status's."""
    count = 0
    for r in range(G.shape[0]):
        if not math.isfinite(h[r]):
            continue
        lhs = row_dot(G, r, qdot, qdot.shape[0])
        if lhs >= h[r] - _BINDING_ABS - _BINDING_REL * abs(h[r]):
            count += 1
    return count


def _finite(res: BackendResult) -> BackendResult:
    """A solution holding NaN or inf is a failed solve (so it can never become a command)."""
    if res.x is None or all_finite(res.x):
        return res
    return BackendResult(None, SolveStatus.FAILED, res.iterations, res.seconds, "non-finite")
