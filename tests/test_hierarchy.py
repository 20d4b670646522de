"""Strict priorities under limits (hrqp.qp.hierarchy), against the projection law and the limits."""

from __future__ import annotations

import numpy as np
import pytest

from hrqp.arm import Arm
from hrqp.errors import NonFiniteError, ParameterError
from hrqp.potentials import StiffnessPotential
from hrqp.priorities import PriorityProjection
from hrqp.qp import VelocityLimit
from hrqp.qp.hierarchy import HierarchicalQP
from hrqp.tasks import PoseTask, PositionTask


def _scene(kind: str, rng):
    arm = Arm.planar(10, 0.3) if kind == "planar" else Arm.snake(10, 0.3)
    q = arm.configuration(rng.uniform(-0.6, 0.6, arm.nv))
    state = arm.kinematics(q)
    tip = PoseTask(arm, "tip", gain=1.0)
    tip.target = (
        np.array([*(state.tip_position + 0.05), 0.3])
        if kind == "planar"
        else (state.tip_position + 0.05, np.array([0.0, 0.0, 0.0, 1.0]))
    )
    middle = PositionTask(arm, 5, state.points[5] - 0.1, weight=2.0)
    potential = StiffnessPotential(1.0, np.zeros(arm.nv), arm)
    return arm, q, state, [[tip], [middle]], potential


@pytest.mark.parametrize("solver", ["clarabel", "osqp"])
@pytest.mark.parametrize("kind", ["planar", "snake"])
def test_without_active_limits_the_hierarchy_is_the_projection_law(kind, solver, rng):
    arm, _q, state, levels, potential = _scene(kind, rng)
    free = [VelocityLimit(arm, np.full(arm.nv, 1e3))]
    qp = HierarchicalQP(
        arm, levels, potential, free, alpha=0.5, solver=solver, projection_first=False
    )
    law = PriorityProjection(arm, levels, potential, alpha=0.5, epsilon=1e-9)
    qdot = qp.command(state, 0.01)
    assert "QP hierarchy" in qp.status.message  # the QPs ran
    expected = law.command(state)
    assert all(r.damping == 0.0 for r in law.last.levels)
    np.testing.assert_allclose(qdot, expected, atol=1e-6)
    quick = HierarchicalQP(arm, levels, potential, free, alpha=0.5, solver=solver)
    np.testing.assert_allclose(quick.command(state, 0.01), qdot, atol=1e-6)
    assert "projection" in quick.status.message  # no limit binds: the QPs were not needed
    assert qp.status.relaxed == () or (kind == "snake" and qp.status.relaxed == (2,))


def test_speed_limits_hold_and_the_levels_below_give_way_first(rng):
    arm, _q, state, levels, potential = _scene("planar", rng)
    levels[0][0].gain = 20.0
    levels[1][0].gain = 50.0
    limit = np.full(arm.nv, 0.3)
    qp = HierarchicalQP(arm, levels, potential, [VelocityLimit(arm, limit)])
    qdot = qp.command(state, 0.01)
    assert "QP hierarchy" in qp.status.message
    assert np.all(np.abs(qdot) <= limit + 1e-12)
    unlimited = PriorityProjection(arm, levels, potential, epsilon=1e-9).command(state)
    assert np.abs(unlimited).max() > 0.3  # the limits are active
    # Level 1's residual under the limits is its least possible in the box (an oracle QP).
    import qpsolvers

    jac = levels[0][0].compute_jacobian(state)
    xdot = levels[0][0].velocity(state)
    best = qpsolvers.solve_ls(jac, xdot, lb=-limit, ub=limit, solver="clarabel")
    assert qp.status.levels[0].residual <= np.linalg.norm(jac @ best - xdot) + 1e-6
    assert 2 in qp.status.relaxed
    assert "level 2" in qp.status.message


def test_closed_loop_reaches_level_one_and_keeps_the_limits(rng):
    arm = Arm.planar(12, 0.25, velocity=1.0)
    q = arm.configuration(rng.uniform(-0.3, 0.3, arm.nv))
    goal = arm.tip_position(q) + np.array([-0.4, 0.3])
    tip = PositionTask(arm, "tip", goal, gain=5.0)
    middle = PositionTask(arm, 6, 0.9 * arm.points(q)[6], gain=3.0)  # within its reach
    # The stiffness keeps the arm bent as it starts (a straight chain is singular for the
    # midpoint's radial motion).
    bent = StiffnessPotential(1.0, arm.joint_coordinates(q), arm)
    qp = HierarchicalQP(arm, [[tip], [middle]], bent)
    for _ in range(500):
        qdot = qp.step(q, 0.01)
        assert np.all(np.abs(qdot) <= 1.0 + 1e-12)
        q = arm.integrate(q, 0.01 * qdot)
    np.testing.assert_allclose(arm.tip_position(q), goal, atol=1e-6)
    np.testing.assert_allclose(arm.points(q)[6], middle.target, atol=1e-6)
    assert qp.status.relaxed == ()


def test_bad_hierarchies_are_refused():
    arm = Arm.planar(3, 0.5)
    with pytest.raises(ParameterError, match="levels"):
        HierarchicalQP(arm, [])
    with pytest.raises(ParameterError, match="solver"):
        HierarchicalQP(arm, [[PositionTask(arm)]], solver="quadprog")


@pytest.mark.parametrize("seed", range(10))
def test_the_hierarchy_keeps_the_clearance_after_the_step(seed):
    """Seeded scenes: two levels pull a planar arm's tip and midpoint past point and line
    obstacles; every tick's true clearance after the step (the link_distances oracle) stays
    >= min(before, d_s) - 1e-6, as the QP controller's does (docs/qp.md)."""
    from hrqp.electric import link_distances
    from hrqp.obstacles import LineCharge, ObstacleSet, PointCharge
    from hrqp.qp import ClearanceLimit

    rng = np.random.default_rng(seed)
    arm = Arm.planar(10, 0.3, velocity=3.0)
    q = arm.configuration(rng.uniform(-0.3, 0.3, 10))
    points = arm.points(q)
    goal = points[-1] + rng.uniform(-0.8, 0.8, 2)
    centre = 0.5 * (points[-1] + goal) + rng.normal(scale=0.03, size=2)  # in the tip's way
    obstacles = ObstacleSet(
        [
            PointCharge(centre, 1.0, radius=0.03),
            LineCharge(points[6] + [0.0, 0.25], points[6] + [0.3, 0.35], 1.0, radius=0.02),
        ]
    )
    clearance = ClearanceLimit(arm, obstacles, safety_distance=0.05, influence_distance=0.3)
    tip = PositionTask(arm, "tip", goal, gain=20.0)
    middle = PositionTask(arm, 6, points[6] + [0.0, 0.3], gain=10.0)  # into the line
    qp = HierarchicalQP(
        arm, [[tip], [middle]], StiffnessPotential(0.5, arm.joint_coordinates(q), arm),
        [VelocityLimit(arm), clearance],
    )  # fmt: skip

    def lowest(q):  # surface distances, the obstacles' radii taken off
        return float(link_distances(arm.kinematics(q), obstacles).distance.min())

    before = lowest(q)
    for _ in range(150):
        qdot = qp.step(q, 0.01)
        q = arm.integrate(q, 0.01 * qdot)
        after = lowest(q)
        assert after >= min(before, 0.05) - 1e-6
        before = after


def test_an_overflowing_task_gives_a_typed_error_never_a_nan_command():
    """A gain that overflows the task velocity: both laws raise instead of commanding inf/NaN
    (the hierarchy's limit test alone would let NaN through: NaN compares false)."""
    arm = Arm.planar(5, 0.3)
    q = arm.configuration(np.full(5, 0.2))
    task = PositionTask(arm, "tip", arm.tip_position(q) + 100.0, gain=1e308)  # xdot = inf
    with pytest.raises(NonFiniteError, match="not finite"):
        HierarchicalQP(arm, [[task]]).step(q, 0.01)
    with pytest.raises(NonFiniteError, match="not finite"):
        PriorityProjection(arm, [[task]]).step(q, 0.01)
