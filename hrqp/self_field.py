"""Self-repulsion: the chain's non-adjacent links as like charges, a potential that joins ``V``.

The paper's links are uniform line charges (section 3); charged against each other, two links
``i`` and ``j`` (``j - i >= min_gap``) repel with the energy

    E_ij = k q_i q_j  int_0^1 int_0^1 du dv / |x_i(u) - x_j(v)|,

so a long chain in the null space folds away from itself. The sum runs over the pairs that the
broadphase (:func:`hrqp.selfcollision.close_pairs`) finds within ``cutoff``, each weighted by a
C^2 switch ``S(d)`` (1 below ``cutoff / 2``, 0 at ``cutoff``, ``d`` the pair's distance), so that
the potential and its gradient stay continuous as pairs enter and leave the list:

    V_self = sum S(d_ij) E_ij,   grad V_self = sum S grad E_ij + E_ij S'(d_ij) grad d_ij.

Each ``E_ij`` is evaluated by the far-field rule of :mod:`hrqp.coulomb.far_field` (its proven
1e-15 bound, one link on Gauss-Legendre nodes against the other's closed-form potential, and
then the other way for the other link's gradient), or, for a pair closer than about a twentieth
of a link, by the closed form (:func:`hrqp.coulomb.segment_segment_energy`).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from hrqp._validation import integer, positive
from hrqp.arm import Arm
from hrqp.coulomb import segment_segment_energy
from hrqp.coulomb.far_field import ss_far_pairs
from hrqp.errors import ParameterError
from hrqp.kinematics import ChainState
from hrqp.potentials import Potential
from hrqp.selfcollision import state_pairs

FloatArray = NDArray[np.float64]

__all__ = ["SelfRepulsion", "switch"]


def switch(d: FloatArray, cutoff: float) -> tuple[FloatArray, FloatArray]:
    """``S(d)`` and ``S'(d)``: the C^2 switch from 1 (up to ``cutoff / 2``) to 0 (at ``cutoff``).

    Between the two, ``1 - 10x^3 + 15x^4 - 6x^5`` with ``x = (d - cutoff/2) / (cutoff/2)``.
    """
    half = 0.5 * cutoff
    x = np.clip((d - half) / half, 0.0, 1.0)
    value = 1.0 - x**3 * (10.0 - 15.0 * x + 6.0 * x * x)
    slope = -30.0 * x * x * (1.0 - x) ** 2 / half
    return value, slope


class SelfRepulsion(Potential):
    """The chain's non-adjacent links repelling as like line charges (within ``cutoff``).

    Parameters
    ----------
    arm
        The arm.
    k
        Coulomb constant (eq. 12).
    link_charge
        Each link's total charge (a scalar, or one per link).
    cutoff
        Distance (m) beyond which pairs are left out (the switch reaches 0 there).
    min_gap
        Pairs ``(i, j)`` with ``j - i >= min_gap`` repel (2: every non-adjacent pair).
    """

    stiff = True

    def __init__(
        self,
        arm: Arm,
        k: float = 1.0,
        link_charge: float | FloatArray = 1.0,
        *,
        cutoff: float = 0.3,
        min_gap: int = 2,
    ) -> None:
        self.arm, self.nv = arm, arm.nv
        self.k = positive(k, "k")
        charge = np.broadcast_to(np.asarray(link_charge, dtype=float), (arm.n_links,)).copy()
        if not np.all(np.isfinite(charge)) or np.any(charge < 0):
            raise ParameterError("link_charge must be finite and >= 0")
        self.link_charge = charge
        self.cutoff = positive(cutoff, "cutoff")
        self.min_gap = integer(min_gap, "min_gap", 2)
        self.last_pairs = 0

    def _evaluate(self, state: ChainState, gradient: bool) -> tuple[float, FloatArray | None]:
        points = np.ascontiguousarray(state.points)
        found = state_pairs(state, self.cutoff, self.min_gap)
        self.last_pairs = len(found.pairs)
        forces = np.zeros_like(points)
        if not self.last_pairs:
            return 0.0, forces if gradient else None
        weight, slope = switch(found.distance, self.cutoff)
        energies = np.empty(self.last_pairs)
        near = np.empty(self.last_pairs, dtype=bool)
        total = ss_far_pairs(
            points, found.pairs, self.link_charge, weight, self.k, gradient, forces, energies, near
        )
        for p in np.flatnonzero(near):
            total += self._closed_form(
                points, found.pairs[p], weight[p], gradient, forces, energies, p
            )
        if gradient:
            self._switch_term(points, found, energies * slope, forces)
        return float(total), forces if gradient else None

    def _closed_form(self, points, pair, weight, gradient, forces, energies, p) -> float:
        """A near pair in closed form (both links' gradients, one call each way)."""
        i, j = int(pair[0]), int(pair[1])
        q = self.link_charge
        first = segment_segment_energy(
            points[[i]], points[[i + 1]], q[[i]], points[[j]], points[[j + 1]], q[[j]], self.k,
            gradient=gradient,
        )  # fmt: skip
        energies[p] = first.value
        if gradient:
            other = segment_segment_energy(
                points[[j]], points[[j + 1]], q[[j]], points[[i]], points[[i + 1]], q[[i]],
                self.k,
            )  # fmt: skip
            forces[i] += weight * first.grad_start[0]
            forces[i + 1] += weight * first.grad_end[0]
            forces[j] += weight * other.grad_start[0]
            forces[j + 1] += weight * other.grad_end[0]
        return weight * first.value

    @staticmethod
    def _switch_term(points, found, factor, forces) -> None:
        """``E S'(d) grad d``: the distance's gradient on each link's end points."""
        i, j = found.pairs[:, 0], found.pairs[:, 1]
        x = points[i] + found.s[:, None] * (points[i + 1] - points[i])
        y = points[j] + found.t[:, None] * (points[j + 1] - points[j])
        with np.errstate(invalid="ignore", divide="ignore"):
            normal = (x - y) / found.distance[:, None]
        normal = np.where(np.isfinite(normal), normal, 0.0) * factor[:, None]
        np.add.at(forces, i, (1.0 - found.s)[:, None] * normal)
        np.add.at(forces, i + 1, found.s[:, None] * normal)
        np.add.at(forces, j, -(1.0 - found.t)[:, None] * normal)
        np.add.at(forces, j + 1, -found.t[:, None] * normal)

    def value(self, state: ChainState) -> float:
        """The links' mutual energy within the cut-off (J)."""
        return self._evaluate(state, False)[0]

    def gradient(self, state: ChainState) -> FloatArray:
        """``(nv,)`` joint-space gradient: the point forces mapped by ``J^T`` (eq. 16)."""
        _, forces = self._evaluate(state, True)
        return state.joint_torques(forces)

    def singular_distance(self, state: ChainState) -> float:
        """The closest two links of a pair come (m; ``inf`` without a pair in the cut-off)."""
        found = state_pairs(state, self.cutoff, self.min_gap)
        return float(found.distance.min()) if len(found.pairs) else math.inf
