"""Scenario tasks beyond the tip position: the laws' ``step`` contract over task levels.

A scenario's ``[task]`` names its main task (``pose`` or ``follow``; the tip position of the
classic scenarios stays with :mod:`hrqp.laws`) and ``[[task.levels]]`` the levels below it.
:class:`TaskController` wraps a hierarchical law (:class:`~hrqp.priorities.PriorityProjection`
or :class:`~hrqp.qp.hierarchy.HierarchicalQP`) behind the ``step(q, target, dt,
target_velocity)`` contract of :func:`hrqp.simulation.run_loop`: the reference's target sets
the main task, and the controller reports the run's task measures (orientation error, the
body's deviation from its path) to :class:`~hrqp.metrics.MetricsRecorder`. It sits with the
scenarios, on top of the core.

Pose targets come as vectors: ``[x, y, heading]`` (m, m, rad) for a planar arm, and
``[x, y, z, rx, ry, rz]`` for a spatial one, the position in metres and the orientation as the
world-frame rotation vector that turns the frame from its orientation at the start (rad): so
``[..., 0, 0, 0.3]`` is the start orientation turned 0.3 rad about the world's z.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from hrqp.arm import Arm
from hrqp.follow import FollowTheLeader
from hrqp.kinematics import ChainState
from hrqp.tasks import PoseTask, Task

FloatArray = NDArray[np.float64]

__all__ = ["TaskController"]


class TaskController:
    """A hierarchical law driven by a scenario's reference through its main task.

    Parameters
    ----------
    arm
        The arm.
    law
        ``PriorityProjection`` or ``HierarchicalQP`` over levels whose first holds ``main``.
    main
        The task the reference drives: a :class:`~hrqp.tasks.PoseTask` (its target set from
        the reference's pose vector) or a :class:`~hrqp.follow.FollowTheLeader` (its progress
        ``speed t``).
    speed
        The leader's speed along its path (m/s; follow-the-leader only).
    """

    def __init__(self, arm: Arm, law: Any, main: Task, *, speed: float = 0.0) -> None:
        self.arm, self.law, self.main, self.speed = arm, law, main, float(speed)
        self._start_rotation: FloatArray | None = None
        self._time = 0.0

    def _set_target(
        self, q: FloatArray, target: FloatArray, velocity: FloatArray | None, dt: float
    ) -> None:
        main = self.main
        main.feedforward = velocity
        if isinstance(main, FollowTheLeader):
            main.progress = min(self.speed * self._time, main.path.length)
            main.rate = self.speed if main.progress < main.path.length else 0.0
            self._time += dt
            return
        if not isinstance(main, PoseTask) or main.planar:
            main.target = target
            return
        if self._start_rotation is None:
            state = self.arm.kinematics(q)
            self._start_rotation = self.arm.frame_pose(main.frame, state).rotation
        main.target = pin.SE3(pin.exp3(target[3:]) @ self._start_rotation, target[:3])

    def step(
        self, q: ArrayLike, target: ArrayLike, dt: float, target_velocity: ArrayLike | None = None
    ) -> FloatArray:
        """One tick: the main task's target (and feed-forward) from the reference, the law."""
        q = np.asarray(q, dtype=float)
        rate = None if target_velocity is None else np.asarray(target_velocity, dtype=float)
        self._set_target(q, np.asarray(target, dtype=float), rate, dt)
        return self.law.step(q, dt)

    def orientation_error(self, state: ChainState) -> float | None:
        """The main pose task's orientation error at ``state`` (rad); ``None`` for others."""
        if not isinstance(self.main, PoseTask):
            return None
        error = self.main.compute_error(state)
        return float(abs(error[2])) if self.main.planar else float(np.linalg.norm(error[3:]))

    def path_deviation(self, state: ChainState) -> float | None:
        """The body's largest deviation from the leader's path at ``state`` (m); ``None`` else."""
        if not isinstance(self.main, FollowTheLeader):
            return None
        return self.main.deviation(state)
