"""O(N) forward kinematics of serial chains, vectorised over the joints.

Pinocchio parses the robot and is the reference in the tests, but a Pinocchio ``Data`` for one
hyper-redundant chain allocates nv^3 buffers (about 64 GB at N = 1000), so the hot path runs these
kernels instead. They need only what a serial chain of revolute and prismatic joints is made of:

* joint ``i`` has a fixed placement ``(R_P_i, t_P_i)`` in the frame of joint ``i-1`` and a motion
  about (revolute) or along (prismatic) a unit axis ``a_i`` of its own frame, so that
  ``oM_i = oM_{i-1} (R_P_i, t_P_i) M_i(theta_i)`` (Pinocchio's convention);
* the tip is a fixed frame ``(R_T, t_T)`` on the last joint.

Two kernels share one contract:

:class:`PlanarKernel`
    All revolute axes are parallel to one plane normal ``n`` and the chain lies in the plane. The
    rotation of frame ``i`` is then ``Rot(n, c_i) W_i^0`` with ``c_i = sum_{k<=i} s_k theta_k``
    (``s_k = +-1`` the axis sense), so the chain points are one cumulative sum of complex numbers:
    exact, and O(N) with no loop.
:class:`SpatialKernel`
    Any chain in 3-D. The prefix product of the joint rotations runs as a parallel (Hillis-Steele)
    scan of batched 3x3 products: ceil(log2 N) vectorised steps.

Both return a :class:`ChainState` holding the chain points (joint origins then the tip), from which
the tip Jacobian, the point-force to joint-torque map (eq. 16) and the tip Hessian contracted with
an end-effector force (the Gamma of eq. 7) follow in closed form.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from hrqp._numba import B1, C1, COMPLEX, F1, F2, F3, kernel
from hrqp.errors import ParameterError, ShapeError
from hrqp.frames import ChainFrame, FramePose, frame_pose, frame_pose_from_rotations

FloatArray = NDArray[np.float64]
_F64 = np.dtype(np.float64)
ComplexArray = NDArray[np.complex128]
BoolArray = NDArray[np.bool_]

__all__ = [
    "ChainDescription",
    "ChainState",
    "KinematicsKernel",
    "PlanarKernel",
    "SpatialKernel",
]


@dataclass(frozen=True)
class ChainDescription:
    """The constant geometry of a serial chain of ``n`` joints.

    Attributes
    ----------
    revolute
        ``(n,)`` True for a revolute (or continuous) joint, False for a prismatic one.
    axis
        ``(n, 3)`` unit joint axis in the joint's own frame.
    placement_rotation, placement_translation
        ``(n, 3, 3)`` and ``(n, 3)``: placement of joint ``i`` in the frame of joint ``i-1``
        (of the world for ``i = 0``), metres.
    tip_rotation, tip_translation
        ``(3, 3)`` and ``(3,)``: placement of the tip frame in the frame of the last joint.
    """

    revolute: BoolArray
    axis: FloatArray
    placement_rotation: FloatArray
    placement_translation: FloatArray
    tip_rotation: FloatArray
    tip_translation: FloatArray

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return int(self.revolute.shape[0])

    def zero_configuration_frames(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """World rotations, origins and axes of all joint frames at ``theta = 0``.

        Returns
        -------
        rotations, origins, axes
            ``(n + 1, 3, 3)`` rotations (the last one is the tip's), ``(n + 2, 3)`` positions of
            the world origin, the joint origins and the tip, and ``(n, 3)`` world joint axes.
        """
        n = self.n_joints
        rotations = np.empty((n + 1, 3, 3))
        origins = np.zeros((n + 2, 3))
        rot = np.eye(3)
        for i in range(n):  # construction time only, never per tick
            origins[i + 1] = origins[i] + rot @ self.placement_translation[i]
            rot = rot @ self.placement_rotation[i]
            rotations[i] = rot
        origins[n + 1] = origins[n] + rot @ self.tip_translation
        rotations[n] = rot @ self.tip_rotation
        axes = np.einsum("nij,nj->ni", rotations[:n], self.axis)
        return rotations, origins, axes


class ChainState:
    """Kinematic state of the chain at one configuration, shared by everything in one tick.

    Attributes
    ----------
    theta
        ``(nv,)`` joint coordinates (angles in rad, prismatic displacements in m).
    points
        ``(n + 1, task_dim)`` chain points in task coordinates: the joint origins, then the tip.
        Link ``k`` is the segment ``points[k] -> points[k + 1]``.
    axes, origins, tip, links
        Kernel-specific (complex numbers in the plane, ``(., 3)`` arrays in space): the joint
        motions, the ``(n,)`` joint origins, the tip, and the ``(n,)`` link vectors
        ``points[k + 1] - points[k]`` (the increments that the kinematics summed, so equal to
        those differences up to rounding).
    rotations
        ``(n, 3, 3)`` world rotations of the joint frames (after each joint's motion), from the
        spatial kernel's running product; ``None`` in the plane.
    """

    __slots__ = (
        "_jacobian",
        "_kernel",
        "axes",
        "links",
        "memo",
        "origins",
        "points",
        "rotations",
        "theta",
        "tip",
    )

    def __init__(
        self,
        kernel: KinematicsKernel,
        theta: FloatArray,
        points: FloatArray,
        axes: FloatArray | ComplexArray,
        origins: FloatArray | ComplexArray,
        tip: FloatArray | ComplexArray,
        links: FloatArray | ComplexArray,
        rotations: FloatArray | None = None,
    ) -> None:
        self._kernel = kernel
        self.rotations = rotations
        self.theta = theta
        self.points = points
        self.axes = axes
        self.origins = origins
        self.tip = tip
        self.links = links
        self._jacobian: FloatArray | None = None
        # Per-tick results that several consumers of this state need (e.g. link/obstacle
        # distances for the step control and the QP's clearance rows): computed once.
        self.memo: dict[object, object] = {}

    @property
    def tip_position(self) -> FloatArray:
        """``(task_dim,)`` tip position in task coordinates, metres."""
        return self.points[-1]

    def tip_jacobian(self) -> FloatArray:
        """``(task_dim, nv)`` Jacobian of the tip position (cached for the tick)."""
        if self._jacobian is None:
            self._jacobian = self._kernel.tip_jacobian(self)
        return self._jacobian

    def joint_torques(self, forces: FloatArray) -> FloatArray:
        """Generalised forces ``Q = sum_k J_k^T F_k`` of forces at the chain points (eq. 16).

        Parameters
        ----------
        forces
            ``(n + 1, task_dim)`` force at each chain point (N); row ``k`` acts on ``points[k]``.

        Returns
        -------
        ndarray
            ``(nv,)`` joint torques (N m) or forces (N), in O(N) by suffix sums.
        """
        return self._kernel.joint_torques(self, forces)

    def point_velocities(self, qdot: FloatArray) -> FloatArray:
        """``(n + 1, task_dim)`` velocities ``J_k qdot`` of all chain points, in O(N).

        Parameters
        ----------
        qdot
            ``(nv,)`` joint velocity (rad/s, m/s).
        """
        return self._kernel.point_velocities(self, qdot)

    def max_point_speed(self, qdot: FloatArray) -> float:
        """``max_k |J_k qdot|``: the fastest chain point's speed under ``qdot`` (m/s), in O(N).

        The largest row norm of :meth:`point_velocities`, in one compiled pass.
        """
        if not (type(qdot) is np.ndarray and qdot.dtype is _F64 and qdot.flags.c_contiguous):
            qdot = np.ascontiguousarray(qdot, dtype=np.float64)
        if qdot.shape != self.theta.shape:
            raise ShapeError(f"qdot must have shape {self.theta.shape}, got {qdot.shape}")
        return self._kernel.max_point_speed(self, qdot)

    def point_gradients(self, index: NDArray[np.intp], vectors: FloatArray) -> FloatArray:
        """Rows ``J_k^T v`` for chain points ``k = index[p]`` and task vectors ``v = vectors[p]``.

        This is the joint-space gradient of ``v . p_k`` (a distance's gradient, for instance).

        Parameters
        ----------
        index
            ``(P,)`` chain-point indices in ``[0, n]``.
        vectors
            ``(P, task_dim)`` task-space vectors.

        Returns
        -------
        ndarray
            ``(P, nv)``; O(P N), the size of the answer.
        """
        return self._kernel.point_gradients(self, index, vectors)

    def segment_gradients(
        self, link: NDArray[np.intp], g_start: FloatArray, g_end: FloatArray
    ) -> FloatArray:
        """Rows ``J_k^T g_start[p] + J_{k+1}^T g_end[p]`` for links ``k = link[p]``.

        The joint-space gradient of a function of link ``k``'s end points (a link/obstacle
        distance, for instance), given its gradients with respect to the start and end point.

        Parameters
        ----------
        link
            ``(P,)`` link indices in ``[0, n)`` (link ``k`` runs from point ``k`` to ``k + 1``).
        g_start, g_end
            ``(P, task_dim)`` gradients with respect to the link's start and end points.

        Returns
        -------
        ndarray
            ``(P, nv)``; equal to two :meth:`point_gradients` calls, summed.
        """
        return self._kernel.segment_gradients(self, link, g_start, g_end)

    @property
    def kernel(self) -> KinematicsKernel:
        """The kinematics kernel that computed this state (planar or spatial).

        Its kernel-specific routines take the state's own representation (complex numbers in
        the plane), without the public methods' input checks.
        """
        return self._kernel

    @property
    def revolute(self) -> NDArray[np.bool_]:
        """``(nv,)`` True for the revolute (and continuous) joints (the kernel's own array)."""
        return self._kernel.revolute

    @property
    def rigid_links(self) -> bool:
        """Whether every joint is revolute, so that no joint changes a link's length."""
        return self._kernel.all_revolute

    def attached_point_gradients(
        self, link: NDArray[np.intp], points: FloatArray, vectors: FloatArray
    ) -> FloatArray:
        """Rows ``J^T v`` of points rigidly attached to the links ``link[p]``.

        Point ``p`` is fixed in the body that joint ``link[p]`` turns (the body of link
        ``link[p]``), so joints ``j <= link[p]`` move it, by ``omega_j x (x_p - o_j)``. With a
        distance from that link to a fixed obstacle, ``x_p`` the obstacle's closest point and
        ``v`` the unit separation (link minus obstacle), the rows are the distance's joint
        gradient: turning the link is turning the obstacle the other way (rigid links only).

        Parameters
        ----------
        link
            ``(P,)`` link indices in ``[0, n)``.
        points
            ``(P, task_dim)`` positions of the attached points (m).
        vectors
            ``(P, task_dim)`` task-space vectors.

        Returns
        -------
        ndarray
            ``(P, nv)``.

        Raises
        ------
        ParameterError
            The chain has a prismatic joint (its links are not rigid bodies of one joint), or a
            link index is outside ``[0, n)``.
        ShapeError
            ``points`` and ``vectors`` are not both ``(P, task_dim)``.
        """
        if not self._kernel.all_revolute:
            raise ParameterError("attached-point gradients need a chain of revolute joints")
        link = np.asarray(link, dtype=np.intp)
        shape = (link.shape[0], self.points.shape[1])
        if np.shape(points) != shape or np.shape(vectors) != shape:
            raise ShapeError(f"points and vectors must both have shape {shape}")
        # one comparison catches both ends: a negative index becomes huge as unsigned
        if np.count_nonzero(link.view(np.uintp) >= self.axes.shape[0]):
            raise ParameterError(f"link indices must be in [0, {self.axes.shape[0]})")
        return self._kernel.attached_point_gradients(self, link, points, vectors)

    def frame_pose(self, frame: ChainFrame) -> FramePose:
        """World pose and world-aligned ``(6, nv)`` Jacobian of a frame fixed to the chain."""
        return self._kernel.frame_pose(self, frame)

    def tip_hessian_contraction(self, force: FloatArray) -> FloatArray:
        """``Gamma_jk = sum_i lambda_i d^2 f_i / dq_j dq_k`` for an end-effector force (eq. 7).

        Parameters
        ----------
        force
            ``(task_dim,)`` end-effector force ``lambda``.

        Returns
        -------
        ndarray
            ``(nv, nv)`` symmetric matrix (dense by nature: O(N^2)).
        """
        return self._kernel.tip_hessian_contraction(self, force)


class KinematicsKernel(Protocol):
    """Contract of a chain kinematics kernel."""

    task_dim: int
    all_revolute: bool
    revolute: BoolArray

    def forward(self, theta: FloatArray) -> ChainState:
        """Chain state at joint coordinates ``theta``."""
        ...

    def points_at(self, theta: FloatArray) -> FloatArray:
        """``(n + 1, task_dim)`` chain points alone at ``theta`` (a fresh array)."""
        ...

    def tip_jacobian(self, state: ChainState) -> FloatArray:
        """``(task_dim, nv)`` tip Jacobian."""
        ...

    def joint_torques(self, state: ChainState, forces: FloatArray) -> FloatArray:
        """``(nv,)`` generalised forces of point forces ``(n + 1, task_dim)``."""
        ...

    def tip_hessian_contraction(self, state: ChainState, force: FloatArray) -> FloatArray:
        """``(nv, nv)`` tip Hessian contracted with an end-effector force."""
        ...

    def point_gradients(
        self, state: ChainState, index: NDArray[np.intp], vectors: FloatArray
    ) -> FloatArray:
        """``(P, nv)`` rows ``J_{index[p]}^T vectors[p]``."""
        ...

    def segment_gradients(
        self, state: ChainState, link: NDArray[np.intp], g_start: FloatArray, g_end: FloatArray
    ) -> FloatArray:
        """``(P, nv)`` rows ``J_k^T g_start[p] + J_{k+1}^T g_end[p]``, ``k = link[p]``."""
        ...

    def point_velocities(self, state: ChainState, qdot: FloatArray) -> FloatArray:
        """``(n + 1, task_dim)`` chain-point velocities."""
        ...

    def max_point_speed(self, state: ChainState, qdot: FloatArray) -> float:
        """The largest chain-point speed under ``qdot``."""
        ...

    def attached_point_gradients(
        self, state: ChainState, link: NDArray[np.intp], points: FloatArray, vectors: FloatArray
    ) -> FloatArray:
        """``(P, nv)`` rows ``J^T v`` of points fixed in link ``link[p]`` (revolute chains)."""
        ...

    def frame_pose(self, state: ChainState, frame: ChainFrame) -> FramePose:
        """World pose and world-aligned Jacobian of ``frame`` (:mod:`hrqp.frames`)."""
        ...


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Cross product over the last axis; ``np.cross`` costs ~4x more on small arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    np.subtract(a1 * b2, a2 * b1, out=out[..., 0])
    np.subtract(a2 * b0, a0 * b2, out=out[..., 1])
    np.subtract(a0 * b1, a1 * b0, out=out[..., 2])
    return out


def _zero_later_joints(
    joint_ids: NDArray[np.intp], rows: FloatArray, index: NDArray[np.intp]
) -> FloatArray:
    """Zero ``rows[p, j]`` for the joints ``j > index[p]``, which do not move that point.

    ``joint_ids`` is ``(1, n)``: the joint numbers, against which ``index`` is compared.
    """
    rows[joint_ids > index[:, None]] = 0.0
    return rows


COMPLEX_ROWS_MAX = 2048
"""Size (rows x joints) up to which :meth:`PlanarKernel.attached_rows` uses complex products."""

_PERP = np.array([[0.0, -1.0], [1.0, 0.0]])
"""``v @ _PERP = (v_y, -v_x)``, so that ``a . (v @ _PERP) = a x v`` in the plane."""


def _two_point_gradients(
    kernel: KinematicsKernel,
    state: ChainState,
    link: NDArray[np.intp],
    g_start: FloatArray,
    g_end: FloatArray,
) -> FloatArray:
    """``J_k^T g_start + J_{k+1}^T g_end`` through one ``point_gradients`` call."""
    p = link.shape[0]
    rows = kernel.point_gradients(
        state, np.concatenate([link, link + 1]), np.concatenate([g_start, g_end])
    )
    return rows[:p] + rows[p:]


@kernel((F1, F1, C1, C1, C1, C1, C1))
def _planar_forward(theta, sense, steps, slide, z, increments, slid) -> None:
    """Planar chain points ``z_k = sum_{i<=k} e^{i c_{i-1}} (step_i + slide_i theta_i)``.

    ``c_{i-1} = sum_{j<i} s_j theta_j`` is the rotation of the frame before joint ``i``. Writes
    the ``(n + 1,)`` complex chain points ``z``, the increments between them, and the ``(n,)``
    rotated slide axes ``slid`` (zero for revolute joints).
    """
    n = theta.shape[0]
    phase = 0.0
    total = 0.0 + 0.0j
    for i in range(n + 1):
        rot = complex(math.cos(phase), math.sin(phase))
        step = rot * steps[i]
        if i < n:
            slid[i] = rot * slide[i]
            step += slid[i] * theta[i]
            phase += sense[i] * theta[i]
        total += step
        increments[i] = step
        z[i] = total


@kernel((C1, C1, COMPLEX, B1, F2))
def _planar_tip_columns(axes, origins, tip, revolute, out) -> None:
    """``out_j = w_j (tip - o_j)`` for a revolute joint, the slide ``w_j`` for a prismatic one.

    The complex product written out as NumPy's (``(ac - bd) + (ad + bc) i``): the same bits.
    """
    for j in range(out.shape[0]):
        a = axes[j]
        if not revolute[j]:
            out[j, 0], out[j, 1] = a.real, a.imag
            continue
        b = tip - origins[j]
        out[j, 0] = a.real * b.real - a.imag * b.imag
        out[j, 1] = a.real * b.imag + a.imag * b.real


@kernel((C1, C1, C1, B1, F1))
def _planar_max_speed(z, axes, origins, revolute, qdot) -> float:
    """``max_k |v_k|``, ``v_k = z_k sum_{j<=k} w_j qdot_j - sum_{j<=k} w_j qdot_j o_j`` (+ slides).

    ``axes`` are the joints' ``w_j`` (``i s_j`` for a revolute joint, the slide for a
    prismatic one), ``origins`` their ``o_j``.
    """
    n = qdot.shape[0]
    spin = 0.0 + 0.0j
    moment = 0.0 + 0.0j
    fastest = 0.0
    for k in range(n + 1):
        if k < n:
            rate = axes[k] * qdot[k]
            if revolute[k]:
                spin += rate
                moment += rate * origins[k]
            else:
                moment -= rate
        v = z[k] * spin - moment
        fastest = max(fastest, v.real * v.real + v.imag * v.imag)
    return math.sqrt(fastest)


@kernel((C1, C1, C1, B1, C1, F1))
def _planar_joint_torques(z, axes, origins, revolute, f, out) -> None:
    """``out_j = Re(conj(w_j) (sum_{k>=j} conj(z_k) f_k - conj(o_j) sum_{k>=j} f_k))``.

    A prismatic joint's is ``Re(conj(w_j) sum_{k>=j} f_k)``. One backward pass of the suffix
    sums (eq. 16).
    """
    n = out.shape[0]
    force = f[n]
    moment = z[n].conjugate() * f[n]
    for j in range(n - 1, -1, -1):
        force += f[j]
        moment += z[j].conjugate() * f[j]
        lever = moment - origins[j].conjugate() * force if revolute[j] else force
        out[j] = (axes[j].conjugate() * lever).real


@kernel((F2, F2, F2, B1, F2, F1))
def _spatial_joint_torques(points, axes, origins, revolute, f, out) -> None:
    """``out_j = w_j . (sum_{k>=j} p_k x F_k - o_j x sum_{k>=j} F_k)`` (``w_j . sum F_k``).

    One backward pass of the suffix sums (eq. 16).
    """
    n = out.shape[0]
    t0, t1, t2 = 0.0, 0.0, 0.0  # sum_{k>=j} F_k
    m0, m1, m2 = 0.0, 0.0, 0.0  # sum_{k>=j} p_k x F_k
    for k in range(n, -1, -1):
        f0, f1, f2 = f[k, 0], f[k, 1], f[k, 2]
        p0, p1, p2 = points[k, 0], points[k, 1], points[k, 2]
        t0 += f0
        t1 += f1
        t2 += f2
        m0 += p1 * f2 - p2 * f1
        m1 += p2 * f0 - p0 * f2
        m2 += p0 * f1 - p1 * f0
        if k == n:
            continue
        l0, l1, l2 = t0, t1, t2
        if revolute[k]:
            o0, o1, o2 = origins[k, 0], origins[k, 1], origins[k, 2]
            l0 = m0 - (o1 * t2 - o2 * t1)
            l1 = m1 - (o2 * t0 - o0 * t2)
            l2 = m2 - (o0 * t1 - o1 * t0)
        out[k] = axes[k, 0] * l0 + axes[k, 1] * l1 + axes[k, 2] * l2


@kernel((F2, F1, F2, B1, F2))
def _spatial_tip_columns(axes, tip, origins, revolute, out) -> None:
    """``out_j = omega_j x (tip - o_j)`` for a revolute joint, ``omega_j`` for a prismatic one."""
    for j in range(out.shape[0]):
        a0, a1, a2 = axes[j, 0], axes[j, 1], axes[j, 2]
        if not revolute[j]:
            out[j, 0], out[j, 1], out[j, 2] = a0, a1, a2
            continue
        b0, b1, b2 = tip[0] - origins[j, 0], tip[1] - origins[j, 1], tip[2] - origins[j, 2]
        out[j, 0] = a1 * b2 - a2 * b1
        out[j, 1] = a2 * b0 - a0 * b2
        out[j, 2] = a0 * b1 - a1 * b0


@kernel((F2, F2, B1, F1))
def _spatial_max_speed(points, axes, revolute, qdot) -> float:
    """``max_k |v_k|``, ``v_k = (sum_{j<=k} w_j qdot_j) x p_k - sum_{j<=k} w_j qdot_j x o_j``.

    The joint origins are the chain points ``o_j = p_j``; a prismatic joint adds its axis.
    """
    n = qdot.shape[0]
    spin = np.zeros(3)
    moment = np.zeros(3)
    fastest = 0.0
    for k in range(n + 1):
        if k < n:
            r0, r1, r2 = axes[k, 0] * qdot[k], axes[k, 1] * qdot[k], axes[k, 2] * qdot[k]
            if revolute[k]:
                o0, o1, o2 = points[k, 0], points[k, 1], points[k, 2]
                spin[0] += r0
                spin[1] += r1
                spin[2] += r2
                moment[0] += r1 * o2 - r2 * o1
                moment[1] += r2 * o0 - r0 * o2
                moment[2] += r0 * o1 - r1 * o0
            else:
                moment[0] -= r0
                moment[1] -= r1
                moment[2] -= r2
        p0, p1, p2 = points[k, 0], points[k, 1], points[k, 2]
        v0 = spin[1] * p2 - spin[2] * p1 - moment[0]
        v1 = spin[2] * p0 - spin[0] * p2 - moment[1]
        v2 = spin[0] * p1 - spin[1] * p0 - moment[2]
        fastest = max(fastest, v0 * v0 + v1 * v1 + v2 * v2)
    return math.sqrt(fastest)


@kernel((F1, F3, F3, F3, F2, F2, F2, F2, F2, F2, F3))
def _spatial_forward(
    theta, rot_const, rot_sin, rot_vers, steps, slide, axis, points, increments, axes, rotations
) -> None:
    """Chain points of a spatial chain by the running product ``W_i = W_{i-1} R_P_i R(theta_i)``.

    Writes the ``(n + 1, 3)`` chain points, the increments between them, the ``(n, 3)`` world
    joint axes and the ``(n, 3, 3)`` rotations ``W_i``.
    """
    n = theta.shape[0]
    w = np.eye(3)
    r = np.empty((3, 3))
    nxt = np.empty((3, 3))
    step = np.empty(3)
    for c in range(3):
        step[c] = steps[0, c] + slide[0, c] * theta[0] if n else steps[0, c]
    for c in range(3):
        increments[0, c] = step[c]
        points[0, c] = step[c]
    for i in range(n):
        sn, vr = math.sin(theta[i]), 1.0 - math.cos(theta[i])
        for a in range(3):
            for b in range(3):
                r[a, b] = rot_const[i, a, b] + sn * rot_sin[i, a, b] + vr * rot_vers[i, a, b]
        for a in range(3):
            for b in range(3):
                nxt[a, b] = w[a, 0] * r[0, b] + w[a, 1] * r[1, b] + w[a, 2] * r[2, b]
        w[:, :] = nxt
        rotations[i] = nxt
        for c in range(3):
            step[c] = steps[i + 1, c] + (slide[i + 1, c] * theta[i + 1] if i + 1 < n else 0.0)
        for a in range(3):
            increments[i + 1, a] = w[a, 0] * step[0] + w[a, 1] * step[1] + w[a, 2] * step[2]
            points[i + 1, a] = points[i, a] + increments[i + 1, a]
            axes[i, a] = w[a, 0] * axis[i, 0] + w[a, 1] * axis[i, 1] + w[a, 2] * axis[i, 2]


class PlanarKernel:
    """Exact kinematics of a planar chain in complex plane coordinates.

    Parameters
    ----------
    chain
        The chain; all revolute axes must be parallel to ``normal`` and all frames in one plane
        perpendicular to it (checked by :func:`hrqp.arm.Arm`).
    basis
        ``(3, 2)`` orthonormal in-plane basis ``(e1, e2)`` with ``e1 x e2 = normal``.
    """

    task_dim = 2

    def __init__(self, chain: ChainDescription, basis: FloatArray) -> None:
        rotations, origins, axes = chain.zero_configuration_frames()
        normal = np.cross(basis[:, 0], basis[:, 1])
        to_plane = basis[:, 0] + 1j * basis[:, 1]  # v -> (e1.v) + i (e2.v)
        n = chain.n_joints
        prev_rot = np.concatenate([np.eye(3)[None], rotations[:n]])  # W^0_{i-1}, i = 0..n
        # Increment from one chain point to the next at theta = 0, rotated by e^{i c_{k-1}}.
        steps = np.concatenate([chain.placement_translation, chain.tip_translation[None]])
        self._steps: ComplexArray = np.einsum("nij,nj->ni", prev_rot, steps) @ to_plane
        self._revolute: BoolArray = chain.revolute.copy()
        self.revolute = self._revolute
        self._all_revolute = bool(chain.revolute.all())
        self.all_revolute = self._all_revolute
        self._sense: FloatArray = np.where(chain.revolute, np.sign(axes @ normal), 0.0)
        # Prismatic axes at theta = 0 in the plane (zero for revolute joints).
        slide = np.einsum("nij,nj->ni", rotations[:n], chain.axis) @ to_plane
        self._slide: ComplexArray = np.where(chain.revolute, 0.0, slide)
        self._spin: ComplexArray = 1j * self._sense  # omega x v = i s v in the plane
        self._unit_sense = bool(np.all(self._sense == 1.0))
        self._offset = float(origins[1] @ normal)  # plane offset along the normal, metres
        self._n = n
        self._chain = chain
        # Increments and slides that points_at computes and drops.
        self._scratch = (np.empty(n + 1, dtype=np.complex128), np.empty(n, dtype=np.complex128))

    @functools.cached_property
    def _joint_ids(self) -> NDArray[np.intp]:
        """``(1, n)`` joint numbers (see :func:`_zero_later_joints`), built on first use."""
        return np.arange(self._n)[None, :]

    @property
    def plane_offset(self) -> float:
        """Distance of the chain's plane from the world origin along the normal, metres."""
        return self._offset

    def forward(self, theta: FloatArray) -> ChainState:
        """Chain state at ``theta``: one pass of rotated increments and their running sum."""
        n = self._n
        out = np.empty(3 * n + 2, dtype=np.complex128)  # one allocation for the three results
        z, increments, slide = out[: n + 1], out[n + 1 : 2 * n + 2], out[2 * n + 2 :]
        _planar_forward(theta, self._sense, self._steps, self._slide, z, increments, slide)
        axes = self._spin if self._all_revolute else np.where(self._revolute, self._spin, slide)
        points = z.view(np.float64).reshape(n + 1, 2)
        return ChainState(self, theta, points, axes, z[:n], z[n], increments[1:])

    def points_at(self, theta: FloatArray) -> FloatArray:
        """``(n + 1, 2)`` chain points at ``theta``, without the rest of a state."""
        z = np.empty(self._n + 1, dtype=np.complex128)
        _planar_forward(theta, self._sense, self._steps, self._slide, z, *self._scratch)
        return z.view(np.float64).reshape(self._n + 1, 2)

    def point_velocities(self, state: ChainState, qdot: FloatArray) -> FloatArray:
        """``v_k = p_k sum_{j<=k} w_j qdot_j - sum_{j<=k} w_j qdot_j o_j`` (+ slides)."""
        n = self._n
        spin = np.zeros(n + 1, dtype=np.complex128)  # joint j moves points k >= j
        moment = np.zeros(n + 1, dtype=np.complex128)
        rate = state.axes * qdot
        if self._all_revolute:
            spin[:n] = rate
            moment[:n] = rate * state.origins
            z = state.points.view(np.complex128).ravel()
            v = z * np.cumsum(spin) - np.cumsum(moment)
        else:
            spin[:n] = np.where(self._revolute, rate, 0.0)
            moment[:n] = np.where(self._revolute, rate * state.origins, -rate)
            z = state.points.view(np.complex128).ravel()
            v = z * np.cumsum(spin) - np.cumsum(moment)
        return v.view(np.float64).reshape(n + 1, 2)

    def max_point_speed(self, state: ChainState, qdot: FloatArray) -> float:
        """:meth:`point_velocities`' largest modulus, in one compiled pass."""
        z = state.points.view(np.complex128).ravel()
        return _planar_max_speed(z, state.axes, state.origins, self._revolute, qdot)

    def tip_jacobian(self, state: ChainState) -> FloatArray:
        """``(2, nv)`` tip Jacobian: column ``j`` is ``i s_j (p - o_j)`` or the slide axis."""
        cols = np.empty((self._n, 2))
        _planar_tip_columns(state.axes, state.origins, state.tip, self._revolute, cols)
        return cols.T

    def joint_torques(self, state: ChainState, forces: FloatArray) -> FloatArray:
        """``Q_j = Re(conj(w_j) (sum_{k>=j} conj(p_k) F_k - conj(o_j) sum_{k>=j} F_k))``."""
        f = np.ascontiguousarray(forces, dtype=np.float64).view(np.complex128).ravel()
        z = state.points.view(np.complex128).ravel()
        out = np.empty(self._n)
        _planar_joint_torques(z, state.axes, state.origins, self._revolute, f, out)
        return out

    def point_gradients(
        self, state: ChainState, index: NDArray[np.intp], vectors: FloatArray
    ) -> FloatArray:
        """``Re(conj(col_j(p_k)) v)`` for ``j <= k``; joints after point ``k`` do not move it."""
        z = state.points.view(np.complex128).ravel()[index]
        v = np.ascontiguousarray(vectors, dtype=np.float64).view(np.complex128).ravel()
        if self._all_revolute:
            cols = state.axes[None, :] * (z[:, None] - state.origins[None, :])
        else:
            cols = np.where(
                self._revolute, state.axes * (z[:, None] - state.origins), state.axes[None, :]
            )
        rows = (np.conj(cols) * v[:, None]).real
        return _zero_later_joints(self._joint_ids, rows, index)

    def segment_gradients(
        self, state: ChainState, link: NDArray[np.intp], g_start: FloatArray, g_end: FloatArray
    ) -> FloatArray:
        """``s_j (p_k x g_s + p_{k+1} x g_e - o_j x (g_s + g_e))`` for ``j <= k`` (revolute).

        With ``x`` the planar cross product, the two point gradients share the joint columns:
        ``Re(conj(i s_j (p - o_j)) v) = s_j (p - o_j) x v``, and joint ``k + 1`` does not move
        ``p_{k+1}`` (its own origin). So one ``(P, nv)`` product instead of two, in the handful
        of array operations that dominate at small ``P`` and ``N``.
        """
        if not self._all_revolute:
            return _two_point_gradients(self, state, link, g_start, g_end)
        z = state.points.view(np.complex128).ravel()
        gs = np.ascontiguousarray(g_start, dtype=np.float64)
        ge = np.ascontiguousarray(g_end, dtype=np.float64)
        # p x v = Im(conj(p) v)
        lever = (
            z[link].conj() * gs.view(np.complex128).ravel()
            + z[link + 1].conj() * ge.view(np.complex128).ravel()
        ).imag
        # o_j x n = (n_y, -n_x) . o_j: one (P, 2) @ (2, n) product.
        rows = np.dot((gs + ge) @ _PERP, state.points[: self._n].T)
        np.subtract(lever[:, None], rows, out=rows)
        rows *= self._lower_mask(link)
        if not self._unit_sense:
            rows *= self._sense
        return rows

    def attached_point_gradients(
        self, state: ChainState, link: NDArray[np.intp], points: FloatArray, vectors: FloatArray
    ) -> FloatArray:
        """``s_j (x_p - o_j) x v_p`` for ``j <= link[p]`` (see :meth:`attached_rows`)."""
        x = np.ascontiguousarray(points, dtype=np.float64).view(np.complex128).ravel()
        v = np.ascontiguousarray(vectors, dtype=np.float64).view(np.complex128).ravel()
        return self.attached_rows(state, link, x, v.conj())

    def attached_rows(
        self,
        state: ChainState,
        link: NDArray[np.intp],
        x: ComplexArray,
        w: ComplexArray,
        out: FloatArray | None = None,
        *,
        negate: bool = False,
    ) -> FloatArray:
        """:meth:`attached_point_gradients` in complex coordinates, unchecked.

        ``x`` are the ``(P,)`` points and ``w`` the *conjugates* of the ``(P,)`` vectors (both
        contiguous); ``link`` must be valid indices of a revolute chain. With ``w = conj(v)``,
        ``(x - o_j) x v = Im(conj(x - o_j) v) = Im((o_j - x) w)``: one ``(P, n)`` complex
        product, masked into ``out`` (C-contiguous ``(P, n)``) if given. ``negate``: the rows
        of ``-v`` instead (constraint rows ``-grad``), at no extra cost.

        Above :data:`COMPLEX_ROWS_MAX` entries the same rows come from the real product
        ``[Im w, Re w] @ o^T - Im(x w)``: complex arithmetic costs more per entry, the matrix
        product more per call, so small blocks go the complex way and large ones the real way.
        """
        if x.shape[0] * self._n <= COMPLEX_ROWS_MAX:
            lever = np.subtract(x[:, None], state.origins) if negate else state.origins - x[:, None]
            lever *= w[:, None]
            rows = np.multiply(lever.imag, self._lower_mask(link), out=out)
        else:
            swapped = w.view(np.float64).reshape(-1, 2)[:, ::-1]  # [Im w, Re w]
            rows = np.dot(swapped, state.points[: self._n].T, out=out)
            offset = (x * w).imag[:, None]
            if negate:
                np.subtract(offset, rows, out=rows)
            else:
                rows -= offset
            rows *= self._lower_mask(link)
        if not self._unit_sense:
            rows *= self._sense
        return rows

    def _lower_mask(self, link: NDArray[np.intp]) -> FloatArray | NDArray[np.bool_]:
        """``(P, n)`` mask ``j <= link[p]``: rows of a table built once, up to 512 joints."""
        if self._n > 512:  # the table would take n^2 doubles (2 MB at 512)
            return np.arange(self._n)[None, :] <= link[:, None]
        return self._lower_table.take(link, axis=0)

    @functools.cached_property
    def _lower_table(self) -> FloatArray:
        """``(n, n)`` lower-triangular ones, built on first use."""
        return np.tril(np.ones((self._n, self._n)))

    def frame_pose(self, state: ChainState, frame: ChainFrame) -> FramePose:
        """One walk of the joints up to the frame (:func:`hrqp.frames.frame_pose`)."""
        c = self._chain
        return frame_pose(
            frame, state.theta, c.placement_rotation, c.placement_translation, c.axis, c.revolute
        )

    def tip_hessian_contraction(self, state: ChainState, force: FloatArray) -> FloatArray:
        """``Gamma_jk = lambda . (omega_u x J_D)``, ``u = min(j, k)``, ``D = max(j, k)``."""
        lam = complex(force[0], force[1])
        # the tip Jacobian's columns (kept for the state), as complex numbers
        cols = state.tip_jacobian().T.view(np.complex128).ravel()
        # omega_u x v in the plane is i s_u v; prismatic u contributes nothing.
        rot_axes = np.where(self._revolute, state.axes, 0.0)
        m = (np.conj(lam) * rot_axes[:, None] * cols[None, :]).real
        upper = np.triu(m)
        return upper + np.triu(m, 1).T


class SpatialKernel:
    """Kinematics of a chain in 3-D by a parallel prefix scan of the joint rotations."""

    task_dim = 3

    def __init__(self, chain: ChainDescription) -> None:
        a = chain.axis
        skew = np.zeros((chain.n_joints, 3, 3))
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -a[:, 2], a[:, 1], -a[:, 0]
        skew -= skew.transpose(0, 2, 1)
        rp = chain.placement_rotation
        # Rodrigues: R_P Rot(a, th) = R_P + sin(th) R_P [a]x + (1 - cos(th)) R_P [a]x^2.
        self._rot_const = rp.copy()
        self._rot_sin = np.where(chain.revolute[:, None, None], rp @ skew, 0.0)
        self._rot_vers = np.where(chain.revolute[:, None, None], rp @ skew @ skew, 0.0)
        self._steps = np.concatenate([chain.placement_translation, chain.tip_translation[None]])
        self._slide = np.where(chain.revolute[:, None], 0.0, np.einsum("nij,nj->ni", rp, a))
        self._axis = a
        self._revolute = chain.revolute.copy()
        self.revolute = self._revolute
        self._all_revolute = bool(chain.revolute.all())
        self.all_revolute = self._all_revolute
        self._n = chain.n_joints
        # Increments and axes that points_at computes and drops.
        self._scratch = (
            np.empty((self._n + 1, 3)),
            np.empty((self._n, 3)),
            np.empty((self._n, 3, 3)),
        )

    @functools.cached_property
    def _joint_ids(self) -> NDArray[np.intp]:
        """``(1, n)`` joint numbers (see :func:`_zero_later_joints`), built on first use."""
        return np.arange(self._n)[None, :]

    def forward(self, theta: FloatArray) -> ChainState:
        """Chain state at ``theta``: one pass of the joint rotations' running product."""
        n = self._n
        out = np.empty((6 * n + 2, 3))  # one allocation for the four results
        points, increments = out[: n + 1], out[n + 1 : 2 * n + 2]
        axes, rotations = out[2 * n + 2 : 3 * n + 2], out[3 * n + 2 :].reshape(n, 3, 3)
        _spatial_forward(
            theta, self._rot_const, self._rot_sin, self._rot_vers, self._steps, self._slide,
            self._axis, points, increments, axes, rotations,
        )  # fmt: skip
        return ChainState(
            self, theta, points, axes, points[:n], points[n], increments[1:], rotations
        )

    def points_at(self, theta: FloatArray) -> FloatArray:
        """``(n + 1, 3)`` chain points at ``theta``, without the rest of a state."""
        points = np.empty((self._n + 1, 3))
        _spatial_forward(
            theta, self._rot_const, self._rot_sin, self._rot_vers, self._steps, self._slide,
            self._axis, points, *self._scratch,
        )  # fmt: skip
        return points

    def point_velocities(self, state: ChainState, qdot: FloatArray) -> FloatArray:
        """``v_k = (sum_{j<=k} omega_j qdot_j) x p_k - sum_{j<=k} omega_j qdot_j x o_j``."""
        n = self._n
        rate = state.axes * qdot[:, None]
        spin = np.zeros((n + 1, 3))
        moment = np.zeros((n + 1, 3))
        if self._all_revolute:
            spin[:n] = rate
            moment[:n] = _cross(rate, state.origins)
        else:
            rev = self._revolute[:, None]
            spin[:n] = np.where(rev, rate, 0.0)
            moment[:n] = np.where(rev, _cross(rate, state.origins), -rate)
        return _cross(np.cumsum(spin, axis=0), state.points) - np.cumsum(moment, axis=0)

    def max_point_speed(self, state: ChainState, qdot: FloatArray) -> float:
        """:meth:`point_velocities`' largest row norm, in one compiled pass."""
        return _spatial_max_speed(state.points, state.axes, self._revolute, qdot)

    def _columns(self, state: ChainState) -> FloatArray:
        cols = np.empty((self._n, 3))
        _spatial_tip_columns(state.axes, state.tip, state.origins, self._revolute, cols)
        return cols

    def tip_jacobian(self, state: ChainState) -> FloatArray:
        """``(3, nv)`` tip Jacobian: ``omega_j x (p - o_j)`` or ``omega_j`` (prismatic)."""
        return self._columns(state).T

    def joint_torques(self, state: ChainState, forces: FloatArray) -> FloatArray:
        """``Q_j = omega_j . (sum_{k>=j} p_k x F_k - o_j x sum_{k>=j} F_k)`` (or the force)."""
        out = np.empty(self._n)
        f = np.ascontiguousarray(forces, dtype=np.float64)
        _spatial_joint_torques(state.points, state.axes, state.origins, self._revolute, f, out)
        return out

    def point_gradients(
        self, state: ChainState, index: NDArray[np.intp], vectors: FloatArray
    ) -> FloatArray:
        """``omega_j . ((p_k - o_j) x v)`` (or ``omega_j . v``) for ``j <= k``."""
        lever = state.points[index][:, None, :] - state.origins[None, :, :]
        rows = np.einsum("nd,pnd->pn", state.axes, _cross(lever, vectors[:, None, :]))
        if not self._all_revolute:
            rows = np.where(self._revolute[None, :], rows, vectors @ state.axes.T)
        return _zero_later_joints(self._joint_ids, rows, index)

    def segment_gradients(
        self, state: ChainState, link: NDArray[np.intp], g_start: FloatArray, g_end: FloatArray
    ) -> FloatArray:
        """Both end points in one :meth:`point_gradients` call, summed."""
        return _two_point_gradients(self, state, link, g_start, g_end)

    def attached_point_gradients(
        self, state: ChainState, link: NDArray[np.intp], points: FloatArray, vectors: FloatArray
    ) -> FloatArray:
        """``omega_j . ((x_p - o_j) x v_p) = (x_p x v_p) . omega_j - v_p . (omega_j x o_j)``."""
        v = np.asarray(vectors, dtype=np.float64)
        rows = _cross(points, v) @ state.axes.T
        rows -= v @ _cross(state.axes, state.origins).T
        return _zero_later_joints(self._joint_ids, rows, link)

    def frame_pose(self, state: ChainState, frame: ChainFrame) -> FramePose:
        """From the forward pass's joint rotations, world axes and origins (no walk)."""
        return frame_pose_from_rotations(
            frame, state.rotations, state.axes, state.points, self._revolute
        )

    def tip_hessian_contraction(self, state: ChainState, force: FloatArray) -> FloatArray:
        """``Gamma_jk = (lambda x omega_u) . J_D``, ``u = min(j, k)``, ``D = max(j, k)``."""
        left = _cross(force, state.axes)
        if not self._all_revolute:
            left = np.where(self._revolute[:, None], left, 0.0)
        m = left @ self._columns(state).T
        return np.triu(m) + np.triu(m, 1).T
