"""The clearance rows (:mod:`hrqp.qp.clearance`): pair gradients, row selection, the compiled
kernels against the NumPy distance path, hard clearance in closed loop, real arms."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from conftest import real_arm

from hrqp import Arm, GradientProjection, ObstacleSet, PointCharge, StiffnessPotential, rollout
from hrqp.qp import (
    ClearanceLimit,
    PositionLimit,
    QPController,
    QPStatusCode,
    VelocityLimit,
)


# ------------------------------------------------------------------ hard clearance
def test_hard_clearance_from_a_line_charge_wall():
    from hrqp.obstacles import ObstacleSet, wall

    arm = Arm.planar(10, 0.5, lower=-2.5, upper=2.5, velocity=3.0)
    obstacles = ObstacleSet([wall([0.5, 1.0], [4.5, 1.0], density=0.01)])
    pot = StiffnessPotential(0.5, np.zeros(10), arm)
    goal = np.array([3.0, 1.6])  # beyond the wall: the task drives the arm into it
    d_s = 0.1
    clearance = ClearanceLimit(
        arm, obstacles, safety_distance=d_s, influence_distance=0.4, gain=1.0
    )
    qp = QPController(arm, pot, "osqp", [VelocityLimit(arm), PositionLimit(arm), clearance])
    q0 = np.zeros(10)
    start = arm.tip_position(q0)

    def reference(t):
        return start + min(t / 2.0, 1.0) * (goal - start), None

    free = rollout(GradientProjection(arm, pot), q0, reference, 0.01, 300)
    run = rollout(qp, q0, reference, 0.01, 300)
    from hrqp.electric import clearances

    free_min = min(clearances(arm.kinematics(q), obstacles).minimum for q in free.q)
    qp_min = min(clearances(arm.kinematics(q), obstacles).minimum for q in run.q)
    assert free_min < d_s  # without the constraint the arm goes through the wall's margin
    assert qp_min >= d_s


# ------------------------------------------------------------------ lean clearance rows
@pytest.mark.parametrize("kind", ["planar", "snake"])
def test_pair_gradients_match_the_full_distance_arrays(kind, rng):
    # The clearance rows evaluate gradients for the active pairs only, in one point_gradients
    # call; they must equal the full (S, M, d) arrays mapped through two calls.
    from hrqp.electric import link_distances
    from hrqp.obstacles import LineCharge, ObstacleSet, PointCharge

    dim = 2 if kind == "planar" else 3
    arm = Arm.planar(7, 0.4) if kind == "planar" else Arm.snake(7, 0.4)
    centers = rng.normal(size=(3, dim))
    ends = rng.normal(size=(2, dim))

    def pts():
        return [PointCharge(c, 1.0, radius=0.05) for c in centers]

    def segs():
        return [LineCharge(ends[0], ends[1], 1.0)]

    q = rng.uniform(-0.5, 0.5, arm.nq)
    state = arm.kinematics(q)
    for scene in (pts(), segs(), pts() + segs()):
        d = link_distances(state, ObstacleSet(scene), link_radius=0.01)
        s, m = d.distance.shape
        link = rng.integers(0, s, 9)
        obstacle = rng.integers(0, m, 9)
        gs, ge = d.pair_gradients(link, obstacle)
        np.testing.assert_allclose(gs, d.grad_start[link, obstacle], rtol=0, atol=1e-15)
        np.testing.assert_allclose(ge, d.grad_end[link, obstacle], rtol=0, atol=1e-15)
        ref = state.point_gradients(link, d.grad_start[link, obstacle]) + state.point_gradients(
            link + 1, d.grad_end[link, obstacle]
        )
        np.testing.assert_allclose(d.joint_gradient(state, link, obstacle), ref, atol=1e-14)
        gap = d.closest_on_link - d.closest_on_obstacle
        radii = np.concatenate(
            [[o.radius for o in scene if isinstance(o, PointCharge)]]
            + [[o.radius for o in scene if isinstance(o, LineCharge)]]
        )
        np.testing.assert_allclose(
            np.linalg.norm(gap, axis=-1) - radii - 0.01, d.distance, atol=1e-12
        )


# ------------------------------------------------------------------ tick cost (issue 4)
_SENSE_URDF = """<?xml version="1.0"?>
<robot name="planar_sense">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/>
    <origin xyz="0.1 0.2 0" rpy="0 0 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" velocity="1" effort="1"/></joint>
  <joint name="j2" type="revolute"><parent link="a"/><child link="b"/>
    <origin xyz="0.5 0 0"/><axis xyz="0 0 -1"/>
    <limit lower="-2" upper="2" velocity="1" effort="1"/></joint>
  <joint name="j3" type="continuous"><parent link="b"/><child link="c"/>
    <origin xyz="0.4 0.1 0" rpy="0 0 -0.5"/><axis xyz="0 0 1"/></joint>
  <joint name="tip_joint" type="fixed"><parent link="c"/><child link="tip"/>
    <origin xyz="0.35 0.05 0"/></joint>
</robot>
"""


@pytest.mark.parametrize("kind", ["planar", "sense", "planar_mixed", "snake"])
def test_segment_gradients_match_point_gradients_and_finite_differences(kind, rng):
    # The planar all-revolute path shares the joint columns of both link ends; the others sum
    # two point gradients. Both must be the gradient of g_s . p_k + g_e . p_{k+1}.
    from conftest import PLANAR_MIXED_URDF

    arm = {
        "planar": lambda: Arm.planar(9, 0.4),
        "sense": lambda: Arm.from_urdf(_SENSE_URDF),  # axis senses +1, -1; a continuous joint
        "planar_mixed": lambda: Arm.from_urdf(PLANAR_MIXED_URDF),  # prismatic: general path
        "snake": lambda: Arm.snake(6, 0.4),
    }[kind]()
    q = arm.configuration(rng.uniform(-1.0, 1.0, arm.nv))
    state = arm.kinematics(q)
    d = state.points.shape[1]
    link = rng.integers(0, arm.nv, 12)
    g_start, g_end = rng.normal(size=(12, d)), rng.normal(size=(12, d))
    got = state.segment_gradients(link, g_start, g_end)
    ref = state.point_gradients(link, g_start) + state.point_gradients(link + 1, g_end)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-13)

    def f(qq):
        pts = arm.points(qq)
        return np.einsum("pd,pd->p", pts[link], g_start) + np.einsum(
            "pd,pd->p", pts[link + 1], g_end
        )

    h = 1e-6
    fd = np.stack(
        [
            (f(arm.integrate(q, h * e)) - f(arm.integrate(q, -h * e))) / (2 * h)
            for e in np.eye(arm.nv)
        ],
        axis=1,
    )
    np.testing.assert_allclose(got, fd, rtol=0, atol=1e-7)


def test_clearance_rows_keep_the_closest_pairs_in_pair_order(rng):
    # With more pairs within d_i than rows, the closest K are kept, sorted by pair index (so a
    # pair keeps its row across ticks); each row is -grad_q d, checked against the distances'
    # own joint gradient and finite differences.
    from hrqp.electric import link_distances
    from hrqp.obstacles import ObstacleSet, PointCharge

    arm = Arm.planar(12, 0.4)
    q = np.full(12, 0.05)
    pts = arm.points(q)
    # Shifted along the arm so that no two pairs tie (an obstacle right above a joint is as far
    # from both of its links, and which of a tied pair is kept is then a matter of rounding).
    obstacles = ObstacleSet(
        [
            PointCharge(p + [0.01 * i + 0.03, 0.12], 1.0, radius=0.02)
            for i, p in enumerate(pts[2:10:2])
        ]
        + [
            PointCharge(p - [0.01 * i + 0.05, 0.15], 1.0, radius=0.02)
            for i, p in enumerate(pts[3:11:2])
        ]
    )
    limit = ClearanceLimit(arm, obstacles, safety_distance=0.02, influence_distance=0.5, max_rows=6)
    state = arm.kinematics(q)
    G, h = limit.compute_qp_inequalities(state, 0.01)
    dist = link_distances(state, obstacles).distance
    flat = dist.ravel()
    assert (flat < 0.5).sum() > 6  # the selection has to choose
    ranked = np.sort(flat)
    assert ranked[6] - ranked[5] > 1e-3  # ... and the choice is unambiguous
    chosen = np.sort(np.argsort(flat)[:6])
    link, obstacle = np.divmod(chosen, dist.shape[1])
    assert limit.n_rows == 12  # six more for pairs the step check finds short, unused here
    np.testing.assert_allclose(h[:6], 1.0 * (flat[chosen] - 0.02) / (0.5 - 0.02), rtol=1e-14)
    assert np.all(h[6:] == np.inf)
    assert np.all(G[6:] == 0.0)
    G = G[:6]
    ref = -link_distances(state, obstacles).joint_gradient(state, link, obstacle)
    np.testing.assert_allclose(G, ref, rtol=0, atol=1e-14)
    step = 1e-6
    for j in range(12):
        e = np.zeros(12)
        e[j] = step
        up = link_distances(arm.kinematics(q + e), obstacles).distance[link, obstacle]
        dn = link_distances(arm.kinematics(q - e), obstacles).distance[link, obstacle]
        np.testing.assert_allclose(-G[:, j], (up - dn) / (2 * step), rtol=0, atol=1e-6)
    assert limit.last_active == 6
    # A later tick with fewer close pairs clears the rows it no longer uses.
    far = np.full(12, 0.6)
    G2, h2 = limit.compute_qp_inequalities(arm.kinematics(far), 0.01)
    k = limit.last_active
    assert k < 6
    assert np.all(G2[k:] == 0.0)
    assert np.all(h2[k:] == np.inf)


ZERO_LENGTH_URDF = """<robot name="zero"><link name="base"/><link name="a"/><link name="b"/>
<link name="c"/><link name="d"/><link name="tip"/>
<joint name="j1" type="revolute"><parent link="base"/><child link="a"/>
  <axis xyz="0 0 1"/><limit lower="-2" upper="2" velocity="1" effort="1"/></joint>
<joint name="j2" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0 0 0.4"/>
  <axis xyz="0 1 0"/><limit lower="-2" upper="2" velocity="1" effort="1"/></joint>
<joint name="j3" type="revolute"><parent link="b"/><child link="c"/>
  <axis xyz="1 0 0"/><limit lower="-2" upper="2" velocity="1" effort="1"/></joint>
<joint name="j4" type="revolute"><parent link="c"/><child link="d"/><origin xyz="0.3 0 0"/>
  <axis xyz="0 1 0"/><limit lower="-2" upper="2" velocity="1" effort="1"/></joint>
<joint name="t" type="fixed"><parent link="d"/><child link="tip"/><origin xyz="0.25 0 0"/></joint>
</robot>"""


def _clearance_arm(kind: str) -> Arm:
    from conftest import MIXED_URDF, PLANAR_MIXED_URDF

    return {
        "planar": lambda: Arm.planar(9, 0.3),
        "snake": lambda: Arm.snake(9, 0.3),
        "planar_prismatic": lambda: Arm.from_urdf(PLANAR_MIXED_URDF),
        "spatial_prismatic": lambda: Arm.from_urdf(MIXED_URDF, tip="hand"),
        "zero_length_links": lambda: Arm.from_urdf(ZERO_LENGTH_URDF),
        "panda": lambda: real_arm("panda")[0],
        "pr2": lambda: real_arm("pr2")[0],
    }[kind]()


def _numpy_selection(limit, state, obstacles, link_radius, d_i, max_rows):
    """The NumPy distance path's pairs and the rows it would select (the closest ``max_rows``
    within ``d_i``, in pair order), checked against the limit's smallest distance and row
    count; ``(LinkDistances, chosen pair indices)``."""
    from hrqp.electric import link_distances

    ref = link_distances(state, obstacles, link_radius=link_radius)
    flat = ref.distance.ravel()
    assert limit.last_min_distance == pytest.approx(flat.min(), abs=1e-12)
    close = np.flatnonzero(flat < d_i)
    chosen = np.sort(close[np.argsort(flat[close], kind="stable")[:max_rows]])
    assert limit.last_active == chosen.size
    return ref, chosen


@pytest.mark.parametrize(
    "kind",
    [
        "planar",
        "snake",
        "planar_prismatic",
        "spatial_prismatic",
        "zero_length_links",
        "panda",
        "pr2",
    ],
)
def test_clearance_rows_match_the_numpy_distance_path(kind, rng):
    """The compiled rows equal LinkDistances' (closest K in pair order, gradients, bounds).

    Moving obstacles add ``-n . v`` (the rate at which the obstacle closes the gap) to ``h``;
    the numpy path gives ``n`` and the closest points, the velocity is interpolated on a segment.
    """
    from hrqp.electric import link_distances
    from hrqp.obstacles import LineCharge, ObstacleSet, PointCharge

    arm = _clearance_arm(kind)
    dim = arm.task_dim
    reach = float(np.linalg.norm(arm.points(arm.neutral()), axis=1).max())
    pts = [
        PointCharge(rng.uniform(-reach, reach, dim), radius=r, velocity=rng.normal(size=dim))
        for r in (0.0, 0.05, 0.02)
    ]
    segs = [
        LineCharge(
            rng.uniform(-reach, reach, dim),
            rng.uniform(-reach, reach, dim),
            radius=0.01,
            velocity=rng.normal(size=(2, dim)),
        )
        for _ in range(2)
    ]
    obstacles = ObstacleSet(pts + segs)
    limit = ClearanceLimit(
        arm, obstacles, safety_distance=0.02, influence_distance=0.8, link_radius=0.01, max_rows=4
    )
    used = 0
    for _ in range(15):
        state = arm.kinematics(arm.random_configuration(rng, margin=0.1))
        G, h = limit.compute_qp_inequalities(state, 0.01)
        ref, chosen = _numpy_selection(limit, state, obstacles, 0.01, 0.8, 4)
        flat = ref.distance.ravel()
        k = limit.last_active
        link, obstacle = np.divmod(chosen, ref.distance.shape[1])
        contact, normal = ref.pair_contacts(link, obstacle)
        # A link crossing a segment obstacle has no separation direction: a zero row.
        centre_line = link_distances(state, obstacles).distance + obstacles.radii
        crossing = centre_line.ravel()[chosen] < 1e-12
        normal[crossing] = 0.0
        expected_rows = -ref.joint_gradient(state, link, obstacle)
        expected_rows[crossing] = 0.0
        np.testing.assert_allclose(G[:k], expected_rows, atol=1e-12)
        velocity = np.empty((k, dim))
        m = obstacles.n_points
        for r, (o, c) in enumerate(zip(obstacle, contact, strict=True)):
            if o < m:
                velocity[r] = obstacles.point_velocities[o]
            else:
                a, b = obstacles.seg_starts[o - m], obstacles.seg_ends[o - m]
                t = float((c - a) @ (b - a) / ((b - a) @ (b - a)))
                va, vb = obstacles.seg_start_velocities[o - m], obstacles.seg_end_velocities[o - m]
                velocity[r] = va + t * (vb - va)
        approach = -np.einsum("pd,pd->p", normal, velocity)
        expected = (flat[chosen] - 0.02) / (0.8 - 0.02) + approach
        np.testing.assert_allclose(h[:k], expected, rtol=1e-9, atol=1e-12)
        assert np.all(G[k:] == 0.0)
        assert np.all(h[k:] == np.inf)
        used = max(used, k)
    assert used == 4  # the closest-K selection was exercised


def test_a_pair_the_step_check_finds_short_gets_a_spare_row_and_keeps_it():
    """With rows for the closest pair only, a second pair that the step would bring below
    ``d_s`` gets a spare row (the first keeps its own), and holds it on the next tick."""
    from hrqp.electric import link_distances

    arm = Arm.planar(6, 0.5)
    q = np.zeros(6)
    obstacles = ObstacleSet(
        [PointCharge([0.75, 0.06], 1.0), PointCharge([2.25, -0.07], 1.0)]
    )  # 6 cm from link 1, 7 cm from link 4
    limit = ClearanceLimit(arm, obstacles, max_rows=1)
    assert (limit.n_select, limit.n_rows) == (1, 2)
    state = arm.kinematics(q)
    dt = 0.01
    limit.compute_qp_inequalities(state, dt)
    assert limit.last_active == 1
    qdot = np.zeros(6)
    qdot[3] = -4.0  # turns link 4 (75 cm from joint 3 to the obstacle's foot) 3 cm towards it
    after = arm.points(arm.integrate(q, dt * qdot))
    d = link_distances(state, obstacles).distance
    end = link_distances(arm.kinematics(arm.integrate(q, dt * qdot)), obstacles).distance
    assert end[4, 1] < 0.05  # the unrowed pair loses its clearance ...
    assert end[1, 0] >= d[1, 0]  # ... and the rowed one does not
    check = limit.check_step(state, after, qdot, dt)
    assert check.corrected
    assert check.violations == 1
    assert limit.last_active == 2
    G, h = limit.compute_qp_inequalities(state, dt)  # the next tick, the same state
    assert limit.last_active == 2
    np.testing.assert_allclose(
        G[1],
        -link_distances(state, obstacles).joint_gradient(state, np.array([4]), np.array([1]))[0],
        atol=1e-12,
    )
    assert G[1] @ qdot > h[1]  # the row forbids the step that fell short


def test_a_rowed_pair_that_breaks_its_dampers_promise_above_d_s_gets_its_row_tightened():
    """A pair 20 cm apart (within d_i) that a step brings 5 cm closer in one tick stays far
    above d_s, but its damper allowed 6 mm: the step check measures it and tightens its row.
    (The check's shortcut for links whose pairs are all beyond d_i must not take it.)"""
    arm = Arm.planar(2, 0.5)
    q = np.zeros(2)
    obstacles = ObstacleSet([PointCharge([0.75, 0.2], 1.0)])  # 20 cm from link 1's middle
    limit = ClearanceLimit(arm, obstacles, safety_distance=0.05, influence_distance=0.3)
    state, dt = arm.kinematics(q), 0.01
    limit.compute_qp_inequalities(state, dt)
    assert limit.last_active == 1
    qdot = np.array([0.0, 20.0])  # link 1 turns 0.2 rad towards the obstacle
    after = arm.points(arm.integrate(q, dt * qdot))
    check = limit.check_step(state, after, qdot, dt)
    assert check.safe  # the clearance is kept ...
    assert check.min_distance > 0.1
    assert check.corrected  # ... but not the damper's promise
    assert check.violations == 1


def test_a_pairs_memory_never_asks_more_than_its_own_recovery():
    """A pair just inside ``d_s`` whose last candidate fell far short keeps its own recovery
    row on the next tick: the memory of a violent candidate must not demand a retreat faster
    than the arm can go (that made the QP infeasible, tick after tick, and the arm stood)."""
    from hrqp.electric import link_distances

    arm = Arm.planar(6, 0.5)
    q = np.zeros(6)
    obstacles = ObstacleSet([PointCharge([2.25, -0.049], 1.0)])  # 1 mm inside d_s of link 4
    limit = ClearanceLimit(arm, obstacles)
    state = arm.kinematics(q)
    dt = 0.01
    G, h = limit.compute_qp_inequalities(state, dt)
    d = link_distances(state, obstacles).distance[4, 0]
    assert limit.last_active == 3  # links 3, 4 and 5, in pair order: link 4 has row 1
    row = 1
    gradient = link_distances(state, obstacles).joint_gradient(state, np.array([4]), np.array([0]))
    np.testing.assert_allclose(G[row], -gradient[0], atol=1e-12)
    recovery = limit.rate * (d - 0.05)  # < 0: the row asks for a retreat
    assert h[row] == pytest.approx(recovery, rel=1e-9)
    qdot = np.zeros(6)
    qdot[3] = -4.0  # 3 cm into the obstacle in one tick
    after = arm.points(arm.integrate(q, dt * qdot))
    assert limit.check_step(state, after, qdot, dt).corrected
    G, h = limit.compute_qp_inequalities(state, dt)  # the next tick, the same state
    assert h[row] == pytest.approx(recovery, rel=1e-9)


# ------------------------------------------------------------------------------- real arms
@pytest.mark.parametrize("dim", [2, 3])
def test_long_chains_prune_by_blocks_and_keep_the_nearest_pairs_exact(dim, rng):
    """On 200-link chains (blocks of links pruned on one ball, then link by link), with
    obstacles near some links, and with every obstacle beyond ``d_i`` (the nearest then found
    among the bounds): the smallest distance and the rowed pairs are the NumPy path's."""
    from hrqp.obstacles import LineCharge

    arm = Arm.planar(200, 0.05) if dim == 2 else Arm.snake(200, 0.05)
    seen = set()
    for away in (0.0, 0.5, 2.0, 4.0) * 2:
        state = arm.kinematics(arm.random_configuration(rng, margin=0.5) * 0.2)
        near = state.points[rng.integers(0, 200, 6)]
        side = np.array([_unit_vector(rng, dim) for _ in range(6)])
        at = near + (away + rng.uniform(0.02, 0.4, (6, 1))) * side
        obstacles = ObstacleSet(
            [PointCharge(c, radius=0.01) for c in at[:3]]
            + [LineCharge(c, c + 0.3 * _unit_vector(rng, dim), radius=0.02) for c in at[3:]]
        )
        limit = ClearanceLimit(arm, obstacles, safety_distance=0.02, influence_distance=0.3,
                               link_radius=0.005, max_rows=5)  # fmt: skip
        G, _ = limit.compute_qp_inequalities(state, 0.01)
        ref, chosen = _numpy_selection(limit, state, obstacles, 0.005, 0.3, 5)
        flat = ref.distance.ravel()
        link, obstacle = np.divmod(chosen, ref.distance.shape[1])
        np.testing.assert_allclose(
            G[: chosen.size], -ref.joint_gradient(state, link, obstacle), atol=1e-12
        )
        seen.add("near" if flat.min() < 0.3 else "all beyond d_i")
    assert seen == {"near", "all beyond d_i"}


@pytest.mark.parametrize("dim", [2, 3])
def test_the_step_check_on_long_chains_sees_every_pair_a_long_step_brings_in(dim, rng):
    """Obstacles beyond ``d_i`` of some links of a 200-link chain and steps that sweep the
    chain through them: the check's smallest distance is a lower bound of the true one after
    the step, and a step that loses a pair's kept distance is never called safe."""
    from hrqp.electric import link_distances
    from hrqp.qp.clearance import kept_distance

    arm = Arm.planar(200, 0.05) if dim == 2 else Arm.snake(200, 0.05)
    caught = 0
    for _ in range(8):
        q = arm.random_configuration(rng, margin=0.5) * 0.2
        state = arm.kinematics(q)
        qdot = rng.normal(scale=20.0, size=arm.nv) * np.linspace(0.0, 1.0, arm.nv) ** 2
        after = arm.kinematics(q + 0.01 * qdot)
        # obstacles beside where links end up, and some beside where they start
        side = np.array([_unit_vector(rng, dim) for _ in range(24)])
        ends = after.points[rng.integers(0, 201, 12)] + 0.02 * side[:12]
        starts = (
            state.points[rng.integers(0, 201, 12)] + rng.uniform(0.31, 0.35, (12, 1)) * side[12:]
        )
        obstacles = ObstacleSet([PointCharge(c) for c in np.vstack([ends, starts])])
        limit = ClearanceLimit(arm, obstacles, safety_distance=0.05, influence_distance=0.3)
        limit.compute_qp_inequalities(state, 0.01)
        check = limit.check_step(state, after.points, qdot, 0.01)
        before = link_distances(state, obstacles).distance
        end = link_distances(after, obstacles).distance
        assert check.min_distance <= end.min() + 1e-12
        lost = (end < np.vectorize(kept_distance)(before, 0.05)) & (before > 0.3)
        if lost.any():
            assert not check.safe
            caught += 1
    assert caught >= 4


def _unit_vector(rng, dim):
    v = rng.normal(size=dim)
    return v / np.linalg.norm(v)


def _capsule_box_distance(a: np.ndarray, b: np.ndarray, radius: float, centre, side) -> float:
    """coal's distance from the capsule ``a -> b`` of ``radius`` to a solid cube (m)."""
    import coal
    import pinocchio as pin

    axis = b - a
    length = float(np.linalg.norm(axis))
    turn = np.eye(3)
    if length > 1e-12:
        turn = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), axis / length).matrix()
    capsule = coal.Capsule(radius, length)
    cube = coal.Box(side, side, side)
    return coal.distance(
        capsule,
        coal.Transform3s(turn, 0.5 * (a + b)),
        cube,
        coal.Transform3s(np.eye(3), np.asarray(centre, dtype=float)),
        coal.DistanceRequest(),
        coal.DistanceResult(),
    )


@pytest.mark.parametrize("name", ["panda", "xarm7", "pr2"])
def test_a_real_arm_passes_over_a_box_without_losing_clearance(name):
    """The tip follows a half circle over a 12 cm cube (its 12 edges the obstacles); the links
    are capsules of 4 cm radius (``link_radius``), the hand ends the chain (``tip``).

    Oracles: the closed-form distances of :mod:`hrqp.coulomb` to the edges (never below
    ``d_s``), and coal's capsule/solid-box distance: edges kept ``d_s + link_radius`` = 9 cm
    away leave a face at least ``sqrt(0.09^2 - 0.06^2) - 0.04`` = 2.7 cm away.
    """
    from hrqp import ElectricPotential
    from hrqp.audit import clearance_after
    from hrqp.obstacles import ObstacleSet, box
    from hrqp.qp import AccelerationLimit
    from hrqp.qp.clearance import GUARANTEE_TOL

    arm, q = real_arm(name)
    x0, r, side, d_s, link_radius = arm.tip_position(q), 0.2, 0.12, 0.05, 0.04
    centre = x0 + [0.0, r, 0.0]
    obstacles = ObstacleSet(box(centre, [side] * 3, density=0.2))
    potential = StiffnessPotential(1.0, q, arm) + ElectricPotential(
        arm, obstacles, link_charge=0.5, k=0.01
    )
    clearance = ClearanceLimit(
        arm, obstacles, safety_distance=d_s, influence_distance=0.25, link_radius=link_radius
    )
    limits = [VelocityLimit(arm), PositionLimit(arm), clearance, AccelerationLimit(arm, 10.0)]
    qp = QPController(arm, potential, "osqp", limits, time_budget=1.0)
    still = np.zeros((len(obstacles), 3))
    lowest, codes = np.inf, set()
    for i in range(400):
        angle = min(i * 0.01 / 3.0, 1.0) * np.pi
        reference = centre + r * np.array([0.0, -np.cos(angle), np.sin(angle)])
        qdot = qp.step(q, reference, 0.01)
        q = arm.integrate(q, 0.01 * qdot)
        codes.add(qp.status.code)
        assert clearance_after(arm, q, obstacles, still) - link_radius >= d_s - GUARANTEE_TOL
        points = arm.points(q)
        solid = min(
            _capsule_box_distance(a, b, link_radius, centre, side)
            for a, b in itertools.pairwise(points)
        )
        lowest = min(lowest, solid)
    assert lowest >= 0.027 - 1e-6
    assert lowest < 0.1  # the arm did come close
    if name != "pr2":  # the PR2's slow torso and wrist limits leave it behind on the arc
        assert np.linalg.norm(arm.tip_position(q) - reference) < 1e-3
        assert codes == {QPStatusCode.OPTIMAL}


# ------------------------------------------------------------------------ recovery below d_s
def _pinned_link_scene(velocity=None):
    """A 10-link planar arm with a point obstacle 2 cm from link 4 (inside ``d_s`` = 5 cm)."""
    from hrqp.obstacles import ObstacleSet, PointCharge

    arm = Arm.planar(10, 0.3, lower=-2.0, upper=2.0, velocity=0.5)
    q = arm.configuration(np.full(10, 0.2))
    points = arm.points(q)
    middle = 0.5 * (points[4] + points[5])
    side = np.array([-(points[5] - points[4])[1], (points[5] - points[4])[0]])
    side /= np.linalg.norm(side)
    obstacle = PointCharge(middle + 0.03 * side, radius=0.01, velocity=velocity)
    obstacles = ObstacleSet([obstacle])
    limit = ClearanceLimit(arm, obstacles, safety_distance=0.05, influence_distance=0.3, gain=1.0)
    qp = QPController(arm, StiffnessPotential(1.0, q, arm), "osqp", [*_boxes(arm), limit])
    return arm, q, obstacle, obstacles, limit, qp, side


def _boxes(arm):
    return [VelocityLimit(arm), PositionLimit(arm)]


def test_a_pair_inside_d_s_recovers_at_the_documented_rate():
    """Below ``d_s`` each tick closes at least ``(1 - SLACK)`` of the damper's share
    ``rate dt (d_s - d)`` of the gap, so the clearance returns to ``d_s`` (coulomb oracle)."""
    from hrqp.audit import clearance_after
    from hrqp.qp.clearance import SLACK

    arm, q, _, obstacles, limit, qp, _ = _pinned_link_scene()
    still = np.zeros((1, 2))
    d = clearance_after(arm, q, obstacles, still)
    assert d == pytest.approx(0.02, abs=1e-9)
    tip, share = arm.tip_position(q), limit.rate * 0.01
    for _ in range(150):
        q = arm.integrate(q, 0.01 * qp.step(q, tip, 0.01))
        after = clearance_after(arm, q, obstacles, still)
        assert after - d >= (1.0 - SLACK) * share * (0.05 - d) - 1e-9, qp.status
        d = after
    assert d >= 0.05 - 1e-3
    assert np.linalg.norm(arm.tip_position(q) - tip) < 1e-6  # the redundancy did it


def test_an_obstacle_faster_than_the_arm_is_reported_and_the_arm_retreats():
    """Pushing in at 3 m/s, faster than links at 0.5 rad/s can go: the clearance cannot be
    kept, the status says so, and the command still moves the link away from the obstacle."""
    from hrqp.audit import clearance_after

    arm, q, obstacle, obstacles, _, qp, side = _pinned_link_scene()
    obstacle.velocity = -3.0 * side  # towards link 4
    qdot = qp.step(q, arm.tip_position(q), 0.01)
    assert qp.status.code in (QPStatusCode.CLEARANCE_RELAXED, QPStatusCode.SAFE_STOP)
    assert "clearance not kept" in qp.status.message
    still = np.zeros((1, 2))
    before = clearance_after(arm, q, obstacles, still)
    assert clearance_after(arm, arm.integrate(q, 0.01 * qdot), obstacles, still) > before


@pytest.mark.parametrize("kind", ["planar", "snake"])
def test_far_pairs_bounded_instead_of_measured_change_no_command(kind, monkeypatch):
    """Pairs beyond ``EXACT_WITHIN d_i`` (and farther than the nearest) get a lower bound of
    their distance instead of the distance: on seeded 100-link clutter in closed loop every
    command, status code and clearance is the one of measuring every pair, bit for bit."""
    from hrqp.audit import clutter_scene
    from hrqp.qp import QPController
    from hrqp.qp import clearance as module

    def run(exact_within):
        monkeypatch.setattr(module, "EXACT_WITHIN", exact_within)
        scene = clutter_scene(kind, 100, 3)
        ctrl = QPController(scene.arm, scene.potential, "osqp", scene.limits, task_gain=10.0)
        q, x0 = scene.q0.copy(), scene.arm.tip_position(scene.q0)
        out = []
        for i in range(60):
            circle = 0.8 * np.array([np.cos(0.02 * i) - 1.0, np.sin(0.02 * i), 0.0])
            qdot = ctrl.step(q, x0 + circle[: len(x0)], 0.01)
            out.append((qdot, ctrl.status.code, ctrl.status.min_clearance))
            q = scene.arm.integrate(q, 0.01 * qdot)
        return out

    bounded, measured = run(module.EXACT_WITHIN), run(np.inf)
    for (qdot, code, clear), (qdot_ref, code_ref, clear_ref) in zip(bounded, measured, strict=True):
        np.testing.assert_array_equal(qdot, qdot_ref)
        assert code == code_ref
        assert clear == clear_ref
