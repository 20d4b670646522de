"""Self-repulsion (hrqp.self_field): quadrature, finite differences and the switch's continuity."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate

from hrqp.arm import Arm
from hrqp.coulomb.distances import segment_segment_distances
from hrqp.errors import ParameterError
from hrqp.laws import GradientProjection
from hrqp.potentials import StiffnessPotential
from hrqp.self_field import SelfRepulsion, switch
from hrqp.selfcollision import close_pairs


def _coil(make, rng, n=16, bend=0.5):
    arm = make(n, 0.1)
    q = arm.configuration(np.full(arm.nv, bend) + rng.normal(scale=0.05, size=arm.nv))
    return arm, q


def _pair_energy(points, i, j, k, qi, qj) -> float:
    a, b, c, d = points[i], points[i + 1], points[j], points[j + 1]

    def f(v, u):
        return 1.0 / np.linalg.norm(a + u * (b - a) - c - v * (d - c))

    return k * qi * qj * integrate.dblquad(f, 0, 1, 0, 1, epsabs=1e-14, epsrel=1e-13)[0]


@pytest.mark.parametrize("make", [Arm.planar, Arm.snake])
def test_the_energy_is_the_switched_sum_of_the_pairs_double_integrals(make, rng):
    arm, q = _coil(make, rng)
    charges = rng.uniform(0.5, 1.5, arm.n_links)
    potential = SelfRepulsion(arm, k=0.7, link_charge=charges, cutoff=0.3)
    state = arm.kinematics(q)
    found = close_pairs(state.points, 0.3, 2)
    assert len(found.pairs) > 10
    weight, _ = switch(found.distance, 0.3)
    expected = sum(
        w * _pair_energy(state.points, i, j, 0.7, charges[i], charges[j])
        for (i, j), w in zip(found.pairs, weight, strict=True)
    )
    assert potential.value(state) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("make", [Arm.planar, Arm.snake])
def test_the_gradient_is_the_derivative_of_the_energy(make, rng):
    arm, q = _coil(make, rng)
    potential = SelfRepulsion(arm, cutoff=0.3)
    theta, h = arm.joint_coordinates(q), 1e-6
    numeric = np.array(
        [
            (
                potential.value(arm.kinematics(arm.configuration(theta + h * e)))
                - potential.value(arm.kinematics(arm.configuration(theta - h * e)))
            )
            / (2 * h)
            for e in np.eye(arm.nv)
        ]
    )
    gradient = potential.gradient(arm.kinematics(q))
    np.testing.assert_allclose(gradient, numeric, atol=1e-7 * np.abs(numeric).max())


def test_the_switch_is_c2_and_the_potential_continuous_at_the_cutoff():
    d = np.linspace(0.0, 0.4, 4001)
    value, slope = switch(d, 0.3)
    assert value[0] == 1.0
    assert value[-1] == 0.0
    np.testing.assert_allclose(np.gradient(value, d), slope, atol=1e-3)
    # Two links, one sliding out through the cut-off: the energy goes to zero smoothly.
    arm = Arm.planar(3, 0.2)
    energies = []
    for bend in np.linspace(2.4, 2.9, 200):
        state = arm.kinematics(arm.configuration([0.0, bend, 0.0]))
        energies.append(SelfRepulsion(arm, cutoff=0.15).value(state))
    jumps = np.abs(np.diff(energies))
    assert jumps.max() < 0.05 * max(energies) + 1e-12


def test_a_near_pair_takes_the_closed_form_with_the_same_energy(rng):
    """A chain folded back on itself: a pair closer than a twentieth of a link."""
    arm = Arm.planar(4, 0.5)
    state = arm.kinematics(arm.configuration([0.0, 3.1, 0.0, 0.0]))
    found = close_pairs(state.points, 0.3, 2)
    assert found.distance.min() < 0.5 / 20
    potential = SelfRepulsion(arm, cutoff=0.3)
    weight, _ = switch(found.distance, 0.3)
    expected = sum(
        w * _pair_energy(state.points, i, j, 1.0, 1.0, 1.0)
        for (i, j), w in zip(found.pairs, weight, strict=True)
    )
    assert potential.value(state) == pytest.approx(expected, rel=1e-9)


def test_gradient_projection_with_self_repulsion_keeps_a_coiling_chain_apart(rng):
    """The stiffness wants a self-crossing coil; with the self field in V the links stay
    apart, without it they cross."""

    def lowest(points):
        d = segment_segment_distances(points[:-1], points[1:], points[:-1], points[1:]).distance
        i, j = np.triu_indices(d.shape[0], 2)
        return float(d[i, j].min())

    results = []
    for repel in (False, True):
        arm = Arm.planar(30, 0.1)
        q = arm.configuration(np.full(30, 0.15))
        potential = StiffnessPotential(2.0, np.full(30, 0.45), arm)
        if repel:
            potential = potential + SelfRepulsion(arm, k=0.01, link_charge=1.0, cutoff=0.2)
        law = GradientProjection(arm, potential)
        goal = arm.tip_position(q)
        worst = np.inf
        for _ in range(300):
            q = arm.integrate(q, 0.01 * law.step(q, goal, 0.01))
            worst = min(worst, lowest(arm.points(q)))
        results.append(worst)
    assert results[0] < 1e-3  # without: the links cross
    assert results[1] > 0.01  # with: they stay apart


def test_bad_parameters_are_refused():
    arm = Arm.planar(4, 0.1)
    with pytest.raises(ParameterError, match="cutoff"):
        SelfRepulsion(arm, cutoff=0.0)
    with pytest.raises(ParameterError, match="min_gap"):
        SelfRepulsion(arm, min_gap=1)
    with pytest.raises(ParameterError, match="link_charge"):
        SelfRepulsion(arm, link_charge=-1.0)
