"""Kinematics against Pinocchio on the same URDF and against central finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import BRANCHING_URDF, MIXED_URDF, PLANAR_MIXED_URDF, PinocchioReference

from hrqp import Arm


def _arms() -> dict[str, Arm]:
    return {
        "planar": Arm.planar(7, [0.3, 0.5, 0.4, 0.6, 0.2, 0.5, 0.45]),
        "snake": Arm.snake(6, 0.4),
        "mixed": Arm.from_urdf(MIXED_URDF),
        "planar_mixed": Arm.from_urdf(PLANAR_MIXED_URDF),
        "planar_as_spatial": Arm.from_urdf(PLANAR_MIXED_URDF, task_dim=3),
        "branching": Arm.from_urdf(BRANCHING_URDF, tip="finger_left"),
    }


ARMS = _arms()


def _fd_jacobian(arm: Arm, q: np.ndarray, fun, h: float = 1e-6) -> np.ndarray:
    cols = []
    for j in range(arm.nv):
        e = np.zeros(arm.nv)
        e[j] = h
        cols.append((fun(arm.integrate(q, e)) - fun(arm.integrate(q, -e))) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("name", ARMS)
def test_points_and_jacobian_match_pinocchio(name: str, rng: np.random.Generator) -> None:
    arm = ARMS[name]
    ref = PinocchioReference(arm)
    basis, origin = arm.task_basis, arm.task_origin
    for _ in range(5):
        q = arm.random_configuration(rng)
        np.testing.assert_allclose(arm.to_world(arm.points(q)), ref.world_points(q), atol=1e-12)
        np.testing.assert_allclose(
            basis @ arm.tip_jacobian(q), ref.world_tip_jacobian(q), atol=1e-12
        )
        # Planar arms: the motion is in the plane, nothing is lost by the projection.
        np.testing.assert_allclose(
            origin + basis @ arm.tip_position(q), ref.world_points(q)[-1], atol=1e-12
        )


@pytest.mark.parametrize("name", ARMS)
def test_jacobian_matches_finite_differences(name: str, rng: np.random.Generator) -> None:
    arm = ARMS[name]
    q = arm.random_configuration(rng)
    fd = _fd_jacobian(arm, q, arm.tip_position)
    np.testing.assert_allclose(arm.tip_jacobian(q), fd, atol=1e-8)


@pytest.mark.parametrize("name", ARMS)
def test_force_mapping_equals_explicit_sum(name: str, rng: np.random.Generator) -> None:
    arm = ARMS[name]
    q = arm.random_configuration(rng)
    forces = rng.normal(size=(arm.n_points, arm.task_dim))
    # Oracle: every point Jacobian by finite differences of the points, then sum J_k^T F_k.
    jacs = _fd_jacobian(arm, q, arm.points)  # (n_points, task_dim, nv)
    explicit = np.einsum("kdj,kd->j", jacs, forces)
    np.testing.assert_allclose(arm.joint_torques(q, forces), explicit, atol=1e-7)


def test_force_mapping_equals_pinocchio_frame_jacobians(rng: np.random.Generator) -> None:
    import pinocchio as pin

    arm = ARMS["mixed"]
    model, data = arm.model, arm.model.createData()
    q = arm.random_configuration(rng)
    forces = rng.normal(size=(arm.n_points, 3))
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    total = np.zeros(arm.nv)
    for k in range(1, model.njoints):
        jac = pin.getJointJacobian(model, data, k, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
        total += jac.T @ forces[k - 1]
    tip = model.getFrameId(arm.tip_frame)
    jac = pin.getFrameJacobian(model, data, tip, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
    total += jac.T @ forces[-1]
    np.testing.assert_allclose(arm.joint_torques(q, forces), total, atol=1e-12)


@pytest.mark.parametrize("name", ARMS)
def test_tip_hessian_contraction_matches_finite_differences(
    name: str, rng: np.random.Generator
) -> None:
    arm = ARMS[name]
    q = arm.random_configuration(rng)
    lam = rng.normal(size=arm.task_dim)
    # d/dq_k of (J^T lambda)_j, by central differences of the analytic Jacobian.
    fd = _fd_jacobian(arm, q, lambda qq: arm.tip_jacobian(qq).T @ lam)
    gamma = arm.tip_hessian(q, lam)
    np.testing.assert_allclose(gamma, fd, atol=1e-7)
    np.testing.assert_allclose(gamma, gamma.T, atol=1e-12)


def test_planar_detection_and_task_dim() -> None:
    assert ARMS["planar"].task_dim == 2
    assert ARMS["planar_mixed"].task_dim == 2
    assert ARMS["snake"].task_dim == 3
    assert ARMS["mixed"].task_dim == 3
    # A planar arm's tip Jacobian has full row rank in its plane coordinates.
    arm = ARMS["planar"]
    q = np.full(arm.nq, 0.2)
    assert np.linalg.matrix_rank(arm.tip_jacobian(q)) == 2


def test_mixed_joint_bookkeeping() -> None:
    arm = ARMS["mixed"]
    assert (arm.nq, arm.nv) == (5, 4)  # one continuous joint: (cos, sin)
    assert arm.continuous.tolist() == [True, False, False, False]
    assert arm.revolute.tolist() == [True, False, True, True]
    np.testing.assert_allclose(arm.position_lower, [-np.inf, -0.2, -1.0, -2.0])
    np.testing.assert_allclose(arm.velocity_limit[1:], [0.5, 3.0, 3.0])
    theta = np.array([2.5, 0.1, -0.3, 0.7])
    q = arm.configuration(theta)
    np.testing.assert_allclose(arm.joint_coordinates(q), theta)
    np.testing.assert_allclose(
        arm.difference(q, arm.integrate(q, [3.0, 0.1, 0, 0])), [3.0, 0.1, 0, 0]
    )


def test_branching_tree_keeps_only_the_path_to_tip() -> None:
    arm = Arm.from_urdf(BRANCHING_URDF, tip="finger_left")
    assert arm.joint_names == ["j1", "j2", "j3", "left"]
    arm = Arm.from_urdf(BRANCHING_URDF, tip="palm")
    assert arm.joint_names == ["j1", "j2", "j3"]


@pytest.mark.parametrize("kind", ["planar", "snake"])
def test_thousand_joint_chain_is_exact_and_small(kind: str) -> None:
    import resource

    arm = Arm.planar(1000, 0.01) if kind == "planar" else Arm.snake(1000, 0.01)
    rng = np.random.default_rng(1)
    q = rng.uniform(-0.05, 0.05, arm.nq)
    # Oracle: Pinocchio on the first 40 joints (a sub-chain it can afford) gives the same points.
    sub = Arm.planar(40, 0.01) if kind == "planar" else Arm.snake(40, 0.01)
    np.testing.assert_allclose(
        arm.points(q)[:40],
        PinocchioReference(sub).world_points(q[:40])[:40, : arm.task_dim],
        atol=1e-12,
    )
    jac = arm.tip_jacobian(q)
    assert jac.shape == (arm.task_dim, 1000)
    fd = _fd_jacobian(arm, q, arm.tip_position)
    np.testing.assert_allclose(jac, fd, atol=1e-8)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    assert peak_mb < 1024


@pytest.mark.parametrize("name", ARMS)
def test_point_gradients_are_rows_of_point_jacobians(name: str, rng: np.random.Generator) -> None:
    arm = ARMS[name]
    q = arm.random_configuration(rng)
    jacs = _fd_jacobian(arm, q, arm.points)  # (n_points, task_dim, nv)
    index = rng.integers(0, arm.n_points, size=7)
    vectors = rng.normal(size=(7, arm.task_dim))
    rows = arm.kinematics(q).point_gradients(index, vectors)
    np.testing.assert_allclose(rows, np.einsum("pdj,pd->pj", jacs[index], vectors), atol=1e-7)


@pytest.mark.parametrize("name", ARMS)
def test_point_velocities_are_jacobian_times_qdot(name: str, rng: np.random.Generator) -> None:
    arm = ARMS[name]
    q = arm.random_configuration(rng)
    qdot = rng.normal(size=arm.nv)
    jacs = _fd_jacobian(arm, q, arm.points)
    np.testing.assert_allclose(arm.kinematics(q).point_velocities(qdot), jacs @ qdot, atol=1e-7)


@pytest.mark.parametrize("name", ARMS)
def test_max_point_speed_is_the_fastest_chain_point(name: str, rng: np.random.Generator) -> None:
    arm = ARMS[name]
    for _ in range(3):
        q = arm.random_configuration(rng)
        qdot = rng.normal(size=arm.nv)
        jacs = _fd_jacobian(arm, q, arm.points)
        speeds = np.linalg.norm(jacs @ qdot, axis=1)
        state = arm.kinematics(q)
        assert state.max_point_speed(qdot) == pytest.approx(speeds.max(), rel=1e-6)
        assert state.max_point_speed(qdot[::-1].copy()[::-1]) == state.max_point_speed(qdot)
    assert state.max_point_speed(np.zeros(arm.nv)) == 0.0
    from hrqp.errors import ShapeError

    with pytest.raises(ShapeError, match="qdot"):
        state.max_point_speed(np.zeros(arm.nv + 1))


def _attached_fd(arm: Arm, q: np.ndarray, link: np.ndarray, points: np.ndarray, h: float = 1e-6):
    """Finite-difference Jacobians ``(P, 2, nv)`` of points fixed in the bodies of ``link``."""

    def frame(qq):
        z = arm.points(qq) @ np.array([1.0, 1j])
        return z[link], (z[link + 1] - z[link]) / np.abs(z[link + 1] - z[link])

    origin, axis = frame(q)
    local = (points @ np.array([1.0, 1j]) - origin) / axis  # coordinates in the link frame
    cols = []
    for j in range(arm.nv):
        e = np.zeros(arm.nv)
        e[j] = h
        (o1, a1), (o0, a0) = frame(q + e), frame(q - e)
        d = (o1 + a1 * local - o0 - a0 * local) / (2 * h)
        cols.append(np.stack([d.real, d.imag], axis=1))
    return np.stack(cols, axis=2)


@pytest.mark.parametrize("n", [12, 400])  # complex products; the real product (P n > 2048)
def test_attached_point_rows_match_finite_differences(n: int, rng: np.random.Generator) -> None:
    from hrqp.kinematics import COMPLEX_ROWS_MAX

    arm = Arm.planar(n, 4.0 / n)
    q = rng.uniform(-0.3, 0.3, n)
    state = arm.kinematics(q)
    p = 8
    link = np.sort(rng.integers(0, n, p))
    points = rng.normal(size=(p, 2))
    vectors = rng.normal(size=(p, 2))
    assert (p * n > COMPLEX_ROWS_MAX) == (n == 400)
    ref = np.einsum("pd,pdj->pj", vectors, _attached_fd(arm, q, link, points))
    rows = state.attached_point_gradients(link, points, vectors)
    np.testing.assert_allclose(rows, ref, rtol=0, atol=1e-7 * np.abs(ref).max())
    w = (vectors @ np.array([1.0, 1j])).conj()
    out = np.empty((p, n))
    got = state.kernel.attached_rows(state, link, points @ np.array([1.0, 1j]), w, out=out)
    assert got is out
    np.testing.assert_allclose(out, rows, rtol=0, atol=1e-15 * np.abs(rows).max())
    neg = state.kernel.attached_rows(
        state, link, points @ np.array([1.0, 1j]), w, out=np.empty((p, n)), negate=True
    )
    np.testing.assert_allclose(neg, -rows, rtol=0, atol=1e-15 * np.abs(rows).max())
