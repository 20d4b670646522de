"""Frames fixed to the chain (hrqp.frames, Arm.frame), against Pinocchio's frame placements."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import real_arm

from hrqp.arm import Arm
from hrqp.errors import ShapeError, UnknownFrameError


def _pinocchio_pose(arm: Arm, q: np.ndarray, frame_name: str):
    model = arm.model
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    fid = model.getFrameId(frame_name)
    jac = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    return data.oMf[fid], np.asarray(jac)


@pytest.mark.parametrize("name", ["panda", "xarm7", "pr2"])
def test_frame_poses_and_jacobians_match_pinocchio_on_real_arms(name, rng):
    arm, q0 = real_arm(name)
    names = [f.name for f in arm.model.frames if f.parentJoint > 0]
    for _trial in range(3):
        q = arm.configuration(arm.joint_coordinates(q0) + 0.3 * rng.normal(size=arm.nv))
        state = arm.kinematics(q)
        for frame_name in names[:: max(1, len(names) // 6)] + [arm.tip_frame]:
            pose = arm.frame_pose(arm.frame(frame_name), state)
            placement, jac = _pinocchio_pose(arm, q, frame_name)
            np.testing.assert_allclose(pose.rotation, placement.rotation, atol=1e-12)
            np.testing.assert_allclose(pose.position, placement.translation, atol=1e-12)
            np.testing.assert_allclose(pose.jacobian, jac, atol=1e-12)


def test_a_chain_point_frame_is_the_chain_point_and_the_tip_the_tip(rng):
    arm = Arm.snake(12, 0.2)
    state = arm.kinematics(arm.configuration(rng.uniform(-0.5, 0.5, arm.nv)))
    for k in (0, 5, 11, 12):
        pose = arm.frame_pose(arm.frame(k), state)
        np.testing.assert_allclose(pose.position, arm.to_world(state.points[k]), atol=1e-12)
    tip = arm.frame_pose(arm.frame("tip"), state)
    np.testing.assert_allclose(tip.jacobian[:3], state.tip_jacobian(), atol=1e-12)


def test_an_offset_is_a_point_fixed_in_the_frames_axes(rng):
    arm = Arm.snake(6, 0.3)
    state = arm.kinematics(arm.configuration(rng.uniform(-0.5, 0.5, arm.nv)))
    plain = arm.frame_pose(arm.frame(3), state)
    shifted = arm.frame_pose(arm.frame(3, offset=[0.1, -0.2, 0.05]), state)
    np.testing.assert_allclose(
        shifted.position, plain.position + plain.rotation @ [0.1, -0.2, 0.05], atol=1e-12
    )


def test_bad_frames_get_typed_errors_naming_the_argument():
    arm = Arm.snake(4, 0.3)
    with pytest.raises(UnknownFrameError, match="no_such"):
        arm.frame("no_such")
    with pytest.raises(UnknownFrameError, match="chain point 9"):
        arm.frame(9)
    with pytest.raises(UnknownFrameError, match="frame must be"):
        arm.frame(1.5)
    with pytest.raises(ShapeError, match="offset"):
        arm.frame(2, offset=[1.0, 2.0])


@pytest.mark.parametrize("make", [Arm.planar, Arm.snake])
def test_the_walk_and_the_forward_passs_rotations_give_the_same_frames(make, rng):
    """Two implementations: the planar kernel walks the joints, the spatial one reads the
    forward pass's rotations; both against Pinocchio, and against each other in space."""
    from hrqp.frames import frame_pose

    arm = make(9, 0.3)
    q = arm.configuration(rng.uniform(-0.8, 0.8, arm.nv))
    state = arm.kinematics(q)
    model, data = arm.model, arm.model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    for k in (0, 4, arm.nv):
        frame = arm.frame(k, offset=[0.05, 0.02, -0.01])
        pose = arm.frame_pose(frame, state)
        parent = pin.SE3(frame.rotation, frame.translation)
        expected = data.oMi[frame.joint + 1] * parent
        np.testing.assert_allclose(pose.rotation, expected.rotation, atol=1e-12)
        np.testing.assert_allclose(pose.position, expected.translation, atol=1e-12)
        walked = frame_pose(
            frame,
            state.theta,
            np.array([model.jointPlacements[i].rotation for i in range(1, model.njoints)]),
            np.array([model.jointPlacements[i].translation for i in range(1, model.njoints)]),
            np.array([_axis(model.joints[i]) for i in range(1, model.njoints)]),
            np.ones(arm.nv, dtype=bool),
        )
        np.testing.assert_allclose(walked.jacobian, pose.jacobian, atol=1e-12)
        np.testing.assert_allclose(walked.rotation, pose.rotation, atol=1e-12)


def _axis(joint) -> np.ndarray:
    """A revolute joint's unit axis in its own frame (Pinocchio's RX/RY/RZ or unaligned)."""
    name = joint.shortname()
    if name.startswith("JointModelR") and name[-1] in "XYZ" and "Unaligned" not in name:
        return np.eye(3)["XYZ".index(name[-1])]
    return np.asarray(joint.axis, dtype=float)
