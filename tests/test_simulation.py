"""The one closed loop (hrqp.simulation): its order of events, its stopping rule, its records."""

from __future__ import annotations

import numpy as np
import pytest

from hrqp import Arm, GradientProjection, StiffnessPotential, errors
from hrqp.simulation import Trajectory, rollout, run_loop


class _Scripted:
    """A controller that logs its calls and commands a fixed speed."""

    def __init__(self, arm: Arm, log: list) -> None:
        self.arm, self.log, self.status = arm, log, None

    def step(self, q, target, dt, target_velocity=None):
        self.log.append(("step", round(float(target[0]), 6)))
        return np.full(self.arm.nv, 0.5)


class _Log:
    def __init__(self, log: list) -> None:
        self.log = log

    def record(self, sample) -> None:
        self.log.append(("record", sample.index, sample.qdot is None))


def test_events_come_in_order_and_the_last_sample_has_no_command():
    arm, log = Arm.planar(3), []
    end = run_loop(
        _Scripted(arm, log),
        np.zeros(3),
        lambda t: (np.array([t, 0.0]), None),
        0.1,
        2,
        recorders=[_Log(log)],
        before_tick=lambda t: log.append(("world", round(t, 6))),
    )
    assert log == [
        ("world", 0.0), ("step", 0.0), ("record", 0, False),
        ("world", 0.1), ("step", 0.1), ("record", 1, False),
        ("world", 0.2), ("record", 2, True),
    ]  # fmt: skip
    assert end.ticks == 2
    assert not end.stopped
    np.testing.assert_allclose(end.q, 2 * 0.1 * 0.5)  # explicit Euler, two ticks


def test_until_ends_the_run_before_the_command_is_applied():
    arm, log = Arm.planar(3), []
    end = run_loop(
        _Scripted(arm, log),
        np.zeros(3),
        lambda t: (np.zeros(2), None),
        0.1,
        10,
        until=lambda sample: sample.index == 3,
    )
    assert end.stopped
    assert end.ticks == 4  # the commands of samples 0..3 were computed
    np.testing.assert_allclose(end.q, 3 * 0.1 * 0.5)  # ... and three of them applied


def test_rollout_is_the_loop_with_its_time_series():
    arm = Arm.planar(5, 0.4)
    q0 = np.full(5, 0.2)
    law = GradientProjection(arm, StiffnessPotential(1.0, q0, arm))
    target = arm.tip_position(q0) + [0.05, 0.02]
    run = rollout(law, q0, lambda t: (target, None), 0.01, 30)
    assert run.q.shape == (31, 5)
    assert run.qdot.shape == (30, 5)
    assert run.tick_seconds.shape == (30,)
    np.testing.assert_allclose(run.t, 0.01 * np.arange(31))
    for i in range(30):  # each row is the Euler step of the one before (the oracle)
        np.testing.assert_allclose(run.q[i + 1], arm.integrate(run.q[i], 0.01 * run.qdot[i]))
    np.testing.assert_allclose(run.tip, [arm.tip_position(q) for q in run.q], atol=1e-12)


def test_trajectory_of_an_empty_run_keeps_its_shapes():
    traj = Trajectory()
    arm, log = Arm.planar(2), []
    run_loop(_Scripted(arm, log), np.zeros(2), lambda t: (np.zeros(2), None), 0.1, 0,
             recorders=[traj])  # fmt: skip
    run = traj.rollout(arm.nv)
    assert run.q.shape == (1, 2)
    assert run.qdot.shape == (0, 2)


@pytest.mark.parametrize(
    ("dt", "steps", "q0", "named"),
    [(-0.1, 3, np.zeros(2), "dt"), (0.1, -1, np.zeros(2), "steps"),
     (0.1, 2.5, np.zeros(2), "steps"), (0.1, 3, np.zeros(3), "q0"),
     (0.1, 3, [np.nan, 0.0], "q0")],
)  # fmt: skip
def test_bad_loop_input_is_a_typed_error_naming_the_argument(dt, steps, q0, named):
    arm = Arm.planar(2)
    with pytest.raises(errors.HrqpError, match=named):
        run_loop(_Scripted(arm, []), q0, lambda t: (np.zeros(2), None), dt, steps)
