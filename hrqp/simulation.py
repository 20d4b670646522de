"""The closed loop: a law (or controller) integrated over an end-effector reference.

:func:`run_loop` is the one loop of hrqp (t -> reference -> step -> integrate); what a caller
wants from a run (time series, metrics, a figure's data, a stopping rule) it gets through
:class:`Recorder` objects and ``until``. :func:`rollout` is the loop with its time series kept.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp._validation import as_vector, positive
from hrqp.arm import Arm
from hrqp.errors import ParameterError
from hrqp.kinematics import ChainState

FloatArray = NDArray[np.float64]

__all__ = [
    "Controller",
    "Recorder",
    "Reference",
    "Rollout",
    "RunEnd",
    "Sample",
    "Trajectory",
    "rollout",
    "run_loop",
]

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


class Sample:
    """What a recorder sees at sample ``index`` of a run (time ``t = index dt``).

    Attributes
    ----------
    index, t
        Sample number and time (s).
    q
        Configuration at ``t``.
    target
        The reference's target at ``t`` (m).
    qdot
        The command computed at ``t`` (rad/s); ``None`` at the run's last sample.
    tick_seconds
        Wall time of the controller's ``step`` that computed ``qdot`` (s; NaN at the last sample).
    status
        The controller's ``status`` after that step (``None`` if it has none).
    """

    __slots__ = ("_arm", "_state", "index", "q", "qdot", "status", "t", "target", "tick_seconds")

    def __init__(self, arm: Arm, index: int, t: float, q: FloatArray, target: FloatArray) -> None:
        self._arm, self._state = arm, None
        self.index, self.t, self.q, self.target = index, t, q, target
        self.qdot: FloatArray | None = None
        self.tick_seconds = math.nan
        self.status: Any = None

    @property
    def state(self) -> ChainState:
        """The chain state at ``q`` (computed on first use, shared by every recorder)."""
        if self._state is None:
            self._state = self._arm.kinematics(self.q)
        return self._state


class Recorder(Protocol):
    """Watches a run: called once per sample, after the sample's command is computed."""

    def record(self, sample: Sample) -> None:
        """Take what is needed from ``sample`` (its arrays are not copied for you)."""
        ...


class RunEnd(NamedTuple):
    """How a run ended."""

    q: FloatArray
    """The configuration at the last sample."""
    ticks: int
    """Controller ticks that ran."""
    stopped: bool
    """Whether ``until`` ended the run before its ``steps`` ticks."""


def run_loop(
    controller: Controller,
    q0: ArrayLike,
    reference: Reference,
    dt: float,
    steps: int,
    *,
    recorders: Sequence[Recorder] = (),
    before_tick: Callable[[float], None] | None = None,
    until: Callable[[Sample], bool] | None = None,
) -> RunEnd:
    """The closed loop: ``q <- q (+) dt qdot`` for ``steps`` ticks (explicit Euler on the manifold).

    At each sample ``i`` (``t = i dt``, ``i = 0 .. steps``): ``before_tick(t)`` (the world moves:
    obstacles, for instance), the reference at ``t``, the controller's step (not at the last
    sample), each recorder, then ``until``; the command is applied last.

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
    recorders
        Called with every sample (:class:`Recorder`).
    before_tick
        Called with ``t`` before each sample.
    until
        Called with each sample after the recorders; ``True`` ends the run there (the sample's
        command is not applied).
    """
    arm = controller.arm
    dt = positive(dt, "dt")
    if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or steps < 0:
        raise ParameterError(f"steps must be an integer >= 0, got {steps!r}")
    q = as_vector(q0, arm.nq, "q0").copy()
    for i in range(steps + 1):
        t = i * dt
        if before_tick is not None:
            before_tick(t)
        target, velocity = reference(t)
        sample = Sample(arm, i, t, q, np.asarray(target, dtype=float))
        if i < steps:
            start = time.perf_counter()
            sample.qdot = controller.step(q, target, dt, velocity)
            sample.tick_seconds = time.perf_counter() - start
            sample.status = getattr(controller, "status", None)
        for recorder in recorders:
            recorder.record(sample)
        if i == steps:
            return RunEnd(q, i, False)
        if until is not None and until(sample):
            return RunEnd(q, i + 1, True)
        q = arm.integrate(q, dt * sample.qdot)
    return RunEnd(q, steps, False)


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


class Trajectory:
    """The recorder behind :class:`Rollout`: times, configurations, commands, tip and target."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.q: list[FloatArray] = []
        self.qdot: list[FloatArray] = []
        self.tip: list[FloatArray] = []
        self.target: list[FloatArray] = []
        self.tick_seconds: list[float] = []

    def record(self, sample: Sample) -> None:
        """Keep the sample's time series."""
        self.t.append(sample.t)
        self.q.append(sample.q)
        self.tip.append(sample.state.tip_position.copy())
        self.target.append(sample.target.copy())
        if sample.qdot is not None:
            self.qdot.append(sample.qdot)
            self.tick_seconds.append(sample.tick_seconds)

    def rollout(self, nv: int) -> Rollout:
        """The recorded series as arrays."""
        qdot = np.array(self.qdot) if self.qdot else np.empty((0, nv))
        return Rollout(
            np.array(self.t),
            np.array(self.q),
            qdot,
            np.array(self.tip),
            np.array(self.target),
            np.array(self.tick_seconds),
        )


def rollout(
    controller: Controller,
    q0: ArrayLike,
    reference: Reference,
    dt: float,
    steps: int,
    *,
    recorders: Sequence[Recorder] = (),
    before_tick: Callable[[float], None] | None = None,
    until: Callable[[Sample], bool] | None = None,
) -> Rollout:
    """:func:`run_loop` with its time series recorded (:class:`Rollout`); same parameters."""
    trajectory = Trajectory()
    run_loop(
        controller,
        q0,
        reference,
        dt,
        steps,
        recorders=[trajectory, *recorders],
        before_tick=before_tick,
        until=until,
    )
    return trajectory.rollout(controller.arm.nv)
