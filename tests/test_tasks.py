"""Tasks on any frame (hrqp.frames, hrqp.tasks): Pinocchio, finite differences and log3 oracles."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import real_arm

from hrqp.arm import Arm
from hrqp.errors import NonFiniteError, ParameterError, ShapeError
from hrqp.tasks import PoseTask, PositionTask, pose_target


def _finite_difference(arm, q, value, h=1e-6):
    theta = arm.joint_coordinates(q)
    columns = []
    for j in range(arm.nv):
        step = np.zeros(arm.nv)
        step[j] = h
        plus = value(arm.kinematics(arm.configuration(theta + step)))
        minus = value(arm.kinematics(arm.configuration(theta - step)))
        columns.append((plus - minus) / (2 * h))
    return np.array(columns).T


@pytest.mark.parametrize("kind", ["planar", "snake"])
def test_position_task_jacobian_is_the_derivative_of_its_error(kind, rng):
    arm = Arm.planar(9, 0.3) if kind == "planar" else Arm.snake(9, 0.3)
    q = arm.configuration(rng.uniform(-0.8, 0.8, arm.nv))
    for frame in (arm.frame(4, offset=[0.1, 0.05, 0.0]), arm.frame("tip"), arm.frame(2)):
        task = PositionTask(arm, frame, target=rng.normal(size=arm.task_dim))
        numeric = -_finite_difference(arm, q, task.compute_error)
        np.testing.assert_allclose(task.compute_jacobian(arm.kinematics(q)), numeric, atol=1e-8)


@pytest.mark.parametrize("kind", ["planar", "snake"])
def test_pose_task_jacobian_is_the_derivative_of_its_pose(kind, rng):
    """Position and heading rows: minus the error's derivative. Orientation rows in space:
    the world angular velocity, d/de log3(R(q + e dq) R(q)^T) at e = 0 (Pinocchio's log3)."""
    arm = Arm.planar(8, 0.3) if kind == "planar" else Arm.snake(8, 0.3)
    q = arm.configuration(rng.uniform(-0.8, 0.8, arm.nv))
    state = arm.kinematics(q)
    task = PoseTask(arm, arm.frame(6), gain=2.0)
    jac = task.compute_jacobian(state)
    if kind == "planar":
        numeric = -_finite_difference(arm, q, task.compute_error)
        np.testing.assert_allclose(jac, numeric, atol=1e-8)
        return
    here = arm.frame_pose(task.frame, state).rotation
    linear = _finite_difference(arm, q, lambda s: arm.frame_pose(task.frame, s).position)
    angular = _finite_difference(
        arm, q, lambda s: pin.log3(arm.frame_pose(task.frame, s).rotation @ here.T)
    )
    np.testing.assert_allclose(jac[:3], linear, atol=1e-8)
    np.testing.assert_allclose(jac[3:], angular, atol=1e-8)


def test_pose_error_is_the_world_rotation_vector_from_pinocchio_log3(rng):
    arm, q = real_arm("panda")
    state = arm.kinematics(q)
    current = arm.frame_pose(arm.frame("tip"), state)
    goal = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3))
    task = PoseTask(arm, "tip", goal)
    error = task.compute_error(state)
    np.testing.assert_allclose(error[:3], goal.translation - current.position, atol=1e-12)
    world = pin.log3(goal.rotation @ current.rotation.T)
    np.testing.assert_allclose(error[3:], world, atol=1e-12)
    # World convention: rotating the current frame by exp(error) about world axes gives R*.
    np.testing.assert_allclose(pin.exp3(error[3:]) @ current.rotation, goal.rotation, atol=1e-9)
    # The same target as a 4x4 matrix and as (position, quaternion xyzw).
    quat = pin.Quaternion(goal.rotation).coeffs()
    for same in (goal.homogeneous, (goal.translation, quat)):
        task.target = same
        np.testing.assert_allclose(task.compute_error(state), error, atol=1e-12)


def test_planar_heading_error_wraps_to_the_short_way():
    arm = Arm.planar(3, 0.5)
    state = arm.kinematics(arm.configuration([0.0, 0.0, 0.0]))
    task = PoseTask(arm, "tip", [1.5, 0.0, np.pi - 0.1])
    assert task.compute_error(state)[2] == pytest.approx(np.pi - 0.1)
    task.target = [1.5, 0.0, -np.pi + 0.1 - 2 * np.pi]
    assert task.compute_error(state)[2] == pytest.approx(-np.pi + 0.1)


def test_bad_targets_and_weights_get_typed_errors_naming_the_argument():
    arm = Arm.snake(4, 0.3)
    task = PositionTask(arm, "tip")
    with pytest.raises(NonFiniteError, match="target"):
        task.target = [np.nan, 0.0, 0.0]  # checked when assigned, not only at construction
    pose = PoseTask(arm, "tip")
    with pytest.raises(NonFiniteError, match="target"):
        pose.target = ([np.inf, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
    with pytest.raises(ShapeError, match="4x4"):
        pose_target(np.eye(3))
    with pytest.raises(ParameterError, match="rotation"):
        pose_target(2 * np.eye(4))
    with pytest.raises(ParameterError, match="quaternion"):
        pose_target(([0, 0, 0], [0, 0, 0, 0]))
    with pytest.raises(ShapeError, match="target"):
        PositionTask(arm, "tip", target=[1.0, 2.0])
    with pytest.raises(ParameterError, match="weight"):
        PoseTask(arm, "tip", position_weight=-1.0)
