"""The planar segment-segment chain kernel (``coulomb.ss_nodes`` on ``(2, n)`` nodes).

Oracles: scipy ``dblquad`` of the defining double integrals (energy and its gradient), fourth
order finite differences, and the 3-D kernel on the z = 0 embedding of the same scene (a separate
code path: delta-form potentials, solid angle, cross products).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate

from hrqp import coulomb as cm
from hrqp.errors import ContactError

K = 1.3


def _chain(nodes):
    nodes = np.asarray(nodes, dtype=float)
    n = nodes.shape[0]
    return np.ascontiguousarray(nodes.T), slice(0, n - 1), slice(1, n)


def _planar(nodes, c, d, q1, q2, gradient=True):
    xt, ia, ib = _chain(nodes)
    return cm.ss_nodes(xt, ia, ib, c, d, q1, q2, K, gradient)


def _embedded(nodes, c, d, q1, q2, gradient=True):
    """The 3-D chain kernel on the z = 0 embedding; gradient back in the plane."""

    def z0(p):
        return np.hstack([np.asarray(p, dtype=float), np.zeros((len(p), 1))])

    xt, ia, ib = _chain(z0(nodes))
    value, grad = cm.ss_nodes(xt, ia, ib, z0(c), z0(d), q1, q2, K, gradient)
    return value, None if grad is None else grad[:, :2]


def _dblquad_pair(a, b, c, d, gradient=True):
    """Mean inverse distance h and its gradients dh/dA, dh/dB by 2-D adaptive quadrature.

    h = ∫∫ du dv / |P(u) - Q(v)| over the unit square (P = A + u (B - A), Q = C + v (D - C)); with
    the total charges fixed, dE/dA = -K ∫∫ (1-u) w / r³, dE/dB = -K ∫∫ u w / r³ (w = P - Q).
    The gradient integrands are not absolutely integrable for crossing segments (pass False).
    """
    a, b, c, d = map(np.asarray, (a, b, c, d))

    def w(v, u):
        return a + u * (b - a) - c - v * (d - c)

    def q(f):
        return integrate.dblquad(f, 0.0, 1.0, 0.0, 1.0, epsabs=1e-13, epsrel=1e-11)[0]

    h = q(lambda v, u: 1.0 / np.linalg.norm(w(v, u)))
    if not gradient:
        return h, None, None
    ga = [-q(lambda v, u, i=i: (1 - u) * w(v, u)[i] / np.linalg.norm(w(v, u)) ** 3) for i in (0, 1)]
    gb = [-q(lambda v, u, i=i: u * w(v, u)[i] / np.linalg.norm(w(v, u)) ** 3) for i in (0, 1)]
    return h, np.array(ga), np.array(gb)


def _scene(rng, n=60, m=9):
    """A random planar chain with obstacles crossing it, grazing it and nearly parallel to it."""
    steps = rng.normal(size=(n, 2))
    steps /= np.linalg.norm(steps, axis=1, keepdims=True) * n / 4.0
    nodes = np.vstack([np.zeros(2), np.cumsum(steps, axis=0)])
    c = rng.uniform(-1.5, 1.5, size=(m, 2))
    d = c + rng.normal(size=(m, 2))
    i0, i1, i2, i3, i4 = (n * np.array([2, 3, 5, 7, 8])) // 10
    e = nodes[i0 + 1] - nodes[i0]
    c[0], d[0] = nodes[i0] + 0.02 * e[::-1] * [1, -1], nodes[i0 + 1] + 3 * e  # sin θ ≈ 0.02
    c[1], d[1] = nodes[i1] + [3e-3, 2e-3], nodes[i1 + 1] + [3e-3, 2e-3 + 1e-7]  # ≈ parallel
    c[2], d[2] = nodes[i2] + [1e-9, -1e-9], nodes[i2] + [0.4, 0.7]  # end grazing a node
    mid = 0.5 * (nodes[i3] + nodes[i3 + 1])
    c[3], d[3] = mid - [0.3, 0.5], mid + [0.3, 0.5]  # crossing a link
    c[4], d[4] = nodes[i4] + [0.0, 1e-8], nodes[i4] + [0.0, 0.5]  # S ≈ L at node i4
    return nodes, c, d, rng.uniform(0.5, 2.0, n), rng.uniform(0.5, 2.0, m)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_planar_chain_matches_3d_kernel_on_the_plane(seed):
    nodes, c, d, q1, q2 = _scene(np.random.default_rng(seed))
    value, grad = _planar(nodes, c, d, q1, q2)
    ref_value, ref_grad = _embedded(nodes, c, d, q1, q2)
    assert value == pytest.approx(ref_value, rel=1e-13)
    np.testing.assert_allclose(grad, ref_grad, rtol=0, atol=1e-10 * np.abs(ref_grad).max())
    value_only, none = _planar(nodes, c, d, q1, q2, gradient=False)
    assert none is None
    assert value_only == pytest.approx(ref_value, rel=1e-13)


def test_planar_chain_matches_public_pair_kernel_per_pair():
    nodes, c, d, q1, q2 = _scene(np.random.default_rng(7), n=30, m=6)
    pair = cm.segment_segment_pair_energies(nodes[:-1], nodes[1:], q1, c, d, q2, K)
    for j in range(c.shape[0]):  # obstacle by obstacle: catches errors that cancel in the sum
        value, _ = _planar(nodes, c[j : j + 1], d[j : j + 1], q1, q2[j : j + 1], False)
        assert value == pytest.approx(pair[:, j].sum(), rel=1e-13), j


PAIRS = {  # (A, B, C, D): the regimes of the closed form, in the plane
    "generic": ([0.1, -0.2], [1.0, 0.5], [0.5, 1.0], [-0.4, 0.8]),
    "far": ([0.0, 0.0], [1.0, 0.0], [30.0, 20.0], [30.5, 21.0]),
    "near": ([0.0, 0.0], [1.0, 0.0], [0.5, 0.02], [0.7, 1.0]),
    "crossing": ([0.0, 0.0], [1.0, 0.0], [0.3, -0.4], [0.6, 0.7]),
    "near_parallel": ([0.0, 0.0], [1.0, 0.0], [0.3, 0.05], [1.1, 0.05008]),
    "antiparallel": ([0.0, 0.0], [1.0, 0.0], [1.2, 0.1], [0.1, 0.1]),
    "collinear": ([0.0, 0.0], [1.0, 0.0], [1.5, 0.0], [2.5, 0.0]),
}


@pytest.mark.parametrize("name", sorted(PAIRS))
def test_planar_chain_matches_dblquad(name):
    a, b, c, d = map(np.array, PAIRS[name])
    rot = np.array([[np.cos(0.7), -np.sin(0.7)], [np.sin(0.7), np.cos(0.7)]])
    a, b, c, d = (x @ rot.T + [0.3, -1.1] for x in (a, b, c, d))
    q1, q2 = 1.4, 0.6
    value, grad = _planar([a, b], c[None], d[None], np.array([q1]), np.array([q2]))
    h, ga, gb = _dblquad_pair(a, b, c, d, gradient=name != "crossing")
    kk = K * q1 * q2
    assert value == pytest.approx(kk * h, rel=1e-9)
    if ga is None:  # crossing: the force is a principal value, see the FD test
        return
    np.testing.assert_allclose(grad[0], kk * ga, rtol=1e-8, atol=1e-9 * np.abs(kk * ga).max())
    np.testing.assert_allclose(grad[1], kk * gb, rtol=1e-8, atol=1e-9 * np.abs(kk * gb).max())


def test_planar_chain_gradient_matches_fd():
    nodes, c, d, q1, q2 = _scene(np.random.default_rng(5), n=12, m=5)
    c[2], d[2] = nodes[6] + [1e-3, -1e-3], nodes[6] + [0.4, 0.7]  # near, not grazing (FD step)
    c[4], d[4] = nodes[9] + [0.0, 1e-3], nodes[9] + [0.0, 0.5]
    mid = 0.5 * (nodes[3] + nodes[4])
    c[3], d[3] = mid - [0.3, 0.5], mid + [0.3, 0.5]  # crossing link 3
    _, grad = _planar(nodes, c, d, q1, q2)
    fd = np.zeros_like(nodes)
    h = 1e-6
    for idx in np.ndindex(nodes.shape):

        def ev(s, idx=idx):
            x = nodes.copy()
            x[idx] += s
            return _planar(x, c, d, q1, q2, gradient=False)[0]

        fd[idx] = (8 * (ev(h) - ev(-h)) - (ev(2 * h) - ev(-2 * h))) / (12 * h)
    np.testing.assert_allclose(grad, fd, rtol=0, atol=1e-7 * np.abs(fd).max())


def test_near_field_potentials_use_the_cancellation_free_form():
    # a node 1e-10 beside a long obstacle and an obstacle end 1e-10 beside a link: the cheap
    # log1p(2L/(S-L)) would lose ~all digits there, the masked delta form must take over
    nodes = np.array([[0.0, 0.0], [0.5, 1e-10], [1.0, 0.0], [1.3, 0.4]])
    c = np.array([[-1.0, 0.0], [0.75, -1e-10]])
    d = np.array([[2.0, 0.0], [0.75, -2.0]])
    q1, q2 = np.ones(3), np.array([1.0, 0.5])
    value, _ = _planar(nodes, c, d, q1, q2, gradient=False)
    ref, _ = _embedded(nodes, c, d, q1, q2, gradient=False)
    assert value == pytest.approx(ref, rel=1e-13)


def test_planar_log_potential_matches_delta_form_and_extended_reference():
    # points from 1e-9 to 1e3 segment lengths away, of segments (rows) of lengths 1e-3 .. 10
    rng = np.random.default_rng(3)
    lengths = np.array([1e-3, 0.1, 1.0, 10.0])
    x = rng.normal(size=(2, 1, 3000)) * np.logspace(-9, 3, 3000) * lengths[:, None]
    x[0] += rng.uniform(-1.0, 1.0, 3000) * lengths[:, None]
    p = np.stack([-0.5 * lengths, np.zeros(4)])[:, :, None]
    ua, ub = p - x, -p - x  # (2, 4, 3000): point -> end points
    ra, rb = np.hypot(*ua), np.hypot(*ub)
    length = lengths[:, None]

    def vec(f):  # what the kernel passes for the masked (S < 2L) points
        (px, py), (qx, qy) = ua.reshape(2, -1)[:, f], ub.reshape(2, -1)[:, f]
        return px, py, qx, qy, ra.flat[f], rb.flat[f], np.broadcast_to(length, ra.shape).flat[f]

    got = cm.chain._planar_log_potential(ra, rb, length, 1, vec, False)
    dl = cm.common.end_delta(ra, rb, tuple(ua / ra), tuple(ub / rb))
    ref = cm.common.end_potential(ra, rb, dl, length)
    assert np.max(np.abs(got - ref) / ref) < 1e-13
    far = ra + rb >= 2.0 * length  # where the cheap form is used: a few ulps, like delta's
    assert far.any()
    assert not far.all()
    ext = np.longdouble
    r1, r2 = (np.sqrt((v.astype(ext) ** 2).sum(0))[far] for v in (ua, ub))
    ln = np.broadcast_to(length, far.shape)[far]
    exact = np.log((r1 + r2 + ln) / (r1 + r2 - ln))
    err_cheap = np.max(np.abs(got[far] - exact) / exact)
    err_delta = np.max(np.abs(ref[far] - exact) / exact)
    assert err_cheap < 8e-16
    assert err_cheap < 2.0 * err_delta


def test_planar_chain_contact_checks():
    nodes = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 1.0]])
    q1, q2 = np.ones(2), np.ones(1)
    c, d = np.array([[1.0, 0.0]]), np.array([[1.5, 3.0]])  # obstacle end on a chain node
    with pytest.raises(ContactError):
        _planar(nodes, c, d, q1, q2)
    c, d = np.array([[0.4, 0.0]]), np.array([[0.4, 0.8]])  # T contact: finite value only
    with pytest.raises(ContactError):
        _planar(nodes, c, d, q1, q2)
    value, _ = _planar(nodes, c, d, q1, q2, gradient=False)
    ref, _ = _embedded(nodes, c, d, q1, q2, gradient=False)
    assert np.isfinite(value)
    assert value == pytest.approx(ref, rel=1e-13)
    c, d = np.array([[0.5, 0.0]]), np.array([[3.0, 0.0]])  # collinear overlap: infinite
    with pytest.raises(ContactError):
        _planar(nodes, c, d, q1, q2, gradient=False)


def test_planar_chain_index_arrays_and_no_obstacles():
    nodes, c, d, q1, q2 = _scene(np.random.default_rng(4), n=20, m=6)
    xt, ia, ib = _chain(nodes)
    n = nodes.shape[0]
    value, grad = cm.ss_nodes(xt, ia, ib, c, d, q1, q2, K, True)
    v2, g2 = cm.ss_nodes(xt, np.arange(n - 1), np.arange(1, n), c, d, q1, q2, K, True)
    assert v2 == pytest.approx(value, rel=1e-15)
    np.testing.assert_allclose(g2, grad, rtol=0, atol=1e-14 * np.abs(grad).max())
    value, grad = cm.ss_nodes(xt, ia, ib, c[:0], d[:0], q1, q2[:0], K, True)
    assert value == 0.0
    np.testing.assert_array_equal(grad, np.zeros_like(nodes))
