"""Running a scenario (hrqp.runner): the paper's three examples, their claims as numbers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import MINIMAL_SCENARIO as MINIMAL
from conftest import write_scenario

from hrqp.plotting import write_figures
from hrqp.runner import run_metrics, run_scenario, write_outputs
from hrqp.scenarios import load_scenario

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"


def test_urdf_scenario_and_outputs(tmp_path):
    robot = (EXPERIMENTS.parent / "robots" / "planar10.urdf").resolve()
    text = MINIMAL.replace('kind = "planar"\nlinks = 5', f'kind = "urdf"\nurdf = "{robot}"')
    text += '[[obstacles]]\ntype = "point"\nposition = [2.0, 1.0]\n'
    result = run_scenario(load_scenario(write_scenario(tmp_path, text)))
    assert result.q.shape == (101, 10)
    files = write_outputs(result, tmp_path / "out") + write_figures(result, tmp_path / "out")
    assert {f.suffix for f in files} == {".npz", ".json", ".png", ".gif"}
    assert all(f.is_file() and f.stat().st_size > 0 for f in files)
    data = np.load(tmp_path / "out" / "trajectory.npz")
    assert {"t", "q", "qdot", "tip", "target", "obstacle_points"} <= set(data.files)


@pytest.fixture(scope="module")
def runs():
    out = {}
    for name in ("example1_wiggle", "example2_moving", "example3_corridor"):
        base = load_scenario(EXPERIMENTS / f"{name}.toml")
        out[name, "gp"] = run_scenario(base)
        out[name, "qp"] = run_scenario(base.with_controller("qp", "osqp"))
    return out


@pytest.mark.parametrize("name", ["example1_wiggle", "example2_moving", "example3_corridor"])
@pytest.mark.parametrize("controller", ["gp", "qp"])
def test_paper_examples_hold_the_papers_claims(runs, name, controller):
    result = runs[name, controller]
    m = result.metrics
    # No collision: point charges have no size, so any positive clearance is a miss; with the
    # QP's hard clearance the links never come closer than d_s.
    assert m.min_clearance > 0
    if controller == "qp":
        assert m.min_clearance >= result.scenario.controller.d_safe - 1e-6
        assert m.limit_violations == 0
    # The end-effector reaches its targets: the final one, and every waypoint on its way.
    assert m.final_tracking_error < 1e-3
    task = result.scenario.task
    if task.kind == "waypoints":
        for t_k, w_k in zip(task.times, task.waypoints, strict=True):
            i = round(t_k / result.scenario.dt)
            assert np.linalg.norm(result.tip[i] - w_k) < 0.1
    if task.return_to_start:
        limit = 1e-4 if name == "example2_moving" else 1e-3
        assert m.final_config_error < limit


def test_example2_hump_is_pushed_down_and_comes_back(runs):
    result = runs["example2_moving", "gp"]
    height = result.points[:, :, 1].max(axis=1)
    assert height.min() < height[0] - 0.2  # pushed down while the obstacle passes
    assert abs(height[-1] - height[0]) < 1e-4


def test_example1_pseudo_inverse_contrast():
    """The plain pseudo-inverse has no field: report whether it collides (it comes closer)."""
    base = load_scenario(EXPERIMENTS / "example1_wiggle.toml")
    pi = run_scenario(base.with_controller("pseudo_inverse")).metrics
    gp = run_scenario(base).metrics
    assert pi.min_clearance < gp.min_clearance


def test_metrics_only_run_equals_the_recorded_run():
    base = load_scenario(EXPERIMENTS / "limits10.toml").shortened(0.2)
    assert run_metrics(base).outcome() == run_scenario(base).metrics.outcome()
