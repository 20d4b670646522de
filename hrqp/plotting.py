"""Figures in the paper's style: the arm drawn at several instants, obstacles to scale.

Sits on top of the core: nothing in the control path imports this module.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: figures are files
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = ["draw_arm", "save_figure"]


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
