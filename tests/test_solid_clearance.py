"""Clearance rows to solid obstacles (hrqp.qp.solid_clearance): row gradients by finite
differences, and in closed loop on seeded random 3-D scenes every link/solid distance after each
step measured by coal directly (its own capsules, not the limit's)."""

from __future__ import annotations

import coal
import numpy as np
import pytest

from hrqp.arm import Arm
from hrqp.electric import ElectricPotential
from hrqp.errors import InputTypeError, ShapeError
from hrqp.obstacles import ObstacleSet
from hrqp.potentials import Field, StiffnessPotential
from hrqp.qp import (
    PositionLimit,
    QPController,
    SelfClearanceLimit,
    SolidClearanceLimit,
    VelocityLimit,
)
from hrqp.qp.clearance import GUARANTEE_TOL
from hrqp.solids import Box, Capsule, Cylinder, Sphere, axis_rotation

D_S, D_I, R = 0.03, 0.15, 0.02
TICKS = 150


def _coal_distances(points: np.ndarray, solids, radius: float = R) -> np.ndarray:
    """``(n_links, n_solids)`` distances by coal, each link a capsule built here."""
    request, out = coal.DistanceRequest(), np.empty((len(points) - 1, len(solids)))
    for k in range(len(points) - 1):
        a, b = points[k], points[k + 1]
        link = coal.Capsule(radius, float(np.linalg.norm(b - a)))
        place = coal.Transform3s(axis_rotation(b - a), 0.5 * (a + b))
        for o, solid in enumerate(solids):
            result = coal.DistanceResult()
            coal.distance(link, place, solid.shape, solid.transform, request, result)
            out[k, o] = result.min_distance
    return out


def _scene(rng, arm, q):
    """Solids near the body (at least 2 d_s from it at the start)."""
    points, solids = arm.points(q), []
    while len(solids) < 6:
        near = points[rng.integers(2, len(points))] + rng.normal(scale=0.25, size=3)
        kind = rng.integers(4)
        if kind == 0:
            solid = Box(near, rng.uniform(0.05, 0.3, 3), axis_rotation(rng.normal(size=3)))
        elif kind == 1:
            solid = Capsule(near, near + rng.normal(scale=0.3, size=3), rng.uniform(0.02, 0.06))
        elif kind == 2:
            solid = Cylinder(near, near + rng.normal(scale=0.2, size=3), rng.uniform(0.03, 0.1))
        else:
            solid = Sphere(near, rng.uniform(0.03, 0.12))
        if _coal_distances(points, [solid]).min() > 2 * D_S:
            solids.append(solid)
    return solids


def test_each_row_is_minus_the_gradient_of_its_pairs_distance(rng):
    arm = Arm.snake(12, 0.1)
    q = arm.configuration(rng.uniform(-0.4, 0.4, arm.nv))
    solids = _scene(rng, arm, q)
    limit = SolidClearanceLimit(
        arm, solids, safety_distance=D_S, influence_distance=1.0, link_radius=R
    )
    G, _ = limit.compute_qp_inequalities(arm.kinematics(q), 0.01)
    theta, step = arm.joint_coordinates(q), 1e-6
    assert limit.last_active > 0
    for r, (k, o) in enumerate(limit.pairs[:6]):

        def distance(theta, k=k, o=o):
            return _coal_distances(arm.points(arm.configuration(theta)), [solids[o]])[k, 0]

        numeric = [
            (distance(theta + step * e) - distance(theta - step * e)) / (2 * step)
            for e in np.eye(arm.nv)
        ]
        np.testing.assert_allclose(-G[r], numeric, atol=2e-5)


def _closed_loop(
    seed: int, reachable: bool, with_limits: bool, self_rows: bool, rows: bool = True
) -> tuple[int, float]:
    """A QP run in a random static scene: the ticks that broke the guarantee, and the smallest
    distance (coal measured)."""
    rng = np.random.default_rng(seed)
    arm = Arm.snake(12, 0.1, velocity=2.0)
    q = arm.configuration(rng.uniform(-0.4, 0.4, arm.nv))
    solids = _scene(rng, arm, q)
    charges = ObstacleSet([c for s in solids for c in s.charges(1.0)])
    rest = arm.configuration(rng.uniform(-1.0, 1.0, arm.nv))  # swings the body about
    potential = Field(
        [StiffnessPotential(2.0, rest, arm), ElectricPotential(arm, charges, 1.0, 1e-5)]
    )
    limits = [VelocityLimit(arm)] + ([PositionLimit(arm)] if with_limits else [])
    if rows:
        limits.append(
            SolidClearanceLimit(
                arm, solids, safety_distance=D_S, influence_distance=D_I, link_radius=R
            )
        )
    if self_rows:
        limits.append(SelfClearanceLimit(arm, safety_distance=0.02, link_radius=R, min_gap=3))
    ctrl = QPController(arm, potential, "osqp", limits)
    start = arm.tip_position(q)
    goal = start + (rng.normal(scale=0.3, size=3) if reachable else np.array([3.0, 0.0, 0.0]))
    before, broken, lowest = _coal_distances(arm.points(q), solids), 0, np.inf
    for _ in range(TICKS):
        qdot = ctrl.step(q, goal, 0.01)
        assert np.isfinite(qdot).all()
        q = arm.integrate(q, 0.01 * qdot)
        after = _coal_distances(arm.points(q), solids)
        kept = np.minimum(before - 1e-9, D_S - GUARANTEE_TOL)
        broken += bool((after < kept).any())
        before, lowest = after, min(lowest, after.min())
    return broken, lowest


@pytest.mark.parametrize(
    ("seed", "reachable", "with_limits", "self_rows"),
    [
        (0, True, True, False),
        (1, False, True, True),
        (2, True, False, True),
        (3, False, False, False),
    ],
)
def test_no_link_closes_in_on_a_solid_in_closed_loop(seed, reachable, with_limits, self_rows):
    broken, lowest = _closed_loop(seed, reachable, with_limits, self_rows)
    assert broken == 0
    assert lowest >= D_S - GUARANTEE_TOL


def test_without_the_rows_the_same_scenes_lose_clearance():
    outcomes = [_closed_loop(seed, seed % 2 == 0, True, False, rows=False) for seed in (0, 2)]
    assert all(broken > 0 and lowest < 0.0 for broken, lowest in outcomes)


def test_a_link_that_starts_inside_a_box_is_pushed_out():
    arm = Arm.snake(6, 0.1)
    q = arm.configuration(np.full(arm.nv, 0.3))
    tip = arm.points(q)[-2]
    box = Box(tip + [0.0, 0.0, 0.09], [0.2, 0.2, 0.2])  # the 5th link's end 1 cm inside
    limit = SolidClearanceLimit(arm, [box], safety_distance=D_S, influence_distance=D_I)
    ctrl = QPController(arm, StiffnessPotential(0.1, q, arm), "osqp", [limit])
    depth = [float(_coal_distances(arm.points(q), [box], 0.0).min())]
    assert depth[0] < 0
    for _ in range(100):
        q = arm.integrate(q, 0.01 * ctrl.step(q, arm.tip_position(q), 0.01))
        depth.append(float(_coal_distances(arm.points(q), [box], 0.0).min()))
    assert (np.diff(depth) >= -1e-9).all()  # never deeper
    assert depth[-1] >= D_S - 1e-4  # at the recovery rate xi (d_s - d) / (d_i - d_s)


def test_bad_arguments_are_refused():
    with pytest.raises(ShapeError, match="spatial"):
        SolidClearanceLimit(Arm.planar(4, 0.1), [Sphere([0, 0, 0], 0.1)])
    with pytest.raises(InputTypeError, match=r"solids\[1\]"):
        SolidClearanceLimit(Arm.snake(4, 0.1), [Sphere([0, 0, 0], 0.1), "box"])
