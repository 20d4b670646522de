"""The run-metrics record (hrqp.metrics) against metrics recomputed from the time series."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hrqp import (
    Arm,
    ElectricPotential,
    GradientProjection,
    ObstacleSet,
    PointCharge,
    QPController,
    StiffnessPotential,
)
from hrqp.audit import clearance_after
from hrqp.metrics import LIMIT_TOL, MetricsRecorder, RunMetrics
from hrqp.simulation import rollout


def _scene(law: str):
    arm = Arm.planar(6, 0.5, lower=-0.4, upper=0.4, velocity=1.0)
    q0 = np.full(6, 0.1)
    obstacles = ObstacleSet([PointCharge([1.5, 1.2], radius=0.05)])
    potential = StiffnessPotential(1.0, q0, arm) + ElectricPotential(arm, obstacles)
    if law == "gp":
        controller = GradientProjection(arm, potential, task_gain=20.0)
    else:
        controller = QPController(arm, potential, "osqp")
    return arm, q0, obstacles, controller


@pytest.mark.parametrize("law", ["gp", "qp"])
def test_metrics_equal_those_recomputed_from_the_time_series(law):
    arm, q0, obstacles, controller = _scene(law)
    start = arm.tip_position(q0)

    def reference(t):  # out and back: the task returns to its start
        return start + [0.0, 1.2 * math.sin(math.pi * t)], None

    recorder = MetricsRecorder(arm, obstacles, return_to_start=True)
    run = rollout(controller, q0, reference, 0.01, 100, recorders=[recorder])
    m = recorder.result()
    errors = np.linalg.norm(run.tip - run.target, axis=1)
    over = np.maximum(run.q - arm.position_upper, arm.position_lower - run.q)
    speed = np.abs(run.qdot) - arm.velocity_limit
    zero = np.zeros((1, 2))
    clearance = min(clearance_after(arm, q, obstacles, zero) for q in run.q)
    assert m.ticks == 100
    assert m.max_tracking_error == pytest.approx(errors.max(), rel=1e-12)
    assert m.rms_tracking_error == pytest.approx(np.sqrt(np.mean(errors**2)), rel=1e-12)
    assert m.final_tracking_error == pytest.approx(errors[-1], rel=1e-12)
    assert m.limit_violations == (over > LIMIT_TOL).sum() + (speed > LIMIT_TOL).sum()
    assert m.max_limit_excess == pytest.approx(max(over.max(), 0.0), abs=1e-15)
    assert m.max_speed_excess == pytest.approx(max(speed.max(), 0.0), abs=1e-15)
    assert m.min_clearance == pytest.approx(clearance, rel=1e-9)
    assert m.final_config_error == pytest.approx(np.abs(run.q[-1] - run.q[0]).max(), rel=1e-12)
    assert m.tick_us_median == pytest.approx(np.median(run.tick_seconds) * 1e6, rel=1e-12)
    if law == "gp":  # eq. 11 knows no limits: this reference drives it past them
        assert m.limit_violations > 0
        assert m.status_counts == {}
        assert math.isnan(m.iterations_median)
    else:
        assert m.limit_violations == 0
        assert sum(m.status_counts.values()) == 100
        assert m.safe_stops == m.status_counts.get("safe_stop", 0)


def test_outcome_leaves_out_the_wall_times_and_compares_nan_equal():
    a = RunMetrics.empty()
    b = RunMetrics(**{**a.__dict__, "tick_us_median": 5.0})
    assert a.outcome() == b.outcome()
    assert "tick_us_median" not in a.outcome()
    assert a.to_dict()["min_clearance"] == "nan"
    assert not a.collided
