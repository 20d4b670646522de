"""The potential contract (hrqp.potentials), one suite for every implementation.

Every potential is evaluated on the tick's state. Its gradient must be the derivative of its
value along the joint-space manifold (central finite differences through ``arm.integrate``),
its declared Hessian the derivative of its gradient, its singular distance a distance, and a
sum of potentials the sum of its terms.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from conftest import real_arm

from hrqp import (
    Arm,
    ElectricPotential,
    LineCharge,
    ObstacleSet,
    PointCharge,
    Potential,
    StiffnessPotential,
)

Case = Callable[[np.random.Generator], tuple[Arm, Potential, np.ndarray]]


def _continuous_arm() -> Arm:
    return Arm.from_urdf(Arm.planar(5).urdf.replace('type="revolute"', 'type="continuous"', 1))


def _stiffness_dense(rng):
    arm = _continuous_arm()
    a = rng.normal(size=(arm.nv, arm.nv))
    q0 = arm.configuration(rng.normal(size=arm.nv) * 0.3)
    return arm, StiffnessPotential(a @ a.T + arm.nv * np.eye(arm.nv), q0, arm), q0


def _stiffness_diagonal(rng):
    arm = Arm.snake(6, 0.3)
    q0 = rng.normal(size=arm.nv) * 0.2
    return arm, StiffnessPotential(rng.uniform(0.5, 2.0, arm.nv), q0, arm), q0


def _field_planar_points_and_lines(rng):
    arm = Arm.planar(8, 0.4)
    obstacles = ObstacleSet(
        [PointCharge([1.5, 1.2], 0.7), LineCharge([2.0, -1.0], [2.6, -0.4], 0.5)]
    )
    return arm, ElectricPotential(arm, obstacles), np.full(arm.nv, 0.15)


def _field_snake(rng):
    arm = Arm.snake(7, 0.35)
    obstacles = ObstacleSet(
        [PointCharge([0.9, 0.5, 0.6]), LineCharge([1.5, -0.5, 0.2], [1.5, 0.5, 0.8], 0.4)]
    )
    return arm, ElectricPotential(arm, obstacles, link_charge=0.5), np.full(arm.nv, 0.2)


def _field_real_arm(rng):
    arm, q = real_arm("panda")  # coincident joint origins: zero-length links carry no charge
    box = ObstacleSet([PointCharge(arm.tip_position(q) + [0.0, 0.25, 0.05])])
    return arm, ElectricPotential(arm, box), q


def _sum_of_both(rng):
    arm, field, q0 = _field_planar_points_and_lines(rng)
    return arm, StiffnessPotential(1.5, q0 * 0.5, arm) + field, q0


CASES: dict[str, Case] = {
    "stiffness, dense K, continuous joint": _stiffness_dense,
    "stiffness, diagonal K, snake": _stiffness_diagonal,
    "field, planar, points and lines": _field_planar_points_and_lines,
    "field, snake": _field_snake,
    "field, Panda": _field_real_arm,
    "stiffness + field": _sum_of_both,
}


def _near(arm: Arm, q0: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return arm.integrate(q0, 0.05 * rng.normal(size=arm.nv))


def _fd(f: Callable[[np.ndarray], np.ndarray | float], arm: Arm, q: np.ndarray, h: float):
    columns = []
    for j in range(arm.nv):
        e = np.zeros(arm.nv)
        e[j] = h
        columns.append((np.asarray(f(arm.integrate(q, e))) - f(arm.integrate(q, -e))) / (2 * h))
    return np.array(columns)


@pytest.fixture(params=list(CASES), ids=list(CASES))
def case(request, rng):
    arm, potential, q0 = CASES[request.param](rng)
    return arm, potential, _near(arm, q0, rng)


def test_gradient_is_the_derivative_of_the_value(case):
    arm, potential, q = case
    gradient = potential.gradient(arm.kinematics(q))
    expected = _fd(lambda x: potential.value(arm.kinematics(x)), arm, q, 1e-6)
    assert gradient.shape == (arm.nv,)
    np.testing.assert_allclose(gradient, expected, rtol=1e-6, atol=1e-7)


def test_declared_hessian_is_the_derivative_of_the_gradient(case):
    arm, potential, q = case
    if not potential.has_hessian:
        pytest.skip("no closed-form Hessian declared")
    hessian = potential.hessian(arm.kinematics(q))
    expected = _fd(lambda x: potential.gradient(arm.kinematics(x)), arm, q, 1e-6)
    np.testing.assert_allclose(hessian, expected.T, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(hessian, hessian.T, atol=1e-12)


def test_evaluations_are_pure_functions_of_the_state(case):
    arm, potential, q = case
    state = arm.kinematics(q)
    first = potential.value(state), potential.gradient(state)
    potential.gradient(arm.kinematics(arm.integrate(q, np.full(arm.nv, 0.01))))  # elsewhere
    again = potential.value(arm.kinematics(q)), potential.gradient(arm.kinematics(q))
    assert first[0] == again[0]
    np.testing.assert_array_equal(first[1], again[1])
    distance = potential.singular_distance(state)
    assert distance > 0.0
    assert (distance == np.inf) == (not potential.stiff)


def test_a_sum_is_the_sum_of_its_terms(rng):
    arm, total, q = _sum_of_both(rng)
    state = arm.kinematics(q)
    assert total.value(state) == pytest.approx(sum(t.value(state) for t in total.terms), rel=1e-14)
    np.testing.assert_allclose(
        total.gradient(state), sum(t.gradient(state) for t in total.terms), rtol=0, atol=1e-13
    )
    assert total.stiff
    assert not total.has_hessian
