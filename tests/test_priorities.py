"""Strict priorities (hrqp.priorities): an explicit null-space basis (scipy) as the oracle."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import scipy.linalg
from conftest import real_arm

from hrqp.arm import Arm
from hrqp.errors import ParameterError
from hrqp.potentials import StiffnessPotential
from hrqp.priorities import PriorityProjection, prioritized_velocity
from hrqp.tasks import PoseTask, PositionTask


def _oracle(j1, v1, j2, v2):
    """``J1^+ v1 + Z y``, ``y`` the least-norm least squares of level 2 in ``J1``'s null space."""
    base = np.linalg.pinv(j1) @ v1
    null = scipy.linalg.null_space(j1)
    y = np.linalg.lstsq(j2 @ null, v2 - j2 @ base, rcond=None)[0]
    return base + null @ y


@pytest.mark.parametrize("kind", ["planar", "snake"])
def test_two_conflicting_levels_match_the_explicit_null_space_solution(kind, rng):
    # One joint more than the tip task needs: the midpoint's rows cannot all be met.
    arm = Arm.planar(3, 0.3) if kind == "planar" else Arm.snake(4, 0.3)
    q = arm.configuration(rng.uniform(-0.6, 0.6, arm.nv))
    state = arm.kinematics(q)
    tip = PositionTask(arm, "tip", state.tip_position + 0.1, gain=3.0)
    middle = PositionTask(arm, 2, state.points[2] - 0.5, gain=2.0)
    result = prioritized_velocity([[tip], [middle]], state, epsilon=1e-6)  # undamped
    j1, v1 = tip.compute_jacobian(state), tip.velocity(state)
    j2, v2 = middle.compute_jacobian(state), middle.velocity(state)
    assert [level.damping for level in result.levels] == [0.0, 0.0]
    np.testing.assert_allclose(j1 @ result.qdot, v1, atol=1e-9)  # level 1 met exactly
    np.testing.assert_allclose(result.qdot, _oracle(j1, v1, j2, v2), atol=1e-9)
    assert result.levels[1].residual > 0.1  # the conflict is real: level 2 is not met
    assert result.relaxed() == (2,)


def test_the_potential_acts_in_the_null_space_of_all_levels(rng):
    arm = Arm.snake(12, 0.25)
    q = arm.configuration(rng.uniform(-0.5, 0.5, arm.nv))
    state = arm.kinematics(q)
    tip = PoseTask(arm, "tip", pin.SE3(pin.exp3(rng.normal(size=3) * 0.2), np.ones(3)))
    middle = PositionTask(arm, 6, np.zeros(3), weight=2.0)
    potential = StiffnessPotential(1.5, np.zeros(arm.nv), arm)
    law = PriorityProjection(arm, [[tip], [middle]], potential, alpha=0.7)
    qdot = law.command(state)
    stacked = np.vstack([tip.compute_jacobian(state), middle.compute_jacobian(state)])
    null = scipy.linalg.null_space(stacked)
    tasks_only = prioritized_velocity([[tip], [middle]], state).qdot
    grad = potential.gradient(state)
    np.testing.assert_allclose(qdot, tasks_only - 0.7 * null @ (null.T @ grad), atol=1e-9)
    assert [r.sigma_min > 0 for r in law.last.levels] == [True, True]


def test_pose_tracking_on_a_7dof_arm_converges_in_closed_loop():
    arm, q = real_arm("panda")
    state = arm.kinematics(q)
    start = arm.frame_pose(arm.frame("tip"), state)
    goal = pin.SE3(pin.exp3(np.array([0.2, -0.1, 0.3])) @ start.rotation, start.position + 0.1)
    task = PoseTask(arm, "tip", goal, gain=10.0)
    law = PriorityProjection(arm, [[task]])
    for _ in range(300):
        q = arm.integrate(q, 0.01 * law.step(q, 0.01))
    error = task.compute_error(arm.kinematics(q))
    assert np.linalg.norm(error[:3]) < 1e-6
    assert np.linalg.norm(error[3:]) < 1e-6


def test_a_level_near_a_singularity_gets_a_bounded_damped_command():
    """A nearly straight planar arm asked to stretch further: the radial direction's singular
    value is about 1e-5, and the undamped pseudo-inverse would ask for ~1e5 rad/s."""
    arm = Arm.planar(4, 0.5)
    state = arm.kinematics(arm.configuration([0.0, 1e-5, 0.0, 0.0]))
    task = PositionTask(arm, "tip", [3.0, 1e-3], gain=5.0)
    result = prioritized_velocity([[task]], state)
    assert 0.0 < result.levels[0].sigma_min < 1e-4
    assert result.levels[0].damping > 0.0
    assert np.all(np.isfinite(result.qdot))
    assert np.abs(result.qdot).max() < 1e3
    undamped = prioritized_velocity([[task]], state, epsilon=1e-12)
    assert np.abs(undamped.qdot).max() > 1e4


def test_bad_levels_are_refused():
    arm = Arm.planar(3, 0.5)
    with pytest.raises(ParameterError, match="levels"):
        PriorityProjection(arm, [])
    with pytest.raises(ParameterError, match="levels"):
        PriorityProjection(arm, [[PositionTask(arm)], []])


def test_pose_tracking_on_the_panda_matches_pink_along_a_closed_path():
    """pink's FrameTask (same weights; its gain per step is ours times dt) and this law trace
    the same tip poses along a closed path (a 5 cm circle, the hand turning back and forth)."""
    import pink
    from pink.tasks import FrameTask

    arm, q0 = real_arm("panda")
    dt, steps = 0.01, 400
    start = arm.frame_pose(arm.frame("tip"), arm.kinematics(q0))

    def target(t: float) -> pin.SE3:
        phase = 2 * np.pi * t / 4.0
        turn = pin.exp3(np.array([0.0, 0.0, 0.2 * np.sin(phase)]))
        offset = 0.05 * np.array([np.cos(phase) - 1.0, np.sin(phase), 0.0])
        return pin.SE3(turn @ start.rotation, start.position + offset)

    configuration = pink.Configuration(arm.model, arm.model.createData(), q0.copy())
    frame_task = FrameTask(arm.tip_frame, position_cost=1.0, orientation_cost=1.0, gain=0.5)
    task = PoseTask(arm, "tip", target(0.0), gain=0.5 / dt)
    law = PriorityProjection(arm, [[task]], epsilon=1e-9)
    q_pink, q = q0.copy(), q0.copy()
    worst_position = worst_rotation = 0.0
    for i in range(steps):
        frame_task.set_target(target(i * dt))
        velocity = pink.solve_ik(configuration, [frame_task], dt, solver="daqp")
        q_pink = pin.integrate(arm.model, q_pink, velocity * dt)
        configuration.update(q_pink)
        theirs = configuration.get_transform_frame_to_world(arm.tip_frame)
        task.target = target(i * dt)
        q = arm.integrate(q, dt * law.step(q, dt))
        ours = arm.frame_pose(arm.frame("tip"), arm.kinematics(q))
        worst_position = max(worst_position, np.linalg.norm(ours.position - theirs.translation))
        turn = pin.log3(ours.rotation @ theirs.rotation.T)
        worst_rotation = max(worst_rotation, np.linalg.norm(turn))
    assert worst_position < 1e-4
    assert worst_rotation < 1e-3


def _wrist_urdf() -> str:
    """A z-y-z wrist (gimbal lock at the middle joint's zero) with a 10 cm tool."""

    def joint(name: str, parent: str, child: str, axis: str) -> str:
        return (
            f'<joint name="{name}" type="revolute"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="{axis}"/>'
            '<limit lower="-3" upper="3" effort="1" velocity="2"/></joint>'
        )

    return (
        '<robot name="wrist"><link name="base"/><link name="a"/><link name="b"/>'
        '<link name="c"/><link name="tool"/>'
        + joint("j1", "base", "a", "0 0 1")
        + joint("j2", "a", "b", "0 1 0")
        + joint("j3", "b", "c", "0 0 1")
        + '<joint name="t" type="fixed"><parent link="c"/><child link="tool"/>'
        '<origin xyz="0 0 0.1" rpy="0 0 0"/></joint></robot>'
    )


def test_an_orientation_task_at_a_wrist_singularity_gets_a_bounded_command():
    """The wrist 1e-5 rad from gimbal lock, asked to turn about the axis it has lost: the
    damped command stays below 1 rad/s where the undamped one asks for ~1e5 rad/s."""
    arm = Arm.from_urdf(_wrist_urdf(), tip="tool")
    state = arm.kinematics(arm.configuration([0.3, 1e-5, -0.2]))
    pose = arm.frame_pose(arm.frame("tip"), state)
    lost = np.cross([0.0, 0.0, 1.0], pose.rotation @ [0.0, 1.0, 0.0])
    goal = pin.SE3(pin.exp3(0.2 * lost) @ pose.rotation, pose.position)
    task = PoseTask(arm, "tip", goal, gain=5.0, position_weight=1e-6)
    damped = prioritized_velocity([[task]], state)
    assert damped.levels[0].sigma_min < 1e-4
    assert damped.levels[0].damping > 0.0
    assert np.abs(damped.qdot).max() < 1.0
    assert damped.relaxed() == (1,)  # and the status says the level is not met
    undamped = prioritized_velocity([[task]], state, epsilon=1e-12)
    assert np.abs(undamped.qdot).max() > 1e4
