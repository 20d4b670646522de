"""The QP formulation (hrqp.qp.formulation): sparse against dense, the row blocks."""

from __future__ import annotations

import numpy as np
import qpsolvers
from conftest import qp_tick_data

from hrqp.qp import (
    dense_problem,
)
from hrqp.qp.formulation import SparseFormulation


def test_sparse_and_dense_formulations_agree(rng):
    jac, xdot, grad, lower, upper, rows, rows_upper = qp_tick_data(rng)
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


def test_large_row_block_copies_only_the_rows_in_use(rng):
    # Above PREFIX_COPY_MIN fill writes the rows up to the last used one and zeroes the rows it
    # wrote before; the dense formulation (with the unused rows zero, as RowLimit promises) is
    # the oracle, tick after tick as the number of used rows rises and falls.
    from hrqp.qp.formulation import PREFIX_COPY_MIN

    n, k = 300, 20
    assert n * k >= PREFIX_COPY_MIN
    form = SparseFormulation(n, 2, k, 10.0)
    for used in (20, 5, 0, 12, 3, 20):
        jac, xdot, grad = rng.normal(size=(2, n)), rng.normal(size=2), rng.normal(size=n)
        rows = np.zeros((k, n))
        rows[:used] = rng.normal(size=(used, n))
        rows_upper = np.full(k, np.inf)
        rows_upper[:used] = rng.uniform(0.0, 1.0, used)
        lower, upper = -np.ones(n), np.ones(n)
        form.fill(jac, xdot, grad, 100.0, lower, upper, rows, rows_upper)
        dense = dense_problem(jac, xdot, grad, 100.0, 10.0, lower, upper, rows, rows_upper)
        got = form.problem().dense()
        np.testing.assert_array_equal(got.A, dense.A)
        np.testing.assert_array_equal(got.u, dense.u)
        np.testing.assert_array_equal(got.l, dense.l)
    # A row with h = +inf but nonzero values (against the contract) past the last used row is
    # stored as zero: the same QP, since such a row constrains nothing.
    rows = rng.normal(size=(k, n))
    rows_upper = np.full(k, np.inf)
    rows_upper[:2] = 1.0
    form.fill(jac, xdot, grad, 100.0, lower, upper, rows, rows_upper)
    np.testing.assert_array_equal(form.row_block[:, :2], rows[:2].T)
    assert not form.row_block[:, 2:].any()


def test_normals_hold_the_task_and_the_rows_in_use_row_by_row(rng):
    # The active-set steps read J and G from `normals`; OSQP reads A. Both must state the same
    # constraints after fill and after write_rows alone, small blocks and large, as the rows in
    # use rise and fall.
    for n, k in ((12, 3), (300, 20)):
        form = SparseFormulation(n, 2, k, 10.0)
        for used in (k, 1, 0, k // 2 + 1):
            jac, xdot, grad = rng.normal(size=(2, n)), rng.normal(size=2), rng.normal(size=n)
            rows = np.zeros((k, n))
            rows[:used] = rng.normal(size=(used, n))
            rows_upper = np.full(k, np.inf)
            rows_upper[:used] = rng.uniform(0.0, 1.0, used)
            form.fill(jac, xdot, grad, 100.0, -np.ones(n), np.ones(n), rows, rows_upper)
            A = form.problem().A.toarray()
            np.testing.assert_array_equal(form.normals[:2], A[:2, :n])
            np.testing.assert_array_equal(form.normals[2 : 2 + used], A[-k:][:used, :n])
            rows[:used] = rng.normal(size=(used, n))  # a correction's rows, written alone
            form.write_rows(rows, rows_upper)
            A = form.problem().A.toarray()
            np.testing.assert_array_equal(form.normals[2 : 2 + used], A[-k:][:used, :n])
            np.testing.assert_array_equal(form.normals[2 : 2 + used], rows[:used])
