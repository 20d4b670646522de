"""3-D figures and animations of a run of a spatial arm, the solids drawn as the solids they are.

The spatial counterpart of :mod:`hrqp.plotting` (whose :func:`~hrqp.plotting.write_figures`
calls it when a run's chain points are 3-D), on matplotlib's mplot3d: the solid obstacles
(:mod:`hrqp.solids`) as translucent shaded triangle meshes, the point obstacles as spheres of
their true radius, the segment obstacles as thick lines, the arm at several instants coloured
by time. Sits on top of the core: nothing in the control path imports this module.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import numpy as np
from mpl_toolkits.mplot3d import Axes3D
from mpl_toolkits.mplot3d.art3d import Line3D, Poly3DCollection
from numpy.typing import NDArray

from hrqp.plotting import instants, save_figure
from hrqp.solids import Solid, Sphere

if TYPE_CHECKING:
    from matplotlib.backend_bases import FigureCanvasBase
    from matplotlib.figure import Figure
    from PIL import Image

    from hrqp.runner import RunResult

FloatArray = NDArray[np.float64]

__all__ = [
    "VIEWS",
    "animate_run_3d",
    "draw_arm_3d",
    "draw_solids",
    "figure_run_3d",
    "plot_run_3d",
    "snapshot_instants",
]

VIEWS: tuple[tuple[str, float, float, str, str], ...] = (
    ("perspective", 25.0, -60.0, "persp", ""),
    ("top (x-y)", 90.0, -90.0, "ortho", "z"),
    ("side (x-z)", 0.0, -90.0, "ortho", "y"),
)
"""The figure's views: title, elevation (deg), azimuth (deg), projection and the axis that
points at the viewer (its ticks are hidden)."""

SOLID_COLOR = np.array([0.82, 0.71, 0.55])
"""The solids' base colour (tan), shaded per face."""

LIGHT = np.array([-0.35, -0.45, 0.82]) / np.linalg.norm([-0.35, -0.45, 0.82])
"""Direction towards the light that shades the faces."""

ARM_ZORDER = 10
"""The arm and its paths are drawn over the (translucent) solids."""


def snapshot_instants(result: RunResult, count: int) -> list[int]:
    """``count`` evenly spaced sample indices, and the instant of minimum clearance.

    Parameters
    ----------
    result
        The run.
    count
        How many evenly spaced instants (ends included).

    Returns
    -------
    list of int
        Sorted sample indices; the closest approach is among them when the clearance has a
        finite value.
    """
    idx = set(instants(len(result.t), count))
    clearance = np.asarray(result.clearance, dtype=float)
    if np.isfinite(clearance).any():
        idx.add(int(np.nanargmin(np.where(np.isfinite(clearance), clearance, np.nan))))
    return sorted(idx)


def _min_clearance(result: RunResult) -> tuple[int | None, float]:
    """The index and value of the smallest finite clearance (``None, inf`` if none)."""
    clearance = np.asarray(result.clearance, dtype=float)
    finite = np.isfinite(clearance)
    if not finite.any():
        return None, float("inf")
    i = int(np.nanargmin(np.where(finite, clearance, np.nan)))
    return i, float(clearance[i])


def _face_colors(triangles: FloatArray, alpha: float) -> FloatArray:
    """Lambert shading of each triangle (either side lit: open meshes have no outside)."""
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    size = np.linalg.norm(normals, axis=1)
    lit = np.abs(normals @ LIGHT) / np.maximum(size, 1e-300)
    colors = np.empty((len(triangles), 4))
    colors[:, :3] = SOLID_COLOR * (0.5 + 0.5 * lit)[:, None]
    colors[:, 3] = alpha
    return colors


def draw_solids(
    ax: Axes3D, solids: Sequence[Solid], *, alpha: float = 0.35
) -> list[Poly3DCollection]:
    """Draw each solid's surface mesh as one translucent, shaded :class:`Poly3DCollection`.

    Parameters
    ----------
    ax
        A 3-D axes.
    solids
        The solids (:mod:`hrqp.solids`); their :meth:`~hrqp.solids.Solid.surface` is drawn.
    alpha
        Opacity of the faces.

    Returns
    -------
    list of Poly3DCollection
        One per solid, in order, each with as many polygons as the surface has triangles and
        ``gid`` ``"solid-<k>"``.
    """
    drawn = []
    for k, solid in enumerate(solids):
        mesh = solid.surface()
        triangles = np.asarray(mesh.vertices, dtype=float)[np.asarray(mesh.faces)]
        collection = Poly3DCollection(
            triangles,
            facecolors=_face_colors(triangles, alpha),
            edgecolors=(0.35, 0.3, 0.25, min(1.0, alpha * 0.6)),
            linewidths=0.2,
        )
        collection.set_gid(f"solid-{k}")
        ax.add_collection3d(collection)
        drawn.append(collection)
    return drawn


def draw_arm_3d(
    ax: Axes3D,
    points: FloatArray,
    *,
    color: object = "tab:blue",
    alpha: float = 1.0,
    label: str | None = None,
    gid: str | None = None,
) -> list[Line3D]:
    """Draw one spatial arm configuration: links as lines, joints as dots, the tip as a cross.

    Returns the links' line (first, with ``label`` and ``gid``) and the tip's marker.
    """
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    style = {"color": color, "alpha": alpha, "zorder": ARM_ZORDER}
    (links,) = ax.plot(x, y, z, "o-", lw=1.5, ms=2.0, label=label, **style)
    (tip,) = ax.plot(x[-1:], y[-1:], z[-1:], "x", ms=6, **style)
    links.set_gid(gid)
    return [links, tip]


def _draw_obstacles_3d(ax: Axes3D, result: RunResult, i: int) -> None:
    """Point obstacles (at sample ``i``) as spheres of their radius, segments as thick bars."""
    for p, r in zip(result.obstacle_points[i], result.point_radii, strict=True):
        if r > 0:
            mesh = Sphere(p, float(r)).surface()
            ax.add_collection3d(
                Poly3DCollection(
                    mesh.vertices[mesh.faces], facecolors=(1.0, 0.5, 0.05, 0.5), linewidths=0
                )
            )
        else:
            ax.plot(*p[:, None], "o", color="tab:orange", ms=5, zorder=ARM_ZORDER)
    for (a, b), r in zip(result.obstacle_segments[i], result.seg_radii, strict=True):
        ax.plot(*np.stack([a, b], axis=1), "-", color="0.25", lw=max(2.0, r * 72),
                solid_capstyle="round", zorder=ARM_ZORDER - 1)  # fmt: skip


def _bounds(result: RunResult, margin: float = 0.15) -> tuple[FloatArray, FloatArray]:
    """Axis limits around the arm's sweep, the targets, the obstacles and the solids.

    Whatever lies farther than the sweep's largest span beyond it (a wide floor) is clipped.
    """
    sweep = np.concatenate([result.points.reshape(-1, 3), result.target, result.tip])
    lo, hi = sweep.min(axis=0), sweep.max(axis=0)
    span = max(float((hi - lo).max()), 0.1)
    scene = [result.obstacle_points.reshape(-1, 3), result.obstacle_segments.reshape(-1, 3)]
    scene += [np.asarray(s.surface().vertices) for s in result.solids]
    everything = np.concatenate([sweep, *scene])
    low = np.maximum(everything.min(axis=0), lo - span)
    high = np.minimum(everything.max(axis=0), hi + span)
    pad = margin * max(float((high - low).max()), 0.1)
    return low - pad, high + pad


def _set_view(
    ax: Axes3D,
    lo: FloatArray,
    hi: FloatArray,
    elev: float,
    azim: float,
    proj: str,
    hidden: str = "",
) -> None:
    """Limits, equal aspect on the three axes, camera and labels (none on ``hidden``)."""
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(hi - lo))
    ax.view_init(elev=elev, azim=azim)
    ax.set_proj_type(proj)
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
    ax.tick_params(labelsize=6)
    for name, axis in zip("xyz", (ax.xaxis, ax.yaxis, ax.zaxis), strict=True):
        axis.label.set_size(7)
        if name == hidden:
            axis.set_ticks([])
            axis.label.set_text("")


def _title(result: RunResult) -> str:
    """Scenario name, law and solver when known, and the minimum clearance."""
    spec = getattr(result.scenario, "controller", None)
    law = ""
    if spec is not None:
        law = f": {spec.law}" + (f" / {spec.solver}" if spec.law == "qp" else "")
    _, value = _min_clearance(result)
    clearance = f"{value:.3f} m" if np.isfinite(value) else "none (no obstacles)"
    return f"{result.scenario.name}{law}, min clearance {clearance}"


def _draw_scene(ax: Axes3D, result: RunResult, idx: Sequence[int], key: int) -> None:
    """One view's content: solids, obstacles at ``key``, the arms at ``idx``, the paths."""
    draw_solids(ax, result.solids)
    _draw_obstacles_3d(ax, result, key)
    if result.obstacle_points.shape[1] and np.ptp(result.obstacle_points, axis=0).max() > 0:
        for k in range(result.obstacle_points.shape[1]):
            ax.plot(*result.obstacle_points[:, k].T, "--", color="tab:red", lw=0.8, alpha=0.6,
                    label="obstacle path" if k == 0 else None)  # fmt: skip
    cmap = plt.get_cmap("viridis")
    closest, _ = _min_clearance(result)
    for j, i in enumerate(idx):
        label = f"t = {result.t[i]:.1f} s" + (" (closest)" if i == closest else "")
        draw_arm_3d(ax, result.points[i], color=cmap(j / max(len(idx) - 1, 1)), alpha=0.9,
                    label=label, gid=f"arm-{i}")  # fmt: skip
    ax.plot(*result.tip.T, ":", color="tab:blue", lw=1, label="tip path", zorder=ARM_ZORDER)
    ax.plot(*result.target.T, "--", color="0.45", lw=1, label="target path", zorder=ARM_ZORDER)


def figure_run_3d(result: RunResult, *, snapshots: int = 6) -> Figure:
    """The run's 3-D figure, not saved: perspective, top and side views of the same scene.

    Parameters
    ----------
    result
        A run of a spatial arm (``result.points`` of shape ``(T, n + 1, 3)``).
    snapshots
        How many evenly spaced instants to draw the arm at; the instant of minimum clearance
        is added (:func:`snapshot_instants`). Each arm's line has ``gid`` ``"arm-<i>"``.

    Returns
    -------
    Figure
        One 3-D axes per entry of :data:`VIEWS`, the solids in each.
    """
    idx = snapshot_instants(result, snapshots)
    closest, _ = _min_clearance(result)
    key = closest if closest is not None else len(result.t) - 1
    lo, hi = _bounds(result)
    fig = plt.figure(figsize=(5.2 * len(VIEWS), 5.4))
    for v, (name, *camera) in enumerate(VIEWS):
        ax = fig.add_subplot(1, len(VIEWS), v + 1, projection="3d")
        _draw_scene(ax, result, idx, key)
        _set_view(ax, lo, hi, *camera)
        ax.set_title(name, fontsize=9)
    handles, labels = fig.axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="center right", bbox_to_anchor=(1.0, 0.5))
    fig.suptitle(_title(result), fontsize=10)
    fig.subplots_adjust(left=0.0, right=0.9, wspace=0.05)
    return fig


def plot_run_3d(result: RunResult, path: str | Path, *, snapshots: int = 6) -> Path:
    """Save the run's 3-D figure (:func:`figure_run_3d`) to ``path``; returns the path."""
    return save_figure(figure_run_3d(result, snapshots=snapshots), path)


def _frame_image(canvas: FigureCanvasBase) -> Image.Image:
    """The canvas as a palette image (fast octree quantisation, as the planar GIF)."""
    from PIL import Image

    frame = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba())
    return frame.convert("RGB").quantize(method=Image.Quantize.FASTOCTREE)


def _frame_title(result: RunResult, i: int) -> str:
    c = float(result.clearance[i])
    clearance = f"{c:.3f} m" if np.isfinite(c) else "-"
    return f"{result.scenario.name}  t = {result.t[i]:.2f} s  clearance {clearance}"


def _animation_scene(result: RunResult, *, animated: bool) -> tuple[Axes3D, tuple]:
    """The GIF's axes with its static scene, and its (empty) arm line, tip marker and title.

    The scene: the solids, the obstacles at the closest approach and the target path, in the
    first of :data:`VIEWS`. ``animated`` leaves the arm, tip and title out of full redraws.
    """
    fig = plt.figure(figsize=(5.5, 5.0))
    ax = fig.add_subplot(projection="3d")
    closest, _ = _min_clearance(result)
    draw_solids(ax, result.solids)
    _draw_obstacles_3d(ax, result, closest if closest is not None else 0)
    ax.plot(*result.target.T, ":", color="0.5", lw=1, zorder=ARM_ZORDER)
    _, elev, azim, proj, _ = VIEWS[0]
    _set_view(ax, *_bounds(result), elev, azim, proj)
    (arm,) = ax.plot([], [], [], "o-", color="tab:blue", ms=2, lw=1.6, zorder=ARM_ZORDER + 1)
    (tip,) = ax.plot([], [], [], "x", color="tab:red", ms=7, zorder=ARM_ZORDER + 1)
    title = ax.set_title("", fontsize=9)
    for artist in (arm, tip, title):
        artist.set_animated(animated)
    return ax, (arm, tip, title)


def animate_run_3d(
    result: RunResult, path: str | Path, *, frames: int = 60, fps: int = 12, turn: float = 0.0
) -> Path:
    """A GIF of the arm moving among the solids, one perspective view.

    The scene (solids, obstacles at the closest approach, target path) is drawn once. With a
    fixed camera (``turn = 0``) each frame only draws the arm, its tip and the title over a
    copy of it (matplotlib's blitting); with ``turn`` the camera turns by that many degrees
    of azimuth over the run and each frame is a full redraw (slower: the solids are
    re-projected).

    Parameters
    ----------
    result
        A run of a spatial arm.
    path
        Where to write the GIF.
    frames
        How many evenly spaced instants (fewer if the run has fewer samples).
    fps
        Frames per second.
    turn
        The camera's total turn (deg) over the animation.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blit = turn == 0.0
    ax, dynamic = _animation_scene(result, animated=blit)
    arm, tip, title = dynamic
    _, elev, azim, _, _ = VIEWS[0]
    fig, canvas = ax.get_figure(), ax.get_figure().canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox) if blit else None
    samples = instants(len(result.t), frames)
    images = []
    for j, i in enumerate(samples):
        p = result.points[i]
        arm.set_data_3d(p[:, 0], p[:, 1], p[:, 2])
        tip.set_data_3d(p[-1:, 0], p[-1:, 1], p[-1:, 2])
        title.set_text(_frame_title(result, i))
        if blit:
            canvas.restore_region(background)
            for artist in dynamic:
                ax.draw_artist(artist)
            canvas.blit(fig.bbox)
        else:
            ax.view_init(elev=elev, azim=azim + turn * j / max(len(samples) - 1, 1))
            canvas.draw()
        images.append(_frame_image(canvas))
    plt.close(fig)
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0
    )
    return path
