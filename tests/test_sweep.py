"""Random scenes, the sweep runner, its confidence intervals and the Dask backend."""

from __future__ import annotations

import json
from pathlib import Path

import coal
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import binomtest

from hrqp.cli import main
from hrqp.electric import clearances
from hrqp.errors import ParameterError, SolverError
from hrqp.scenarios import build
from hrqp.sweep import (
    D_SAFE_3D,
    KINDS,
    KINDS_3D,
    LINK_RADIUS_3D,
    SceneConfig,
    clopper_pearson_interval,
    generate_scene,
    run_episode,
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


# ---------------------------------------------------------------------- 3-D scenes
CONFIG_3D = SceneConfig(dim=3, links=8, obstacles=5)


def test_config_defaults_per_dimension():
    planar = SceneConfig()
    assert (planar.dim, planar.total_length, planar.kinds, planar.margin) == (2, 5.0, KINDS, 0.2)
    spatial = SceneConfig(dim=3, links=12)
    assert spatial.total_length == pytest.approx(1.2)
    assert spatial.kinds == KINDS_3D
    assert spatial.margin == pytest.approx(2 * D_SAFE_3D)
    assert spatial.margin > D_SAFE_3D
    for bad in ({"dim": 4}, {"dim": 3, "kinds": ("wall",)}, {"dim": 3, "links": 2}):
        with pytest.raises(ParameterError):
            SceneConfig(**bad)


def _solid_params(scene) -> list[tuple[str, list[np.ndarray]]]:
    return [(o.type, [np.asarray(v, dtype=float) for v in o.params.values()]) for o in scene.solids]


def test_3d_scene_is_a_function_of_the_seed():
    a, b, c = (generate_scene(CONFIG_3D, s) for s in (7, 7, 8))
    assert a.arm.kind == "snake"
    assert a.arm.radius == LINK_RADIUS_3D
    assert not a.obstacles
    assert len(a.solids) == CONFIG_3D.obstacles
    assert {o.type for o in a.solids} <= set(KINDS_3D)
    for (ta, va), (tb, vb) in zip(_solid_params(a), _solid_params(b), strict=True):
        assert ta == tb
        for x, y in zip(va, vb, strict=True):
            np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.arm.initial, b.arm.initial)
    np.testing.assert_array_equal(a.task.waypoints, b.task.waypoints)
    assert not np.array_equal(a.task.waypoints, c.task.waypoints)
    assert a.controller.d_safe == D_SAFE_3D
    assert a.controller.d_influence > D_SAFE_3D


def _frame(start: np.ndarray, end: np.ndarray) -> coal.Transform3s:
    """A placement whose z axis runs from ``start`` to ``end``, at their midpoint."""
    z = (end - start) / np.linalg.norm(end - start)
    x = np.cross([1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    return coal.Transform3s(np.column_stack([x, np.cross(z, x), z]), 0.5 * (start + end))


def _coal_solids(scene) -> list[tuple[coal.CollisionGeometry, coal.Transform3s]]:
    """The scene's solids as coal shapes, from the specs (not through hrqp.solids)."""
    out = []
    for spec in scene.solids:
        p = {k: np.asarray(v, dtype=float) for k, v in spec.params.items()}
        if spec.type == "box":
            rotation = Rotation.from_euler("xyz", p["rpy"]).as_matrix()  # = pinocchio's rpy
            out.append((coal.Box(*p["size"]), coal.Transform3s(rotation, p["center"])))
        else:
            length = float(np.linalg.norm(p["end"] - p["start"]))
            out.append((coal.Capsule(float(p["radius"]), length), _frame(p["start"], p["end"])))
    return out


def _coal_distance(a, ta, b, tb) -> float:
    request, result = coal.DistanceRequest(), coal.DistanceResult()
    return float(coal.distance(a, ta, b, tb, request, result))


@pytest.mark.parametrize("seed", range(4))
def test_3d_start_is_clear_of_the_solids(seed: int):
    scene = generate_scene(CONFIG_3D, seed)
    built = build(scene)
    points = built.arm.points(built.q_init)
    length = CONFIG_3D.total_length
    assert np.linalg.norm(points[-1]) < 0.97 * length  # curved, not straight
    assert np.abs(scene.arm.initial).max() < CONFIG_3D.joint_limit
    solids = _coal_solids(scene)
    assert len(solids) == CONFIG_3D.obstacles
    gaps = []
    for k in range(len(points) - 1):  # each link as a capsule against each solid
        link = coal.Capsule(LINK_RADIUS_3D, float(np.linalg.norm(points[k + 1] - points[k])))
        placed = _frame(points[k], points[k + 1])
        gaps += [_coal_distance(link, placed, shape, where) for shape, where in solids]
    assert min(gaps) > CONFIG_3D.margin - 1e-9
    assert min(gaps) > D_SAFE_3D
    measured = built.scene.measure(built.arm.kinematics(built.q_init)).solids  # the run's metric
    assert measured == pytest.approx(min(gaps), abs=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_3d_targets_outside_the_solids(seed: int):
    scene = generate_scene(CONFIG_3D, seed)
    built = build(scene)
    tip = coal.Sphere(LINK_RADIUS_3D)
    for t in np.linspace(0.0, scene.duration, 41):  # the reference the tip tracks
        target = built.reference(t)[0]
        assert np.linalg.norm(target) < 0.96 * CONFIG_3D.total_length  # reachable
        for shape, where in _coal_solids(scene):
            gap = _coal_distance(tip, coal.Transform3s(np.eye(3), target), shape, where)
            assert gap > CONFIG_3D.margin - 1e-9
    np.testing.assert_allclose(built.reference(scene.duration)[0], scene.task.waypoints[-1])


def test_3d_some_goals_at_the_edge_of_reach():
    reach = [
        np.linalg.norm(generate_scene(CONFIG_3D, s).task.waypoints[-1]) / CONFIG_3D.total_length
        for s in range(24)
    ]
    assert max(reach) > 0.88
    assert min(reach) < 0.85


def test_3d_qp_episode_reports_metrics():
    config = SceneConfig(dim=3, links=5, obstacles=3, duration=0.5, hold=0.2)
    episode = run_episode(config, 1, "qp:osqp")
    assert episode.error is None
    assert episode.metrics is not None
    assert episode.obstacles == len(generate_scene(config, 1).solids) > 0
    m = episode.metrics
    assert m.ticks == 50
    assert np.isfinite(m.min_clearance)
    assert m.min_clearance >= D_SAFE_3D - 1e-6
    assert np.isfinite(m.final_tracking_error)
    assert m.limit_violations == 0
    assert episode.to_dict()["metrics"]["min_clearance"] == m.min_clearance


def test_cli_sweep_3d(tmp_path: Path):
    code = main(
        ["sweep", "--dim", "3", "--scenes", "1", "--links", "4", "--obstacles", "2",
         "--duration", "0.3", "--workers", "0", "--controllers", "qp:osqp,pseudo_inverse",
         "--out", str(tmp_path), "--plot"]
    )  # fmt: skip
    assert code == 0
    data = json.loads((tmp_path / "sweep.json").read_text())
    assert data["config"]["dim"] == 3
    assert data["config"]["kinds"] == list(KINDS_3D)
    assert [e["controller"] for e in data["episodes"]] == ["qp:osqp", "pseudo_inverse"]
    assert (tmp_path / "sweep.md").read_text().startswith("# Sweep: 3-D scenes")
    assert (tmp_path / "sweep.png").stat().st_size > 0
