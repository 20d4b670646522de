"""The laws' damped pseudo-inverse, through the small ``task_dim x task_dim`` system ``J J^T``.

``J+ = J^T (J J^T + mu^2 I)^-1`` with ``mu^2 = mu_max^2 (1 - (sigma_min/eps)^2)`` when the smallest
singular value ``sigma_min`` of ``J`` falls below ``eps`` and ``mu = 0`` otherwise (never an
``nv x nv`` matrix). The kernels are compiled: a tick projects several vectors onto the task's
null space, and as chains of NumPy calls on a ``2 x 20`` Jacobian their call overhead, not their
arithmetic, would be the time.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from hrqp._numba import A2, F1, F2, FLOAT, kernel
from hrqp.errors import ShapeError

FloatArray = NDArray[np.float64]

__all__ = [
    "damped_gram_solve",
    "gradient_projection_terms",
    "gram_schmidt",
    "null_project",
    "null_split",
    "probe_direction",
    "probe_response",
    "sigma_min_squared",
    "thin_svd",
]

SINGULAR = 1e-13
"""Relative size of the damped Gram matrix's smallest eigenvalue below which it is singular
(solved in the least-squares sense, minimum norm)."""


@numba.njit(cache=True)
def _gram(jac):
    """``J J^T``."""
    m, n = jac.shape
    gram = np.zeros((m, m))
    for a in range(m):
        for b in range(a, m):
            total = 0.0
            for j in range(n):
                total += jac[a, j] * jac[b, j]
            gram[a, b] = total
            gram[b, a] = total
    return gram


@numba.njit(cache=True)
def _min_eigenvalue_2x2(gram):
    """The smaller eigenvalue of a symmetric 2 x 2 matrix, in closed form."""
    a, b, d = gram[0, 0], gram[0, 1], gram[1, 1]
    half_tr = 0.5 * (a + d)
    return half_tr - math.sqrt(max(half_tr * half_tr - (a * d - b * b), 0.0))


SMALL = 8
"""Task sizes up to which the Gram matrix's eigenvalues and solve are compiled loops (Jacobi
rotations, Cholesky) instead of LAPACK calls, whose overhead exceeds their arithmetic."""


@numba.njit(cache=True)
def _extreme_eigenvalues(gram) -> tuple[float, float]:
    """Smallest and largest eigenvalue of a small symmetric matrix: cyclic Jacobi rotations.

    Each rotation is Rutishauser's stable form; the sweeps stop when the off-diagonal part is
    below rounding of the diagonal's (eigenvalues to a few ulp of the largest, as LAPACK's).
    """
    m = gram.shape[0]
    a = gram.copy()
    for _ in range(50):
        off = 0.0
        scale = 0.0
        for i in range(m):
            scale += a[i, i] * a[i, i]
            for j in range(i + 1, m):
                off += a[i, j] * a[i, j]
        if off <= 1e-34 * scale:
            break
        for p in range(m - 1):
            for q in range(p + 1, m):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                t = math.copysign(1.0, theta) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                sn = t * c
                tau = sn / (1.0 + c)
                a[p, p] -= t * apq
                a[q, q] += t * apq
                a[p, q] = a[q, p] = 0.0
                for r in range(m):
                    if r != p and r != q:
                        arp, arq = a[r, p], a[r, q]
                        a[r, p] = a[p, r] = arp - sn * (arq + tau * arp)
                        a[r, q] = a[q, r] = arq + sn * (arp - tau * arq)
    low, high = a[0, 0], a[0, 0]
    for i in range(1, m):
        low = min(low, a[i, i])
        high = max(high, a[i, i])
    return low, high


@numba.njit(cache=True)
def _cholesky_solve(gram, rhs):
    """``gram^-1 rhs`` for a small symmetric positive definite ``gram`` (Cholesky)."""
    m = gram.shape[0]
    low = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1):
            total = gram[i, j]
            for k in range(j):
                total -= low[i, k] * low[j, k]
            low[i, j] = math.sqrt(total) if i == j else total / low[j, j]
    out = np.empty_like(rhs)
    for c in range(rhs.shape[1]):
        for i in range(m):  # L y = b
            total = rhs[i, c]
            for k in range(i):
                total -= low[i, k] * out[k, c]
            out[i, c] = total / low[i, i]
        for i in range(m - 1, -1, -1):  # L^T x = y
            total = out[i, c]
            for k in range(i + 1, m):
                total -= low[k, i] * out[k, c]
            out[i, c] = total / low[i, i]
    return out


@numba.njit(cache=True)
def _solve(jac, rhs, eps, mu_max):
    """``(J J^T + mu^2 I)^-1 rhs`` for the ``(m, k)`` right-hand sides ``rhs``."""
    return _solve_sigma(jac, rhs, eps, mu_max)[0]


@numba.njit(cache=True)
def _solve_sigma(jac, rhs, eps, mu_max):
    """``((J J^T + mu^2 I)^-1 rhs, sigma_min(J)^2)``: the damping needs the eigenvalue anyway."""
    m = jac.shape[0]
    gram = _gram(jac)
    if m == 2:
        # Closed form in the plane: LAPACK's call overhead exceeds the arithmetic.
        a, b, d = gram[0, 0], gram[0, 1], gram[1, 1]
        lam_min = _min_eigenvalue_2x2(gram)
        mu2 = mu_max * mu_max * (1.0 - lam_min / (eps * eps)) if lam_min < eps * eps else 0.0
        a, d = a + mu2, d + mu2
        det = a * d - b * b
        if det > SINGULAR * (a + d) * (a + d):
            out = np.empty_like(rhs)
            for c in range(rhs.shape[1]):
                r0, r1 = rhs[0, c], rhs[1, c]
                out[0, c] = (d * r0 - b * r1) / det
                out[1, c] = (a * r1 - b * r0) / det
            return out, lam_min
        gram[0, 0] = a
        gram[1, 1] = d
        return np.ascontiguousarray(np.linalg.lstsq(gram, rhs, rcond=1e-12)[0]), lam_min
    if m <= SMALL:
        lam_min, lam_max = _extreme_eigenvalues(gram)
    else:
        lam = np.linalg.eigvalsh(gram)
        lam_min, lam_max = lam[0], lam[-1]
    mu2 = mu_max * mu_max * (1.0 - lam_min / (eps * eps)) if lam_min < eps * eps else 0.0
    for a in range(m):
        gram[a, a] += mu2
    if lam_min + mu2 > SINGULAR * lam_max:
        if m <= SMALL:
            return _cholesky_solve(gram, rhs), lam_min
        return np.ascontiguousarray(np.linalg.solve(gram, rhs)), lam_min
    return np.ascontiguousarray(np.linalg.lstsq(gram, rhs, rcond=1e-12)[0]), lam_min


@kernel((A2, F2, FLOAT, FLOAT))
def _solve_kernel(jac, rhs, eps, mu_max):
    if rhs.shape[0] != jac.shape[0]:
        raise ShapeError("rhs must have as many rows as the Jacobian")
    return _solve(jac, rhs, eps, mu_max)


def damped_gram_solve(
    jacobian: FloatArray, rhs: FloatArray, eps: float, mu_max: float
) -> FloatArray:
    """Solve ``(J J^T + mu^2 I) y = rhs`` with singularity-adaptive damping ``mu``.

    Parameters
    ----------
    jacobian
        ``(m, n)`` task Jacobian.
    rhs
        ``(m,)`` or ``(m, k)`` right-hand sides.
    eps
        Singular-value threshold below which damping starts (same units as ``J``).
    mu_max
        Damping at an exact singularity.
    """
    columns = np.ascontiguousarray(np.reshape(rhs, (rhs.shape[0], -1)), dtype=np.float64)
    y = _solve_kernel(np.asarray(jacobian, dtype=np.float64), columns, eps, mu_max)
    return y.reshape(np.shape(rhs))


@numba.njit(cache=True, inline="always")
def _minus_jt(v, jac, y, c, scale, out) -> None:
    """``out = v - scale J^T y[:, c]``."""
    m, n = jac.shape
    for j in range(n):
        total = 0.0
        for a in range(m):
            total += jac[a, j] * y[a, c]
        out[j] = v[j] - scale * total


@numba.njit(cache=True)
def _split(jac, v, eps, mu_max):
    """``(p, y, s)``: ``p = v - J^T y``, ``y = (J J^T + mu^2 I)^-1 J v``, ``s = sigma_min^2``.

    ``p`` is ``(n,)``, ``y`` ``(m, 1)``; ``s`` is ``sigma_min(J)^2``, which the damping finds
    anyway.
    """
    m, n = jac.shape
    if v.shape[0] != n:
        raise ShapeError("v must have one value per column of the Jacobian")
    jv = np.zeros((m, 1))
    for a in range(m):
        for j in range(n):
            jv[a, 0] += jac[a, j] * v[j]
    y, sigma2 = _solve_sigma(jac, jv, eps, mu_max)
    out = np.empty(n)
    _minus_jt(v, jac, y, 0, 1.0, out)
    return out, y, sigma2


@kernel((A2, F1, FLOAT, FLOAT))
def null_project(jac, v, eps, mu_max):
    """``(I - J+ J) v``: ``v`` projected onto the task's null space (damped ``J+``)."""
    return _split(jac, v, eps, mu_max)[0]


# The public functions below allocate their result arrays and pass them to their kernels: an
# array a kernel returns costs about a microsecond more to hand back to Python (numba's boxing)
# than one it fills, and each of these runs once or twice a tick.

_EMPTY = np.empty(0)


def probe_direction(
    jac: FloatArray, previous: FloatArray, p: FloatArray, eps: float, mu_max: float
) -> FloatArray:
    """The unit null-space direction a curvature probe takes (empty: none).

    ``previous`` projected onto the null space if that keeps a squared norm above ``1e-6``
    (it is a unit vector: the last probe's direction), else ``p`` itself; normalised. Empty
    where that direction is zero.
    """
    u = np.empty(p.shape[0])
    return u if _probe_direction(jac, previous, p, eps, mu_max, u) else _EMPTY


@kernel((A2, F1, F1, FLOAT, FLOAT, F1))
def _probe_direction(jac, previous, p, eps, mu_max, out) -> bool:
    """:func:`probe_direction` into ``out``; whether there is a direction."""
    if p.shape[0] != jac.shape[1]:
        raise ShapeError("p must have one value per column of the Jacobian")
    u = p
    if previous.shape[0] == p.shape[0]:
        kept = _split(jac, previous, eps, mu_max)[0]
        if kept @ kept > 1e-6:
            u = kept
    norm = math.sqrt(u @ u)
    if not norm > 0.0:
        return False
    for j in range(u.shape[0]):
        out[j] = u[j] / norm
    return True


def probe_response(
    jac: FloatArray,
    jac_probe: FloatArray,
    grad_probe: FloatArray,
    p: FloatArray,
    step: float,
    eps: float,
    mu_max: float,
) -> tuple[FloatArray, float]:
    """``w = P (P_probe grad_probe - p) / step`` and ``|w|``: a probe's null-space response.

    ``P`` and ``P_probe`` are the damped null-space projectors at the state and at the probe
    ``step`` along a unit direction away; ``p`` the projected gradient at the state.
    """
    w = np.empty(p.shape[0])
    return w, _probe_response(jac, jac_probe, grad_probe, p, step, eps, mu_max, w)


@kernel((A2, A2, F1, F1, FLOAT, FLOAT, FLOAT, F1))
def _probe_response(jac, jac_probe, grad_probe, p, step, eps, mu_max, out) -> float:
    """:func:`probe_response`'s ``w`` into ``out``; returns ``|w|``."""
    if jac_probe.shape != jac.shape or p.shape[0] != jac.shape[1]:
        raise ShapeError("jac_probe must have jac's shape, p one value per column")
    p_probe = _split(jac_probe, grad_probe, eps, mu_max)[0]
    diff = (p_probe - p) / step
    w = _split(jac, diff, eps, mu_max)[0]
    out[:] = w
    return math.sqrt(w @ w)


@numba.njit(cache=True)
def _gram_min(jac):
    """The smallest eigenvalue of ``J J^T`` (``sigma_min(J)^2``); :func:`sigma_min_squared`."""
    gram = _gram(jac)
    if gram.shape[0] == 1:
        return gram[0, 0]
    if gram.shape[0] == 2:
        return _min_eigenvalue_2x2(gram)
    if gram.shape[0] <= SMALL:
        return _extreme_eigenvalues(gram)[0]
    return np.linalg.eigvalsh(gram)[0]


@kernel((A2,))
def sigma_min_squared(jac):
    """``sigma_min(J)^2``: the smallest eigenvalue of ``J J^T`` (closed form for 1 or 2 rows)."""
    return _gram_min(jac)


def null_split(
    jac: FloatArray, v: FloatArray, eps: float, mu_max: float
) -> tuple[FloatArray, FloatArray, float]:
    """``(p, y, s)``: ``v = p + J^T y``, ``p = (I - J+ J) v``, ``y = (J J^T + mu^2 I)^-1 J v``.

    For a gradient ``v = grad V``, ``y`` is the task-space force ``lambda`` that balances it;
    ``s`` is ``sigma_min(J)^2``, the smallest eigenvalue of ``J J^T``.
    """
    p, y = np.empty(v.shape[0]), np.empty(jac.shape[0])
    return p, y, _null_split(jac, v, eps, mu_max, p, y)


@kernel((A2, F1, FLOAT, FLOAT, F1, F1))
def _null_split(jac, v, eps, mu_max, p_out, y_out) -> float:
    """:func:`null_split` into ``p_out`` and ``y_out``; returns ``s``."""
    p, y, sigma2 = _split(jac, v, eps, mu_max)
    p_out[:] = p
    y_out[:] = y[:, 0]
    return sigma2


def gradient_projection_terms(
    jac: FloatArray, grad: FloatArray, xdot: FloatArray, gain: float, eps: float, mu_max: float
) -> tuple[FloatArray, FloatArray, FloatArray, float, float]:
    """Eq. 11's command and its null-space term, from one solve with two right-hand sides.

    Returns ``(qdot, p, y, s, rate)``: ``qdot = J+ xdot - gain (I - J+ J) grad``, computed as
    ``J^T y_0 - gain grad``; the projected gradient ``p = (I - J+ J) grad = grad - J^T y_1``;
    ``y`` ``(m, 2)``, ``y_0 = G^-1 (xdot + gain J grad)``, ``y_1 = G^-1 J grad`` with the
    damped ``G = J J^T + mu^2 I``; ``s = sigma_min(J)^2``, which the damping found; and
    ``rate = max_j |qdot_j|``.
    """
    m, n = jac.shape
    qdot, p, y = np.empty(n), np.empty(n), np.empty((m, 2))
    sigma2, rate = _gradient_projection_terms(jac, grad, xdot, gain, eps, mu_max, qdot, p, y)
    return qdot, p, y, sigma2, rate


@kernel((A2, F1, F1, FLOAT, FLOAT, FLOAT, F1, F1, F2))
def _gradient_projection_terms(jac, grad, xdot, gain, eps, mu_max, qdot, p, y_out):
    """:func:`gradient_projection_terms` into ``qdot``, ``p`` and ``y_out``; ``(s, rate)``."""
    m, n = jac.shape
    if grad.shape[0] != n or xdot.shape[0] != m:
        raise ShapeError("grad must have one value per column of the Jacobian, xdot one per row")
    rhs = np.zeros((m, 2))
    for a in range(m):
        total = 0.0
        for j in range(n):
            total += jac[a, j] * grad[j]
        rhs[a, 0] = xdot[a] + gain * total
        rhs[a, 1] = total
    y, sigma2 = _solve_sigma(jac, rhs, eps, mu_max)
    zeros = np.zeros(n)
    _minus_jt(zeros, jac, y, 0, -1.0, qdot)
    rate = 0.0
    for j in range(n):
        qdot[j] -= gain * grad[j]
        rate = max(rate, abs(qdot[j]))
    _minus_jt(grad, jac, y, 1, 1.0, p)
    y_out[:] = y
    return sigma2, rate


REORTHOGONALIZE = 0.7
"""A Gram-Schmidt pass is repeated while it shrinks the column below this fraction of its norm
before the pass (Kahan and Parlett's "twice is enough" test)."""

DEPENDENT = 1e-12
"""A column whose part orthogonal to the others is below this fraction of its norm is taken as
dependent (its ``Q`` column zero): its direction is noise at that size."""


@numba.njit(cache=True)
def gram_schmidt(a):
    """``(Q^T, R)`` with ``a^T = Q R`` for a wide ``(m, n)`` matrix (``m <= n``).

    Classical Gram-Schmidt with reorthogonalization (O(n m^2) on BLAS, backward stable: ``Q``
    orthonormal to rounding); a dependent row gets a zero ``Q`` column and ``R`` diagonal.
    """
    m, n = a.shape
    if m > n:
        raise ShapeError("thin_svd needs a wide matrix (rows <= columns)")
    qt = np.zeros((m, n))  # Q^T: its columns as rows, for contiguous passes
    r = np.zeros((m, m))
    column = np.empty(n)
    for k in range(m):
        column[:] = a[k]
        norm0 = math.sqrt(column @ column)
        before = norm0
        after = norm0
        for _ in range(4):
            if k:  # against the columns so far, as two BLAS passes
                dots = qt[:k] @ column
                r[:k, k] += dots
                column -= dots @ qt[:k]
            after = math.sqrt(column @ column)
            if after >= REORTHOGONALIZE * before:
                break
            before = after
        if after > DEPENDENT * norm0:
            r[k, k] = after
            qt[k] = column / after
    return qt, r


@kernel((A2,))
def thin_svd(a):
    """``(u, sigma, vt)`` of a wide ``(m, n)`` matrix (``m <= n``), ``a = u diag(sigma) vt``.

    ``a^T = Q R`` (:func:`gram_schmidt`), then the SVD of the small ``R^T = U S W^T``, so
    ``a = U S (Q W)^T``. For the few task rows of a long chain this is several times LAPACK's
    SVD of ``a`` itself, with the same accuracy (singular values to rounding of ``|a|``).
    """
    qt, r = gram_schmidt(a)
    u, sigma, wt = np.linalg.svd(r.T)
    return u, sigma, wt @ qt
