"""The electric field on the arm (issue 3): joint gradients, obstacles, moving obstacles, safety."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import PLANAR_MIXED_URDF, PinocchioReference, real_arm

from hrqp import (
    Arm,
    ElectricPotential,
    Field,
    GradientProjection,
    LineCharge,
    ObstacleSet,
    PointCharge,
    StiffnessPotential,
    box,
    errors,
    polygon,
    rollout,
    wall,
)
from hrqp.electric import clearances


def _scene_2d() -> list:
    return [
        PointCharge([1.2, 1.4], 1.5),
        PointCharge([-0.5, 1.0], 0.7),
        LineCharge([2.0, -1.0], [2.5, 1.5], 2.0),
        *box([0.2, 2.6], [0.6, 0.4], 1.0),
    ]


def _scene_3d() -> list:
    return [PointCharge([0.8, 0.6, 0.5], 1.0), LineCharge([1.5, -1.0, 0.2], [1.0, 1.0, 0.9], 1.3)]


def _fd_gradient(potential, arm, q, h=1e-6):
    out = np.empty(arm.nv)
    for j in range(arm.nv):
        e = np.zeros(arm.nv)
        e[j] = h
        out[j] = (
            potential.value(arm.kinematics(arm.integrate(q, e)))
            - potential.value(arm.kinematics(arm.integrate(q, -e)))
        ) / (2 * h)
    return out


@pytest.mark.parametrize("kind", ["planar", "snake"])
def test_joint_gradient_matches_finite_differences(kind, rng):
    arm = Arm.planar(8, 0.4) if kind == "planar" else Arm.snake(8, 0.3)
    obstacles = _scene_2d() if kind == "planar" else _scene_3d()
    field = ElectricPotential(arm, obstacles, link_charge=np.linspace(0.5, 1.5, 8), k=0.8)
    q = rng.uniform(-0.4, 0.4, arm.nq)
    np.testing.assert_allclose(
        field.gradient(arm.kinematics(q)), _fd_gradient(field, arm, q), rtol=1e-6, atol=1e-8
    )


def test_joint_gradient_equals_pinocchio_sum_of_jacobian_transposes(rng):
    arm = Arm.snake(6, 0.3)
    field = ElectricPotential(arm, _scene_3d())
    q = rng.uniform(-0.5, 0.5, arm.nq)
    state = arm.kinematics(q)
    _, point_grad = field.point_forces(state)  # dV/dp_k, (n + 1, 3)
    ref = PinocchioReference(arm)
    model, data = ref.model, ref.data
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    frame = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    total = np.zeros(arm.nv)
    for k in range(1, model.njoints):
        total += pin.getJointJacobian(model, data, k, frame)[:3].T @ point_grad[k - 1]
    total += pin.getFrameJacobian(model, data, ref.tip_id, frame)[:3].T @ point_grad[-1]
    np.testing.assert_allclose(field.gradient(arm.kinematics(q)), total, atol=1e-12)


def test_potentials_add_and_field_sums():
    arm = Arm.planar(5)
    q = np.full(5, 0.2)
    stiff = StiffnessPotential(2.0, np.zeros(5))
    field = ElectricPotential(arm, [PointCharge([1.0, 1.0])])
    total = stiff + field
    assert isinstance(total, Field)
    assert total.value(arm.kinematics(q)) == pytest.approx(
        stiff.value(arm.kinematics(q)) + field.value(arm.kinematics(q)), rel=1e-14
    )
    np.testing.assert_allclose(
        total.gradient(arm.kinematics(q)),
        stiff.gradient(arm.kinematics(q)) + field.gradient(arm.kinematics(q)),
        atol=1e-14,
    )


def test_energy_falls_with_distance_and_scales_with_charge():
    arm = Arm.planar(4, 0.5)
    q = np.zeros(4)
    values = [
        ElectricPotential(arm, [PointCharge([1.0, y])]).value(arm.kinematics(q))
        for y in (0.3, 0.6, 1.2)
    ]
    assert values[0] > values[1] > values[2] > 0
    one = ElectricPotential(arm, [PointCharge([1.0, 0.5], 1.0)], link_charge=1.0).value(
        arm.kinematics(q)
    )
    six = ElectricPotential(arm, [PointCharge([1.0, 0.5], 2.0)], link_charge=3.0).value(
        arm.kinematics(q)
    )
    assert six == pytest.approx(6 * one, rel=1e-13)


def test_moving_obstacle_is_read_live():
    arm = Arm.planar(4, 0.5)
    ob = PointCharge([1.0, 1.0])
    field = ElectricPotential(arm, [ob])
    q = np.zeros(4)
    before = field.value(arm.kinematics(q))
    ob.position = [1.0, 0.5]  # the caller moves it between ticks
    assert field.value(arm.kinematics(q)) > before
    timed = PointCharge([5.0, 0.0], trajectory=lambda t: [5.0 - t, 1.0])
    scene = ObstacleSet([timed])
    scene.update(2.0)
    np.testing.assert_allclose(scene.points, [[3.0, 1.0]])


def test_clearances_subtract_true_size():
    arm = Arm.planar(2, 1.0)
    scene = ObstacleSet(
        [PointCharge([1.0, 0.5], radius=0.1), wall([3.0, -1.0], [3.0, 1.0], radius=0.2)]
    )
    report = clearances(arm.kinematics(np.zeros(2)), scene)
    np.testing.assert_allclose(report.to_points[:, 0], [0.4, 0.4])
    np.testing.assert_allclose(report.to_segments[:, 0], [1.8, 0.8])
    assert report.minimum == pytest.approx(0.4)


def test_obstacle_builders():
    edges = polygon([[0, 0], [1, 0], [1, 1]], density=2.0)
    assert len(edges) == 3
    np.testing.assert_allclose([e.charge for e in edges], [2.0, 2.0, 2.0 * np.sqrt(2)])
    assert len(box([0, 0, 0], [1, 2, 3])) == 12
    with pytest.raises(errors.ParameterError):
        LineCharge([0, 0], [0, 0])
    with pytest.raises(errors.ShapeError):
        ObstacleSet([PointCharge([0, 0]), PointCharge([0, 0, 0])])
    with pytest.raises(errors.ShapeError):
        ElectricPotential(Arm.planar(3), [PointCharge([0, 0, 1])])
    with pytest.raises(errors.ParameterError):
        ElectricPotential(Arm.planar(3), [PointCharge([0, 1])], link_charge=-1.0)


def test_link_touching_point_charge_raises_contact_error():
    arm = Arm.planar(3, 0.5)
    field = ElectricPotential(arm, [PointCharge([0.75, 0.0])])  # on the second link
    with pytest.raises(errors.ContactError):
        field.gradient(arm.kinematics(np.zeros(3)))


def test_step_control_never_tunnels_through_a_line_charge():
    # A line charge is no barrier, and one coarse tick can carry a link straight through it. The
    # step control keeps every chain point's motion per tick below half its distance to the
    # obstacle, so the links stay on their side while the field gets to act.
    arm = Arm.planar(3, 0.5)
    q0 = np.array([0.2, 0.0, 0.0])
    field = ElectricPotential(arm, [wall([0.2, 0.45], [1.6, 0.45], 0.5)])
    potential = field + StiffnessPotential(1.0, q0)
    target, dt = np.array([1.0, 0.9]), 0.05

    def crossed(before, after):
        """Whether any chain point's straight-line motion cuts the wall segment."""
        a, b = np.array([0.2, 0.45]), np.array([1.6, 0.45])

        def side(p, u, v):
            du, dv = v[..., 0] - u[..., 0], v[..., 1] - u[..., 1]
            return np.sign(du * (p[..., 1] - u[..., 1]) - dv * (p[..., 0] - u[..., 0]))

        cut = (side(before, a, b) != side(after, a, b)) & (
            side(a, before, after) != side(b, before, after)
        )
        return bool(cut.any())

    unguarded = GradientProjection(arm, potential, task_gain=20.0, clearance_fraction=None)
    q1 = arm.integrate(q0, dt * unguarded.step(q0, target, dt))
    assert crossed(arm.points(q0), arm.points(q1))  # one coarse tick tunnels
    guarded = GradientProjection(arm, potential, task_gain=20.0)
    q = q0.copy()
    for _ in range(30):
        before = arm.points(q)
        distance = field.singular_distance(arm.kinematics(q))
        q = arm.integrate(q, dt * guarded.step(q, target, dt))
        # The cap holds to first order: allow the second-order term of the rotation.
        moved = np.linalg.norm(arm.points(q) - before, axis=1).max()
        assert moved <= 0.5 * distance * (1 + 0.1)
        assert not crossed(before, arm.points(q))


def test_moving_obstacle_pushes_and_arm_returns():
    """Example 2 in small: tip held, an obstacle passes over the arm and leaves."""
    arm = Arm.planar(8, 0.5)
    q0 = np.r_[1.2, np.full(7, -2.4 / 7)]
    top = arm.points(q0)[:, 1].max()
    far = np.array([25.0, top - 0.15])

    def path(t):
        s = np.clip(t / 3.0, 0, 1) if t < 3 else np.clip(2 - t / 3.0, 0, 1)
        return far + s * (np.array([1.6, far[1]]) - far)

    mover = PointCharge(far, 1.0, trajectory=path)
    scene = ObstacleSet([mover])
    potential = StiffnessPotential(8.0, q0) + ElectricPotential(arm, scene)
    law = GradientProjection(arm, potential, null_gain=1.0, task_gain=10.0)
    tip = arm.tip_position(q0)
    dt = 0.01
    q = q0.copy()
    for _ in range(3000):  # settle at rest with the obstacle far away
        q = arm.integrate(q, dt * law.step(q, tip, dt))
    start = q.copy()
    deflection, min_clear = 0.0, np.inf
    for i in range(1500):
        scene.update(i * dt)
        q = arm.integrate(q, dt * law.step(q, tip, dt))
        deflection = max(deflection, float(np.abs(q - start).max()))
        min_clear = min(min_clear, clearances(arm.kinematics(q), scene).minimum)
    assert deflection > 0.05  # the hump yielded
    assert min_clear > 0
    np.testing.assert_allclose(q, start, atol=1e-4)
    np.testing.assert_allclose(arm.tip_position(q), tip, atol=1e-9)


@pytest.mark.parametrize("kind", ["planar", "snake"])
def test_link_distance_joint_gradients_match_finite_differences(kind, rng):
    from hrqp.electric import link_distances

    arm = Arm.planar(6, 0.4) if kind == "planar" else Arm.snake(6, 0.4)
    scene = ObstacleSet(_scene_2d() if kind == "planar" else _scene_3d())
    q = rng.uniform(-0.5, 0.5, arm.nq)
    d = link_distances(arm.kinematics(q), scene, link_radius=0.01)
    link = np.repeat(np.arange(arm.n_links), d.distance.shape[1])
    obstacle = np.tile(np.arange(d.distance.shape[1]), arm.n_links)
    rows = d.joint_gradient(arm.kinematics(q), link, obstacle)
    smooth = d.distance.ravel() > 0  # a link crossing an obstacle segment has no gradient
    assert smooth.sum() > 10
    h = 1e-7
    for j in range(arm.nv):
        e = np.zeros(arm.nv)
        e[j] = h
        plus = link_distances(arm.kinematics(arm.integrate(q, e)), scene, 0.01).distance
        minus = link_distances(arm.kinematics(arm.integrate(q, -e)), scene, 0.01).distance
        fd = ((plus - minus) / (2 * h)).ravel()
        np.testing.assert_allclose(rows[smooth, j], fd[smooth], atol=1e-6)
    # Surface distances: the obstacle's and the link's radii are subtracted.
    raw = link_distances(arm.kinematics(q), scene).distance
    np.testing.assert_allclose(d.distance, raw - 0.01)


def test_link_distances_are_computed_once_per_state_and_follow_moved_obstacles(monkeypatch):
    import hrqp.coulomb as coulomb
    from hrqp.electric import link_distances

    calls = []
    real = coulomb.ps_distances
    monkeypatch.setattr(coulomb, "ps_distances", lambda *a: calls.append(1) or real(*a))
    arm = Arm.planar(6, 0.5)
    ob = PointCharge([1.0, 1.0])
    scene = ObstacleSet([ob])
    field = ElectricPotential(arm, scene)
    state = arm.kinematics(np.full(6, 0.1))
    first = link_distances(state, scene).distance.copy()
    link_distances(state, scene, link_radius=0.01)  # the QP's clearance rows
    field.clearances(state)  # the run's metrics
    assert len(calls) == 1
    ob.position = [1.0, 0.6]  # moved in place: the same state must not serve stale distances
    moved = link_distances(state, scene).distance
    assert len(calls) == 2
    assert not np.allclose(moved, first)


# --- the fused kernel of planar chains with rigid links (revolute joints only) ---------------

# PLANAR_MIXED_URDF with its prismatic joint made revolute: flipped and continuous axes, all
# links rigid.
PLANAR_FLIPPED_URDF = PLANAR_MIXED_URDF.replace(
    '<joint name="j2" type="prismatic">', '<joint name="j2" type="revolute">'
).replace('<axis xyz="0.8 0.6 0"/>', '<axis xyz="0 0 1"/>')


def _pair_kernel_oracle(arm, field, q):
    """Energy and joint gradient from the public pair kernel and Pinocchio's joint Jacobians."""
    from hrqp import coulomb

    state = arm.kinematics(q)
    pts, obs = state.points, field.obstacles
    res = coulomb.point_segment_energy(
        pts[:-1], pts[1:], field.link_charge, obs.points, obs.point_charges, k=field.k
    )
    force = np.zeros_like(pts)  # dV/dp at the chain points, task coordinates
    force[:-1] += res.grad_start
    force[1:] += res.grad_end
    ref = PinocchioReference(arm)
    model, data = ref.model, ref.data
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    frame = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    basis = arm.task_basis  # (3, 2): world = origin + basis @ task
    total = np.zeros(arm.nv)
    for k in range(1, model.njoints):
        total += pin.getJointJacobian(model, data, k, frame)[:3].T @ (basis @ force[k - 1])
    total += pin.getFrameJacobian(model, data, ref.tip_id, frame)[:3].T @ (basis @ force[-1])
    return res.value, total


@pytest.mark.parametrize("kind", ["planar", "snake"])
@pytest.mark.parametrize("n", [12, 90])  # the triangular-product and the cumulative-sum paths
def test_fused_field_matches_pair_kernel_and_pinocchio(kind, n, rng):
    arm = Arm.planar(n, 6.0 / n) if kind == "planar" else Arm.snake(n, 6.0 / n)
    low, high = ([-2, -2], [6, 4]) if kind == "planar" else ([-2, -2, -2], [6, 4, 2])
    points = [PointCharge(rng.uniform(low, high), rng.uniform(0.2, 2)) for _ in range(7)]
    field = ElectricPotential(arm, points, link_charge=rng.uniform(0.3, 1.5, n), k=0.7)
    assert field._rigid  # the fused kernel is the one under test
    for _ in range(3):
        q = rng.uniform(-0.5, 0.5, arm.nq)
        value, grad = field.value_and_gradient(arm.kinematics(q))
        ref_value, ref_grad = _pair_kernel_oracle(arm, field, q)
        assert value == pytest.approx(ref_value, rel=1e-13)
        np.testing.assert_allclose(grad, ref_grad, rtol=1e-11, atol=1e-12 * np.abs(ref_grad).max())


def test_fused_planar_field_on_flipped_and_continuous_axes(rng):
    arm = Arm.from_urdf(PLANAR_FLIPPED_URDF, tip="tip")
    assert arm.is_planar
    assert arm.nq == arm.nv + 1  # one continuous joint: (cos, sin)
    field = ElectricPotential(arm, [PointCharge([0.9, 0.9], 1.2), PointCharge([0.1, -0.6], 0.5)])
    assert field._rigid
    for _ in range(3):
        q = arm.random_configuration(rng)
        value, grad = field.value_and_gradient(arm.kinematics(q))
        ref_value, ref_grad = _pair_kernel_oracle(arm, field, q)
        assert value == pytest.approx(ref_value, rel=1e-13)
        np.testing.assert_allclose(grad, ref_grad, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(grad, _fd_gradient(field, arm, q), rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("kind", ["planar", "snake"])
def test_fused_field_near_and_at_contact(kind):
    from hrqp import coulomb

    arm = Arm.planar(3, 0.5) if kind == "planar" else Arm.snake(3, 0.5)
    q = np.zeros(arm.nq)
    along = arm.kinematics(q).points  # a straight chain along x
    pad = [] if kind == "planar" else [0.0]
    for gap in (1e-9, 1e-6):  # close, not touching: finite and equal to the pair kernel
        point = [0.6, gap, *pad]
        field = ElectricPotential(arm, [PointCharge(point)])
        ref = coulomb.point_segment_energy(along[:-1], along[1:], np.ones(3), [point], [1.0])
        assert field.value(arm.kinematics(q)) == pytest.approx(ref.value, rel=1e-12)
        assert np.isfinite(field.gradient(arm.kinematics(q))).all()
    for point in ([0.6, 1e-14], [0.5, 0.0], [1.5, 0.0]):  # on a link, on a joint, on the tip
        field = ElectricPotential(arm, [PointCharge([*point, *pad])])
        with pytest.raises(errors.ContactError):
            field.value_and_gradient(arm.kinematics(q))


def test_fused_planar_field_follows_moved_obstacles_and_changed_charges(rng):
    arm = Arm.planar(6, 0.4)
    obstacle = PointCharge([1.0, 0.8], 1.0)
    field = ElectricPotential(arm, [obstacle, PointCharge([2.0, -0.5], 0.5)])
    q = rng.uniform(-0.3, 0.3, 6)
    field.value_and_gradient(arm.kinematics(q))
    obstacle.position = [1.2, 0.5]  # moved in place between ticks
    field.link_charge[:] = np.linspace(0.5, 2.0, 6)  # and the link charges changed in place
    value, grad = field.value_and_gradient(arm.kinematics(q))
    ref_value, ref_grad = _pair_kernel_oracle(arm, field, q)
    assert value == pytest.approx(ref_value, rel=1e-13)
    np.testing.assert_allclose(grad, ref_grad, rtol=1e-11, atol=1e-13)


def test_uncharged_line_charges_change_nothing_and_a_charge_given_later_counts(rng):
    """A line of zero charge (a service's parked slot) adds exactly nothing; once charged in
    place, the field is the one built with that charge (the quadrature-checked kernels)."""
    arm = Arm.planar(8, 0.5)
    points = [PointCharge([1.0, 0.8], 1.0), PointCharge([2.5, -0.6], 0.5)]
    parked = LineCharge([1.5, 0.9], [2.0, 1.1], 0.0)
    with_slot = ElectricPotential(arm, [*points, parked])
    without = ElectricPotential(arm, [PointCharge(p.position, p.charge) for p in points])
    q = rng.uniform(-0.3, 0.3, 8)
    value, grad = with_slot.value_and_gradient(arm.kinematics(q))
    ref_value, ref_grad = without.value_and_gradient(arm.kinematics(q))
    assert value == ref_value
    np.testing.assert_array_equal(grad, ref_grad)
    parked.charge = 0.7
    line = LineCharge([1.5, 0.9], [2.0, 1.1], 0.7)
    charged = ElectricPotential(arm, [*(PointCharge(p.position, p.charge) for p in points), line])
    value, grad = with_slot.value_and_gradient(arm.kinematics(q))
    ref_value, ref_grad = charged.value_and_gradient(arm.kinematics(q))
    assert value != pytest.approx(without.value(arm.kinematics(q)), rel=1e-3)
    assert value == pytest.approx(ref_value, rel=1e-14)
    np.testing.assert_allclose(grad, ref_grad, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("kind", ["planar", "snake"])
def test_the_gradient_alone_then_the_value_are_what_one_evaluation_gives(kind, rng):
    """A control tick asks for the gradient alone (no energy computed); the value asked for
    later at the same state is added to the cached evaluation: both equal, bit for bit, a
    fresh potential's ``value_and_gradient``, with point and line obstacles."""
    arm = Arm.planar(12, 0.4) if kind == "planar" else Arm.snake(12, 0.4)
    d = arm.task_dim
    for _ in range(4):
        q = rng.uniform(-0.5, 0.5, arm.nq)
        state = arm.kinematics(q)
        centres = state.points[rng.integers(1, 12, 4)] + rng.uniform(0.2, 0.6, (4, d))
        obstacles = [PointCharge(c, 0.8) for c in centres[:2]]
        obstacles += [LineCharge(c, c + 0.3 * np.eye(d)[0], 0.6) for c in centres[2:]]
        scene = ObstacleSet(obstacles)
        tick, fresh = ElectricPotential(arm, scene), ElectricPotential(arm, scene)
        grad = tick.gradient(state)
        value = tick.value(state)
        ref_value, ref_grad = fresh.value_and_gradient(state)
        np.testing.assert_array_equal(grad, ref_grad)
        assert value == ref_value
        both = tick.value_and_gradient(state)
        assert both[0] == value
        np.testing.assert_array_equal(both[1], grad)


@pytest.mark.parametrize("kind", ["planar", "snake"])
def test_fused_singular_distance_is_the_exact_link_point_distance(kind, rng):
    from hrqp import coulomb

    arm = Arm.planar(15, 0.3) if kind == "planar" else Arm.snake(15, 0.3)
    d = arm.task_dim
    points = rng.uniform([-1, -2, -1][:d], [4, 2, 1][:d], (9, d))
    field = ElectricPotential(arm, [PointCharge(p) for p in points])
    for _ in range(5):
        q = rng.uniform(-0.6, 0.6, arm.nq)
        state = arm.kinematics(q)
        field.value_and_gradient(state)  # the distance reuses this evaluation's arrays
        field.gradient(
            arm.kinematics(q + 0.01)
        )  # an evaluation elsewhere (the null-space probe) in between
        ref = coulomb.point_segment_distances(state.points[:-1], state.points[1:], points)
        assert field.singular_distance(state) == pytest.approx(ref.distance.min(), rel=1e-12)
    field.obstacles.points[0] = state.points[3]  # moved in place onto a joint: distance 0
    assert field.singular_distance(state) == pytest.approx(0.0, abs=1e-12)


def test_link_distance_gradients_of_a_chain_with_a_prismatic_joint(rng):
    """Links that stretch (a prismatic joint) take the two-end-point path; still exact."""
    from hrqp.electric import link_distances

    arm = Arm.from_urdf(PLANAR_MIXED_URDF, tip="tip")
    scene = ObstacleSet([PointCharge([0.9, 0.9]), LineCharge([1.4, -0.2], [1.6, 1.0])])
    q = arm.random_configuration(rng)
    state = arm.kinematics(q)
    assert not state.rigid_links
    with pytest.raises(errors.ParameterError):
        state.attached_point_gradients(np.array([0]), np.zeros((1, 2)), np.ones((1, 2)))
    rigid = Arm.planar(4, 0.5).kinematics(np.zeros(4))
    for bad in (np.array([4]), np.array([-1])):  # outside [0, n)
        with pytest.raises(errors.ParameterError):
            rigid.attached_point_gradients(bad, np.zeros((1, 2)), np.ones((1, 2)))
    with pytest.raises(errors.ShapeError):  # P points for P links, task_dim coordinates
        rigid.attached_point_gradients(np.array([0, 1]), np.zeros((1, 2)), np.ones((1, 2)))
    d = link_distances(state, scene)
    link = np.repeat(np.arange(arm.n_links), 2)
    obstacle = np.tile(np.arange(2), arm.n_links)
    rows = d.joint_gradient(state, link, obstacle)
    h = 1e-7
    for j in range(arm.nv):
        e = np.zeros(arm.nv)
        e[j] = h
        plus = link_distances(arm.kinematics(arm.integrate(q, e)), scene).distance.ravel()
        minus = link_distances(arm.kinematics(arm.integrate(q, -e)), scene).distance.ravel()
        np.testing.assert_allclose(rows[:, j], (plus - minus) / (2 * h), atol=1e-6)


# ------------------------------------------------------------------------------- real arms
@pytest.mark.parametrize("name", ["panda", "xarm7", "pr2"])
def test_the_field_on_real_arms_with_coincident_joint_origins(name, rng):
    """Zero-length links are points of the chain, not charges: the field, its gradient
    (finite differences) and the step-controlled law work on the Panda, xArm7 and PR2."""
    arm, q0 = real_arm(name)
    assert (arm.link_lengths(q0) < 1e-12).sum() >= 2  # the coincident origins
    tip = arm.tip_position(q0)
    obstacles = [
        PointCharge(tip + [0.1, 0.15, 0.05], 0.3, radius=0.02),
        LineCharge(tip + [-0.2, -0.2, -0.1], tip + [0.1, -0.25, 0.2], 0.4),
    ]
    field = ElectricPotential(arm, obstacles, link_charge=0.5, k=0.1)
    for _ in range(4):
        q = arm.integrate(q0, rng.uniform(-0.2, 0.2, arm.nv))
        assert np.isfinite(field.value(arm.kinematics(q)))
        np.testing.assert_allclose(
            field.gradient(arm.kinematics(q)), _fd_gradient(field, arm, q), rtol=1e-6, atol=1e-8
        )
    law = GradientProjection(arm, StiffnessPotential(1.0, q0, arm) + field, task_gain=2.0)
    run = rollout(law, q0, lambda t: (tip + [0.0, 0.1, 0.0], None), 0.01, 50)
    assert np.isfinite(run.q).all()
    assert np.linalg.norm(run.tip[-1] - (tip + [0.0, 0.1, 0.0])) < 0.05
