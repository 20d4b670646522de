"""Gradient projection against the QP controller on one scenario (hrqp.compare)."""

from __future__ import annotations

from pathlib import Path

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"


def test_compare_laws_gradient_projection_breaks_limits_the_qp_keeps_them():
    from hrqp.compare import compare_laws

    result = compare_laws(EXPERIMENTS / "limits10.toml", ("osqp", "clarabel"))
    gp, *qps = result.reports
    assert gp.law == "gradient-projection"
    assert gp.metrics.max_limit_excess > 0.1  # eq. 11 has no notion of limits
    for qp in qps:
        assert qp.error is None
        assert qp.metrics.max_limit_excess == 0.0
        assert qp.metrics.max_speed_excess == 0.0
        assert qp.metrics.final_tracking_error < 1e-6  # reachable inside the limits
    assert "qp:osqp" in result.table()


def test_compare_laws_records_a_failing_solver():
    from hrqp.compare import compare_laws

    result = compare_laws(EXPERIMENTS / "limits10.toml", ("no_such_solver",), steps=20)
    assert result.reports[1].error is not None
    assert result.reports[1].metrics is None
    rows = [line for line in result.table().splitlines() if line.startswith("|")]
    assert len({line.count("|") for line in rows}) == 1  # a failed row has the header's cells
