"""The QP controller (issue 4): equivalence with eq. 11, limits, robustness, formulations."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers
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
    combine_bounds,
    dense_problem,
)
from hrqp.qp.formulation import SparseFormulation

PERSISTENT = ["osqp", "clarabel"]


def _free_arm(n: int) -> Arm:
    """An arm whose limits are far away, so no inequality is active."""
    return Arm.planar(n, 10.0 / n, lower=-50.0, upper=50.0, velocity=1e5)


# ------------------------------------------------------------------ equivalence with eq. 11
@pytest.mark.parametrize("solver", PERSISTENT)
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
    for solver in PERSISTENT:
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


@pytest.mark.parametrize("solver", [*PERSISTENT, "daqp"])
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


@pytest.mark.parametrize("solver", PERSISTENT)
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
    assert np.abs(run.qdot[0]).max() > 0.2  # first tick is unconstrained by acceleration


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
@pytest.mark.parametrize("solver", [*PERSISTENT, "daqp"])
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


@pytest.mark.parametrize("solver", PERSISTENT)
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


class _Contradiction(RowLimit):
    """qdot_0 <= -1 and qdot_0 >= 1: an infeasible QP."""

    n_rows = 2

    def __init__(self, nv):
        self.G = np.zeros((2, nv))
        self.G[0, 0], self.G[1, 0] = 1.0, -1.0
        self.h = np.array([-1.0, -1.0])

    def compute_qp_inequalities(self, state, dt):
        return self.G, self.h


@pytest.mark.parametrize("solver", [*PERSISTENT, "daqp"])
def test_infeasible_qp_returns_the_safe_command(solver):
    arm = Arm.planar(6, 0.5, lower=-0.5, upper=0.5, velocity=1.0)
    pot = StiffnessPotential(1.0, np.zeros(6), arm)
    limits = [VelocityLimit(arm), PositionLimit(arm), _Contradiction(6)]
    qp = QPController(arm, pot, solver, limits)
    q = np.zeros(6)
    q[3] = 0.6  # outside its limit: the safe command still drives it back
    qdot = qp.step(q, arm.tip_position(q) + 0.1, 0.01)
    assert qp.status.code is QPStatusCode.SAFE_STOP
    assert not qp.status.ok
    assert qp.status.solve in (SolveStatus.INFEASIBLE, SolveStatus.FAILED)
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


def test_combine_bounds_priorities():
    vel = (np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0]))
    pos = (np.array([-5.0, -30.0, 0.2]), np.array([5.0, -20.0, 0.5]))  # joint 1 far outside
    acc = (np.array([0.9, -0.1, -0.1]), np.array([1.5, 0.1, 0.1]))
    lo, hi = combine_bounds([vel, pos, acc])
    np.testing.assert_array_equal(lo, [0.9, -1.0, 0.2])
    np.testing.assert_array_equal(hi, [1.0, -1.0, 0.2])


# ------------------------------------------------------------------ formulations and workspaces
def _tick_data(rng, n=12, k=3):
    jac = rng.normal(size=(2, n))
    xdot = rng.normal(size=2)
    grad = rng.normal(size=n)
    lower = -rng.uniform(0.05, 0.3, n)
    upper = rng.uniform(0.05, 0.3, n)
    lower[0], upper[0] = -np.inf, np.inf
    rows = rng.normal(size=(k, n))
    rows[-1] = 0.0  # an inactive row
    rows_upper = np.array([0.01, -0.02, np.inf])
    return jac, xdot, grad, lower, upper, rows, rows_upper


def test_sparse_and_dense_formulations_agree(rng):
    jac, xdot, grad, lower, upper, rows, rows_upper = _tick_data(rng)
    form = SparseFormulation(12, 2, 3, 1e4)
    form.fill(jac, xdot, grad, 1e3, lower, upper, rows, rows_upper)
    sparse = form.problem().dense()
    dense = dense_problem(jac, xdot, grad, 1e3, 1e4, lower, upper, rows, rows_upper)
    np.testing.assert_array_equal(sparse.A, dense.A)
    np.testing.assert_array_equal(sparse.P, dense.P)
    np.testing.assert_array_equal(sparse.q, dense.q)
    np.testing.assert_array_equal(sparse.l, dense.l)
    np.testing.assert_array_equal(sparse.u, dense.u)
    x_sparse = qpsolvers.solve_problem(form.problem().to_qpsolvers(), solver="clarabel").x
    x_dense = qpsolvers.solve_problem(dense.to_qpsolvers(sparse=False), solver="daqp").x
    np.testing.assert_allclose(x_sparse, x_dense, atol=1e-6)


@pytest.mark.parametrize("solver", PERSISTENT)
def test_persistent_workspace_matches_fresh_solve_qp(solver, rng):
    from hrqp.qp import make_backend

    backend = make_backend(solver)
    form = SparseFormulation(12, 2, 3, 1e4)
    for _ in range(4):  # later solves go through the in-place update path
        jac, xdot, grad, lower, upper, rows, rows_upper = _tick_data(rng)
        form.fill(jac, xdot, grad, 1e3, lower, upper, rows, rows_upper)
        got = backend.solve(form).x
        prob = form.problem().to_qpsolvers()
        fresh = qpsolvers.solve_qp(
            prob.P,
            prob.q,
            prob.G,
            prob.h,
            prob.A,
            prob.b,
            prob.lb,
            prob.ub,
            solver=solver,
            **(
                {"eps_abs": 1e-8, "eps_rel": 1e-8, "polishing": True, "max_iter": 100000}
                if solver == "osqp"
                else {}
            ),
        )
        np.testing.assert_allclose(got, fresh, atol=1e-6)


# ------------------------------------------------------------------ hard clearance
def _coulomb_ready() -> bool:
    from hrqp import coulomb

    return hasattr(coulomb, "segment_segment_distances")


@pytest.mark.skipif(not _coulomb_ready(), reason="hrqp.coulomb distances not available yet")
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


# ------------------------------------------------------------------ lean clearance rows
@pytest.mark.parametrize("kind", ["planar", "snake"])
def test_pair_gradients_match_the_full_distance_arrays(kind, rng):
    # The clearance rows evaluate gradients for the active pairs only, in one point_gradients
    # call; they must equal the full (S, M, d) arrays mapped through two calls.
    from hrqp.electric import link_distances
    from hrqp.obstacles import LineCharge, ObstacleSet, PointCharge

    dim = 2 if kind == "planar" else 3
    arm = Arm.planar(7, 0.4) if kind == "planar" else Arm.snake(7, 0.4)
    pts = [PointCharge(rng.normal(size=dim), 1.0, radius=0.05) for _ in range(3)]
    segs = [LineCharge(rng.normal(size=dim), rng.normal(size=dim), 1.0)]
    q = rng.uniform(-0.5, 0.5, arm.nq)
    state = arm.kinematics(q)
    for scene in (pts, segs, pts + segs):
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


def test_osqp_restarts_rho_after_an_adaptive_update():
    # A rho tuned to one tick's active set must not stick (it tripled the iterations).
    arm = Arm.planar(20, 0.5, lower=-1.0, upper=1.0, velocity=2.0)
    from hrqp.obstacles import ObstacleSet, PointCharge

    obstacles = ObstacleSet(
        [PointCharge([x, y], 1.0, radius=0.05) for x in (2.0, 4.0, 6.0, 8.0) for y in (0.6, -0.6)]
    )
    limits = [VelocityLimit(arm), PositionLimit(arm), ClearanceLimit(arm, obstacles)]
    qp = QPController(arm, StiffnessPotential(1.0, np.zeros(20), arm), "osqp", limits)
    ref_qp = QPController(arm, StiffnessPotential(1.0, np.zeros(20), arm), "clarabel", limits)
    q = np.full(20, 0.02)
    x0 = arm.tip_position(q)
    iterations, active = [], 0
    for i in range(60):
        target = x0 + 0.8 * np.array([np.cos(0.01 * i) - 1.0, np.sin(0.01 * i)])
        got = qp.step(q, target, 0.01)
        iterations.append(qp.status.iterations)
        active += qp.status.active_rows > 0
        np.testing.assert_allclose(got, ref_qp.step(q, target, 0.01), atol=1e-6)
        q = q + 0.01 * got
    assert active > 30
    assert np.median(iterations) <= 50  # 125 with a sticky rho, the dual-gap test, 25-step checks


def test_osqp_solves_with_the_used_rows_only(rng):
    # Rows with h = +inf constrain nothing: the OSQP backend drops them (one workspace per
    # number of used rows) and must agree with the full K-row workspace and with Clarabel.
    from hrqp.qp import ClarabelBackend, OSQPBackend

    n, k = 12, 5
    compact, full, clarabel = OSQPBackend(), OSQPBackend(compact=False), ClarabelBackend()
    form = SparseFormulation(n, 2, k, 1e4)
    counts = set()
    for used in [0, 2, 5, 2, 1, 0, 3, 2]:
        jac, xdot, grad, lower, upper, _, _ = _tick_data(rng, n=n, k=k)
        rows = np.zeros((k, n))
        rows_upper = np.full(k, np.inf)
        which = rng.choice(k, used, replace=False)
        rows[which] = rng.normal(size=(used, n))
        rows_upper[which] = rng.uniform(-0.02, 0.02, used)
        form.fill(jac, xdot, grad, 1e3, lower, upper, rows, rows_upper)
        np.testing.assert_array_equal(form.used_rows(), np.sort(which))
        got = compact.solve(form)
        assert got.status is SolveStatus.SOLVED
        np.testing.assert_allclose(got.x, full.solve(form).x, atol=1e-6)
        np.testing.assert_allclose(got.x, clarabel.solve(form).x, atol=1e-6)
        counts.add(used)
    assert compact.workspaces == len(counts)
    assert full.workspaces == 1
    compact.reset()
    assert compact.workspaces == 0


def test_a_non_finite_solution_is_never_a_command():
    from hrqp.qp import BackendResult, QPBackend, QPStatusCode

    class NaNBackend(QPBackend):
        name = "nan"

        def solve(self, form):
            return BackendResult(np.full(form.nz, np.nan), SolveStatus.SOLVED, 1, 0.0, "nan")

    arm = Arm.planar(6)
    ctrl = QPController(arm, StiffnessPotential(1.0, np.zeros(6), arm), NaNBackend(), fallback=None)
    q = np.full(6, 0.1)
    qdot = ctrl.step(q, arm.tip_position(q) + [0.05, 0.0], 0.01)
    assert np.isfinite(qdot).all()
    assert ctrl.status.code is QPStatusCode.SAFE_STOP
