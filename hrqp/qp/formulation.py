"""The control tick as a quadratic program: the sparse formulation and a dense reference.

Decision variables ``z = [qdot (nv), s+ (m), s- (m)]`` with the task slack ``s = s+ - s-``:

    minimise    1/2 ||qdot + null_gain g||^2 + rho 1^T (s+ + s-) + W/2 (||s+||^2 + ||s-||^2)
    subject to  J qdot + s+ - s- = xdot                 (m task rows, the auxiliary variables)
                lower <= qdot <= upper                   (nv box rows: position/velocity/accel)
                s+ >= 0,  s- >= 0                        (2m rows)
                G qdot <= h                              (K clearance rows, fixed K)

Every matrix is stored in the form ``l <= A z <= u`` (OSQP's), with the Hessian diagonal
``P = diag(1, ..., 1, W, ..., W)``. ``A`` has ``(m + 1 + K) nv + 4m`` nonzeros, so the QP grows
as O(N). Without the slack (``s = 0``) the minimiser with inactive bounds is eq. 11 exactly,
``qdot = J+ xdot - null_gain (I - J+ J) g``; the exact L1 term keeps ``s = 0`` whenever the task is
feasible with a multiplier below ``rho`` (see docs/qp.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["QPProblem", "SparseFormulation", "dense_problem"]

INFINITY = 1e30
"""Bounds at or beyond this magnitude are infinite (OSQP's ``OSQP_INFTY``)."""

PREFIX_COPY_MIN = 4096
"""Size ``nv K`` of the general-row block from which :meth:`SparseFormulation.fill` copies only
the rows up to the last one in use (below it, finding that row costs more than it saves)."""


@dataclass
class QPProblem:
    """A QP ``min 1/2 z^T P z + q^T z  s.t.  l <= A z <= u`` in one container.

    Attributes
    ----------
    P
        ``(nz, nz)`` Hessian (sparse CSC or dense).
    q
        ``(nz,)`` linear cost.
    A
        ``(nc, nz)`` constraint matrix (sparse CSC or dense).
    l, u
        ``(nc,)`` bounds; ``l == u`` marks an equality row, ``+-inf`` (or ``+-1e30``) a free side.
    nv
        Number of joint-velocity variables (the first ``nv`` entries of ``z``).
    """

    P: sp.csc_matrix | FloatArray
    q: FloatArray
    A: sp.csc_matrix | FloatArray
    l: FloatArray  # noqa: E741 - OSQP's name
    u: FloatArray
    nv: int

    def dense(self) -> QPProblem:
        """The same problem with dense matrices and true infinities."""
        to = lambda M: M.toarray() if sp.issparse(M) else np.asarray(M, dtype=float)  # noqa: E731
        inf = np.inf
        return QPProblem(
            to(self.P),
            self.q.copy(),
            to(self.A),
            np.where(self.l <= -INFINITY, -inf, self.l),
            np.where(self.u >= INFINITY, inf, self.u),
            self.nv,
        )

    def to_qpsolvers(self, *, sparse: bool = True) -> object:
        """The problem as a :class:`qpsolvers.Problem`.

        Equality rows go to ``A, b``, rows with one positive entry to ``lb, ub``, the other rows
        to ``G z <= h`` (two rows for a two-sided one).
        """
        from qpsolvers import Problem

        A = sp.csr_matrix(self.A)
        l = np.where(self.l <= -INFINITY, -np.inf, self.l)  # noqa: E741
        u = np.where(self.u >= INFINITY, np.inf, self.u)
        nz = A.shape[1]
        counts = np.diff(A.indptr)
        eq = l == u
        unit = (counts == 1) & ~eq
        unit_col = np.zeros(A.shape[0], dtype=np.int64)
        unit_val = np.zeros(A.shape[0])
        unit_col[unit] = A.indices[A.indptr[:-1][unit]]
        unit_val[unit] = A.data[A.indptr[:-1][unit]]
        unit &= unit_val > 0
        lb, ub = np.full(nz, -np.inf), np.full(nz, np.inf)
        rows = np.flatnonzero(unit)
        np.maximum.at(lb, unit_col[rows], l[rows] / unit_val[rows])
        np.minimum.at(ub, unit_col[rows], u[rows] / unit_val[rows])
        other = ~eq & ~unit
        up = other & np.isfinite(u)
        lo = other & np.isfinite(l)
        G = sp.vstack([A[up], -A[lo]], format="csc")
        h = np.concatenate([u[up], -l[lo]])
        P = sp.csc_matrix(self.P)
        Aeq = sp.csc_matrix(A[eq])
        if not sparse:
            P, G, Aeq = P.toarray(), G.toarray(), Aeq.toarray()
        return Problem(
            P,
            self.q.copy(),
            G if h.size else None,
            h if h.size else None,
            Aeq if eq.any() else None,
            l[eq] if eq.any() else None,
            lb,
            ub,
        )


def _pattern(n: int, m: int, k: int, e: int) -> tuple[IntArray, IntArray]:
    """CSC row indices and column pointers of ``A``.

    ``n`` joints, ``m`` task rows, ``k`` general rows, ``e`` row slacks: each joint column
    holds its task rows, its box row and the general rows; each slack column two entries.
    """
    per_col = m + 1 + k
    qdot_rows = np.empty((n, per_col), dtype=np.int64)
    qdot_rows[:, :m] = np.arange(m)
    qdot_rows[:, m] = m + np.arange(n)
    qdot_rows[:, m + 1 :] = m + n + 2 * m + np.arange(k)
    # Slack columns: s+_i in rows (i, m+n+i) with (+1, +1); s-_i in (i, m+n+m+i), (-1, +1).
    sp_rows = np.column_stack([np.arange(m), m + n + np.arange(m)])
    sn_rows = np.column_stack([np.arange(m), m + n + m + np.arange(m)])
    # Row slacks: sigma_r in rows (general row r, its bound row) with (-1, +1).
    first = m + n + 2 * m
    sr_rows = np.column_stack([first + np.arange(e), first + k + np.arange(e)])
    indices = np.concatenate([qdot_rows.ravel(), sp_rows.ravel(), sn_rows.ravel(), sr_rows.ravel()])
    indptr = np.concatenate(
        [np.arange(n + 1) * per_col, n * per_col + 2 * np.arange(1, 2 * m + e + 1)]
    ).astype(np.int64)
    return indices, indptr


class SparseFormulation:
    """Persistent storage of the sparse QP: the CSC pattern is built once, each tick writes values.

    Parameters
    ----------
    nv
        Number of joints.
    task_dim
        Task dimension ``m``.
    n_rows
        Fixed number ``K`` of general inequality rows (clearance); unused rows are zero with an
        infinite upper bound, so the sparsity pattern never changes.
    slack_weight
        ``W`` of the quadratic slack term ((rad/s)^2 per (m/s)^2).
    row_penalty
        ``(rho_r, W_r)``: give every general row a slack ``sigma >= 0``
        (``G qdot - sigma <= h``) with the cost ``rho_r sigma + W_r / 2 sigma^2``: the elastic
        form, feasible whatever ``h`` is, and equal to the hard rows whenever they can be met
        with multipliers below ``rho_r``. ``None``: hard rows.

    Notes
    -----
    Column ``j < nv`` of ``A`` holds rows ``0..m-1`` (``J[:, j]``), ``m + j`` (box, 1) and the
    ``K`` clearance rows; its values are the row ``j`` of the ``(nv, m + 1 + K)`` array
    :attr:`column_block`, a view into :attr:`A_data`, so writing ``J.T`` and ``G.T`` into that
    block updates the matrix in place. The elastic form appends the ``K`` row slacks to ``z``
    (each in its row, ``-1``, and in its own bound row ``sigma >= 0``, ``+1``).

    :attr:`normals` holds the same ``J`` and ``G`` row by row, ``(m + K, nv)``, for the
    active-set steps (:mod:`hrqp.qp.active_set`), whose loops run along a constraint. In a
    large block its rows past the last used one are not written and may hold an earlier
    tick's values: they are unused (``h = +inf``), and the steps never read them.

    :meth:`fill` and :meth:`write_rows` write ``normals`` only; the transposed copy into the
    column block, strided and most of the writing at large ``nv``, is made when ``A`` is
    next read (:attr:`A_data`, :attr:`column_block`): the active-set steps answer most ticks
    without OSQP, which alone reads ``A``.
    """

    def __init__(
        self,
        nv: int,
        task_dim: int,
        n_rows: int,
        slack_weight: float,
        row_penalty: tuple[float, float] | None = None,
    ) -> None:
        n, m, k = int(nv), int(task_dim), int(n_rows)
        self.nv, self.m, self.k = n, m, k
        self.elastic = row_penalty is not None
        e = k if self.elastic else 0  # row slacks
        self.nz = n + 2 * m + e
        self.nc = m + n + 2 * m + k + e
        self.box_rows = slice(m, m + n)
        self.slack_rows = slice(m + n, m + n + 2 * m)
        self.clearance_rows = slice(m + n + 2 * m, m + n + 2 * m + k)
        self.row_slack_rows = slice(m + n + 2 * m + k, self.nc)
        per_col = m + 1 + k
        self.indices, self.indptr = _pattern(n, m, k, e)
        self._A_data = np.zeros(self.indices.size)
        self._column_block = self._A_data[: n * per_col].reshape(n, per_col)
        self._column_block[:, m] = 1.0
        tail = self._A_data[n * per_col :].reshape(2 * m + e, 2)
        tail[:m] = [1.0, 1.0]
        tail[m : 2 * m] = [-1.0, 1.0]
        tail[2 * m :] = [-1.0, 1.0]
        self._jac_block = self._column_block[:, :m]  # J.T
        self._row_block = self._column_block[:, m + 1 :]  # G.T
        self._stale = False  # normals hold values the column block does not yet
        # The same normals row by row, for the active-set steps (their loops run along a
        # constraint; the column block is OSQP's, strided that way).
        self.normals = np.zeros((m + k, n))
        self._row_normals = self.normals[m:]
        rho_r, w_r = row_penalty if self.elastic else (0.0, 0.0)
        self.P_diag = np.concatenate(
            [np.ones(n), np.full(2 * m, float(slack_weight)), np.full(e, float(w_r))]
        )
        self.q = np.zeros(self.nz)
        self.q[n + 2 * m :] = rho_r
        # l and u are the rows of one (2, nc) array, so that the box (both sides) is one (2, nv)
        # view, box, that a single ufunc call can write (QPController does).
        self._lu = np.empty((2, self.nc))
        self.l, self.u = self._lu
        self.l[self.slack_rows], self.u[self.slack_rows] = 0.0, INFINITY
        self.l[self.clearance_rows], self.u[self.clearance_rows] = -INFINITY, INFINITY
        self.l[self.row_slack_rows], self.u[self.row_slack_rows] = 0.0, INFINITY
        self._rows_upper = self.u[self.clearance_rows]  # a view: h of the general rows
        self._base = m + n  # task and box rows: the rows before the slack rows
        # Views that fill and the active-set guess use every tick, made once.
        self.gradient_term = self.q[:n]
        self.box = self._lu[:, m : m + n]
        self.box_lower, self.box_upper = self.box
        self._task = self._lu[:, :m]  # l and u of the task rows: both xdot
        self._slack_cost = self.q[n : n + 2 * m]
        self._rho: float | None = None  # the rho in _slack_cost (fill is its only writer)
        # Large blocks: fill copies only the rows up to the last one in use (the transposed copy
        # into the strided block is most of fill's cost at large N) and zeroes those it wrote
        # before; rows from _written on are zero, rows of normals from _rows_end on unused.
        self._prefix_copy = n * k >= PREFIX_COPY_MIN
        self._written = k
        self._rows_end = k

    @property
    def A_data(self) -> FloatArray:  # noqa: N802 (the matrix is A, as in OSQP)
        """The values of ``A`` in CSC order (the pattern's :attr:`indices`, :attr:`indptr`)."""
        self._sync_columns()
        return self._A_data

    @property
    def column_block(self) -> FloatArray:
        """``(nv, m + 1 + K)``: column ``j``'s values ``[J[:, j], 1, G[:, j]]``, a view of A."""
        self._sync_columns()
        return self._column_block

    @property
    def row_block(self) -> FloatArray:
        """``G.T`` as ``A`` stores it, ``(nv, K)`` (zero past the last used row, large blocks)."""
        self._sync_columns()
        return self._row_block

    def _sync_columns(self) -> None:
        """Copy ``normals`` into the column block, transposed, if it changed since."""
        if not self._stale:
            return
        self._stale = False
        self._jac_block[...] = self.normals[: self.m].T
        end = self._rows_end
        if end:
            self._row_block[:, :end] = self._row_normals[:end].T
        if self._written > end:
            self._row_block[:, end : self._written] = 0.0
        self._written = end

    def fill(
        self,
        jacobian: FloatArray,
        xdot: FloatArray,
        gradient_term: FloatArray,
        rho: float,
        lower: FloatArray,
        upper: FloatArray,
        rows: FloatArray | None,
        rows_upper: FloatArray | None,
    ) -> None:
        """Write one tick's data in place.

        Parameters
        ----------
        jacobian
            ``(m, nv)`` task Jacobian ``J`` (m/rad).
        xdot
            ``(m,)`` commanded task velocity (m/s).
        gradient_term
            ``(nv,)`` ``null_gain * grad V`` (rad/s): the linear cost of ``qdot``;
            :attr:`gradient_term` itself when the caller writes it there (before or after).
        rho
            L1 slack weight (rad^2/s^2 per m/s).
        lower, upper
            ``(nv,)`` joint-velocity box (rad/s); :attr:`box_lower` and :attr:`box_upper`
            themselves when the box was written there already (within ``+-INFINITY``).
        rows, rows_upper
            ``(K, nv)`` and ``(K,)`` general rows ``G qdot <= h`` (or ``None`` when ``K = 0``).
            A row with ``h = +inf`` is unused and zero (the RowLimit contract); past the last
            used row a large block (``nv K >=`` :data:`PREFIX_COPY_MIN`) stores zeros for it
            whatever ``rows`` holds (the same QP).

        Notes
        -----
        ``fill`` owns the data: it skips writes of values it wrote last time and knows to be
        unchanged (``rho``, the zero rows of a large block).
        """
        self.normals[: self.m] = jacobian
        self._stale = True
        if gradient_term is not self.gradient_term:
            self.gradient_term[...] = gradient_term
        if rho != self._rho:  # constant in a controller: written once
            self._slack_cost[...] = rho
            self._rho = rho
        self._task[...] = xdot
        if lower is not self.box_lower:  # (the controller may have written the box itself)
            np.maximum(lower, -INFINITY, out=self.box_lower)
        if upper is not self.box_upper:
            np.minimum(upper, INFINITY, out=self.box_upper)
        if self.k:
            self.write_rows(rows, rows_upper)

    def scale_demand(self, factor: float) -> None:
        """Scale the tick's demands, the task velocity and the null-space term, by ``factor``.

        The box and the rows stay as they are (the controller's travel cap).
        """
        self.gradient_term *= factor
        self._task *= factor

    def write_rows(self, rows: FloatArray, rows_upper: FloatArray) -> None:
        """Write the general rows ``G qdot <= h`` alone (after a post-step correction).

        A row with ``h = +inf`` is unused and zero (the RowLimit contract); past the last used
        row a large block (``nv K >=`` :data:`PREFIX_COPY_MIN`) stores zeros for it whatever
        ``rows`` holds (the same QP).
        """
        h = self._rows_upper
        np.minimum(rows_upper, INFINITY, out=h)
        if self._prefix_copy:
            used = (h < INFINITY).nonzero()[0]
            end = int(used[-1]) + 1 if used.size else 0
            if end:
                self._row_normals[:end] = rows[:end]
        else:
            end = self.k
            self._row_normals[...] = rows
        self._rows_end = end
        self._stale = True

    def used_rows(self) -> IntArray:
        """Indices (within the ``K`` general rows) of the rows with a finite upper bound.

        The others read ``-inf <= G_i qdot <= +inf``: no constraint at all, so a QP without
        them is the same problem.
        """
        return (self._rows_upper < INFINITY).nonzero()[0]

    def compact_into(self, other: SparseFormulation, rows: IntArray) -> None:
        """Write this tick's data into ``other``, which holds only the general ``rows``.

        ``other`` must have the same ``nv``, ``m`` and slack weight, and ``K = len(rows)``, and
        ``rows`` must be sorted and distinct (as :meth:`used_rows` returns them); the result
        states the same QP when the rows left out are unused (:meth:`used_rows`).
        """
        m = self.m
        columns = self.column_block
        other._column_block[:, : m + 1] = columns[:, : m + 1]
        k = other.k
        if k:
            if rows[k - 1] == k - 1:  # the first k rows (sorted, distinct): plain slices
                other._row_block[...] = columns[:, m + 1 : m + 1 + k]
                other._rows_upper[...] = self._rows_upper[:k]
            else:
                other._row_block[...] = columns[:, m + 1 + rows]
                other._rows_upper[...] = self._rows_upper[rows]
        other.q[:] = self.q
        base = self._base
        other.l[:base] = self.l[:base]
        other.u[:base] = self.u[:base]

    def problem(self) -> QPProblem:
        """A copy of the current data as a :class:`QPProblem` (sparse)."""
        A = sp.csc_matrix((self.A_data.copy(), self.indices, self.indptr), shape=(self.nc, self.nz))
        return QPProblem(
            sp.diags(self.P_diag, format="csc"),
            self.q.copy(),
            A,
            self.l.copy(),
            self.u.copy(),
            self.nv,
        )


def dense_problem(
    jacobian: FloatArray,
    xdot: FloatArray,
    gradient_term: FloatArray,
    rho: float,
    slack_weight: float,
    lower: FloatArray,
    upper: FloatArray,
    rows: FloatArray | None = None,
    rows_upper: FloatArray | None = None,
) -> QPProblem:
    """The reference formulation, assembled block by block with dense arrays.

    It states the same QP as :class:`SparseFormulation` written the obvious way, so the tests can
    check the in-place sparse assembly against it. Arguments as in :meth:`SparseFormulation.fill`.
    """
    m, n = jacobian.shape
    rows = np.zeros((0, n)) if rows is None else np.asarray(rows, dtype=float)
    rows_upper = np.zeros(0) if rows_upper is None else np.asarray(rows_upper, dtype=float)
    k = rows.shape[0]
    eye_m, zero_nm, zero_km = np.eye(m), np.zeros((n, m)), np.zeros((k, m))
    A = np.block(
        [
            [jacobian, eye_m, -eye_m],
            [np.eye(n), zero_nm, zero_nm],
            [np.zeros((2 * m, n)), np.eye(2 * m)],
            [rows, zero_km, zero_km],
        ]
    )
    l = np.concatenate([xdot, lower, np.zeros(2 * m), np.full(k, -np.inf)])  # noqa: E741
    u = np.concatenate([xdot, upper, np.full(2 * m, np.inf), rows_upper])
    P = np.diag(np.concatenate([np.ones(n), np.full(2 * m, float(slack_weight))]))
    q = np.concatenate([gradient_term, np.full(2 * m, float(rho))])
    return QPProblem(P, q, A, l, u, n)
