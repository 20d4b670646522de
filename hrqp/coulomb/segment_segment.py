"""Uniform line charge against uniform line charge.

The general, nearly parallel and far-field closed forms, and the public pair and total energies.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp.coulomb.common import (
    CONTACT_TOL,
    FAR_K,
    FAR_TIERS,
    S2_FLOOR,
    SIN_EXTENDED,
    SIN_PARALLEL_GRAD,
    SIN_PARALLEL_VALUE,
    TINY,
    EnergyGradient,
    FloatArray,
    Vec,
    as_charges,
    as_segments,
    check_finite,
    end_delta,
    end_potential,
    unit_lengths,
    vec_cross,
    vec_dot,
)
from hrqp.errors import ContactError

# --------------------------------------------------------------------------------------------
# line charge / line charge
# --------------------------------------------------------------------------------------------


def _ss_general(A, B, C, D, e1, e2, l1, l2, want_grad):
    """General closed form of the segment-segment integral (any dtype, broadcasting).

    ``A, B, e1`` (link side) and ``C, D, e2`` (obstacle side) are tuples of component arrays,
    ``l1, l2`` the lengths; all broadcast against each other. Returns ``(h, deltas, s2, coef)``
    with ``h = (1/(L1 L2)) ∫∫ ds dt / r`` (the mean inverse distance), the end-point deltas of
    :func:`end_delta` (contact detection), ``sin²θ`` and, when ``want_grad``, the coefficients of
    dh/dA and dh/dB on the basis (e1, m', n') with ``n' = e1 × e2`` and ``m' = n' × e1``
    (|m'| = |n'| = sin θ; in 2D n' is the scalar z and m' = z perp(e1)), plus n'.

    With coordinates σ (line 1) and τ (line 2) from the feet of the common perpendicular, the
    corner function G = σ ln(τ - σc + r) + τ ln(σ - τc + r) - d² ∫∫ r⁻³ gives, summed over
    the four corners and written through the end-point potentials φ (see end_potential)::

        W = L1 φ2(B) + L2 φ1(D) + σ_A (φ2(B) - φ2(A)) + τ_C (φ1(D) - φ1(C)) - d Ω / sin θ

    with Ω the signed solid angle of the parallelogram {P(s) - Q(t)} seen from the origin
    (van Oosterom-Strackee, two triangles merged into one atan2 since |Ω| ≤ 2π).
    τ_C = -(w0·m')/sin²θ and σ_A = w0·e1 + c τ_C use cross products, so nearly parallel
    segments lose one power of 1/sin θ only (see SIN_EXTENDED).
    """
    R00 = [x - y for x, y in zip(A, C, strict=True)]
    R01 = [x - y for x, y in zip(A, D, strict=True)]
    R10 = [x - y for x, y in zip(B, C, strict=True)]
    R11 = [x - y for x, y in zip(B, D, strict=True)]
    if len(A) == 3:
        r00, r01, r10, r11 = (np.sqrt(vec_dot(v, v)) for v in (R00, R01, R10, R11))
    else:  # |x + iy| (hypot, ≤ 1 ulp) as _ss_nodes_planar: the same distances there and here
        r00, r01, r10, r11 = (np.abs(v[0] + 1j * v[1]) for v in (R00, R01, R10, R11))
    i00, i01, i10, i11 = (1.0 / (r + TINY) for r in (r00, r01, r10, r11))
    U00 = [x * i00 for x in R00]
    U01 = [x * i01 for x in R01]
    U10 = [x * i10 for x in R10]
    U11 = [x * i11 for x in R11]
    del_a = end_delta(r00, r01, U00, U01)
    del_b = end_delta(r10, r11, U10, U11)
    del_c = end_delta(r00, r10, U00, U10)
    del_d = end_delta(r01, r11, U01, U11)
    f2 = 1e-200 * l2 * l2  # touching end points: finite (≈ 460) instead of inf
    f1 = 1e-200 * l1 * l1
    ph_a = end_potential(r00, r01, np.maximum(del_a, f2), l2)
    ph_b = end_potential(r10, r11, np.maximum(del_b, f2), l2)
    ph_c = end_potential(r00, r10, np.maximum(del_c, f1), l1)
    ph_d = end_potential(r01, r11, np.maximum(del_d, f1), l1)
    c = vec_dot(e1, e2)
    dd = vec_dot(R00, e1)
    if len(A) == 3:
        nv = vec_cross(e1, e2)
        s2 = vec_dot(nv, nv)
        ym = vec_dot(R00, vec_cross(nv, e1))
        tn = vec_dot(R00, nv)  # w0·n' = d sin θ
    else:
        nv = e1[0] * e2[1] - e1[1] * e2[0]
        s2 = nv * nv
        ym = nv * (e1[0] * R00[1] - e1[1] * R00[0])
    is2 = 1.0 / np.maximum(s2, S2_FLOOR)
    tau_c = -ym * is2
    sig_a = dd + c * tau_c
    dphi2 = ph_b - ph_a
    dphi1 = ph_d - ph_c
    w = l1 * ph_b + l2 * ph_d + sig_a * dphi2 + tau_c * dphi1
    if len(A) == 3:
        sx = [x + y + z for x, y, z in zip(U00, U10, U11, strict=True)]
        sy = [x + y + z for x, y, z in zip(U00, U11, U01, strict=True)]
        x1 = 0.5 * (vec_dot(sx, sx) - 1.0)
        x2 = 0.5 * (vec_dot(sy, sy) - 1.0)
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
        return vec_cross(nv, e1), nv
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
    w = (sg * (au * np.log(au + rr + TINY) - rr)).sum(0) - np.log(hl) * ov
    inv12 = 1.0 / (l1 * l2)
    if not want_grad:
        return w * inv12, None

    # end-point potentials of seg. 2 at A (corners 2, 4) and B (corners 1, 3); the unit
    # vectors from A to C' and D' are (-sign(u), transverse) components
    def pot(ra, rb, ua, ub):
        ih_a, ih_b = 1.0 / (ra + TINY), 1.0 / (rb + TINY)
        dl = end_delta(ra, rb, (-ua * ih_a, hh * ih_a), (-ub * ih_b, hh * ih_b))
        return end_potential(ra, rb, np.maximum(dl, 1e-200 * l2 * l2), l2)

    phi_a = pot(rr[1], rr[3], u[1], u[3])
    phi_b = pot(rr[0], rr[2], u[0], u[2])
    x1 = phi_a - phi_b
    y1 = w - l1 * phi_b
    inv_h2 = np.where(hh > 1e-150 * scale, 1.0 / (hl * hl), 0.0)
    k2 = 1.0 / (rr + au + TINY)
    k3 = 0.5 * u * k2 + 0.5 * np.where(
        hh > 1e-150 * scale, np.arcsinh(u / hl), np.sign(u) * np.log(2.0 * au + TINY)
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
    a0, b0 = as_segments(starts, ends, "link")
    c0, d0 = as_segments(src_starts, src_ends, "obstacle", a0.shape[1])
    q1 = as_charges(seg_charges, a0.shape[0], "seg_charges")
    q2 = as_charges(src_charges, c0.shape[0], "src_charges")
    check_finite(
        starts=a0, ends=b0, seg_charges=q1, src_starts=c0, src_ends=d0, src_charges=q2, k=k
    )
    e1, l1 = unit_lengths(a0, b0, "links")
    e2, l2 = unit_lengths(c0, d0, "obstacle segments")
    return _SegmentPairs(a0, b0, c0, d0, q1, q2, e1, l1, e2, l2)


def raise_segment_contact(deltas, l1, l2) -> None:
    """ContactError if a segment pair touches (an end-point delta within the contact tolerance)."""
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

    The formulas of :func:`_ss_general` in its 3-D form (``sqrt`` distances, :func:`end_delta` /
    :func:`end_potential`, V1m through W: bit for bit the former extended-precision results; the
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
    uv = rv * (1.0 / (r + TINY))[:, None]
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
    is2 = 1.0 / np.maximum(s2, S2_FLOOR)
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
            raise_segment_contact(deltas, l1, l2)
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
            raise_segment_contact(deltas, l1, l2)
            ca, cb, nv = coef
            mv, nn = _basis_vectors(tuple(e1), nv)
            ga = np.stack([ca[0] * x + ca[1] * y for x, y in zip(e1, mv, strict=True)])
            gb = np.stack([cb[0] * x + cb[1] * y for x, y in zip(e1, mv, strict=True)])
            if nn is not None:
                ga = ga + ca[2] * np.stack(nn)
                gb = gb + cb[2] * np.stack(nn)
    s = np.sqrt(s2)
    par = s < max(SIN_PARALLEL_VALUE, SIN_PARALLEL_GRAD if want_grad else 0.0)
    if np.any(par):
        k = np.nonzero(par)[0]
        hp, gp = _ss_parallel(a[:, k], b[:, k], c[:, k], d[:, k], e1[:, k], l1[k], l2[k], want_grad)
        h[k] = np.where(s[k] < SIN_PARALLEL_VALUE, hp, h[k])
        if want_grad:
            use_g = s[k] < SIN_PARALLEL_GRAD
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


_GL_RULES = {n: _gl_rule(n) for _, n in FAR_TIERS}
# distance/L1 + 1/2 limits, ascending, for searchsorted; _FAR_NODES[t] the nodes of tier t
_FAR_LIMITS = np.array([lim + 0.5 for lim, _ in FAR_TIERS[::-1]])
_FAR_NODES = (0,) + tuple(n for _, n in FAR_TIERS[::-1])


def refine_pairs(s2, r00, l1, l2) -> tuple[NDArray, NDArray]:
    """Obstacle and link indices of the (M, S) pairs that :func:`ss_refine` re-evaluates.

    These are the nearly parallel pairs and those whose general-form gradient error estimate
    ``3.5 eps R² / (L1 min(l1min, L2) sin²θ)`` exceeds _GRAD_TOL (``r00`` = |A - C| stands for
    R and the shortest link stands for L1 in the minimum, so every kernel selects the same
    pairs, and never fewer).
    """
    if s2.size == 0:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty
    l1min = float(l1.min())
    f = 1.0 / (FAR_K * np.minimum(l2, l1min))
    cap = max(float(r00.max()) ** 2 * float(f.max()) / l1min, SIN_EXTENDED**2)
    kn = np.flatnonzero(s2 < cap)  # a superset, a few per cent of the pairs
    jm, js = np.divmod(kn, s2.shape[1])  # 2-D np.nonzero is slow
    r = r00[jm, js]
    keep = s2.ravel()[kn] < np.maximum(r * r * f[jm] / l1[js], SIN_EXTENDED**2)
    return jm[keep], js[keep]


def _ss_far(a, b, c, d, n, want_grad):
    """Mean inverse distance h and its gradients of well separated pairs, by Gauss-Legendre.

    n-point Gauss-Legendre over the link of the obstacle's potential and field.

    ``a, b, c, d`` are contiguous ``(d, K)`` end points. With φ2 the obstacle's potential
    (:func:`end_potential`), ``h = (1/L2) ∫_0^1 φ2(P(u)) du``,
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
    h = (wq @ end_potential(ra, rb, dl, l2)) / l2
    if not want_grad:
        return h, None, None
    va /= dl
    ga = np.einsum("n,dnk->dk", wa, va)
    return h, ga, np.einsum("n,dnk->dk", wq, va) - ga


def ss_refine(a0, b0, c0, d0, i, j, want_grad):
    """Re-evaluate the pairs (link i[n], obstacle j[n]) selected by :func:`refine_pairs`.

    Pairs at least 2 L1 apart go to :func:`_ss_far` (nodes by FAR_TIERS), the others to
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
    tier = np.searchsorted(_FAR_LIMITS, ratio, side="right")  # 0: not far; else FAR_TIERS[-t]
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
        raise_segment_contact(deltas, l1, l2c)
    w0 = [x - y for x, y in zip(at, ct, strict=True)]
    r00 = np.sqrt(vec_dot(w0, w0))  # |A - C|, the distance scale of refine_pairs
    jm, js = refine_pairs(s2, r00, l1, l2)
    fix = None
    if jm.size:
        hf, gaf, gbf = ss_refine(a0, b0, c0, d0, js, jm, want_grad)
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

    ``lengths`` = ``(e1, l1, e2, l2)`` from :func:`unit_lengths` if the caller has them; otherwise
    they are computed here (zero-length segments still raise :class:`ParameterError`).
    """
    if lengths is None:
        lengths = (*unit_lengths(a0, b0, "links"), *unit_lengths(c0, d0, "obstacle segments"))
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
