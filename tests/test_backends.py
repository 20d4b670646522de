"""The QP backends (hrqp.qp.backends): persistent workspaces, fallbacks, budgets."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers
from conftest import PERSISTENT_SOLVERS, circle_target, exact_qp, long_arm_scene, qp_tick_data

from hrqp import Arm, StiffnessPotential
from hrqp.qp import (
    ClearanceLimit,
    PositionLimit,
    QPController,
    QPStatusCode,
    SolveStatus,
    VelocityLimit,
)
from hrqp.qp.formulation import SparseFormulation


@pytest.mark.parametrize("solver", PERSISTENT_SOLVERS)
def test_persistent_workspace_matches_fresh_solve_qp(solver, rng):
    from hrqp.qp import make_backend

    backend = make_backend(solver)
    form = SparseFormulation(12, 2, 3, 1e4)
    for _ in range(4):  # later solves go through the in-place update path
        jac, xdot, grad, lower, upper, rows, rows_upper = qp_tick_data(rng)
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


def test_osqp_restarts_rho_after_an_adaptive_update():
    # A rho tuned to one tick's active set must not stick (it tripled the iterations).
    arm = Arm.planar(20, 0.5, lower=-1.0, upper=1.0, velocity=2.0)
    from hrqp.obstacles import ObstacleSet, PointCharge

    obstacles = ObstacleSet(
        [PointCharge([x, y], 1.0, radius=0.05) for x in (2.0, 4.0, 6.0, 8.0) for y in (0.6, -0.6)]
    )
    limits = [VelocityLimit(arm), PositionLimit(arm), ClearanceLimit(arm, obstacles)]
    from hrqp.qp import OSQPBackend

    # OSQP on every tick (no active-set guess), so that its iterations are what is measured.
    osqp = OSQPBackend(active_set=False)
    qp = QPController(arm, StiffnessPotential(1.0, np.zeros(20), arm), osqp, limits)
    # A limit carries state from tick to tick (velocities, shortfalls): one per controller.
    ref_limits = [VelocityLimit(arm), PositionLimit(arm), ClearanceLimit(arm, obstacles)]
    ref_qp = QPController(arm, StiffnessPotential(1.0, np.zeros(20), arm), "clarabel", ref_limits)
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
    compact = OSQPBackend(active_set=False)  # OSQP every time: its workspaces count
    full, clarabel = OSQPBackend(compact=False, active_set=False), ClarabelBackend()
    form = SparseFormulation(n, 2, k, 1e4)
    counts = set()
    for used in [0, 2, 5, 2, 1, 0, 3, 2]:
        jac, xdot, grad, lower, upper, _, _ = qp_tick_data(rng, n=n, k=k)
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


def test_osqp_prefix_and_gathered_rows_agree(rng):
    # The OSQP backend reads rows 0..k-1 straight from the formulation and gathers any other
    # row set; mixing both on one workspace must give the exact QP solution (daqp).
    from hrqp.qp import OSQPBackend

    n, k = 10, 4
    compact = OSQPBackend(active_set=False)  # OSQP every time: its workspaces count
    form = SparseFormulation(n, 2, k, 10.0)
    solved = 0
    for which in [[0, 1], [1, 3], [0, 1], [2, 3], [0, 1, 2], [0, 2, 3], [], [0]]:
        jac, xdot, grad, lower, upper, _, _ = qp_tick_data(rng, n=n, k=k)
        rows = np.zeros((k, n))
        rows_upper = np.full(k, np.inf)
        rows[which] = rng.normal(size=(len(which), n))
        rows_upper[which] = rng.uniform(0.0, 0.02, len(which))  # qdot = 0 stays feasible
        form.fill(jac, xdot, grad, 100.0, lower, upper, rows, rows_upper)
        got = compact.solve(form)
        if got.status is not SolveStatus.SOLVED:  # OSQP's ADMM can stall on a random QP (the
            continue  # controller then falls back to Clarabel): nothing to compare
        solved += 1
        np.testing.assert_allclose(got.x, exact_qp(form), rtol=0, atol=1e-6)
    assert solved >= 6


class _Recorder:
    """A backend that keeps every result of the one it wraps."""

    checks_finite = True

    def __init__(self, inner) -> None:
        self.inner, self.name, self.results = inner, inner.name, []

    def solve(self, form):
        self.results.append(self.inner.solve(form))
        return self.results[-1]

    def reset(self):
        self.inner.reset()

    def set_time_limit(self, seconds):
        self.inner.set_time_limit(seconds)

    def set_iteration_limit(self, iterations):
        self.inner.set_iteration_limit(iterations)


def test_osqp_iterations_stay_in_budget_with_the_re_solve_at_n_1000():
    """The N = 1000 worst-tick case: OSQP alone (no active-set steps), no time limit. Every
    solve, its re-solve after a failed polish included, keeps within ``max_iter``."""
    from hrqp.qp import OSQPBackend, QPBackend

    QPBackend.register(_Recorder)
    arm, q, potential, limits = long_arm_scene(seed=1)
    budget = 120
    backend = _Recorder(OSQPBackend({"max_iter": budget}, active_set=False))
    qp = QPController(arm, potential, backend, limits, time_budget=10.0)
    x0 = arm.tip_position(q)
    for i in range(40):
        qdot = qp.step(q, circle_target(x0, 0.01 * i), 0.01)
        assert np.isfinite(qdot).all()
        assert qp.status.code is not QPStatusCode.SAFE_STOP, qp.status
        q = arm.integrate(q, 0.01 * qdot)
    assert max(r.iterations for r in backend.results) <= budget
    assert any("re-solved" in r.message for r in backend.results)  # the re-solve ran


def test_osqp_iteration_limit_bounds_the_next_solves_and_lifts():
    """``set_iteration_limit`` caps the next solves (the re-solve after a failed polish in the
    same budget), ``None`` gives the settings' budget back."""
    from hrqp.errors import ParameterError
    from hrqp.qp import OSQPBackend, QPBackend

    QPBackend.register(_Recorder)
    arm, q, potential, limits = long_arm_scene(seed=1)
    inner = OSQPBackend({"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": False}, active_set=False)
    backend = _Recorder(inner)
    qp = QPController(arm, potential, backend, limits, fallback=None, time_budget=10.0)
    x0 = arm.tip_position(q)
    qp.step(q, circle_target(x0, 0.0), 0.01)
    free = backend.results[-1].iterations
    assert free > 6
    inner.set_iteration_limit(6)
    form = qp.formulation
    capped = inner.solve(form)
    assert capped.iterations <= 6
    assert capped.status is SolveStatus.BUDGET
    inner.set_iteration_limit(None)
    assert inner.solve(form).iterations > 6
    for bad in (0, -3, 2.5, "ten", True):
        with pytest.raises(ParameterError, match="iterations"):
            inner.set_iteration_limit(bad)


BACKENDS = sorted({"osqp", "clarabel", *qpsolvers.available_solvers})
"""Every backend hrqp can run here: the persistent two and each installed qpsolvers one."""

TOL = {name: 1e-5 for name in BACKENDS} | {"proxqp": 1e-3}
"""Agreement with the exact optimum (rad/s): proxqp runs on its defaults through qpsolvers,
whose stopping test on the KKT residual leaves up to about 2.5e-4 here."""


@pytest.mark.parametrize("solver", BACKENDS)
def test_every_backend_answers_the_exact_optimum_tick_after_tick(solver, rng):
    # The backend contract: solve(form) -> BackendResult with the QP's optimum, on ticks whose
    # data changes (box, rows, task), some rows binding and one never; daqp on the dense
    # problem is the oracle.
    from hrqp.qp import make_backend

    backend = make_backend(solver)
    form = SparseFormulation(12, 2, 3, 1e4)
    for _ in range(5):
        form.fill(*qp_tick_data(rng)[:3], 1e3, *qp_tick_data(rng)[3:])
        result = backend.solve(form)
        assert result.status in (SolveStatus.SOLVED, SolveStatus.INACCURATE)
        assert result.x.shape == (form.nz,)
        assert result.seconds >= 0.0
        np.testing.assert_allclose(result.x[: form.nv], exact_qp(form)[: form.nv], atol=TOL[solver])
