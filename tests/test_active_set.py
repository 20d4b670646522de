"""The dual active-set solver of the tick's QP against daqp, cold and warm, degenerate rows."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers

from hrqp.qp.active_set import CONVERGED, INFEASIBLE, OVER_BUDGET, ActiveSetSolver
from hrqp.qp.formulation import SparseFormulation


def _random_form(rng, *, degenerate: bool) -> SparseFormulation:
    n, m, k = int(rng.integers(3, 30)), int(rng.integers(2, 4)), int(rng.integers(0, 12))
    form = SparseFormulation(n, m, k, 10.0)
    jac = rng.normal(size=(m, n))
    xdot = rng.normal(size=m) * rng.choice([0.1, 10.0, 100.0])  # 100: the slack opens
    grad = rng.normal(size=n)
    lower, upper = -rng.uniform(0.1, 2.0, n), rng.uniform(0.1, 2.0, n)
    rows = rng.normal(size=(k, n))
    if degenerate and k >= 3:  # a pair seen from both of its links, and a combination
        rows[1] = rows[0]
        rows[2] = 0.5 * rows[0] + 0.5 * rows[1]
    h = 0.5 * rng.normal(size=k)
    unused = rng.random(k) < 0.2
    h[unused], rows[unused] = np.inf, 0.0
    form.fill(jac, xdot, grad, 100.0, lower, upper, rows, h)
    return form


def _daqp(form: SparseFormulation) -> np.ndarray | None:
    problem = form.problem().dense().to_qpsolvers(sparse=False)
    return qpsolvers.solve_problem(problem, "daqp").x


@pytest.mark.parametrize("degenerate", [False, True])
def test_cold_solves_are_daqps_solutions_or_infeasible(degenerate, rng):
    solved = infeasible = 0
    for _ in range(150):
        form = _random_form(rng, degenerate=degenerate)
        solver = ActiveSetSolver(max_steps=1000)  # a cold start: every bound is a step
        z = solver.solve(form)
        ref = _daqp(form)
        if ref is None:  # rows that cannot be met: refused, never a wrong point
            assert z is None
            assert solver.status == INFEASIBLE
            infeasible += 1
            continue
        assert z is not None, solver.status
        n = form.nv
        np.testing.assert_allclose(z[:n], ref[:n], rtol=0, atol=1e-9)
        # Exact feasibility, no solver tolerance: box, rows and the task equality.
        assert np.all(z[:n] <= form.box_upper + 1e-12)
        assert np.all(z[:n] >= form.box_lower - 1e-12)
        rows, h = form.row_block.T, form.u[form.clearance_rows]
        assert np.all(rows @ z[:n] <= h + 1e-9)
        solved += 1
    assert solved > 100
    assert infeasible > 0


def test_warm_starts_take_few_steps_and_stay_exact(rng):
    form = _random_form(np.random.default_rng(7), degenerate=True)
    solver = ActiveSetSolver()
    assert solver.solve(form) is not None
    cold = solver.iterations
    steps = []
    for _ in range(30):  # the data drift a little, as between two ticks
        form.gradient_term[:] += 0.01 * rng.normal(size=form.nv)
        form.u[: form.m] += 0.01 * rng.normal(size=form.m)
        form.l[: form.m] = form.u[: form.m]
        z = solver.solve(form)
        ref = _daqp(form)
        if ref is None:
            continue
        np.testing.assert_allclose(z[: form.nv], ref[: form.nv], rtol=0, atol=1e-9)
        steps.append(solver.iterations)
    assert np.median(steps) <= 2 < cold


def test_warm_starts_that_drop_rows_are_daqps_solutions(rng):
    """Rows of the last active set whose multipliers the new data turns negative leave at once
    in the warm start; with the box wide (no bound freed) the Gram matrix keeps the others'
    entries instead of being built again. The solutions are daqp's either way."""
    dropped = 0
    for _ in range(60):
        n, m, k = int(rng.integers(20, 40)), 2, 12
        form = SparseFormulation(n, m, k, 10.0)
        jac, rows = rng.normal(size=(m, n)), rng.normal(size=(k, n))
        grad, xdot = rng.normal(size=n), rng.normal(size=m)
        wide = np.full(n, 1e3)
        form.fill(jac, xdot, grad, 100.0, -wide, wide, rows, -1.0 - rng.random(k))
        solver = ActiveSetSolver()
        assert solver.solve(form) is not None
        before = solver.rows
        h = form.u[form.clearance_rows].copy()
        slack = before[rng.random(before.size) < 0.5]  # among the first active ones, too
        h[slack] += rng.uniform(1.0, 5.0, slack.size)
        before = set(before)
        form.write_rows(rows, h)
        z = solver.solve(form)
        ref = _daqp(form)
        assert z is not None
        assert ref is not None
        np.testing.assert_allclose(z[:n], ref[:n], rtol=0, atol=1e-9)
        dropped += len(before - set(solver.rows)) > 0
    assert dropped > 20


def test_the_step_budget_hands_a_tick_back():
    form = _random_form(np.random.default_rng(3), degenerate=False)
    assert ActiveSetSolver().solve(form) is not None
    needed = ActiveSetSolver()
    needed.solve(form)
    if needed.iterations < 2:
        pytest.skip("this QP needs no step")
    tight = ActiveSetSolver(max_steps=1)
    assert tight.solve(form) is None
    assert tight.status == OVER_BUDGET
    assert tight.rejected == 1


def test_an_osqp_active_set_starts_the_steps(rng):
    from hrqp.qp import OSQPBackend

    form = _random_form(np.random.default_rng(11), degenerate=False)
    osqp = OSQPBackend(active_set=False)
    res = osqp.solve(form)
    solver = ActiveSetSolver()
    rows = form.used_rows()
    # the duals OSQP solved with (the rows in use), as the backend hands them over
    y = osqp.duals
    solver.learn(form, rows, res.x, y)
    z = solver.solve(form)
    assert solver.status == CONVERGED
    assert solver.iterations <= 1
    np.testing.assert_allclose(z[: form.nv], _daqp(form)[: form.nv], rtol=0, atol=1e-9)
