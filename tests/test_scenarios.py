"""Scenario files: reading, validation, and finding the shipped ones."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import MINIMAL_SCENARIO as MINIMAL
from conftest import write_scenario

from hrqp import errors
from hrqp.scenarios import build, find_scenario, load_scenario, packaged_scenarios

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (MINIMAL + "colour = 3\n", "unknown key"),
        (MINIMAL.replace("links = 5", "links = 5\nlink_lenght = 0.4"), "unknown key"),
        (MINIMAL.replace("links = 5", 'links = "five"'), "integer"),
        (MINIMAL.replace("dt = 0.01", "dt = -0.01"), "dt"),
        (MINIMAL.replace("[arm]", "[arm]\nlower = 1.0\nupper = -1.0"), "lower"),
        (
            MINIMAL.replace('kind = "hold"', 'kind = "waypoints"\nwaypoints = [[0, 1]]'),
            "times",
        ),
        (MINIMAL + '[controller]\nlaw = "magic"\n', "law"),
        (MINIMAL + "[controller]\nd_safe = 0.5\nd_influence = 0.2\n", "d_safe"),
        (
            MINIMAL.replace('kind = "planar"\nlinks = 5', 'kind = "urdf"\nurdf = "nope.urdf"'),
            "found",
        ),
        (MINIMAL + '[[obstacles]]\ntype = "point"\n', "position"),
        (MINIMAL + "dt = [", "TOML"),
    ],
)
def test_bad_scenarios_raise_scenario_error(tmp_path, text, match):
    with pytest.raises(errors.ScenarioError, match=match):
        load_scenario(write_scenario(tmp_path, text))


def test_missing_file():
    with pytest.raises(errors.ScenarioError):
        load_scenario("/no/such/scenario.toml")


def test_shipped_scenarios_are_found_by_name_from_anywhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    shipped = packaged_scenarios()
    assert set(shipped) == {p.stem for p in EXPERIMENTS.glob("*.toml")}
    for name in ("limits10", "limits10.toml", "experiments/limits10.toml"):
        assert find_scenario(name).read_text() == (EXPERIMENTS / "limits10.toml").read_text()
    with pytest.raises(errors.ScenarioError, match="limits10"):  # the message lists them
        find_scenario("no_such_scenario")


# ---------------------------------------------------------------------- 3-D clutter (issue 15)
def test_coil_links_never_intersect_with_self_collision_and_do_without():
    from hrqp.runner import run_metrics

    coil = load_scenario("coil").shortened(0.5)
    on = run_metrics(coil)
    off = run_metrics(coil.without_self_collision())
    assert on.self_intersections == 0
    assert on.min_self_distance >= coil.self_collision.d_safe - 1e-6
    assert off.self_intersections > 0
    assert off.min_self_distance < 0.0


@pytest.mark.parametrize("name", ["wreckage", "pipe_insertion"])
def test_3d_scenarios_keep_their_clearance(name):
    from hrqp.runner import run_metrics

    scenario = load_scenario(name).shortened(0.1)
    metrics = run_metrics(scenario)
    assert metrics.min_clearance >= scenario.controller.d_safe - 1e-6
    assert metrics.limit_violations == 0


def test_bad_solid_entries_are_refused(tmp_path):
    base = (Path(__file__).parents[1] / "experiments" / "wreckage.toml").read_text()
    cases = {
        'type = "cone"': "type",
        'radius = -0.1\ntype = "sphere"\ncenter = [0, 0, 0]': "radius",
        'type = "mesh"\nfile = "missing.stl"': "not found",
        'type = "box"\ncenter = [0, 0]\nsize = [1, 1, 1]': "center",
    }
    for entry, message in cases.items():
        path = tmp_path / "bad.toml"
        path.write_text(base + f"\n[[solids]]\n{entry}\n")
        with pytest.raises(errors.ScenarioError, match=message):
            build(load_scenario(path))
    planar = base.replace('kind = "snake"', 'kind = "planar"')
    path.write_text(planar)
    with pytest.raises(errors.ScenarioError, match="spatial"):
        build(load_scenario(path))
