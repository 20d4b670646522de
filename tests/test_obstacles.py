"""Obstacle state (:mod:`hrqp.obstacles`): one packed state per set, trajectories, velocities."""

from __future__ import annotations

import re

import numpy as np
import pytest

from hrqp import errors
from hrqp.obstacles import LineCharge, ObstacleSet, PointCharge, VelocityEstimator


def _orbit(t: float) -> np.ndarray:
    return np.array([np.cos(2.0 * t), np.sin(2.0 * t), 0.1 * t])


def _sweep(t: float) -> np.ndarray:
    return np.array([[t, 0.0, 1.0], [t, 1.0, 1.0 + t * t]])


def test_update_sets_the_trajectory_velocity_to_where_the_obstacle_will_be():
    """With ``dt``: the mean velocity of the coming tick, so ``x + dt v`` is exact; without:
    the derivative (analytic oracle)."""
    point = PointCharge(_orbit(0.0), trajectory=_orbit)
    line = LineCharge(*_sweep(0.0), trajectory=_sweep)
    obstacles = ObstacleSet([point, line])
    t, dt = 0.7, 0.05
    obstacles.update(t, dt)
    np.testing.assert_allclose(point.position + dt * point.velocity, _orbit(t + dt), atol=1e-14)
    np.testing.assert_allclose(line.start + dt * line.velocity[0], _sweep(t + dt)[0], atol=1e-14)
    np.testing.assert_allclose(line.end + dt * line.velocity[1], _sweep(t + dt)[1], atol=1e-14)
    obstacles.update(t)
    derivative = np.array([-2.0 * np.sin(2.0 * t), 2.0 * np.cos(2.0 * t), 0.1])
    np.testing.assert_allclose(point.velocity, derivative, rtol=1e-7)
    np.testing.assert_allclose(line.velocity, [[1.0, 0.0, 0.0], [1.0, 0.0, 2.0 * t]], atol=1e-7)
    assert point.velocity_given
    assert line.velocity_given
    np.testing.assert_array_equal(obstacles.points[0], point.position)  # one state


def test_the_estimator_differences_assigned_positions_and_keeps_given_velocities(rng):
    moved = PointCharge(rng.normal(size=2))
    told = PointCharge(rng.normal(size=2), velocity=[0.3, -0.1])
    line = LineCharge(rng.normal(size=2), rng.normal(size=2))
    obstacles = ObstacleSet([moved, told, line])
    estimator = VelocityEstimator(obstacles)
    np.testing.assert_array_equal(estimator.estimate(0.01)[[0, 2, 3]], 0.0)  # unseen: static
    dt = 0.01
    for _ in range(3):
        shift, a, b = rng.normal(size=(3, 2)) * 0.01
        moved.position = moved.position + shift
        line.start, line.end = line.start + a, line.end + b
        rows = estimator.estimate(dt)
        np.testing.assert_allclose(rows[0], shift / dt, rtol=1e-12)
        np.testing.assert_array_equal(rows[1], [0.3, -0.1])
        np.testing.assert_allclose(rows[2], a / dt, rtol=1e-12)
        np.testing.assert_allclose(rows[3], b / dt, rtol=1e-12)
    moved.velocity = [1.0, 2.0]  # given from now on
    np.testing.assert_array_equal(estimator.estimate(dt)[0], [1.0, 2.0])
    estimator.reset()
    assert estimator.estimate(dt)[2:].max() == 0.0


def test_one_state_for_every_consumer():
    a, b = PointCharge([0.0, 1.0]), LineCharge([1.0, 0.0], [2.0, 0.0])
    first = ObstacleSet.of([a, b])
    assert ObstacleSet.of([a, b]) is first
    assert ObstacleSet.of(first) is first
    a.position = [5.0, 5.0]
    np.testing.assert_array_equal(first.points[0], [5.0, 5.0])
    with pytest.raises(errors.ParameterError, match="already belongs"):
        ObstacleSet.of([a])  # part of another set: refused, never a stale copy
    with pytest.raises(errors.ParameterError, match="twice"):
        ObstacleSet([PointCharge([0.0, 0.0])] * 2)


@pytest.mark.parametrize(
    ("edit", "name"),
    [
        (lambda p, line: p.position.__setitem__(0, np.nan), "points[0]"),
        (lambda p, line: line.end.__setitem__(1, np.inf), "seg_ends[0]"),
        (
            lambda p, line: line.owner.seg_end_velocities.__setitem__((0, 1), np.nan),
            "seg_end_velocities[0]",
        ),
    ],
)
def test_check_names_the_attribute_edited_in_place(edit, name):
    p, line = PointCharge([0.0, 1.0]), LineCharge([1.0, 0.0], [2.0, 0.0])
    obstacles = ObstacleSet([p, line])
    obstacles.check()
    edit(p, line)
    with pytest.raises(errors.NonFiniteError, match=re.escape(name)):
        obstacles.check()


def test_check_refuses_a_negative_radius_edited_in_place():
    obstacles = ObstacleSet([PointCharge([0.0, 1.0])])
    obstacles.point_radii[0] = -1.0
    with pytest.raises(errors.ParameterError, match=re.escape("point_radii[0] is negative")):
        obstacles.check()
