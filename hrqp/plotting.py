"""Figures in the paper's style: the arm drawn at several instants, obstacles to scale.

Sits on top of the core: nothing in the control path imports this module.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")  # headless: figures are files
import math

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from numpy.typing import NDArray

if TYPE_CHECKING:
    from hrqp.demo import RepeatabilityRun
    from hrqp.report import SolverRun
    from hrqp.runner import RunResult

FloatArray = NDArray[np.float64]

__all__ = [
    "animate_run",
    "draw_arm",
    "plot_repeatability",
    "plot_run",
    "plot_tick_times",
    "save_figure",
    "write_figures",
]


def draw_arm(
    ax: Axes,
    points: FloatArray,
    *,
    color: str = "tab:blue",
    alpha: float = 1.0,
    label: str | None = None,
    joints: bool = True,
) -> None:
    """Draw one planar arm configuration: links as lines, joints as dots, the tip as a cross."""
    ax.plot(points[:, 0], points[:, 1], "-", color=color, alpha=alpha, lw=1.5, label=label)
    if joints:
        ax.plot(points[:-1, 0], points[:-1, 1], "o", color=color, alpha=alpha, ms=2.5)
    ax.plot(points[-1, 0], points[-1, 1], "x", color=color, alpha=alpha, ms=6)


def save_figure(fig: plt.Figure, path: str | Path) -> Path:
    """Save and close ``fig``; create the parent folder. Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return path


def instants(n_samples: int, count: int) -> Sequence[int]:
    """``count`` evenly spaced sample indices in ``range(n_samples)``, ends included."""
    return sorted({round(v) for v in np.linspace(0, n_samples - 1, count)})


def _draw_obstacles(
    ax: Axes,
    points: FloatArray,
    segments: FloatArray,
    point_radii: FloatArray,
    seg_radii: FloatArray,
    *,
    alpha: float = 1.0,
) -> list:
    """Point obstacles as discs of their true radius (a small dot if zero), lines as bars."""
    from matplotlib.patches import Circle

    artists = []
    for p, r in zip(points, point_radii, strict=True):
        disc = Circle(p[:2], max(r, 0.04), color="tab:orange", alpha=alpha, zorder=3)
        ax.add_patch(disc)
        artists.append(disc)
    for (a, b), r in zip(segments, seg_radii, strict=True):
        (line,) = ax.plot(
            [a[0], b[0]],
            [a[1], b[1]],
            "-",
            color="0.25",
            alpha=alpha,
            lw=max(2.0, 2 * r * 72 / 2),
            solid_capstyle="round",
            zorder=3,
        )
        artists.append(line)
    return artists


def plot_run(result: RunResult, path: str | Path, *, snapshots: int = 8) -> Path:
    """The paper's figure style: the arm at several instants over the obstacles, tip path dotted."""
    fig, ax = plt.subplots(figsize=(7, 6))
    point_r, seg_r = result.point_radii, result.seg_radii
    idx = instants(len(result.t), snapshots)
    if np.isfinite(result.clearance).any():  # always show the closest approach
        idx = sorted({*idx, int(np.argmin(result.clearance))})
    cmap = plt.get_cmap("viridis")
    moving = result.obstacle_points.shape[1] and np.ptp(result.obstacle_points, axis=0).max() > 0
    for j, i in enumerate(idx):
        color = cmap(j / max(len(idx) - 1, 1))
        draw_arm(ax, result.points[i], color=color, alpha=0.9, label=f"t = {result.t[i]:.1f} s")
        if moving:
            for p in result.obstacle_points[i]:
                ax.plot(p[0], p[1], "o", color=color, ms=5, alpha=0.6)
                ax.annotate(f"{result.t[i]:.1f} s", p[:2], fontsize=6, color=color,
                            xytext=(3, 3), textcoords="offset points")  # fmt: skip
    if moving:
        for k in range(result.obstacle_points.shape[1]):
            path_k = result.obstacle_points[:, k]
            ax.plot(path_k[:, 0], path_k[:, 1], "--", color="tab:red", lw=0.8, alpha=0.6,
                    label="obstacle path" if k == 0 else None)  # fmt: skip
    _draw_obstacles(
        ax,
        result.obstacle_points[-1 if not moving else 0],
        result.obstacle_segments[0],
        point_r,
        seg_r,
        alpha=0.9,
    )
    ax.plot(result.target[:, 0], result.target[:, 1], ":", color="0.5", lw=1, label="target path")
    spec, m = result.scenario.controller, result.metrics
    solver = f" / {spec.solver}" if spec.law == "qp" else ""
    ax.set_title(
        f"{result.scenario.name}: {spec.law}{solver}\n"
        f"min clearance {m.min_clearance:.3f} m, max tracking error "
        f"{m.max_tracking_error:.2e} m",
        fontsize=9,
    )
    ax.set(xlabel="x (m)", ylabel="y (m)")
    lo, hi = _view(result)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    return save_figure(fig, path)


def _view(result: RunResult, margin: float = 0.7) -> tuple[FloatArray, FloatArray]:
    """Axis limits around the arm's sweep and the targets (far-away obstacles are clipped)."""
    pts = np.concatenate(
        [result.points.reshape(-1, result.points.shape[-1])[:, :2], result.target[:, :2]]
    )
    return pts.min(axis=0) - margin, pts.max(axis=0) + margin


def animate_run(result: RunResult, path: str | Path, *, frames: int = 60, fps: int = 12) -> Path:
    """A GIF of the run: the arm, the obstacles and the time at evenly spaced instants.

    The static part (axes, grid, target path) is drawn once and each frame only draws the
    arm, the obstacles and the title over a copy of it (matplotlib's blitting), which is what
    makes a frame cheap: the axes' text is most of a full redraw.
    """
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(5, 4.5))
    point_r, seg_r = result.point_radii, result.seg_radii
    lo, hi = _view(result)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set(xlabel="x (m)", ylabel="y (m)")
    ax.grid(alpha=0.3)
    ax.plot(result.target[:, 0], result.target[:, 1], ":", color="0.6", lw=1)
    (arm_line,) = ax.plot([], [], "o-", color="tab:blue", ms=2.5, lw=1.5, animated=True)
    title = ax.set_title(f"{result.scenario.name}  t = 0.00 s", animated=True)
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for i in instants(len(result.t), frames):
        canvas.restore_region(background)
        dynamic = _draw_obstacles(
            ax, result.obstacle_points[i], result.obstacle_segments[i], point_r, seg_r
        )
        arm_line.set_data(result.points[i][:, 0], result.points[i][:, 1])
        title.set_text(f"{result.scenario.name}  t = {result.t[i]:.2f} s")
        for artist in [*dynamic, arm_line, title]:
            ax.draw_artist(artist)
        canvas.blit(fig.bbox)
        frame = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba())
        # Fast octree quantisation: the figure has few colours, and Pillow's default
        # (median cut) would take most of the GIF's time.
        images.append(frame.convert("RGB").quantize(method=Image.Quantize.FASTOCTREE))
        for artist in dynamic:
            artist.remove()
    plt.close(fig)
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0
    )
    return path


def write_figures(result: RunResult, out: str | Path, *, gif: bool = True) -> list[Path]:
    """The run's figure (``<scenario>.png``) and, with ``gif``, its animation, under ``out``.

    A spatial run (3-D chain points) gets the 3-D figure and animation of
    :mod:`hrqp.plotting3d`, the solids drawn as surfaces.
    """
    out = Path(out)
    plot, animate = plot_run, animate_run
    if result.points.shape[2] == 3:
        from hrqp import plotting3d  # lazily: it imports this module

        plot, animate = plotting3d.plot_run_3d, plotting3d.animate_run_3d
    written = [plot(result, out / f"{result.scenario.name}.png")]
    if gif:
        written.append(animate(result, out / f"{result.scenario.name}.gif"))
    return written


def plot_tick_times(runs: Sequence[SolverRun], path: str | Path, title: str = "") -> Path:
    """Log-log plot of tick time (median, p99 dashed) against N, one line per solver."""
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    solvers = list(dict.fromkeys(r.solver for r in runs))
    for i, solver in enumerate(solvers):
        pts = sorted(
            (r.links, r.metrics.tick_us_median, r.metrics.tick_us_p99)
            for r in runs
            if r.solver == solver
            and r.metrics is not None
            and r.metrics.ticks > 0
            and math.isfinite(r.metrics.tick_us_median)
        )
        if not pts:
            continue
        n, med, p99 = (np.array(v, dtype=float) for v in zip(*pts, strict=True))
        color = f"C{i % 10}"
        ax.loglog(n, med, "o-", color=color, label=solver)
        ax.loglog(n, p99, ":", color=color, alpha=0.7)
    ax.set_xlabel("links N (count)")
    ax.set_ylabel("controller tick (µs): median, p99 dotted")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_repeatability(runs: Sequence[RepeatabilityRun], loops: int, path: str | Path) -> Path:
    """The demo's figure: each law's arm at the start and after ``loops`` closed tip loops."""
    fig, axes = plt.subplots(1, len(runs), figsize=(5.5 * len(runs), 5), sharey=True)
    for ax, run in zip(np.atleast_1d(axes), runs, strict=True):
        ax.plot(run.tip_path[:, 0], run.tip_path[:, 1], ":", color="0.6", lw=1, label="tip path")
        draw_arm(ax, run.start_points, color="tab:green", label="start")
        draw_arm(ax, run.end_points, color="tab:red", alpha=0.8, label=f"after {loops} loops")
        ax.set_title(f"{run.law}\nmax |q_end - q_start| = {run.drift:.2e} rad")
        ax.set(xlabel="x (m)", ylabel="y (m)", aspect="equal")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", fontsize=8)
    return save_figure(fig, path)
