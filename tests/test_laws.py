"""The paper's section 2: stiffness potential, the three laws, equilibrium and repeatability."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from hrqp import (
    Arm,
    GradientProjection,
    ImpedanceExtrapolation,
    PseudoInverse,
    StiffnessPotential,
    equilibrium,
    rollout,
)
from hrqp.laws import kkt_step


def _stiffness(kind: str, n: int, rng: np.random.Generator) -> np.ndarray:
    if kind == "uniform":
        return np.full(n, 2.0)
    if kind == "graded":
        return np.linspace(1.0, 6.0, n)
    a = rng.normal(size=(n, n)) / np.sqrt(n)
    return a @ a.T + np.eye(n)  # dense SPD


def _curled(n: int) -> np.ndarray:
    return np.full(n, 0.6 / np.sqrt(n))


def test_stiffness_gradient_and_hessian_match_finite_differences(rng):
    arm = Arm.from_urdf(
        Arm.planar(5).urdf.replace('type="revolute"', 'type="continuous"', 1)
    )  # first joint continuous
    k = _stiffness("dense", arm.nv, rng)
    v = StiffnessPotential(k, arm.configuration(rng.normal(size=arm.nv) * 0.3), arm)
    q = arm.configuration(rng.normal(size=arm.nv) * 0.3)
    h = 1e-6
    fd = []
    for j in range(arm.nv):
        e = np.zeros(arm.nv)
        e[j] = h
        fd.append(
            (
                v.value(arm.kinematics(arm.integrate(q, e)))
                - v.value(arm.kinematics(arm.integrate(q, -e)))
            )
            / (2 * h)
        )
    np.testing.assert_allclose(v.gradient(arm.kinematics(q)), fd, atol=1e-8)
    np.testing.assert_allclose(v.hessian(arm.kinematics(q)), k, atol=0)
    d = v.deflection(arm.kinematics(q))
    assert v.value(arm.kinematics(q)) == pytest.approx(0.5 * d @ k @ d, rel=1e-14)


@pytest.mark.parametrize("n", [10, 20])
@pytest.mark.parametrize("kind", ["uniform", "graded", "dense"])
def test_equilibrium_matches_scipy_on_eq4(n, kind, rng):
    arm = Arm.planar(n)
    k = _stiffness(kind, n, rng)
    q0 = _curled(n)
    potential = StiffnessPotential(k, q0)
    q_init = q0 + rng.normal(scale=0.02, size=n)
    target = arm.tip_position(q0) + np.array([-0.3, 0.4])

    result = equilibrium(arm, potential, target, q_init)
    assert result.converged

    kmat = potential.stiffness
    oracle = minimize(
        lambda q: 0.5 * (q - q0) @ kmat @ (q - q0),
        q_init,
        jac=lambda q: kmat @ (q - q0),
        constraints=[
            {
                "type": "eq",
                "fun": lambda q: arm.tip_position(q) - target,
                "jac": arm.tip_jacobian,
            }
        ],
        method="SLSQP",
        options={"ftol": 1e-15, "maxiter": 500},
    )
    assert oracle.success
    np.testing.assert_allclose(result.q, oracle.x, atol=1e-6)
    # Eq. 5: at equilibrium the gradient is in the row space of J, so P K (q - q0) = 0.
    jac = arm.tip_jacobian(result.q)
    g = kmat @ (result.q - q0)
    p_g = g - jac.T @ np.linalg.solve(jac @ jac.T, jac @ g)
    assert np.linalg.norm(p_g) < 1e-9 * max(1.0, np.linalg.norm(g))
    np.testing.assert_allclose(arm.tip_position(result.q), target, atol=1e-10)


def test_kkt_step_is_literal_eq7_at_equilibrium(rng):
    arm = Arm.planar(12)
    q0 = _curled(12)
    potential = StiffnessPotential(np.linspace(1, 4, 12), q0)
    eq = equilibrium(arm, potential, arm.tip_position(q0) + [0.2, -0.3], q0)
    state = arm.kinematics(eq.q)
    dx = np.array([1e-3, -2e-3])
    jac = state.tip_jacobian()
    lam = np.linalg.solve(jac @ jac.T, jac @ potential.gradient(arm.kinematics(eq.q)))
    h = potential.stiffness - state.tip_hessian_contraction(lam)
    hinv_jt = np.linalg.solve(h, jac.T)
    literal = hinv_jt @ np.linalg.solve(jac @ hinv_jt, dx)  # eq. 7 as printed
    corrected, _ = kkt_step(state, potential, dx)
    plain, _ = kkt_step(state, potential, dx, correct=False)
    np.testing.assert_allclose(plain, literal, atol=1e-14)
    np.testing.assert_allclose(corrected, literal, atol=1e-9)


def test_impedance_extrapolation_follows_the_equilibrium_manifold():
    arm = Arm.planar(10)
    q0 = _curled(10)
    potential = StiffnessPotential(np.linspace(1, 3, 10), q0)
    start = arm.tip_position(q0)
    law = ImpedanceExtrapolation(arm, potential, task_gain=10.0)

    def reference(t):
        # A slow arc of 0.4 m, with velocity feed-forward and position feedback.
        w = 0.5
        pos = start + 0.4 * np.array([np.cos(w * t) - 1, np.sin(w * t)])
        vel = 0.4 * w * np.array([-np.sin(w * t), np.cos(w * t)])
        return pos, vel

    run = rollout(law, q0, reference, dt=0.01, steps=300)
    q_guess = q0
    for i in range(0, 301, 30):
        eq = equilibrium(arm, potential, run.target[i], q_guess)
        assert eq.converged
        np.testing.assert_allclose(run.q[i], eq.q, atol=1e-4)
        q_guess = eq.q


def test_gradient_projection_is_eq11(rng):
    arm = Arm.snake(9)
    potential = StiffnessPotential(_stiffness("dense", 9, rng), rng.normal(size=9) * 0.2)
    law = GradientProjection(arm, potential, null_gain=0.7, task_gain=3.0)
    q = rng.normal(size=9) * 0.3
    target = arm.tip_position(q) + [0.05, -0.02, 0.03]
    jac = arm.tip_jacobian(q)
    pinv = np.linalg.pinv(jac)
    xdot = 3.0 * (target - arm.tip_position(q))
    expected = pinv @ xdot - 0.7 * (np.eye(9) - pinv @ jac) @ potential.gradient(arm.kinematics(q))
    np.testing.assert_allclose(law.step(q, target, 0.01), expected, atol=1e-12)
    np.testing.assert_allclose(
        PseudoInverse(arm, task_gain=3.0).step(q, target, 0.01), pinv @ xdot, atol=1e-12
    )


def _loop(arm, center, radius):
    def reference(t):
        w = 2 * np.pi  # one loop per second
        pos = center + radius * np.array([np.cos(w * t) - 1, np.sin(w * t)])
        vel = radius * w * np.array([-np.sin(w * t), np.cos(w * t)])
        return pos, vel

    return reference


def test_repeatability_elastic_chain_vs_pseudo_inverse(capsys):
    arm = Arm.planar(10)
    q0 = _curled(10)
    potential = StiffnessPotential(1.0, q0)
    start = arm.tip_position(q0)
    reference = _loop(arm, start, 0.6)
    dt, loops = 0.002, 10
    steps = round(loops / dt)
    drift = {}
    for name, law in {
        "pseudo_inverse": PseudoInverse(arm, task_gain=20.0),
        "gradient_projection": GradientProjection(arm, potential, null_gain=5.0, task_gain=20.0),
    }.items():
        run = rollout(law, q0, reference, dt, steps)
        q_end = run.q[-1]
        # Let the null-space motion settle at the start point (the loop is closed there).
        hold = rollout(law, q_end, lambda t: (start, None), dt, 2000)
        drift[name] = float(np.abs(hold.q[-1] - q0).max())
    with capsys.disabled():
        print(f"\nrepeatability after {loops} loops: max |q - q_start| = {drift}")
    assert drift["pseudo_inverse"] > 1e-2  # the plain pseudo-inverse does not come back
    assert drift["gradient_projection"] < 1e-6
