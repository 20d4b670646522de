"""The elastic-chain demo: repeatability of gradient projection against the pseudo-inverse.

A 20-link planar arm traces a closed end-effector loop ten times. The pseudo-inverse (eq. 8) comes
back in another configuration; the elastic chain (eq. 11) comes back to where it started.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from hrqp.arm import Arm
from hrqp.laws import GradientProjection, PseudoInverse
from hrqp.plotting import draw_arm, save_figure
from hrqp.potentials import StiffnessPotential
from hrqp.simulation import rollout

__all__ = ["run_demo"]


def run_demo(out: str | Path, loops: int = 10, n_links: int = 20) -> dict[str, float]:
    """Run the repeatability demo and write ``repeatability.png`` and ``metrics.json``.

    Returns
    -------
    dict
        ``max |q_end - q_start|`` (rad) per law after ``loops`` loops.
    """
    out = Path(out)
    arm = Arm.planar(n_links, 0.5)
    q0 = np.full(n_links, 1.2 / n_links)
    start = arm.tip_position(q0)
    radius, omega, dt = 1.0, 2 * np.pi / 2.0, 0.005

    def loop(t: float) -> tuple[np.ndarray, np.ndarray]:
        pos = start + radius * np.array([np.cos(omega * t) - 1, np.sin(omega * t)])
        vel = radius * omega * np.array([-np.sin(omega * t), np.cos(omega * t)])
        return pos, vel

    laws = {
        "pseudo-inverse (eq. 8)": PseudoInverse(arm, task_gain=20.0),
        "elastic chain (eq. 11)": GradientProjection(
            arm, StiffnessPotential(1.0, q0), null_gain=5.0, task_gain=20.0
        ),
    }
    steps = round(loops * 2.0 / dt)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5), sharey=True)
    metrics: dict[str, float] = {}
    for ax, (name, law) in zip(axes, laws.items(), strict=True):
        run = rollout(law, q0, loop, dt, steps)
        settle = rollout(law, run.q[-1], lambda t: (start, None), dt, 1000)
        q_end = settle.q[-1]
        metrics[name] = float(np.abs(q_end - q0).max())
        ax.plot(run.tip[:, 0], run.tip[:, 1], ":", color="0.6", lw=1, label="tip path")
        draw_arm(ax, arm.points(q0), color="tab:green", label="start")
        draw_arm(ax, arm.points(q_end), color="tab:red", alpha=0.8, label=f"after {loops} loops")
        ax.set_title(f"{name}\nmax |q_end - q_start| = {metrics[name]:.2e} rad")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", fontsize=8)
    save_figure(fig, out / "repeatability.png")
    (out / "metrics.json").write_text(json.dumps({"repeatability_rad": metrics}, indent=2) + "\n")
    return metrics
