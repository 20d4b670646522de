"""3-D figures and GIFs of a spatial run (hrqp.plotting3d), and write_figures' switch to them."""

from __future__ import annotations

from types import SimpleNamespace

import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import numpy as np
import pytest
from mpl_toolkits.mplot3d import Axes3D
from mpl_toolkits.mplot3d.art3d import Poly3DCollection
from PIL import Image

from hrqp.plotting import instants, write_figures
from hrqp.plotting3d import animate_run_3d, figure_run_3d, plot_run_3d, snapshot_instants
from hrqp.runner import RunResult
from hrqp.solids import Box, Capsule, Cylinder, Sphere, pipe

CLOSEST = 77
"""The sample of minimum clearance: not one of the evenly spaced snapshots."""


def spatial_run(samples: int = 200, links: int = 12, closest: int = CLOSEST) -> RunResult:
    """A synthetic run of a spatial arm swinging among every kind of solid."""
    t = np.linspace(0.0, 10.0, samples)
    s = np.linspace(0.0, 1.0, links + 1)[None, :]
    swing = 0.6 * np.sin(2 * np.pi * t / 10)[:, None]
    points = np.stack(
        [
            1.6 * s * np.cos(swing * s),
            1.6 * s * np.sin(swing * s),
            0.3 * np.sin(3 * s + t[:, None]),
        ],
        axis=-1,
    )
    solids = (
        Sphere([1.0, 0.6, 0.0], 0.2),
        Box([1.0, -0.6, 0.0], [0.3, 0.3, 0.6]),
        Capsule([0.5, 0.5, -0.3], [0.5, 0.5, 0.4], 0.08),
        Cylinder([1.5, 0.0, -0.5], [1.5, 0.0, -0.3], 0.1),
        *pipe([[0.2, -0.4, -0.2], [0.6, -0.4, -0.2], [0.8, -0.3, 0.1]], 0.08),
    )
    clearance = 0.3 + 0.1 * np.cos(np.linspace(0.0, 6.0, samples))
    clearance[closest] = 0.05
    obstacle_points = np.tile([[0.3, 0.9, 0.2], [1.2, 0.2, 0.5]], (samples, 1, 1))
    obstacle_points[:, 0, 0] += 0.02 * t  # one moving point obstacle
    segments = np.tile([[[1.8, -0.5, -0.3], [1.8, 0.5, 0.3]]], (samples, 1, 1, 1))
    tip = points[:, -1]
    return RunResult(
        scenario=SimpleNamespace(name="spatial_test"),
        t=t,
        q=np.zeros((samples, links)),
        qdot=np.zeros((samples - 1, links)),
        tip=tip,
        target=tip + 0.01,
        points=points,
        obstacle_points=obstacle_points,
        obstacle_segments=segments,
        point_radii=np.array([0.05, 0.0]),
        seg_radii=np.array([0.02]),
        clearance=clearance,
        tick_seconds=np.zeros(samples - 1),
        statuses=[],
        metrics=SimpleNamespace(min_clearance=0.05),
        solids=solids,
        link_radius=0.02,
    )


@pytest.fixture(scope="module")
def run() -> RunResult:
    return spatial_run()


def test_png_is_written_and_opens(run, tmp_path):
    path = plot_run_3d(run, tmp_path / "fig" / "run.png")
    assert path == tmp_path / "fig" / "run.png"
    assert path.is_file()
    assert path.stat().st_size > 10_000
    image = mpimg.imread(path)
    height, width = image.shape[:2]
    assert image.ndim == 3
    assert image.shape[2] in (3, 4)
    assert 400 < height < 2000
    assert 2 * height < width < 5000
    assert image[..., :3].std() > 0.05  # not blank


def test_figure_draws_every_solid_face_and_the_closest_instant(run):
    snapshots = 4
    assert CLOSEST not in instants(len(run.t), snapshots)
    idx = snapshot_instants(run, snapshots)
    assert set(instants(len(run.t), snapshots)) <= set(idx)
    assert CLOSEST in idx
    fig = figure_run_3d(run, snapshots=snapshots)
    try:
        fig.canvas.draw()  # project the polygons
        faces = [len(solid.surface().faces) for solid in run.solids]
        assert len(fig.axes) == 3
        assert all(isinstance(ax, Axes3D) for ax in fig.axes)
        for ax in fig.axes:
            drawn = {c.get_gid(): c for c in ax.collections if isinstance(c, Poly3DCollection)}
            for k, count in enumerate(faces):
                assert len(drawn[f"solid-{k}"].get_paths()) == count
            arms = {line.get_gid() for line in ax.get_lines() if line.get_gid()}
            assert arms == {f"arm-{i}" for i in idx}
            assert ax.get_xlim()[0] <= run.points[..., 0].min()
            box = np.array(ax.get_box_aspect())  # equal aspect: box proportional to the ranges
            ranges = np.ptp([ax.get_xlim(), ax.get_ylim(), ax.get_zlim()], axis=1)
            np.testing.assert_allclose(box / box.max(), ranges / ranges.max(), rtol=1e-9)
        assert "spatial_test" in fig.get_suptitle()
        assert "0.050 m" in fig.get_suptitle()
    finally:
        plt.close(fig)


@pytest.mark.parametrize("turn", [0.0, 30.0])
def test_gif_has_the_requested_frames(run, tmp_path, turn):
    frames = 12 if turn == 0 else 4
    path = animate_run_3d(run, tmp_path / "run.gif", frames=frames, fps=8, turn=turn)
    assert path.is_file()
    assert path.stat().st_size > 0
    with Image.open(path) as gif:
        assert gif.n_frames == frames
        assert gif.size[0] > 300
        assert gif.size[1] > 300


def test_a_long_run_animates_with_the_frames_asked_for(tmp_path):
    big = spatial_run(samples=1000, links=40, closest=500)
    path = animate_run_3d(big, tmp_path / "big.gif", frames=60)
    with Image.open(path) as gif:
        assert gif.n_frames == 60


def test_write_figures_switches_to_3d(run, tmp_path):
    files = write_figures(run, tmp_path / "out")
    assert [f.name for f in files] == ["spatial_test.png", "spatial_test.gif"]
    assert all(f.is_file() and f.stat().st_size > 0 for f in files)
    with Image.open(files[1]) as gif:
        assert gif.n_frames == 60
    assert [f.name for f in write_figures(run, tmp_path / "png", gif=False)] == ["spatial_test.png"]
