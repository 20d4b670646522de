"""Tasks on any frame of the chain: the error and Jacobian contract, position and pose.

Every task keeps one contract (pink's ``compute_error`` / ``compute_jacobian``): at the tick's
:class:`~hrqp.kinematics.ChainState`, :meth:`Task.compute_error` gives ``e``, the displacement
from the frame's current value to its target in the task's coordinates (so a law that makes
``J qdot = gain e`` drives the error to zero at the rate ``gain``), and
:meth:`Task.compute_jacobian` gives ``J = d(current)/dq`` with the same rows. Both are O(joint)
(:meth:`hrqp.arm.Arm.frame_pose`). :attr:`Task.weights` are the rows' weights within a level.

Conventions:

- **Position** (:class:`PositionTask`): ``e = x* - x``, in task coordinates (the plane's for a
  planar arm, the world's otherwise), metres.
- **Pose in space** (:class:`PoseTask`, SE(3)): ``e = [x* - x; log3(R* R^T)]``: the position
  error and the *world-frame* rotation vector that takes the frame's rotation ``R`` to its
  target ``R*`` (so ``omega = gain log3(R* R^T)`` turns the frame towards ``R*`` about a
  fixed world axis). The Jacobian is the world-aligned one (linear velocity of the origin,
  angular velocity, world axes: Pinocchio's ``LOCAL_WORLD_ALIGNED``).
- **Pose in the plane** (SE(2)): ``e = [x* - x; wrap(phi* - phi)]``, ``phi`` the heading of
  the frame's in-plane axis from the plane's first basis vector, wrapped to (-pi, pi].
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from hrqp._validation import as_vector, positive
from hrqp.arm import Arm
from hrqp.errors import ParameterError, ShapeError
from hrqp.frames import ChainFrame, FramePose
from hrqp.kinematics import ChainState

FloatArray = NDArray[np.float64]

__all__ = ["PoseTask", "PositionTask", "Task", "pose_target", "stack_level", "stack_levels"]


class Task(ABC):
    """A task on the chain: a target, its error and Jacobian at a state, its rows' weights.

    Attributes
    ----------
    dim
        Rows of the error and the Jacobian.
    gain
        ``1/s``: the rate at which a law drives the error to zero (``xdot = gain e``).
    feedforward
        ``(dim,)`` the target's own velocity, added to the task velocity (``None``: none).
    row_scale
        ``sqrt(weights)``, or ``None`` where every weight is 1 (the rows go unscaled).
    """

    dim: int
    gain: float
    feedforward: FloatArray | None = None
    row_scale: FloatArray | None = None

    def _set_weights(self, weights: FloatArray) -> None:
        """Fix the rows' weights (read-only from then on) and their square roots."""
        weights.setflags(write=False)
        self._weights = weights
        self.row_scale = None if np.all(weights == 1.0) else np.sqrt(weights)

    def __init__(self, arm: Arm, frame: str | int | ChainFrame, gain: float) -> None:
        self.arm = arm
        self.frame = frame if isinstance(frame, ChainFrame) else arm.frame(frame)
        self.gain = positive(gain, "gain")

    @property
    @abstractmethod
    def weights(self) -> FloatArray:
        """``(dim,)`` weights of the rows (a level's least squares weighs row ``i`` by them)."""

    @abstractmethod
    def compute_error(self, state: ChainState) -> FloatArray:
        """``(dim,)`` displacement from the frame's current value to its target."""

    @abstractmethod
    def compute_jacobian(self, state: ChainState) -> FloatArray:
        """``(dim, nv)`` Jacobian of the frame's current value (rows as the error's)."""

    def velocity(self, state: ChainState) -> FloatArray:
        """The task velocity a law asks for: ``gain * e`` plus the feed-forward."""
        command = self.gain * self.compute_error(state)
        return command if self.feedforward is None else command + self.feedforward

    def _pose(self, state: ChainState) -> FramePose:
        # One evaluation per state serves the error and the Jacobian of the same tick.
        key = ("frame_pose", id(self.frame))
        pose = state.memo.get(key)
        if pose is None:
            pose = state.memo[key] = self.arm.frame_pose(self.frame, state)
        return pose  # type: ignore[return-value]


class PositionTask(Task):
    """The position of a frame's origin (a chain point, a URDF frame, a point on a link).

    Parameters
    ----------
    arm
        The arm.
    frame
        What :meth:`hrqp.arm.Arm.frame` takes (a name, a chain point index) or a frame.
    target
        ``(task_dim,)`` target position (m); :attr:`target` may be reassigned every tick.
    gain
        ``1/s`` (default 1).
    weight
        The rows' weight within a level (default 1).
    """

    def __init__(
        self,
        arm: Arm,
        frame: str | int | ChainFrame = "tip",
        target: ArrayLike | None = None,
        *,
        gain: float = 1.0,
        weight: float = 1.0,
    ) -> None:
        super().__init__(arm, frame, gain)
        self.dim = arm.task_dim
        self._set_weights(np.full(self.dim, positive(weight, "weight")))
        self._basis = arm.task_basis
        self._origin = arm.task_origin
        self.target = np.zeros(self.dim) if target is None else target

    @property
    def target(self) -> FloatArray:
        """``(task_dim,)`` target position (m), checked finite when assigned."""
        return self._target

    @target.setter
    def target(self, value: ArrayLike) -> None:
        self._target = as_vector(value, self.dim, "target")

    @property
    def weights(self) -> FloatArray:
        """``(dim,)`` the rows' weights."""
        return self._weights

    def position(self, state: ChainState) -> FloatArray:
        """``(task_dim,)`` the frame's origin in task coordinates (m)."""
        return (self._pose(state).position - self._origin) @ self._basis

    def compute_error(self, state: ChainState) -> FloatArray:
        """``x* - x`` (m)."""
        return self.target - self.position(state)

    def compute_jacobian(self, state: ChainState) -> FloatArray:
        """``(task_dim, nv)``: the origin's velocity in task coordinates per joint rate."""
        linear = self._pose(state).jacobian[:3]
        return self._basis.T @ linear if self.dim == 2 else linear  # world axes in space


def pose_target(target: Any) -> tuple[FloatArray, FloatArray]:
    """``(rotation (3, 3), position (3,))`` of a pose target.

    Accepted: a ``pin.SE3``, a 4x4 homogeneous matrix, or ``(position, quaternion)`` with the
    quaternion as ``(x, y, z, w)`` (Pinocchio's ``coeffs()`` and scipy's order), normalised.
    """
    if isinstance(target, pin.SE3):
        return np.array(target.rotation), np.array(target.translation)
    if isinstance(target, tuple | list) and len(target) == 2:
        position = as_vector(target[0], 3, "target position")
        quat = as_vector(target[1], 4, "target quaternion")
        norm = float(np.linalg.norm(quat))
        if norm < 1e-9:
            raise ParameterError("target quaternion has zero norm")
        x, y, z, w = quat / norm
        return np.array(pin.Quaternion(w, x, y, z).toRotationMatrix()), position
    matrix = np.asarray(target, dtype=float)
    if matrix.shape != (4, 4):
        raise ShapeError(
            "target must be a pin.SE3, a 4x4 matrix or (position, quaternion xyzw), "
            f"got shape {matrix.shape}"
        )
    rotation = matrix[:3, :3]
    if not np.all(np.isfinite(matrix)) or np.abs(rotation.T @ rotation - np.eye(3)).max() > 1e-6:
        raise ParameterError("target's rotation block is not a rotation matrix")
    return rotation.copy(), matrix[:3, 3].copy()


class PoseTask(Task):
    """Position and orientation of a frame: SE(3) for spatial arms, SE(2) for planar ones.

    Parameters
    ----------
    arm, frame, gain
        As for :class:`PositionTask`.
    target
        Spatial arms: what :func:`pose_target` takes. Planar arms: ``(x, y, heading)`` in plane
        coordinates (m, m, rad).
    position_weight, orientation_weight
        Weights of the position rows and of the orientation rows (default 1 each).
    """

    def __init__(
        self,
        arm: Arm,
        frame: str | int | ChainFrame = "tip",
        target: Any = None,
        *,
        gain: float = 1.0,
        position_weight: float = 1.0,
        orientation_weight: float = 1.0,
    ) -> None:
        super().__init__(arm, frame, gain)
        self.planar = arm.is_planar
        self._basis, self._origin = arm.task_basis, arm.task_origin
        w_p = positive(position_weight, "position_weight")
        w_o = positive(orientation_weight, "orientation_weight")
        if self.planar:
            self.dim = 3
            self._set_weights(np.array([w_p, w_p, w_o]))
            self._normal = np.cross(self._basis[:, 0], self._basis[:, 1])
            # The frame's axis that stays in the plane (its projection on the normal is
            # constant under rotations about the normal): the one most perpendicular to it.
            rest = arm.frame_pose(self.frame, arm.kinematics(arm.neutral())).rotation
            self._axis = int(np.argmin(np.abs(self._normal @ rest)))
        else:
            self.dim = 6
            self._set_weights(np.array([w_p] * 3 + [w_o] * 3))
        self.target = target if target is not None else self._default_target()

    def _default_target(self) -> Any:
        return np.zeros(3) if self.planar else pin.SE3.Identity()

    @property
    def target(self) -> Any:
        """The target as given (see the class parameters)."""
        return self._target

    @target.setter
    def target(self, value: Any) -> None:
        if self.planar:
            goal = as_vector(value, 3, "target")
            self._goal_position, self._goal_heading = goal[:2], float(goal[2])
        else:
            self._goal_rotation, self._goal_position = pose_target(value)
        self._target = value

    @property
    def weights(self) -> FloatArray:
        """``(dim,)`` the rows' weights."""
        return self._weights

    def heading(self, state: ChainState) -> float:
        """Planar arms: the heading of the frame's in-plane axis (rad)."""
        axis = self._pose(state).rotation[:, self._axis]
        return math.atan2(float(axis @ self._basis[:, 1]), float(axis @ self._basis[:, 0]))

    def compute_error(self, state: ChainState) -> FloatArray:
        """``[x* - x; log3(R* R^T)]`` in space, ``[x* - x; wrap(phi* - phi)]`` in the plane."""
        pose = self._pose(state)
        if self.planar:
            position = (pose.position - self._origin) @ self._basis
            turn = math.remainder(self._goal_heading - self.heading(state), 2.0 * math.pi)
            return np.array([*(self._goal_position - position), turn])
        rotation = pin.log3(self._goal_rotation @ pose.rotation.T)
        return np.concatenate([self._goal_position - pose.position, rotation])

    def compute_jacobian(self, state: ChainState) -> FloatArray:
        """World-aligned ``(6, nv)`` in space; ``(3, nv)`` (plane velocity, heading rate)."""
        jac = self._pose(state).jacobian
        if self.planar:
            return np.vstack([self._basis.T @ jac[:3], self._normal @ jac[3:]])
        return jac


def stack_level(tasks: Sequence[Task], state: ChainState) -> tuple[FloatArray, FloatArray]:
    """A level's weighted rows: ``W^(1/2) J`` and ``W^(1/2) xdot``, its tasks stacked."""
    return stack_levels([tasks], state)[:2]


def stack_levels(
    levels: Sequence[Sequence[Task]], state: ChainState
) -> tuple[FloatArray, FloatArray, NDArray[np.int64]]:
    """All levels' weighted rows in one ``(M, nv)`` array, their velocities, each level's end.

    Level ``k`` is rows ``ends[k - 1]:ends[k]``; the rows are written in place (one array for
    the whole tick), unit weights skipped.
    """
    sizes = [sum(task.dim for task in level) for level in levels]
    ends = np.cumsum(sizes, dtype=np.int64)
    jac = np.empty((int(ends[-1]), state.theta.shape[0]))
    xdot = np.empty(int(ends[-1]))
    row = 0
    for level in levels:
        for task in level:
            rows = slice(row, row + task.dim)
            jac[rows] = task.compute_jacobian(state)
            xdot[rows] = task.velocity(state)
            root = task.row_scale
            if root is not None:
                jac[rows] *= root[:, None]
                xdot[rows] *= root
            row += task.dim
    return jac, xdot, ends
