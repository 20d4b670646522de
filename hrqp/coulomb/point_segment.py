"""Point charges against uniform line charges (eqs. 13-15).

The closed forms, and the chain kernels that ElectricPotential runs every tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp._numba import BOOL, C1, F1, F2, kernel
from hrqp.coulomb.common import (
    CONTACT_TOL,
    TINY,
    ComplexArray,
    EnergyGradient,
    FloatArray,
    Vec,
    as_charges,
    as_coords,
    as_segments,
    check_finite,
    end_delta,
    end_potential,
    unit_lengths,
    vec_dot,
)
from hrqp.errors import ContactError, ParameterError


def _raise_point_contact(delta: NDArray, length: NDArray) -> None:
    bad = delta <= 2.0 * CONTACT_TOL**2 * (length * length)
    if bad.any():
        j, i = np.argwhere(bad)[0]
        raise ContactError(f"point charge {j} lies on link segment {i}: infinite energy")


class _PointSegmentPairs(NamedTuple):
    """Validated inputs and the shared pair arrays of the point-segment closed forms."""

    a0: FloatArray
    b0: FloatArray
    p: FloatArray
    qs: FloatArray
    qp: FloatArray
    e: Vec
    length: FloatArray
    phi: FloatArray
    delta: FloatArray
    ra: FloatArray
    rb: FloatArray
    ira: FloatArray
    irb: FloatArray


def _prepare_point_segment(
    starts, ends, seg_charges, points, point_charges, k
) -> _PointSegmentPairs:
    a0, b0 = as_segments(starts, ends, "link")
    p = as_coords(points, "points", a0.shape[1])
    qs = as_charges(seg_charges, a0.shape[0], "seg_charges")
    qp = as_charges(point_charges, p.shape[0], "point_charges")
    check_finite(starts=a0, ends=b0, seg_charges=qs, points=p, point_charges=qp, k=k)
    e, length = unit_lengths(a0, b0, "links")
    at, bt, pt = (np.ascontiguousarray(x.T) for x in (a0, b0, p))
    # pair arrays are (M, S): the long link axis innermost keeps broadcasting contiguous
    a = [at[i] - pt[i][:, None] for i in range(len(at))]  # start - point
    b = [bt[i] - pt[i][:, None] for i in range(len(at))]
    ra = np.sqrt(vec_dot(a, a))
    rb = np.sqrt(vec_dot(b, b))
    ira = 1.0 / (ra + TINY)  # a point on an end point gives ua = 0 and delta = 0 (contact)
    irb = 1.0 / (rb + TINY)
    delta = end_delta(ra, rb, [x * ira for x in a], [x * irb for x in b])
    _raise_point_contact(delta, length)
    phi = end_potential(ra, rb, delta, length)
    return _PointSegmentPairs(a0, b0, p, qs, qp, e, length, phi, delta, ra, rb, ira, irb)


def point_segment_pair_energies(
    starts: ArrayLike,
    ends: ArrayLike,
    seg_charges: ArrayLike,
    points: ArrayLike,
    point_charges: ArrayLike,
    k: float = 1.0,
) -> FloatArray:
    """Energy of every (link segment, point charge) pair.

    Parameters
    ----------
    starts, ends : array_like, shape (S, d)
        Link end points, ``d`` in {2, 3} (length units).
    seg_charges : array_like, shape (S,)
        Total charge ``Q`` of each link (spread uniformly, ``λ = Q / L``).
    points : array_like, shape (M, d)
        Point-charge positions.
    point_charges : array_like, shape (M,)
        Point charges ``q``.
    k : float
        Coulomb constant of eq. 12.

    Returns
    -------
    NDArray[np.float64]
        ``(S, M)`` energies ``k q (Q/L) ln((r_a + r_b + L)/(r_a + r_b - L))``.

    Raises
    ------
    ContactError
        If a point lies on a link (within ``CONTACT_TOL``, see module constant).
    ShapeError, NonFiniteError, ParameterError
        For malformed, non-finite or zero-length input.
    """
    pairs = _prepare_point_segment(starts, ends, seg_charges, points, point_charges, k)
    kql = k * pairs.qs / pairs.length
    return np.ascontiguousarray((pairs.phi * pairs.qp[:, None] * kql).T)


def point_segment_energy(
    starts: ArrayLike,
    ends: ArrayLike,
    seg_charges: ArrayLike,
    points: ArrayLike,
    point_charges: ArrayLike,
    k: float = 1.0,
    *,
    gradient: bool = True,
) -> EnergyGradient:
    """Total energy of link line charges in the field of point charges, with its gradient.

    The energy of one pair is ``E = k q (Q/L) ln((r_a + r_b + L)/(r_a + r_b - L))``; the force
    and couple on the link that follow from its gradient are eqs. 13-15 of the paper (with the
    missing ``1/c`` of eq. 14 restored, see ``docs/coulomb.md``). In the link frame with origin
    O at the foot of the perpendicular from P, x along the link and P = (0, c)::

        F_x = k Q q / L (1/sqrt(a²+c²) - 1/sqrt(b²+c²))                        (13)
        F_y = k Q q / (L c) (a/sqrt(a²+c²) - b/sqrt(b²+c²))                    (14, corrected)
        M_O = k Q q / L (c/sqrt(a²+c²) - c/sqrt(b²+c²))    (clockwise-positive) (15)

    where a < b are the x coordinates of the link's start and end.

    Parameters
    ----------
    starts, ends : array_like, shape (S, d)
        Link end points, ``d`` in {2, 3}.
    seg_charges : array_like, shape (S,)
        Total link charges ``Q``.
    points : array_like, shape (M, d)
        Point-charge positions.
    point_charges : array_like, shape (M,)
        Point charges ``q``.
    k : float
        Coulomb constant (eq. 12).
    gradient : bool
        Compute ``grad_start``/``grad_end`` (otherwise they are ``None``).

    Returns
    -------
    EnergyGradient
        Total energy and ``(S, d)`` gradients with respect to the link starts and ends
        (total charges held fixed).

    Raises
    ------
    ContactError
        If a point charge lies on a link.
    ShapeError, NonFiniteError, ParameterError
        For malformed, non-finite or zero-length input.
    """
    a0, b0, p, qs, qp, e, length, phi, delta, ra, rb, ira, irb = _prepare_point_segment(
        starts, ends, seg_charges, points, point_charges, k
    )
    kql = k * qs / length
    qphi = qp @ phi  # Σ_m q φ, (S,)
    value = float(qphi @ kql)
    if not gradient:
        return EnergyGradient(value, None, None)
    # E = kQq φ/L with φ_S = -L/Δ, φ_L = S/Δ (S = ra + rb):
    #   dE/dA = -(kQq/Δ) a/ra - (kQq/L)(S/Δ - φ/L) e,  dE/dB = -(kQq/Δ) b/rb + (same) e
    inv_d = 1.0 / delta
    wa = inv_d * ira
    wb = inv_d * irb
    qpt = (qp[:, None] * p).T  # (d, M)
    kq = k * qs
    stretch = (kql * ((qp @ (inv_d * (ra + rb))) - qphi / length))[:, None] * e.T
    ga = -kq[:, None] * ((qp @ wa)[:, None] * a0 - (qpt @ wa).T) - stretch
    gb = -kq[:, None] * ((qp @ wb)[:, None] * b0 - (qpt @ wb).T) + stretch
    return EnergyGradient(value, ga, gb)


def ps_nodes(xt, ia, ib, p, qp, qs, k, gradient):
    """Point-charge energy of links given by node indices: the lean kernel, no validation.

    ``xt`` is a contiguous ``(d, n)`` array of nodes; link ``s`` runs from node ``ia[s]`` to
    node ``ib[s]`` (slices: ``0:S`` / ``S:2S`` for independent segments, ``0:n-1`` / ``1:n``
    for a chain, where each interior node is shared by two links and its distances to the
    points are computed once). Inputs must be finite; zero-length links raise
    :class:`ParameterError` and contact raises :class:`ContactError`, as in the public API.

    Returns ``(value, grad)``: the total energy and the ``(n, d)`` gradient with respect to
    the nodes (``None`` without ``gradient``).
    """
    rv = xt[:, None, :] - p.T[:, :, None]  # (d, M, n): node - point
    r = np.sqrt(np.einsum("dmn,dmn->mn", rv, rv))
    ir = r + TINY  # a point on a node gives U = 0 and delta = 0 (contact)
    np.divide(1.0, ir, out=ir)
    uv = rv * ir
    ra = r[:, ia]
    rb = r[:, ib]
    hs = uv[:, :, ia] + uv[:, :, ib]
    d2 = np.einsum("dms,dms->ms", hs, hs)  # 2 delta = ra rb |ua + ub|^2 (see end_delta)
    d2 *= ra
    d2 *= rb
    ab = xt[:, ib] - xt[:, ia]
    l2 = np.einsum("ds,ds->s", ab, ab)
    length = np.sqrt(l2)
    if not length.all():
        raise ParameterError(
            "links contain zero-length segments; pass them as point charges instead"
        )
    if (d2 <= (4.0 * CONTACT_TOL**2) * l2).any():
        j, i = np.argwhere(d2 <= (4.0 * CONTACT_TOL**2) * l2)[0]
        raise ContactError(f"point charge {j} lies on link segment {i}: infinite energy")
    sab = ra + rb
    phi = sab + length  # log1p(L (S + L) / delta), see end_potential
    phi *= length
    phi /= d2
    phi += phi
    np.log1p(phi, out=phi)
    kql = (k * qs) / length
    es = (qp @ phi) * kql  # energy of each link
    value = float(es.sum())
    if not gradient:
        return value, None
    # E = kQq φ/L with φ_S = -L/Δ, φ_L = S/Δ (S = ra + rb):
    #   dE/dA = -(kQq/Δ) a/ra - (kQq/L)(S/Δ - φ/L) e,  dE/dB = -(kQq/Δ) b/rb + (same) e
    w = np.multiply.outer((2.0 * k) * qp, qs)
    w /= d2  # kQq/Δ
    wn = np.zeros(r.shape)
    wn[:, ia] = w
    wn[:, ib] += w
    grad = np.einsum("mn,dmn->nd", wn, uv)
    np.negative(grad, out=grad)
    t = np.einsum("ms,ms->s", w, sab)
    t -= es
    t /= l2
    st = ab.T * t[:, None]
    grad[ia] -= st
    grad[ib] += st
    return value, grad


#: Above this value of ``L (S + L) / Δ`` (see :func:`ps_rigid_planar`) a pair may be within the
#: contact tolerance: contact means ``2Δ <= 4 CONTACT_TOL² L²`` and ``S >= L``, so it implies
#: ``L (S + L) / Δ >= 1 / CONTACT_TOL²``.
PHI_CONTACT = 1.0 / CONTACT_TOL**2
"""Largest ``2 L (S + L) / (2 Delta)`` of a pair not treated as a possible contact."""


_TINY = float(np.finfo(float).tiny)


class RigidResult(NamedTuple):
    """What a fused point-charge kernel returns.

    ``value`` is the energy (J; NaN where it was not asked for), ``joint_gradient`` the
    ``(n,)`` joint gradient (``None`` where it was not asked for).
    """

    value: float
    joint_gradient: FloatArray | None


@dataclass(frozen=True)
class RigidChain:
    """What stays constant, tick after tick, for a chain of rigid links and M point charges.

    Build it with :meth:`build`; it is valid while the link lengths, the link charges, ``k``
    and the number of point charges are unchanged (revolute joints keep the lengths).

    Attributes
    ----------
    length, two_length
        ``(n, M)`` link length ``L_s`` (m), and ``2 L_s``, repeated for every point (contiguous
        arrays: a column broadcast costs twice as much as a plain product at this size).
    energy_weights
        ``(n, M)`` ``k Q_s q_m / L_s``: the energy is ``sum_sm energy_weights_sm φ_sm``.
    force_scale
        ``(n,)`` ``2 k Q_s``: the force on point ``m`` from link ``s`` is
        ``2 k Q_s q_m / conj(h_sm)`` (see :func:`ps_rigid_planar`).
    suffix
        ``(n, n)`` upper-triangular ``force_scale`` matrix, whose product is the suffix sum over
        links (one BLAS call instead of a scaling and a cumulative sum), for ``n <= 64``;
        ``None`` for longer chains, which use the O(n) cumulative sum.
    """

    length: FloatArray
    two_length: FloatArray
    energy_weights: FloatArray
    force_scale: FloatArray
    suffix: FloatArray | None
    point_charge: FloatArray
    """``(M,)`` the point charges ``q_m``."""

    @classmethod
    def build(
        cls, length: FloatArray, link_charge: FloatArray, k: float, point_charge: FloatArray
    ) -> RigidChain:
        """Constants for links of ``length`` (m) and ``link_charge`` against ``point_charge``."""
        n = length.shape[0]
        full = np.repeat(length[:, None], point_charge.shape[0], axis=1)
        weights = np.multiply.outer(k * link_charge / length, point_charge)
        force = (2.0 * k) * link_charge
        suffix = np.triu(np.ones((n, n))) * force[None, :] if n <= 64 else None
        charges = np.ascontiguousarray(point_charge, dtype=np.float64)
        return cls(full, 2.0 * full, weights, force, suffix, charges)


def planar_point_coefficients(p: ComplexArray, qp: FloatArray) -> FloatArray:
    """``(2M, 4)`` real matrix of the complex products ``y @ [q p, q]`` in :func:`ps_rigid_planar`.

    With ``y`` viewed as reals ``[Re y_0, Im y_0, Re y_1, ...]``, ``y.view(float) @ C`` returns
    ``[Re, Im]`` of ``sum_m y_m q_m p_m`` and of ``sum_m y_m q_m`` (a real BLAS call; the
    complex one costs more at this size).
    """
    m = p.shape[0]
    c = p * qp
    out = np.zeros((m, 2, 4))
    out[:, 0, 0] = c.real
    out[:, 0, 1] = c.imag
    out[:, 0, 2] = qp
    out[:, 1, 0] = -c.imag
    out[:, 1, 1] = c.real
    out[:, 1, 3] = qp
    return out.reshape(2 * m, 4)


def _rigid_energy(
    phi: FloatArray, ra: FloatArray, rb: FloatArray, chain: RigidChain
) -> float | None:
    """Energy of the fused kernels from ``phi = 1 / |h|²`` (overwritten), or ``None``.

    ``1/(2Δ) = r_a r_b / |h|²``, then ``E = sum k (Q/L) q log1p(2 L (S + L) / (2Δ))``.
    ``None`` when a pair may be within the contact tolerance (``PHI_CONTACT``; inf and nan
    from an exact contact fail the same test).
    """
    phi *= ra  # (the callers silence the inf/nan of an exact contact)
    phi *= rb  # 1 / (2Δ)
    phi *= chain.two_length
    s_plus_l = ra + rb
    s_plus_l += chain.length
    phi *= s_plus_l  # 2 L (S + L) / (2Δ)
    if not phi.max() < PHI_CONTACT:  # also false for nan
        return None
    np.log1p(phi, out=phi)
    return float(np.vdot(phi, chain.energy_weights))


def ps_rigid_planar_reference(
    z: ComplexArray,
    axes: ComplexArray,
    p: ComplexArray,
    chain: RigidChain,
    coefficients: FloatArray,
    gradient: bool,
) -> RigidResult | None:
    """Point-charge energy of a planar chain of rigid links and its joint gradient (NumPy).

    The reference of the compiled :func:`ps_rigid_planar` (and its test oracle).

    The chain's nodes are ``z`` (``(n + 1,)`` complex: joint origins, then the tip), joint ``j``
    sits at ``z[j]`` and moves the nodes after it by ``axes[j] (z_k - z_j)`` per radian
    (``axes = i s_j``, the planar kernel's). With ``a = A - P``, ``b = B - P`` for link ``s``
    (``A = z_s``, ``B = z_{s+1}``) and point ``m``, ``h = r_b a + r_a b = r_a r_b (u_a + u_b)``:

    * ``2Δ = S² - L² = |h|² / (r_a r_b)`` without cancellation (``S = r_a + r_b``), and the
      energy is ``k (Q/L) q ln(1 + 2 L (S + L) / (2Δ))`` (eq. 13's integral in closed form);
    * the force on the *point* is ``-grad_P E = -(kQq/Δ)(u_a + u_b) = -2kQq / conj(h)``.

    A rigid link's energy does not change when the link and the point turn together, so
    turning joint ``j`` changes it as turning the point by ``-dθ`` about ``z_j`` would, for
    every link ``s >= j``:
    ``dE/dθ_j = -Re(axes_j sum_{s>=j} sum_m conj(grad_P E)(p_m - z_j))``. That is two complex
    sums per link (``sum_m q_m p_m / h`` and ``sum_m q_m / h``, one real matrix product) and one
    suffix sum over links: no per-node gradient, no direction terms, O(n M).

    Returns a :class:`RigidResult`, or ``None`` when some pair may be in contact (the caller
    then uses :func:`ps_nodes`, which raises the precise :class:`ContactError`);
    ``joint_gradient`` is ``None`` without ``gradient``.
    """
    rv = z[:, None] - p  # (n + 1, M): node - point
    r = np.abs(rv)
    ra = r[:-1]
    rb = r[1:]
    rc = r.astype(np.complex128)  # complex x complex products are cheaper than mixed ones
    h = rv[:-1] * rc[1:]
    h += rv[1:] * rc[:-1]
    # h = 0 only at exact contact (a point on a link or a node): inf/nan, caught below
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        y = np.divide(1.0, h)
        phi = np.abs(y)
        phi *= phi  # 1 / |h|²
        value = _rigid_energy(phi, ra, rb, chain)
    if value is None:
        return None
    if not gradient:
        return RigidResult(value, None)
    sums = np.dot(y.view(np.float64), coefficients)  # (n, 4): [sum q p / h, sum q / h]
    if chain.suffix is not None:
        suffix = np.dot(chain.suffix, sums)
    else:
        sums *= chain.force_scale[:, None]
        suffix = np.cumsum(sums[::-1], axis=0)[::-1]
    pair = suffix.view(np.complex128)
    lever = z[:-1] * pair[:, 1]
    np.subtract(pair[:, 0], lever, out=lever)
    lever *= axes
    return RigidResult(value, np.negative(lever.real))


def ps_rigid_planar(
    z: ComplexArray,
    axes: ComplexArray,
    p: ComplexArray,
    chain: RigidChain,
    gradient: bool,
    energy: bool = True,
) -> RigidResult | None:
    """:func:`ps_rigid_planar_reference` compiled: the same closed forms in one pass.

    One loop over the (link, point) pairs gives the energy and the two complex sums per link;
    one backward loop gives the suffix sums and the joint gradient; the returns are the
    reference's (which takes the matrix form of the sums, ``coefficients``, as well). With
    ``energy`` false the energy is NaN (not computed: the gradient alone skips a logarithm
    per pair); the contact test is made either way.
    """
    grad = np.empty(axes.shape[0])
    ok, value = _rigid_planar_pass(
        z, axes, p, chain.length, chain.energy_weights, chain.force_scale, chain.point_charge,
        gradient, energy, grad,
    )  # fmt: skip
    if not ok:
        return None
    return RigidResult(value, grad if gradient else None)


@numba.njit(cache=True, inline="always")
def _pair_phi(ra, rb, h2, length) -> tuple[float, float, int]:
    """``1 / |h|²``, ``phi = 2 L (S + L) / (2Δ)`` and 1 where the pair may be in contact.

    ``1 / |h|²`` is taken of ``max(|h|², tiny)``: the same for every pair not in exact contact,
    and finite for those (flagged by ``|h|² > 0`` failing; inf and nan fail the tests too).
    """
    inverse = 1.0 / max(h2, _TINY)
    value = (ra * rb * inverse) * (2.0 * length) * (ra + rb + length)
    return inverse, value, int(not ((h2 > 0.0) & (value < PHI_CONTACT)))


@numba.njit(cache=True, inline="always")
def _planar_point_column(zr, zi, point, charge, lengths, column, sums, phi, store) -> int:
    """Point ``point``'s pairs with every link: its terms added to ``sums``; ``phi`` if ``store``.

    Returns the number of pairs that may be within the contact tolerance (:func:`_pair_phi`).
    """
    n = lengths.shape[0]
    pr, pi = point.real, point.imag
    for k in range(n + 1):
        column[0, k], column[1, k] = zr[k] - pr, zi[k] - pi
        column[2, k] = math.sqrt(column[0, k] * column[0, k] + column[1, k] * column[1, k])
    bad = 0
    for s in range(n):
        ra, rb = column[2, s], column[2, s + 1]
        h_re = column[0, s] * rb + column[0, s + 1] * ra
        h_im = column[1, s] * rb + column[1, s + 1] * ra
        h2 = h_re * h_re + h_im * h_im
        inverse, value, contact = _pair_phi(ra, rb, h2, lengths[s])
        bad += contact
        if store:
            phi[s] = value
        c = charge * inverse
        y_re, y_im = c * h_re, -c * h_im  # q_m conj(h) / |h|^2
        sums[0, s] += pr * y_re - pi * y_im
        sums[1, s] += pr * y_im + pi * y_re
        sums[2, s] += y_re
        sums[3, s] += y_im
    return bad


@kernel((C1, C1, C1, F2, F2, F1, F1, BOOL, BOOL, F1))
def _rigid_planar_pass(z, axes, p, length, weights, force, charge, gradient, energy, grad):
    """The compiled loops of :func:`ps_rigid_planar`: ``(ok, value)``, ``grad`` filled.

    ``ok`` is false when some pair may be within the contact tolerance (as the reference).
    The points in the outer loop and the chain in the inner one (:func:`_planar_point_column`):
    contiguous columns without a branch, which the compiler turns into vector instructions,
    while each link's sums still add the points in order.
    """
    n, m = axes.shape[0], p.shape[0]
    zr, zi, lengths = np.empty(n + 1), np.empty(n + 1), np.empty(n)
    for k in range(n + 1):
        zr[k], zi[k] = z[k].real, z[k].imag
    for s in range(n):
        lengths[s] = length[s, 0]  # one length per link (RigidChain repeats it per point)
    sums = np.zeros((4, n))  # Re, Im of sum_m q_m p_m / h_sm and of sum_m q_m / h_sm
    phi = np.empty((m if energy else 1, n))  # each pair's phi, for the energy
    column = np.empty((3, n + 1))  # one point's offsets from the nodes and their lengths
    bad = 0
    for j in range(m):
        row = phi[j if energy else 0]
        bad += _planar_point_column(zr, zi, p[j], charge[j], lengths, column, sums, row, energy)
    if bad:
        return False, 0.0
    value = 0.0
    for s in range(n if energy else 0):
        for j in range(m):
            value += weights[s, j] * math.log1p(phi[j, s])
    if gradient:
        pair_p, pair_q = 0.0j, 0.0j
        for s in range(n - 1, -1, -1):
            pair_p += force[s] * complex(sums[0, s], sums[1, s])
            pair_q += force[s] * complex(sums[2, s], sums[3, s])
            grad[s] = -((pair_p - z[s] * pair_q) * axes[s]).real
    return True, value if energy else math.nan


def spatial_point_coefficients(p: FloatArray, qp: FloatArray) -> FloatArray:
    """``(3, M, 6)`` matrices of the sums ``[sum_m q_m p_m x y_m, sum_m q_m y_m]``.

    For the ``(3, n, M)`` component planes ``y`` of :func:`ps_rigid_spatial`,
    ``(y @ C).sum(0)`` is ``(n, 6)``: the cross product ``p x y = [p]_x y`` and the plain sum
    as one batched real matrix product.
    """
    m = p.shape[0]
    c = np.zeros((3, m, 6))
    px, py, pz = (p * qp[:, None]).T
    # (p x y)_i = sum_j ([p]_x)_ij y_j; row j of c holds the coefficients of y_j
    c[1, :, 0], c[2, :, 0] = -pz, py
    c[0, :, 1], c[2, :, 1] = pz, -px
    c[0, :, 2], c[1, :, 2] = -py, px
    c[0, :, 3] = c[1, :, 4] = c[2, :, 5] = qp
    return c


def ps_rigid_spatial_reference(
    xt: FloatArray,
    axes: FloatArray,
    origins: FloatArray,
    pt: FloatArray,
    chain: RigidChain,
    coefficients: FloatArray,
    gradient: bool,
) -> RigidResult | None:
    """:func:`ps_rigid_planar_reference` in space: rigid links, revolute joints, point charges.

    The NumPy reference of the compiled :func:`ps_rigid_spatial` (and its test oracle).

    ``xt`` is the ``(3, n + 1)`` chain nodes, ``pt`` the ``(3, M)`` points, ``axes`` and
    ``origins`` the ``(n, 3)`` world joint axes and origins. With ``h = r_b a + r_a b``, the
    force on point ``m`` from link ``s`` is ``-2 k Q_s q_m h / |h|²`` and turning joint ``j``
    changes the energy by ``dE/dθ_j = -ω_j . sum_{s>=j} sum_m (p_m - o_j) x grad_P E`` (the
    rigid-rotation argument of the planar kernel). Component planes ``(3, n + 1, M)`` keep every
    array operation contiguous. Returns a :class:`RigidResult`, or ``None`` when a pair may be
    in contact.
    """
    rv = xt[:, :, None] - pt[:, None, :]  # (3, n + 1, M): node - point
    r = np.sqrt(np.einsum("dnm,dnm->nm", rv, rv))
    ra = r[:-1]
    rb = r[1:]
    h = rv[:, :-1] * rb
    h += rv[:, 1:] * ra
    h2 = np.einsum("dnm,dnm->nm", h, h)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        phi = np.divide(1.0, h2)  # |h|² = 0 only at exact contact: caught below
        h *= phi  # h / |h|²
        value = _rigid_energy(phi, ra, rb, chain)
    if value is None:
        return None
    if not gradient:
        return RigidResult(value, None)
    sums = np.matmul(h, coefficients).sum(axis=0)  # (n, 6): [sum q p x h/|h|², sum q h/|h|²]
    if chain.suffix is not None:
        suffix = np.dot(chain.suffix, sums)
    else:
        sums *= chain.force_scale[:, None]
        suffix = np.cumsum(sums[::-1], axis=0)[::-1]
    moment, force = suffix[:, :3], suffix[:, 3:]
    o0, o1, o2 = origins[:, 0], origins[:, 1], origins[:, 2]
    lever = np.empty_like(moment)  # moment - o x force
    np.subtract(moment[:, 0], o1 * force[:, 2] - o2 * force[:, 1], out=lever[:, 0])
    np.subtract(moment[:, 1], o2 * force[:, 0] - o0 * force[:, 2], out=lever[:, 1])
    np.subtract(moment[:, 2], o0 * force[:, 1] - o1 * force[:, 0], out=lever[:, 2])
    return RigidResult(value, np.negative(np.einsum("nd,nd->n", axes, lever)))


def ps_rigid_spatial(
    xt: FloatArray,
    axes: FloatArray,
    origins: FloatArray,
    pt: FloatArray,
    chain: RigidChain,
    gradient: bool,
    energy: bool = True,
) -> RigidResult | None:
    """:func:`ps_rigid_spatial_reference` compiled: the same closed forms in one pass.

    The returns are the reference's (which takes ``coefficients`` as well); with ``energy``
    false the energy is NaN (not computed), as in :func:`ps_rigid_planar`.
    """
    grad = np.empty(axes.shape[0])
    ok, value = _rigid_spatial_pass(
        xt, np.ascontiguousarray(axes), np.ascontiguousarray(origins), pt, chain.length,
        chain.energy_weights, chain.force_scale, chain.point_charge, gradient, energy, grad,
    )  # fmt: skip
    if not ok:
        return None
    return RigidResult(value, grad if gradient else None)


@numba.njit(cache=True, inline="always")
def _spatial_point_column(xt, pt, j, charge, lengths, column, sums, phi, store) -> int:
    """:func:`_planar_point_column` in space, for point ``pt[:, j]``."""
    n = lengths.shape[0]
    px, py, pz = pt[0, j], pt[1, j], pt[2, j]
    for k in range(n + 1):
        column[0, k], column[1, k], column[2, k] = xt[0, k] - px, xt[1, k] - py, xt[2, k] - pz
        x, y, w = column[0, k], column[1, k], column[2, k]
        column[3, k] = math.sqrt(x * x + y * y + w * w)
    bad = 0
    for s in range(n):
        ra, rb = column[3, s], column[3, s + 1]
        hx = column[0, s] * rb + column[0, s + 1] * ra
        hy = column[1, s] * rb + column[1, s + 1] * ra
        hz = column[2, s] * rb + column[2, s + 1] * ra
        h2 = hx * hx + hy * hy + hz * hz
        inverse, value, contact = _pair_phi(ra, rb, h2, lengths[s])
        bad += contact
        if store:
            phi[s] = value
        q = charge * inverse
        hx, hy, hz = q * hx, q * hy, q * hz
        sums[0, s] += py * hz - pz * hy
        sums[1, s] += pz * hx - px * hz
        sums[2, s] += px * hy - py * hx
        sums[3, s] += hx
        sums[4, s] += hy
        sums[5, s] += hz
    return bad


@kernel((F2, F2, F2, F2, F2, F2, F1, F1, BOOL, BOOL, F1))
def _rigid_spatial_pass(xt, axes, origins, pt, length, weights, force, charge, gradient, energy,
                        grad):  # fmt: skip
    """The compiled loops of :func:`ps_rigid_spatial`: ``(ok, value)``; ``grad`` filled.

    The points in the outer loop and the chain in the inner one, as in the plane
    (:func:`_spatial_point_column`).
    """
    n, m = axes.shape[0], pt.shape[1]
    lengths = np.empty(n)
    for s in range(n):
        lengths[s] = length[s, 0]  # one length per link (RigidChain repeats it per point)
    sums = np.zeros((6, n))  # [sum_m q_m p_m x h/|h|², sum_m q_m h/|h|²] per link
    phi = np.empty((m if energy else 1, n))  # each pair's phi, for the energy
    column = np.empty((4, n + 1))  # one point's offsets from the nodes and their lengths
    bad = 0
    for j in range(m):
        row = phi[j if energy else 0]
        bad += _spatial_point_column(xt, pt, j, charge[j], lengths, column, sums, row, energy)
    if bad:
        return False, 0.0
    value = 0.0
    for s in range(n if energy else 0):
        for j in range(m):
            value += weights[s, j] * math.log1p(phi[j, s])
    if gradient:
        acc = np.zeros(6)
        for s in range(n - 1, -1, -1):
            for c in range(6):
                acc[c] += force[s] * sums[c, s]
            ox, oy, oz = origins[s, 0], origins[s, 1], origins[s, 2]
            lx = acc[0] - (oy * acc[5] - oz * acc[4])
            ly = acc[1] - (oz * acc[3] - ox * acc[5])
            lz = acc[2] - (ox * acc[4] - oy * acc[3])
            grad[s] = -(axes[s, 0] * lx + axes[s, 1] * ly + axes[s, 2] * lz)
    return True, value if energy else math.nan
