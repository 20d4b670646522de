"""The tick's QP by a dual active-set method (Goldfarb-Idnani), warm-started from the last tick.

The QP of :class:`~hrqp.qp.formulation.SparseFormulation` in the variables
``z = [qdot, s+, s-]`` is

    min 1/2 z^T H z + c^T z,   H = diag(1, ..., 1, W, ..., W),  c = [g, rho, ..., rho],
    s.t. J qdot + s+ - s- = xdot  (E),   G qdot <= h  (rows),   bounds on z  (box, s+- >= 0).

Goldfarb and Idnani's dual method keeps a point that is optimal for the constraints in its
*active set* (the task equalities, some rows, some bounds) with nonnegative multipliers, and adds
the most violated constraint one at a time. Each addition moves the primal point and the
multipliers together along the direction that keeps the active constraints and stationarity;
when a multiplier would turn negative first (a *partial step*) that constraint leaves the set
and the addition goes on. A violated constraint that depends on the active ones (a pair counted
from both of its links, obstacles clustered around a joint: common in clutter) is handled by
such partial steps, so degenerate rows need no special case, and the method ends in finitely
many steps at the QP's unique solution, exact: every step solves the KKT system of the active
set, with no tolerance of its own.

The active bounds fix their variables, so each step factors only the Gram matrix
``N_F H_F^-1 N_F^T`` of the task and the active rows over the free variables, ``(m + |R|)``
square, which is kept up to date from step to step (a bound is a rank-one change). Between
ticks the active set rarely changes: each tick starts from the last one (after dropping, all at
once, the constraints whose multipliers the new data makes negative), so most ticks take zero
to two steps. A tick that needs more than :data:`MAX_STEPS`, or whose rows cannot be met (no
step reduces a violation), is left to OSQP.

The steps read the constraints row by row (:attr:`SparseFormulation.normals`): every product
with a normal runs along one contiguous row of ``nv`` values, and the free variables' inverse
Hessian is one array with zeros on the fixed ones, so the loops carry no branch per entry.
"""

from __future__ import annotations

import math
import time

import numba
import numpy as np
from numpy.typing import NDArray

from hrqp._numba import B1, F1, F2, FLOAT, I8, INT, SUMS, kernel, row_dot
from hrqp.qp.formulation import INFINITY, SparseFormulation

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

__all__ = ["ACTIVE_TOL", "MAX_STEPS", "PRIMAL_TOL", "ActiveSetSolver"]

PRIMAL_TOL = 1e-9
"""Largest violation of a row or a bound (rad/s, m/s) at an accepted point."""

ACTIVE_TOL = 1e-7
"""A constraint whose OSQP multiplier exceeds this is taken as binding when OSQP answered."""

MAX_STEPS = 250
"""Additions and removals one solve may make before it is handed to OSQP (a pinned arm with
many joints at their speed limits needs about 150 from a warm start at N = 100)."""

TIME_SHARE = 0.5
"""Share of the solve's time limit that the steps may take: the rest is OSQP's, if they fail."""

MIN_STEPS = 10
"""Steps always allowed, whatever the time limit (a warm start usually needs one or two)."""

REFINE_TOL = 1e-12
"""Relative residual of the active equalities above which the solution is refined once."""

DEPENDENT = 1e-12
"""Relative size of ``n . dz`` below which an added constraint depends on the active ones."""

CONVERGED, OVER_BUDGET, INFEASIBLE, SINGULAR = 0, 1, 2, 3
FREE, LOWER, UPPER = 0, -1, 1


@numba.njit(cache=True)
def _cholesky_solve(a: FloatArray, b: FloatArray) -> bool:
    """Solve ``a x = b`` in place (``b`` becomes ``x``), ``a`` symmetric positive definite."""
    p = a.shape[0]
    for j in range(p):
        s = a[j, j]
        for k in range(j):
            s -= a[j, k] * a[j, k]
        if not s > 1e-300:
            return False
        d = math.sqrt(s)
        a[j, j] = d
        for i in range(j + 1, p):
            t = a[i, j]
            for k in range(j):
                t -= a[i, k] * a[j, k]
            a[i, j] = t / d
    for i in range(p):
        t = b[i]
        for k in range(i):
            t -= a[i, k] * b[k]
        b[i] = t / a[i, i]
    for i in range(p - 1, -1, -1):
        t = b[i]
        for k in range(i + 1, p):
            t -= a[k, i] * b[k]
        b[i] = t / a[i, i]
    return True


@numba.njit(cache=True, inline="always")
def _normal(normals, n, m, c, j) -> float:
    """Entry ``j`` of the normal of general constraint ``c`` (``c < m`` task, else row ``c - m``).

    Task row ``a``: ``[J[a], e_a, -e_a]``; row ``r``: ``[G[r], 0, 0]``; ``normals`` holds
    ``J`` then ``G`` row by row.
    """
    if j < n:
        return normals[c, j]
    if c < m:
        if j == n + c:
            return 1.0
        if j == n + m + c:
            return -1.0
    return 0.0


@numba.njit(cache=True, fastmath=SUMS)
def _free_dot(normals, n, m, c, d, hf) -> float:
    """``n_c^T H_F^-1 n_d`` over the free variables (``hf``: ``1/H_jj`` where free, else 0)."""
    s = 0.0
    for j in range(n):
        s += normals[c, j] * hf[j] * normals[d, j]
    if c == d and c < m:  # a task row's own slacks (+1 and -1)
        s += hf[n + c] + hf[n + m + c]
    return s


@numba.njit(cache=True, inline="always")
def _dot_normal(normals, n, m, c, v) -> float:
    """``n_c . v`` for a vector ``v`` over all variables."""
    s = row_dot(normals, c, v, n)
    if c < m:
        s += v[n + c] - v[n + m + c]
    return s


@numba.njit(cache=True, inline="always")
def _add_normals(normals, n, m, active, w, out) -> None:
    """``out += N^T w`` over the active general constraints."""
    for a in range(active.shape[0]):
        c, wa = active[a], w[a]
        if wa == 0.0:
            continue
        for j in range(n):
            out[j] += normals[c, j] * wa
        if c < m:
            out[n + c] += wa
            out[n + m + c] -= wa


@numba.njit(cache=True)
def _free_inverse(bound, hinv, hf) -> None:
    """``hf = H^-1`` on the free variables, zero on the fixed ones."""
    for j in range(hinv.shape[0]):
        hf[j] = hinv[j] if bound[j] == FREE else 0.0


@numba.njit(cache=True)
def _gram(normals, n, m, active, hf, out) -> None:
    """``N_F H_F^-1 N_F^T`` of the active general constraints into ``out``."""
    p = active.shape[0]
    for a in range(p):
        for b in range(a + 1):
            out[a, b] = out[b, a] = _free_dot(normals, n, m, active[a], active[b], hf)


@numba.njit(cache=True)
def _factor_solve(gram_work, gram, rhs) -> bool:
    """``gram^-1 rhs`` into ``rhs`` (a copy of ``gram`` is factored)."""
    p = rhs.shape[0]
    for a in range(p):
        for b in range(p):
            gram_work[a, b] = gram[a, b]
    return _cholesky_solve(gram_work[:p, :p], rhs)


@numba.njit(cache=True)
def _direction(normals, n, m, active, bound, hinv, hf, gram, work, normal, single, dz, dw, du):
    """The step of adding the constraint with ``normal``; returns ``normal . dz``.

    ``dz`` (primal), ``dw`` (active general multipliers) and ``du`` (bound multipliers of the
    fixed variables) per unit of the new multiplier. Keeps the active constraints
    (``N dz = 0``, ``dz_B = 0``) and stationarity with the new constraint's multiplier growing
    at rate one. ``single``: the variable of a bound's normal (``+-e_j``), ``-1`` for a row's
    (whose entries are on ``qdot`` alone).
    """
    p = active.shape[0]
    nz = hinv.shape[0]
    if single >= 0:  # N_F H_F^-1 n_F: one column of N
        t = hf[single] * normal[single]
        for a in range(p):
            dw[a] = -_normal(normals, n, m, active[a], single) * t
    else:
        for j in range(n):  # H_F^-1 n_F, in du for now
            du[j] = hf[j] * normal[j]
        for a in range(p):
            dw[a] = -row_dot(normals, active[a], du, n)
    if p and not _factor_solve(work, gram, dw[:p]):
        return math.nan
    for j in range(nz):  # normal + N^T dw, in dz for now
        dz[j] = normal[j]
    _add_normals(normals, n, m, active, dw, dz)
    along = 0.0
    for j in range(nz):
        t = dz[j]
        if bound[j] == FREE:
            dz[j] = -hinv[j] * t
            du[j] = 0.0
            along += normal[j] * dz[j]
        else:
            dz[j] = 0.0
            du[j] = -bound[j] * t  # a fixed variable's bound multiplier takes what is left
    return along


@numba.njit(cache=True)
def _equality_point(normals, n, m, active, bound, hinv, c, lo, up, rhs_all, gram, work, z, w, u):
    """The optimum of the QP with the active set held with equality; its multipliers.

    ``rhs_all`` holds the task's ``xdot`` then the rows' ``h``.
    """
    p = active.shape[0]
    nz = hinv.shape[0]
    for j in range(nz):  # the fixed values, and H_F^-1 c_F (negated) on the free ones
        if bound[j] == LOWER:
            u[j] = lo[j]
        elif bound[j] == UPPER:
            u[j] = up[j]
        else:
            u[j] = -hinv[j] * c[j]
    for a in range(p):  # N_F H_F^-1 N_F^T w = -b + N_B z_B - N_F H_F^-1 c_F
        w[a] = _dot_normal(normals, n, m, active[a], u) - rhs_all[active[a]]
    if p and not _factor_solve(work, gram, w[:p]):
        return False
    for j in range(nz):
        z[j] = u[j]
        u[j] = c[j]
    _add_normals(normals, n, m, active, w, u)  # c + N^T w
    for j in range(nz):
        t = u[j]
        if bound[j] == FREE:
            z[j] = -hinv[j] * t
            u[j] = 0.0
        else:  # stationarity H z + c + N^T w + u (side) e_j = 0 at the fixed value
            u[j] = -bound[j] * (z[j] / hinv[j] + t)
    return True


@numba.njit(cache=True)
def _most_violated(normals, n, m, k, h, lo, up, z, in_rows, bound, normal) -> tuple[int, float]:
    """The most violated constraint and its violation (``-1`` when none).

    Row ``r`` comes back as ``r``, a bound of variable ``j`` as ``k + j``; its normal (in the
    ``n . z <= b`` sense) goes to ``normal``.
    """
    best, worst = -1, PRIMAL_TOL
    for r in range(k):
        if in_rows[r] or h[r] >= INFINITY:
            continue
        s = row_dot(normals, m + r, z, n) - h[r]
        if s > worst:
            best, worst = r, s
    for j in range(z.shape[0]):
        if bound[j] == FREE:
            if z[j] - up[j] > worst:
                best, worst = k + j, z[j] - up[j]
            elif lo[j] - z[j] > worst:
                best, worst = k + j, lo[j] - z[j]
    normal[:] = 0.0
    if best >= k:
        j = best - k
        normal[j] = 1.0 if z[j] > up[j] else -1.0
    elif best >= 0:
        for j in range(n):
            normal[j] = normals[m + best, j]
    return best, worst


@numba.njit(cache=True)
def _refine(normals, n, m, active, bound, hinv, hf, rhs_all, gram, work, z, r, t) -> None:
    """One step of iterative refinement of the active constraints' equalities at ``z``.

    The equality point comes from the normal equations of the active set, whose rounding grows
    with the number of joints (a few 1e-9 m/s on the task at N = 1000); solving them once more
    for the residual removes it. Only the free variables move. ``t`` is workspace.
    """
    p = active.shape[0]
    nz = hinv.shape[0]
    largest, scale = 0.0, 1.0
    for a in range(p):
        r[a] = _dot_normal(normals, n, m, active[a], z) - rhs_all[active[a]]
        largest = max(largest, abs(r[a]))
        scale = max(scale, abs(rhs_all[active[a]]))
    if largest <= REFINE_TOL * scale:
        return
    _gram(normals, n, m, active, hf, gram)
    if not _factor_solve(work, gram, r[:p]):
        return
    t[:] = 0.0
    _add_normals(normals, n, m, active, r, t)
    for j in range(nz):
        if bound[j] == FREE:
            z[j] -= hinv[j] * t[j]


@numba.njit(cache=True)
def _gram_bound(normals, n, m, active, p, hinv, j, sign, gram) -> None:
    """Variable ``j`` leaves (``sign = -1``: fixed at a bound) or joins the free set.

    A rank-one change of the Gram matrix of the first ``p`` active constraints.
    """
    for a in range(p):
        na = _normal(normals, n, m, active[a], j)
        if na == 0.0:
            continue
        na *= sign * hinv[j]
        for b in range(p):
            gram[a, b] += na * _normal(normals, n, m, active[b], j)


@numba.njit(cache=True)
def _gram_append(normals, n, m, active, p, hf, gram) -> None:
    """Row and column ``p`` of the Gram matrix for the constraint just appended at ``p``."""
    c = active[p]
    for b in range(p + 1):
        gram[p, b] = gram[b, p] = _free_dot(normals, n, m, c, active[b], hf)


@numba.njit(cache=True)
def _gram_delete(gram, p, drop) -> None:
    """Remove row and column ``drop`` of the ``p``-square Gram matrix (the rest move up)."""
    for a in range(drop, p - 1):
        for b in range(p):
            gram[a, b] = gram[a + 1, b]
    for b in range(drop, p - 1):
        for a in range(p - 1):
            gram[a, b] = gram[a, b + 1]


@numba.njit(cache=True)
def _warm_start(
    normals, n, m, k, active, p, in_rows, bound, hinv, hf, c, lo, up, rhs_all, gram, work, z, w, u
):
    """The equality point of the last active set, with every wrong-signed constraint dropped.

    All constraints whose multiplier the new data makes negative leave at once, and the point
    is recomputed, until none is left (a dual-feasible start). Returns the number of active
    general constraints, or ``-1`` when the task rows alone are singular. Where only rows left
    (no bound freed, so ``H_F`` is the same), the Gram matrix keeps the rows and columns of
    those that stay, the same entries a fresh one would compute.
    """
    keep = np.empty(p, dtype=np.int64)  # each kept constraint's place before the drop
    rebuild = True
    while True:
        if rebuild:
            _free_inverse(bound, hinv, hf)
            _gram(normals, n, m, active[:p], hf, gram)
        if not _equality_point(
            normals, n, m, active[:p], bound, hinv, c, lo, up, rhs_all, gram, work, z, w, u
        ):
            if p == m and not np.any(bound != FREE):
                return -1
            # Dependent rows in the last active set: start from the task alone.
            p = m
            in_rows[:] = False
            bound[:] = FREE
            rebuild = True
            continue
        kept, dropped, freed = m, False, False
        for a in range(m, p):
            if w[a] < 0.0:
                in_rows[active[a] - m] = False
                dropped = True
            else:
                active[kept] = active[a]
                keep[kept] = a
                kept += 1
        for j in range(hinv.shape[0]):
            if bound[j] != FREE and u[j] < 0.0:
                bound[j] = FREE
                dropped = freed = True
        if not dropped:
            return kept
        if not freed:
            _gram_keep(gram, keep, m, kept)
        rebuild = freed
        p = kept


@numba.njit(cache=True)
def _gram_keep(gram, keep, m, kept) -> None:
    """Keep the Gram rows and columns ``keep[m:kept]`` (increasing) after the task's ``m``.

    In place: entry ``(i, j)`` comes from ``(keep[i], keep[j])``, never before it in row-major
    order, so no entry is overwritten before it is read.
    """
    for i in range(kept):
        src_i = i if i < m else keep[i]
        for j in range(kept):
            gram[i, j] = gram[src_i, j if j < m else keep[j]]


@numba.njit(cache=True)
def _variables(g, lo_q, up_q, rho, w_slack, m):
    """Inverse Hessian diagonal, linear cost and bounds of ``(qdot, s+, s-)``."""
    n = g.shape[0]
    nz = n + 2 * m
    hinv, c = np.empty(nz), np.empty(nz)
    lo, up = np.empty(nz), np.empty(nz)
    for j in range(nz):
        hinv[j] = 1.0 if j < n else 1.0 / w_slack
        c[j] = g[j] if j < n else rho
        lo[j] = lo_q[j] if j < n else 0.0
        up[j] = up_q[j] if j < n else INFINITY
    return hinv, c, lo, up


@numba.njit(cache=True)
def _first_active(h, m, in_rows, active) -> int:
    """The task equalities, then the rows of ``in_rows`` still in use; their count."""
    for a in range(m):
        active[a] = a
    p = m
    for r in range(h.shape[0]):
        if h[r] >= INFINITY:
            in_rows[r] = False
        if in_rows[r]:
            active[p] = m + r
            p += 1
    return p


@numba.njit(cache=True)
def _step_lengths(violation, along, normal, hinv, m, p, bound, w, dw, u, du):
    """The full step (the violated constraint met) and the partial one (a multiplier at zero).

    ``drop`` is the constraint whose multiplier reaches zero first: an active row's index
    below ``p``, or ``p + j`` for bound ``j``.
    """
    scale = 0.0
    for j in range(normal.shape[0]):
        scale = max(scale, abs(normal[j]) * math.sqrt(hinv[j]))
    full = violation / -along if along < -DEPENDENT * scale * scale else math.inf
    partial, drop = math.inf, -1
    for a in range(m, p):
        if dw[a] < 0.0 and -w[a] / dw[a] < partial:
            partial, drop = -w[a] / dw[a], a
    for j in range(normal.shape[0]):
        if bound[j] != FREE and du[j] < 0.0 and -u[j] / du[j] < partial:
            partial, drop = -u[j] / du[j], p + j
    return full, partial, drop


@numba.njit(cache=True)
def _join(normals, n, m, k, added, grown, active, p, in_rows, bound, hinv, hf, gram, normal, lo,
          up, z, w, u) -> int:  # fmt: skip
    """The met constraint ``added`` (a row below ``k``, else a bound) joins the active set."""
    if added < k:
        in_rows[added] = True
        active[p] = m + added
        _gram_append(normals, n, m, active, p, hf, gram)
        w[p] = grown
        return p + 1
    j = added - k
    bound[j] = UPPER if normal[j] > 0.0 else LOWER
    hf[j] = 0.0
    z[j] = up[j] if normal[j] > 0.0 else lo[j]
    u[j] = grown
    _gram_bound(normals, n, m, active, p, hinv, j, -1.0, gram)
    return p


@numba.njit(cache=True)
def _leave(normals, n, m, drop, active, p, in_rows, bound, hinv, hf, gram, w, u) -> int:
    """The constraint ``drop`` (see :func:`_step_lengths`) leaves the active set."""
    if drop < p:
        in_rows[active[drop] - m] = False
        _gram_delete(gram, p, drop)
        for a in range(drop, p - 1):
            active[a] = active[a + 1]
            w[a] = w[a + 1]
        return p - 1
    j = drop - p
    bound[j] = FREE
    hf[j] = hinv[j]
    u[j] = 0.0
    _gram_bound(normals, n, m, active, p, hinv, j, 1.0, gram)
    return p


@numba.njit(cache=True)
def _task_residual_within(z, normals, xdot, n, m, tol) -> bool:
    """Whether ``|J z[:n] + s+ - s- - xdot| <= tol (1 + max |xdot|)`` on every task row.

    ``normals[:m]`` is ``J``.
    """
    scale = 0.0
    for i in range(m):
        scale = max(scale, abs(xdot[i]))
    bound = tol * (1.0 + scale)
    for i in range(m):
        r = row_dot(normals, i, z, n) + z[n + i] - z[n + m + i] - xdot[i]
        if abs(r) > bound:
            return False
    return True


@kernel((F2, F1, F1, F1, F1, F1, FLOAT, FLOAT, B1, I8, INT, F1))
def _dual_active_set(normals, xdot, h, g, lo_q, up_q, rho, w_slack, in_rows, bound, max_steps, z):
    """Goldfarb-Idnani from the active set ``(in_rows, bound)`` (updated in place).

    ``normals`` holds ``J`` then ``G`` row by row (:attr:`SparseFormulation.normals`). The
    Gram matrix of the active general constraints is kept up to date step by step (a bound
    that fixes or frees a variable is a rank-one change, a row that joins or leaves one row
    and column), so that a step costs ``O(nz p)``, not ``O(nz p^2)``.

    Returns (status, steps): ``z`` is the solution when status is :data:`CONVERGED` (the
    multipliers stay inside: an array handed back to Python costs a microsecond).
    """
    n, m, k = g.shape[0], xdot.shape[0], h.shape[0]
    nz, cap = n + 2 * m, m + k
    hinv, c, lo, up = _variables(g, lo_q, up_q, rho, w_slack, m)
    rhs_all = np.concatenate((xdot, h))
    active = np.empty(cap, dtype=np.int64)
    p = _first_active(h, m, in_rows, active)
    gram, work = np.empty((cap, cap)), np.empty((cap, cap))
    w, u, hf = np.zeros(cap), np.zeros(nz), np.empty(nz)
    normal, dz, dw, du = np.zeros(nz), np.zeros(nz), np.zeros(cap), np.zeros(nz)
    p = _warm_start(
        normals, n, m, k, active, p, in_rows, bound, hinv, hf, c, lo, up, rhs_all, gram, work,
        z, w, u,
    )  # fmt: skip
    if p < 0:
        return SINGULAR, 0
    steps = 0
    while True:  # additions, each by full or partial steps
        added, violation = _most_violated(normals, n, m, k, h, lo, up, z, in_rows, bound, normal)
        if added < 0:
            _refine(normals, n, m, active[:p], bound, hinv, hf, rhs_all, gram, work, z, dw, du)
            # The task equality is kept only through the factorisations: an ill-conditioned
            # one gives no exact point.
            if not _task_residual_within(z, normals, xdot, n, m, PRIMAL_TOL):
                return SINGULAR, steps
            return CONVERGED, steps
        grown = 0.0  # the new constraint's multiplier
        while True:
            steps += 1
            if steps > max_steps:
                return OVER_BUDGET, steps
            single = added - k if added >= k else -1
            along = _direction(
                normals, n, m, active[:p], bound, hinv, hf, gram, work, normal, single, dz, dw, du
            )
            if math.isnan(along):
                return SINGULAR, steps
            full, partial, drop = _step_lengths(
                violation, along, normal, hinv, m, p, bound, w, dw, u, du
            )
            step = min(full, partial)
            if step == math.inf:
                return INFEASIBLE, steps
            for j in range(nz):
                z[j] += step * dz[j]
                u[j] += step * du[j]
            for a in range(p):
                w[a] += step * dw[a]
            grown += step
            violation += step * along
            if full <= partial:  # the constraint is met: it joins the active set
                p = _join(normals, n, m, k, added, grown, active, p, in_rows, bound, hinv, hf,
                          gram, normal, lo, up, z, w, u)  # fmt: skip
                break
            # a multiplier reached zero: its constraint leaves, the addition goes on
            p = _leave(normals, n, m, drop, active, p, in_rows, bound, hinv, hf, gram, w, u)


class ActiveSetSolver:
    """The tick's QP by Goldfarb-Idnani steps from the last tick's active set.

    Parameters
    ----------
    max_steps
        Additions and removals one solve may make (the iteration budget) before :meth:`solve`
        gives up.

    Attributes
    ----------
    time_limit
        Wall time (s) of a solve's budget (set by the backend): the steps stop at
        :data:`TIME_SHARE` of it, at their measured cost per step, and leave the rest to OSQP.
    iterations
        Steps the last :meth:`solve` took.
    status
        Outcome code of the last :meth:`solve` (0 converged, 1 over budget, 2 infeasible rows,
        3 singular).
    accepted, rejected
        How many :meth:`solve` calls returned a solution, and how many handed the tick back.
    """

    def __init__(self, max_steps: int = MAX_STEPS) -> None:
        self.max_steps = int(max_steps)
        self.time_limit = math.inf
        self._step_seconds = 0.0  # running estimate of one step's cost
        self._form: SparseFormulation | None = None
        self._rows = np.zeros(0, dtype=np.bool_)
        self._bound = np.zeros(0, dtype=np.int8)
        self.iterations = 0
        self.status = CONVERGED
        self.accepted = 0
        self.rejected = 0

    @property
    def rows(self) -> IntArray:
        """Binding rows of the current active set."""
        return np.flatnonzero(self._rows)

    @property
    def upper(self) -> NDArray[np.bool_]:
        """Joints at their upper box side."""
        return self._bound[: self._form.nv] == UPPER if self._form is not None else self._bound

    @property
    def lower(self) -> NDArray[np.bool_]:
        """Joints at their lower box side."""
        return self._bound[: self._form.nv] == LOWER if self._form is not None else self._bound

    def clear(self) -> None:
        """Forget the active set (the next solve starts from the task equality alone)."""
        self._form = None

    def _bind(self, form: SparseFormulation) -> None:
        if self._form is not form:
            self._form = form
            self._rows = np.zeros(form.k, dtype=np.bool_)
            self._bound = np.zeros(form.nv + 2 * form.m, dtype=np.int8)

    def learn(self, form: SparseFormulation, rows: IntArray, x: FloatArray, y: FloatArray) -> None:
        """Take the active set of an OSQP solution ``x``, ``y`` (OSQP's signs) of ``form``.

        ``y`` holds the task, box, slack and then the general ``rows`` (the rows that the
        solved QP kept, as indices into ``K``).
        """
        if form.elastic:
            self.clear()
            return
        self._bind(form)
        n, m = form.nv, form.m
        y_box = y[m : m + n]
        side = np.where(y_box < -ACTIVE_TOL, LOWER, FREE)
        self._bound[:n] = np.where(y_box > ACTIVE_TOL, UPPER, side)
        self._bound[n:] = np.where(x[n : n + 2 * m] <= PRIMAL_TOL, LOWER, FREE)
        self._rows[:] = False
        self._rows[rows[y[n + 3 * m :] > ACTIVE_TOL]] = True

    def solve(self, form: SparseFormulation) -> FloatArray | None:
        """The solution ``z = [qdot, s+, s-]`` of ``form``'s QP, or ``None`` (give it to OSQP).

        Starts from the last active set learnt or found on ``form`` (the task alone otherwise).
        """
        if form.elastic:  # row slacks: not the QP the steps solve
            return None
        self._bind(form)
        n, m = form.nv, form.m
        z = np.zeros(form.nz)
        start = time.perf_counter()
        self.status, self.iterations = _dual_active_set(
            form.normals, form.u[:m], form.u[form.clearance_rows], form.gradient_term,
            form.box_lower, form.box_upper, float(form.q[n]), float(form.P_diag[n]),
            self._rows, self._bound, self._step_budget(), z,
        )  # fmt: skip
        if self.iterations:
            cost = (time.perf_counter() - start) / self.iterations
            known = self._step_seconds
            self._step_seconds = cost if not known else 0.8 * known + 0.2 * cost
        if self.status != CONVERGED:
            self.rejected += 1
            if self.status != OVER_BUDGET:
                self.clear()
            # Out of steps, the active set reached is kept: the next solve goes on from it
            # (a cold start may need more steps than one tick can afford).
            return None
        self.accepted += 1
        return z

    def _step_budget(self) -> int:
        """``max_steps``, or fewer if they would take more than :data:`TIME_SHARE` of the limit.

        At the measured cost of a step, and never fewer than :data:`MIN_STEPS`.
        """
        if self.time_limit == math.inf or not self._step_seconds:
            return self.max_steps
        affordable = int(TIME_SHARE * self.time_limit / self._step_seconds)
        return max(MIN_STEPS, min(self.max_steps, affordable))
