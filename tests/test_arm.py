"""URDF-driven arm configuration (Arm.from_urdf's root and locked): the full model as oracle."""

from __future__ import annotations

import importlib.metadata

import numpy as np
import pinocchio as pin
import pytest
from conftest import write_scenario

from hrqp.arm import Arm
from hrqp.errors import ParameterError, UnknownFrameError
from hrqp.scenarios import build, load_scenario

ROBOTS = importlib.metadata.distribution("example-robot-data").locate_file(
    "cmeel.prefix/share/example-robot-data/robots"
)
PR2 = ROBOTS / "pr2_description/urdf/pr2.urdf"
RIGHT_ARM = [
    "r_shoulder_pan_joint",
    "r_shoulder_lift_joint",
    "r_upper_arm_roll_joint",
    "r_elbow_flex_joint",
    "r_forearm_roll_joint",
    "r_wrist_flex_joint",
    "r_wrist_roll_joint",
]


def _full_model_tip(theta: np.ndarray, torso: float) -> pin.SE3:
    """The PR2's palm in the full model, the right arm at ``theta``, the torso at ``torso``."""
    model = pin.buildModelFromUrdf(str(PR2))
    data = model.createData()
    q = pin.neutral(model)
    for name, value in [*zip(RIGHT_ARM, theta, strict=True), ("torso_lift_joint", torso)]:
        joint = model.joints[model.getJointId(name)]
        if joint.nq == 2:
            q[joint.idx_q : joint.idx_q + 2] = np.cos(value), np.sin(value)
        else:
            q[joint.idx_q] = value
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[model.getFrameId("r_gripper_palm_link")]


def test_the_pr2_right_arm_from_its_shoulder_with_the_torso_locked_is_7_dof(rng):
    arm = Arm.from_urdf(
        PR2,
        tip="r_gripper_palm_link",
        root="r_shoulder_pan_link",
        locked={"torso_lift_joint": 0.168},
    )
    assert arm.joint_names == RIGHT_ARM
    for _ in range(3):
        theta = rng.uniform(-0.5, 0.5, 7)
        pose = arm.frame_pose(arm.frame("tip"), arm.kinematics(arm.configuration(theta)))
        full = _full_model_tip(theta, 0.168)
        np.testing.assert_allclose(pose.position, full.translation, atol=1e-12)
        np.testing.assert_allclose(pose.rotation, full.rotation, atol=1e-12)
    unlocked = Arm.from_urdf(PR2, tip="r_gripper_palm_link")
    assert "torso_lift_joint" in unlocked.joint_names  # without locked: 8 joints


def test_a_locked_joint_on_the_path_is_held_at_its_value(rng):
    arm = Arm.from_urdf(PR2, tip="r_gripper_palm_link", locked={"r_elbow_flex_joint": -1.0})
    assert "r_elbow_flex_joint" not in arm.joint_names
    assert arm.nv == 7  # the torso and six arm joints
    theta = rng.uniform(-0.4, 0.4, 7)
    names = dict(zip(arm.joint_names, theta, strict=True))
    full_theta = np.array([names.get(n, -1.0) for n in RIGHT_ARM])
    pose = arm.frame_pose(arm.frame("tip"), arm.kinematics(arm.configuration(theta)))
    full = _full_model_tip(full_theta, names["torso_lift_joint"])
    np.testing.assert_allclose(pose.position, full.translation, atol=1e-12)


def test_bad_roots_and_locked_joints_get_typed_errors_naming_them():
    with pytest.raises(UnknownFrameError, match="root"):
        Arm.from_urdf(PR2, tip="r_gripper_palm_link", root="no_link")
    with pytest.raises(ParameterError, match="not on the path"):
        Arm.from_urdf(PR2, tip="r_gripper_palm_link", root="l_shoulder_pan_link")
    with pytest.raises(ParameterError, match="no joint named 'nope'"):
        Arm.from_urdf(PR2, tip="r_gripper_palm_link", locked={"nope": 0.0})
    with pytest.raises(ParameterError, match="outside the joint's limits"):
        Arm.from_urdf(PR2, tip="r_gripper_palm_link", locked={"torso_lift_joint": 5.0})
    with pytest.raises(ParameterError, match="finite"):
        Arm.from_urdf(PR2, tip="r_gripper_palm_link", locked={"torso_lift_joint": np.nan})


def test_a_scenario_file_sets_the_root_and_the_locked_joints(tmp_path):
    text = f"""
dt = 0.01
duration = 0.05
[arm]
kind = "urdf"
urdf = "{PR2.as_posix()}"
tip = "r_gripper_palm_link"
root = "r_shoulder_pan_link"
locked = {{ torso_lift_joint = 0.168 }}
[task]
kind = "hold"
"""
    built = build(load_scenario(write_scenario(tmp_path, text)))
    assert built.arm.joint_names == RIGHT_ARM
