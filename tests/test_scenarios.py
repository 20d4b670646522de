"""Scenario files: reading, validation, and finding the shipped ones."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import MINIMAL_SCENARIO as MINIMAL
from conftest import write_scenario

from hrqp import errors
from hrqp.scenarios import find_scenario, load_scenario, packaged_scenarios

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
