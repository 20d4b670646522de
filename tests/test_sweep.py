"""Random scenes, the sweep runner, its confidence intervals and the Dask backend."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binomtest

from hrqp.cli import main
from hrqp.electric import clearances
from hrqp.errors import ParameterError, SolverError
from hrqp.scenarios import build
from hrqp.sweep import (
    SceneConfig,
    clopper_pearson_interval,
    generate_scene,
    run_sweep,
    wilson_interval,
)

TINY = SceneConfig(links=5, total_length=3.0, obstacles=3, duration=0.6, hold=0.2)
CONTROLLERS = ["gradient_projection", "qp:osqp"]


def _obstacle_arrays(scene) -> list[np.ndarray]:
    return [np.asarray(v, dtype=float) for o in scene.obstacles for v in o.params.values()]


def test_scene_is_a_function_of_the_seed():
    a, b, c = generate_scene(TINY, 3), generate_scene(TINY, 3), generate_scene(TINY, 4)
    assert [o.type for o in a.obstacles] == [o.type for o in b.obstacles]
    for x, y in zip(_obstacle_arrays(a), _obstacle_arrays(b), strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.task.waypoints, b.task.waypoints)
    assert not np.array_equal(a.task.waypoints, c.task.waypoints)


@pytest.mark.parametrize("seed", range(5))
def test_scene_obstacles_clear_of_arm_and_goal(seed: int):
    config = SceneConfig(links=8, obstacles=6)
    scene = generate_scene(config, seed)
    assert scene.arm.links == 8
    assert len(scene.obstacles) > 0
    assert {o.type for o in scene.obstacles} <= {"point", "wall", "box"}
    built = build(scene)
    state = built.arm.kinematics(built.q_init)
    assert clearances(state, built.obstacles).minimum > config.margin - 1e-3
    goal = scene.task.waypoints[-1]
    np.testing.assert_allclose(built.reference(scene.duration)[0], goal)
    assert np.all(np.abs(built.arm.joint_coordinates(built.q_init)) < config.joint_limit)


@pytest.mark.parametrize(("k", "n"), [(0, 10), (3, 10), (10, 10), (17, 40), (1, 1), (55, 60)])
def test_intervals_match_scipy(k: int, n: int):
    res = binomtest(k, n)
    w = res.proportion_ci(confidence_level=0.95, method="wilson")
    e = res.proportion_ci(confidence_level=0.95, method="exact")
    assert wilson_interval(k, n) == pytest.approx((w.low, w.high), abs=1e-12)
    assert clopper_pearson_interval(k, n) == pytest.approx((e.low, e.high), abs=1e-9)


def test_wilson_closed_form():
    # k = 0: upper bound z^2 / (n + z^2).
    z = 1.959963984540054
    assert wilson_interval(0, 20)[1] == pytest.approx(z * z / (20 + z * z))
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_sweep_in_process_summaries():
    result = run_sweep(TINY, range(4), CONTROLLERS, workers=0, batch_size=3)
    assert result.n_episodes == 8
    assert [(e.seed, e.controller) for e in result.episodes] == [
        (s, c) for s in range(4) for c in CONTROLLERS
    ]
    for e in result.episodes:
        assert e.success == (e.reached and not e.collision and not e.violation and not e.error)
    for s in result.summaries:
        eps = [e for e in result.episodes if e.controller == s.controller]
        assert s.successes == sum(e.success for e in eps)
        assert s.episodes == 4
        assert s.wilson == wilson_interval(s.successes, 4)
    assert "| qp:osqp | 4 |" in result.table()
    assert result.throughput > 0


def test_bad_controller_names():
    with pytest.raises(ParameterError):
        run_sweep(TINY, [0], ["nonsense"], workers=0)
    with pytest.raises(ParameterError):
        run_sweep(TINY, [0], ["gradient_projection:osqp"], workers=0)
    with pytest.raises(SolverError, match="nosuch"):  # before any episode runs
        run_sweep(TINY, [0], ["qp:osqp", "qp:nosuch"], workers=0)


def test_local_processes_equal_in_process():
    ref = run_sweep(TINY, range(3), CONTROLLERS, workers=0)
    par = run_sweep(TINY, range(3), CONTROLLERS, workers=2, batch_size=2)
    assert par.backend == "local processes (2)"
    assert [e.outcome() for e in par.episodes] == [e.outcome() for e in ref.episodes]


def test_dask_local_cluster_equals_local_run():
    pytest.importorskip("distributed")
    seeds = range(3)
    local = run_sweep(TINY, seeds, CONTROLLERS, workers=0)
    dask = run_sweep(TINY, seeds, CONTROLLERS, workers=2, batch_size=2, dask_local=True)
    assert dask.backend.startswith("dask LocalCluster (2 workers)")
    assert len(dask.episodes) == len(local.episodes) == 6
    for d, loc in zip(dask.episodes, local.episodes, strict=True):  # scene by scene
        assert d.outcome() == loc.outcome()


def test_cli_sweep(tmp_path: Path, capsys):
    code = main(
        ["sweep", "--scenes", "2", "--links", "4", "--obstacles", "2", "--duration", "0.4",
         "--workers", "0", "--controllers", "qp:osqp", "--out", str(tmp_path)]
    )  # fmt: skip
    assert code == 0
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert len(data["episodes"]) == 2
    assert "episodes/s" in capsys.readouterr().out
