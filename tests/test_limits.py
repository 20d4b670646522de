"""Box limits (hrqp.qp.limits): priorities and the combined box, every limit alike."""

from __future__ import annotations

import numpy as np
import pytest

from hrqp import Arm, StiffnessPotential
from hrqp.qp import (
    AccelerationLimit,
    PositionLimit,
    QPController,
    VelocityLimit,
    combine_bounds,
)


def test_combine_bounds_priorities():
    vel = (np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0]))
    pos = (np.array([-5.0, -30.0, 0.2]), np.array([5.0, -20.0, 0.5]))  # joint 1 far outside
    acc = (np.array([0.9, -0.1, -0.1]), np.array([1.5, 0.1, 0.1]))
    lo, hi = combine_bounds([vel, pos, acc])
    np.testing.assert_array_equal(lo, [0.9, -1.0, 0.2])
    np.testing.assert_array_equal(hi, [1.0, -1.0, 0.2])


@pytest.mark.parametrize("speed", [0.5, np.inf])
def test_every_box_limit_writes_the_combined_box(speed, rng):
    # The contract of BoxLimit.write_bounds (each limit narrows the box of the limits before
    # it); combine_bounds of compute_bounds (intersect, pin where empty) is the oracle. Joints
    # inside, near and far outside their limits, continuous joints, several tick lengths.
    n = 40
    arm = Arm.planar(n, 0.1, lower=-1.0, upper=1.0, velocity=2.0)
    lower, upper = np.full(n, -1.0), np.full(n, 1.0)
    lower[:4], upper[:4] = -np.inf, np.inf  # continuous joints
    limit = np.full(n, 0.5)
    limit[::3] = speed  # some joints without (or with the same) speed limit
    vel, pos = VelocityLimit(arm, limit), PositionLimit(arm, gain=0.7, lower=lower, upper=upper)
    acc = AccelerationLimit(arm, 30.0)
    for limits in ([pos, vel], [pos, vel, AccelerationLimit(arm, np.inf)], [acc, vel, pos]):
        ctrl = QPController(arm, StiffnessPotential(1.0, np.zeros(n), arm), "osqp", limits)
        ordered = sorted(limits, key=lambda b: b.priority)
        for dt in (1e-3, 0.01, 0.5):
            theta = rng.uniform(-3.0, 3.0, n)
            theta[4:8] = [-1.0, 1.0, -1.0 - 1e-12, 1.0 + 1e-12]  # at and just past a limit
            state = arm.kinematics(arm.configuration(theta))
            got = ctrl.bounds(state, dt)
            want = combine_bounds([b.compute_bounds(state, dt, np.zeros(n)) for b in ordered])
            np.testing.assert_array_equal(got[0], want[0])
            np.testing.assert_array_equal(got[1], want[1])
            assert np.all(got[0] <= got[1])
