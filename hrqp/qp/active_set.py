"""Exact solve of a tick's QP on the previous tick's active set, accepted only if KKT holds.

Between two control ticks the arm moves a little, so the set of binding constraints (clearance
rows, box sides) rarely changes. With that set and a zero task slack the QP of
:class:`~hrqp.qp.formulation.SparseFormulation` is an equality-constrained least-squares
problem in ``qdot`` (the Hessian of ``qdot`` is the identity):

    min 1/2 ||qdot + g||^2  s.t.  C qdot = r,  qdot_B = b_B,    C = [J; G_R],  r = [xdot; h_R],

whose solution is ``qdot_F = -g_F + C_F^T lam`` with ``(C_F C_F^T) lam = r - C_B b_B + C_F g_F``
(``F`` the free joints, ``B`` those at a box side, ``R`` the binding rows): one small
``(m + |R|)`` system instead of an ADMM run and a polish. The result is returned only if it
satisfies every KKT condition of the full QP to ``1e-9``: all box sides and rows (primal), the
signs of the row and box multipliers, and ``|lam_task| <= rho`` (then a zero slack is optimal,
see docs/qp.md). The QP is strictly convex, so such a point *is* its unique solution, the one
OSQP's polished answer approximates; any failed check leaves the tick to OSQP.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.linalg.lapack import dposv as _posv

from hrqp.qp.formulation import INFINITY, SparseFormulation

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]

__all__ = ["ActiveSetGuess"]

PRIMAL_TOL = 1e-9
"""Largest violation of a box side, a row or the equalities (rad/s, m/s) of an accepted point."""

DUAL_TOL = 1e-9
"""Largest wrong-signed multiplier, relative to ``1 + rho``, of an accepted point."""

ACTIVE_TOL = 1e-7
"""A constraint whose OSQP multiplier exceeds this (in magnitude) is taken as binding."""


class ActiveSetGuess:
    """The binding set of the last solution, and the exact solve of a new tick on it.

    Attributes
    ----------
    rows
        Indices (within the ``K`` general rows) of the binding rows, sorted.
    upper, lower
        ``(nv,)`` masks of the joints at their upper and lower box side.
    accepted, rejected
        How many :meth:`solve` calls returned a solution, and how many handed the tick back.
    """

    __slots__ = (
        "_binding",
        "_box",
        "_cols",
        "_fixed",
        "_form",
        "_free",
        "_primal",
        "_urows",
        "_v",
        "_v_rows",
        "_v_task",
        "_viol",
        "_viol2",
        "_z_box",
        "_z_rows",
        "_z_task",
        "accepted",
        "lower",
        "rejected",
        "rows",
        "upper",
    )

    def __init__(self) -> None:
        self.rows: IntArray | None = None  # None: no guess (first tick, or a slack in use)
        self.upper: BoolArray | None = None
        self.lower: BoolArray | None = None
        self._box = False
        self._form: SparseFormulation | None = None  # the form the guess was learnt on
        self._cols: IntArray | None = None  # columns of column_block holding [J; G_R]^T
        self._urows: IntArray | None = None  # entries of u holding [xdot; h_R]
        self._fixed: BoolArray | None = None  # joints at a box side
        self._free: FloatArray | None = None  # (nv, 1): 1.0 for a free joint, 0.0 for a fixed one
        self._binding: IntArray | None = None  # entries of v holding G_R qdot
        # Scratch of the primal check, per form: v = column_block^T qdot = [J qdot; 1^T qdot;
        # G qdot], and z = A [qdot; 0], all rows (the slack rows stay 0).
        self._v: FloatArray | None = None
        self._v_task = self._v_rows = self._v
        self._z_task = self._z_box = self._z_rows = self._viol = self._viol2 = self._v
        self._primal: tuple[FloatArray, FloatArray, FloatArray] | None = None  # z, l, u
        self.accepted = 0
        self.rejected = 0

    def clear(self) -> None:
        """Forget the guess."""
        self.rows = self.upper = self.lower = self._form = None

    def learn(self, form: SparseFormulation, rows: IntArray, x: FloatArray, y: FloatArray) -> None:
        """Take the binding set of a solution ``x``, ``y`` (OSQP's signs) of ``form``.

        ``y`` holds the task, box, slack and then the general ``rows`` (the rows that the
        solved QP kept, as indices into ``K``). A solution with a nonzero slack gives no guess,
        and neither does a form whose ``qdot`` Hessian is not the identity.
        """
        n, m = form.nv, form.m
        q = form.q
        if (
            form.elastic
            or float(np.abs(x[n:]).max(initial=0.0)) > PRIMAL_TOL
            or (
                # The solve assumes P_qq = I and one L1 weight rho for all slacks (as fill writes).
                np.any(form.P_diag[:n] != 1.0) or np.any(q[n:] != q[n])
            )
        ):
            self.clear()
            return
        y_box = y[m : m + n]
        self.upper = y_box > ACTIVE_TOL
        self.lower = y_box < -ACTIVE_TOL
        self._fixed = self.upper | self.lower
        self._box = bool(np.count_nonzero(self._fixed))
        self._free = (~self._fixed).astype(float)[:, None]
        R = rows[y[n + 3 * m :] > ACTIVE_TOL]
        self.rows = R
        task = np.arange(m)
        # Column j of column_block is [J[:, j], 1, G[:, j]]; the task rows have l = u = xdot.
        self._binding = m + 1 + R
        self._cols = np.concatenate([task, self._binding])
        self._urows = np.concatenate([task, n + 3 * m + R])
        if self._form is not form or self._v is None:
            self._v = np.empty(m + 1 + form.k)
            self._v_task, self._v_rows = self._v[:m], self._v[m + 1 :]
            z = np.zeros(form.nc)
            self._z_task, self._z_box, self._z_rows = z[:m], z[m : m + n], z[n + 3 * m :]
            self._primal = (z, form.l, form.u)
            self._viol, self._viol2 = np.empty(z.size), np.empty(z.size)
        self._form = form

    def solve(
        self, form: SparseFormulation
    ) -> tuple[FloatArray, tuple[FloatArray, FloatArray | None]] | None:
        """The solution ``x`` of ``form``'s QP on the guessed binding set, or ``None``.

        ``None`` when a KKT condition fails (or the guess cannot be solved); otherwise ``x``
        and the multipliers for :meth:`duals` (built only if OSQP needs a warm start).
        """
        if form is not self._form:  # no guess, or one for another problem
            return None
        n, m = form.nv, form.m
        R = self.rows
        r = form.u.take(self._urows)  # [xdot; h_R]
        r_list = r.tolist()  # (Python floats: a few entries)
        if R.size and max(r_list[m:]) >= INFINITY:  # a binding row went out of use
            self.rejected += 1
            return None
        Ct = form.column_block.take(self._cols, axis=1)  # C^T = [J; G_R]^T, (nv, m + |R|)
        g = form.gradient_term
        x = np.zeros(form.nz)
        qdot = x[:n]
        # Cholesky (LAPACK dposv): C C^T is symmetric positive definite unless the rows are
        # dependent. Passed transposed (Fortran order: no copy; lower=1 reads the same upper
        # triangle) and overwritten (both are scratch): ~0.3 us, against ~0.7 us with the
        # wrapper's copies and ~4 us for np.linalg.solve.
        if self._box:
            up, lo = form.box_upper, form.box_lower
            b = np.where(self.upper, up, np.where(self.lower, lo, 0.0))
            Cf = Ct * self._free
            _, lam, info = _posv(Cf.T.dot(Cf).T, r - b.dot(Ct) + g.dot(Cf), 1, 1, 1)
            np.copyto(qdot, np.where(self._fixed, b, Ct.dot(lam) - g))
        else:
            # The ndarray.dot method: half the call overhead of the @ operator on small arrays.
            rhs = g.dot(Ct)
            rhs += r
            _, lam, info = _posv(Ct.T.dot(Ct).T, rhs, 1, 1, 1)
            np.subtract(Ct.dot(lam), g, out=qdot)
        if info:  # rows and task dependent: leave it to OSQP
            self.rejected += 1
            return None
        # Primal: every row of the full QP at [qdot; 0] at once, l - tol <= A z <= u + tol (the
        # task equalities, the box, the slack rows and all general rows in use; a near-singular
        # C C^T shows up here), and the binding rows' lower side G_R qdot >= h_R - tol.
        v = self._v
        np.dot(qdot, form.column_block, out=v)
        z, lo, up = self._primal
        self._z_task[...] = self._v_task
        self._z_box[...] = qdot
        self._z_rows[...] = self._v_rows
        viol = self._viol
        np.subtract(z, up, out=viol)
        np.maximum(viol, np.subtract(lo, z, out=self._viol2), out=viol)
        ok = float(np.maximum.reduce(viol)) <= PRIMAL_TOL  # (no ndarray.max wrapper)
        if ok and R.size:  # h_R - G_R qdot, in Python floats (a few values)
            ok = max(map(float.__sub__, r_list[m:], v.take(self._binding).tolist())) <= PRIMAL_TOL
        rho = float(form.q[n])
        dual_tol = DUAL_TOL * (1.0 + rho)
        if ok:
            # Binding rows push (G qdot <= h: lam <= 0), and a zero slack is optimal
            # (rho - lam_t >= 0 for s+, rho + lam_t >= 0 for s-). Python floats: m + |R| values.
            lam_l = lam.tolist()
            ok = max(lam_l[m:], default=0.0) <= dual_tol and (
                max(map(abs, lam_l[:m])) <= rho + dual_tol
            )
        nu = None
        if ok and self._box:
            # Box multipliers: qdot + g - C^T lam is <= 0 at an upper side, >= 0 at a lower one.
            nu = qdot + g - Ct.dot(lam)
            ok = not (
                np.count_nonzero(nu[self.upper] > dual_tol)
                or np.count_nonzero(nu[self.lower] < -dual_tol)
            )
        if not ok:
            self.rejected += 1
            return None
        self.accepted += 1
        return x, (lam, nu)

    def duals(
        self, form: SparseFormulation, found: tuple[FloatArray, FloatArray | None]
    ) -> FloatArray:
        """OSQP's multipliers ``y`` (all ``K`` general rows) of a point :meth:`solve` accepted.

        ``found`` is the second item that :meth:`solve` returned, for the same ``form`` data
        and guess. OSQP's convention is ``P x + q + A^T y = 0``: the task rows take ``-lam``,
        the slack rows ``-(rho -+ lam)`` (their lower sides bind), the box ``-nu`` and the
        binding rows ``-lam``.
        """
        lam, nu = found
        n, m = form.nv, form.m
        q = form.q
        lam_t = lam[:m]
        y = np.zeros(form.nc)
        y[:m] = -lam_t
        if nu is not None:
            y[m : m + n] = np.where(self.upper | self.lower, -nu, 0.0)
        s = n + m
        y[s : s + m] = lam_t - q[n : n + m]
        y[s + m : s + 2 * m] = -lam_t - q[n + m :]
        R = self.rows
        if R.size:
            y[n + 3 * m + R] = -lam[m:]
        return y
