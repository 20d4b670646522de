"""Closed-form Coulomb kernels between uniform line charges and point charges.

Links of the manipulator and obstacles are modelled as in section 3 of the paper: a link is a
straight segment carrying a total charge ``Q`` spread uniformly (density ``λ = Q / L``), an
obstacle is a point charge ``q`` (eqs. 12-15) or another uniform line charge. With Coulomb's law
(eq. 12, constant ``k > 0``) the interaction energies are

* point ``P`` (charge ``q``) and segment ``A→B`` (charge ``Q``, length ``L``)::

      E = k q (Q/L) ∫_0^L ds / |P - x(s)| = k q (Q/L) ln((r_a + r_b + L) / (r_a + r_b - L))

* segment ``A→B`` (``Q1``, ``L1``) and segment ``C→D`` (``Q2``, ``L2``)::

      E = k (Q1/L1) (Q2/L2) ∫_0^L1 ∫_0^L2 ds dt / |P(s) - Q(t)|

Every kernel is exact (closed form, no quadrature), vectorised over all link/obstacle pairs by
broadcasting, and returns the gradient with respect to the link end points with the *total* charge
of each segment held fixed (so stretching a link lowers its density). Units: lengths in whatever
unit the coordinates use, charges in charge units, energies in units of ``k * charge² / length``,
gradients in energy per length. The stable forms, the degenerate cases and the correction of the
paper's eq. 14 are described in ``docs/coulomb.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp.errors import ContactError, NonFiniteError, ParameterError, ShapeError

__all__ = [
    "CONTACT_TOL",
    "Distances",
    "EnergyGradient",
    # compiled chain kernels (ElectricPotential's, and the tests'): arrays in, no validation
    "planar_point_coefficients",
    "point_segment_distances",
    "point_segment_energy",
    "point_segment_pair_energies",
    "ps_distances",
    "ps_min_distance",
    "ps_nodes",
    "ps_planar_min_distance",
    "ps_rigid_planar",
    "ps_rigid_spatial",
    "ps_spatial_min_distance",
    "segment_segment_distances",
    "segment_segment_energy",
    "segment_segment_pair_energies",
    "spatial_point_coefficients",
    "ss_distances",
    "ss_nodes",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
Vec = Sequence[NDArray]  # a vector as a tuple of broadcastable component arrays

#: Relative contact tolerance. A point charge is "on" a link when the semi-minor axis of the
#: prolate spheroid with foci at the link end points through the point (an equipotential of the
#: line charge) is at most ``CONTACT_TOL * L``; this bounds the energy by ≈ ``-2 ln CONTACT_TOL``
#: times ``k q Q / L`` and keeps every returned number finite.
CONTACT_TOL = 1e-12

# Below this sine of the angle between two segments the general segment-segment closed form
# loses ~eps/sin (values) to ~eps/sin² (some gradient components); such pairs are re-evaluated in
# extended precision (np.longdouble, 64-bit mantissa on x86-64 Linux).
_SIN_EXTENDED = 1e-3
# Below these sines the segments are treated as exactly parallel (seg. 2 rotated about its
# midpoint onto the direction of seg. 1), whose closed form errs by O(sin θ). The crossovers
# balance that against the measured extended-precision errors (~0.05 eps/sin for values,
# ~4e-3 eps/sin² for gradients); they adapt if np.longdouble is only double precision.
_EPS_EXT = float(np.finfo(np.longdouble).eps)
_SIN_PARALLEL_VALUE = float(np.sqrt(0.05 * _EPS_EXT / 3.0))
_SIN_PARALLEL_GRAD = float(np.cbrt(4e-3 * _EPS_EXT / 2.0))
# Smallest sine² used in divisions of the general form (the affected pairs are recomputed).
_S2_FLOOR = 1e-60
_TINY = 1e-300
# Far from the link the general form is ill-conditioned as well: its gradient errs by about
# 3.5 eps (R/L1)² (L1/min(L1, L2)) / sin²θ (R the distance, measured: up to 8e-5 at
# sin θ = 1.4e-3, R = 600 L1), as the large terms σ_A (φ2(B) - φ2(A)) and τ_C (φ1(D) - φ1(C)),
# each ~ R/sin θ times a far-field difference of potentials, cancel. Pairs whose estimate
# exceeds _GRAD_TOL are re-evaluated: by Gauss-Legendre over the link of the obstacle's
# cancellation-free potential and field (_ss_far) when at least 2 L1 apart, otherwise as the
# nearly parallel pairs. Tiers: (distance / L1 at least, nodes), errors <= 6e-13 measured.
_GRAD_TOL = 1e-6
_FAR_K = _GRAD_TOL / (3.5 * float(np.finfo(np.float64).eps))
_FAR_TIERS = ((100.0, 3), (25.0, 4), (4.0, 6), (2.0, 8))


@dataclass(frozen=True)
class EnergyGradient:
    """Total interaction energy and its gradient with respect to the link end points.

    Attributes
    ----------
    value : float
        Energy summed over all link/obstacle pairs (units of ``k * charge² / length``).
    grad_start : NDArray[np.float64] or None
        ``(S, d)`` derivative of ``value`` with respect to each link's start point
        (energy / length); ``None`` when the gradient was not requested.
    grad_end : NDArray[np.float64] or None
        ``(S, d)`` derivative with respect to each link's end point; ``None`` likewise.
    """

    value: float
    grad_start: FloatArray | None
    grad_end: FloatArray | None


class Distances:
    """Minimum Euclidean distances between link segments and obstacles.

    Only ``distance`` is computed up front; the ``(S, M, d)`` closest points and gradients are
    built on first access (most callers read a handful of pairs: :meth:`pair_gradients`).

    Attributes
    ----------
    distance : NDArray[np.float64]
        ``(S, M)`` minimum distance (length units).
    closest_on_segment : NDArray[np.float64]
        ``(S, M, d)`` closest point on each link segment.
    closest_on_obstacle : NDArray[np.float64]
        ``(S, M, d)`` closest point on each obstacle (the point itself for point obstacles).
    grad_start : NDArray[np.float64]
        ``(S, M, d)`` (sub)gradient of ``distance`` with respect to the link start point,
        ``(1 - u) n`` with ``u`` the link parameter of the closest point and ``n`` the unit
        separation (zero where the distance is zero).
    grad_end : NDArray[np.float64]
        ``(S, M, d)`` (sub)gradient with respect to the link end point, ``u n``.
    """

    __slots__ = ("_a0", "_ab", "_c0", "_d2", "_lazy", "_sep", "_t", "_u", "distance")

    def __init__(self, distance, sep, a0, ab, u, c0, d2=None, t=None) -> None:
        # sep[i, j]: closest point on link i minus closest point on obstacle j, (S, M, d);
        # closest points: a0[i] + u[i, j] ab[i] on the links, c0[j] + t[i, j] d2[j] on the
        # obstacles (c0[j] itself for point obstacles: d2 is None)
        self.distance = distance
        self._sep = sep
        self._a0, self._ab, self._u, self._c0, self._d2, self._t = a0, ab, u, c0, d2, t
        self._lazy: dict = {}

    def _gradients(self, i, j) -> tuple[FloatArray, FloatArray]:
        dist = self.distance[i, j]
        n = self._sep[i, j] / np.where(dist > 0.0, dist, 1.0)[..., None]  # zero sep.: zero
        u = self._u[i, j][..., None]
        return n - u * n, u * n

    def pair_gradients(
        self, link: NDArray[np.intp], obstacle: NDArray[np.intp]
    ) -> tuple[FloatArray, FloatArray]:
        """``(P, d)`` gradients with respect to the start and end of pairs ``(link, obstacle)``."""
        return self._gradients(link, obstacle)

    def pair_contacts(
        self, link: NDArray[np.intp], obstacle: NDArray[np.intp]
    ) -> tuple[FloatArray, FloatArray]:
        """``(P, d)`` closest points on the obstacles and unit separations of pairs.

        The separation points from the obstacle to the link (zero where the distance is zero),
        so it is the gradient of the distance with respect to the link's closest point.
        """
        dist = self.distance[link, obstacle]
        normal = self._sep[link, obstacle] / np.where(dist > 0.0, dist, 1.0)[:, None]
        if self._d2 is None:
            return self._c0[obstacle], normal
        return self._c0[obstacle] + self._t[link, obstacle][:, None] * self._d2[obstacle], normal

    def _full(self, name: str) -> FloatArray:
        lazy = self._lazy
        if name not in lazy:
            s, m = self.distance.shape
            i, j = np.arange(s)[:, None], np.arange(m)[None, :]
            u = self._u[..., None]
            p = self._a0[:, None, :] + u * self._ab[:, None, :]
            q = self._c0[None] if self._d2 is None else self._c0 + self._t[..., None] * self._d2
            lazy["closest_on_segment"] = p
            lazy["closest_on_obstacle"] = np.broadcast_to(q, p.shape).copy()
            lazy["grad_start"], lazy["grad_end"] = self._gradients(i, j)
        return lazy[name]

    @property
    def closest_on_segment(self) -> FloatArray:
        """``(S, M, d)`` closest point on each link segment."""
        return self._full("closest_on_segment")

    @property
    def closest_on_obstacle(self) -> FloatArray:
        """``(S, M, d)`` closest point on each obstacle."""
        return self._full("closest_on_obstacle")

    @property
    def grad_start(self) -> FloatArray:
        """``(S, M, d)`` gradient of ``distance`` with respect to the link start point."""
        return self._full("grad_start")

    @property
    def grad_end(self) -> FloatArray:
        """``(S, M, d)`` gradient of ``distance`` with respect to the link end point."""
        return self._full("grad_end")


# --------------------------------------------------------------------------------------------
# input checking
# --------------------------------------------------------------------------------------------


def _coords(x: ArrayLike, name: str, dim: int | None) -> FloatArray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise ShapeError(f"{name} must have shape (n, 2) or (n, 3), got {a.shape}")
    if dim is not None and a.shape[1] != dim:
        raise ShapeError(f"{name} has dimension {a.shape[1]}, expected {dim}")
    return a


def _charges(x: ArrayLike, n: int, name: str) -> FloatArray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (n,):
        raise ShapeError(f"{name} must have shape ({n},), got {a.shape}")
    return a


def _check_finite(**arrays: FloatArray | float) -> None:
    # one reduction for the common all-finite case; the per-array pass names the culprit
    if np.isfinite(sum(float(np.sum(a)) for a in arrays.values())):
        return
    for name, a in arrays.items():
        if not np.isfinite(a).all():
            raise NonFiniteError(f"{name} contains NaN or inf")


def _segments(starts: ArrayLike, ends: ArrayLike, name: str, dim: int | None = None):
    a = _coords(starts, f"{name} starts", dim)
    b = _coords(ends, f"{name} ends", a.shape[1])
    if b.shape != a.shape:
        raise ShapeError(f"{name} starts {a.shape} and ends {b.shape} differ in shape")
    return a, b


def _lengths(a: FloatArray, b: FloatArray, name: str) -> tuple[FloatArray, FloatArray]:
    """Return (d, n) unit directions and (n,) lengths; zero-length segments are rejected."""
    ab = (b - a).T
    length = np.sqrt((ab * ab).sum(0))
    if (length == 0.0).any():
        raise ParameterError(
            f"{name} contain zero-length segments; pass them as point charges instead"
        )
    return ab / length, length


# --------------------------------------------------------------------------------------------
# point charge / line charge
# --------------------------------------------------------------------------------------------


def _dot(u: Vec, v: Vec) -> NDArray:
    """Dot product of two vectors given as tuples of (broadcastable) component arrays."""
    out = u[0] * v[0]
    for x, y in zip(u[1:], v[1:], strict=True):
        out = out + x * y
    return out


def _cross(u: Vec, v: Vec) -> Vec:
    """Cross product of two 3-vectors given as component tuples."""
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def _delta(ra: NDArray, rb: NDArray, ua: Vec, ub: Vec) -> NDArray:
    """``delta = (S² - L²)/2 = ra rb (1 + cos γ)`` of a point X and a segment, cancellation-free.

    ``ra, rb`` are the distances of X to the end points, ``ua, ub`` the unit vectors from X to
    them and γ the angle between those. ``ra rb + a·b`` cancels beside the segment (γ → π), the
    equal ``ra rb |ua + ub|² / 2`` does not. ``sqrt(delta/2)`` is the semi-minor axis of the
    prolate spheroid with foci at the end points through X (an equipotential surface).
    """
    hs = [x + y for x, y in zip(ua, ub, strict=True)]
    return (0.5 * ra) * rb * _dot(hs, hs)


def _potential(ra: NDArray, rb: NDArray, delta: NDArray, length: NDArray) -> NDArray:
    """Dimensionless potential ``∫_0^L ds / |X - x(s)| = ln((S+L)/(S-L))`` of a segment.

    Evaluated as ``log1p(L (S+L) / delta)`` (``S - L = 2 delta / (S + L)``), which keeps full
    relative accuracy in the far field, where ``(S+L)/(S-L) → 1``, and near the segment, where
    ``S - L`` would cancel.
    """
    return np.log1p(length * (ra + rb + length) / delta)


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
    a0, b0 = _segments(starts, ends, "link")
    p = _coords(points, "points", a0.shape[1])
    qs = _charges(seg_charges, a0.shape[0], "seg_charges")
    qp = _charges(point_charges, p.shape[0], "point_charges")
    _check_finite(starts=a0, ends=b0, seg_charges=qs, points=p, point_charges=qp, k=k)
    e, length = _lengths(a0, b0, "links")
    at, bt, pt = (np.ascontiguousarray(x.T) for x in (a0, b0, p))
    # pair arrays are (M, S): the long link axis innermost keeps broadcasting contiguous
    a = [at[i] - pt[i][:, None] for i in range(len(at))]  # start - point
    b = [bt[i] - pt[i][:, None] for i in range(len(at))]
    ra = np.sqrt(_dot(a, a))
    rb = np.sqrt(_dot(b, b))
    ira = 1.0 / (ra + _TINY)  # a point on an end point gives ua = 0 and delta = 0 (contact)
    irb = 1.0 / (rb + _TINY)
    delta = _delta(ra, rb, [x * ira for x in a], [x * irb for x in b])
    _raise_point_contact(delta, length)
    phi = _potential(ra, rb, delta, length)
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

    Returns ``(value, grad, work)``: the total energy, the ``(n, d)`` gradient with respect to
    the nodes (``None`` without ``gradient``) and ``work = (R, r, ab, L2)``, the ``(d, M, n)``
    node-minus-point vectors, their lengths ``(M, n)``, the ``(d, S)`` link vectors and their
    squared lengths, for :func:`ps_min_distance`.
    """
    rv = xt[:, None, :] - p.T[:, :, None]  # (d, M, n): node - point
    r = np.sqrt(np.einsum("dmn,dmn->mn", rv, rv))
    ir = r + _TINY  # a point on a node gives U = 0 and delta = 0 (contact)
    np.divide(1.0, ir, out=ir)
    uv = rv * ir
    ra = r[:, ia]
    rb = r[:, ib]
    hs = uv[:, :, ia] + uv[:, :, ib]
    d2 = np.einsum("dms,dms->ms", hs, hs)  # 2 delta = ra rb |ua + ub|^2 (see _delta)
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
    phi = sab + length  # log1p(L (S + L) / delta), see _potential
    phi *= length
    phi /= d2
    phi += phi
    np.log1p(phi, out=phi)
    kql = (k * qs) / length
    es = (qp @ phi) * kql  # energy of each link
    value = float(es.sum())
    work = (rv, r, ab, l2)
    if not gradient:
        return value, None, work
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
    return value, grad, work


#: Above this value of ``L (S + L) / Δ`` (see :func:`ps_rigid_planar`) a pair may be within the
#: contact tolerance: contact means ``2Δ <= 4 CONTACT_TOL² L²`` and ``S >= L``, so it implies
#: ``L (S + L) / Δ >= 1 / CONTACT_TOL²``.
_PHI_CONTACT = 1.0 / CONTACT_TOL**2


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
        return cls(full, 2.0 * full, weights, force, suffix)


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
    ``None`` when a pair may be within the contact tolerance (``_PHI_CONTACT``; inf and nan
    from an exact contact fail the same test).
    """
    phi *= ra  # (the callers silence the inf/nan of an exact contact)
    phi *= rb  # 1 / (2Δ)
    phi *= chain.two_length
    s_plus_l = ra + rb
    s_plus_l += chain.length
    phi *= s_plus_l  # 2 L (S + L) / (2Δ)
    if not phi.max() < _PHI_CONTACT:  # also false for nan
        return None
    np.log1p(phi, out=phi)
    return float(np.vdot(phi, chain.energy_weights))


def ps_rigid_planar(
    z: ComplexArray,
    axes: ComplexArray,
    p: ComplexArray,
    chain: RigidChain,
    coefficients: FloatArray,
    gradient: bool,
) -> tuple[float, FloatArray | None, ComplexArray] | None:
    """Point-charge energy of a planar chain of rigid links and its joint gradient, fused.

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

    Returns ``(value, joint_gradient, node_minus_point)`` or ``None`` when some pair may be in
    contact (the caller then uses :func:`ps_nodes`, which raises the precise
    :class:`ContactError`); ``joint_gradient`` is ``None`` without ``gradient``.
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
        return value, None, rv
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
    return value, np.negative(lever.real), rv


def ps_planar_min_distance(z: ComplexArray, rv: ComplexArray, length: FloatArray) -> float:
    """Smallest link-point distance from :func:`ps_rigid_planar`'s node-minus-point ``rv``.

    In the frame of link ``s`` (``x`` along the link from its start ``A``), ``w = (A - P)
    conj(B - A) / L`` holds ``-x_P`` and the offset; the closest point is ``x`` clipped to
    ``[0, L]``. ``length`` is the chain's ``(n, M)`` link-length array.
    """
    e = np.conj(z[1:] - z[:-1])
    e /= length[:, 0]
    w = rv[:-1] * e[:, None]
    along = w.real
    excess = np.negative(along)
    np.maximum(excess, 0.0, out=excess)
    np.minimum(excess, length, out=excess)
    excess += along
    return float(np.hypot(excess, w.imag).min())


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


def ps_rigid_spatial(
    xt: FloatArray,
    axes: FloatArray,
    origins: FloatArray,
    pt: FloatArray,
    chain: RigidChain,
    coefficients: FloatArray,
    gradient: bool,
) -> tuple[float, FloatArray | None, FloatArray] | None:
    """:func:`ps_rigid_planar` in space: rigid links, revolute joints, point charges.

    ``xt`` is the ``(3, n + 1)`` chain nodes, ``pt`` the ``(3, M)`` points, ``axes`` and
    ``origins`` the ``(n, 3)`` world joint axes and origins. With ``h = r_b a + r_a b``, the
    force on point ``m`` from link ``s`` is ``-2 k Q_s q_m h / |h|²`` and turning joint ``j``
    changes the energy by ``dE/dθ_j = -ω_j . sum_{s>=j} sum_m (p_m - o_j) x grad_P E`` (the
    rigid-rotation argument of the planar kernel). Component planes ``(3, n + 1, M)`` keep every
    array operation contiguous. Returns ``(value, joint_gradient, node_minus_point)`` or
    ``None`` when a pair may be in contact.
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
        return value, None, rv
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
    return value, np.negative(np.einsum("nd,nd->n", axes, lever)), rv


def ps_spatial_min_distance(xt: FloatArray, rv: FloatArray, length: FloatArray) -> float:
    """Smallest link-point distance from :func:`ps_rigid_spatial`'s ``(3, n + 1, M)`` ``rv``."""
    a = rv[:, :-1]  # start - point
    ab = xt[:, 1:] - xt[:, :-1]  # (3, n)
    u = np.einsum("dnm,dn->nm", a, ab)
    u /= -(length * length)
    np.clip(u, 0.0, 1.0, out=u)
    diff = a + u * ab[:, :, None]
    return float(np.sqrt(np.einsum("dnm,dnm->nm", diff, diff).min()))


def ps_min_distance(work, ia) -> float:
    """Smallest link-point distance from the ``work`` arrays of :func:`ps_nodes`."""
    rv, _, ab, l2 = work
    ra = rv[:, :, ia]  # start - point
    u = np.einsum("dms,ds->ms", ra, ab)
    u /= -l2
    np.clip(u, 0.0, 1.0, out=u)
    diff = ra + u * ab[:, None, :]
    return float(np.sqrt(np.einsum("dms,dms->ms", diff, diff).min()))


# --------------------------------------------------------------------------------------------
# line charge / line charge
# --------------------------------------------------------------------------------------------


def _ss_general(A, B, C, D, e1, e2, l1, l2, want_grad):
    """General closed form of the segment-segment integral (any dtype, broadcasting).

    ``A, B, e1`` (link side) and ``C, D, e2`` (obstacle side) are tuples of component arrays,
    ``l1, l2`` the lengths; all broadcast against each other. Returns ``(h, deltas, s2, coef)``
    with ``h = (1/(L1 L2)) ∫∫ ds dt / r`` (the mean inverse distance), the end-point deltas of
    :func:`_delta` (contact detection), ``sin²θ`` and, when ``want_grad``, the coefficients of
    dh/dA and dh/dB on the basis (e1, m', n') with ``n' = e1 × e2`` and ``m' = n' × e1``
    (|m'| = |n'| = sin θ; in 2D n' is the scalar z and m' = z perp(e1)), plus n'.

    With coordinates σ (line 1) and τ (line 2) from the feet of the common perpendicular, the
    corner function G = σ ln(τ - σc + r) + τ ln(σ - τc + r) - d² ∫∫ r⁻³ gives, summed over
    the four corners and written through the end-point potentials φ (see _potential)::

        W = L1 φ2(B) + L2 φ1(D) + σ_A (φ2(B) - φ2(A)) + τ_C (φ1(D) - φ1(C)) - d Ω / sin θ

    with Ω the signed solid angle of the parallelogram {P(s) - Q(t)} seen from the origin
    (van Oosterom-Strackee, two triangles merged into one atan2 since |Ω| ≤ 2π).
    τ_C = -(w0·m')/sin²θ and σ_A = w0·e1 + c τ_C use cross products, so nearly parallel
    segments lose one power of 1/sin θ only (see _SIN_EXTENDED).
    """
    R00 = [x - y for x, y in zip(A, C, strict=True)]
    R01 = [x - y for x, y in zip(A, D, strict=True)]
    R10 = [x - y for x, y in zip(B, C, strict=True)]
    R11 = [x - y for x, y in zip(B, D, strict=True)]
    if len(A) == 3:
        r00, r01, r10, r11 = (np.sqrt(_dot(v, v)) for v in (R00, R01, R10, R11))
    else:  # |x + iy| (hypot, ≤ 1 ulp) as _ss_nodes_planar: the same distances there and here
        r00, r01, r10, r11 = (np.abs(v[0] + 1j * v[1]) for v in (R00, R01, R10, R11))
    i00, i01, i10, i11 = (1.0 / (r + _TINY) for r in (r00, r01, r10, r11))
    U00 = [x * i00 for x in R00]
    U01 = [x * i01 for x in R01]
    U10 = [x * i10 for x in R10]
    U11 = [x * i11 for x in R11]
    del_a = _delta(r00, r01, U00, U01)
    del_b = _delta(r10, r11, U10, U11)
    del_c = _delta(r00, r10, U00, U10)
    del_d = _delta(r01, r11, U01, U11)
    f2 = 1e-200 * l2 * l2  # touching end points: finite (≈ 460) instead of inf
    f1 = 1e-200 * l1 * l1
    ph_a = _potential(r00, r01, np.maximum(del_a, f2), l2)
    ph_b = _potential(r10, r11, np.maximum(del_b, f2), l2)
    ph_c = _potential(r00, r10, np.maximum(del_c, f1), l1)
    ph_d = _potential(r01, r11, np.maximum(del_d, f1), l1)
    c = _dot(e1, e2)
    dd = _dot(R00, e1)
    if len(A) == 3:
        nv = _cross(e1, e2)
        s2 = _dot(nv, nv)
        ym = _dot(R00, _cross(nv, e1))
        tn = _dot(R00, nv)  # w0·n' = d sin θ
    else:
        nv = e1[0] * e2[1] - e1[1] * e2[0]
        s2 = nv * nv
        ym = nv * (e1[0] * R00[1] - e1[1] * R00[0])
    is2 = 1.0 / np.maximum(s2, _S2_FLOOR)
    tau_c = -ym * is2
    sig_a = dd + c * tau_c
    dphi2 = ph_b - ph_a
    dphi1 = ph_d - ph_c
    w = l1 * ph_b + l2 * ph_d + sig_a * dphi2 + tau_c * dphi1
    if len(A) == 3:
        sx = [x + y + z for x, y, z in zip(U00, U10, U11, strict=True)]
        sy = [x + y + z for x, y, z in zip(U00, U11, U01, strict=True)]
        x1 = 0.5 * (_dot(sx, sx) - 1.0)
        x2 = 0.5 * (_dot(sy, sy) - 1.0)
        t = tn * (l1 * l2) * i00 * i11
        y1 = t * i10
        y2 = t * i01
        om = 2.0 * np.arctan2(y1 * x2 + y2 * x1, x1 * x2 - y1 * y2)
        w = w - tn * om * is2
    inv12 = 1.0 / (l1 * l2)
    h = w * inv12
    deltas = (del_a, del_b, del_c, del_d)
    if not want_grad:
        return h, deltas, s2, None
    corners = (r00, r01, r10, r11)
    terms = (c, dd, is2, sig_a, dphi1, dphi2, w, ph_b, ph_d)
    om_terms = (om, tn) if len(A) == 3 else None
    return h, deltas, s2, (*_ss_gradient_coefficients(corners, terms, om_terms, l1, l2), nv)


def _ss_gradient_coefficients(corners, terms, om_terms, l1, l2):
    """The coefficients ``(ca, cb)`` of dh/dA and dh/dB on (e1, m'[, n']) of :func:`_ss_general`.

    ``V0 = ∫∫ w/r³ = X1 e1 + Vm m' + Vn n'``, ``V1 = ∫∫ s w/r³`` (``s`` the arc length from A);
    ``dh/dA = -V0/(L1 L2) + V1/(L1² L2)``, ``dh/dB = -V1/(L1² L2)``. ``om_terms`` is
    ``(Ω, w0·n')`` in 3-D, ``None`` in the plane (``d = 0``).
    """
    r00, r01, r10, r11 = corners
    c, dd, is2, sig_a, dphi1, dphi2, w, ph_b, ph_d = terms
    inv12 = 1.0 / (l1 * l2)
    xx = -dphi2
    vm = (dphi1 - c * xx) * is2
    yy = w - l1 * ph_b
    if om_terms is not None:
        y2c = (r11 - r01 - r10 + r00) + l2 * c * ph_d - dd * dphi1
        v1m = (y2c - c * yy) * is2
    else:  # d = 0: Y2 - c Y1 = y2c - σ_A (X2 - c X1), fewer rounded terms (no W)
        v1m = ((r11 - r01 - r10 + r00) - sig_a * (dphi1 - c * xx)) * is2
    inv1 = 1.0 / l1
    ca = [(yy * inv1 - xx) * inv12, (v1m * inv1 - vm) * inv12]
    cb = [-yy * inv1 * inv12, -v1m * inv1 * inv12]
    if om_terms is not None:
        om, tn = om_terms
        vn = om * is2
        v1n = (tn * (xx - c * dphi1) * is2 - sig_a * om) * is2
        ca.append((v1n * inv1 - vn) * inv12)
        cb.append(-v1n * inv1 * inv12)
    return ca, cb


def _basis_vectors(e1: Vec, nv) -> tuple[Vec, Vec | None]:
    """Per-pair m' (and n' in 3D) for explicit gradient reconstruction."""
    if len(e1) == 3:
        return _cross(nv, e1), nv
    return (-e1[1] * nv, e1[0] * nv), None


def _ss_parallel(a, b, c, d, e1, l1, l2, want_grad):
    """Exactly parallel closed form on flat (d, n) arrays (seg. 2 snapped onto e1's direction).

    With u = a + s - t the longitudinal offset and h the transverse distance of the two lines,
    W = Σ± [u asinh(u/h) - sqrt(u² + h²)] over the four corners (signs +, -, -, +). The
    integrals ∫∫ r⁻³ and ∫∫ s r⁻³ are split into a polynomial part over h², which cancels
    exactly unless the projections of the segments overlap, and the cancellation-free remainders
    1/(R + |u|) and u/(2(R + |u|)) + asinh(u/h)/2.
    """
    mid = 0.5 * (c + d)
    cp = mid - 0.5 * l2 * e1
    w0 = a - cp
    al = (w0 * e1).sum(0)
    o = w0 - al * e1
    h2 = (o * o).sum(0)
    hh = np.sqrt(h2)
    u = np.stack((al + l1, al, al + l1 - l2, al - l2))
    sg = np.array([1.0, -1.0, -1.0, 1.0], dtype=u.dtype)[:, None]
    au = np.abs(u)
    rr = np.sqrt(u * u + h2)
    ov = (sg * au).sum(0)  # twice the overlap length of the projections
    scale = np.maximum(l1, l2)
    overlap = ov > 2.0 * CONTACT_TOL * scale
    if np.any(overlap & (hh <= CONTACT_TOL * scale)):
        raise ContactError("collinear overlapping link and obstacle segments: infinite energy")
    ov = np.where(overlap, ov, 0.0)  # exact zero: rounding must not meet a 1/h² factor
    hl = np.where(hh > 1e-150 * scale, hh, 1.0)
    w = (sg * (au * np.log(au + rr + _TINY) - rr)).sum(0) - np.log(hl) * ov
    inv12 = 1.0 / (l1 * l2)
    if not want_grad:
        return w * inv12, None

    # end-point potentials of seg. 2 at A (corners 2, 4) and B (corners 1, 3); the unit
    # vectors from A to C' and D' are (-sign(u), transverse) components
    def pot(ra, rb, ua, ub):
        ih_a, ih_b = 1.0 / (ra + _TINY), 1.0 / (rb + _TINY)
        dl = _delta(ra, rb, (-ua * ih_a, hh * ih_a), (-ub * ih_b, hh * ih_b))
        return _potential(ra, rb, np.maximum(dl, 1e-200 * l2 * l2), l2)

    phi_a = pot(rr[1], rr[3], u[1], u[3])
    phi_b = pot(rr[0], rr[2], u[0], u[2])
    x1 = phi_a - phi_b
    y1 = w - l1 * phi_b
    inv_h2 = np.where(hh > 1e-150 * scale, 1.0 / (hl * hl), 0.0)
    k2 = 1.0 / (rr + au + _TINY)
    k3 = 0.5 * u * k2 + 0.5 * np.where(
        hh > 1e-150 * scale, np.arcsinh(u / hl), np.sign(u) * np.log(2.0 * au + _TINY)
    )
    pq = u * au
    poly = np.where(overlap, l1 * (au[0] - au[2]) - 0.5 * (pq[0] - pq[1] - pq[2] + pq[3]), 0.0)
    j0 = (sg * k2).sum(0) + ov * inv_h2
    js = l1 * (k2[0] - k2[2]) - k3[0] + k3[1] + k3[2] - k3[3] + poly * inv_h2
    v0 = x1 * e1 + j0 * o
    v1 = y1 * e1 + js * o
    ga = (v1 / l1 - v0) * inv12
    gb = -v1 / l1 * inv12
    return w * inv12, (ga, gb)


class _SegmentPairs(NamedTuple):
    """Validated inputs of the segment-segment closed forms: ends, charges, units, lengths."""

    a0: FloatArray
    b0: FloatArray
    c0: FloatArray
    d0: FloatArray
    q1: FloatArray
    q2: FloatArray
    e1: Vec
    l1: FloatArray
    e2: Vec
    l2: FloatArray


def _prepare_segment_segment(
    starts, ends, seg_charges, src_starts, src_ends, src_charges, k
) -> _SegmentPairs:
    a0, b0 = _segments(starts, ends, "link")
    c0, d0 = _segments(src_starts, src_ends, "obstacle", a0.shape[1])
    q1 = _charges(seg_charges, a0.shape[0], "seg_charges")
    q2 = _charges(src_charges, c0.shape[0], "src_charges")
    _check_finite(
        starts=a0, ends=b0, seg_charges=q1, src_starts=c0, src_ends=d0, src_charges=q2, k=k
    )
    e1, l1 = _lengths(a0, b0, "links")
    e2, l2 = _lengths(c0, d0, "obstacle segments")
    return _SegmentPairs(a0, b0, c0, d0, q1, q2, e1, l1, e2, l2)


def _raise_segment_contact(deltas, l1, l2) -> None:
    t1 = 2.0 * CONTACT_TOL**2 * (l1 * l1)
    t2 = 2.0 * CONTACT_TOL**2 * (l2 * l2)
    del_a, del_b, del_c, del_d = deltas
    if (np.minimum(del_a, del_b) <= t2).any() or (np.minimum(del_c, del_d) <= t1).any():
        raise ContactError(
            "a segment end point touches the other segment: the energy is finite but the "
            "force diverges logarithmically"
        )


def _ss_planar_stacked(a, b, c, d, want_grad):
    """2-D :func:`_ss_general` on flat ``(2, K)`` arrays (any dtype), corners stacked.

    The formulas of :func:`_ss_general` in its 3-D form (``sqrt`` distances, :func:`_delta` /
    :func:`_potential`, V1m through W: bit for bit the former extended-precision results; the
    planar double-precision refinements gain nothing at this precision), but the four corner
    vectors, distances, deltas and potentials each take one ufunc call on ``(4, K)`` arrays:
    this runs on the few nearly parallel pairs, where call overhead dominates. Returns
    ``(h, deltas, s2, e1, l1, l2, ga, gb)`` with ``ga, gb`` the ``(2, K)`` gradients of h with
    respect to the first segment's start and end (``None`` without ``want_grad``).
    """
    ab, cd = b - a, d - c
    l1 = np.sqrt(ab[0] * ab[0] + ab[1] * ab[1])
    l2 = np.sqrt(cd[0] * cd[0] + cd[1] * cd[1])
    e1, e2 = ab / l1, cd / l2
    # (corner, component, K), corners 00 01 10 11; np.array is much cheaper than np.stack
    rv = np.array((a, a, b, b)) - np.array((c, d, c, d))
    r = np.sqrt(rv[:, 0] * rv[:, 0] + rv[:, 1] * rv[:, 1])
    uv = rv * (1.0 / (r + _TINY))[:, None]
    i1, i2 = [0, 2, 0, 1], [1, 3, 2, 3]  # deltas of A, B (w.r.t. segment 2), C, D (segment 1)
    su = uv[i1] + uv[i2]
    ra, rb = r[i1], r[i2]
    dl = (0.5 * ra) * rb * (su[:, 0] * su[:, 0] + su[:, 1] * su[:, 1])
    ln = np.array((l2, l2, l1, l1))
    ph_a, ph_b, ph_c, ph_d = np.log1p(ln * (ra + rb + ln) / np.maximum(dl, 1e-200 * ln * ln))
    r00, r01, r10, r11 = r
    w0 = rv[0]
    cos = e1[0] * e2[0] + e1[1] * e2[1]
    dd = w0[0] * e1[0] + w0[1] * e1[1]
    nv = e1[0] * e2[1] - e1[1] * e2[0]
    s2 = nv * nv
    is2 = 1.0 / np.maximum(s2, _S2_FLOOR)
    tau_c = -(nv * (e1[0] * w0[1] - e1[1] * w0[0])) * is2
    sig_a = dd + cos * tau_c
    dphi2 = ph_b - ph_a
    dphi1 = ph_d - ph_c
    w = l1 * ph_b + l2 * ph_d + sig_a * dphi2 + tau_c * dphi1
    inv12 = 1.0 / (l1 * l2)
    h = w * inv12
    if not want_grad:
        return h, tuple(dl), s2, e1, l1, l2, None, None
    xx = -dphi2
    vm = (dphi1 - cos * xx) * is2
    yy = w - l1 * ph_b
    y2c = (r11 - r01 - r10 + r00) + l2 * cos * ph_d - dd * dphi1
    v1m = (y2c - cos * yy) * is2
    inv1 = 1.0 / l1
    mv = np.array((-e1[1] * nv, e1[0] * nv))  # m' = n' perp(e1)
    ga = ((yy * inv1 - xx) * inv12) * e1 + ((v1m * inv1 - vm) * inv12) * mv
    gb = (-yy * inv1 * inv12) * e1 + (-v1m * inv1 * inv12) * mv
    return h, tuple(dl), s2, e1, l1, l2, ga, gb


def _ss_near_parallel(a0, b0, c0, d0, i, j, want_grad):
    """Re-evaluate nearly parallel pairs (link i[n], obstacle j[n]) in extended precision."""
    ext = np.longdouble
    a, b, c, d = np.array((a0[i], b0[i], c0[j], d0[j]), dtype=ext).transpose(0, 2, 1)
    ga = gb = None
    if a.shape[0] == 2:  # few pairs, call-bound: the four corners in one ufunc call per step
        h, deltas, s2, e1, l1, l2, ga, gb = _ss_planar_stacked(a, b, c, d, want_grad)
        if want_grad:
            _raise_segment_contact(deltas, l1, l2)
    else:
        ab = b - a
        l1 = np.sqrt((ab * ab).sum(0))
        e1 = ab / l1
        cd = d - c
        l2 = np.sqrt((cd * cd).sum(0))
        e2 = cd / l2
        h, deltas, s2, coef = _ss_general(
            tuple(a), tuple(b), tuple(c), tuple(d), tuple(e1), tuple(e2), l1, l2, want_grad
        )
        if want_grad:
            _raise_segment_contact(deltas, l1, l2)
            ca, cb, nv = coef
            mv, nn = _basis_vectors(tuple(e1), nv)
            ga = np.stack([ca[0] * x + ca[1] * y for x, y in zip(e1, mv, strict=True)])
            gb = np.stack([cb[0] * x + cb[1] * y for x, y in zip(e1, mv, strict=True)])
            if nn is not None:
                ga = ga + ca[2] * np.stack(nn)
                gb = gb + cb[2] * np.stack(nn)
    s = np.sqrt(s2)
    par = s < max(_SIN_PARALLEL_VALUE, _SIN_PARALLEL_GRAD if want_grad else 0.0)
    if np.any(par):
        k = np.nonzero(par)[0]
        hp, gp = _ss_parallel(a[:, k], b[:, k], c[:, k], d[:, k], e1[:, k], l1[k], l2[k], want_grad)
        h[k] = np.where(s[k] < _SIN_PARALLEL_VALUE, hp, h[k])
        if want_grad:
            use_g = s[k] < _SIN_PARALLEL_GRAD
            ga[:, k] = np.where(use_g, gp[0], ga[:, k])
            gb[:, k] = np.where(use_g, gp[1], gb[:, k])
    if want_grad:
        return h.astype(np.float64), ga.astype(np.float64), gb.astype(np.float64)
    return h.astype(np.float64), None, None


def _gl_rule(n: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Gauss-Legendre nodes ``(n, 1)`` on [0, 1], weights and weights times (1 - node)."""
    x, w = np.polynomial.legendre.leggauss(n)
    u = 0.5 * (x + 1.0)
    return u[:, None], 0.5 * w, 0.5 * w * (1.0 - u)


_GL_RULES = {n: _gl_rule(n) for _, n in _FAR_TIERS}
# distance/L1 + 1/2 limits, ascending, for searchsorted; _FAR_NODES[t] the nodes of tier t
_FAR_LIMITS = np.array([lim + 0.5 for lim, _ in _FAR_TIERS[::-1]])
_FAR_NODES = (0,) + tuple(n for _, n in _FAR_TIERS[::-1])


def _refine_pairs(s2, r00, l1, l2) -> tuple[NDArray, NDArray]:
    """Obstacle and link indices of the (M, S) pairs that :func:`_ss_refine` re-evaluates.

    These are the nearly parallel pairs and those whose general-form gradient error estimate
    ``3.5 eps R² / (L1 min(l1min, L2) sin²θ)`` exceeds _GRAD_TOL (``r00`` = |A - C| stands for
    R and the shortest link stands for L1 in the minimum, so every kernel selects the same
    pairs, and never fewer).
    """
    if s2.size == 0:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty
    l1min = float(l1.min())
    f = 1.0 / (_FAR_K * np.minimum(l2, l1min))
    cap = max(float(r00.max()) ** 2 * float(f.max()) / l1min, _SIN_EXTENDED**2)
    kn = np.flatnonzero(s2 < cap)  # a superset, a few per cent of the pairs
    jm, js = np.divmod(kn, s2.shape[1])  # 2-D np.nonzero is slow
    r = r00[jm, js]
    keep = s2.ravel()[kn] < np.maximum(r * r * f[jm] / l1[js], _SIN_EXTENDED**2)
    return jm[keep], js[keep]


def _ss_far(a, b, c, d, n, want_grad):
    """Mean inverse distance h and its gradients of well separated pairs, by Gauss-Legendre.

    n-point Gauss-Legendre over the link of the obstacle's potential and field.

    ``a, b, c, d`` are contiguous ``(d, K)`` end points. With φ2 the obstacle's potential
    (:func:`_potential`), ``h = (1/L2) ∫_0^1 φ2(P(u)) du``,
    ``dh/dA = ∫ (1-u) (ua + ub)/delta du``
    and ``dh/dB = ∫ u (ua + ub)/delta du`` (ua, ub the unit vectors from P(u) to C and D:
    ``∇φ2 = L2 (ua + ub)/delta``). Nothing cancels, at any distance or angle.
    """
    u, wq, wa = _GL_RULES[n]
    p = a[:, None, :] + u * (b - a)[:, None, :]  # (d, n, K) link nodes
    va = c[:, None, :] - p
    vb = d[:, None, :] - p
    ra = np.sqrt(np.einsum("dnk,dnk->nk", va, va))
    rb = np.sqrt(np.einsum("dnk,dnk->nk", vb, vb))
    va /= ra
    vb /= rb
    va += vb  # ua + ub
    dl = np.einsum("dnk,dnk->nk", va, va)
    dl *= 0.5 * ra * rb
    cd = d - c
    l2 = np.sqrt(np.einsum("dk,dk->k", cd, cd))
    h = (wq @ _potential(ra, rb, dl, l2)) / l2
    if not want_grad:
        return h, None, None
    va /= dl
    ga = np.einsum("n,dnk->dk", wa, va)
    return h, ga, np.einsum("n,dnk->dk", wq, va) - ga


def _ss_refine(a0, b0, c0, d0, i, j, want_grad):
    """Re-evaluate the pairs (link i[n], obstacle j[n]) selected by :func:`_refine_pairs`.

    Pairs at least 2 L1 apart go to :func:`_ss_far` (nodes by _FAR_TIERS), the others to
    :func:`_ss_near_parallel`. Returns ``h`` and, with ``want_grad``, ``(d, K)`` gradients.
    """
    a, b, c, d = (np.ascontiguousarray(x.T) for x in (a0[i], b0[i], c0[j], d0[j]))
    # distance of the link midpoint to the obstacle over L1; minus 1/2, a lower bound of the
    # pair's distance over L1 (the limits carry the 1/2)
    ab, cd = b - a, d - c
    mc = 0.5 * (a + b) - c
    t = np.einsum("dk,dk->k", mc, cd) / np.einsum("dk,dk->k", cd, cd)
    mc -= np.clip(t, 0.0, 1.0) * cd
    ratio = np.sqrt(np.einsum("dk,dk->k", mc, mc) / np.einsum("dk,dk->k", ab, ab))
    tier = np.searchsorted(_FAR_LIMITS, ratio, side="right")  # 0: not far; else _FAR_TIERS[-t]
    lo, hi = int(tier.min()), int(tier.max())
    if lo == hi and lo > 0:  # the common case: one tier, no scatter
        return _ss_far(a, b, c, d, _FAR_NODES[lo], want_grad)
    h = np.empty(ratio.shape)
    ga = np.empty(a.shape) if want_grad else None
    gb = np.empty(a.shape) if want_grad else None
    for t in range(lo, hi + 1):
        k = np.flatnonzero(tier == t)
        if k.size == 0:
            continue
        if t == 0:
            hk, gak, gbk = _ss_near_parallel(a0, b0, c0, d0, i[k], j[k], want_grad)
        else:
            hk, gak, gbk = _ss_far(a[:, k], b[:, k], c[:, k], d[:, k], _FAR_NODES[t], want_grad)
        h[k] = hk
        if want_grad:
            ga[:, k], gb[:, k] = gak, gbk
    return h, ga, gb


def _ss_pairs(a0, b0, c0, d0, e1, l1, e2, l2, want_grad):
    """Mean inverse distances h as an (M, S) array and, optionally, gradient coefficients."""
    at, bt, e1t = (np.ascontiguousarray(x.T) for x in (a0, b0, e1.T))
    ct, dt, e2t = (np.ascontiguousarray(x.T)[:, :, None] for x in (c0, d0, e2.T))
    l2c = l2[:, None]
    h, deltas, s2, coef = _ss_general(
        tuple(at), tuple(bt), tuple(ct), tuple(dt), tuple(e1t), tuple(e2t), l1, l2c, want_grad
    )
    if want_grad:
        _raise_segment_contact(deltas, l1, l2c)
    w0 = [x - y for x, y in zip(at, ct, strict=True)]
    r00 = np.sqrt(_dot(w0, w0))  # |A - C|, the distance scale of _refine_pairs
    jm, js = _refine_pairs(s2, r00, l1, l2)
    fix = None
    if jm.size:
        hf, gaf, gbf = _ss_refine(a0, b0, c0, d0, js, jm, want_grad)
        h[jm, js] = hf
        if want_grad:
            for arr in (*coef[0], *coef[1]):
                arr[jm, js] = 0.0
            fix = (jm, js, gaf, gbf)
    return h, coef, fix


def _reduce(coef, q2, e1, e2, nv):
    """Σ_m q2_m (c1 e1 + c2 m' + c3 n') over obstacles for each link, via BLAS.

    ``coef`` holds (M, S) arrays, ``e1`` is (S, d), ``e2`` (M, d); with n' = e1 × e2_m and
    m' = n' × e1 the sums over m reduce to ``c.T @ (q2 e2)`` (no (M, S, d) array).
    """
    out = (q2 @ coef[0])[:, None] * e1
    if e1.shape[1] == 3:
        qe2 = q2[:, None] * e2
        out += np.cross(np.cross(e1, coef[1].T @ qe2), e1)
        out += np.cross(e1, coef[2].T @ qe2)
    else:
        zs = q2 @ (coef[1] * nv)
        out[:, 0] -= zs * e1[:, 1]
        out[:, 1] += zs * e1[:, 0]
    return out


def segment_segment_pair_energies(
    starts: ArrayLike,
    ends: ArrayLike,
    seg_charges: ArrayLike,
    src_starts: ArrayLike,
    src_ends: ArrayLike,
    src_charges: ArrayLike,
    k: float = 1.0,
) -> FloatArray:
    """Energy of every (link segment, obstacle segment) pair of uniform line charges.

    Parameters
    ----------
    starts, ends : array_like, shape (S, d)
        Link end points, ``d`` in {2, 3} (length units).
    seg_charges : array_like, shape (S,)
        Total link charges ``Q1``.
    src_starts, src_ends : array_like, shape (M, d)
        Obstacle segment end points.
    src_charges : array_like, shape (M,)
        Total obstacle charges ``Q2``.
    k : float
        Coulomb constant (eq. 12).

    Returns
    -------
    NDArray[np.float64]
        ``(S, M)`` energies ``k (Q1/L1)(Q2/L2) ∫∫ ds dt / r``. Touching or crossing segments
        have finite energy; only collinear overlapping segments raise :class:`ContactError`.

    Raises
    ------
    ContactError
        For collinear overlapping segments.
    ShapeError, NonFiniteError, ParameterError
        For malformed, non-finite or zero-length input.
    """
    a0, b0, c0, d0, q1, q2, e1, l1, e2, l2 = _prepare_segment_segment(
        starts, ends, seg_charges, src_starts, src_ends, src_charges, k
    )
    h, _, _ = _ss_pairs(a0, b0, c0, d0, e1, l1, e2, l2, False)
    return np.ascontiguousarray((h * q2[:, None] * (k * q1)).T)


def segment_segment_energy(
    starts: ArrayLike,
    ends: ArrayLike,
    seg_charges: ArrayLike,
    src_starts: ArrayLike,
    src_ends: ArrayLike,
    src_charges: ArrayLike,
    k: float = 1.0,
    *,
    gradient: bool = True,
) -> EnergyGradient:
    """Total energy between link line charges and obstacle line charges, with its gradient.

    ``E = Σ k (Q1/L1)(Q2/L2) ∫_0^L1 ∫_0^L2 ds dt / |P(s) - Q(t)|`` in closed form (the Neumann /
    Grover double integral of two straight filaments without the cos factor), exact for skew,
    coplanar, crossing, parallel and collinear pairs. The gradient is analytic:
    ``dE/dA = -K ∫∫ (1-u) w / r³``, ``dE/dB = -K ∫∫ u w / r³`` (``K = k Q1 Q2``,
    ``w = P(u) - Q(v)``, unit parameters), reduced to end-point potentials and solid angles.

    Parameters
    ----------
    starts, ends : array_like, shape (S, d)
        Link end points, ``d`` in {2, 3}.
    seg_charges : array_like, shape (S,)
        Total link charges ``Q1``.
    src_starts, src_ends : array_like, shape (M, d)
        Obstacle segment end points.
    src_charges : array_like, shape (M,)
        Total obstacle charges ``Q2``.
    k : float
        Coulomb constant (eq. 12).
    gradient : bool
        Compute the gradients (otherwise ``None``).

    Returns
    -------
    EnergyGradient
        Total energy and ``(S, d)`` gradients with respect to the link starts and ends.

    Raises
    ------
    ContactError
        For collinear overlapping segments (infinite energy) and, when ``gradient`` is set, for
        an end point lying on the other segment (finite energy, infinite force).
    ShapeError, NonFiniteError, ParameterError
        For malformed, non-finite or zero-length input.
    """
    a0, b0, c0, d0, q1, q2, e1, l1, e2, l2 = _prepare_segment_segment(
        starts, ends, seg_charges, src_starts, src_ends, src_charges, k
    )
    return _ss_energy(a0, b0, c0, d0, q1, q2, k, gradient, (e1, l1, e2, l2))


def _ss_energy(a0, b0, c0, d0, q1, q2, k, gradient, lengths=None) -> EnergyGradient:
    """:func:`segment_segment_energy` on finite ``(S, d)``/``(M, d)`` float arrays, unchecked.

    ``lengths`` = ``(e1, l1, e2, l2)`` from :func:`_lengths` if the caller has them; otherwise
    they are computed here (zero-length segments still raise :class:`ParameterError`).
    """
    if lengths is None:
        lengths = (*_lengths(a0, b0, "links"), *_lengths(c0, d0, "obstacle segments"))
    e1, l1, e2, l2 = lengths
    h, coef, fix = _ss_pairs(a0, b0, c0, d0, e1, l1, e2, l2, gradient)
    kq1 = k * q1
    value = float((q2 @ h) @ kq1)
    if not gradient:
        return EnergyGradient(value, None, None)
    ca, cb, nv = coef
    ga = _reduce(ca, q2, e1.T, e2.T, nv) * kq1[:, None]
    gb = _reduce(cb, q2, e1.T, e2.T, nv) * kq1[:, None]
    if fix is not None:
        jm, js, gaf, gbf = fix
        w = q2[jm] * kq1[js]
        np.add.at(ga, js, (gaf * w).T)
        np.add.at(gb, js, (gbf * w).T)
    return EnergyGradient(value, ga, gb)


def _sq_norm(v) -> NDArray:
    """``|v|²`` of a stacked ``(d, ...)`` array, summed in component order like :func:`_dot`.

    ``v`` is overwritten (squared in place): pass a temporary.
    """
    np.multiply(v, v, out=v)
    return _comp_sum(v)


def _comp_sum(w) -> NDArray:
    """``w[0] + w[1] (+ w[2])`` of a stacked ``(d, ...)`` array."""
    out = w[0] + w[1]
    if len(w) == 3:
        out += w[2]
    return out


def _log_potential(ra, rb, dl, length, floor, dl_min, floor_min) -> NDArray:
    """:func:`_potential` with ``delta = max(dl, floor)``, skipping the clip where it is moot.

    ``floor`` broadcasts against ``dl``; ``dl_min`` and ``floor_min`` are the minima of ``dl``
    and the floor over the axis the floor is constant along, so ``max(dl, floor)`` is ``dl``
    (exactly) when every ``dl_min > floor_min``.
    """
    t = ra + rb
    t += length
    t *= length
    if (dl_min > floor_min).all():
        t /= dl
    else:
        t /= np.maximum(dl, floor)
    return np.log1p(t, out=t)


def _chain_energy(xt, ia, ib, c0, d0, near, q1, q2, k, l1, l2, ph, ph_b, yy, gradient):
    """Total energy of the chain kernels, with the selected pairs re-evaluated.

    ``near`` is ``(js, jm)`` from :func:`_refine_pairs` or ``None``. The re-evaluated pairs'
    ``h = (yy + L1 φ2(B)) / (L1 L2)`` replaces the general form's, and their entries of ``yy``
    are zeroed for the gradient sums. Returns ``(value, q2 / L2, k q1 / L1, refined)`` with
    ``refined`` what :func:`_add_refined_gradients` needs (``None`` without ``near``).
    """
    qq = q2 / l2
    kq1 = k * q1
    kk = kq1 / l1
    value_fix, refined = 0.0, None
    if near is not None:
        js, jm = near
        hf, gaf, gbf = _ss_refine(xt[:, ia].T, xt[:, ib].T, c0, d0, js, jm, gradient)
        w_near = q2[jm] * kq1[js]
        value_fix = float((hf - ph_b[jm, js] / l2[jm]) @ w_near)
        yy[jm, js] = 0.0
        refined = (js, gaf, gbf, w_near)
    value = float((qq @ yy) @ kk + (qq @ ph)[ib] @ kq1) + value_fix
    return value, qq, kk, refined


def _add_refined_gradients(ga, gb, refined, n_links: int) -> None:
    """Add the re-evaluated pairs' gradients to the link-start and link-end gradients."""
    js, gaf, gbf, w_near = refined
    for g_, f_ in ((ga, gaf), (gb, gbf)):  # bincount: much faster than np.add.at
        for x in range(g_.shape[1]):
            g_[:, x] += np.bincount(js, f_[x] * w_near, n_links)


class _SSGeometry(NamedTuple):
    """What :func:`_ss_geometry` computes for :func:`ss_nodes` (names as in the closed form)."""

    e1: FloatArray
    l1: FloatArray
    e2: FloatArray
    l2: FloatArray
    l2c: FloatArray
    rvc: FloatArray
    ic: FloatArray
    id_: FloatArray
    r00: FloatArray
    r10: FloatArray
    r01: FloatArray
    r11: FloatArray
    u00: FloatArray
    u10: FloatArray
    u01: FloatArray
    u11: FloatArray
    ph: FloatArray
    ph_c: FloatArray
    ph_d: FloatArray
    ph_a: FloatArray
    ph_b: FloatArray


class _SSTerms(NamedTuple):
    """The per-pair terms :func:`_ss_terms` computes for :func:`ss_nodes`."""

    c: FloatArray
    dd: FloatArray
    tmp: FloatArray
    is2: FloatArray
    tn: FloatArray
    sig_a: FloatArray
    xx: FloatArray
    dphi1: FloatArray
    l2ph_d: FloatArray
    yy: FloatArray
    om: FloatArray
    jm: NDArray
    js: NDArray
    any_near: bool


def _ss_geometry(xt, ia, ib, c0, d0, gradient) -> _SSGeometry:
    """Per (obstacle, node) vectors, distances, units and potentials, and per pair the corners.

    Raises ContactError (with ``gradient``) and ParameterError as :func:`ss_nodes`.
    """
    ab = xt[:, ib] - xt[:, ia]  # (d, S)
    l1 = np.sqrt((ab * ab).sum(0))
    if not l1.all():
        raise ParameterError(
            "links contain zero-length segments; pass them as point charges instead"
        )
    e1 = ab / l1
    e2, l2 = _lengths(c0, d0, "obstacle segments")  # (d, M), (M,)
    l2c = l2[:, None]
    # per (obstacle, node), (M, n): vectors node - C / node - D, lengths, 1/lengths, units
    nodes = []
    for p in (c0, d0):
        rv = xt[:, None, :] - np.ascontiguousarray(p.T)[:, :, None]
        r = _comp_sum(rv * rv)
        np.sqrt(r, out=r)
        ir = r + _TINY  # a node on an end point gives U = 0 and delta = 0 (contact)
        np.divide(1.0, ir, out=ir)
        nodes.append((rv, r, ir, rv * ir))
    (rvc, rc, ic, uc), (_, rd, id_, ud) = nodes
    dn = 0.5 * rc  # _delta of each node w.r.t. the obstacle: (0.5 ra) rb |ua + ub|²
    dn *= rd
    dn *= _sq_norm(uc + ud)
    # per pair, (M, S): corners 00 = A-C, 01 = A-D, 10 = B-C, 11 = B-D
    r00, r10, r01, r11 = rc[:, ia], rc[:, ib], rd[:, ia], rd[:, ib]
    u00, u10, u01, u11 = uc[:, :, ia], uc[:, :, ib], ud[:, :, ia], ud[:, :, ib]
    del_c = 0.5 * r00  # _delta of the obstacle's end points w.r.t. the link
    del_c *= r10
    del_c *= _sq_norm(u00 + u10)
    del_d = 0.5 * r01
    del_d *= r11
    del_d *= _sq_norm(u01 + u11)
    dn_min, c_min, d_min = dn.min(1), del_c.min(0), del_d.min(0)
    if gradient and (
        (dn_min <= 2.0 * CONTACT_TOL**2 * (l2 * l2)).any()
        or (np.minimum(c_min, d_min) <= 2.0 * CONTACT_TOL**2 * (l1 * l1)).any()
    ):  # as _raise_segment_contact
        _raise_segment_contact((dn, dn, del_c, del_d), l1, l2c)
    f1 = 1e-200 * l1 * l1  # touching end points: finite (≈ 460) instead of inf
    f2 = 1e-200 * l2 * l2
    ph = _log_potential(rc, rd, dn, l2c, f2[:, None], dn_min, f2)  # φ2 at every node
    ph_c = _log_potential(r00, r10, del_c, l1, f1, c_min, f1)
    ph_d = _log_potential(r01, r11, del_d, l1, f1, d_min, f1)
    ph_a, ph_b = ph[:, ia], ph[:, ib]
    return _SSGeometry(
        e1, l1, e2, l2, l2c, rvc, ic, id_, r00, r10, r01, r11, u00, u10, u01, u11, ph, ph_c, ph_d,
        ph_a, ph_b,
    )  # fmt: skip


def _ss_terms(g: _SSGeometry, ia, ib) -> _SSTerms:
    """The per-pair terms of the closed form (:func:`_ss_general`), on ``(M, S)`` arrays."""
    e1, l1, e2, l2, l2c, rvc = g.e1, g.l1, g.e2, g.l2, g.l2c, g.rvc
    ic, id_, r00 = g.ic, g.id_, g.r00
    u00, u10, u01, u11 = g.u00, g.u10, g.u01, g.u11
    ph_c, ph_d, ph_a, ph_b = g.ph_c, g.ph_d, g.ph_a, g.ph_b
    r0 = rvc[:, :, ia]  # A - C, (d, M, S)
    c = e2.T @ e1  # e1·e2
    dd = r0[0] * e1[0]
    tmp = np.empty_like(dd)
    for x, y in zip(r0[1:], e1[1:], strict=True):
        dd += np.multiply(x, y, out=tmp)
    e1v, e2v = tuple(e1), tuple(e2[:, :, None])
    nv = _cross(e1v, e2v)
    s2 = _dot(nv, nv)
    jm, js = _refine_pairs(s2, r00, l1, l2)
    any_near = jm.size > 0
    is2 = np.maximum(s2, _S2_FLOOR)
    np.divide(1.0, is2, out=is2)
    tau_c = _dot(r0, _cross(nv, e1v))
    tau_c *= is2
    np.negative(tau_c, out=tau_c)
    tn = _dot(r0, nv)
    sig_a = c * tau_c
    sig_a += dd
    xx = ph_a - ph_b  # -(φ2(B) - φ2(A))
    dphi1 = ph_d - ph_c
    l2ph_d = l2c * ph_d
    yy = tau_c * dphi1  # W - L1 φ2(B)
    yy += l2ph_d
    yy -= np.multiply(sig_a, xx, out=tmp)
    sx = [x + y + z for x, y, z in zip(u00, u10, u11, strict=True)]
    sy = [x + y + z for x, y, z in zip(u00, u11, u01, strict=True)]
    x1 = 0.5 * (_dot(sx, sx) - 1.0)
    x2 = 0.5 * (_dot(sy, sy) - 1.0)
    t = tn * (l1 * l2c) * ic[:, ia] * id_[:, ib]
    y1 = t * ic[:, ib]
    y2 = t * id_[:, ia]
    om = 2.0 * np.arctan2(y1 * x2 + y2 * x1, x1 * x2 - y1 * y2)
    yy -= tn * om * is2
    return _SSTerms(c, dd, tmp, is2, tn, sig_a, xx, dphi1, l2ph_d, yy, om, jm, js, any_near)


def _ss_node_gradient(xt, ia, ib, g: _SSGeometry, t: _SSTerms, qq, kk, refined) -> FloatArray:
    """The ``(n, d)`` gradient of :func:`ss_nodes` with respect to the nodes."""
    dim = xt.shape[0]
    e1, l1, e2 = g.e1, g.l1, g.e2
    r00, r10, r01, r11 = g.r00, g.r10, g.r01, g.r11
    c, dd, tmp, is2, tn, sig_a = t.c, t.dd, t.tmp, t.is2, t.tn, t.sig_a
    xx, dphi1, l2ph_d, yy, om, jm, js, any_near = (
        t.xx,
        t.dphi1,
        t.l2ph_d,
        t.yy,
        t.om,
        t.jm,
        t.js,
        t.any_near,
    )
    # V0 = X1 e1 + Vm m' + Vn n', V1 = Y1 e1 + V1m m' + V1n n', see _ss_general
    vm = np.multiply(c, xx)
    np.subtract(dphi1, vm, out=vm)
    y2c = r11 - r01
    y2c -= r10
    y2c += r00
    y2c += np.multiply(c, l2ph_d, out=tmp)
    y2c -= np.multiply(dd, dphi1, out=tmp)
    v1m = np.multiply(c, yy)
    np.subtract(y2c, v1m, out=v1m)
    vm *= is2
    v1m *= is2
    vn = om * is2
    v1n = c * dphi1
    np.subtract(xx, v1n, out=v1n)
    v1n *= tn
    v1n *= is2
    v1n -= sig_a * om
    v1n *= is2
    if any_near:
        for arr in (xx, yy, vm, v1m, vn, v1n):
            arr[jm, js] = 0.0
    sxx = qq @ xx
    syy = qq @ yy
    syy /= l1
    e1t = e1.T
    qe2 = qq[:, None] * e2.T
    vmv, v1mv, vnv, v1nv = (x.T @ qe2 for x in (vm, v1m, vn, v1n))
    v1mv /= l1[:, None]
    v1nv /= l1[:, None]
    ga = (syy - sxx)[:, None] * e1t
    ga += np.cross(np.cross(e1t, v1mv - vmv), e1t)
    ga += np.cross(e1t, v1nv - vnv)
    gb = syy[:, None] * e1t
    gb += np.cross(np.cross(e1t, v1mv), e1t)
    gb += np.cross(e1t, v1nv)
    ga *= kk[:, None]
    gb *= -kk[:, None]
    if refined is not None:
        _add_refined_gradients(ga, gb, refined, l1.shape[0])
    grad = np.zeros((xt.shape[1], dim))
    grad[ia] += ga
    grad[ib] += gb
    return grad


def ss_nodes(xt, ia, ib, c0, d0, q1, q2, k, gradient):
    """Segment-segment energy of links given by node indices: the lean kernel, no validation.

    ``xt`` is a contiguous ``(d, n)`` array of nodes; link ``s`` runs from node ``ia[s]`` to
    node ``ib[s]`` (slices: ``0:n-1`` / ``1:n`` for a chain, ``0:S`` / ``S:2S`` for independent
    segments); every node must be an end of some link. Per (obstacle, node) the vectors,
    distances and unit vectors to the obstacle's end points and the obstacle's own potential
    are computed once for the node's two links (:func:`_ss_general` has the formulas, which
    this evaluates term by term on ``(M, S)`` arrays). The ``1/(L1 L2)`` factors are folded
    into the charges and the sums over obstacles are matrix-vector products. Nearly parallel
    pairs (and far, ill-conditioned ones) are recomputed by :func:`_ss_refine`, as in
    :func:`_ss_energy`. Inputs must be finite; zero-length segments raise
    :class:`ParameterError` and contact raises :class:`ContactError`, as in the public API.
    Planar nodes (``d = 2``) go to :func:`_ss_nodes_planar`; the code below is the spatial (3-D)
    kernel.

    Returns ``(value, grad)``: the total energy and the ``(n, d)`` gradient with respect to the
    nodes (``None`` without ``gradient``).
    """
    dim = xt.shape[0]
    if dim == 2:
        return _ss_nodes_planar(xt, ia, ib, c0, d0, q1, q2, k, gradient)
    g = _ss_geometry(xt, ia, ib, c0, d0, gradient)
    t = _ss_terms(g, ia, ib)
    near = (t.js, t.jm) if t.any_near else None
    value, qq, kk, refined = _chain_energy(
        xt, ia, ib, c0, d0, near, q1, q2, k, g.l1, g.l2, g.ph, g.ph_b, t.yy, gradient
    )
    if not gradient:
        return value, None
    return value, _ss_node_gradient(xt, ia, ib, g, t, qq, kk, refined)


def _careful_log_potential(px, py, qx, qy, ra, rb, length) -> tuple[NDArray, NDArray]:
    """``(delta, φ)`` of :func:`_delta` and :func:`_potential` on flat arrays (any dtype).

    ``(px, py)``, ``(qx, qy)`` are the 2-D vectors from the point X to the segment's end points,
    ``ra, rb`` their lengths; delta is floored at ``1e-200 L²`` as in :func:`_ss_general`. Used
    where ``S - L`` cancels (X near the segment), on the few pairs selected by a mask.
    """
    wa, wb = 1.0 / (ra + _TINY), 1.0 / (rb + _TINY)  # 0 at a coincident end point
    sx, sy = px * wa + qx * wb, py * wa + qy * wb
    dl = (0.5 * ra) * rb * (sx * sx + sy * sy)
    return dl, np.log1p(length * (ra + rb + length) / np.maximum(dl, 1e-200 * length * length))


def _planar_log_potential(ra, rb, length, axis, vec, gradient) -> NDArray:
    """φ = ln((S+L)/(S-L)) = log1p(2L / (S - L)) of a segment at points at distances ra, rb.

    ``S - L`` (``S = ra + rb``) loses at most one bit where ``S >= 2L`` (relative error
    ≲ eps S/(S-L)), as good as the delta form of :func:`_potential`; the pairs with ``S < 2L``
    (the point within about L of the segment) are redone by :func:`_careful_log_potential`.
    ``ra, rb`` are ``(R, C)``; ``length`` is ``(R, 1)`` (constant along ``axis`` 1) or ``(C,)``
    (along ``axis`` 0). ``vec(f)`` returns, for flat indices f, the vectors from the point to
    the end points, their lengths and L: ``(px, py, qx, qy, ra, rb, L)``. With ``gradient`` a
    delta at contact raises :class:`ContactError` (as :func:`_raise_segment_contact`).
    """
    t = np.add(ra, rb)
    t -= length
    # candidates by a reduction along the axis where L is constant (cheaper than a 2-D mask)
    lv = length.ravel()
    hit = np.flatnonzero(t.min(axis) < lv)
    if hit.size == 0:
        np.divide(2.0 * length, t, out=t)
        return np.log1p(t, out=t)
    ncol = t.shape[1]
    if axis == 1:
        k = np.flatnonzero(t[hit] < lv[hit, None])
        rows, cols = np.divmod(k, ncol)
        f = hit[rows] * ncol + cols
    else:
        k = np.flatnonzero(t[:, hit] < lv[hit])
        rows, cols = np.divmod(k, hit.size)
        f = rows * ncol + hit[cols]
    *v, lf = vec(f)
    dl, fix = _careful_log_potential(*v, lf)
    if gradient and (dl <= 2.0 * CONTACT_TOL**2 * (lf * lf)).any():
        _raise_segment_contact((dl, dl, dl, dl), 0.0, lf)
    t.flat[f] = 1.0  # placeholder, no division by ~0
    np.divide(2.0 * length, t, out=t)
    np.log1p(t, out=t)
    t.flat[f] = fix
    return t


def _node_offsets(xt, c0, d0) -> tuple[ComplexArray, FloatArray]:
    """``conj(node - C)`` and ``conj(node - D)`` per (obstacle, node), ``(2M, n)``, and moduli.

    One exact GEMM: ``[1, -1, -C_x, C_y] @ [x; y; 1; 1]`` interleaved (``x·1 + y·0 - C_x·1``
    has a single rounding, the subtraction; the conjugate makes ``z e1 = (A - C)·e1 + i (A - C)
    × e1``).
    """
    m, n = c0.shape[0], xt.shape[1]
    lhs = np.empty((2, m, 4))
    lhs[:, :, 0], lhs[:, :, 1] = 1.0, -1.0
    np.negative(c0[:, 0], out=lhs[0, :, 2])
    lhs[0, :, 3] = c0[:, 1]
    np.negative(d0[:, 0], out=lhs[1, :, 2])
    lhs[1, :, 3] = d0[:, 1]
    rhs = np.zeros((4, n, 2))
    rhs[0, :, 0], rhs[1, :, 1] = xt
    rhs[2, :, 0] = rhs[3, :, 1] = 1.0
    zz = (lhs.reshape(2 * m, 4) @ rhs.reshape(4, 2 * n)).view(np.complex128)
    return zz, np.abs(zz)


def _ss_planar_gradient(n, ia, ib, e1, l1, terms, rc, rd, qq, kk, refined, jm, js) -> FloatArray:
    """The ``(n, 2)`` node gradient of :func:`_ss_nodes_planar` from its pair terms.

    ``terms`` is ``(c, xx, yy, dphi1, g, sig_a, tmp)`` as the kernel leaves them (``c``,
    ``dphi1`` and ``tmp`` are reused as work arrays); ``rd`` is overwritten.
    """
    c, xx, yy, dphi1, g, sig_a, tmp = terms
    s_links = l1.shape[0]
    # Vm = (X2 - c X1)/sin²θ, V1m = (Y2 - c Y1)/sin²θ with Y2 - c Y1 = y2c - σ_A (X2 - c X1)
    # and y2c = r11 - r01 - r10 + r00 (_ss_general), both times n' for the 2D reduction
    vm = np.multiply(c, xx, out=c)
    np.subtract(dphi1, vm, out=vm)
    vm *= g
    rdc = np.subtract(rd, rc, out=rd)
    v1m = np.subtract(rdc[:, ib], rdc[:, ia], out=dphi1)
    v1m *= g
    v1m -= np.multiply(sig_a, vm, out=tmp)
    if jm.size:
        for arr in (xx, yy, vm, v1m):
            arr[jm, js] = 0.0
    sxx = qq @ xx
    syy = qq @ yy
    syy /= l1
    svm = qq @ vm
    sv1m = qq @ v1m
    sv1m /= l1
    # (S, 2) gradients, on the basis e1 and perp(e1) = (-e1_y, e1_x)
    pa, pb = (syy - sxx) * kk, syy * kk
    qa, qb = (sv1m - svm) * kk, sv1m * kk
    ga = np.empty((s_links, 2))
    gb = np.empty((s_links, 2))
    ga[:, 0] = pa * e1[0] - qa * e1[1]
    ga[:, 1] = pa * e1[1] + qa * e1[0]
    gb[:, 0] = qb * e1[1] - pb * e1[0]
    gb[:, 1] = -(pb * e1[1] + qb * e1[0])
    if refined is not None:
        _add_refined_gradients(ga, gb, refined, s_links)
    grad = np.zeros((n, 2))
    grad[ia] += ga
    grad[ib] += gb
    return grad


def _planar_end_potentials(zz, rr, ia, ib, l1, l2, gradient):
    """φ2 of the obstacles at every node ``(M, n)``, and φ1 of the links at C and at D ``(M, S)``.

    ``zz`` and ``rr`` are :func:`_node_offsets`' ``(2M, n)`` offsets and moduli.
    """
    m, n = zz.shape[0] // 2, zz.shape[1]
    s_links = l1.shape[0]
    l2c = l2[:, None]
    zc, zd, rc, rd = zz[:m], zz[m:], rr[:m], rr[m:]

    def node_vec(f):  # vectors node -> C, node -> D (conjugated, signs: irrelevant for _delta)
        u, v = zc.flat[f], zd.flat[f]
        return u.real, u.imag, v.real, v.imag, rc.flat[f], rd.flat[f], l2[f // n]

    ph = _planar_log_potential(rc, rd, l2c, 1, node_vec, gradient)  # φ2 at every node
    na = nb = None

    def link_vec(z, r):  # vectors C -> A, C -> B (or D -> ...) for flat (M, S) indices
        def vec(f):
            nonlocal na, nb
            if na is None:
                na, nb = np.arange(n)[ia], np.arange(n)[ib]
            j, s = np.divmod(f, s_links)
            u, v = z[j, na[s]], z[j, nb[s]]
            return u.real, u.imag, v.real, v.imag, r[j, na[s]], r[j, nb[s]], l1[s]

        return vec

    # per pair, (M, S): corners 00 = A-C, 01 = A-D, 10 = B-C, 11 = B-D; φ1 at C and D in one
    # (2M, S) pass over the stacked distances
    ph_cd = _planar_log_potential(rr[:, ia], rr[:, ib], l1, 0, link_vec(zz, rr), gradient)
    ph_c, ph_d = ph_cd[:m], ph_cd[m:]
    return ph, ph_c, ph_d


def _ss_nodes_planar(xt, ia, ib, c0, d0, q1, q2, k, gradient) -> tuple[float, FloatArray | None]:
    """:func:`ss_nodes` for planar chains (``xt`` is ``(2, n)``).

    In the plane the common perpendicular has length d = 0: W of :func:`_ss_general` has no
    solid-angle term, n' = e1 × e2 = sin θ is a scalar and n'/sin²θ = 1/n'. Vectors are complex
    numbers (one multiplication gives (A - C)·e1 and e1 × (A - C)); the potentials use the cheap
    ``log1p(2L/(S-L))`` where it is exact to an ulp (:func:`_planar_log_potential`), and V1m is
    rewritten with ``Y2 - c Y1 = y2c - σ_A (X2 - c X1)`` (fewer passes, same accuracy). Nearly
    parallel and far ill-conditioned pairs go to :func:`_ss_refine`, as in :func:`ss_nodes`.
    """
    n = xt.shape[1]
    ab = xt[:, ib] - xt[:, ia]  # (2, S)
    l1 = np.sqrt((ab * ab).sum(0))
    if not l1.all():
        raise ParameterError(
            "links contain zero-length segments; pass them as point charges instead"
        )
    e1 = ab / l1
    e2, l2 = _lengths(c0, d0, "obstacle segments")  # (2, M), (M,)
    l2c = l2[:, None]
    m = c0.shape[0]
    if m == 0:  # no obstacle segments (the reductions below need M > 0)
        return 0.0, np.zeros((n, 2)) if gradient else None
    zz, rr = _node_offsets(xt, c0, d0)  # (2M, n)
    zc, rc, rd = zz[:m], rr[:m], rr[m:]
    ph, ph_c, ph_d = _planar_end_potentials(zz, rr, ia, ib, l1, l2, gradient)
    ph_a, ph_b = ph[:, ia], ph[:, ib]
    c = e2.T @ e1  # e1·e2
    nv = e2.T @ np.array((-e1[1], e1[0]))  # e1 × e2 (z) = sin θ
    tmp = np.empty_like(c)
    s2 = np.multiply(nv, nv, out=tmp)
    jm, js = _refine_pairs(s2, rc[:, ia], l1, l2)
    any_near = jm.size > 0
    if any_near:
        nv[jm, js] = 1.0  # no 1/0: these pairs are recomputed
    g = np.divide(1.0, nv, out=nv)  # n'/sin²θ
    w0 = np.multiply(zc[:, ia], e1[0] + 1j * e1[1])  # (A - C)·e1 + i (A - C) × e1
    tau_c = w0.imag * g  # -(e1 × (A - C)) n' / sin²θ
    sig_a = np.multiply(c, tau_c)
    sig_a += w0.real
    xx = ph_a - ph_b  # -(φ2(B) - φ2(A))
    dphi1 = np.subtract(ph_d, ph_c, out=ph_c)
    yy = np.multiply(l2c, ph_d, out=ph_d)  # W - L1 φ2(B) = L2 φ1(D) + τ_C dφ1 - σ_A X1
    yy += np.multiply(tau_c, dphi1, out=tmp)
    yy -= np.multiply(sig_a, xx, out=tmp)
    value, qq, kk, refined = _chain_energy(
        xt, ia, ib, c0, d0, (js, jm) if any_near else None, q1, q2, k, l1, l2, ph, ph_b, yy,
        gradient,
    )  # fmt: skip
    if not gradient:
        return value, None
    grad = _ss_planar_gradient(
        n, ia, ib, e1, l1, (c, xx, yy, dphi1, g, sig_a, tmp), rc, rd, qq, kk, refined, jm, js
    )
    return value, grad


# --------------------------------------------------------------------------------------------
# distances
# --------------------------------------------------------------------------------------------


def point_segment_distances(starts: ArrayLike, ends: ArrayLike, points: ArrayLike) -> Distances:
    """Minimum distance between each link segment and each point.

    Parameters
    ----------
    starts, ends : array_like, shape (S, d)
        Link end points (zero-length links are allowed: they are points).
    points : array_like, shape (M, d)
        Obstacle points.

    Returns
    -------
    Distances
        ``(S, M)`` distances, closest points and the gradient ``(1-u) n``, ``u n`` with respect
        to the link start and end (``u`` the link parameter of the closest point).
    """
    a0, b0 = _segments(starts, ends, "link")
    p = _coords(points, "points", a0.shape[1])
    _check_finite(starts=a0, ends=b0, points=p)
    return ps_distances(a0, b0, p)


def ps_distances(a0: FloatArray, b0: FloatArray, p: FloatArray) -> Distances:
    """:func:`point_segment_distances` on finite float arrays, without validation."""
    ab = b0 - a0
    if ab.shape[1] == 2:  # the plane: complex coordinates, a third of the array operations
        za = a0.view(np.complex128).ravel()
        dist, sep, u = _planar_separations(
            za, b0.view(np.complex128).ravel() - za, p.view(np.complex128).ravel()
        )
        sep = sep.view(np.float64).reshape(*dist.shape, 2)
    else:
        aa = np.einsum("ij,ij->i", ab, ab)
        sep = a0[:, None, :] - p[None, :, :]
        u = np.einsum("smd,sd->sm", sep, ab)
        u /= -np.where(aa > 0.0, aa, 1.0)[:, None]
        np.clip(u, 0.0, 1.0, out=u)
        sep += u[..., None] * ab[:, None, :]
        dist = np.sqrt(np.einsum("smd,smd->sm", sep, sep))
    return Distances(dist, sep, a0, ab, u, p)


def _planar_separations(
    za: ComplexArray, ab: ComplexArray, p: ComplexArray
) -> tuple[FloatArray, ComplexArray, FloatArray]:
    """Distances between planar segments and points, in complex coordinates.

    ``za`` are the ``(S,)`` complex segment starts, ``ab`` the segment vectors (end - start),
    ``p`` the ``(M,)`` complex points. Returns the ``(S, M)`` distances, the ``(S, M)``
    separations ``closest point on segment - point`` and the segment parameters ``u`` of the
    closest points (0 for a zero-length segment), in about ten array operations.
    """
    offset = p - za[:, None]  # point - segment start
    scale = ab.conj()
    scale /= np.maximum((ab * scale).real, _TINY)
    u = np.clip((offset * scale[:, None]).real, 0.0, 1.0)
    sep = u * ab[:, None]
    sep -= offset  # closest point - point
    return np.abs(sep), sep, u


def segment_segment_distances(
    starts: ArrayLike, ends: ArrayLike, src_starts: ArrayLike, src_ends: ArrayLike
) -> Distances:
    """Minimum distance between each link segment and each obstacle segment.

    Uses the clamped closest-point iteration of Ericson (Real-Time Collision Detection, 5.1.9):
    the line-line parameter ``u`` is clamped to [0, 1], the obstacle parameter is re-optimised
    for it and, if that one clamps, ``u`` is re-optimised once more. Parallel pairs (vanishing
    determinant) start from ``u = 0``; degenerate (zero-length) segments are points.

    Parameters
    ----------
    starts, ends : array_like, shape (S, d)
        Link end points.
    src_starts, src_ends : array_like, shape (M, d)
        Obstacle segment end points.

    Returns
    -------
    Distances
        ``(S, M)`` distances, closest points and the (sub)gradients with respect to the link
        end points.
    """
    a0, b0 = _segments(starts, ends, "link")
    c0, d0 = _segments(src_starts, src_ends, "obstacle", a0.shape[1])
    _check_finite(starts=a0, ends=b0, src_starts=c0, src_ends=d0)
    return ss_distances(a0, b0, c0, d0)


def ss_distances(a0: FloatArray, b0: FloatArray, c0: FloatArray, d0: FloatArray) -> Distances:
    """:func:`segment_segment_distances` on finite float arrays, without validation."""
    d1 = b0 - a0
    d2 = d0 - c0
    r = a0[:, None, :] - c0[None, :, :]
    a = (d1 * d1).sum(1)[:, None]
    e = (d2 * d2).sum(1)[None, :]
    f = (r * d2[None, :, :]).sum(-1)
    c = (r * d1[:, None, :]).sum(-1)
    b = d1 @ d2.T
    denom = a * e - b * b
    a_s = np.where(a > 0.0, a, 1.0)
    e_s = np.where(e > 0.0, e, 1.0)
    ok = denom > 1e-14 * a * e
    u = np.where(ok, np.clip((b * f - c * e) / np.where(ok, denom, 1.0), 0.0, 1.0), 0.0)
    u = np.where(a > 0.0, u, 0.0)
    t = np.where(e > 0.0, (b * u + f) / e_s, 0.0)
    u = np.where(
        t < 0.0, np.clip(-c / a_s, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a_s, 0.0, 1.0), u)
    )
    u = np.where(e > 0.0, u, np.clip(-c / a_s, 0.0, 1.0))  # point obstacle
    u = np.where(a > 0.0, u, 0.0)
    t = np.clip(t, 0.0, 1.0)
    diff = (a0[:, None, :] + u[..., None] * d1[:, None, :]) - (
        c0[None, :, :] + t[..., None] * d2[None, :, :]
    )
    dist = np.sqrt((diff * diff).sum(-1))
    return Distances(dist, diff, a0, d1, u, c0, d2, t)
