"""Clearance to solid obstacles: damper rows from coal's exact distances, and the step check.

:class:`SolidClearanceLimit` keeps the links ``d_s`` from the solids of :mod:`hrqp.solids`
(spheres, boxes, capsules, cylinders, meshes) with the rows and the true-step check of
:mod:`hrqp.qp.pair_clearance`: a pair is a link and a solid, its distance and witness points
come from coal (never from the solids' charges), and

    d_dot = n^T J(x) qdot,

``x`` the closest point on the link's centre line, ``n`` the unit direction from the solid to
the link (the solid's closest point is held: for a convex solid that is the distance's exact
first derivative). Candidates come from a broadphase of bounding spheres and boxes
(:func:`hrqp.solids.candidate_pairs`), so a tick measures only the links near a solid.

Solids are static in the rows: a solid moved between ticks is seen where it is, without its
velocity (moving obstacles are the charges' :class:`~hrqp.qp.ClearanceLimit`). A link that
starts inside a convex solid has a negative distance (coal's penetration depth) and its row
pushes it out at the recovery rate ``xi (d_s - d) / (d_i - d_s)``; a link inside an open mesh
(a pipe) is measured to the nearest wall.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import NDArray

from hrqp.arm import Arm
from hrqp.errors import InputTypeError, ShapeError
from hrqp.kinematics import ChainState
from hrqp.qp.clearance import Damper
from hrqp.qp.pair_clearance import PairClearance, PairGeometry
from hrqp.solids import LinkGeometry, Solid, SolidBounds, candidate_pairs

FloatArray = NDArray[np.float64]

__all__ = ["SolidClearanceLimit"]


class SolidClearanceLimit(PairClearance):
    """Hard clearance ``d_s`` between the links and solid obstacles (spatial arms).

    Parameters
    ----------
    arm
        A spatial arm (3-D chain points).
    solids
        The solids (:class:`hrqp.solids.Solid`).
    safety_distance, influence_distance, gain
        ``d_s`` and ``d_i`` (m, surface to surface) and the damper's ``xi`` (m/s).
    link_radius
        The links' half thickness (m): each link is a capsule of this radius.
    max_rows
        Rows for the closest pairs (default ``2 nv``); twice as many are held.
    """

    def __init__(
        self,
        arm: Arm,
        solids: Iterable[Solid],
        *,
        safety_distance: float = 0.05,
        influence_distance: float = 0.3,
        gain: float = 1.0,
        link_radius: float = 0.0,
        max_rows: int | None = None,
    ) -> None:
        if arm.task_dim != 3:
            raise ShapeError("solid obstacles need a spatial arm (3-D chain points)")
        self.solids: Sequence[Solid] = tuple(solids)
        for i, solid in enumerate(self.solids):
            if not isinstance(solid, Solid):
                raise InputTypeError(f"solids[{i}] must be a hrqp.solids.Solid, got {solid!r}")
        damper = Damper.checked(safety_distance, influence_distance, gain, link_radius)
        super().__init__(arm, damper, 2 * arm.nv if max_rows is None else max_rows)
        self.geometry = LinkGeometry(arm.link_lengths(), self.link_radius)
        self._bounds = SolidBounds.of(self.solids)

    def _close(
        self, state: ChainState | None, points: FloatArray, cutoff: float
    ) -> tuple[list[tuple[int, int]], list[PairGeometry]]:
        if not self.solids:
            return [], []
        links, index, _ = candidate_pairs(points, self._bounds, cutoff + self.link_radius)
        pairs, found = [], []
        for k, o in zip(links.tolist(), index.tolist(), strict=True):
            geometry = self._measure(points, (k, o))
            if geometry.distance < cutoff:
                pairs.append((k, o))
                found.append(geometry)
        return pairs, found

    def _measure(self, points: FloatArray, pair: tuple[int, int]) -> PairGeometry:
        k, o = pair
        near = self.geometry.distance(points, k, self.solids[o])
        return PairGeometry(near.distance, np.array([k]), near.on_link[None], near.normal[None])
