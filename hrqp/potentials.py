"""Potential fields over the joint space: the contract, the joint stiffness, and their sum.

Every potential ``V(q)`` in hrqp is evaluated on the tick's :class:`~hrqp.kinematics.ChainState`
(``arm.kinematics(q)``), so that one forward-kinematics pass serves every potential and the
control law: ``value(state)`` and ``gradient(state)`` (the gradient lives in the tangent space,
``(nv,)``); what else a potential can do it declares (:attr:`Potential.has_hessian`,
:attr:`Potential.stiff`).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp._validation import as_vector, real_array
from hrqp.arm import Arm
from hrqp.errors import ParameterError, ShapeError
from hrqp.kinematics import ChainState

FloatArray = NDArray[np.float64]

__all__ = ["Field", "Potential", "StiffnessPotential"]


class Potential(ABC):
    """A scalar potential ``V(q)`` whose negative gradient drives the null-space motion (eq. 11).

    Subclasses implement :meth:`value` and :meth:`gradient`; those with a closed-form Hessian
    set :attr:`has_hessian` and implement :meth:`hessian` (needed by
    :class:`~hrqp.laws.ImpedanceExtrapolation`).
    """

    nv: int

    has_hessian: bool = False
    """Whether :meth:`hessian` has a closed form."""

    stiff: bool = False
    """Whether the curvature is unbounded (near charges): the laws then control their step."""

    thread_safe: bool = False
    """Whether two threads may evaluate :meth:`gradient` at two states at once (the step
    control then evaluates its probe beside the tick's own gradient, on long chains)."""

    @abstractmethod
    def value(self, state: ChainState) -> float:
        """Potential energy at the state's configuration (J).

        Parameters
        ----------
        state
            The chain state at ``q`` (``arm.kinematics(q)``).
        """

    @abstractmethod
    def gradient(self, state: ChainState) -> FloatArray:
        """``(nv,)`` gradient ``grad V(q)`` in the tangent space (N m per rad, N per m)."""

    def hessian(self, state: ChainState) -> FloatArray:
        """``(nv, nv)`` Hessian of ``V`` at ``q``, where it has a closed form (:attr:`has_hessian`).

        Raises
        ------
        ParameterError
            The potential has no closed-form Hessian.
        """
        raise ParameterError(f"{type(self).__name__} has no closed-form Hessian")

    def singular_distance(self, state: ChainState) -> float:
        """Distance (m) from the links to where this potential is singular; ``inf`` if nowhere.

        The laws' step control keeps each tick's motion below a fraction of it.
        """
        return float("inf")

    def __add__(self, other: Potential) -> Field:
        if not isinstance(other, Potential):
            return NotImplemented
        return Field([self, other])


class StiffnessPotential(Potential):
    """Joint stiffness ``V(q) = 1/2 (q - q0)^T K (q - q0)`` of the elastic chain (eq. 3).

    Parameters
    ----------
    K
        Stiffness (N m/rad): a positive scalar (``K = k I``), an ``(nv,)`` vector of positive
        diagonal entries, or an ``(nv, nv)`` symmetric positive definite matrix. A diagonal matrix
        is stored as its diagonal, so evaluation stays O(N).
    q0
        Relaxation configuration ``q_0`` (eq. 2): ``(nq,)`` for ``arm``, else ``(nv,)``.
    arm
        Arm whose joint coordinates ``q`` lives in (needed for continuous joints, where the
        difference ``q - q0`` is the wrapped angle). Without an arm, no angle is wrapped.

    Raises
    ------
    ParameterError
        ``K`` is not symmetric positive definite.
    ShapeError
        ``K`` or ``q0`` has the wrong shape.
    """

    has_hessian = True
    thread_safe = True

    def __init__(self, K: ArrayLike, q0: ArrayLike, arm: Arm | None = None) -> None:
        self._arm = arm
        if arm is not None:
            self.nv = arm.nv
            self._theta0 = arm.joint_coordinates(as_vector(q0, arm.nq, "q0"))
            self._wrap = arm.continuous
        else:
            q0 = real_array(q0, "q0")
            if q0.ndim != 1:
                raise ShapeError(f"q0 must be a vector, got shape {q0.shape}")
            self.nv = q0.shape[0]
            self._theta0 = as_vector(q0, self.nv, "q0").copy()
            self._wrap = np.zeros(self.nv, dtype=bool)
        self._any_wrap = bool(self._wrap.any())
        self._diag, self._matrix = self._parse_stiffness(K, self.nv)

    @staticmethod
    def _parse_stiffness(K: ArrayLike, n: int) -> tuple[FloatArray | None, FloatArray | None]:
        k = real_array(K, "K")
        if not np.isfinite(k).all():
            raise ParameterError("K holds NaN or inf")
        if k.ndim == 0:
            k = np.full(n, float(k))
        if k.ndim == 2 and k.shape == (n, n) and np.array_equal(k, np.diag(np.diag(k))):
            k = np.diag(k).copy()
        if k.ndim == 1:
            if k.shape != (n,):
                raise ShapeError(f"diagonal K must have shape ({n},), got {k.shape}")
            if not (k > 0).all():
                raise ParameterError("K must be positive definite: diagonal entries must be > 0")
            return k.copy(), None
        if k.shape != (n, n):
            raise ShapeError(f"K must be a scalar, ({n},) or ({n}, {n}), got {k.shape}")
        if not np.allclose(k, k.T, rtol=1e-12, atol=1e-12 * np.abs(k).max()):
            raise ParameterError("K must be symmetric")
        try:
            np.linalg.cholesky(k)
        except np.linalg.LinAlgError as exc:
            raise ParameterError("K must be positive definite") from exc
        return None, 0.5 * (k + k.T)

    @property
    def stiffness(self) -> FloatArray:
        """``(nv, nv)`` stiffness matrix ``K``."""
        return np.diag(self._diag) if self._diag is not None else self._matrix.copy()

    @property
    def relaxation(self) -> FloatArray:
        """``(nv,)`` relaxation joint coordinates ``q_0``."""
        return self._theta0.copy()

    def deflection(self, state: ChainState) -> FloatArray:
        """``(nv,)`` joint deflection ``q - q0`` (angles wrapped for continuous joints)."""
        d = state.theta - self._theta0
        if self._any_wrap:
            d[self._wrap] = np.angle(np.exp(1j * d[self._wrap]))
        return d

    def value(self, state: ChainState) -> float:
        """``V = 1/2 (q - q0)^T K (q - q0)`` (eq. 3), joules."""
        d = self.deflection(state)
        kd = self._diag * d if self._diag is not None else self._matrix @ d
        return 0.5 * float(d @ kd)

    def gradient(self, state: ChainState) -> FloatArray:
        """``grad V = K (q - q0)``: the joint torques ``Q_i`` of eq. 2."""
        d = self.deflection(state)
        return self._diag * d if self._diag is not None else self._matrix @ d

    def hessian(self, state: ChainState) -> FloatArray:
        """The constant Hessian ``K``."""
        return self.stiffness


class Field(Potential):
    """Sum of potentials, itself a potential: ``V = sum_i V_i``.

    Parameters
    ----------
    terms
        Potentials over the same joint space (same ``nv``).
    """

    def __init__(self, terms: Iterable[Potential]) -> None:
        flat: list[Potential] = []
        for term in terms:
            if not isinstance(term, Potential):
                raise ParameterError(f"Field terms must be potentials, got {type(term).__name__}")
            flat.extend(term.terms if isinstance(term, Field) else [term])
        if not flat:
            raise ParameterError("a Field needs at least one potential")
        sizes = {t.nv for t in flat}
        if len(sizes) != 1:
            raise ShapeError(f"potentials over different joint spaces: nv = {sorted(sizes)}")
        self.nv = sizes.pop()
        self.terms: tuple[Potential, ...] = tuple(flat)
        self.stiff = any(t.stiff for t in flat)
        self.has_hessian = all(t.has_hessian for t in flat)
        self.thread_safe = all(t.thread_safe for t in flat)

    def value(self, state: ChainState) -> float:
        """Sum of the terms' values (J)."""
        return float(sum(t.value(state) for t in self.terms))

    def gradient(self, state: ChainState) -> FloatArray:
        """Sum of the terms' gradients."""
        terms = self.terms
        total = terms[0].gradient(state)
        for t in terms[1:]:
            total = total + t.gradient(state)
        return total

    def singular_distance(self, state: ChainState) -> float:
        """Smallest singular distance over the terms (m)."""
        distance = math.inf
        for term in self.terms:
            distance = min(distance, term.singular_distance(state))
        return distance

    def hessian(self, state: ChainState) -> FloatArray:
        """Sum of the terms' Hessians (:attr:`has_hessian` when each term has one)."""
        if not self.has_hessian:
            return super().hessian(state)
        return sum((t.hessian(state) for t in self.terms), np.zeros((self.nv, self.nv)))
