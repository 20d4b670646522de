"""The arm model: a serial chain read from URDF by Pinocchio, evaluated by O(N) kernels.

:class:`Arm` is the one object the rest of hrqp asks about the robot. Pinocchio parses the URDF,
folds fixed joints into placements and, for a branching tree, locks the joints off the path to the
tip (its reduced model). The resulting chain's constant geometry is handed to a
:mod:`hrqp.kinematics` kernel, so no Pinocchio ``Data`` (nv^3 memory) is ever built for the chain.
"""

from __future__ import annotations

import math
import os
import threading
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from hrqp import urdf as urdf_gen
from hrqp._validation import as_array, as_vector, real_number
from hrqp.errors import ModelError, ParameterError, ShapeError, UnknownFrameError, URDFError
from hrqp.frames import ChainFrame, FramePose
from hrqp.kinematics import ChainDescription, ChainState, PlanarKernel, SpatialKernel

FloatArray = NDArray[np.float64]

__all__ = ["Arm"]

_PARALLEL_TOL = 1e-9


def _read_source(source: str | os.PathLike[str]) -> str:
    if isinstance(source, os.PathLike) or (isinstance(source, str) and "<" not in source):
        path = Path(source)
        try:
            return path.read_text()
        except OSError as exc:
            raise URDFError(f"cannot read URDF file {str(path)!r}: {exc}") from exc
    if not isinstance(source, str):
        raise URDFError(f"URDF source must be a path or URDF text, got {type(source).__name__}")
    return source


_PARSER_STACK_PER_JOINT = 16 * 1024
"""Stack bytes per joint for Pinocchio's URDF parser, which recurses once per joint of a chain
(the default 8 MB thread stack overflows near 3500 joints)."""


def _check_joints(root: ET.Element, chain: set[str]) -> None:
    """Refuse what Pinocchio would read silently wrong on the ``chain`` joints.

    A mimic joint or a ``<limit>`` without lower and upper is an error on the path to the tip;
    off it the joint is locked at its neutral value anyway (a gripper's mimicking finger).
    """
    names = {j.get("name") for j in root.iter("joint")}
    for joint in root.iter("joint"):
        name, kind = joint.get("name"), joint.get("type")
        if name not in chain:
            continue
        mimic = joint.find("mimic")
        if mimic is not None:
            master = mimic.get("joint")
            known = "" if master in names else " (a joint the URDF does not contain)"
            raise ModelError(
                f"joint {name!r} mimics joint {master!r}{known}; hrqp does not support coupled "
                "joints: make it fixed, or an independent joint without <mimic>"
            )
        limit = joint.find("limit")
        bounded = kind in ("revolute", "prismatic") and limit is not None
        if bounded and limit.get("lower") is None and limit.get("upper") is None:
            raise ModelError(
                f"joint {name!r} has a <limit> without lower and upper, which URDF reads "
                "as [0, 0] (a frozen joint): give its position limits, or make it "
                "continuous (unbounded) or fixed"
            )


def _parse_on_large_stack(text: str, n_joints: int) -> pin.Model:
    """``pin.buildModelFromXML`` on a thread whose stack fits the parser's recursion."""
    result: dict[str, object] = {}

    def parse() -> None:
        try:
            result["model"] = pin.buildModelFromXML(text)
        except (ValueError, RuntimeError) as exc:
            result["error"] = exc

    stack = max(threading.stack_size(), 32 * 2**20, n_joints * _PARSER_STACK_PER_JOINT)
    previous = threading.stack_size(stack)
    try:
        worker = threading.Thread(target=parse, name="hrqp-urdf-parser")
        worker.start()
    finally:
        threading.stack_size(previous)
    worker.join()
    if "error" in result:
        raise URDFError(f"Pinocchio rejected the URDF: {result['error']}") from result["error"]
    return result["model"]


def _build_model(text: str) -> tuple[pin.Model, ET.Element]:
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise URDFError(f"malformed URDF XML: {exc}") from exc
    if root.tag != "robot":
        raise URDFError(f"URDF root element must be <robot>, got <{root.tag}>")
    return _parse_on_large_stack(text, sum(1 for _ in root.iter("joint"))), root


def _joints_above(model: pin.Model, root: str | None, path: set[int]) -> set[int]:
    """The joints above the one that moves the link ``root`` (all locked); none without one."""
    if root is None:
        return set()
    if not model.existFrame(root):
        raise UnknownFrameError(f"root: no link or frame named {root!r} in the URDF")
    joint = int(model.frames[model.getFrameId(root)].parentJoint)
    above = {int(j) for j in model.supports[joint]} - {0, joint}
    if joint != 0 and joint not in path:
        raise ParameterError(f"root {root!r} is not on the path from the URDF's root to the tip")
    return above


def _locked_values(model: pin.Model, locked: Mapping[str, float]) -> tuple[FloatArray, set[int]]:
    """The configuration the locked joints are fixed at, and those joints' ids."""
    reference = np.asarray(pin.neutral(model), dtype=float).copy()
    ids: set[int] = set()
    for name, value in locked.items():
        if not isinstance(name, str) or not model.existJointName(name):
            raise ParameterError(f"locked: no joint named {name!r} in the URDF")
        jid = int(model.getJointId(name))
        joint = model.joints[jid]
        v = real_number(value, f"locked[{name!r}]")
        if not math.isfinite(v):
            raise ParameterError(f"locked[{name!r}] must be finite, got {v!r}")
        if joint.nq == 2:  # continuous: (cos, sin)
            reference[joint.idx_q : joint.idx_q + 2] = math.cos(v), math.sin(v)
        else:
            low = float(model.lowerPositionLimit[joint.idx_q])
            high = float(model.upperPositionLimit[joint.idx_q])
            if not low - 1e-12 <= v <= high + 1e-12:
                raise ParameterError(
                    f"locked[{name!r}] = {v:g} is outside the joint's limits [{low:g}, {high:g}]"
                )
            reference[joint.idx_q] = v
        ids.add(jid)
    return reference, ids


def _default_tip(model: pin.Model) -> int:
    """Frame id of the chain's tip: a frame named ``tip``, else the deepest frame."""
    if model.existFrame("tip"):
        return int(model.getFrameId("tip"))
    last = model.njoints - 1
    ids = [i for i, f in enumerate(model.frames) if f.parentJoint == last]
    return ids[-1]


def _is_chain(model: pin.Model) -> bool:
    return all(model.parents[i] == i - 1 for i in range(1, model.njoints))


def _motion_axes(joint: pin.JointModel) -> tuple[bool, FloatArray]:
    """Whether a one-dof joint is revolute, and its unit axis in its own frame."""
    data = joint.createData()
    q = np.zeros(joint.nq)
    if joint.nq == 2:  # continuous joint: (cos, sin)
        q[0] = 1.0
    joint.calc(data, q, np.zeros(joint.nv))
    subspace = np.asarray(data.S).reshape(6)
    linear, angular = subspace[:3], subspace[3:]
    if np.linalg.norm(linear) < 1e-12 and abs(np.linalg.norm(angular) - 1) < 1e-9:
        return True, angular / np.linalg.norm(angular)
    if np.linalg.norm(angular) < 1e-12 and abs(np.linalg.norm(linear) - 1) < 1e-9:
        return False, linear / np.linalg.norm(linear)
    raise ModelError(f"unsupported joint {joint.shortname()}")


def _plane_basis(normal: FloatArray) -> FloatArray:
    """In-plane basis ``(e1, e2)`` with ``e1 x e2 = normal``, ``e1`` close to world x."""
    seed = np.eye(3)[0] if abs(normal[0]) < 0.9 else np.eye(3)[1]
    e1 = seed - (seed @ normal) * normal
    e1 /= np.linalg.norm(e1)
    return np.column_stack([e1, np.cross(normal, e1)])


class Arm:
    """A serial chain of revolute, continuous and prismatic joints.

    Build one with :meth:`from_urdf`, :meth:`planar` or :meth:`snake`.

    Configurations ``q`` have Pinocchio's layout (``nq`` entries; a continuous joint takes
    ``(cos, sin)``); velocities and gradients live in the tangent space (``nv`` entries, one per
    joint). Task coordinates are the plane coordinates for a planar chain (``task_dim = 2``) and
    world coordinates otherwise (``task_dim = 3``).

    The chain points are the joint origins followed by the tip, so link ``k`` is the segment
    ``points[k] -> points[k + 1]`` and there are ``nv + 1`` points.
    """

    def __init__(self, model: pin.Model, tip_frame: str, task_dim: int | None, urdf: str) -> None:
        self._model = model
        self._tip = tip_frame
        self._urdf = urdf
        n = model.njoints - 1
        if n < 1:
            raise ModelError("the chain to the tip has no joints")
        revolute = np.empty(n, dtype=bool)
        axis = np.empty((n, 3))
        continuous = np.zeros(n, dtype=bool)
        for i in range(n):  # construction time only
            joint = model.joints[i + 1]
            if joint.nv != 1 or joint.nq not in (1, 2):
                raise ModelError(
                    f"joint {model.names[i + 1]!r} is a {joint.shortname()}; hrqp supports "
                    "revolute, continuous and prismatic joints (no floating base)"
                )
            revolute[i], axis[i] = _motion_axes(joint)
            continuous[i] = joint.nq == 2
        placements = [model.jointPlacements[i] for i in range(1, n + 1)]
        tip = model.frames[model.getFrameId(tip_frame)]
        self._chain = ChainDescription(
            revolute=revolute,
            axis=axis,
            placement_rotation=np.array([p.rotation for p in placements]),
            placement_translation=np.array([p.translation for p in placements]),
            tip_rotation=np.array(tip.placement.rotation),
            tip_translation=np.array(tip.placement.translation),
        )
        self._continuous = continuous
        self._q_index = np.array([model.joints[i + 1].idx_q for i in range(n)])
        lower = np.asarray(model.lowerPositionLimit)[self._q_index].copy()
        upper = np.asarray(model.upperPositionLimit)[self._q_index].copy()
        lower[continuous], upper[continuous] = -np.inf, np.inf
        velocity = np.asarray(model.velocityLimit, dtype=float).copy()
        # URDF writes velocity="0" for "unspecified"; a zero limit would freeze the joint.
        velocity[~(velocity > 0)] = np.inf
        self._lower, self._upper, self._velocity = lower, upper, velocity

        normal = self._planar_normal()
        if task_dim is None:
            task_dim = 2 if normal is not None else 3
        if task_dim == 2:
            if normal is None:
                raise ParameterError("task_dim=2 needs a planar chain; this one is spatial")
            basis = _plane_basis(normal)
            kernel: PlanarKernel | SpatialKernel = PlanarKernel(self._chain, basis)
            self._task_basis = basis
            self._task_origin = kernel.plane_offset * normal
        elif task_dim == 3:
            kernel = SpatialKernel(self._chain)
            self._task_basis = np.eye(3)
            self._task_origin = np.zeros(3)
        else:
            raise ParameterError(f"task_dim must be 2 or 3, got {task_dim!r}")
        self._kernel = kernel
        self._task_dim = int(task_dim)
        self._nq, self._nv = int(model.nq), int(model.nv)
        self._trivial_q = self._nq == self._nv and not continuous.any()

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_urdf(
        cls,
        source: str | os.PathLike[str],
        tip: str | None = None,
        *,
        task_dim: int | None = None,
        root: str | None = None,
        locked: Mapping[str, float] | None = None,
    ) -> Arm:
        """Load a serial chain from a URDF file path or URDF text.

        Parameters
        ----------
        source
            Path to a ``.urdf`` file, or the URDF XML text itself.
        tip
            Link or frame whose origin is the end-effector. Required when the URDF branches; the
            chain from the root to ``tip`` is kept and the other joints are locked at their
            neutral position. Default: the frame named ``tip``, else the last frame of the chain.
        task_dim
            2 (plane coordinates) or 3 (world coordinates). Default: 2 when the chain's motion
            lies in one plane (all revolute axes parallel, origins in the perpendicular plane).
        root
            The chain's first link (the body its first joint moves): the joints above that
            joint are locked (at their ``locked`` values, else at zero), so the chain's base is
            posed where those values put it.
        locked
            ``{joint name: value}`` (rad or m): joints locked at these values (a torso lift, a
            wrist held fixed), on the path to the tip or above ``root``.

        Raises
        ------
        URDFError
            Unreadable file, malformed XML, or a file Pinocchio rejects.
        UnknownFrameError
            ``tip`` names no link or frame.
        ModelError
            A branching tree without ``tip``, a floating base or other unsupported joint, or no
            joint between the root and the tip.
        ParameterError
            ``locked`` names no joint of the URDF, or a value that is not a finite number or is
            outside the joint's limits; ``root`` is not above ``tip``.
        """
        text = _read_source(source)
        model, xml_root = _build_model(text)
        if tip is not None:
            if not model.existFrame(tip):
                raise UnknownFrameError(f"no link or frame named {tip!r} in the URDF")
            tip_id = int(model.getFrameId(tip))
        elif _is_chain(model):
            tip_id = _default_tip(model)
        else:
            raise ModelError("the URDF is a branching tree: name the end-effector with tip=")
        tip_name = model.frames[tip_id].name
        parent = int(model.frames[tip_id].parentJoint)
        for jid in range(1, model.njoints):
            if model.joints[jid].nv > 1 or model.joints[jid].nv == 0:
                raise ModelError(
                    f"joint {model.names[jid]!r} is a {model.joints[jid].shortname()}; "
                    "floating bases and multi-dof joints are not supported"
                )
        path = set(int(j) for j in model.supports[parent])
        above = _joints_above(model, root, path)
        reference, fixed = _locked_values(model, locked or {})
        path -= above | fixed
        _check_joints(xml_root, {str(model.names[j]) for j in path})
        to_lock = [j for j in range(1, model.njoints) if j not in path]
        if to_lock:
            model = pin.buildReducedModel(model, to_lock, reference)
        if not _is_chain(model):  # cannot happen after locking, kept as a guard
            raise ModelError("the path to the tip is not a serial chain")
        return cls(model, tip_name, task_dim, text)

    @classmethod
    def planar(
        cls,
        n_links: int,
        link_length: float | ArrayLike = 0.5,
        *,
        lower: float = -np.pi,
        upper: float = np.pi,
        velocity: float = 2.0,
    ) -> Arm:
        """Planar chain of revolute joints about z (the paper's arms); see :func:`planar_urdf`."""
        text = urdf_gen.planar_urdf(
            n_links, link_length, lower=lower, upper=upper, velocity=velocity
        )
        return cls.from_urdf(text)

    @classmethod
    def snake(
        cls,
        n_links: int,
        link_length: float | ArrayLike = 0.5,
        *,
        lower: float = -np.pi / 2,
        upper: float = np.pi / 2,
        velocity: float = 2.0,
    ) -> Arm:
        """Spatial snake with alternating yaw/pitch joints; see :func:`snake_urdf`."""
        text = urdf_gen.snake_urdf(
            n_links, link_length, lower=lower, upper=upper, velocity=velocity
        )
        return cls.from_urdf(text)

    # ------------------------------------------------------------------ description
    @property
    def model(self) -> pin.Model:
        """Pinocchio model of the chain (the reference; never used in the hot path)."""
        return self._model

    @property
    def urdf(self) -> str:
        """URDF text the arm was built from."""
        return self._urdf

    @property
    def tip_frame(self) -> str:
        """Name of the end-effector frame."""
        return self._tip

    @property
    def nq(self) -> int:
        """Size of a configuration vector."""
        return self._nq

    @property
    def nv(self) -> int:
        """Number of joints (size of velocities and gradients)."""
        return self._nv

    @property
    def n_links(self) -> int:
        """Number of links (segments between chain points) = number of joints."""
        return self._nv

    @property
    def n_points(self) -> int:
        """Number of chain points: the joint origins and the tip."""
        return self._nv + 1

    @property
    def task_dim(self) -> int:
        """Dimension of the task (end-effector position) space: 2 or 3."""
        return self._task_dim

    @property
    def is_planar(self) -> bool:
        """Whether the task coordinates are plane coordinates."""
        return self._task_dim == 2

    @property
    def joint_names(self) -> list[str]:
        """Names of the chain's joints, root first."""
        return [str(self._model.names[i]) for i in range(1, self._model.njoints)]

    @property
    def revolute(self) -> NDArray[np.bool_]:
        """``(nv,)`` True for revolute and continuous joints."""
        return self._chain.revolute.copy()

    @property
    def continuous(self) -> NDArray[np.bool_]:
        """``(nv,)`` True for continuous (unbounded revolute) joints."""
        return self._continuous.copy()

    @property
    def position_lower(self) -> FloatArray:
        """``(nv,)`` lower joint limits (rad or m); ``-inf`` for continuous joints."""
        return self._lower.copy()

    @property
    def position_upper(self) -> FloatArray:
        """``(nv,)`` upper joint limits (rad or m); ``+inf`` for continuous joints."""
        return self._upper.copy()

    @property
    def velocity_limit(self) -> FloatArray:
        """``(nv,)`` joint speed limits (rad/s or m/s); ``inf`` where the URDF gives none."""
        return self._velocity.copy()

    @property
    def task_basis(self) -> FloatArray:
        """``(3, task_dim)``: world position = ``task_origin + task_basis @ task position``."""
        return self._task_basis.copy()

    @property
    def task_origin(self) -> FloatArray:
        """``(3,)`` world position of the task-coordinate origin."""
        return self._task_origin.copy()

    def to_world(self, points: ArrayLike) -> FloatArray:
        """Map task-coordinate points ``(..., task_dim)`` to world coordinates ``(..., 3)``."""
        return self._task_origin + np.asarray(points, dtype=float) @ self._task_basis.T

    # ------------------------------------------------------------------ configurations
    def neutral(self) -> FloatArray:
        """The zero configuration (all joint coordinates zero)."""
        return np.asarray(pin.neutral(self._model), dtype=float).copy()

    def joint_coordinates(self, q: ArrayLike) -> FloatArray:
        """``(nv,)`` joint angles (rad) or displacements (m) of configuration ``q``."""
        q = as_vector(q, self._nq, "q")
        return self._theta(q)

    def _theta(self, q: FloatArray) -> FloatArray:
        if self._trivial_q:
            return q
        theta = q[self._q_index]
        c = self._continuous
        theta[c] = np.arctan2(q[self._q_index[c] + 1], q[self._q_index[c]])
        return theta

    def configuration(self, theta: ArrayLike) -> FloatArray:
        """Configuration ``q`` with joint coordinates ``theta`` ``(nv,)``."""
        theta = as_vector(theta, self._nv, "theta")
        if self._trivial_q:
            return theta.copy()
        q = np.empty(self._nq)
        q[self._q_index] = theta
        c = self._continuous
        q[self._q_index[c]] = np.cos(theta[c])
        q[self._q_index[c] + 1] = np.sin(theta[c])
        return q

    def integrate(self, q: ArrayLike, v: ArrayLike) -> FloatArray:
        """Configuration reached from ``q`` by the tangent displacement ``v`` ``(nv,)``."""
        q = as_vector(q, self._nq, "q")
        v = as_vector(v, self._nv, "v")
        if self._trivial_q:
            return q + v
        return self.configuration(self._theta(q) + v)

    def difference(self, q0: ArrayLike, q1: ArrayLike) -> FloatArray:
        """Tangent displacement ``v`` with ``integrate(q0, v) == q1`` (angles wrapped)."""
        d = self._theta(as_vector(q1, self._nq, "q1")) - self._theta(as_vector(q0, self._nq, "q0"))
        if not self._trivial_q:
            c = self._continuous
            d[c] = np.angle(np.exp(1j * d[c]))
        return d

    def random_configuration(self, rng: np.random.Generator, margin: float = 0.0) -> FloatArray:
        """Uniform random configuration inside the limits (``[-pi, pi]`` when unbounded)."""
        lo = np.where(np.isfinite(self._lower), self._lower, -np.pi) + margin
        hi = np.where(np.isfinite(self._upper), self._upper, np.pi) - margin
        return self.configuration(rng.uniform(lo, hi))

    # ------------------------------------------------------------------ kinematics
    def kinematics(self, q: ArrayLike) -> ChainState:
        """Chain state at ``q``: points, tip, and on demand Jacobian and force mapping.

        One call per control tick serves every consumer (potentials, laws, constraints).
        """
        q = as_vector(q, self._nq, "q")
        return self._kernel.forward(self._theta(q))

    def advance(self, state: ChainState, displacement: FloatArray) -> ChainState:
        """The chain state after the tangent ``displacement`` ``(nv,)`` from ``state``.

        The same configuration as :meth:`integrate` followed by :meth:`kinematics`, without the
        input checks (the controllers' post-step checks call it with their own commands).
        """
        return self._kernel.forward(state.theta + displacement)

    def advanced_points(self, state: ChainState, displacement: FloatArray) -> FloatArray:
        """``(nv + 1, task_dim)`` chain points after the tangent ``displacement`` from ``state``.

        :meth:`advance`'s points alone (what a post-step check of distances needs).
        """
        return self._kernel.points_at(state.theta + displacement)

    def points(self, q: ArrayLike) -> FloatArray:
        """``(nv + 1, task_dim)`` chain points: joint origins, then the tip (m)."""
        return self.kinematics(q).points

    def link_lengths(self, q: ArrayLike | None = None) -> FloatArray:
        """``(n_links,)`` lengths of the segments between chain points at ``q`` (m).

        ``q`` defaults to the neutral configuration; with revolute joints only the lengths do
        not depend on it (the links are rigid).
        """
        points = self.kinematics(self.neutral() if q is None else q).points
        return np.linalg.norm(np.diff(points, axis=0), axis=1)

    def tip_position(self, q: ArrayLike) -> FloatArray:
        """``(task_dim,)`` end-effector position ``x = f(q)`` (eq. 1), metres."""
        return self.kinematics(q).tip_position.copy()

    def tip_jacobian(self, q: ArrayLike) -> FloatArray:
        """``(task_dim, nv)`` Jacobian ``J = df/dq`` of the tip position."""
        return self.kinematics(q).tip_jacobian()

    def joint_torques(self, q: ArrayLike, forces: ArrayLike) -> FloatArray:
        """Generalised forces ``Q = sum_k J_k^T F_k`` of forces at the chain points (eq. 16).

        Parameters
        ----------
        q
            Configuration.
        forces
            ``(nv + 1, task_dim)`` forces (N) at the chain points.

        Returns
        -------
        ndarray
            ``(nv,)`` joint torques, computed in O(N) without building any point Jacobian.
        """
        forces = as_array(forces, (self.n_points, self._task_dim), "forces")
        return self.kinematics(q).joint_torques(forces)

    def tip_hessian(self, q: ArrayLike, force: ArrayLike) -> FloatArray:
        """``Gamma = sum_i lambda_i d^2 f_i/dq dq`` for an end-effector force (eq. 7)."""
        force = as_vector(force, self._task_dim, "force")
        return self.kinematics(q).tip_hessian_contraction(force)

    def frame(self, spec: str | int, offset: ArrayLike | None = None) -> ChainFrame:
        """A frame fixed to a body of the chain, for tasks on any frame.

        Parameters
        ----------
        spec
            A URDF link or frame name (``"tip"`` or the tip's own name: the end-effector), or
            a chain point index ``k``: joint ``k``'s frame (its origin is chain point ``k``)
            for ``0 <= k < nv``, the tip frame for ``k = nv``.
        offset
            ``(3,)`` translation (m) in the frame's own axes: a point fixed to the frame (a
            tool centre point, a point along a link).

        Raises
        ------
        UnknownFrameError
            No such link, frame or chain point.
        ParameterError
            The frame is fixed to the base (no joint moves it).
        """
        chain, model = self._chain, self._model
        if isinstance(spec, bool) or not isinstance(spec, str | int | np.integer):
            raise UnknownFrameError(
                f"frame must be a link/frame name or a chain point, got {spec!r}"
            )
        if isinstance(spec, str) and spec in ("tip", self._tip):
            spec = self.nv
        if isinstance(spec, str):
            if not model.existFrame(spec):
                raise UnknownFrameError(f"no link or frame named {spec!r} on the chain")
            info = model.frames[model.getFrameId(spec)]
            joint = int(info.parentJoint) - 1
            if joint < 0:
                raise ParameterError(f"frame {spec!r} is fixed to the base: no joint moves it")
            name = spec
            rotation = np.array(info.placement.rotation)
            translation = np.array(info.placement.translation)
        else:
            k = int(spec)
            if not 0 <= k <= self.nv:
                raise UnknownFrameError(f"chain point {k} does not exist (0 to {self.nv})")
            name, joint = ("tip", self.nv - 1) if k == self.nv else (f"joint {k}", k)
            rotation = chain.tip_rotation.copy() if k == self.nv else np.eye(3)
            translation = chain.tip_translation.copy() if k == self.nv else np.zeros(3)
        if offset is not None:
            shift = as_vector(offset, 3, "offset")
            translation = translation + rotation @ shift
        return ChainFrame(name, joint, rotation, translation)

    def frame_pose(self, frame: ChainFrame, state: ChainState) -> FramePose:
        """World pose and world-aligned ``(6, nv)`` Jacobian of ``frame`` at ``state``; O(joint)."""
        if not 0 <= frame.joint < self.nv:
            raise ShapeError(
                f"frame {frame.name!r} is on joint {frame.joint}; this arm has {self.nv}"
            )
        return state.frame_pose(frame)

    def point_jacobians(self, q: ArrayLike) -> FloatArray:
        """``(nv + 1, task_dim, nv)`` Jacobians of all chain points (O(N^2): for checks only)."""
        state = self.kinematics(q)
        n, d = self.n_points, self._task_dim
        out = np.empty((n, d, self._nv))
        basis = np.eye(n * d).reshape(n * d, n, d)
        for row in range(n * d):  # J^T e = the torque of a unit force: exact by construction
            out.reshape(n * d, self._nv)[row] = state.joint_torques(basis[row])
        return out

    # ------------------------------------------------------------------ misc
    def _planar_normal(self) -> FloatArray | None:
        """The common revolute axis if the chain moves in one plane, else ``None``."""
        chain = self._chain
        _, origins, axes = chain.zero_configuration_frames()
        rev = axes[chain.revolute]
        if rev.shape[0] == 0:
            return None
        normal = rev[0] / np.linalg.norm(rev[0])
        normal = normal * np.sign(normal[np.argmax(np.abs(normal))])
        if np.abs(np.cross(rev, normal)).max() > _PARALLEL_TOL:
            return None
        if np.abs((origins[1:] - origins[1]) @ normal).max() > _PARALLEL_TOL:
            return None
        prismatic = axes[~chain.revolute]
        if prismatic.shape[0] and np.abs(prismatic @ normal).max() > _PARALLEL_TOL:
            return None
        return normal

    def __repr__(self) -> str:
        kind = "planar" if self.is_planar else "spatial"
        return f"Arm({kind}, nv={self._nv}, nq={self._nq}, tip={self._tip!r})"
