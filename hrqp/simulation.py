"""Closed-loop rollouts: a law (or controller) integrated over an end-effector reference."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp._validation import as_vector, positive
from hrqp.arm import Arm

FloatArray = NDArray[np.float64]

__all__ = ["Controller", "Reference", "Rollout", "rollout"]

Reference = Callable[[float], tuple[ArrayLike, ArrayLike | None]]
"""``t -> (target, target_velocity)``: the end-effector reference at time ``t`` (s)."""


class Controller(Protocol):
    """Anything with the laws' ``step`` contract."""

    arm: Arm

    def step(
        self, q: ArrayLike, target: ArrayLike, dt: float, target_velocity: ArrayLike | None = None
    ) -> FloatArray:
        """Joint velocity command for one tick."""
        ...


@dataclass(frozen=True)
class Rollout:
    """A recorded run.

    Attributes
    ----------
    t
        ``(T,)`` times (s).
    q
        ``(T, nq)`` configurations.
    qdot
        ``(T - 1, nv)`` commands (rad/s).
    tip, target
        ``(T, task_dim)`` tip positions and targets (m).
    tick_seconds
        ``(T - 1,)`` wall time of each controller step (s).
    """

    t: FloatArray
    q: FloatArray
    qdot: FloatArray
    tip: FloatArray
    target: FloatArray
    tick_seconds: FloatArray


def rollout(
    controller: Controller,
    q0: ArrayLike,
    reference: Reference,
    dt: float,
    steps: int,
    *,
    before_tick: Callable[[float], None] | None = None,
    after_tick: Callable[[float, FloatArray, FloatArray], None] | None = None,
) -> Rollout:
    """Integrate ``q <- q (+) dt * qdot`` for ``steps`` ticks (explicit Euler on the manifold).

    Parameters
    ----------
    controller
        A law or controller.
    q0
        Initial configuration.
    reference
        End-effector reference ``t -> (target, target_velocity)``.
    dt
        Tick length (s).
    steps
        Number of ticks.
    before_tick
        Called with ``t`` before each tick (to move obstacles, for instance).
    after_tick
        Called with ``t``, the command and the configuration it led to, after each tick (to
        record what the controller reported, for instance).
    """
    arm = controller.arm
    dt = positive(dt, "dt")
    q = as_vector(q0, arm.nq, "q0").copy()
    qs = np.empty((steps + 1, arm.nq))
    qdots = np.empty((steps, arm.nv))
    tips = np.empty((steps + 1, arm.task_dim))
    targets = np.empty((steps + 1, arm.task_dim))
    ticks = np.empty(steps)
    for i in range(steps + 1):
        t = i * dt
        target, velocity = reference(t)
        qs[i], tips[i], targets[i] = q, arm.tip_position(q), target
        if i == steps:
            break
        if before_tick is not None:
            before_tick(t)
        start = time.perf_counter()
        qdot = controller.step(q, target, dt, velocity)
        ticks[i] = time.perf_counter() - start
        qdots[i] = qdot
        q = arm.integrate(q, dt * qdot)
        if after_tick is not None:
            after_tick(t, qdot, q)
    return Rollout(np.arange(steps + 1) * dt, qs, qdots, tips, targets, ticks)
