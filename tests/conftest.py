"""Shared fixtures: URDFs that exercise every joint kind, real arms, a Pinocchio reference."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import qpsolvers

from hrqp import Arm

MIXED_URDF = """<?xml version="1.0"?>
<robot name="mixed">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="d"/>
  <link name="e"/><link name="hand"/>
  <joint name="j1" type="continuous"><parent link="base"/><child link="a"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.3 -0.2 0.5"/><axis xyz="0 0.6 -0.8"/></joint>
  <joint name="j2" type="prismatic"><parent link="a"/><child link="b"/>
    <origin xyz="0.3 0 0.05" rpy="0.1 0.2 0.3"/><axis xyz="0.6 0.8 0"/>
    <limit lower="-0.2" upper="0.4" velocity="0.5" effort="1"/></joint>
  <joint name="j3" type="revolute"><parent link="b"/><child link="c"/>
    <origin xyz="0.3 0.1 0" rpy="-0.4 0 1.0"/><axis xyz="0 1 1"/>
    <limit lower="-1" upper="1" velocity="3" effort="1"/></joint>
  <joint name="fixed_mid" type="fixed"><parent link="c"/><child link="d"/>
    <origin xyz="0.2 0 0" rpy="0 0.3 0"/></joint>
  <joint name="j4" type="revolute"><parent link="d"/><child link="e"/>
    <origin xyz="0.25 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-2" upper="2" velocity="3" effort="1"/></joint>
  <joint name="hand_joint" type="fixed"><parent link="e"/><child link="hand"/>
    <origin xyz="0.15 0.05 -0.02" rpy="0.2 0.1 0"/></joint>
</robot>
"""

# A planar chain whose placements flip the axis (rpy = pi about x) and mix in a prismatic and a
# continuous joint: still planar, exercises the sense s_k = -1 and the slide terms.
PLANAR_MIXED_URDF = """<?xml version="1.0"?>
<robot name="planar_mixed">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="d"/>
  <link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/>
    <origin xyz="0.2 0.1 0.4" rpy="0 0 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" velocity="1" effort="1"/></joint>
  <joint name="j2" type="prismatic"><parent link="a"/><child link="b"/>
    <origin xyz="0.5 0 0" rpy="0 0 -0.2"/><axis xyz="0.8 0.6 0"/>
    <limit lower="-0.1" upper="0.3" velocity="0.2" effort="1"/></joint>
  <joint name="j3" type="revolute"><parent link="b"/><child link="c"/>
    <origin xyz="0.4 0.1 0" rpy="3.141592653589793 0 0.4"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" velocity="1" effort="1"/></joint>
  <joint name="j4" type="continuous"><parent link="c"/><child link="d"/>
    <origin xyz="0.3 -0.1 0"/><axis xyz="0 0 -1"/></joint>
  <joint name="tip_joint" type="fixed"><parent link="d"/><child link="tip"/>
    <origin xyz="0.35 0.05 0"/></joint>
</robot>
"""

BRANCHING_URDF = """<?xml version="1.0"?>
<robot name="gripper">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="palm"/>
  <link name="finger_left"/><link name="finger_right"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" velocity="1" effort="1"/>
  </joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.5 0 0"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" velocity="1" effort="1"/>
  </joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="palm"/>
    <origin xyz="0.5 0 0"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" velocity="1" effort="1"/>
  </joint>
  <joint name="left" type="prismatic"><parent link="palm"/><child link="finger_left"/>
    <origin xyz="0.1 0.02 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" velocity="1" effort="1"/>
  </joint>
  <joint name="right" type="prismatic"><parent link="palm"/><child link="finger_right"/>
    <origin xyz="0.1 -0.02 0"/><axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.04" velocity="1" effort="1"/>
  </joint>
</robot>
"""


class PinocchioReference:
    """Tip position, tip Jacobian and joint-origin positions straight from Pinocchio."""

    def __init__(self, arm: Arm) -> None:
        self.arm = arm
        self.model = arm.model
        self.data = self.model.createData()
        self.tip_id = self.model.getFrameId(arm.tip_frame)

    def world_points(self, q: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        joints = [self.data.oMi[i].translation for i in range(1, self.model.njoints)]
        return np.array([*joints, self.data.oMf[self.tip_id].translation])

    def world_tip_jacobian(self, q: np.ndarray) -> np.ndarray:
        jac = pin.computeFrameJacobian(
            self.model, self.data, q, self.tip_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        return np.asarray(jac)[:3]


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


REAL_ARMS = {
    # name: (URDF under example-robot-data's robots/, tip, a working configuration)
    "panda": ("panda_description/urdf/panda.urdf", "panda_hand", [0, -0.3, 0, -2.2, 0, 2.0, 0.785]),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", None, [0, -0.3, 0, 0.8, 0, 1.1, 0]),
    "pr2": (
        "pr2_description/urdf/pr2.urdf",
        "r_gripper_palm_link",
        [0.1, -0.3, 0.2, -1.0, -1.2, 0.0, -0.5, 0.0],
    ),
}
"""7-DoF arms (the PR2's right arm with its torso lift: 8) whose consecutive joints share
origins, so some of their links have zero length."""


def real_arm(name: str) -> tuple[Arm, np.ndarray]:
    """One of :data:`REAL_ARMS` from example-robot-data, and its configuration."""
    path, tip, theta = REAL_ARMS[name]
    robots = importlib.metadata.distribution("example-robot-data").locate_file(
        "cmeel.prefix/share/example-robot-data/robots"
    )
    arm = Arm.from_urdf(robots / path, tip=tip)
    return arm, arm.configuration(theta)


MINIMAL_SCENARIO = """
dt = 0.01
duration = 1.0
[arm]
kind = "planar"
links = 5
[task]
kind = "hold"
"""
"""The smallest valid scenario file: a 5-link planar arm holding its tip for 1 s."""


def write_scenario(folder: Path, text: str) -> Path:
    """``text`` as the scenario file ``folder/s.toml``."""
    path = folder / "s.toml"
    path.write_text(text)
    return path


PERSISTENT_SOLVERS = ["osqp", "clarabel"]
"""The backends with a persistent workspace."""


def circle_target(x0: np.ndarray, t: float) -> np.ndarray:
    """``x0`` moved along a 0.8 m circle at 0.7 rad/s, ``t`` s in."""
    return x0 + 0.8 * np.array([np.cos(0.7 * t) - 1.0, np.sin(0.7 * t)])


def exact_qp(form):
    """The QP of ``form`` solved by daqp (an exact active-set method) on the dense problem."""
    return qpsolvers.solve_problem(form.problem().dense().to_qpsolvers(sparse=False), "daqp").x


def long_arm_scene(seed: int, n: int = 1000):
    """A seeded clutter scene's arm, start, potential and limits (hrqp.audit.clutter_scene)."""
    from hrqp.audit import clutter_scene

    scene = clutter_scene("planar", n, seed)
    return scene.arm, scene.q0, scene.potential, scene.limits


def qp_tick_data(rng, n=12, k=3):
    """Random data of one tick's QP: Jacobian, task velocity, gradient, box and ``k`` rows."""
    jac = rng.normal(size=(2, n))
    xdot = rng.normal(size=2)
    grad = rng.normal(size=n)
    lower = -rng.uniform(0.05, 0.3, n)
    upper = rng.uniform(0.05, 0.3, n)
    lower[0], upper[0] = -np.inf, np.inf
    rows = rng.normal(size=(k, n))
    rows[-1] = 0.0  # an inactive row
    rows_upper = np.array([0.01, -0.02, np.inf])
    return jac, xdot, grad, lower, upper, rows, rows_upper
