"""Each bad input raises its typed error, never a NaN command."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import BRANCHING_URDF

from hrqp import (
    Arm,
    ElectricPotential,
    GradientProjection,
    ImpedanceExtrapolation,
    PointCharge,
    StiffnessPotential,
    errors,
)
from hrqp.potentials import Field

FLOATING = """<robot name="f"><link name="world"/><link name="body"/><link name="l"/>
<joint name="free" type="floating"><parent link="world"/><child link="body"/></joint>
<joint name="j" type="revolute"><parent link="body"/><child link="l"/><axis xyz="0 0 1"/>
<limit lower="-1" upper="1" velocity="1" effort="1"/></joint></robot>"""

NO_JOINTS = """<robot name="n"><link name="base"/><link name="tip"/>
<joint name="t" type="fixed"><parent link="base"/><child link="tip"/></joint></robot>"""


@pytest.mark.parametrize(
    ("source", "error"),
    [
        ("/nonexistent/arm.urdf", errors.URDFError),
        ("<robot name='x'><link name='a'>", errors.URDFError),  # malformed XML
        ("<robt name='x'/>", errors.URDFError),  # not a robot
        (FLOATING, errors.ModelError),
        (NO_JOINTS, errors.ModelError),
        (BRANCHING_URDF, errors.ModelError),  # branching without tip
    ],
)
def test_bad_urdf(source, error):
    with pytest.raises(error):
        Arm.from_urdf(source)


def test_unknown_tip():
    with pytest.raises(errors.UnknownFrameError, match="no_such_link"):
        Arm.from_urdf(BRANCHING_URDF, tip="no_such_link")


def test_errors_are_also_builtin_errors():
    assert issubclass(errors.URDFError, ValueError)
    assert issubclass(errors.ShapeError, errors.HrqpError)


def test_task_dim_override_errors():
    with pytest.raises(errors.ParameterError):
        Arm.snake(4).__class__.from_urdf(Arm.snake(4).urdf, task_dim=2)
    with pytest.raises(errors.ParameterError):
        Arm.from_urdf(Arm.planar(3).urdf, task_dim=4)


@pytest.mark.parametrize(
    ("k", "error"),
    [
        (np.array([1.0, -1.0, 1.0]), errors.ParameterError),
        (np.array([[1.0, 2.0, 0], [2.0, 1.0, 0], [0, 0, 1]]), errors.ParameterError),  # indefinite
        (np.array([[1.0, 0.5, 0], [0.0, 1.0, 0], [0, 0, 1]]), errors.ParameterError),  # asymmetric
        (np.ones(4), errors.ShapeError),
        (np.eye(2), errors.ShapeError),
        (np.array([1.0, np.nan, 1.0]), errors.ParameterError),
    ],
)
def test_bad_stiffness(k, error):
    with pytest.raises(error):
        StiffnessPotential(k, np.zeros(3))


def test_bad_law_inputs():
    arm = Arm.planar(4)
    law = GradientProjection(arm, StiffnessPotential(1.0, np.zeros(4)))
    q, x = np.zeros(4), np.array([1.0, 0.5])
    with pytest.raises(errors.NonFiniteError):
        law.step(np.array([0, np.nan, 0, 0]), x, 0.01)
    with pytest.raises(errors.NonFiniteError):
        law.step(q, np.array([np.inf, 0]), 0.01)
    with pytest.raises(errors.ShapeError):
        law.step(np.zeros(3), x, 0.01)
    with pytest.raises(errors.ShapeError):
        law.step(q, np.zeros(3), 0.01)
    with pytest.raises(errors.ParameterError):
        law.step(q, x, 0.0)
    with pytest.raises(errors.ParameterError):
        law.step(q, x, float("nan"))
    with pytest.raises(errors.ParameterError):
        GradientProjection(arm, StiffnessPotential(1.0, np.zeros(4)), null_gain=-1.0)
    with pytest.raises(errors.ShapeError):
        GradientProjection(arm, StiffnessPotential(1.0, np.zeros(5)))
    with pytest.raises(errors.ShapeError):
        Field([StiffnessPotential(1.0, np.zeros(4)), StiffnessPotential(1.0, np.zeros(5))])
    with pytest.raises(errors.ShapeError):
        arm.joint_torques(q, np.zeros((4, 2)))


def test_singular_configuration_gives_finite_command():
    arm = Arm.planar(6)
    law = GradientProjection(arm, StiffnessPotential(1.0, np.zeros(6)))
    # Fully stretched arm, target beyond reach: J J^T is singular; the damped inverse copes.
    qdot = law.step(np.zeros(6), np.array([4.0, 0.0]), 0.01)
    assert np.isfinite(qdot).all()


def test_impedance_needs_a_declared_hessian():
    arm = Arm.planar(3)
    field = ElectricPotential(arm, [PointCharge([1.0, 1.0])])
    assert not field.has_hessian
    assert not (StiffnessPotential(1.0, np.zeros(3)) + field).has_hessian
    with pytest.raises(errors.ParameterError, match="potential"):
        ImpedanceExtrapolation(arm, field)
    with pytest.raises(errors.ParameterError, match="no closed-form Hessian"):
        field.hessian(arm.kinematics(np.zeros(3)))
    both = StiffnessPotential(1.0, np.zeros(3)) + StiffnessPotential(2.0, np.zeros(3))
    assert both.has_hessian
    np.testing.assert_allclose(both.hessian(arm.kinematics(np.zeros(3))), 3.0 * np.eye(3))


@pytest.mark.parametrize("kind", ["planar", "snake"])
def test_undamped_law_at_an_exact_singularity_stays_finite(kind):
    arm = Arm.planar(5) if kind == "planar" else Arm.snake(5)
    law = GradientProjection(arm, StiffnessPotential(1.0, np.zeros(5)), damping=0.0)
    q = np.zeros(5)  # fully stretched: J J^T is exactly singular
    target = arm.tip_position(q) + (0.5 if kind == "planar" else 0.3)
    qdot = law.step(q, target, 0.01)
    assert np.isfinite(qdot).all()
    # The reachable part of the task (sideways) is still tracked: J qdot is the projection.
    jac = arm.tip_jacobian(q)
    xdot = law.task_gain * (target - arm.tip_position(q))
    achieved = jac @ qdot
    np.testing.assert_allclose(achieved, jac @ np.linalg.pinv(jac) @ xdot, atol=1e-9)


def test_impedance_extrapolation_at_a_singularity_stays_finite():
    arm = Arm.planar(4)
    law = ImpedanceExtrapolation(arm, StiffnessPotential(1.0, np.zeros(4)))
    q = np.zeros(4)  # stretched: J J^T singular
    qdot = law.step(q, arm.tip_position(q) + [0.0, 0.2], 0.01)
    assert np.isfinite(qdot).all()
