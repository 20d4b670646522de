"""The QP controller (hrqp.qp.controller): eq. 11 without active limits, limits, robustness,
the safe stop, the tick's budget."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers
from conftest import PERSISTENT_SOLVERS, circle_target, exact_qp, long_arm_scene
from scipy.optimize import minimize

from hrqp import Arm, GradientProjection, StiffnessPotential, rollout
from hrqp.errors import NonFiniteError, ParameterError, SolverError
from hrqp.qp import (
    AccelerationLimit,
    ClearanceLimit,
    PositionLimit,
    QPController,
    QPStatusCode,
    RowLimit,
    SolveStatus,
    VelocityLimit,
)


def _free_arm(n: int) -> Arm:
    """An arm whose limits are far away, so no inequality is active."""
    return Arm.planar(n, 10.0 / n, lower=-50.0, upper=50.0, velocity=1e5)


# ------------------------------------------------------------------ equivalence with eq. 11
@pytest.mark.parametrize("solver", PERSISTENT_SOLVERS)
@pytest.mark.parametrize("n", [10, 20, 100])
def test_equals_gradient_projection_without_active_inequalities(solver, n, rng):
    arm = _free_arm(n)
    pot = StiffnessPotential(np.linspace(0.5, 2.0, n), rng.uniform(-0.3, 0.3, n), arm)
    gp = GradientProjection(arm, pot, null_gain=0.7, task_gain=5.0)
    qp = QPController(arm, pot, solver, null_gain=0.7, task_gain=5.0)
    for _ in range(8):  # one workspace across ticks: warm starts and in-place updates
        q = rng.uniform(-0.6, 0.6, n)
        target = arm.tip_position(q) + rng.normal(0.0, 0.2, 2)
        expected = gp.step(q, target, 0.01)
        got = qp.step(q, target, 0.01)
        assert qp.status.code is QPStatusCode.OPTIMAL
        assert np.all(expected > qp.lower)
        assert np.all(expected < qp.upper)
        assert np.linalg.norm(got - expected) <= 1e-6 * np.linalg.norm(expected)


def test_equivalence_with_a_spatial_arm(rng):
    arm = Arm.snake(12, 0.3, lower=-50, upper=50, velocity=1e5)
    pot = StiffnessPotential(1.0, np.zeros(12), arm)
    gp = GradientProjection(arm, pot)
    for solver in PERSISTENT_SOLVERS:
        qp = QPController(arm, pot, solver)
        q = rng.uniform(-0.5, 0.5, 12)
        target = arm.tip_position(q) + 0.1
        expected = gp.step(q, target, 0.01)
        np.testing.assert_allclose(
            qp.step(q, target, 0.01), expected, rtol=0, atol=1e-6 * np.linalg.norm(expected)
        )


# ------------------------------------------------------------------ joint limits
def _limits_task():
    arm = Arm.planar(10, 0.5, lower=-0.4, upper=0.4, velocity=2.0)
    pot = StiffnessPotential(np.geomspace(0.02, 50.0, 10), np.zeros(10), arm)
    q0 = np.full(10, 0.1)
    start, goal = arm.tip_position(q0), np.array([2.0, 3.0])

    def reference(t):
        return start + min(t / 2.0, 1.0) * (goal - start), None

    return arm, pot, q0, goal, reference


@pytest.mark.parametrize("solver", [*PERSISTENT_SOLVERS, "daqp"])
def test_limits_hold_where_gradient_projection_breaks_them(solver):
    arm, pot, q0, goal, reference = _limits_task()
    free = rollout(GradientProjection(arm, pot), q0, reference, 0.01, 300)
    assert free.q.max() > 0.4 + 0.1  # the unconstrained law goes well past a limit
    qp = QPController(arm, pot, solver)
    run = rollout(qp, q0, reference, 0.01, 300)
    assert run.q.max() <= 0.4 + 1e-9
    assert run.q.min() >= -0.4 - 1e-9
    assert np.abs(run.qdot).max() <= 2.0
    # Tracked as well as the limits allow: scipy's best tip error inside the box is ~0.
    best = minimize(
        lambda q: np.sum((arm.tip_position(q) - goal) ** 2), q0, bounds=[(-0.4, 0.4)] * 10
    )
    assert np.sqrt(best.fun) < 1e-3
    assert np.linalg.norm(run.tip[-1] - goal) < 1e-4


def test_constrained_tick_matches_an_active_set_solver(rng):
    # With active bounds, OSQP (polished) and Clarabel agree with daqp (exact active set).
    arm, pot, q0, goal, _ = _limits_task()
    q = np.clip(q0 + rng.uniform(-0.3, 0.3, 10), -0.39, 0.39)
    commands = {}
    for solver in ["osqp", "clarabel", "daqp"]:
        ctrl = QPController(arm, pot, solver)
        commands[solver] = ctrl.step(q, goal, 0.01)
    assert (
        np.isclose(commands["daqp"], ctrl.upper).any()
        or np.isclose(commands["daqp"], ctrl.lower).any()
    )
    np.testing.assert_allclose(commands["osqp"], commands["daqp"], atol=1e-6)
    np.testing.assert_allclose(commands["clarabel"], commands["daqp"], atol=1e-5)


@pytest.mark.parametrize("solver", PERSISTENT_SOLVERS)
def test_velocity_limits_never_exceeded(solver, rng):
    arm = Arm.planar(20, 0.5, lower=-3.0, upper=3.0, velocity=0.5)
    pot = StiffnessPotential(1.0, np.zeros(20), arm)
    qp = QPController(arm, pot, solver, task_gain=50.0)
    q0 = rng.uniform(-0.3, 0.3, 20)
    far = arm.tip_position(q0) + np.array([-4.0, 3.0])
    run = rollout(qp, q0, lambda t: (far, np.array([5.0, 0.0])), 0.01, 60)
    assert np.abs(run.qdot).max() <= 0.5  # exact: the command is clipped into the box


def test_acceleration_limits(rng):
    arm = Arm.planar(10, 0.5, lower=-3.0, upper=3.0, velocity=5.0)
    pot = StiffnessPotential(1.0, np.zeros(10), arm)
    limits = [VelocityLimit(arm), PositionLimit(arm), AccelerationLimit(arm, 20.0)]
    qp = QPController(arm, pot, "osqp", limits)
    q0 = rng.uniform(-0.3, 0.3, 10)
    run = rollout(qp, q0, lambda t: (np.array([2.0, 3.0]), None), 0.01, 50)
    assert np.abs(np.diff(run.qdot, axis=0)).max() <= 20.0 * 0.01 + 1e-12
    assert np.abs(run.qdot[0]).max() <= 20.0 * 0.01 + 1e-12  # the arm starts at rest
    assert np.abs(run.qdot).max() > 1.0  # and speeds up within the limit
    qp.reset(velocity=np.full(10, 0.5))  # a controller taking over a moving arm
    first = qp.step(q0, np.array([2.0, 3.0]), 0.01)
    assert np.abs(first - 0.5).max() <= 20.0 * 0.01 + 1e-12


def test_continuous_joints_are_unbounded_in_position():
    from conftest import PLANAR_MIXED_URDF

    arm = Arm.from_urdf(PLANAR_MIXED_URDF)
    pot = StiffnessPotential(1.0, arm.neutral(), arm)
    qp = QPController(arm, pot)
    qp.step(arm.neutral(), arm.tip_position(arm.neutral()) + 0.05, 0.01)
    cont = arm.continuous
    assert cont.any()
    assert np.all(qp.upper[cont] == np.inf)
    assert np.all(qp.lower[cont] == -np.inf)
    assert np.all(np.isfinite(qp.upper[~cont]))


# ------------------------------------------------------------------ robustness
@pytest.mark.parametrize("solver", [*PERSISTENT_SOLVERS, "daqp"])
def test_start_outside_a_limit_recovers(solver, rng):
    arm = Arm.planar(10, 0.5, lower=-0.5, upper=0.5, velocity=1.0)
    pot = StiffnessPotential(1.0, np.zeros(10), arm)
    qp = QPController(arm, pot, solver)
    q0 = rng.uniform(-0.2, 0.2, 10)
    q0[2], q0[6] = 0.8, -0.65  # 0.3 and 0.15 rad outside: 30 and 15 ticks at 1 rad/s
    target = arm.tip_position(q0)
    run = rollout(qp, q0, lambda t: (target, None), 0.01, 45)
    excess = np.maximum(run.q - 0.5, -0.5 - run.q).max(axis=1)
    assert np.all(np.diff(excess) <= 1e-12)  # never worse
    assert excess[31:].max() <= 1e-9  # back inside after 0.3 / (1 rad/s * 0.01 s) ticks
    assert np.abs(run.qdot).max() <= 1.0


@pytest.mark.parametrize("solver", PERSISTENT_SOLVERS)
def test_unreachable_target(solver):
    arm = Arm.planar(10, 0.5, lower=-1.0, upper=1.0, velocity=2.0)
    pot = StiffnessPotential(1.0, np.zeros(10), arm)
    qp = QPController(arm, pot, solver)
    q0 = np.full(10, 0.15)
    target = np.array([0.0, 8.0])  # reach is 5 m
    run = rollout(qp, q0, lambda t: (target, None), 0.01, 300)
    assert np.all(np.isfinite(run.qdot))
    assert qp.status.code is QPStatusCode.TASK_RELAXED
    err = np.linalg.norm(run.tip - target, axis=1)
    assert err[-1] < err[0]
    assert err[-1] < 3.0 + 0.15
    assert np.all(np.diff(err[:40]) <= 1e-9)  # approaches monotonically ...
    assert np.ptp(err[-50:]) < 1e-3  # ... and settles (a 1e-4 m dither at the stretched pose)
    assert np.abs(run.q).max() <= 1.0 + 1e-9


@pytest.mark.parametrize("solver", PERSISTENT_SOLVERS)
def test_a_relaxed_task_names_the_limits_that_bind(solver):
    arm = Arm.planar(6, 0.5, lower=-1.0, upper=1.0, velocity=0.5)
    q = np.full(6, 0.2)
    qp = QPController(arm, StiffnessPotential(1.0, q, arm), solver)
    qdot = qp.step(q, arm.tip_position(q) + [0.0, 2.0], 0.01)  # far beyond 0.5 rad/s
    assert qp.status.code is QPStatusCode.TASK_RELAXED
    at_speed = np.flatnonzero(np.abs(qdot) >= 0.5 - 1e-7)  # the oracle: the command itself
    assert at_speed.size > 0
    named = [b for b in qp.status.binding if b.startswith("speed limit")]
    assert named == [
        f"speed limit at joint{'s' if at_speed.size > 1 else ''} "
        + ", ".join(str(j) for j in at_speed)
    ]
    assert "task relaxed by: speed limit" in qp.status.message
    qp.step(q, arm.tip_position(q) + [0.0, 0.001], 0.01)  # reachable: nothing binds
    assert qp.status.code is QPStatusCode.OPTIMAL
    assert qp.status.binding == ()


class _Contradiction(RowLimit):
    """qdot_0 <= -1 and qdot_0 >= 1: an infeasible QP."""

    n_rows = 2

    def __init__(self, nv):
        self.G = np.zeros((2, nv))
        self.G[0, 0], self.G[1, 0] = 1.0, -1.0
        self.h = np.array([-1.0, -1.0])

    def compute_qp_inequalities(self, state, dt):
        return self.G, self.h


def _elastic_reference(qp: QPController, q: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The elastic QP (row slacks sigma >= 0 at (1e4, 1e2)) built densely and solved by daqp."""
    from hrqp.qp.controller import ROW_PENALTY

    arm = qp.arm
    state = arm.kinematics(q)
    n, m = arm.nv, arm.task_dim
    jac = state.tip_jacobian()
    xdot = qp.task_velocity(state, target, None)
    g = qp.potential.gradient(qp.arm.kinematics(q))
    G, h = qp.rows(state, 0.01)
    k = G.shape[0]
    lower, upper = qp.bounds(state, 0.01)
    rho, w = qp.slack_l1, qp.slack_weight
    rho_r, w_r = ROW_PENALTY
    nz = n + 2 * m + k
    P = np.diag(np.r_[np.ones(n), np.full(2 * m, w), np.full(k, w_r)])
    c = np.r_[g, np.full(2 * m, rho), np.full(k, rho_r)]
    A = np.hstack([jac, np.eye(m), -np.eye(m), np.zeros((m, k))])
    Gi = np.hstack([G, np.zeros((k, 2 * m)), -np.eye(k)])
    lb = np.r_[lower, np.zeros(2 * m + k)]
    ub = np.r_[upper, np.full(2 * m + k, np.inf)]
    x = qpsolvers.solve_qp(P, c, Gi, h, A, xdot, lb, ub, solver="daqp")
    assert x is not None
    assert x.shape == (nz,)
    return x[:n]


@pytest.mark.parametrize("solver", [*PERSISTENT_SOLVERS, "daqp"])
def test_infeasible_rows_give_the_least_violating_command(solver):
    # Contradicting rows: the hard QP is infeasible, the elastic QP violates them least.
    arm = Arm.planar(6, 0.5, lower=-0.5, upper=0.5, velocity=1.0)
    pot = StiffnessPotential(1.0, np.zeros(6), arm)
    limits = [VelocityLimit(arm), PositionLimit(arm), _Contradiction(6)]
    qp = QPController(arm, pot, solver, limits)
    q = np.zeros(6)
    q[3] = 0.6  # outside its limit: the command still drives it back
    target = arm.tip_position(q) + 0.1
    qdot = qp.step(q, target, 0.01)
    assert qp.status.code is QPStatusCode.CLEARANCE_RELAXED
    assert "elastic" in qp.status.stages
    assert qp.status.ok
    assert qdot[3] == -1.0
    np.testing.assert_allclose(qdot, _elastic_reference(qp, q, target), atol=1e-6)


class _Failing:
    """A backend whose every solve fails."""

    name = "failing"
    checks_finite = True

    def solve(self, form):
        from hrqp.qp import BackendResult

        return BackendResult(None, SolveStatus.FAILED, 0, 0.0, "deliberate failure")

    def reset(self):
        pass

    def set_time_limit(self, seconds):
        pass

    def set_iteration_limit(self, iterations):
        pass


def test_failed_solves_end_in_the_safe_stop():
    from hrqp.qp import QPBackend

    QPBackend.register(_Failing)
    arm = Arm.planar(6, 0.5, lower=-0.5, upper=0.5, velocity=1.0)
    pot = StiffnessPotential(1.0, np.zeros(6), arm)
    qp = QPController(arm, pot, _Failing(), fallback=None)
    q = np.zeros(6)
    q[3] = 0.6  # outside its limit: the safe stop still drives it back
    qdot = qp.step(q, arm.tip_position(q) + 0.1, 0.01)
    assert qp.status.code is QPStatusCode.SAFE_STOP
    assert not qp.status.ok
    assert qp.status.solve is SolveStatus.FAILED
    expected = np.zeros(6)
    expected[3] = -1.0
    np.testing.assert_array_equal(qdot, expected)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_raises(bad):
    arm = Arm.planar(5, 0.5)
    qp = QPController(arm, StiffnessPotential(1.0, np.zeros(5), arm))
    q = np.zeros(5)
    x = arm.tip_position(q)
    with pytest.raises(NonFiniteError):
        qp.step(np.where(np.arange(5) == 2, bad, q), x, 0.01)
    with pytest.raises(NonFiniteError):
        qp.step(q, np.array([bad, 0.0]), 0.01)
    with pytest.raises(NonFiniteError):
        qp.step(q, x, 0.01, np.array([0.0, bad]))
    with pytest.raises(ParameterError):
        qp.step(q, x, bad)


def test_unknown_solver():
    arm = Arm.planar(3, 0.5)
    with pytest.raises(SolverError):
        QPController(arm, StiffnessPotential(1.0, np.zeros(3), arm), "no-such-solver")


# ------------------------------------------------------------------ formulations and workspaces


def test_failed_solve_falls_back_to_a_second_backend_then_to_the_safe_command():
    from hrqp.qp import BackendResult, QPBackend, QPStatusCode

    class Failing(QPBackend):
        name = "failing"

        def solve(self, form):
            return BackendResult(None, SolveStatus.FAILED, 0, 0.0, "deliberate failure")

    arm = Arm.planar(10)
    potential = StiffnessPotential(1.0, np.zeros(10), arm)
    q = np.full(10, 0.1)
    target = arm.tip_position(q) + [0.05, 0.02]
    reference = GradientProjection(arm, potential).step(q, target, 0.01)
    rescued = QPController(arm, potential, Failing(), fallback="clarabel")
    np.testing.assert_allclose(rescued.step(q, target, 0.01), reference, rtol=1e-6, atol=1e-9)
    assert rescued.status.code is QPStatusCode.OPTIMAL
    assert rescued.status.solver == "clarabel"
    alone = QPController(arm, potential, Failing(), fallback=None)
    np.testing.assert_array_equal(alone.step(q, target, 0.01), np.zeros(10))
    assert alone.status.code is QPStatusCode.SAFE_STOP


def test_status_fields_are_the_returned_commands(rng):
    # task_residual and clip are evaluated when read; they describe the returned command even
    # if the caller changes that array in place.
    arm = Arm.planar(8, 0.5, lower=-0.3, upper=0.3, velocity=0.5)
    pot = StiffnessPotential(1.0, np.zeros(8), arm)
    qp = QPController(arm, pot, "osqp")
    q = rng.uniform(-0.2, 0.2, 8)
    target = arm.tip_position(q) + [0.4, -0.3]  # fast: the speed limits bind
    qdot = qp.step(q, target, 0.01)
    state = arm.kinematics(q)
    xdot = qp.task_velocity(state, target, None)
    expected = float(np.linalg.norm(state.tip_jacobian() @ qdot - xdot))
    raw = qp.status.data.raw
    expected_clip = float(np.abs(np.clip(raw, qp.lower, qp.upper) - raw).max())
    qdot *= 0.0
    assert qp.status.task_residual == pytest.approx(expected, rel=1e-12, abs=1e-15)
    assert expected > 1e-3  # the task is relaxed: a nonzero residual is being checked
    assert qp.status.clip == expected_clip
    assert "code=<QPStatusCode.TASK_RELAXED" in repr(qp.status)


def _obstacle_scene(n=20):
    from hrqp.obstacles import ObstacleSet, PointCharge

    arm = Arm.planar(n, 10.0 / n, lower=-1.0, upper=1.0, velocity=2.0)
    obstacles = ObstacleSet(
        [PointCharge([x, y], 1.0, radius=0.05) for x in (2.0, 4.0, 6.0, 8.0) for y in (0.6, -0.6)]
    )
    limits = [
        VelocityLimit(arm),
        PositionLimit(arm),
        ClearanceLimit(arm, obstacles, safety_distance=0.05, influence_distance=0.3),
    ]
    return arm, StiffnessPotential(1.0, np.zeros(n), arm), limits


@pytest.mark.parametrize("scene", ["obstacles", "limits"])
def test_active_set_answers_are_the_exact_optimum(scene):
    # Each tick first solves on the last tick's binding set and keeps that point only if it
    # passes every KKT test. Compare each tick with Clarabel (interior point, tight) and with
    # daqp (exact active set) on the same data; both accepted and rejected guesses must occur.
    from hrqp.qp import ClarabelBackend

    if scene == "obstacles":
        arm, pot, limits = _obstacle_scene()
        q = np.full(20, 0.02)
        x0 = arm.tip_position(q)

        def target(i):
            return x0 + 0.8 * np.array([np.cos(0.01 * i) - 1.0, np.sin(0.01 * i)])

        ticks, task_gain = 150, 10.0
    else:  # joint limits and speed limits that bind
        arm, pot, q, goal, _ = _limits_task()
        arm = Arm.planar(10, 0.5, lower=-0.4, upper=0.4, velocity=0.6)
        limits = [VelocityLimit(arm), PositionLimit(arm)]

        def target(i):
            return goal

        ticks, task_gain = 150, 3.0
    qp = QPController(arm, pot, "osqp", limits, task_gain=task_gain)
    tight = ClarabelBackend({"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10})
    n = arm.nv
    bound = 0
    for i in range(ticks):
        qdot = qp.step(q, target(i), 0.01)
        form = qp.formulation
        ref = tight.solve(form).x[:n]
        np.testing.assert_allclose(qdot, np.clip(ref, qp.lower, qp.upper), rtol=0, atol=1e-6)
        exact = np.clip(exact_qp(form)[:n], qp.lower, qp.upper)
        np.testing.assert_allclose(qdot, exact, rtol=0, atol=1e-6)
        solver = qp.backend.active_set
        if qp.status.message.startswith("solved (active set"):  # answered by the active set
            # Exactly feasible (no ADMM tolerance):
            G, h = form.row_block.T, form.u[form.clearance_rows]
            assert np.all(G @ qdot <= h + 1e-9)
            assert np.all(qdot <= qp.upper + 1e-9)
            assert np.all(qdot >= qp.lower - 1e-9)
            bound += bool(solver.rows.size) or bool(solver.upper.any() or solver.lower.any())
        q = q + 0.01 * qdot
    assert solver.accepted > ticks // 2
    assert bound > 10  # accepted points with binding rows or box sides, not only free ones


# ----------------------------------------------------------------------------- the safe stop
def test_the_safe_stop_without_acceleration_limits_is_zero(rng):
    arm = Arm.planar(6, 0.5, lower=-2.0, upper=2.0, velocity=1.0)
    qp = QPController(arm, StiffnessPotential(1.0, np.zeros(6), arm), _Failing(), fallback=None)
    qp.reset(velocity=rng.uniform(-1.0, 1.0, 6))  # moving: no deceleration limit, so it stops
    q = rng.uniform(-0.5, 0.5, 6)
    qdot = qp.step(q, arm.tip_position(q) + 0.1, 0.01)
    assert qp.status.code is QPStatusCode.SAFE_STOP
    np.testing.assert_array_equal(qdot, np.zeros(6))


def test_the_safe_stop_brakes_at_the_deceleration_limit(rng):
    """Each joint slows by exactly ``a dt`` per tick, never faster, never reversed, to zero."""
    n, a, dt = 7, 20.0, 0.01
    arm = Arm.planar(n, 0.5, lower=-3.0, upper=3.0, velocity=2.0)
    limits = [VelocityLimit(arm), PositionLimit(arm), AccelerationLimit(arm, a)]
    qp = QPController(
        arm, StiffnessPotential(1.0, np.zeros(n), arm), _Failing(), limits, fallback=None
    )
    v0 = rng.uniform(-2.0, 2.0, n)
    qp.reset(velocity=v0)
    q = np.zeros(n)
    commands = []
    for tick in range(1, 40):
        qdot = qp.step(q, arm.tip_position(q), dt)
        assert qp.status.code is QPStatusCode.SAFE_STOP
        expected = np.sign(v0) * np.maximum(np.abs(v0) - tick * a * dt, 0.0)
        np.testing.assert_allclose(qdot, expected, atol=1e-12)
        commands.append(qdot)
        q = arm.integrate(q, dt * qdot)
    speeds = np.abs(commands)
    assert (np.diff(speeds, axis=0) <= 1e-12).all()  # never speeds up
    assert (np.array(commands) * v0 >= 0.0).all()  # never turns a joint round
    assert not commands[-1].any()  # stopped: ceil(2 / (20 * 0.01)) = 10 ticks suffice


class _FailsAfter:
    """OSQP for the first ``solves`` solves, then every solve fails (a solver that dies)."""

    name = "fails-after"
    checks_finite = True

    def __init__(self, solves: int) -> None:
        from hrqp.qp import OSQPBackend

        self.inner, self.left = OSQPBackend(), solves

    def solve(self, form):
        from hrqp.qp import BackendResult

        self.left -= 1
        if self.left < 0:
            return BackendResult(None, SolveStatus.FAILED, 0, 0.0, "deliberate failure")
        return self.inner.solve(form)

    def reset(self):
        self.inner.reset()

    def set_time_limit(self, seconds):
        self.inner.set_time_limit(seconds)

    def set_iteration_limit(self, iterations):
        self.inner.set_iteration_limit(iterations)


@pytest.mark.parametrize("seed", range(24))  # 15 and 18 fail without the braking check
def test_braking_after_a_failure_keeps_the_clearance(seed):
    """Seeded scenes under an acceleration limit; the solver dies after a few ticks of driving.

    Each accepted step was checked to leave a braking path that keeps the clearance, so the
    safe stop that follows (static obstacles) loses none, slows every joint monotonically
    without reversing it, and comes to rest.
    """
    from hrqp.audit import clearance_after, random_scene, scene_controller
    from hrqp.qp import QPBackend
    from hrqp.qp.clearance import GUARANTEE_TOL

    QPBackend.register(_FailsAfter)
    scene = random_scene(seed, moving=False, accelerated=True, target="unreachable")
    obstacles = scene.build_obstacles()
    backend = _FailsAfter(int(np.random.default_rng(seed).integers(10, 40)))
    qp = scene_controller(scene, obstacles, backend, fallback=None)
    qp.time_budget = 1.0  # the verdicts, not this machine's speed, are under test
    zero = np.zeros_like(scene.velocities)
    q, d_s = scene.q0, 0.05
    before = clearance_after(scene.arm, q, obstacles, zero)
    braking = []
    for _ in range(80):
        dead = backend.left < 0
        qdot = qp.step(q, scene.goal, scene.dt)
        q = scene.arm.integrate(q, scene.dt * qdot)
        after = clearance_after(scene.arm, q, obstacles, zero)
        assert after >= min(before, d_s) - GUARANTEE_TOL, qp.status
        before = after
        if dead:
            assert qp.status.code is QPStatusCode.SAFE_STOP
            braking.append(qdot)
    braking = np.array(braking)
    assert len(braking) > 30
    assert (np.diff(np.abs(braking), axis=0) <= 1e-12).all()
    assert (braking[1:] * braking[:-1] >= 0.0).all()
    assert not braking[-1].any()


# ------------------------------------------------------------------------ the tick's budget


def test_a_spent_time_budget_ends_in_the_safe_stop_and_says_so():
    """OSQP stops at the time budget; no fallback starts after it; the stop is the command."""
    from hrqp.qp import OSQPBackend

    arm, q, potential, limits = long_arm_scene(seed=2, n=300)
    backend = OSQPBackend(active_set=False)
    qp = QPController(arm, potential, backend, limits, time_budget=1e-7)
    qdot = qp.step(q, circle_target(arm.tip_position(q), 0.0), 0.01)
    assert qp.status.budget_spent
    assert qp.status.code is QPStatusCode.SAFE_STOP
    assert qp.status.stages == ("osqp:budget_spent", "brake"), qp.status.stages
    np.testing.assert_array_equal(qdot, np.zeros(arm.nv))  # no deceleration limit: a stop


def test_active_set_steps_past_the_budget_still_give_a_checked_answer():
    """The active-set steps are bounded by their step count, not the clock: an answer they
    finish after the budget is solved and checked, and the status says the budget ran out."""
    arm, q, potential, limits = long_arm_scene(seed=2, n=300)
    qp = QPController(arm, potential, "osqp", limits, time_budget=1e-7)
    qdot = qp.step(q, circle_target(arm.tip_position(q), 0.0), 0.01)
    assert qp.status.budget_spent
    assert qp.status.code in (QPStatusCode.OPTIMAL, QPStatusCode.SAFE_STOP), qp.status
    if qp.status.code is QPStatusCode.OPTIMAL:
        from hrqp.qp.active_set import MAX_STEPS

        assert qp.status.iterations <= MAX_STEPS
        assert qp.status.step_clearance >= 0.05 - 1e-6
        assert np.all(qdot >= qp.lower)
        assert np.all(qdot <= qp.upper)


def test_binding_diagnostics_match_their_numpy_statement(rng):
    # The status's "task relaxed by" list: joints at a bound and rows in use held with
    # equality, each within 1e-9 + 1e-6 |value|, against the same statement in NumPy.
    from hrqp.qp.controller import _joints_at_bounds, _tight_rows

    for _ in range(50):
        n, k = int(rng.integers(1, 40)), int(rng.integers(0, 12))
        lower, upper = -rng.uniform(0.0, 2.0, n), rng.uniform(0.0, 2.0, n)
        lower[rng.random(n) < 0.2] = -np.inf
        qdot = rng.uniform(lower.clip(-3.0), upper)
        at = rng.random(n) < 0.3
        qdot[at] = np.where(rng.random(at.sum()) < 0.5, upper[at], lower[at].clip(-3.0))
        qdot[at] += rng.choice([-1.0, 1.0], at.sum()) * rng.uniform(0.0, 2e-9, at.sum())
        tol = 1e-9 + 1e-6 * np.abs(qdot)
        expected = np.flatnonzero((qdot <= lower + tol) | (qdot >= upper - tol))
        np.testing.assert_array_equal(_joints_at_bounds(qdot, lower, upper), expected)
        G = rng.normal(size=(k, n))
        h = G @ qdot + rng.choice([0.0, 1e-12, 1e-3, np.inf], k)
        used = np.isfinite(h)
        lhs = G[used] @ qdot
        tight = np.count_nonzero(lhs >= h[used] - 1e-9 - 1e-6 * np.abs(h[used]))
        assert _tight_rows(G, h, qdot) == tight


@pytest.mark.parametrize("n", [3, 20, 1000])
def test_the_status_counts_the_rows_held_with_equality(n):
    """The status's count of tight rows (``binding``) against a NumPy count on random rows: some
    held with equality to rounding, some with room, some beyond their bound (counted, as the
    status does), some unused (``h = inf``)."""
    from hrqp.qp.controller import _tight_rows

    rng = np.random.default_rng(n)
    G = rng.normal(size=(60, n))
    qdot = rng.normal(size=n)
    lhs = G @ qdot
    kind = rng.integers(0, 4, size=60)
    h = np.where(kind == 0, lhs, np.where(kind == 1, lhs + 1.0, lhs - 1.0))
    h[kind == 3] = np.inf
    used = np.isfinite(h)
    expected = int(np.sum(lhs[used] >= h[used] - 1e-9 - 1e-6 * np.abs(h[used])))
    assert expected == np.sum(kind == 0) + np.sum(kind == 2)  # at their bound, or beyond it
    assert _tight_rows(G, h, qdot) == expected


class _LimitRecorder(_FailsAfter):
    """OSQP (that never fails), recording the iteration limit each solve ran under."""

    name = "osqp"

    def __init__(self) -> None:
        super().__init__(solves=10**9)
        self.limit, self.limits = None, []

    def solve(self, form):
        self.limits.append(self.limit)
        return super().solve(form)

    def set_iteration_limit(self, iterations):
        self.limit = iterations
        super().set_iteration_limit(iterations)


def test_solves_after_a_correction_are_bounded_and_never_fall_back():
    """Clutter scenes whose steps the check corrects: every solve after a correction runs
    under CORRECTION_ITERATIONS, every other one under the backend's own budget, the next
    tick starts without the bound, and no corrected attempt calls the fallback."""
    from conftest import circle_target

    from hrqp.audit import clutter_scene
    from hrqp.qp import QPBackend
    from hrqp.qp.controller import CORRECTION_ITERATIONS

    QPBackend.register(_LimitRecorder)
    corrected = 0
    for seed in (7, 9):  # seeds whose arm is pressed against obstacles from tick 121 or 151
        scene = clutter_scene("planar", 20, seed)
        backend = _LimitRecorder()
        qp = scene.controller(backend)
        q, x0 = scene.q0, scene.arm.tip_position(scene.q0)
        for i in range(200):
            backend.limits.clear()
            qdot = qp.step(q, circle_target(x0, 0.01 * i), 0.01)
            q = scene.arm.integrate(q, 0.01 * qdot)
            stages = qp.status.stages
            at = stages.index("corrected") if "corrected" in stages else len(stages)
            assert not any(st.startswith("clarabel") for st in stages[at:])
            solves = [st for st in stages if st.startswith("osqp")]
            before = sum(st.startswith("osqp") for st in stages[:at])
            assert backend.limits[:before] == [None] * before
            assert backend.limits[before:] == [CORRECTION_ITERATIONS] * (len(solves) - before)
            corrected += "corrected" in stages
        assert backend.limit is None
    assert corrected >= 40
