"""Follow-the-leader (hrqp.follow): geometry by brute force, Jacobians by finite differences,
and the inscribed chain in closed loop against the sagitta bound."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hrqp.arm import Arm
from hrqp.errors import ParameterError, ShapeError
from hrqp.follow import FollowTheLeader, GuidePath
from hrqp.obstacles import LineCharge, ObstacleSet
from hrqp.potentials import StiffnessPotential
from hrqp.priorities import PriorityProjection
from hrqp.qp import ClearanceLimit, VelocityLimit
from hrqp.qp.hierarchy import HierarchicalQP


def test_a_polyline_by_arc_length_and_its_distances():
    path = GuidePath([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])
    assert path.length == pytest.approx(7.0)
    np.testing.assert_allclose(path.point(5.0), [3.0, 2.0])
    np.testing.assert_allclose(path.point(-1.0), [0.0, 0.0])  # clamped
    np.testing.assert_allclose(path.tangent(4.0), [0.0, 1.0])
    s = path.back_by_chord(5.0, 2.5)  # across the corner
    assert np.linalg.norm(path.point(s) - path.point(5.0)) == pytest.approx(2.5, abs=1e-12)
    assert path.back_by_chord(1.0, 2.0) == -math.inf  # would leave through the entry
    rng = np.random.default_rng(3)
    probes = rng.uniform(-1.0, 5.0, (50, 2))
    dense = np.array([path.point(t) for t in np.linspace(0.0, 7.0, 70001)])
    brute = np.linalg.norm(probes[:, None] - dense[None], axis=2).min(axis=1)
    np.testing.assert_allclose(path.distance(probes), brute, atol=1e-4)


def test_a_spline_path_knows_its_length_and_curvature():
    """Points on a circle of radius 2: the arc length is the spline's own (quadrature of
    |c'(u)|), and both length and curvature are the circle's to the spline's accuracy."""
    from scipy.integrate import quad
    from scipy.interpolate import CubicSpline

    angles = np.linspace(0.0, np.pi / 2, 40)
    knots = 2.0 * np.c_[np.cos(angles), np.sin(angles)]
    path = GuidePath(knots, "spline")
    chords = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(knots, axis=0), axis=1))])
    spline = CubicSpline(chords, knots, bc_type="natural")
    exact = quad(lambda u: np.linalg.norm(spline(u, 1)), 0.0, chords[-1], limit=200)[0]
    assert path.length == pytest.approx(exact, rel=1e-7)
    assert path.length == pytest.approx(np.pi, rel=1e-5)
    # Curvature: against the turning of the dense polyline (natural end conditions make the
    # spline bend more than the circle near its ends, so the bound only grows).
    steps = np.diff(path.vertices, axis=0)
    turn = np.abs(np.diff(np.unwrap(np.arctan2(steps[:, 1], steps[:, 0]))))
    discrete = turn / (
        0.5 * (np.linalg.norm(steps[1:], axis=1) + np.linalg.norm(steps[:-1], axis=1))
    )
    assert path.max_curvature() == pytest.approx(discrete.max(), rel=1e-3)
    assert path.max_curvature() >= 0.5
    assert path.sagitta_bound(0.25) == pytest.approx(path.max_curvature() * 0.25**2 / 8)


def test_bad_paths_are_refused():
    with pytest.raises(ShapeError, match="points"):
        GuidePath([[0.0, 0.0]])
    with pytest.raises(ParameterError, match="repeat"):
        GuidePath([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    with pytest.raises(ParameterError, match="kind"):
        GuidePath([[0.0, 0.0], [1.0, 0.0]], "bezier")
    with pytest.raises(ShapeError, match="path"):
        FollowTheLeader(Arm.snake(4, 0.3), GuidePath([[0.0, 0.0], [1.0, 0.0]]))


@pytest.mark.parametrize("kind", ["planar", "snake"])
def test_the_jacobian_is_the_derivative_of_the_error(kind, rng):
    arm = Arm.planar(12, 0.25) if kind == "planar" else Arm.snake(12, 0.25)
    q = arm.configuration(rng.uniform(-0.3, 0.3, arm.nv))
    points = arm.points(q)
    ahead = points[-1] + np.outer(np.linspace(0.0, 1.5, 12), np.ones(arm.task_dim) * 0.4)
    path = GuidePath(np.vstack([points[-4], ahead[1:]]), "spline")
    task = FollowTheLeader(arm, path)
    task.progress = 1.2
    assert np.count_nonzero(task.places() > -math.inf) >= 3
    state = arm.kinematics(q)
    theta, h = arm.joint_coordinates(q), 1e-6
    numeric = np.empty((task.dim, arm.nv))
    for j in range(arm.nv):
        step = np.zeros(arm.nv)
        step[j] = h
        plus = task.compute_error(arm.kinematics(arm.configuration(theta + step)))
        minus = task.compute_error(arm.kinematics(arm.configuration(theta - step)))
        numeric[:, j] = -(plus - minus) / (2 * h)
    jac = task.compute_jacobian(state)
    held = task.dim - arm.task_dim  # the entry rows are exact only in the plane
    rows = task.dim if kind == "planar" else held
    np.testing.assert_allclose(jac[:rows], numeric[:rows], atol=1e-7)


def _coiled_channel():
    """A 20-link planar arm folded like an accordion behind a straight front, and a channel
    that starts at its tip and bends (curvature up to ~1/m) over 1.5 m."""
    n, length = 20, 0.25
    arm = Arm.planar(n, length, velocity=3.0)
    theta = np.zeros(n)
    theta[0] = -1.0
    theta[1:14] = 2.0 * (-1.0) ** np.arange(13)
    q = arm.configuration(theta)
    points = arm.points(q)
    direction = (points[-1] - points[-2]) / length
    heading = math.atan2(direction[1], direction[0])
    s = np.linspace(0.0, 1.5, 60)
    angles = heading + 0.8 * s
    steps = np.c_[np.cos(angles[:-1]), np.sin(angles[:-1])] * (s[1] - s[0])
    centre = points[-1] + np.vstack([np.zeros(2), np.cumsum(steps, axis=0)])
    return arm, q, theta, GuidePath(centre, "spline"), centre


def test_the_body_follows_the_leader_within_the_sagitta_bound():
    """Gradient projection: every point that entered stays on the channel's centre line; the
    links stray at most by their sagitta kappa L^2 / 8 (plus 1 mm of tracking)."""
    arm, q, theta, path, _ = _coiled_channel()
    task = FollowTheLeader(arm, path, gain=10.0)
    law = PriorityProjection(arm, [[task]], StiffnessPotential(0.2, theta, arm))
    dt, speed = 0.01, 0.2
    worst = 0.0
    for i in range(int(path.length / speed / dt)):
        task.progress, task.rate = speed * i * dt, speed
        q = arm.integrate(q, dt * law.step(q, dt))
        task.progress = speed * (i + 1) * dt
        worst = max(worst, task.deviation(arm.kinematics(q)))
    assert np.count_nonzero(task.places() > -math.inf) >= 6  # 1.5 m of body went in
    assert worst <= path.sagitta_bound(0.25) + 1e-3
    np.testing.assert_allclose(arm.tip_position(q), path.point(task.progress), atol=1e-3)


def test_the_qp_follows_the_leader_between_channel_walls_without_clearance_loss():
    arm, q, theta, path, centre = _coiled_channel()
    normal = np.c_[-np.gradient(centre[:, 1]), np.gradient(centre[:, 0])]
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    walls = []
    for side in (1.0, -1.0):
        line = centre + side * 0.2 * normal
        ends = range(0, len(line) - 6, 6)
        walls += [LineCharge(line[i], line[i + 6], 1.0, radius=0.02) for i in ends]
    obstacles = ObstacleSet(walls)
    clearance = ClearanceLimit(arm, obstacles, safety_distance=0.05, influence_distance=0.15)
    task = FollowTheLeader(arm, path, gain=10.0)
    qp = HierarchicalQP(
        arm, [[task]], StiffnessPotential(0.2, theta, arm), [VelocityLimit(arm), clearance]
    )
    dt, speed = 0.01, 0.2
    lowest = math.inf
    for i in range(int(path.length / speed / dt)):
        task.progress, task.rate = speed * i * dt, speed
        qdot = qp.step(q, dt)
        assert np.all(np.abs(qdot) <= 3.0 + 1e-12)
        q = arm.integrate(q, dt * qdot)
        lowest = min(lowest, clearance.last_min_distance)
    assert lowest >= 0.05 - 1e-6
    assert task.deviation(arm.kinematics(q)) <= path.sagitta_bound(0.25) + 1e-3
