"""Self-clearance: velocity-damper rows between non-adjacent links, and a check of the true step.

:class:`SelfClearanceLimit` keeps the chain's links apart from one another the way
:class:`~hrqp.qp.ClearanceLimit` keeps them from obstacles: a row per close pair (found by the
broadphase of :mod:`hrqp.selfcollision`), the velocity damper of
:mod:`hrqp.qp.pair_clearance` with

    d_dot = grad_q d . qdot,   grad_q d = n^T (J(x_i) - J(x_j)),   n = (x_i - x_j) / |x_i - x_j|,

(``x_i``, ``x_j`` the pair's closest points, each moved by the joints up to its own link), and
the check of the true step, with its guarantee: a pair at or above ``d_s`` before a checked
step stays at or above ``d_s - 1e-6`` after it, and one below never gets closer (docs/qp.md).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from hrqp.arm import Arm
from hrqp.distance import segment_segment
from hrqp.errors import ParameterError
from hrqp.kinematics import ChainState
from hrqp.qp.clearance import Damper
from hrqp.qp.pair_clearance import PairClearance, PairGeometry
from hrqp.selfcollision import close_pairs, state_pairs

FloatArray = NDArray[np.float64]

__all__ = ["SelfClearanceLimit"]


class SelfClearanceLimit(PairClearance):
    """Hard clearance ``d_s`` between the chain's non-adjacent links (revolute chains).

    Parameters
    ----------
    arm
        The arm (revolute joints: a link is a rigid body of one joint).
    safety_distance, influence_distance, gain
        ``d_s`` and ``d_i`` (m, surface to surface) and the damper's ``xi`` (m/s).
    link_radius
        The links' half thickness (m): a pair's surface distance is its centre-line distance
        less twice this.
    min_gap
        Pairs ``(i, j)`` with ``j - i >= min_gap`` are kept apart (2: every non-adjacent pair).
        The ``min_gap - 1`` links between a pair must span more than ``safety_distance``
        (a chain of links shorter than that needs a larger gap; the error says how large).
    max_rows
        Rows for the closest pairs (default ``2 nv``); twice as many are held.
    """

    def __init__(
        self,
        arm: Arm,
        *,
        safety_distance: float = 0.05,
        influence_distance: float = 0.3,
        gain: float = 1.0,
        link_radius: float = 0.0,
        min_gap: int = 2,
        max_rows: int | None = None,
    ) -> None:
        if not arm.revolute.all():
            raise ParameterError("self-clearance rows need a chain of revolute joints")
        damper = Damper.checked(safety_distance, influence_distance, gain, link_radius)
        super().__init__(arm, damper, 2 * arm.nv if max_rows is None else max_rows)
        if isinstance(min_gap, bool) or not isinstance(min_gap, int) or min_gap < 2:
            raise ParameterError(f"min_gap must be an integer >= 2, got {min_gap!r}")
        # Links min_gap apart along a straight chain are (min_gap - 1) links apart: closer
        # than d_s they would start in violation, with no motion of the chain to recover.
        shortest = float(arm.link_lengths().min())
        if (min_gap - 1) * shortest <= self.safety_distance:
            needed = math.floor(self.safety_distance / shortest) + 2
            raise ParameterError(
                f"min_gap = {min_gap} pairs links {(min_gap - 1) * shortest:g} m apart along "
                f"the chain, within safety_distance; with links {shortest:g} m long use "
                f"min_gap >= {needed}"
            )
        self.min_gap = min_gap

    def _close(
        self, state: ChainState | None, points: FloatArray, cutoff: float
    ) -> tuple[list[tuple[int, int]], list[PairGeometry]]:
        centre = cutoff + 2.0 * self.link_radius
        found = (
            close_pairs(points, centre, self.min_gap)
            if state is None
            else state_pairs(state, centre, self.min_gap)
        )
        pairs = [(int(i), int(j)) for i, j in found.pairs]
        geometry = [  # the broadphase's closest points, not measured again
            self._geometry(points, pair, (found.distance[p], found.s[p], found.t[p]))
            for p, pair in enumerate(pairs)
        ]
        return pairs, geometry

    def _measure(self, points: FloatArray, pair: tuple[int, int]) -> PairGeometry:
        i, j = pair
        return self._geometry(
            points, pair, segment_segment(points, i, points, i + 1, points, j, points, j + 1)
        )

    def _geometry(
        self, points: FloatArray, pair: tuple[int, int], measured: tuple[float, float, float]
    ) -> PairGeometry:
        """The pair's geometry from its centre-line distance and closest-point parameters."""
        i, j = pair
        d, s, t = measured
        x_i = points[i] + s * (points[i + 1] - points[i])
        x_j = points[j] + t * (points[j + 1] - points[j])
        normal = (x_i - x_j) / d if d > 1e-12 else np.zeros_like(x_i)
        return PairGeometry(
            float(d) - 2.0 * self.link_radius,
            np.array(pair),
            np.array([x_i, x_j]),
            np.array([normal, -normal]),
        )
