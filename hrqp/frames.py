"""Frames fixed to the chain's bodies: their world pose and 6-D Jacobian in one O(k) pass.

A :class:`ChainFrame` is a frame rigidly attached to the body that joint ``joint`` (0-based, of
the arm's ``nv``) moves: a URDF link or frame, a joint's own frame, or the tip. Its pose follows
Pinocchio's convention for the chain (joint ``i``'s frame is its parent's, times the constant
placement ``M_i``, times the joint motion: a rotation about the joint axis, or a slide along
it), so :func:`frame_pose` agrees with ``pin.updateFramePlacements`` to rounding. The Jacobian
is the world-aligned one (Pinocchio's ``LOCAL_WORLD_ALIGNED``): rows 0-2 the frame origin's
velocity, rows 3-5 the body's angular velocity, both in world axes,

    J_j = [omega_j x (p - o_j); omega_j]  (revolute j <= joint),   [omega_j; 0]  (prismatic),

zero for the joints after ``joint``. One pass over the joints up to ``joint`` gives both: no
Pinocchio ``Data`` (nv^3 memory) is built, so a frame on a 1000-joint chain costs O(joint).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np
from numpy.typing import NDArray

from hrqp._numba import B1, F1, F2, F3, INT, kernel

FloatArray = NDArray[np.float64]

__all__ = ["ChainFrame", "FramePose", "frame_pose", "frame_pose_from_rotations"]


class ChainFrame(NamedTuple):
    """A frame fixed to the body of joint ``joint``; built by :meth:`hrqp.arm.Arm.frame`.

    Attributes
    ----------
    name
        The URDF name, or a description (``"joint 3"``, ``"tip"``).
    joint
        The last joint (0-based) whose motion moves the frame.
    rotation, translation
        ``(3, 3)`` and ``(3,)``: the frame's placement in joint ``joint``'s frame (m).
    """

    name: str
    joint: int
    rotation: FloatArray
    translation: FloatArray


class FramePose(NamedTuple):
    """A frame's world pose and world-aligned Jacobian at one configuration."""

    rotation: FloatArray
    """``(3, 3)`` world rotation of the frame."""
    position: FloatArray
    """``(3,)`` world position of the frame's origin (m)."""
    jacobian: FloatArray
    """``(6, nv)``: origin velocity (m/s) over angular velocity (rad/s), world axes."""


@numba.njit(cache=True, inline="always")
def _turn(rot, axis, angle, out) -> None:
    """``out = rot @ exp([axis]x angle)`` (Rodrigues; ``axis`` a unit vector), in registers."""
    s, c = math.sin(angle), math.cos(angle)
    v = 1.0 - c
    x, y, z = axis[0], axis[1], axis[2]
    e00, e01, e02 = c + v * x * x, v * x * y - s * z, v * x * z + s * y
    e10, e11, e12 = v * x * y + s * z, c + v * y * y, v * y * z - s * x
    e20, e21, e22 = v * x * z - s * y, v * y * z + s * x, c + v * z * z
    for i in range(3):
        r0, r1, r2 = rot[i, 0], rot[i, 1], rot[i, 2]
        out[i, 0] = r0 * e00 + r1 * e10 + r2 * e20
        out[i, 1] = r0 * e01 + r1 * e11 + r2 * e21
        out[i, 2] = r0 * e02 + r1 * e12 + r2 * e22


@numba.njit(cache=True, inline="always")
def _place(rot, origin, frame_rotation, frame_translation, rotation, position) -> None:
    """A frame placed in a joint frame (``rot``, ``origin``): its world rotation and origin."""
    for r in range(3):
        position[r] = origin[r]
        for c in range(3):
            rotation[r, c] = (
                rot[r, 0] * frame_rotation[0, c]
                + rot[r, 1] * frame_rotation[1, c]
                + rot[r, 2] * frame_rotation[2, c]
            )
        position[r] += (
            rot[r, 0] * frame_translation[0]
            + rot[r, 1] * frame_translation[1]
            + rot[r, 2] * frame_translation[2]
        )


@numba.njit(cache=True, inline="always")
def _fill_jacobian(omegas, origins, revolute, joint, position, jacobian) -> None:
    """``[omega_j x (p - o_j); omega_j]`` (revolute) or ``[omega_j; 0]`` for ``j <= joint``."""
    jacobian[:, :] = 0.0
    for i in range(joint + 1):
        w0, w1, w2 = omegas[i, 0], omegas[i, 1], omegas[i, 2]
        if revolute[i]:
            d0 = position[0] - origins[i, 0]
            d1 = position[1] - origins[i, 1]
            d2 = position[2] - origins[i, 2]
            jacobian[0, i] = w1 * d2 - w2 * d1
            jacobian[1, i] = w2 * d0 - w0 * d2
            jacobian[2, i] = w0 * d1 - w1 * d0
            jacobian[3, i], jacobian[4, i], jacobian[5, i] = w0, w1, w2
        else:
            jacobian[0, i], jacobian[1, i], jacobian[2, i] = w0, w1, w2


@kernel((F1, F3, F2, F2, B1, INT, F2, F1, F2, F1, F2))
def _frame_pose(
    theta, placement_rotation, placement_translation, axis, revolute, joint, frame_rotation,
    frame_translation, rotation, position, jacobian,
) -> None:  # fmt: skip
    """A frame on joint ``joint``'s body: its pose into ``rotation``, ``position``, ``jacobian``."""
    rot = np.eye(3)
    nxt = np.empty((3, 3))
    pos = np.zeros(3)
    omegas = np.empty((joint + 1, 3))
    origins = np.empty((joint + 1, 3))
    for i in range(joint + 1):
        for r in range(3):
            pos[r] += (
                rot[r, 0] * placement_translation[i, 0]
                + rot[r, 1] * placement_translation[i, 1]
                + rot[r, 2] * placement_translation[i, 2]
            )
        for r in range(3):
            for c in range(3):
                nxt[r, c] = (
                    rot[r, 0] * placement_rotation[i, 0, c]
                    + rot[r, 1] * placement_rotation[i, 1, c]
                    + rot[r, 2] * placement_rotation[i, 2, c]
                )
        for r in range(3):
            omegas[i, r] = nxt[r, 0] * axis[i, 0] + nxt[r, 1] * axis[i, 1] + nxt[r, 2] * axis[i, 2]
            origins[i, r] = pos[r]
        if revolute[i]:
            _turn(nxt, axis[i], theta[i], rot)
        else:
            rot[:, :] = nxt
            for r in range(3):
                pos[r] += omegas[i, r] * theta[i]
    _place(rot, pos, frame_rotation, frame_translation, rotation, position)
    _fill_jacobian(omegas, origins, revolute, joint, position, jacobian)


def frame_pose(
    frame: ChainFrame,
    theta: FloatArray,
    placement_rotation: FloatArray,
    placement_translation: FloatArray,
    axis: FloatArray,
    revolute: NDArray[np.bool_],
) -> FramePose:
    """World pose and Jacobian of ``frame`` at joint coordinates ``theta`` (``(nv,)``).

    The chain's constant geometry (:class:`hrqp.kinematics.ChainDescription`'s arrays) is
    passed as it is; :meth:`hrqp.arm.Arm.frame_pose` is the call to use.
    """
    rotation, position = np.empty((3, 3)), np.empty(3)
    jacobian = np.empty((6, theta.shape[0]))
    _frame_pose(
        theta, placement_rotation, placement_translation, axis, revolute, frame.joint,
        np.ascontiguousarray(frame.rotation, dtype=np.float64),
        np.ascontiguousarray(frame.translation, dtype=np.float64), rotation, position, jacobian,
    )  # fmt: skip
    return FramePose(rotation, position, jacobian)


@kernel((F3, F2, F2, B1, INT, F2, F1, F2, F1, F2))
def _pose_from_rotations(
    rotations, axes, points, revolute, joint, frame_rotation, frame_translation, rotation,
    position, jacobian,
) -> None:  # fmt: skip
    """:func:`_frame_pose` from a forward pass's joint rotations, axes and origins."""
    _place(rotations[joint], points[joint], frame_rotation, frame_translation, rotation, position)
    _fill_jacobian(axes, points, revolute, joint, position, jacobian)


def frame_pose_from_rotations(
    frame: ChainFrame,
    rotations: FloatArray,
    axes: FloatArray,
    points: FloatArray,
    revolute: NDArray[np.bool_],
) -> FramePose:
    """:func:`frame_pose` without the walk, from what a forward pass of the chain computed.

    ``rotations`` ``(n, 3, 3)``, world ``axes`` ``(n, 3)`` and joint origins ``points``
    ``(n + 1, 3)``.
    """
    rotation, position = np.empty((3, 3)), np.empty(3)
    jacobian = np.empty((6, axes.shape[0]))
    _pose_from_rotations(
        rotations, axes, points, revolute, frame.joint,
        np.ascontiguousarray(frame.rotation, dtype=np.float64),
        np.ascontiguousarray(frame.translation, dtype=np.float64), rotation, position, jacobian,
    )  # fmt: skip
    return FramePose(rotation, position, jacobian)
