"""Redundancy-resolution laws of the paper's section 2, behind one contract.

Every law answers ``step(q, target, dt, target_velocity=None)`` with the joint velocity command
``qdot`` ``(nv,)``. The commanded task velocity closes the loop on the tip position,

    xdot = target_velocity + task_gain (target - f(q)),

so tracking error does not accumulate under discrete integration.

The pseudo-inverse is always taken through the small ``task_dim x task_dim`` system ``J J^T``
(never an ``nv x nv`` matrix), damped only near singularities:
``J+ = J^T (J J^T + mu^2 I)^-1`` with ``mu^2 = mu_max^2 (1 - (sigma_min/eps)^2)`` when the smallest
singular value ``sigma_min`` falls below ``eps`` and ``mu = 0`` otherwise.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp._validation import as_vector, positive
from hrqp.arm import Arm
from hrqp.errors import ParameterError, ShapeError
from hrqp.kinematics import ChainState
from hrqp.potentials import Potential

FloatArray = NDArray[np.float64]

__all__ = [
    "GradientProjection",
    "ImpedanceExtrapolation",
    "PseudoInverse",
    "ResolutionLaw",
    "damped_gram_solve",
    "kkt_step",
]


def damped_gram_solve(
    jacobian: FloatArray, rhs: FloatArray, eps: float, mu_max: float
) -> FloatArray:
    """Solve ``(J J^T + mu^2 I) y = rhs`` with singularity-adaptive damping ``mu``.

    Parameters
    ----------
    jacobian
        ``(m, n)`` task Jacobian.
    rhs
        ``(m,)`` right-hand side.
    eps
        Singular-value threshold below which damping starts (same units as ``J``).
    mu_max
        Damping at an exact singularity.
    """
    gram = jacobian @ jacobian.T
    if gram.shape[0] == 2:
        # Closed form for the planar case: numpy's LAPACK wrappers cost more than the math.
        a, b, d = gram[0, 0], gram[0, 1], gram[1, 1]
        half_tr = 0.5 * (a + d)
        lam_min = half_tr - math.sqrt(max(half_tr * half_tr - (a * d - b * b), 0.0))
        mu2 = mu_max * mu_max * (1.0 - lam_min / (eps * eps)) if lam_min < eps * eps else 0.0
        a, d = a + mu2, d + mu2
        det = a * d - b * b
        r0, r1 = rhs[0], rhs[1]
        return np.array([(d * r0 - b * r1) / det, (a * r1 - b * r0) / det])
    lam_min = float(np.linalg.eigvalsh(gram)[0])
    mu2 = mu_max * mu_max * (1.0 - lam_min / (eps * eps)) if lam_min < eps * eps else 0.0
    return np.linalg.solve(gram + mu2 * np.eye(gram.shape[0]), rhs)


class ResolutionLaw(ABC):
    """Common machinery of the laws: input checks and the closed-loop task velocity.

    Parameters
    ----------
    arm
        The arm.
    task_gain
        Proportional gain on the tip position error (1/s).
    singular_eps
        Smallest singular value of ``J`` (m/rad) below which the inverse is damped.
    damping
        Damping ``mu_max`` at a singularity (m/rad).
    max_point_step
        Step control: the most any chain point may move in one tick (m); ``None`` for no cap.
    clearance_fraction
        Step control near obstacles: no chain point moves more than this fraction of the current
        distance from the links to the obstacles' charges in one tick, so a discrete tick cannot
        carry a link through an obstacle that the continuous field would repel (line charges are
        no barrier). Applies when the law's potential has a singular set (an electric field);
        ``None`` disables it.

    Notes
    -----
    The step control scales the whole command ``qdot`` by one factor, so its direction (and the
    task/null-space split) is kept; the tick is just shorter in effect.
    """

    potential: Potential | None = None

    def __init__(
        self,
        arm: Arm,
        *,
        task_gain: float = 10.0,
        singular_eps: float = 1e-3,
        damping: float = 1e-2,
        max_point_step: float | None = None,
        clearance_fraction: float | None = 0.5,
    ) -> None:
        self.arm = arm
        self.task_gain = positive(task_gain, "task_gain", allow_zero=True)
        self.singular_eps = positive(singular_eps, "singular_eps")
        self.damping = positive(damping, "damping", allow_zero=True)
        self.max_point_step = (
            math.inf if max_point_step is None else positive(max_point_step, "max_point_step")
        )
        self.clearance_fraction = (
            None
            if clearance_fraction is None
            else positive(clearance_fraction, "clearance_fraction")
        )
        self._m = arm.task_dim

    def task_velocity(
        self, state: ChainState, target: ArrayLike, target_velocity: ArrayLike | None
    ) -> FloatArray:
        """``xdot = target_velocity + task_gain (target - x)`` (m/s)."""
        xdot = self.task_gain * (as_vector(target, self._m, "target") - state.tip_position)
        if target_velocity is not None:
            xdot += as_vector(target_velocity, self._m, "target_velocity")
        return xdot

    def step(
        self,
        q: ArrayLike,
        target: ArrayLike,
        dt: float,
        target_velocity: ArrayLike | None = None,
    ) -> FloatArray:
        """Joint velocity command ``qdot`` ``(nv,)`` (rad/s) for one control tick of ``dt`` s.

        Raises
        ------
        ShapeError, NonFiniteError
            ``q``, ``target`` or ``target_velocity`` has the wrong shape or holds NaN/inf.
        ParameterError
            ``dt`` is not a finite positive number.
        """
        if not (isinstance(dt, int | float) and 0.0 < dt < math.inf):
            dt = positive(dt, "dt")
        state = self.arm.kinematics(q)
        qdot = self.command(state, self.task_velocity(state, target, target_velocity), dt)
        return self.limit_step(state, qdot, dt)

    def limit_step(self, state: ChainState, qdot: FloatArray, dt: float) -> FloatArray:
        """Scale ``qdot`` so that no chain point moves farther than allowed in one tick."""
        allowed = self.max_point_step
        if self.clearance_fraction is not None and self.potential is not None:
            distance = self.potential.singular_distance(None, state)
            if distance < math.inf:
                allowed = min(allowed, self.clearance_fraction * distance)
        if allowed == math.inf:
            return qdot
        v = state.point_velocities(qdot)
        travel = math.sqrt(float(np.max(np.einsum("kd,kd->k", v, v)))) * dt
        return qdot * (allowed / travel) if travel > allowed else qdot

    @abstractmethod
    def command(self, state: ChainState, xdot: FloatArray, dt: float) -> FloatArray:
        """Joint velocity for the task velocity ``xdot`` at ``state``."""


class PseudoInverse(ResolutionLaw):
    """The baseline ``qdot = J+ xdot`` (eq. 8 per unit time): minimum-norm, not repeatable."""

    def command(self, state: ChainState, xdot: FloatArray, dt: float) -> FloatArray:
        """``J+ xdot``."""
        jac = state.tip_jacobian()
        return jac.T @ damped_gram_solve(jac, xdot, self.singular_eps, self.damping)


class GradientProjection(ResolutionLaw):
    """Gradient projection, eq. 11: ``qdot = J+ xdot - null_gain (I - J+ J) grad V``.

    Parameters
    ----------
    arm
        The arm.
    potential
        ``V`` (stiffness, electric field or their sum).
    null_gain
        Gain on the projected gradient (rad/s per N m).
    **kwargs
        ``task_gain``, ``singular_eps``, ``damping`` of :class:`ResolutionLaw`.

    Notes
    -----
    Both terms share one solve: ``qdot = J^T y - null_gain g`` with
    ``(J J^T) y = xdot + null_gain J g``; with ``mu = 0`` this is exactly eq. 11.
    """

    def __init__(
        self, arm: Arm, potential: Potential, *, null_gain: float = 1.0, **kwargs: float
    ) -> None:
        super().__init__(arm, **kwargs)
        if potential.nv != arm.nv:
            raise ShapeError(f"potential has nv={potential.nv}, arm has nv={arm.nv}")
        self.potential = potential
        self.null_gain = positive(null_gain, "null_gain", allow_zero=True)

    def command(self, state: ChainState, xdot: FloatArray, dt: float) -> FloatArray:
        """Eq. 11 at ``state``."""
        jac = state.tip_jacobian()
        grad = self.potential.gradient(None, state)
        ng = self.null_gain
        y = damped_gram_solve(jac, xdot + ng * (jac @ grad), self.singular_eps, self.damping)
        return jac.T @ y - ng * grad


def kkt_step(
    state: ChainState, potential: Potential, dx: FloatArray, *, correct: bool = True
) -> tuple[FloatArray, FloatArray]:
    """Newton step on the stationarity conditions of eq. 4 for a tip displacement ``dx``.

    Solves ``[K - Gamma, -J^T; J, 0] [dq; dlambda] = [-r; dx]`` with the equilibrium residual
    ``r = grad V - J^T lambda`` and ``lambda = (J J^T)^-1 J grad V`` the end-effector force. At an
    equilibrium (``r = 0``) ``dq`` is exactly eq. 7,
    ``dq = (K - Gamma)^-1 J^T (J (K - Gamma)^-1 J^T)^-1 dx``; away from it the ``r`` term pulls the
    chain back onto the equilibrium manifold (``correct=False`` drops it: the literal eq. 7).

    Returns
    -------
    dq, lam
        ``(nv,)`` joint displacement and ``(task_dim,)`` end-effector force ``lambda``.
    """
    jac = state.tip_jacobian()
    grad = potential.gradient(None, state)
    lam = np.linalg.solve(jac @ jac.T, jac @ grad)
    hess = potential.hessian(None, state) - state.tip_hessian_contraction(lam)
    # One factorisation serves both H^-1 J^T and H^-1 r.
    rhs = np.column_stack([jac.T, grad - jac.T @ lam]) if correct else jac.T
    sol = np.linalg.solve(hess, rhs)
    h_jt = sol[:, : jac.shape[0]]
    schur = jac @ h_jt
    if correct:
        h_r = sol[:, -1]
        dlam = np.linalg.solve(schur, dx + jac @ h_r)
        return h_jt @ dlam - h_r, lam
    return h_jt @ np.linalg.solve(schur, dx), lam


class ImpedanceExtrapolation(ResolutionLaw):
    """Mussa-Ivaldi and Hogan's impedance extrapolation, eq. 7.

    ``dq = (K - Gamma)^-1 J^T (J (K - Gamma)^-1 J^T)^-1 dx`` with ``dx = xdot dt`` and
    ``Gamma_jk = sum_i lambda_i d^2 f_i / dq_j dq_k`` from the kinematic Hessians; the command is
    ``dq / dt``. By default each tick also removes the equilibrium residual (see :func:`kkt_step`),
    which keeps the chain on the equilibrium manifold under discrete integration.

    Parameters
    ----------
    arm
        The arm.
    potential
        A potential with a Hessian (``K`` for :class:`~hrqp.potentials.StiffnessPotential`).
    correct
        Whether to add the residual correction (``False``: the literal eq. 7).
    **kwargs
        ``task_gain`` etc. of :class:`ResolutionLaw`.
    """

    def __init__(
        self, arm: Arm, potential: Potential, *, correct: bool = True, **kwargs: float
    ) -> None:
        super().__init__(arm, **kwargs)
        if potential.nv != arm.nv:
            raise ShapeError(f"potential has nv={potential.nv}, arm has nv={arm.nv}")
        try:
            potential.hessian(arm.neutral())
        except NotImplementedError as exc:
            raise ParameterError("ImpedanceExtrapolation needs a potential with a Hessian") from exc
        self.potential = potential
        self.correct = bool(correct)

    def command(self, state: ChainState, xdot: FloatArray, dt: float) -> FloatArray:
        """Eq. 7 displacement for ``dx = xdot dt``, divided by ``dt``."""
        dq, _ = kkt_step(state, self.potential, xdot * dt, correct=self.correct)
        return dq / dt
