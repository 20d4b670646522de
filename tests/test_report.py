"""Solver comparison (hrqp.report): scaling, recording of failures, report files, CLI."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hrqp.cli import main
from hrqp.errors import ScenarioError
from hrqp.metrics import RunMetrics
from hrqp.qp.backends import BackendResult, QPBackend, SolveStatus
from hrqp.report import (
    SolverRun,
    compare_solvers,
    prepare_scenario,
    scale_scenario,
    write_report,
)
from hrqp.scenarios import build, load_scenario

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE1 = ROOT / "experiments" / "example1_wiggle.toml"

SMALL = """
name = "small"
dt = 0.01
duration = 0.3

[arm]
kind = "planar"
links = 6
link_length = 0.5
lower = -1.0
upper = 1.0
velocity = 2.0
initial = 0.1

[stiffness]
K = 1.0

[[obstacles]]
type = "point"
position = [2.0, 1.5]
charge = 0.2
radius = 0.05

[task]
kind = "waypoints"
waypoints = [[2.8, 0.9], [2.5, 1.2]]
times = [0.0, 0.3]

[controller]
d_safe = 0.05
d_influence = 0.3
"""


@pytest.fixture
def small(tmp_path: Path) -> Path:
    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    return path


class FailingBackend(QPBackend):
    """Reports a failed solve every tick."""

    name = "failing"

    def solve(self, form):
        return BackendResult(None, SolveStatus.FAILED, 0, 0.0, "deliberate failure")


class RaisingBackend(QPBackend):
    """Raises inside the solve (like a crashing third-party solver)."""

    name = "raising"

    def solve(self, form):
        raise RuntimeError("solver crashed")


def test_scale_keeps_length_and_shape():
    sc = load_scenario(EXAMPLE1)
    assert scale_scenario(sc, 20) is sc
    total = sc.arm.links * sc.arm.link_length
    a0 = build(replace(sc, arm=replace(sc.arm, settle=False))).arm
    tip0 = a0.tip_position(a0.configuration(np.broadcast_to(sc.arm.initial, (20,))))
    for n in (10, 40, 100):
        s = scale_scenario(sc, n)
        assert s.arm.links == n
        assert s.arm.links * s.arm.link_length == pytest.approx(total)
        assert np.asarray(s.arm.initial).shape == (n,)
        assert np.asarray(s.link_charge) * n == pytest.approx(np.asarray(sc.link_charge) * 20)
        arm = build(replace(s, arm=replace(s.arm, settle=False))).arm
        tip = arm.tip_position(arm.configuration(s.arm.initial))
        # Same curve: the tip moves by a small fraction of the arm length.
        assert np.linalg.norm(tip - tip0) < 0.01 * total


def test_scale_rejects_urdf_and_bad_sizes(small: Path):
    sc = load_scenario(small)
    with pytest.raises(ScenarioError):
        scale_scenario(sc, 0)
    urdf_arm = replace(sc, arm=replace(sc.arm, kind="urdf", links=None))
    with pytest.raises(ScenarioError):
        scale_scenario(urdf_arm, 10)


def test_prepare_settles_once_and_keeps_relaxation():
    sc = load_scenario(EXAMPLE1).shortened(0.01)
    p = prepare_scenario(sc, 10)
    assert not p.arm.settle
    assert np.asarray(p.relaxation).shape == (10,)
    built = build(p)  # starts at rest with the tip on the first waypoint
    assert np.linalg.norm(built.arm.tip_position(built.q_init) - sc.task.waypoints[0]) < 1e-6


def test_failures_are_recorded_not_raised(small: Path):
    sc = load_scenario(small)
    runs = compare_solvers(
        [sc],
        ["osqp", "no_such_solver", ("failing", FailingBackend), ("raising", RaisingBackend)],
        [6, 12],
    )
    assert len(runs) == 8
    by = {(r.solver, r.links): r for r in runs}
    for n in (6, 12):
        ok = by["osqp", n]
        assert ok.status == "completed"
        assert ok.success
        m = ok.metrics
        assert m.ticks == sc.steps
        assert m.limit_violations == 0
        assert m.min_clearance > 0
        assert m.tick_us_median <= m.tick_us_p95 <= m.tick_us_p99
        assert m.iterations_max > 0  # (a tick on the last active set takes no step)
        missing = by["no_such_solver", n]
        assert missing.status == "missing"
        assert not missing.success
        assert "not installed" in missing.message
        failing = by["failing", n]
        assert failing.status == "completed"
        assert not failing.success
        assert failing.metrics.safe_stops == failing.metrics.ticks == sc.steps
        raising = by["raising", n]
        assert raising.status == "error"
        assert not raising.success
        assert "solver crashed" in raising.message


def test_time_budget_stops_a_run(small: Path):
    sc = load_scenario(small)
    (run,) = compare_solvers([sc], ["osqp"], time_budget=0.0)
    assert run.status == "timeout"
    assert run.metrics.ticks == 1
    assert not run.success


def test_write_report(tmp_path: Path):
    nothing = RunMetrics.empty()
    runs = [
        SolverRun("s", "osqp", 10, "completed", metrics=replace(
            nothing, ticks=5, tick_us_median=100.0, tick_us_p95=120.0, tick_us_p99=130.0,
            min_clearance=0.1, iterations_median=25.0, iterations_max=50.0)),
        SolverRun("s", "osqp", 100, "completed", metrics=replace(
            nothing, ticks=5, tick_us_median=900.0, tick_us_p95=950.0, tick_us_p99=990.0)),
        SolverRun("s", "piqp", 10, "missing", message="QP solver 'piqp' is not installed"),
    ]  # fmt: skip
    md = write_report(runs, tmp_path, name="r", command="hrqp compare ...")
    text = md.read_text()
    assert "| osqp | 100 | completed | yes |" in text
    assert "| piqp | 10 | missing | no |" in text
    assert "25 / 50" in text
    assert "n/a" in text
    assert (tmp_path / "r_s.png").stat().st_size > 0
    data = json.loads((tmp_path / "r.json").read_text())
    assert len(data["runs"]) == 3
    assert data["runs"][2]["metrics"] is None
    assert data["runs"][1]["metrics"]["min_clearance"] == "nan"
    assert math.isnan(float(data["runs"][1]["metrics"]["min_clearance"]))


def test_cli_compare(small: Path, tmp_path: Path, capsys):
    out = tmp_path / "rep"
    code = main(
        ["compare", "--scenario", str(small), "--solvers", "osqp,nope", "--links", "5,8",
         "--out", str(out), "--with-gp", "--quiet"]
    )  # fmt: skip
    assert code == 0
    text = (out / "solver_comparison.md").read_text()
    assert "| nope | 5 | missing | no |" in text
    assert "| gradient_projection | 8 | completed |" in text
    assert "hrqp compare --scenario" in text
    assert "wrote" in capsys.readouterr().out
