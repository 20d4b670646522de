"""The compiled damped pseudo-inverse (:mod:`hrqp.pseudoinverse`) against NumPy's linear algebra."""

from __future__ import annotations

import numpy as np
import pytest

from hrqp.errors import ShapeError
from hrqp.pseudoinverse import (
    damped_gram_solve,
    gradient_projection_terms,
    null_project,
    null_split,
    probe_direction,
    probe_response,
    sigma_min_squared,
)

EPS, MU = 1e-3, 1e-2


def _reference(jac: np.ndarray, rhs: np.ndarray, eps: float, mu_max: float) -> np.ndarray:
    """``(J J^T + mu^2 I)^-1 rhs`` with the documented damping, by SVD and lstsq."""
    sigma_min = np.linalg.svd(jac, compute_uv=False).min()
    lam = sigma_min**2
    mu2 = mu_max**2 * (1.0 - lam / eps**2) if lam < eps**2 else 0.0
    damped = jac @ jac.T + mu2 * np.eye(jac.shape[0])
    return np.linalg.lstsq(damped, rhs, rcond=1e-12)[0]


def _jacobian(rng, m, n, kind):
    jac = rng.normal(size=(m, n))
    if kind == "near_singular":  # damped: sigma_min well below eps
        jac[1] = jac[0] + 1e-5 * rng.normal(size=n)
    elif kind == "singular":  # rank deficient, mu_max = 0: the minimum-norm solution
        jac[1] = 2.0 * jac[0]
    return jac


@pytest.mark.parametrize("m", [2, 3, 6])
@pytest.mark.parametrize("kind", ["regular", "near_singular", "singular"])
def test_damped_gram_solve_matches_the_reference(m, kind, rng):
    jac = _jacobian(rng, m, 20, kind)
    mu = 0.0 if kind == "singular" else MU
    for rhs in (rng.normal(size=m), rng.normal(size=(m, 3))):
        got = damped_gram_solve(jac, rhs, EPS, mu)
        want = _reference(jac, rhs, EPS, mu)
        assert got.shape == rhs.shape
        assert np.isfinite(got).all()
        # the damped systems are ill-conditioned by design: compare the residuals' scale too
        tol = 1e-9 if kind == "regular" else 1e-5
        np.testing.assert_allclose(got, want, rtol=tol, atol=tol * np.abs(want).max())
    transposed = np.asfortranarray(jac)  # a strided Jacobian (the planar kernel's layout)
    np.testing.assert_allclose(
        damped_gram_solve(transposed, rhs, EPS, mu), damped_gram_solve(jac, rhs, EPS, mu)
    )


@pytest.mark.parametrize("m", [2, 3])
def test_null_project_removes_the_task_component(m, rng):
    jac = _jacobian(rng, m, 15, "regular")
    v = rng.normal(size=15)
    p = null_project(jac, v, EPS, MU)
    np.testing.assert_allclose(jac @ p, 0.0, atol=1e-12 * np.abs(v).max())
    np.testing.assert_allclose(p, v - np.linalg.pinv(jac) @ (jac @ v), atol=1e-12)
    np.testing.assert_allclose(null_project(jac, p, EPS, MU), p, atol=1e-12)  # idempotent


@pytest.mark.parametrize("m", [2, 3])
def test_gradient_projection_terms_are_eq_11(m, rng):
    jac = _jacobian(rng, m, 12, "regular")
    grad, xdot, gain = rng.normal(size=12), rng.normal(size=m), 0.7
    qdot, p, y, sigma2, rate = gradient_projection_terms(jac, grad, xdot, gain, EPS, MU)
    assert rate == np.abs(qdot).max()
    assert sigma2 == pytest.approx(np.linalg.svd(jac, compute_uv=False).min() ** 2, rel=1e-9)
    pinv = np.linalg.pinv(jac)
    np.testing.assert_allclose(qdot, pinv @ xdot - gain * (grad - pinv @ (jac @ grad)), atol=1e-12)
    np.testing.assert_allclose(p, grad - pinv @ (jac @ grad), atol=1e-12)
    np.testing.assert_allclose(jac @ qdot, xdot, atol=1e-12)  # the task is met exactly
    gram = jac @ jac.T
    np.testing.assert_allclose(gram @ y[:, 1], jac @ grad, atol=1e-12)


@pytest.mark.parametrize("m", [1, 2, 3, 6])
@pytest.mark.parametrize("kind", ["regular", "near_singular"])
def test_null_split_is_the_projection_the_force_and_sigma_min(m, kind, rng):
    jac = _jacobian(rng, m, 15, kind if m > 1 else "regular")
    v = rng.normal(size=15)
    p, force, sigma2 = null_split(jac, v, EPS, MU)
    want = _reference(jac, jac @ v, EPS, MU)
    tol = 1e-9 if kind == "regular" else 1e-5
    np.testing.assert_allclose(force, want, rtol=tol, atol=tol * np.abs(want).max())
    np.testing.assert_allclose(p + jac.T @ force, v, atol=1e-12 * np.abs(v).max())
    np.testing.assert_allclose(p, null_project(jac, v, EPS, MU), atol=1e-12)
    sigma = np.linalg.svd(jac, compute_uv=False).min()
    assert sigma2 == pytest.approx(sigma**2, rel=1e-9, abs=1e-14 * np.abs(jac).max() ** 2)
    assert sigma_min_squared(jac) == sigma2


@pytest.mark.parametrize("m", [3, 4, 6, 8])
def test_sigma_min_of_small_tasks_to_rounding_of_the_largest(m, rng):
    """The compiled eigenvalues (Jacobi rotations, for tasks up to 8 rows) on Jacobians of
    chosen singular values: distinct, repeated, clustered, tiny and zero."""
    for values in (
        np.geomspace(1e-3, 10.0, m),
        np.full(m, 3.0),
        np.r_[np.full(m - 1, 2.0), 2.0 + 1e-9],
        np.r_[1e-7, np.full(m - 1, 5.0)],
        np.r_[0.0, np.linspace(1.0, 9.0, m - 1)],
    ):
        u = np.linalg.qr(rng.normal(size=(m, m)))[0]
        v = np.linalg.qr(rng.normal(size=(20, m)))[0]
        jac = u @ np.diag(values) @ v.T
        got = sigma_min_squared(jac)
        assert got == pytest.approx(values.min() ** 2, abs=1e-13 * values.max() ** 2)


@pytest.mark.parametrize("m", [2, 3])
def test_the_probe_kernels_are_the_projections_they_stand_for(m, rng):
    """The step control's probe: the direction (the last one kept in the null space, else p,
    normalised) and the response ``P (P' g' - p) / step``, against the SVD projectors."""
    n = 12
    jac, jac2 = rng.normal(size=(m, n)), rng.normal(size=(m, n))
    p, g2 = rng.normal(size=n), rng.normal(size=n)

    def projector(j):
        return np.eye(n) - j.T @ _reference(j, j, EPS, MU)

    previous = rng.normal(size=n)
    previous /= np.linalg.norm(previous)
    kept = projector(jac) @ previous
    np.testing.assert_allclose(
        probe_direction(jac, previous, p, EPS, MU), kept / np.linalg.norm(kept), atol=1e-12
    )
    for none in (np.empty(0), jac[0] / np.linalg.norm(jac[0])):  # none, or one left the space
        if none.size:
            none = (none - projector(jac) @ none) / np.linalg.norm(none - projector(jac) @ none)
        got = probe_direction(jac, none, p, EPS, MU)
        np.testing.assert_allclose(got, p / np.linalg.norm(p), atol=1e-12)
    assert probe_direction(jac, np.empty(0), np.zeros(n), EPS, MU).size == 0
    w, norm = probe_response(jac, jac2, g2, p, 1e-3, EPS, MU)
    expected = projector(jac) @ ((projector(jac2) @ g2 - p) / 1e-3)
    np.testing.assert_allclose(w, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
    assert norm == pytest.approx(np.linalg.norm(expected), rel=1e-9)


def test_bad_shapes_raise_shape_errors():
    from hrqp.errors import ShapeError

    jac = np.ones((2, 5))
    with pytest.raises(ShapeError, match="v"):
        null_project(jac, np.ones(4), EPS, MU)
    with pytest.raises(ShapeError, match="v"):
        null_split(jac, np.ones(4), EPS, MU)
    with pytest.raises(ShapeError, match="grad"):
        gradient_projection_terms(jac, np.ones(5), np.ones(3), 1.0, EPS, MU)
    with pytest.raises(ShapeError, match="rhs"):
        damped_gram_solve(jac, np.ones(3), EPS, MU)
    with pytest.raises(ShapeError, match="p must"):
        probe_direction(jac, np.ones(5), np.ones(4), EPS, MU)
    with pytest.raises(ShapeError, match="jac_probe"):
        probe_response(jac, np.ones((3, 5)), np.ones(5), np.ones(5), 1e-3, EPS, MU)
    with pytest.raises(ShapeError, match="v"):
        probe_response(jac, jac, np.ones(4), np.ones(5), 1e-3, EPS, MU)


@pytest.mark.parametrize(("m", "n"), [(1, 5), (3, 1000), (6, 1000), (9, 20), (4, 4)])
def test_thin_svd_matches_lapack(m, n, rng):
    from hrqp.pseudoinverse import thin_svd

    a = rng.normal(size=(m, n)) * rng.uniform(0.1, 10.0, size=(m, 1))
    u, sigma, vt = thin_svd(a)
    expected = np.linalg.svd(a, compute_uv=False)
    np.testing.assert_allclose(sigma, expected, rtol=0, atol=1e-13 * expected[0])
    np.testing.assert_allclose(vt @ vt.T, np.eye(m), atol=1e-14)
    np.testing.assert_allclose((u * sigma) @ vt, a, atol=1e-13 * expected[0])


def test_thin_svd_finds_dependent_and_zero_rows(rng):
    from hrqp.pseudoinverse import thin_svd

    a = rng.normal(size=(6, 300))
    a[3] = a[0] - 2.0 * a[1]
    a[5] = 0.0
    _, sigma, vt = thin_svd(a)
    assert np.count_nonzero(sigma > 1e-9) == 4
    kept = vt[sigma > 1e-9]
    np.testing.assert_allclose(kept @ kept.T, np.eye(4), atol=1e-14)
    with pytest.raises(ShapeError, match="wide"):
        thin_svd(np.ones((3, 2)))
