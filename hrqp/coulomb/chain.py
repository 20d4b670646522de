"""The segment-segment chain kernels: every link of a chain against every line obstacle.

Work per node is shared by the node's two links (spatial and planar chains).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from hrqp.coulomb.common import (
    CONTACT_TOL,
    S2_FLOOR,
    TINY,
    ComplexArray,
    FloatArray,
    unit_lengths,
    vec_cross,
    vec_dot,
)
from hrqp.coulomb.segment_segment import (
    raise_segment_contact,
    refine_pairs,
    ss_refine,
)
from hrqp.errors import ParameterError


def _sq_norm(v) -> NDArray:
    """``|v|²`` of a stacked ``(d, ...)`` array, summed in component order like :func:`vec_dot`.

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
    """:func:`end_potential` with ``delta = max(dl, floor)``, skipping the clip where it is moot.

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

    ``near`` is ``(js, jm)`` from :func:`refine_pairs` or ``None``. The re-evaluated pairs'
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
        hf, gaf, gbf = ss_refine(xt[:, ia].T, xt[:, ib].T, c0, d0, js, jm, gradient)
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
    e2, l2 = unit_lengths(c0, d0, "obstacle segments")  # (d, M), (M,)
    l2c = l2[:, None]
    # per (obstacle, node), (M, n): vectors node - C / node - D, lengths, 1/lengths, units
    nodes = []
    for p in (c0, d0):
        rv = xt[:, None, :] - np.ascontiguousarray(p.T)[:, :, None]
        r = _comp_sum(rv * rv)
        np.sqrt(r, out=r)
        ir = r + TINY  # a node on an end point gives U = 0 and delta = 0 (contact)
        np.divide(1.0, ir, out=ir)
        nodes.append((rv, r, ir, rv * ir))
    (rvc, rc, ic, uc), (_, rd, id_, ud) = nodes
    dn = 0.5 * rc  # end_delta of each node w.r.t. the obstacle: (0.5 ra) rb |ua + ub|²
    dn *= rd
    dn *= _sq_norm(uc + ud)
    # per pair, (M, S): corners 00 = A-C, 01 = A-D, 10 = B-C, 11 = B-D
    r00, r10, r01, r11 = rc[:, ia], rc[:, ib], rd[:, ia], rd[:, ib]
    u00, u10, u01, u11 = uc[:, :, ia], uc[:, :, ib], ud[:, :, ia], ud[:, :, ib]
    del_c = 0.5 * r00  # end_delta of the obstacle's end points w.r.t. the link
    del_c *= r10
    del_c *= _sq_norm(u00 + u10)
    del_d = 0.5 * r01
    del_d *= r11
    del_d *= _sq_norm(u01 + u11)
    dn_min, c_min, d_min = dn.min(1), del_c.min(0), del_d.min(0)
    if gradient and (
        (dn_min <= 2.0 * CONTACT_TOL**2 * (l2 * l2)).any()
        or (np.minimum(c_min, d_min) <= 2.0 * CONTACT_TOL**2 * (l1 * l1)).any()
    ):  # as raise_segment_contact
        raise_segment_contact((dn, dn, del_c, del_d), l1, l2c)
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
    nv = vec_cross(e1v, e2v)
    s2 = vec_dot(nv, nv)
    jm, js = refine_pairs(s2, r00, l1, l2)
    any_near = jm.size > 0
    is2 = np.maximum(s2, S2_FLOOR)
    np.divide(1.0, is2, out=is2)
    tau_c = vec_dot(r0, vec_cross(nv, e1v))
    tau_c *= is2
    np.negative(tau_c, out=tau_c)
    tn = vec_dot(r0, nv)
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
    x1 = 0.5 * (vec_dot(sx, sx) - 1.0)
    x2 = 0.5 * (vec_dot(sy, sy) - 1.0)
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
    pairs (and far, ill-conditioned ones) are recomputed by :func:`ss_refine`, as in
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
    """``(delta, φ)`` of :func:`end_delta` and :func:`end_potential` on flat arrays (any dtype).

    ``(px, py)``, ``(qx, qy)`` are the 2-D vectors from the point X to the segment's end points,
    ``ra, rb`` their lengths; delta is floored at ``1e-200 L²`` as in :func:`_ss_general`. Used
    where ``S - L`` cancels (X near the segment), on the few pairs selected by a mask.
    """
    wa, wb = 1.0 / (ra + TINY), 1.0 / (rb + TINY)  # 0 at a coincident end point
    sx, sy = px * wa + qx * wb, py * wa + qy * wb
    dl = (0.5 * ra) * rb * (sx * sx + sy * sy)
    return dl, np.log1p(length * (ra + rb + length) / np.maximum(dl, 1e-200 * length * length))


def _planar_log_potential(ra, rb, length, axis, vec, gradient) -> NDArray:
    """φ = ln((S+L)/(S-L)) = log1p(2L / (S - L)) of a segment at points at distances ra, rb.

    ``S - L`` (``S = ra + rb``) loses at most one bit where ``S >= 2L`` (relative error
    ≲ eps S/(S-L)), as good as the delta form of :func:`end_potential`; the pairs with ``S < 2L``
    (the point within about L of the segment) are redone by :func:`_careful_log_potential`.
    ``ra, rb`` are ``(R, C)``; ``length`` is ``(R, 1)`` (constant along ``axis`` 1) or ``(C,)``
    (along ``axis`` 0). ``vec(f)`` returns, for flat indices f, the vectors from the point to
    the end points, their lengths and L: ``(px, py, qx, qy, ra, rb, L)``. With ``gradient`` a
    delta at contact raises :class:`ContactError` (as :func:`raise_segment_contact`).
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
        raise_segment_contact((dl, dl, dl, dl), 0.0, lf)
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

    def node_vec(f):  # vectors node -> C, node -> D (conjugated, signs: irrelevant for end_delta)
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
    parallel and far ill-conditioned pairs go to :func:`ss_refine`, as in :func:`ss_nodes`.
    """
    n = xt.shape[1]
    ab = xt[:, ib] - xt[:, ia]  # (2, S)
    l1 = np.sqrt((ab * ab).sum(0))
    if not l1.all():
        raise ParameterError(
            "links contain zero-length segments; pass them as point charges instead"
        )
    e1 = ab / l1
    e2, l2 = unit_lengths(c0, d0, "obstacle segments")  # (2, M), (M,)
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
    jm, js = refine_pairs(s2, rc[:, ia], l1, l2)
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
