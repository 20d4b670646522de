"""Tests of the closed-form Coulomb kernels in hrqp.coulomb against independent oracles."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate, optimize

from hrqp import coulomb as cm
from hrqp.errors import ContactError, NonFiniteError, ParameterError, ShapeError

RTOL_QUAD = 1e-9
RTOL_FD = 1e-6


# ------------------------------------------------------------------------------------------
# independent oracles
# ------------------------------------------------------------------------------------------


def quad_point_segment(a, b, p):
    """∫_0^L ds / |p - x(s)| by adaptive quadrature, split at the foot of p."""
    a, b, p = map(np.asarray, (a, b, p))
    ln = np.linalg.norm(b - a)
    e = (b - a) / ln
    foot = float(np.clip((p - a) @ e, 0.0, ln))
    pts = [x for x in (foot,) if 0.0 < x < ln]

    def f(s):
        return 1.0 / np.linalg.norm(p - a - s * e)

    val, _err = integrate.quad(f, 0.0, ln, points=pts or None, epsabs=0.0, epsrel=1e-13, limit=400)
    return val


def _line_integral(x, c, e2, l2):
    """Textbook ∫_0^L2 dt / |x - c - t e2| (asinh form, written without cancellation)."""
    u = (x - c) @ e2
    rho = np.linalg.norm(x - c - u * e2)
    ra = np.hypot(u, rho)
    rb = np.hypot(l2 - u, rho)
    if u < 0.0:
        return np.log((l2 - u + rb) / (-u + ra))
    if u > l2:
        return np.log((u + ra) / (u - l2 + rb))
    rho = max(rho, 1e-300)  # the touching point itself (a log singularity of measure zero)
    return np.arcsinh((l2 - u) / rho) + np.arcsinh(u / rho)


def quad_segment_segment(a, b, c, d):
    """∫_0^L1 ∫_0^L2 ds dt / r: outer adaptive quadrature of the textbook inner integral.

    The outer integrand has log singularities where segment 1 touches segment 2; the outer
    interval is split at the closest approach and at the projections of the end points.
    """
    a, b, c, d = map(np.asarray, (a, b, c, d))
    l1 = np.linalg.norm(b - a)
    l2 = np.linalg.norm(d - c)
    e1 = (b - a) / l1
    e2 = (d - c) / l2
    pts = {float((c - a) @ e1), float((d - a) @ e1)}
    res = optimize.minimize_scalar(
        lambda s: np.linalg.norm(a + s * e1 - c - np.clip((a + s * e1 - c) @ e2, 0, l2) * e2),
        bounds=(0.0, l1),
        method="bounded",
        options={"xatol": 1e-13 * l1},
    )
    pts.add(float(res.x))
    pts = sorted(x for x in pts if 1e-12 * l1 < x < l1 * (1 - 1e-12))
    pts = [x for i, x in enumerate(pts) if i == 0 or x - pts[i - 1] > 1e-9 * l1]
    val, _err = integrate.quad(
        lambda s: _line_integral(a + s * e1, c, e2, l2),
        0.0,
        l1,
        points=pts or None,
        epsabs=0.0,
        epsrel=1e-13,
        limit=400,
    )
    return val


def rotation(rng, dim):
    q, _ = np.linalg.qr(rng.normal(size=(dim, dim)))
    return q


def fd_grad(f, x, eps=1e-5):
    """Fourth-order central differences of a scalar function of an array."""
    g = np.zeros_like(x)
    for idx in np.ndindex(x.shape):

        def ev(h, idx=idx):
            y = x.copy()
            y[idx] += h
            return f(y)

        g[idx] = (8 * (ev(eps) - ev(-eps)) - (ev(2 * eps) - ev(-2 * eps))) / (12 * eps)
    return g


def rel(a, b):
    return np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(b))


# ------------------------------------------------------------------------------------------
# configurations
# ------------------------------------------------------------------------------------------


def point_configs(dim, rng):
    """(name, a, b, p) with a link of length 1.3 in a random frame."""
    base = [
        ("far", [0.0, 0.0], [1.3, 0.0], [40.0, 25.0]),
        ("very_far", [0.0, 0.0], [1.3, 0.0], [3e3, -2e3]),
        ("near_mid", [0.0, 0.0], [1.3, 0.0], [0.6, 1e-6]),
        ("near_end_beside", [0.0, 0.0], [1.3, 0.0], [1e-7, 3e-5]),
        ("on_extension", [0.0, 0.0], [1.3, 0.0], [1.3 + 1e-6, 0.0]),
        ("beside", [0.0, 0.0], [1.3, 0.0], [0.2, 0.4]),
        ("beyond_end", [0.0, 0.0], [1.3, 0.0], [-0.7, 0.3]),
    ]
    out = []
    for name, a, b, p in base:
        pts = np.zeros((3, dim))
        pts[:, :2] = [a, b, p]
        if dim == 3 and name == "beside":
            pts[2, 2] = 0.25
        rot = rotation(rng, dim)
        shift = rng.normal(size=dim)
        a, b, p = pts @ rot.T + shift
        out.append((name, a, b, p))
    return out


def segment_configs(dim, rng):
    """(name, a, b, c, d) covering the regimes of the closed form."""
    th = 1e-6
    base = {
        "generic": ([0, 0, 0], [1.0, 0.2, 0.1], [0.3, 0.9, -0.4], [1.5, 1.4, 0.6]),
        "far": ([0, 0, 0], [1.0, 0, 0], [30.0, 20.0, 5.0], [30.5, 21.0, 5.5]),
        "very_far": ([0, 0, 0], [1.0, 0, 0], [900.0, 400.0, 0.0], [901.0, 400.3, 0.7]),
        "near": ([0, 0, 0], [1.0, 0, 0], [0.5, 1e-4, 0.0], [0.7, 1.0, 0.0]),
        "perpendicular": ([0, 0, 0], [1.0, 0, 0], [0.4, 0.3, -0.5], [0.4, 1.3, 0.8]),
        "coplanar": ([0, 0, 0], [1.0, 0, 0], [0.2, 0.5, 0.0], [1.4, 1.1, 0.0]),
        "parallel": ([0, 0, 0], [1.0, 0, 0], [0.3, 0.2, 0.1], [1.6, 0.2, 0.1]),
        "antiparallel_close": ([0, 0, 0], [1.0, 0, 0], [1.2, 0.01, 0.0], [0.1, 0.01, 0.0]),
        "near_parallel": (
            [0, 0, 0],
            [1.0, 0, 0],
            [0.3, 0.05, 0.02],
            [0.3 + 0.8 * np.cos(th), 0.05 + 0.8 * np.sin(th), 0.02 + 0.3 * th],
        ),
        "near_parallel_1e-4": ([0, 0, 0], [1.0, 0, 0], [0.3, 0.05, 0.0], [1.1, 0.05008, 0.0]),
        "collinear": ([0, 0, 0], [1.0, 0, 0], [1.5, 0.0, 0.0], [2.5, 0.0, 0.0]),
        "collinear_touching": ([0, 0, 0], [1.0, 0, 0], [1.0, 0.0, 0.0], [1.7, 0.0, 0.0]),
        "touching_T": ([0, 0, 0], [1.0, 0, 0], [0.4, 0.0, 0.0], [0.4, 0.8, 0.0]),
        "touching_L": ([0, 0, 0], [1.0, 0, 0], [1.0, 0.0, 0.0], [1.5, 0.6, 0.0]),
        "crossing": ([0, 0, 0], [1.0, 0, 0], [0.3, -0.4, 0.0], [0.6, 0.7, 0.0]),
        "crossing_skew": ([0, 0, 0], [1.0, 0, 0], [0.3, -0.4, 1e-3], [0.6, 0.7, 1e-3]),
    }
    out = []
    for name, pts in base.items():
        pts = np.asarray(pts, dtype=float)
        if dim == 2:
            if name in ("crossing_skew",):
                continue
            pts = pts[:, :2]
        rot = rotation(rng, dim)
        out.append((name, *(pts @ rot.T + rng.normal(size=dim))))
    return out


def _pp(name, dim):
    return [pytest.param(dim, i, id=f"{dim}d-{name}") for i, name in enumerate(name)]


# ------------------------------------------------------------------------------------------
# closed forms against quadrature
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dim", [2, 3])
def test_point_segment_matches_quadrature(dim):
    rng = np.random.default_rng(10 + dim)
    for name, a, b, p in point_configs(dim, rng):
        got = cm.point_segment_pair_energies(a[None], b[None], [2.0], p[None], [0.7], k=1.5)
        ln = np.linalg.norm(b - a)
        ref = 1.5 * 0.7 * (2.0 / ln) * quad_point_segment(a, b, p)
        assert got.shape == (1, 1)
        assert abs(got[0, 0] - ref) <= RTOL_QUAD * ref, name


@pytest.mark.parametrize("dim", [2, 3])
def test_segment_segment_matches_quadrature(dim):
    rng = np.random.default_rng(20 + dim)
    for name, a, b, c, d in segment_configs(dim, rng):
        got = cm.segment_segment_pair_energies(a[None], b[None], [1.2], c[None], d[None], [0.8])
        l1 = np.linalg.norm(b - a)
        l2 = np.linalg.norm(d - c)
        ref = 1.2 * 0.8 / (l1 * l2) * quad_segment_segment(a, b, c, d)
        assert abs(got[0, 0] - ref) <= RTOL_QUAD * ref, (name, got[0, 0], ref)


def test_segment_segment_matches_dblquad():
    a, b = np.array([0.1, -0.2, 0.3]), np.array([1.0, 0.5, -0.2])
    c, d = np.array([0.5, 1.0, 1.0]), np.array([-0.4, 0.8, 2.0])

    def f(t, s):
        return 1.0 / np.linalg.norm(a + s * (b - a) - c - t * (d - c))

    ref, _ = integrate.dblquad(f, 0.0, 1.0, 0.0, 1.0, epsabs=0.0, epsrel=1e-12)
    got = cm.segment_segment_pair_energies(a[None], b[None], [1.0], c[None], d[None], [1.0])
    assert got[0, 0] == pytest.approx(ref, rel=RTOL_QUAD)


def _mp_pair_gradient(a, b, c, d, dps=20):
    """dh/dA, dh/dB of h = ∫∫ du dv / r (unit parameters) by mpmath Gauss-Legendre quadrature."""
    mpmath = pytest.importorskip("mpmath")
    mpmath.mp.dps = dps
    a, b, c, d = ([mpmath.mpf(float(x)) for x in v] for v in (a, b, c, d))

    def comp(k, weight):
        def f(u, v):
            w = [a[i] + u * (b[i] - a[i]) - c[i] - v * (d[i] - c[i]) for i in range(len(a))]
            return -weight(u) * w[k] / mpmath.fsum(x * x for x in w) ** 1.5

        return float(mpmath.quad(f, [0, 1], [0, 1], method="gauss-legendre"))

    ks = range(len(a))
    return np.array([comp(k, lambda u: 1 - u) for k in ks] + [comp(k, lambda u: u) for k in ks])


@pytest.mark.parametrize("dim", [2, 3])
def test_far_nearly_parallel_gradients_match_mpmath(dim):
    """Short links far from a nearly parallel obstacle: per-pair gradient norms to 1e-9.

    The general form lost ~3.5 eps (R/L1)² (L1/min(L1, L2)) / sin²θ here (8e-5 at sin θ = 1.4e-3,
    just above the extended-precision crossover, R = 600 L1); such pairs are now integrated over
    the link (_ss_far), in the public and in both chain kernels.
    """
    rng = np.random.default_rng(5 + dim)
    starts, ends, cs, ds = [], [], [], []
    for sin in (5e-4, 1.4e-3, 5e-3):
        e1 = rng.normal(size=dim)
        e1 /= np.linalg.norm(e1)
        p = rng.normal(size=dim)
        p -= (p @ e1) * e1
        p /= np.linalg.norm(p)
        e2 = np.sqrt(1.0 - sin * sin) * e1 + sin * p
        u = rng.normal(size=dim)
        a = rng.normal(size=dim)
        c = a + 6.0 * u / np.linalg.norm(u)
        starts.append(a)
        ends.append(a + 0.01 * e1)
        cs.append(c)
        ds.append(c + e2)
    for a, b, c, d in zip(starts, ends, cs, ds, strict=True):
        ref = _mp_pair_gradient(a, b, c, d)
        pub = cm.segment_segment_energy(a[None], b[None], [1.0], c[None], d[None], [1.0])
        _, chain = cm.ss_nodes(
            np.ascontiguousarray(np.array([a, b]).T), slice(0, 1), slice(1, 2), c[None], d[None],
            np.ones(1), np.ones(1), 1.0, True,
        )  # fmt: skip
        for got in (np.r_[pub.grad_start[0], pub.grad_end[0]], chain.ravel()):
            err = np.linalg.norm(got - ref) / np.linalg.norm(ref)
            assert err <= RTOL_QUAD, err


def test_many_pairs_match_single_pairs():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(5, 3))
    b = a + rng.normal(size=(5, 3))
    c = rng.normal(size=(4, 3)) + 2.0
    d = c + rng.normal(size=(4, 3))
    c[1], d[1] = a[2] + [0, 0.1, 0.2], b[2] + [0, 0.1, 0.2]  # one exactly parallel pair
    q1 = rng.uniform(0.5, 2.0, 5)
    q2 = rng.uniform(0.5, 2.0, 4)
    full = cm.segment_segment_pair_energies(a, b, q1, c, d, q2)
    for i in range(5):
        for j in range(4):
            one = cm.segment_segment_pair_energies(
                a[i : i + 1], b[i : i + 1], q1[i : i + 1], c[j : j + 1], d[j : j + 1], q2[j : j + 1]
            )
            assert full[i, j] == pytest.approx(one[0, 0], rel=1e-14)
    total = cm.segment_segment_energy(a, b, q1, c, d, q2, gradient=False)
    assert total.value == pytest.approx(full.sum(), rel=1e-13)
    assert total.grad_start is None
    p = rng.normal(size=(6, 3)) + 3.0
    qp = rng.uniform(0.5, 2.0, 6)
    pe = cm.point_segment_pair_energies(a, b, q1, p, qp)
    assert pe.shape == (5, 6)
    assert cm.point_segment_energy(a, b, q1, p, qp).value == pytest.approx(pe.sum(), rel=1e-13)


# ------------------------------------------------------------------------------------------
# the paper's eqs. 13-15
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("a_", "b_", "c_"), [(-0.4, 0.9, 0.3), (0.2, 1.5, 0.05), (-2.0, -0.5, 1.7)]
)
def test_point_charge_force_and_couple_match_eqs_13_to_15(a_, b_, c_):
    """In the link frame (origin O at the foot of P, x along the link, P = (0, c)):

    F_x = kQq/L (1/ra - 1/rb)                (eq. 13)
    F_y = kQq/(L c) (a/ra - b/rb)            (eq. 14 with the missing 1/c restored)
    M_O = kQq/L (c/ra - c/rb)                (eq. 15, clockwise-positive couple about O)
    """
    k, big_q, q = 1.3, 2.0, 0.6
    ln = b_ - a_
    ra, rb = np.hypot(a_, c_), np.hypot(b_, c_)
    fx = k * big_q * q / ln * (1 / ra - 1 / rb)
    fy = k * big_q * q / (ln * c_) * (a_ / ra - b_ / rb)
    m_cw = k * big_q * q / ln * (c_ / ra - c_ / rb)
    rng = np.random.default_rng(0)
    rot = rotation(rng, 2)
    if np.linalg.det(rot) < 0:
        rot[:, 1] *= -1
    o = rng.normal(size=2)
    a = o + rot @ [a_, 0.0]
    b = o + rot @ [b_, 0.0]
    p = o + rot @ [0.0, c_]
    res = cm.point_segment_energy(a[None], b[None], [big_q], p[None], [q], k)
    ga, gb = res.grad_start[0], res.grad_end[0]
    force = rot.T @ -(ga + gb)  # force on the link, in the link frame
    ra_, rb_ = rot.T @ (a - o), rot.T @ (b - o)
    ga_l, gb_l = rot.T @ ga, rot.T @ gb
    m_ccw = -(ra_[0] * ga_l[1] - ra_[1] * ga_l[0]) - (rb_[0] * gb_l[1] - rb_[1] * gb_l[0])
    assert force[0] == pytest.approx(fx, rel=1e-12)
    assert force[1] == pytest.approx(fy, rel=1e-12)
    assert -m_ccw == pytest.approx(m_cw, rel=1e-12)
    if abs(c_ - 1.0) > 0.1:  # the printed eq. 14 (no 1/c) is not the force
        assert force[1] != pytest.approx(fy * c_, rel=1e-3)


# ------------------------------------------------------------------------------------------
# gradients against finite differences
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dim", [2, 3])
def test_point_segment_gradient_matches_fd(dim):
    rng = np.random.default_rng(30 + dim)
    a = rng.normal(size=(3, dim))
    b = a + rng.normal(size=(3, dim))
    p = rng.normal(size=(4, dim)) * 2.0
    p[0] = 0.3 * a[0] + 0.7 * b[0] + 1e-2 * rng.normal(size=dim)  # close to a link
    q1, q2 = rng.uniform(0.5, 2.0, 3), rng.uniform(-1.0, 2.0, 4)
    res = cm.point_segment_energy(a, b, q1, p, q2, 0.9)

    def energy(x, y):
        return cm.point_segment_energy(x, y, q1, p, q2, 0.9, gradient=False).value

    assert rel(res.grad_start, fd_grad(lambda x: energy(x, b), a, 1e-5)) < RTOL_FD
    assert rel(res.grad_end, fd_grad(lambda y: energy(a, y), b, 1e-5)) < RTOL_FD


@pytest.mark.parametrize("dim", [2, 3])
def test_segment_segment_gradient_matches_fd(dim):
    rng = np.random.default_rng(40 + dim)
    cases = [
        (n, a, b, c, d)
        for n, a, b, c, d in segment_configs(dim, rng)
        # touching: infinite force; coplanar crossing in 3D: a kink (-2π λ1 λ2 |d| / sin θ)
        if "touching" not in n and n != "very_far" and not (dim == 3 and n == "crossing")
    ]
    for name, a, b, c, d in cases:
        a, b = a[None], b[None]
        other = (c[None], d[None])

        def energy(x, y, other=other):
            return cm.segment_segment_energy(x, y, [1.1], *other, [0.9], gradient=False).value

        res = cm.segment_segment_energy(a, b, [1.1], *other, [0.9])
        eps = 1e-6 if name in ("near",) else 1e-4
        ga = fd_grad(lambda x, b=b: energy(x, b), a, eps)
        gb = fd_grad(lambda y, a=a: energy(a, y), b, eps)
        assert rel(res.grad_start, ga) < RTOL_FD, name
        assert rel(res.grad_end, gb) < RTOL_FD, name


def test_segment_gradient_many_pairs_matches_fd():
    rng = np.random.default_rng(7)
    a = rng.normal(size=(3, 3))
    b = a + rng.normal(size=(3, 3))
    c = rng.normal(size=(3, 3)) + 1.5
    d = c + rng.normal(size=(3, 3))
    c[0], d[0] = a[1] + [0.1, 0.2, 0.0], b[1] + [0.1, 0.2, 1e-9]  # near-parallel pair
    q1, q2 = rng.uniform(0.5, 2.0, 3), rng.uniform(0.5, 2.0, 3)
    res = cm.segment_segment_energy(a, b, q1, c, d, q2, 2.0)

    def energy(x, y):
        return cm.segment_segment_energy(x, y, q1, c, d, q2, 2.0, gradient=False).value

    assert rel(res.grad_start, fd_grad(lambda x: energy(x, b), a, 1e-4)) < RTOL_FD
    assert rel(res.grad_end, fd_grad(lambda y: energy(a, y), b, 1e-4)) < RTOL_FD


# ------------------------------------------------------------------------------------------
# physical sanity
# ------------------------------------------------------------------------------------------


def test_energy_falls_with_distance_and_is_linear_in_charges():
    a, b = np.array([[0.0, 0.0, 0.0]]), np.array([[1.0, 0.0, 0.0]])
    c0, d0 = np.array([0.2, 0.3, 0.1]), np.array([0.9, 1.0, -0.4])
    direction = np.array([0.3, 0.8, 0.2])
    seg = [
        cm.segment_segment_pair_energies(
            a, b, [1.0], (c0 + t * direction)[None], (d0 + t * direction)[None], [1.0]
        )[0, 0]
        for t in np.linspace(0.0, 20.0, 30)
    ]
    pt = [
        cm.point_segment_pair_energies(a, b, [1.0], (c0 + t * direction)[None], [1.0])[0, 0]
        for t in np.linspace(0.0, 20.0, 30)
    ]
    assert np.all(np.diff(seg) < 0)
    assert np.all(np.diff(pt) < 0)
    e1 = cm.segment_segment_pair_energies(a, b, [1.0], c0[None], d0[None], [1.0])
    e2 = cm.segment_segment_pair_energies(a, b, [3.0], c0[None], d0[None], [-0.5], k=2.0)
    assert e2[0, 0] == pytest.approx(-3.0 * e1[0, 0], rel=1e-14)
    p1 = cm.point_segment_energy(a, b, [1.0], c0[None], [1.0])
    p2 = cm.point_segment_energy(a, b, [2.0], c0[None], [-3.0])
    assert p2.value == pytest.approx(-6.0 * p1.value, rel=1e-14)
    np.testing.assert_allclose(p2.grad_end, -6.0 * p1.grad_end, rtol=1e-13)


@pytest.mark.parametrize("dim", [2, 3])
def test_symmetry_and_rigid_invariance(dim):
    rng = np.random.default_rng(50 + dim)
    for _, a, b, c, d in segment_configs(dim, rng):
        e_ab = cm.segment_segment_pair_energies(a[None], b[None], [1.0], c[None], d[None], [1.0])
        e_cd = cm.segment_segment_pair_energies(c[None], d[None], [1.0], a[None], b[None], [1.0])
        e_rev = cm.segment_segment_pair_energies(b[None], a[None], [1.0], d[None], c[None], [1.0])
        assert e_cd[0, 0] == pytest.approx(e_ab[0, 0], rel=1e-10)
        assert e_rev[0, 0] == pytest.approx(e_ab[0, 0], rel=1e-10)
        rot, t = rotation(rng, dim), rng.normal(size=dim) * 3
        moved = [(x @ rot.T + t)[None] for x in (a, b, c, d)]
        e_mv = cm.segment_segment_pair_energies(
            moved[0], moved[1], [1.0], moved[2], moved[3], [1.0]
        )
        assert e_mv[0, 0] == pytest.approx(e_ab[0, 0], rel=1e-9)
        p = 0.5 * (a + b) + rng.normal(size=dim)
        ep = cm.point_segment_energy(a[None], b[None], [1.0], p[None], [1.0])
        epm = cm.point_segment_energy(moved[0], moved[1], [1.0], (p @ rot.T + t)[None], [1.0])
        assert epm.value == pytest.approx(ep.value, rel=1e-12)
        np.testing.assert_allclose(
            epm.grad_start, ep.grad_start @ rot.T, atol=1e-12 * abs(ep.value)
        )


def test_crossing_lines_have_finite_energy_and_force():
    """Long crossing line charges: the normal force tends to 2π k λ1 λ2 / sin(angle)."""
    half, angle, gap = 200.0, 0.7, 0.01
    a, b = np.array([[-half, 0, 0]]), np.array([[half, 0, 0]])
    u = np.array([np.cos(angle), np.sin(angle), 0.0])
    c, d = (-half * u + [0, 0, gap])[None], (half * u + [0, 0, gap])[None]
    lam1, lam2, k = 0.5, 2.0, 1.0
    res = cm.segment_segment_energy(a, b, [lam1 * 2 * half], c, d, [lam2 * 2 * half], k)
    force_z = -(res.grad_start + res.grad_end)[0, 2]
    assert np.isfinite(res.value)
    assert force_z == pytest.approx(-2 * np.pi * k * lam1 * lam2 / np.sin(angle), rel=1e-3)
    flat = cm.segment_segment_energy(a, b, [1.0], c * [1, 1, 0], d * [1, 1, 0], [1.0])
    assert np.isfinite(flat.value)
    assert np.all(np.isfinite(flat.grad_start))


# ------------------------------------------------------------------------------------------
# distances
# ------------------------------------------------------------------------------------------


def _dist_oracle(a, b, c, d):
    best = np.inf
    for x0 in [(0.5, 0.5), (0.0, 0.0), (1.0, 1.0), (0.0, 1.0), (1.0, 0.0)]:
        r = optimize.minimize(
            lambda x: np.sum((a + x[0] * (b - a) - c - x[1] * (d - c)) ** 2),
            x0,
            bounds=[(0, 1), (0, 1)],
            method="L-BFGS-B",
            options={"ftol": 1e-15, "gtol": 1e-12},
        )
        best = min(best, np.sqrt(r.fun))
    s = np.linspace(0, 1, 401)
    pa = a + s[:, None] * (b - a)
    pc = c + s[:, None] * (d - c)
    dense = np.sqrt(((pa[:, None] - pc[None]) ** 2).sum(-1)).min()
    return min(best, dense)


@pytest.mark.parametrize("dim", [2, 3])
def test_segment_distances_match_optimizer(dim):
    rng = np.random.default_rng(60 + dim)
    configs = segment_configs(dim, rng)
    a = np.array([x[1] for x in configs])
    b = np.array([x[2] for x in configs])
    c = np.array([x[3] for x in configs])
    d = np.array([x[4] for x in configs])
    res = cm.segment_segment_distances(a, b, c, d)
    assert res.distance.shape == (len(a), len(c))
    for i in range(len(a)):
        for j in range(len(c)):
            ref = _dist_oracle(a[i], b[i], c[j], d[j])
            assert res.distance[i, j] <= ref + 1e-9
            assert res.distance[i, j] >= ref - 1e-7
            gap = res.closest_on_segment[i, j] - res.closest_on_obstacle[i, j]
            assert np.linalg.norm(gap) == pytest.approx(res.distance[i, j], abs=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_distance_gradients_match_fd(dim):
    rng = np.random.default_rng(70 + dim)
    a = rng.normal(size=(3, dim))
    b = a + rng.normal(size=(3, dim))
    c = rng.normal(size=(2, dim)) + 2.0
    d = c + rng.normal(size=(2, dim))
    p = rng.normal(size=(2, dim)) + 2.0
    for fn, args in ((cm.segment_segment_distances, (c, d)), (cm.point_segment_distances, (p,))):
        res = fn(a, b, *args)
        for i in range(3):
            for j in range(res.distance.shape[1]):

                def dist(x, y, j=j, fn=fn, args=args):
                    return fn(x[None], y[None], *(z[j : j + 1] for z in args)).distance[0, 0]

                ga = fd_grad(lambda x, i=i: dist(x, b[i]), a[i], 1e-6)
                gb = fd_grad(lambda y, i=i: dist(a[i], y), b[i], 1e-6)
                np.testing.assert_allclose(res.grad_start[i, j], ga, atol=1e-7)
                np.testing.assert_allclose(res.grad_end[i, j], gb, atol=1e-7)


def test_point_distances_match_dense_sampling():
    rng = np.random.default_rng(80)
    a = rng.normal(size=(4, 3))
    b = a + rng.normal(size=(4, 3))
    p = rng.normal(size=(5, 3))
    res = cm.point_segment_distances(a, b, p)
    s = np.linspace(0, 1, 20001)
    for i in range(4):
        line = a[i] + s[:, None] * (b[i] - a[i])
        ref = np.sqrt(((line[:, None] - p[None]) ** 2).sum(-1)).min(0)
        np.testing.assert_allclose(res.distance[i], ref, atol=1e-7)
        assert np.all(res.distance[i] <= ref + 1e-12)
    np.testing.assert_array_equal(res.closest_on_obstacle[2], p)


def test_degenerate_distances():
    a = np.array([[0.0, 0.0]])
    res = cm.segment_segment_distances(a, a, np.array([[1.0, -1.0]]), np.array([[1.0, 1.0]]))
    assert res.distance[0, 0] == pytest.approx(1.0)
    res = cm.segment_segment_distances(
        np.array([[0.0, 0.0]]),
        np.array([[2.0, 0.0]]),
        np.array([[1.0, 0.0]]),
        np.array([[3.0, 0.0]]),
    )
    assert res.distance[0, 0] == 0.0
    assert np.all(res.grad_start == 0.0)


# ------------------------------------------------------------------------------------------
# errors
# ------------------------------------------------------------------------------------------


def test_point_on_link_raises_contact_error():
    a, b = np.array([[0.0, 0.0, 0.0]]), np.array([[1.0, 1.0, 0.0]])
    for p in ([0.3, 0.3, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 0.0]):
        with pytest.raises(ContactError):
            cm.point_segment_energy(a, b, [1.0], np.array([p]), [1.0])
        with pytest.raises(ContactError):
            cm.point_segment_pair_energies(a, b, [1.0], np.array([p]), [1.0])
    near = cm.point_segment_energy(a, b, [1.0], np.array([[0.3, 0.3, 1e-9]]), [1.0])
    assert np.isfinite(near.value)
    assert np.all(np.isfinite(near.grad_start))


def test_segment_contacts():
    a, b = np.array([[0.0, 0.0]]), np.array([[1.0, 0.0]])
    with pytest.raises(ContactError):  # collinear overlap: infinite energy
        cm.segment_segment_pair_energies(
            a, b, [1.0], np.array([[0.5, 0.0]]), np.array([[2.0, 0.0]]), [1.0]
        )
    c, d = np.array([[0.4, 0.0]]), np.array([[0.4, 0.8]])  # T contact: finite energy
    assert np.isfinite(cm.segment_segment_pair_energies(a, b, [1.0], c, d, [1.0])[0, 0])
    with pytest.raises(ContactError):  # ... but infinite force
        cm.segment_segment_energy(a, b, [1.0], c, d, [1.0])


@pytest.mark.parametrize("fn", [cm.point_segment_energy, cm.point_segment_pair_energies])
def test_bad_point_inputs(fn):
    a, b = np.zeros((2, 3)), np.ones((2, 3))
    b[1] = 2.0
    p = np.full((1, 3), 5.0)
    bad = a.copy()
    bad[0, 1] = np.nan
    with pytest.raises(NonFiniteError):
        fn(bad, b, [1.0, 1.0], p, [1.0])
    with pytest.raises(NonFiniteError):
        fn(a, b, [1.0, 1.0], p, [np.inf])
    with pytest.raises(ShapeError):
        fn(a, b, [1.0], p, [1.0])
    with pytest.raises(ShapeError):
        fn(a, b, [1.0, 1.0], p[:, :2], [1.0])
    with pytest.raises(ParameterError):
        fn(a, a, [1.0, 1.0], p, [1.0])


def test_bad_segment_inputs():
    a, b = np.zeros((1, 2)), np.ones((1, 2))
    c, d = np.full((1, 2), 3.0), np.full((1, 2), 4.0)
    with pytest.raises(NonFiniteError):
        cm.segment_segment_energy(a, b, [1.0], c, d * np.nan, [1.0])
    with pytest.raises(NonFiniteError):
        cm.segment_segment_distances(a, b, c, d * np.nan)
    with pytest.raises(ShapeError):
        cm.segment_segment_energy(a, b, [1.0], c, np.ones((2, 2)), [1.0])
    with pytest.raises(ShapeError):
        cm.point_segment_distances(a, b, np.ones((3,)))
    with pytest.raises(ParameterError):
        cm.segment_segment_energy(a, b, [1.0], c, c, [1.0])


def test_empty_inputs():
    a, b = np.zeros((0, 3)), np.zeros((0, 3))
    res = cm.segment_segment_energy(a, b, [], np.zeros((2, 3)), np.ones((2, 3)), [1.0, 1.0])
    assert res.value == 0.0
    assert res.grad_start.shape == (0, 3)
    res = cm.point_segment_energy(np.zeros((1, 2)), np.ones((1, 2)), [1.0], np.zeros((0, 2)), [])
    assert res.value == 0.0
    assert res.grad_end.shape == (1, 2)


# ------------------------------------------------------------------------------------------
# lean hot path: chain kernel shared by the links' common end points, and the field cache
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dim", [2, 3])
def test_chain_kernel_matches_public_kernels(dim):
    rng = np.random.default_rng(7 + dim)
    nodes = np.cumsum(rng.normal(size=(13, dim)), axis=0)
    pts = rng.uniform(-4.0, 4.0, size=(6, dim))
    qs, qp = rng.uniform(0.5, 2.0, 12), rng.uniform(0.5, 2.0, 6)
    ref = cm.point_segment_energy(nodes[:-1], nodes[1:], qs, pts, qp, 1.7)
    pair = cm.point_segment_pair_energies(nodes[:-1], nodes[1:], qs, pts, qp, 1.7)
    value, grad = cm.ps_nodes(
        np.ascontiguousarray(nodes.T), slice(0, 12), slice(1, 13), pts, qp, qs, 1.7, True
    )
    assert value == pytest.approx(ref.value, rel=1e-13)
    assert value == pytest.approx(pair.sum(), rel=1e-13)
    expect = np.zeros_like(nodes)
    expect[:-1] += ref.grad_start
    expect[1:] += ref.grad_end
    np.testing.assert_allclose(grad, expect, rtol=0, atol=1e-12 * np.abs(expect).max())


def test_chain_kernel_keeps_safety_checks():
    nodes = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [2.0, 1.0]])
    with pytest.raises(ParameterError):
        cm.ps_nodes(
            np.ascontiguousarray(nodes.T), slice(0, 3), slice(1, 4),
            np.array([[5.0, 5.0]]), np.ones(1), np.ones(3), 1.0, True,
        )  # fmt: skip
    nodes = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 1.0]])
    with pytest.raises(ContactError):
        cm.ps_nodes(
            np.ascontiguousarray(nodes.T), slice(0, 2), slice(1, 3),
            np.array([[0.5, 0.0]]), np.ones(1), np.ones(2), 1.0, False,
        )  # fmt: skip


def test_field_cache_follows_state_and_obstacles():
    from hrqp import Arm
    from hrqp.electric import ElectricPotential
    from hrqp.obstacles import LineCharge, PointCharge

    arm = Arm.planar(5, 0.4)
    ob = PointCharge([1.0, 1.0], 2.0)
    wall = LineCharge([-1.0, 1.5], [1.0, 1.6])
    field = ElectricPotential(arm, [ob, wall])
    q = np.full(5, 0.2)
    state = arm.kinematics(q)
    v0, g0 = field.value_and_gradient(state)
    assert field.value(state) == v0
    np.testing.assert_array_equal(field.gradient(state), g0)
    starts, ends = state.points[:-1], state.points[1:]
    expect = min(
        cm.point_segment_distances(starts, ends, [[1.0, 1.0]]).distance.min(),
        cm.segment_segment_distances(starts, ends, [[-1.0, 1.5]], [[1.0, 1.6]]).distance.min(),
    )
    assert field.singular_distance(state) == pytest.approx(expect, rel=1e-12)
    ob.position = [1.0, 0.8]  # moved in place: the cached result must not be reused
    fresh = ElectricPotential(
        arm, [PointCharge([1.0, 0.8], 2.0), LineCharge([-1.0, 1.5], [1.0, 1.6])]
    )
    assert field.value(state) == pytest.approx(fresh.value(state), rel=1e-14)
    np.testing.assert_allclose(field.gradient(state), fresh.gradient(state), rtol=1e-13)
    assert field.singular_distance(state) == pytest.approx(
        fresh.singular_distance(state), rel=1e-14
    )
    q2 = q + 0.1
    np.testing.assert_allclose(
        field.gradient(arm.kinematics(q2)), fresh.gradient(arm.kinematics(q2)), rtol=1e-13
    )


def _chain_scene(dim, n, m, seed):
    """A random chain with an almost parallel (sin ≈ 1e-9) and an exactly parallel obstacle."""
    rng = np.random.default_rng(seed)
    steps = rng.normal(size=(n, dim))
    steps /= np.linalg.norm(steps, axis=1, keepdims=True) * n / 10.0
    nodes = np.vstack([np.zeros(dim), np.cumsum(steps, axis=0)])
    c = rng.uniform(-3.0, 3.0, size=(m, dim)) + 2.0
    d = c + rng.normal(size=(m, dim))
    off = 0.1 * np.r_[0.3, 1.0, np.zeros(dim - 2)]
    c[0], d[0] = nodes[1] + off, nodes[2] + off + 1e-9
    c[1], d[1] = nodes[2] + 0.2, nodes[3] + 0.2
    return nodes, c, d, rng.uniform(0.5, 2.0, n), rng.uniform(0.5, 2.0, m)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("gradient", [True, False])
def test_segment_chain_kernel_matches_public_kernel(dim, gradient):
    nodes, c, d, q1, q2 = _chain_scene(dim, 40, 7, 11 + dim)
    ref = cm.segment_segment_energy(nodes[:-1], nodes[1:], q1, c, d, q2, 1.7, gradient=gradient)
    pair = cm.segment_segment_pair_energies(nodes[:-1], nodes[1:], q1, c, d, q2, 1.7)
    n = nodes.shape[0]
    xt = np.ascontiguousarray(nodes.T)
    value, grad = cm.ss_nodes(xt, slice(0, n - 1), slice(1, n), c, d, q1, q2, 1.7, gradient)
    assert value == pytest.approx(ref.value, rel=1e-13)
    assert value == pytest.approx(pair.sum(), rel=1e-13)
    if not gradient:
        assert grad is None
        return
    expect = np.zeros_like(nodes)
    expect[:-1] += ref.grad_start
    expect[1:] += ref.grad_end
    np.testing.assert_allclose(grad, expect, rtol=0, atol=1e-11 * np.abs(expect).max())
    # independent links: nodes 0:S are the starts, S:2S the ends
    a, b = nodes[:-1], nodes[1:]
    value, grad = cm.ss_nodes(
        np.ascontiguousarray(np.vstack([a, b]).T), slice(0, n - 1), slice(n - 1, 2 * n - 2),
        c, d, q1, q2, 1.7, True,
    )  # fmt: skip
    assert value == pytest.approx(ref.value, rel=1e-13)
    scale = np.abs(ref.grad_start).max()
    np.testing.assert_allclose(grad[: n - 1], ref.grad_start, rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(grad[n - 1 :], ref.grad_end, rtol=0, atol=1e-11 * scale)


def test_segment_chain_kernel_keeps_safety_checks():
    nodes = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [2.0, 1.0]])
    c, d = np.array([[5.0, 5.0]]), np.array([[6.0, 5.0]])
    with pytest.raises(ParameterError):  # zero-length link
        cm.ss_nodes(
            np.ascontiguousarray(nodes.T), slice(0, 3), slice(1, 4), c, d, np.ones(1), np.ones(3),
            1.0, True,
        )  # fmt: skip
    nodes = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 1.0]])
    xt = np.ascontiguousarray(nodes.T)
    with pytest.raises(ParameterError):  # zero-length obstacle
        cm.ss_nodes(xt, slice(0, 2), slice(1, 3), c, c, np.ones(2), np.ones(1), 1.0, True)
    c, d = np.array([[0.4, 0.0]]), np.array([[0.4, 0.8]])  # T contact: finite energy ...
    value, _ = cm.ss_nodes(xt, slice(0, 2), slice(1, 3), c, d, np.ones(2), np.ones(1), 1.0, False)
    ref = cm.segment_segment_pair_energies(nodes[:-1], nodes[1:], np.ones(2), c, d, [1.0])
    assert value == pytest.approx(ref.sum(), rel=1e-13)
    with pytest.raises(ContactError):  # ... but infinite force
        cm.ss_nodes(xt, slice(0, 2), slice(1, 3), c, d, np.ones(2), np.ones(1), 1.0, True)
    c, d = np.array([[1.0, 0.0]]), np.array([[1.5, 3.0]])  # an obstacle end on a chain point
    with pytest.raises(ContactError):
        cm.ss_nodes(xt, slice(0, 2), slice(1, 3), c, d, np.ones(2), np.ones(1), 1.0, True)
    c, d = np.array([[0.5, 0.0]]), np.array([[3.0, 0.0]])  # collinear overlap: infinite energy
    with pytest.raises(ContactError):
        cm.ss_nodes(xt, slice(0, 2), slice(1, 3), c, d, np.ones(2), np.ones(1), 1.0, False)


@pytest.mark.parametrize("n", [3, 20, 100])  # the reference's suffix matrix (n <= 64) and sum
def test_compiled_rigid_planar_kernel_equals_the_reference(n, rng):
    for trial in range(6):
        length = rng.uniform(0.1, 0.6, n)
        heading = np.cumsum(rng.normal(scale=0.4, size=n))
        z = np.concatenate([[0j], np.cumsum(length * np.exp(1j * heading))])
        axes = 1j * np.ones(n, dtype=np.complex128)
        m = int(rng.integers(1, 9))
        p = z[rng.integers(0, n, m)] + rng.normal(size=m) * 0.3 + 1j * rng.normal(size=m) * 0.3
        if trial == 0:  # one point very close to a link (far from contact tolerance)
            p[0] = 0.5 * (z[1] + z[2]) + 1e-6j * (z[2] - z[1])
        charges = rng.uniform(0.2, 2.0, m)
        chain = cm.RigidChain.build(length, rng.uniform(0.5, 1.5, n), 0.7, charges)
        coefficients = cm.planar_point_coefficients(p, charges)
        got = cm.ps_rigid_planar(z, axes, p, chain, True)
        want = cm.point_segment.ps_rigid_planar_reference(z, axes, p, chain, coefficients, True)
        assert got[0] == pytest.approx(want[0], rel=1e-13)
        np.testing.assert_allclose(got[1], want[1], rtol=1e-11, atol=1e-11 * np.abs(want[1]).max())
        value_only = cm.ps_rigid_planar(z, axes, p, chain, False)
        assert value_only[1] is None
        assert value_only[0] == got[0]
        gradient_only = cm.ps_rigid_planar(z, axes, p, chain, True, energy=False)
        assert np.isnan(gradient_only[0])
        np.testing.assert_array_equal(gradient_only[1], got[1])
    p = np.array([0.5 * (z[1] + z[2])])  # exactly on a link: both say "maybe contact"
    chain = cm.RigidChain.build(length, np.ones(n), 1.0, np.ones(1))
    coefficients = cm.planar_point_coefficients(p, np.ones(1))
    assert cm.ps_rigid_planar(z, axes, p, chain, True) is None
    assert cm.point_segment.ps_rigid_planar_reference(z, axes, p, chain, coefficients, True) is None


@pytest.mark.parametrize("n", [3, 20, 100])
def test_compiled_rigid_spatial_kernel_equals_the_reference(n, rng):
    from hrqp import Arm

    arm = Arm.snake(n, 0.3)
    for trial in range(5):
        state = arm.kinematics(rng.normal(scale=0.3, size=arm.nv))
        xt = np.ascontiguousarray(state.points.T)
        m = int(rng.integers(1, 9))
        pt = np.ascontiguousarray(
            (state.points[rng.integers(0, n, m)] + rng.normal(scale=0.3, size=(m, 3))).T
        )
        if trial == 0:  # a point very close to a link
            pt[:, 0] = 0.5 * (xt[:, 1] + xt[:, 2]) + [1e-6, 0.0, 0.0]
        charges = rng.uniform(0.2, 2.0, m)
        length = np.linalg.norm(np.diff(state.points, axis=0), axis=1)
        chain = cm.RigidChain.build(length, rng.uniform(0.5, 1.5, n), 0.7, charges)
        coefficients = cm.spatial_point_coefficients(pt.T, charges)
        args = (xt, state.axes, state.origins, pt, chain)
        got = cm.ps_rigid_spatial(*args, True)
        want = cm.point_segment.ps_rigid_spatial_reference(*args, coefficients, True)
        assert got[0] == pytest.approx(want[0], rel=1e-13)
        np.testing.assert_allclose(got[1], want[1], rtol=1e-11, atol=1e-11 * np.abs(want[1]).max())
        gradient_only = cm.ps_rigid_spatial(*args, True, energy=False)
        assert np.isnan(gradient_only[0])
        np.testing.assert_array_equal(gradient_only[1], got[1])
    pt = np.ascontiguousarray(0.5 * (xt[:, 1:2] + xt[:, 2:3]))  # exactly on a link
    chain = cm.RigidChain.build(length, np.ones(n), 1.0, np.ones(1))
    coefficients = cm.spatial_point_coefficients(pt.T, np.ones(1))
    assert cm.ps_rigid_spatial(xt, state.axes, state.origins, pt, chain, True) is None
