"""Equilibrium of the elastic chain: the minimum of V on the self-motion manifold (eq. 4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp._validation import as_vector, positive
from hrqp.arm import Arm
from hrqp.laws import GradientProjection, kkt_step
from hrqp.potentials import Potential

FloatArray = NDArray[np.float64]

__all__ = ["EquilibriumResult", "equilibrium"]


@dataclass(frozen=True)
class EquilibriumResult:
    """Outcome of :func:`equilibrium`.

    Attributes
    ----------
    q
        ``(nq,)`` configuration found.
    converged
        Whether both the task error and the projected gradient fell below ``tol``.
    iterations
        Gradient-projection iterations used (Newton polish steps not counted).
    task_error
        ``|x - f(q)|`` at ``q`` (m).
    projected_gradient
        ``|(I - J+ J) grad V|`` at ``q``: zero at an equilibrium (eq. 5).
    force
        End-effector force ``lambda`` with ``grad V = J^T lambda`` (eq. 5), N.
    """

    q: FloatArray
    converged: bool
    iterations: int
    task_error: float
    projected_gradient: float
    force: FloatArray


def _residuals(arm: Arm, potential: Potential, q: FloatArray, target: FloatArray) -> tuple:
    state = arm.kinematics(q)
    jac = state.tip_jacobian()
    grad = potential.gradient(None, state)
    lam = np.linalg.lstsq(jac.T, grad, rcond=None)[0]
    projected = grad - jac.T @ lam
    return float(np.linalg.norm(target - state.tip_position)), float(np.linalg.norm(projected)), lam


def equilibrium(
    arm: Arm,
    potential: Potential,
    target: ArrayLike,
    q_init: ArrayLike,
    *,
    tol: float = 1e-10,
    max_iter: int = 20000,
    step: float | None = None,
    polish: bool = True,
) -> EquilibriumResult:
    """Minimum of ``V(q)`` subject to ``f(q) = target`` reached from ``q_init`` (eq. 4).

    The search is the gradient-projection law itself (section 2.2): each iteration takes a full
    Gauss-Newton step on the task and a step ``-step * P grad V`` along the self-motion manifold
    (eqs. 8-9), until ``P grad V`` vanishes. Where the potential has a Hessian, a few Newton steps
    on the stationarity conditions (eq. 5, :func:`~hrqp.laws.kkt_step`) finish the job to machine
    precision.

    Parameters
    ----------
    arm, potential
        The chain and its potential.
    target
        ``(task_dim,)`` end-effector position (m).
    q_init
        ``(nq,)`` starting configuration; the result is the local minimum its flow reaches.
    tol
        Tolerance on the task error (m) and the projected gradient norm.
    max_iter
        Maximum gradient-projection iterations.
    step
        Gradient step (rad per N m). Default: ``1 / lambda_max(Hessian)`` at ``q_init`` where a
        Hessian exists, else ``1e-2``.
    polish
        Finish with Newton steps when the potential has a Hessian.
    """
    target = as_vector(target, arm.task_dim, "target")
    q = as_vector(q_init, arm.nq, "q_init").copy()
    if step is None:
        try:
            step = 1.0 / float(np.linalg.eigvalsh(potential.hessian(q))[-1])
        except NotImplementedError:
            step = 1e-2
    step = positive(step, "step")
    # task_gain * dt = 1: the task part of each iteration is a full Gauss-Newton correction.
    law = GradientProjection(arm, potential, null_gain=1.0, task_gain=1.0 / step)
    iterations = 0
    for iterations in range(1, max_iter + 1):
        qdot = law.step(q, target, step)
        q = arm.integrate(q, step * qdot)
        if iterations % 25 == 0:
            err, proj, _ = _residuals(arm, potential, q, target)
            if err < tol and proj < tol:
                break
    has_hessian = True
    try:
        potential.hessian(q)
    except NotImplementedError:
        has_hessian = False
    if polish and has_hessian:
        for _ in range(20):
            state = arm.kinematics(q)
            dq, _ = kkt_step(state, potential, target - state.tip_position)
            q = arm.integrate(q, dq)
            if np.linalg.norm(dq) < 1e-14:
                break
    err, proj, lam = _residuals(arm, potential, q, target)
    return EquilibriumResult(q, bool(err < tol and proj < tol), iterations, err, proj, lam)
