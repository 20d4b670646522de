"""The main job (:mod:`hrqp.paper`): every example and variant, one process or a pool."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from hrqp.errors import ParameterError, ScenarioError
from hrqp.paper import EXAMPLES, VARIANTS, reproduce
from hrqp.scenarios import find_scenario

TIMES = {"tick_us_median", "tick_us_p95", "tick_us_p99"}  # measured, not computed


def _short_examples(folder: Path) -> Path:
    """The shipped example files, each cut to 0.3 s of simulated time."""
    folder.mkdir()
    for name in EXAMPLES:
        text = find_scenario(name).read_text()
        text = re.sub(r"^duration = .*$", "duration = 0.3", text, count=1, flags=re.MULTILINE)
        (folder / f"{name}.toml").write_text(text)
    return folder


def test_a_pool_of_processes_gives_the_runs_of_one_process(tmp_path):
    experiments = _short_examples(tmp_path / "experiments")
    one = reproduce(tmp_path / "one", experiments=experiments, gif=False, jobs=1)
    two = reproduce(tmp_path / "two", experiments=experiments, gif=False, jobs=2)
    assert len(one) == sum(1 + len(VARIANTS[name]) for name in EXAMPLES)
    assert [(r["example"], r["variant"]) for r in one] == [
        (r["example"], r["variant"]) for r in two
    ]
    for a, b in zip(one, two, strict=True):
        assert {k: v for k, v in a.items() if k not in TIMES} == {
            k: v for k, v in b.items() if k not in TIMES
        }
    for out in ("one", "two"):
        assert (tmp_path / out / "summary.md").is_file()
        assert (tmp_path / out / "example1_wiggle" / "qp_osqp" / "example1_wiggle.png").is_file()


def test_bad_jobs_and_missing_files_are_refused(tmp_path):
    with pytest.raises(ParameterError, match="jobs"):
        reproduce(tmp_path / "out", jobs=0)
    with pytest.raises(ScenarioError, match="missing scenario file"):
        reproduce(tmp_path / "out", experiments=tmp_path, jobs=1)
