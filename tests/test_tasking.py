"""Task scenarios (hrqp.tasking and the [task] kinds pose and follow): the shipped examples
in closed loop, and the scenario checks."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import write_scenario

from hrqp import errors
from hrqp.follow import GuidePath
from hrqp.runner import run_metrics
from hrqp.scenarios import build, load_scenario


def test_pose_panda_tracks_the_hands_pose_within_the_limits():
    scenario = load_scenario("pose_panda").shortened(0.4)  # the first side of the square
    metrics = run_metrics(scenario)
    assert metrics.limit_violations == 0
    assert metrics.max_tracking_error < 1e-3
    assert metrics.max_orientation_error < 2e-2
    assert metrics.max_path_deviation is None


def test_follow_leader_planar_keeps_the_body_on_the_channel_and_off_its_walls():
    scenario = load_scenario("follow_leader_planar").shortened(0.5)
    built = build(scenario)
    path = GuidePath(scenario.task.path, "spline")
    metrics = run_metrics(scenario)
    assert metrics.limit_violations == 0
    assert metrics.min_clearance >= scenario.controller.d_safe - 1e-6
    assert metrics.max_path_deviation <= path.sagitta_bound(0.25) + 1e-3
    assert metrics.max_tracking_error < 5e-3  # the tip on its path
    assert built.measures is built.controller


LEVELS = """
dt = 0.01
duration = 0.2
[arm]
kind = "planar"
links = 8
link_length = 0.3
initial = 0.2
[task]
kind = "pose"
waypoints = [[1.5, 1.2, 1.0], [1.4, 1.2, 1.2]]
times = [0.0, 0.2]
[[task.levels]]
frame = 4
target = [0.9, 0.6]
[controller]
law = "{law}"
solver = "clarabel"
"""


@pytest.mark.parametrize("law", ["gradient_projection", "qp"])
def test_a_scenario_declares_levels_below_its_main_task(law, tmp_path):
    scenario = load_scenario(write_scenario(tmp_path, LEVELS.format(law=law)))
    assert len(scenario.task.levels) == 1
    metrics = run_metrics(scenario)
    assert np.isfinite(metrics.max_orientation_error)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (("frame = 4", "frame = true"), "frame"),
        (("target = [0.9, 0.6]", "target = [0.9, 0.6, 0.0]"), "target"),
        (('law = "{law}"', 'law = "impedance"'), "gradient_projection"),
        (("initial = 0.2", "initial = 0.2\nsettle = true"), "settle"),
        (("[1.5, 1.2, 1.0], [1.4, 1.2, 1.2]", "[1.5, 1.2], [1.4, 1.2]"), "3 columns"),
    ],
)
def test_bad_task_scenarios_get_a_scenario_error_naming_the_key(edit, match, tmp_path):
    text = LEVELS.replace(*edit).replace("{law}", "qp")
    with pytest.raises(errors.ScenarioError, match=match):
        build(load_scenario(write_scenario(tmp_path, text)))
