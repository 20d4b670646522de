"""Equilibrium of the elastic chain: the minimum of V on the self-motion manifold (eq. 4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp._validation import as_vector, positive
from hrqp.arm import Arm
from hrqp.laws import kkt_step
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
    grad = potential.gradient(state)
    lam = np.linalg.lstsq(jac.T, grad, rcond=None)[0]
    projected = grad - jac.T @ lam
    return float(np.linalg.norm(target - state.tip_position)), float(np.linalg.norm(projected)), lam


def _descend(
    arm: Arm,
    potential: Potential,
    q: FloatArray,
    task: FloatArray,
    projected: FloatArray,
    alpha: float,
    step: float,
    max_joint_step: float,
) -> tuple[FloatArray, float]:
    """One iteration: the task step plus the largest null step ``-alpha P grad V`` that lowers V.

    The task step alone may raise ``V`` (it moves the tip); the null step must lower it from
    there. ``alpha`` is halved until it does (the electric field's curvature varies by orders of
    magnitude) and grown again after a success. Returns the new ``q`` and ``alpha``.
    """
    value = potential.value(arm.kinematics(arm.integrate(q, task)))
    while True:
        null = -alpha * projected
        largest = float(np.abs(null).max())
        if largest > max_joint_step:
            null *= max_joint_step / largest
        trial = arm.integrate(q, task + null)
        if potential.value(arm.kinematics(trial)) <= value:
            return trial, min(alpha * 1.5, 1e3 * step)
        alpha *= 0.5
        if alpha < 1e-12 * step:  # V cannot fall any more at this precision
            return arm.integrate(q, task), alpha  # no decrease found: the task step only


def _newton_polish(arm: Arm, potential: Potential, q: FloatArray, target: FloatArray) -> FloatArray:
    """Newton steps on the stationarity conditions (eq. 5) to machine precision."""
    for _ in range(20):
        state = arm.kinematics(q)
        dq, _ = kkt_step(state, potential, target - state.tip_position)
        q = arm.integrate(q, dq)
        if np.linalg.norm(dq) < 1e-14:
            break
    return q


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
    max_joint_step: float = 0.05,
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
    max_joint_step
        Largest joint change of one iteration (rad); longer steps are scaled down.
    """
    target = as_vector(target, arm.task_dim, "target")
    q = as_vector(q_init, arm.nq, "q_init").copy()
    has_hessian = potential.has_hessian
    if step is None:
        if has_hessian:
            step = 1.0 / float(np.linalg.eigvalsh(potential.hessian(arm.kinematics(q)))[-1])
        else:
            step = 1e-2
    step = positive(step, "step")
    # Each iteration: a Gauss-Newton step onto the task (eq. 8) plus a step -alpha P grad V along
    # the self-motion manifold (eq. 9). alpha adapts: halved when V does not fall (the electric
    # field's curvature varies by orders of magnitude), grown again after a success.
    # With a Hessian, Newton steps finish from 1e-6 faster than the first-order flow.
    flow_tol = max(tol, 1e-6) if (polish and has_hessian) else tol
    alpha = step
    iterations = 0
    for iterations in range(1, max_iter + 1):  # noqa: B007 - count is reported
        state = arm.kinematics(q)
        jac = state.tip_jacobian()
        grad = potential.gradient(state)
        gram = jac @ jac.T
        error = target - state.tip_position
        task = jac.T @ np.linalg.solve(gram, error)
        projected = grad - jac.T @ np.linalg.solve(gram, jac @ grad)
        if np.linalg.norm(error) < flow_tol and np.linalg.norm(projected) < flow_tol:
            break
        largest = float(np.abs(task).max())
        if largest > max_joint_step:  # far from the target the Gauss-Newton step is not safe
            task *= max_joint_step / largest
        q, alpha = _descend(arm, potential, q, task, projected, alpha, step, max_joint_step)
    if polish and has_hessian:
        q = _newton_polish(arm, potential, q, target)
    err, proj, lam = _residuals(arm, potential, q, target)
    return EquilibriumResult(q, bool(err < tol and proj < tol), iterations, err, proj, lam)
