"""Self-clearance rows (hrqp.qp.self_clearance): gradients by finite differences, and the
clearance after the step in closed loop against the brute-force distances."""

from __future__ import annotations

import numpy as np
import pytest

from hrqp.arm import Arm
from hrqp.coulomb.distances import segment_segment_distances
from hrqp.distance import segment_segment
from hrqp.errors import ParameterError
from hrqp.potentials import StiffnessPotential
from hrqp.qp import PositionLimit, QPController, VelocityLimit
from hrqp.qp.self_clearance import SelfClearanceLimit


def _self_min(points: np.ndarray, gap: int = 2) -> float:
    d = segment_segment_distances(points[:-1], points[1:], points[:-1], points[1:]).distance
    i, j = np.triu_indices(d.shape[0], gap)
    return float(d[i, j].min())


@pytest.mark.parametrize("make", [Arm.planar, Arm.snake])
def test_each_row_is_minus_the_gradient_of_its_pairs_distance(make, rng):
    arm = make(24, 0.1)
    q = arm.configuration(np.full(arm.nv, 0.4) + rng.normal(scale=0.05, size=arm.nv))
    limit = SelfClearanceLimit(arm, safety_distance=0.02, influence_distance=0.2)
    G, h = limit.compute_qp_inequalities(arm.kinematics(q), 0.01)
    assert limit.last_active > 0
    theta, step = arm.joint_coordinates(q), 1e-6
    for r, (i, j) in enumerate(limit.pairs[:5]):

        def distance(theta, i=i, j=j):
            p = arm.points(arm.configuration(theta))
            return segment_segment(p, i, p, i + 1, p, j, p, j + 1)[0]

        numeric = np.array(
            [
                (distance(theta + step * e) - distance(theta - step * e)) / (2 * step)
                for e in np.eye(arm.nv)
            ]
        )
        np.testing.assert_allclose(-G[r], numeric, atol=1e-6)
        assert np.isfinite(h[r])


def _coil_run(make, seed: int, with_rows: bool) -> tuple[int, float]:
    """A chain whose stiffness wants a self-crossing coil, its tip held: violations, lowest."""
    rng = np.random.default_rng(seed)
    arm = make(30, 0.1, velocity=2.0)
    q = arm.configuration(rng.uniform(0.1, 0.2, arm.nv))
    coil = StiffnessPotential(2.0, rng.uniform(0.4, 0.5, arm.nv), arm)
    limits = [VelocityLimit(arm), PositionLimit(arm)]
    if with_rows:
        limits.append(SelfClearanceLimit(arm, safety_distance=0.03, influence_distance=0.1))
    ctrl = QPController(arm, coil, "osqp", limits)
    goal = arm.tip_position(q)
    before, lowest, violations = _self_min(arm.points(q)), np.inf, 0
    for _ in range(200):
        q = arm.integrate(q, 0.01 * ctrl.step(q, goal, 0.01))
        after = _self_min(arm.points(q))
        violations += after < min(before, 0.03) - 1e-6
        lowest, before = min(lowest, after), after
    return violations, lowest


@pytest.mark.parametrize("make", [Arm.planar, Arm.snake])
@pytest.mark.parametrize("seed", range(3))
def test_the_links_never_close_in_below_d_s_in_closed_loop(make, seed):
    violations, lowest = _coil_run(make, seed, with_rows=True)
    assert violations == 0
    assert lowest >= 0.03 - 1e-6


def test_without_the_rows_the_coil_passes_through_itself():
    violations, lowest = _coil_run(Arm.planar, 0, with_rows=False)
    assert violations > 0
    assert lowest < 0.01


def test_bad_parameters_are_refused():
    arm = Arm.planar(5, 0.1)
    with pytest.raises(ParameterError, match="influence_distance"):
        SelfClearanceLimit(arm, safety_distance=0.2, influence_distance=0.1)
    with pytest.raises(ParameterError, match="min_gap"):
        SelfClearanceLimit(arm, min_gap=1)
    with pytest.raises(ParameterError, match="min_gap >= 4"):  # 0.1 m links, d_s = 0.25 m
        SelfClearanceLimit(arm, safety_distance=0.25, influence_distance=0.3)
    assert SelfClearanceLimit(arm, safety_distance=0.25, influence_distance=0.3, min_gap=4)
    with pytest.raises(ParameterError, match="max_rows"):
        SelfClearanceLimit(arm, max_rows=-1)
