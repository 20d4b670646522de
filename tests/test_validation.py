"""No input gets past validation: each bad input is a typed error naming the argument.

One test per kind of input that was seen to slip through (a NaN command, a raw third-party or
built-in exception, a crash, or a silent acceptance), with the error type and the argument name
asserted.
"""

from __future__ import annotations

import numpy as np
import pytest

from hrqp import (
    Arm,
    ElectricPotential,
    GradientProjection,
    LineCharge,
    ObstacleSet,
    PointCharge,
    StiffnessPotential,
    errors,
)
from hrqp.qp import (
    AccelerationLimit,
    ClearanceLimit,
    PositionLimit,
    QPController,
    QPStatusCode,
    VelocityLimit,
)


@pytest.fixture
def setup():
    arm = Arm.planar(6)
    q = np.full(6, 0.1)
    return arm, q, StiffnessPotential(1.0, q, arm), arm.tip_position(q)


# ------------------------------------------------------------------ joint limits
def test_nan_position_limits_are_refused(setup):
    arm, *_ = setup
    with pytest.raises(errors.NonFiniteError, match="lower"):
        PositionLimit(arm, lower=np.full(6, np.nan))
    with pytest.raises(errors.NonFiniteError, match="upper"):
        PositionLimit(arm, upper=[np.nan] * 6)


@pytest.mark.parametrize("solver", ["osqp", "clarabel"])
def test_infinite_position_limits_without_speed_limits_give_a_finite_command(setup, solver):
    arm, q, pot, x = setup
    free = PositionLimit(arm, lower=np.full(6, -np.inf), upper=np.full(6, np.inf))
    qp = QPController(arm, pot, solver, [free])
    qdot = qp.step(q, x + [0.05, 0.02], 0.01)
    assert np.isfinite(qdot).all()
    # Nothing binds: the command is eq. 11's (gradient projection's).
    gp = GradientProjection(arm, pot).step(q, x + [0.05, 0.02], 0.01)
    np.testing.assert_allclose(qdot, gp, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize(
    ("make", "name"),
    [
        (lambda arm: VelocityLimit(arm, np.ones(5)), "limit"),
        (lambda arm: AccelerationLimit(arm, np.ones(5)), "limit"),
        (lambda arm: PositionLimit(arm, lower=np.zeros(5)), "lower"),
        (
            lambda arm: ElectricPotential(arm, [PointCharge([1, 1])], link_charge=np.ones(5)),
            "link_charge",
        ),
        (lambda arm: Arm.planar(3, [0.5, 0.5]), "link_length"),
    ],
)
def test_wrong_length_arrays_are_shape_errors(setup, make, name):
    arm, *_ = setup
    with pytest.raises(errors.ShapeError, match=name):
        make(arm)


# ------------------------------------------------------------------ non-numeric input
@pytest.mark.parametrize(
    ("call", "name", "error"),
    [
        (lambda law, q, x: law.step(["a"] * 6, x, 0.01), "q", errors.InputTypeError),
        (lambda law, q, x: law.step(q, "ab", 0.01), "target", errors.InputTypeError),
        (lambda law, q, x: law.step(q, x, 0.01, "ab"), "target_velocity", errors.InputTypeError),
        (lambda law, q, x: law.step(q, x, "0.01"), "dt", errors.InputTypeError),
        (lambda law, q, x: law.step(q, x, True), "dt", errors.InputTypeError),
        (lambda law, q, x: law.step(q + 1j, x, 0.01), "q", errors.InputTypeError),
        (lambda law, q, x: law.step(q, x + 1j, 0.01), "target", errors.InputTypeError),
        (lambda law, q, x: law.step([[0.1] * 3, [0.1] * 2], x, 0.01), "q", errors.ShapeError),
        (lambda law, q, x: law.step(np.full(6, np.nan), x, 0.01), "q", errors.NonFiniteError),
    ],
)
@pytest.mark.parametrize("kind", ["gp", "qp"])
def test_non_numeric_step_inputs_are_typed_errors(setup, call, name, error, kind):
    arm, q, pot, x = setup
    law = GradientProjection(arm, pot) if kind == "gp" else QPController(arm, pot)
    with pytest.raises(error, match=name):
        call(law, q, x)


@pytest.mark.parametrize(
    ("make", "name", "error"),
    [
        (lambda arm, q: StiffnessPotential("abc", q, arm), "K", errors.InputTypeError),
        (lambda arm, q: StiffnessPotential(1 + 1j, q, arm), "K", errors.InputTypeError),
        (lambda arm, q: StiffnessPotential([1j] * 6, q, arm), "K", errors.InputTypeError),
        (lambda arm, q: StiffnessPotential(1.0, ["x"] * 6, arm), "q0", errors.InputTypeError),
        (
            lambda arm, q: GradientProjection(
                arm, StiffnessPotential(1.0, q, arm), null_step_limit="x"
            ),
            "null_step_limit",
            errors.ParameterError,
        ),
        (
            lambda arm, q: GradientProjection(arm, StiffnessPotential(1.0, q, arm), task_gain="1"),
            "task_gain",
            errors.InputTypeError,
        ),
        (lambda arm, q: Arm.planar("3"), "n_links", errors.ParameterError),
        (lambda arm, q: Arm.planar(3, velocity="2"), "velocity", errors.InputTypeError),
        (lambda arm, q: PointCharge([1, 1], charge="1"), "charge", errors.InputTypeError),
        (lambda arm, q: PointCharge(["a", "b"]), "position", errors.InputTypeError),
    ],
)
def test_non_numeric_parameters_are_typed_errors(setup, make, name, error):
    arm, q, *_ = setup
    with pytest.raises(error, match=name):
        make(arm, q)


def test_huge_finite_values_are_not_mistaken_for_inf(setup):
    arm, q, pot, x = setup
    law = GradientProjection(arm, pot)
    # 1e156 squared overflows; the values themselves are finite, so they are accepted.
    np.testing.assert_equal(np.isfinite(arm.joint_coordinates(np.full(6, 1e156))), True)
    qdot = law.step(q, x * 1e-3 + 1e160 * 0, 0.01)
    assert np.isfinite(qdot).all()
    with pytest.raises(errors.NonFiniteError, match="q"):
        law.step(np.r_[np.full(5, 1e200), np.inf], x, 0.01)


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning", "ignore:invalid:RuntimeWarning")
# ------------------------------------------------------------------ overflow and edits in place
def test_gradient_projection_never_returns_a_non_finite_command(setup):
    arm, q, _, x = setup
    huge = GradientProjection(arm, StiffnessPotential(1e308, np.zeros(6), arm))
    with pytest.raises(errors.NonFiniteError, match="not finite"):
        huge.step(q, x + 1.0, 0.01)


@pytest.mark.parametrize(
    "edit",
    [
        lambda pc, lc, obs: pc.position.__setitem__(0, np.nan),
        lambda pc, lc, obs: obs.point_charges.__setitem__(0, np.nan),
        lambda pc, lc, obs: lc.start.__setitem__(0, np.nan),
        lambda pc, lc, obs: obs.seg_radii.__setitem__(0, np.inf),
        lambda pc, lc, obs: obs.point_radii.__setitem__(0, -1.0),
    ],
)
@pytest.mark.parametrize("kind", ["gp", "qp"])
def test_obstacle_state_edited_in_place_is_caught_at_use(setup, edit, kind):
    arm, q, pot, x = setup
    pc, lc = PointCharge([1.0, 1.5]), LineCharge([2.0, -1.0], [2.0, -0.5])
    obs = ObstacleSet([pc, lc])
    field = pot + ElectricPotential(arm, obs)
    if kind == "gp":
        law = GradientProjection(arm, field)
    else:
        limits = [VelocityLimit(arm), PositionLimit(arm), ClearanceLimit(arm, obs)]
        law = QPController(arm, field, "osqp", limits)
    law.step(q, x, 0.01)
    edit(pc, lc, obs)
    with pytest.raises((errors.NonFiniteError, errors.ParameterError), match="obstacle state"):
        law.step(q, x, 0.01)


def test_a_nan_radius_cannot_switch_the_clearance_rows_off(setup):
    arm, q, pot, x = setup
    obs = ObstacleSet([PointCharge([1.0, 1.5], radius=0.1)])
    qp = QPController(
        arm, pot, "osqp", [VelocityLimit(arm), PositionLimit(arm), ClearanceLimit(arm, obs)]
    )
    qp.step(q, x, 0.01)
    obs.point_radii[0] = np.nan
    with pytest.raises(errors.NonFiniteError, match=r"point_radii\[0\]"):
        qp.step(q, x, 0.01)
    with pytest.raises(errors.ParameterError, match="radius"):
        PointCharge([1.0, 1.5], radius=np.nan)


# ------------------------------------------------------------------ the QP's data and settings
@pytest.mark.parametrize("solver", ["osqp", "clarabel"])
def test_a_far_target_is_a_relaxed_task_not_a_solver_exception(setup, solver):
    arm, q, pot, _ = setup
    qp = QPController(arm, pot, solver)
    qdot = qp.step(q, [1e30, 0.0], 0.01)
    assert np.isfinite(qdot).all()
    assert qp.status.code is QPStatusCode.TASK_RELAXED
    assert np.abs(qdot).max() <= arm.velocity_limit.max() + 1e-12


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning", "ignore:invalid:RuntimeWarning")
def test_an_overflowing_task_gain_is_a_typed_error(setup):
    arm, q, pot, x = setup
    qp = QPController(arm, pot, task_gain=1e308)
    with pytest.raises(errors.NonFiniteError, match="task velocity"):
        qp.step(q, x + 10.0, 0.01)


@pytest.mark.parametrize(
    ("solver", "settings"),
    [
        ("osqp", {"max_iter": -1}),
        ("osqp", {"nosuch": 1}),
        ("osqp", {"eps_abs": "tight"}),
        ("clarabel", {"nosuch": 1}),
        ("clarabel", {"max_iter": "many"}),
    ],
)
def test_bad_solver_settings_fail_at_construction(setup, solver, settings):
    arm, _, pot, _ = setup
    with pytest.raises(errors.SolverError, match="rejected solver_settings"):
        QPController(arm, pot, solver, solver_settings=settings)


# ------------------------------------------------------------------ models
def test_long_chains_build_without_a_crash():
    # Pinocchio's URDF parser recurses once per joint; on the default thread stack it
    # overflowed (a segfault) past ~3500 joints.
    arm = Arm.planar(5000, 0.01)
    assert arm.nv == 5000
    np.testing.assert_allclose(arm.tip_position(arm.neutral()), [50.0, 0.0], rtol=1e-12)


MIMIC = """<robot name="m"><link name="base"/><link name="a"/><link name="b"/><link name="tip"/>
<joint name="j1" type="revolute"><parent link="base"/><child link="a"/><axis xyz="0 0 1"/>
  <limit lower="-1" upper="1" velocity="1" effort="1"/></joint>
<joint name="j2" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0.5 0 0"/>
  <axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1" effort="1"/>
  <mimic joint="{master}" multiplier="1"/></joint>
<joint name="t" type="fixed"><parent link="b"/><child link="tip"/><origin xyz="0.5 0 0"/></joint>
</robot>"""

NO_BOUNDS = """<robot name="n"><link name="base"/><link name="a"/><link name="tip"/>
<joint name="j1" type="revolute"><parent link="base"/><child link="a"/><axis xyz="0 0 1"/>
  <limit velocity="1" effort="1"/></joint>
<joint name="t" type="fixed"><parent link="a"/><child link="tip"/><origin xyz="0.5 0 0"/></joint>
</robot>"""


@pytest.mark.parametrize(
    ("master", "words"), [("j1", "mimics joint 'j1'"), ("nosuch", "does not contain")]
)
def test_mimic_joints_on_the_chain_are_refused(master, words):
    with pytest.raises(errors.ModelError, match=words):
        Arm.from_urdf(MIMIC.format(master=master))


def test_a_limit_without_bounds_is_refused_not_frozen():
    with pytest.raises(errors.ModelError, match=r"j1.*lower and upper"):
        Arm.from_urdf(NO_BOUNDS)


def test_a_mimic_joint_off_the_chain_is_locked_like_any_other():
    # A gripper's mimicking finger is off the path to the hand: locked at neutral, no error.
    text = MIMIC.format(master="j1").replace(
        '<child link="tip"/><origin xyz="0.5 0 0"/>', '<child link="tip"/>'
    )
    arm = Arm.from_urdf(text, tip="a")
    assert arm.joint_names == ["j1"]


# ------------------------------------------------------------------ one obstacle, one truth
def test_one_obstacle_list_gives_every_consumer_one_state(setup):
    arm, *_ = setup
    pc = PointCharge([1.0, 1.0])
    shared = [pc]
    field = ElectricPotential(arm, shared)
    rows = ClearanceLimit(arm, shared)
    assert rows.obstacles is field.obstacles
    pc.position = [2.0, 2.0]
    np.testing.assert_array_equal(field.obstacles.points, [[2.0, 2.0]])


def test_an_obstacle_in_two_sets_is_refused(setup):
    arm, *_ = setup
    a, b = PointCharge([1.0, 1.0]), PointCharge([2.0, 1.0])
    ElectricPotential(arm, [a, b])
    with pytest.raises(errors.ParameterError, match="already belongs to an ObstacleSet"):
        ClearanceLimit(arm, [a])  # a part of another set
    with pytest.raises(errors.ParameterError, match="already belongs"):
        ObstacleSet([b])
    with pytest.raises(errors.ParameterError, match="listed twice"):
        ObstacleSet([PointCharge([0, 0])] * 2)


@pytest.mark.parametrize(
    ("value", "ok"),
    [(3, True), (np.int64(5), True), (1, True), (99, True), (0, False), (100, False),
     (True, False), (2.0, False), ("3", False), (None, False)],
)  # fmt: skip
def test_integer_settings_take_whole_numbers_in_range_only(value, ok):
    from hrqp._validation import integer
    from hrqp.errors import ParameterError

    if ok:
        got = integer(value, "slots", 1, 99)
        assert got == value
        assert type(got) is int
    else:
        with pytest.raises(ParameterError, match=r"slots must be an integer in 1\.\.99"):
            integer(value, "slots", 1, 99)
