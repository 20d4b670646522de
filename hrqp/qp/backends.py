"""QP backends: persistent OSQP and Clarabel workspaces, and any qpsolvers solver per call.

The persistent backends set their solver up once, on the first tick, from the fixed sparsity
pattern of :class:`~hrqp.qp.formulation.SparseFormulation`; later ticks only write new values
(OSQP's ``update(q, l, u, Ax)``, Clarabel's ``update(q, A, b)``), so the symbolic factorisation
and the ~0.5 ms setup of ``qpsolvers.solve_qp`` stay out of the hot path. OSQP keeps one such
workspace per number of general rows in use (the unused ones, ``h = +inf``, are left out), and is
called only when the exact active-set steps from the last tick's binding set
(:class:`~hrqp.qp.active_set.ActiveSetSolver`) do not settle within their iteration budget.
"""

from __future__ import annotations

import enum
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from hrqp._validation import integer
from hrqp.errors import SolverError
from hrqp.qp.active_set import INFEASIBLE as INFEASIBLE_ROWS
from hrqp.qp.active_set import OVER_BUDGET, ActiveSetSolver
from hrqp.qp.formulation import INFINITY, SparseFormulation

FloatArray = NDArray[np.float64]

__all__ = [
    "CLARABEL_SETTINGS",
    "OSQP_REFINE_EPS",
    "OSQP_SETTINGS",
    "BackendResult",
    "ClarabelBackend",
    "OSQPBackend",
    "QPBackend",
    "QpsolversBackend",
    "SolveStatus",
    "make_backend",
]

OSQP_MAX_ITER = 4000
"""Iterations one tick may spend in OSQP, the re-solve after a failed polish included."""

OSQP_SETTINGS: dict[str, Any] = {
    "eps_abs": 1e-4,
    "eps_rel": 1e-4,
    "polishing": True,
    "polish_refine_iter": 3,
    "warm_starting": True,
    "check_termination": 10,
    "scaling": 1,
    "max_iter": OSQP_MAX_ITER,
    "verbose": False,
}
"""What :class:`OSQPBackend` ships with. Polishing solves the KKT system of the active set that
the ADMM identified, so a polished solution is exact to ~1e-12; 1e-4 is loose enough to be
cheap and tight enough to identify the active set. When polishing fails, the backend re-solves,
warm-started, at :data:`OSQP_REFINE_EPS` (see docs/qp.md for the measured costs)."""

OSQP_REFINE_EPS = 1e-8
"""ADMM tolerance of the fallback re-solve after a failed polish (bounds the error to ~1e-7)."""

CLARABEL_SETTINGS: dict[str, Any] = {"verbose": False, "presolve_enable": False}
"""What :class:`ClarabelBackend` ships with: Clarabel's defaults (gap and feasibility tolerances
1e-8) with presolve off, since presolve would make data updates impossible."""


class SolveStatus(enum.Enum):
    """Outcome of one backend solve."""

    SOLVED = "solved"
    INACCURATE = "solved_inaccurate"
    INFEASIBLE = "infeasible"
    BUDGET = "budget_spent"
    """The iteration or time budget ran out before a solution was found."""
    FAILED = "failed"


class BackendResult(NamedTuple):
    """Primal solution ``x`` (``None`` unless solved), status, iterations, seconds, message."""

    x: FloatArray | None
    status: SolveStatus
    iterations: int
    seconds: float
    message: str


class QPBackend(ABC):
    """Solves the current data of a :class:`SparseFormulation`."""

    name: str

    checks_finite: bool = False
    """Whether :meth:`solve` itself turns a non-finite solution into a failed solve (then the
    controller does not check it a second time)."""

    @abstractmethod
    def solve(self, form: SparseFormulation) -> BackendResult:
        """Solve the QP whose data ``form`` holds now, within the backend's budget."""

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Forget warm-start data and workspaces (the next solve sets up again)."""

    def set_time_limit(self, seconds: float) -> None:  # noqa: B027 - optional hook
        """Stop any one solve after ``seconds`` of wall time (backends that can)."""

    def set_iteration_limit(self, iterations: int | None) -> None:  # noqa: B027 - optional hook
        """Stop the next solves after ``iterations`` (``None``: the backend's own budget)."""


def _validate_osqp_settings(osqp: Any, settings: Mapping[str, Any]) -> None:
    """Refuse unknown settings and values OSQP rejects, at construction (a one-variable QP)."""
    try:
        one = sp.csc_matrix(np.ones((1, 1)))
        osqp.OSQP().setup(one, np.zeros(1), one, -np.ones(1), np.ones(1), **settings)
    except Exception as exc:  # ValueError, TypeError, OSQP's own errors
        raise SolverError(f"OSQP rejected solver_settings {dict(settings)}: {exc}") from exc


class _OSQPWorkspace:
    """One OSQP workspace for a QP with ``k`` general rows, and its compact data buffer."""

    __slots__ = ("form", "max_iter", "solver")

    def __init__(self, form: SparseFormulation | None, solver: Any, max_iter: int) -> None:
        self.form = form  # None: the full formulation itself (all K rows)
        self.solver = solver  # the osqp.OSQP object
        self.max_iter = max_iter  # its max_iter setting now


class OSQPBackend(QPBackend):
    """Persistent OSQP workspaces, updated in place and warm-started each tick.

    The general (clearance) rows with ``h = +inf`` constrain nothing, so each tick solves the QP
    of the rows in use only: one workspace per number ``k`` of used rows (set up the first time
    that ``k`` occurs; the pattern of ``k`` dense rows does not depend on which rows they are).
    Unused rows are dense over the joints and would otherwise stay in every factorisation and
    iteration (docs/qp.md gives the costs).

    Parameters
    ----------
    settings
        OSQP settings overriding :data:`OSQP_SETTINGS`.
    refine_eps
        Tolerance of the re-solve after a failed polish (only with ``polishing``).
    reset_rho
        Set rho back to its initial value after a solve in which adaptive rho changed it (the
        next tick's active set is usually the one rho started from; see docs/qp.md).
    compact
        Solve with the used general rows only (default); ``False``: one workspace with all ``K``.
    active_set
        First solve each tick by exact primal-dual active-set steps from the last solution's
        binding set (:class:`~hrqp.qp.active_set.ActiveSetSolver`), and call OSQP only if they
        do not settle within their budget (default); ``False``: OSQP every tick.

    Attributes
    ----------
    active_set
        The :class:`~hrqp.qp.active_set.ActiveSetSolver` (``None`` when off); its ``accepted``
        and ``rejected`` count the ticks it answered and those it left to OSQP.
    """

    name = "osqp"
    checks_finite = True

    def __init__(
        self,
        settings: Mapping[str, Any] | None = None,
        refine_eps: float = OSQP_REFINE_EPS,
        reset_rho: bool = True,
        compact: bool = True,
        active_set: bool = True,
    ) -> None:
        import osqp

        self._osqp = osqp
        self.settings = {**OSQP_SETTINGS, **(settings or {})}
        _validate_osqp_settings(osqp, self.settings)
        self.compact = bool(compact)
        self._spaces: dict[int, _OSQPWorkspace] = {}
        self._last: _OSQPWorkspace | None = None
        # Last solution and its rows (indices into K), to warm-start a switch; its duals are
        # read from the last workspace only then (they stay there until it solves again).
        self._x: FloatArray | None = None
        self._y: FloatArray | None = None
        self._rows: NDArray[np.intp] | None = None
        self.active_set = ActiveSetSolver() if active_set else None
        self._active_answered = False  # whether the active-set steps answered the last tick
        self._eps = (self.settings["eps_abs"], self.settings["eps_rel"])
        self._refine_eps = float(refine_eps)
        self._refine = bool(self.settings.get("polishing")) and self._refine_eps < min(self._eps)
        self._warm = bool(self.settings.get("warm_starting", True))
        self._rho = float(self.settings.get("rho", 0.1))
        self._reset_rho = bool(self.settings.get("adaptive_rho", True)) and reset_rho
        self._max_iter = int(self.settings["max_iter"])
        self._limit = self._max_iter  # the next solves' budget (set_iteration_limit)
        self._time_limit = float(self.settings.get("time_limit", 1e10))
        codes = osqp.SolverStatus
        self._codes = {
            int(codes.OSQP_SOLVED): SolveStatus.SOLVED,
            int(codes.OSQP_SOLVED_INACCURATE): SolveStatus.INACCURATE,
            int(codes.OSQP_PRIMAL_INFEASIBLE): SolveStatus.INFEASIBLE,
            int(codes.OSQP_PRIMAL_INFEASIBLE_INACCURATE): SolveStatus.INFEASIBLE,
            int(codes.OSQP_MAX_ITER_REACHED): SolveStatus.BUDGET,
            int(codes.OSQP_TIME_LIMIT_REACHED): SolveStatus.BUDGET,
        }
        self._usable = {int(codes.OSQP_SOLVED), int(codes.OSQP_SOLVED_INACCURATE)}
        self._solved = int(codes.OSQP_SOLVED)
        # Messages by (status, polish status): built once, not formatted every tick.
        self._messages: dict[tuple[int, int, bool], str] = {}

    def set_time_limit(self, seconds: float) -> None:
        """OSQP's ``time_limit`` for every workspace (setup included in a first solve)."""
        if seconds == self._time_limit:
            return
        self._time_limit = float(seconds)
        if self.active_set is not None:
            self.active_set.time_limit = self._time_limit
        self.settings["time_limit"] = self._time_limit
        for space in self._spaces.values():
            space.solver.update_settings(time_limit=self._time_limit)

    def set_iteration_limit(self, iterations: int | None) -> None:
        """OSQP's ``max_iter`` for the next solves, at most the settings' (``None``: theirs).

        The re-solve after a failed polish shares it, as it shares ``max_iter``.

        Raises
        ------
        ParameterError
            ``iterations`` is not ``None`` or an integer >= 1.
        """
        if iterations is None:
            self._limit = self._max_iter
            return
        self._limit = min(integer(iterations, "iterations", 1), self._max_iter)

    @property
    def duals(self) -> FloatArray | None:
        """The last OSQP solution's duals (its constraints: the rows in use), or ``None``."""
        return self._y

    @property
    def workspaces(self) -> int:
        """Number of OSQP workspaces set up (one per number of used rows seen)."""
        return len(self._spaces)

    def reset(self) -> None:
        """Drop the workspaces."""
        self._spaces.clear()
        self._last = None
        self._x = self._y = self._rows = None
        self._active_answered = False
        if self.active_set is not None:
            self.active_set.clear()

    def _workspace(
        self, form: SparseFormulation, rows: NDArray[np.intp]
    ) -> tuple[_OSQPWorkspace, SparseFormulation, bool]:
        """The workspace for ``rows``, its data written; whether it was set up just now."""
        k = int(rows.size)
        space = self._spaces.get(k)
        if space is None:
            sub = None
            if k != form.k:
                sub = SparseFormulation(form.nv, form.m, k, 1.0)
                sub.P_diag[:] = form.P_diag
                sub.l[sub.clearance_rows] = -INFINITY
                form.compact_into(sub, rows)
            data = form if sub is None else sub
            solver = self._osqp.OSQP()
            A = sp.csc_matrix((data.A_data, data.indices, data.indptr), shape=(data.nc, data.nz))
            P = sp.diags(data.P_diag, format="csc")
            solver.setup(P, data.q, A, data.l, data.u, **self.settings)
            space = self._spaces[k] = _OSQPWorkspace(sub, solver, self._max_iter)
            return space, data, True
        if space.form is None:
            return space, form, False
        form.compact_into(space.form, rows)
        return space, space.form, False

    def _update_prefix(self, form: SparseFormulation, space: _OSQPWorkspace) -> None:
        """Write the data of the first ``k`` general rows straight from ``form``.

        ``q`` is the same, and with the rows ``0..k-1`` in use the compact ``l`` and ``u`` are
        the first entries of ``form``'s (the general rows come last); only ``A`` is gathered.
        """
        sub = space.form
        # Column j of the compact A is the first m + 1 + k entries of column j of form's A
        # (the slack columns never change).
        sub.column_block[...] = form.column_block[:, : sub.column_block.shape[1]]
        nc = sub.nc
        space.solver.update(q=form.q, l=form.l[:nc], u=form.u[:nc], Ax=sub.A_data)

    def solve(self, form: SparseFormulation) -> BackendResult:
        """Solve ``form``'s QP: active-set steps first, OSQP (set up on first use) if need be."""
        start = time.perf_counter()
        if self.active_set is not None:
            answered = self._solve_active_set(form, start)
            if answered is not None:
                return answered
        rows = form.used_rows() if self.compact and not form.elastic else np.arange(form.k)
        space = self._write(form, rows)
        self._warm_start(form, space, rows)
        if space.max_iter != self._limit:
            space.solver.update_settings(max_iter=self._limit)
            space.max_iter = self._limit
        try:
            result = space.solver.solve(raise_error=False)
        except Exception as exc:  # the C library's own error types
            self._forget()
            return BackendResult(None, SolveStatus.FAILED, 0, time.perf_counter() - start, str(exc))
        info = result.info
        code, polish = int(info.status_val), int(info.status_polish)
        iterations = int(info.iter)
        refined = self._refine and polish != 1 and code in self._usable
        if refined:
            result, code, polish, iterations = self._refine_solve(space, result, iterations)
            info = result.info
        if self._reset_rho and info.rho_updates:
            # Adaptive rho tuned itself to this tick's active set; a value that sticks slows
            # the next ticks down (a median 2.5 times the iterations), so restart.
            space.solver.update_settings(rho=self._rho)
        x, status = self._solution(form, rows, result, code)
        message = self._message(info, code, polish, refined)
        if status is SolveStatus.FAILED and x is None and code in self._usable:
            message = "non-finite solution"
        return BackendResult(x, status, iterations, time.perf_counter() - start, message)

    def _solve_active_set(self, form: SparseFormulation, start: float) -> BackendResult | None:
        """The active-set steps' answer: a solution, an infeasibility certificate, or none."""
        active = self.active_set
        x = active.solve(form)
        seconds = time.perf_counter() - start
        if x is None and active.status == INFEASIBLE_ROWS:
            # A certificate: no step could meet a violated row (OSQP would take its whole
            # budget to say the same).
            message = "infeasible (active set: a row no step can meet)"
            return BackendResult(None, SolveStatus.INFEASIBLE, active.iterations, seconds, message)
        if x is None:
            return None
        self._x = x
        self._active_answered = True
        message = "solved (active set, KKT verified)"
        return BackendResult(x, SolveStatus.SOLVED, active.iterations, seconds, message)

    def _write(self, form: SparseFormulation, rows: NDArray[np.intp]) -> _OSQPWorkspace:
        """The workspace for ``rows`` with this tick's data written into it."""
        k = rows.size
        space = self._spaces.get(k)
        if (
            space is not None
            and space.form is not None
            and (k == 0 or rows[k - 1] == k - 1)  # sorted and distinct: rows 0..k-1
        ):
            self._update_prefix(form, space)
            return space
        space, data, fresh = self._workspace(form, rows)
        if not fresh:
            space.solver.update(q=data.q, l=data.l, u=data.u, Ax=data.A_data)
        return space

    def _warm_start(
        self, form: SparseFormulation, space: _OSQPWorkspace, rows: NDArray[np.intp]
    ) -> None:
        """Start OSQP from the last tick's answer when the workspace does not hold it."""
        if self._warm and self._x is not None and self._x.shape[0] == form.nz:
            if self._active_answered:
                # The active-set steps answered last tick: start from that exact solution.
                space.solver.warm_start(x=self._x)
            elif space is not self._last:
                # Another workspace answered last tick: start from its solution (the duals of
                # rows present in both; a new row starts at 0).
                space.solver.warm_start(x=self._x, y=self._warm_duals(form, rows))
        self._active_answered = False
        self._last = space

    def _solution(
        self, form: SparseFormulation, rows: NDArray[np.intp], result: Any, code: int
    ) -> tuple[FloatArray | None, SolveStatus]:
        """The solve's usable, finite solution (kept for the next warm start), and its status."""
        status = self._codes.get(code, SolveStatus.FAILED)
        x = None
        if code in self._usable:
            x = result.x
            if not x.flags.owndata:  # a view of the workspace, which the next solve reuses
                x = x.copy()
            # One dot product catches NaN and inf (inf - inf and 0 * inf are NaN).
            if math.isfinite(x @ x):
                self._x, self._rows, self._y = x, rows, result.y.copy()
                if self.active_set is not None:
                    self.active_set.learn(form, rows, x, self._y)
            else:
                x, status = None, SolveStatus.FAILED
        if x is None:
            self._forget()
        return x, status

    def _message(self, info: Any, code: int, polish: int, refined: bool) -> str:
        """The solve in words (built once per outcome, not formatted every tick)."""
        message = self._messages.get((code, polish, refined))
        if message is None:
            # status_polish: 1 polished (exact on the active set), 0 not run, -1 failed.
            text = "solved" if code == self._solved else str(info.status)
            again = f", re-solved at eps {self._refine_eps:g}" if refined else ""
            message = self._messages[code, polish, refined] = f"{text} (polish {polish}{again})"
        return message

    def _forget(self) -> None:
        """After a failed solve: the next one warm-starts from the workspace's own iterates."""
        self._x = self._y = self._rows = self._last = None
        self._active_answered = False
        if self.active_set is not None and self.active_set.status != OVER_BUDGET:
            self.active_set.clear()

    def _refine_solve(
        self, space: _OSQPWorkspace, result: Any, spent: int
    ) -> tuple[Any, int, int, int]:
        """Finish a solve whose polish failed by the ADMM at a tight tolerance, in budget.

        The re-solve gets the iterations the first solve left of its budget (none left: the
        unpolished solution stands, reported inaccurate by OSQP's status). Returns the result,
        status and polish codes and the iterations of both solves together.
        """
        left = self._limit - spent
        if left <= 0:
            return result, int(self._osqp.SolverStatus.OSQP_SOLVED_INACCURATE), -1, spent
        solver, eps = space.solver, self._refine_eps
        solver.update_settings(eps_abs=eps, eps_rel=eps, max_iter=left)
        try:
            result = solver.solve(raise_error=False)
        finally:
            solver.update_settings(eps_abs=self._eps[0], eps_rel=self._eps[1], max_iter=self._limit)
        info = result.info
        code, polish = int(info.status_val), int(info.status_polish)
        if code == int(self._osqp.SolverStatus.OSQP_MAX_ITER_REACHED):
            # The budget ran out at the tight tolerance: the iterate still meets the loose one.
            code = int(self._osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
        return result, code, polish, spent + int(info.iter)

    def _warm_duals(self, form: SparseFormulation, rows: NDArray[np.intp]) -> FloatArray:
        """Last solution's duals rearranged for this tick's ``rows`` (0 for a new row)."""
        y_prev, prev = self._y, self._rows
        base = form.nc - form.k
        y = np.zeros(base + rows.size)
        y[:base] = y_prev[:base]
        if rows.size and prev is not None and prev.size:
            where = np.full(form.k, -1)
            where[prev] = np.arange(prev.size)
            src = where[rows]
            keep = src >= 0
            y[base:][keep] = y_prev[base + src[keep]]
        return y


class ClarabelBackend(QPBackend):
    """One persistent Clarabel workspace, its data updated in place each tick.

    Clarabel solves ``min 1/2 x^T P x + q^T x  s.t.  A x + s = b, s in K``. The rows of
    ``l <= A z <= u`` map to a zero cone (task equalities) and a nonnegative cone (the finite
    box sides, ``s >= 0``, the clearance rows) through a fixed signed row selection, so each tick
    is one gather of the OSQP-form values. An interior-point method cannot be warm-started;
    what is reused is the workspace and its symbolic factorisation.

    Parameters
    ----------
    settings
        Clarabel settings overriding :data:`CLARABEL_SETTINGS`.
    """

    name = "clarabel"
    checks_finite = True

    def __init__(self, settings: Mapping[str, Any] | None = None) -> None:
        import clarabel

        self._clarabel = clarabel
        self.settings = {**CLARABEL_SETTINGS, **(settings or {})}
        self._validate()
        self._solver: Any = None
        self._mask_l: NDArray[np.bool_] | None = None
        self._mask_u: NDArray[np.bool_] | None = None

    def reset(self) -> None:
        """Drop the workspace."""
        self._solver = None

    def set_time_limit(self, seconds: float) -> None:
        """Clarabel's ``time_limit`` (the workspace is set up again when it changes)."""
        if self.settings.get("time_limit") != seconds:
            self.settings["time_limit"] = float(seconds)
            self._solver = None

    def _settings(self) -> Any:
        settings = self._clarabel.DefaultSettings()
        for key, value in self.settings.items():
            setattr(settings, key, value)
        return settings

    def _validate(self) -> None:
        """Refuse unknown settings and values Clarabel rejects, at construction."""
        try:
            settings = self._settings()
            cl = self._clarabel
            one = sp.csc_matrix(np.ones((1, 1)))
            cl.DefaultSolver(one, np.zeros(1), one, np.ones(1), [cl.NonnegativeConeT(1)], settings)
        except Exception as exc:  # AttributeError, TypeError, its own errors
            raise SolverError(f"Clarabel rejected solver_settings {self.settings}: {exc}") from exc

    def _setup(self, form: SparseFormulation) -> None:
        cl = self._clarabel
        box_l, box_u = form.l[form.box_rows], form.u[form.box_rows]
        self._mask_l = box_l > -INFINITY
        self._mask_u = box_u < INFINITY
        m, n = form.m, form.nv
        box = np.arange(m, m + n)
        # Signed selection of OSQP-form rows: +row for "row <= u", -row for "-row <= -l".
        row_slacks = form.row_slack_rows.stop - form.row_slack_rows.start
        sel_rows = np.concatenate(
            [
                np.arange(m),
                box[self._mask_u],
                box[self._mask_l],
                np.arange(form.slack_rows.start, form.slack_rows.stop),
                np.arange(form.clearance_rows.start, form.clearance_rows.stop),
                np.arange(form.row_slack_rows.start, form.row_slack_rows.stop),
            ]
        )
        signs = np.concatenate(
            [
                np.ones(m + int(self._mask_u.sum())),
                -np.ones(int(self._mask_l.sum()) + 2 * m),
                np.ones(form.k),
                -np.ones(row_slacks),
            ]
        )
        select = sp.csr_matrix(
            (signs, (np.arange(sel_rows.size), sel_rows)), shape=(sel_rows.size, form.nc)
        )
        ids = sp.csc_matrix(
            (np.arange(1.0, form.A_data.size + 1), form.indices, form.indptr),
            shape=(form.nc, form.nz),
        )
        template = sp.csc_matrix(select @ ids)
        template.sort_indices()
        self._perm = np.abs(template.data).astype(np.int64) - 1
        self._sign = np.sign(template.data)
        self._n_nonneg = sel_rows.size - m
        self._shape = template.shape
        self._pattern = (template.indices.copy(), template.indptr.copy())
        A = sp.csc_matrix((self._a_data(form), *self._pattern), shape=self._shape)
        P = sp.diags(form.P_diag, format="csc")
        settings = self._settings()
        cones = [cl.ZeroConeT(m), cl.NonnegativeConeT(self._n_nonneg)]
        self._solver = cl.DefaultSolver(P, form.q, A, self._b(form), cones, settings)

    def _a_data(self, form: SparseFormulation) -> FloatArray:
        return self._sign * form.A_data[self._perm]

    def _b(self, form: SparseFormulation) -> FloatArray:
        m = form.m
        clear = form.u[form.clearance_rows]
        # An inactive clearance row is all zeros; 0 <= 1 keeps it harmless and finite.
        clear = np.where(clear >= INFINITY, 1.0, clear)
        return np.concatenate(
            [
                form.l[:m],
                form.u[form.box_rows][self._mask_u],
                -form.l[form.box_rows][self._mask_l],
                np.zeros(2 * m),
                clear,
                np.zeros(form.row_slack_rows.stop - form.row_slack_rows.start),
            ]
        )

    def solve(self, form: SparseFormulation) -> BackendResult:
        """Update the workspace with ``form``'s values and solve (setup on the first call)."""
        start = time.perf_counter()
        box_l, box_u = form.l[form.box_rows], form.u[form.box_rows]
        if (
            self._solver is None
            or ((box_l > -INFINITY) & ~self._mask_l).any()
            or ((box_u < INFINITY) & ~self._mask_u).any()
        ):
            self._setup(form)  # first tick, or a box side became finite: new cone sizes
        else:
            # A side that was finite and became infinite stays a (loose) finite row.
            b = self._b(form)
            np.clip(b, -INFINITY, 1e12, out=b)
            self._solver.update(q=form.q, A=self._a_data(form), b=b)
        try:
            res = self._solver.solve()
        except Exception as exc:  # the solver's own error types
            self._solver = None
            return BackendResult(None, SolveStatus.FAILED, 0, time.perf_counter() - start, str(exc))
        seconds = time.perf_counter() - start
        text = str(res.status)
        if text == "Solved":
            status = SolveStatus.SOLVED
        elif text.startswith("Almost"):
            status = SolveStatus.INFEASIBLE if "Infeasible" in text else SolveStatus.INACCURATE
        elif "Infeasible" in text:
            status = SolveStatus.INFEASIBLE
        elif text in ("MaxIterations", "MaxTime"):
            status = SolveStatus.BUDGET
        else:
            status = SolveStatus.FAILED
        x = np.asarray(res.x) if status in (SolveStatus.SOLVED, SolveStatus.INACCURATE) else None
        if x is not None and not np.isfinite(x).all():
            x, status = None, SolveStatus.FAILED
        return BackendResult(x, status, int(res.iterations), seconds, text)


class QpsolversBackend(QPBackend):
    """Any solver that qpsolvers knows, through ``qpsolvers.solve_problem`` (setup every tick).

    Parameters
    ----------
    solver
        qpsolvers backend name (``"daqp"``, ``"proxqp"``, ``"quadprog"``, ``"piqp"``, ...).
    settings
        Keyword arguments passed to the solver.

    Raises
    ------
    SolverError
        The solver is not installed.
    """

    def __init__(self, solver: str, settings: Mapping[str, Any] | None = None) -> None:
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise SolverError(
                f"QP solver {solver!r} is not installed; available: "
                f"{sorted(qpsolvers.available_solvers)}"
            )
        self._qpsolvers = qpsolvers
        self.name = solver
        self.settings = dict(settings or {})
        self._sparse = solver in qpsolvers.sparse_solvers

    def solve(self, form: SparseFormulation) -> BackendResult:
        """Build a :class:`qpsolvers.Problem` from ``form`` and solve it."""
        start = time.perf_counter()
        problem = form.problem().to_qpsolvers(sparse=self._sparse)
        try:
            sol = self._qpsolvers.solve_problem(problem, solver=self.name, **self.settings)
        except Exception as exc:  # a backend's own error types are not known in advance
            return BackendResult(None, SolveStatus.FAILED, 0, time.perf_counter() - start, str(exc))
        seconds = time.perf_counter() - start
        x = sol.x
        if not sol.found or x is None or not np.isfinite(x).all():
            return BackendResult(None, SolveStatus.FAILED, 0, seconds, "not found")
        return BackendResult(np.asarray(x, dtype=float), SolveStatus.SOLVED, 0, seconds, "found")


def make_backend(solver: str | QPBackend, settings: Mapping[str, Any] | None = None) -> QPBackend:
    """The backend for ``solver``: persistent for ``"osqp"`` and ``"clarabel"``, else qpsolvers.

    Raises
    ------
    SolverError
        Unknown or uninstalled solver.
    """
    if isinstance(solver, QPBackend):
        return solver
    if not isinstance(solver, str):
        raise SolverError(f"solver must be a name or a QPBackend, got {type(solver).__name__}")
    name = solver.lower()
    if name == "osqp":
        return OSQPBackend(settings)
    if name == "clarabel":
        return ClarabelBackend(settings)
    return QpsolversBackend(name, settings)
