"""The elastic-chain demo: repeatability of gradient projection against the pseudo-inverse.

A 20-link planar arm traces a closed end-effector loop ten times. The pseudo-inverse (eq. 8) comes
back in another configuration; the elastic chain (eq. 11) comes back to where it started.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from hrqp.arm import Arm
from hrqp.laws import GradientProjection, PseudoInverse
from hrqp.potentials import StiffnessPotential
from hrqp.simulation import rollout

FloatArray = NDArray[np.float64]

__all__ = ["RepeatabilityRun", "repeatability", "run_demo"]


class RepeatabilityRun(NamedTuple):
    """One law's loops: where it started, the tip's path and where it came back to."""

    law: str
    tip_path: FloatArray
    """``(T, 2)`` tip positions over the loops (m)."""
    start_points: FloatArray
    """``(n + 1, 2)`` chain points at the start (m)."""
    end_points: FloatArray
    """``(n + 1, 2)`` chain points after the loops and a settle at the start point (m)."""
    drift: float
    """``max |q_end - q_start|`` (rad)."""


def repeatability(loops: int = 10, n_links: int = 20) -> list[RepeatabilityRun]:
    """The pseudo-inverse and the elastic chain, each round a closed tip loop ``loops`` times."""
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
    out = []
    for name, law in laws.items():
        run = rollout(law, q0, loop, dt, steps)
        q_end = rollout(law, run.q[-1], lambda t: (start, None), dt, 1000).q[-1]
        drift = float(np.abs(q_end - q0).max())
        out.append(RepeatabilityRun(name, run.tip, arm.points(q0), arm.points(q_end), drift))
    return out


def run_demo(out: str | Path, loops: int = 10, n_links: int = 20) -> dict[str, float]:
    """Run the repeatability demo and write ``repeatability.png`` and ``metrics.json``.

    Returns
    -------
    dict
        ``max |q_end - q_start|`` (rad) per law after ``loops`` loops.
    """
    from hrqp.plotting import plot_repeatability

    out = Path(out)
    runs = repeatability(loops, n_links)
    plot_repeatability(runs, loops, out / "repeatability.png")
    metrics = {r.law: r.drift for r in runs}
    (out / "metrics.json").write_text(json.dumps({"repeatability_rad": metrics}, indent=2) + "\n")
    return metrics
