"""Closed-form Coulomb kernels between uniform line charges and point charges.

Links of the manipulator and obstacles are modelled as in section 3 of the paper: a link is a
straight segment carrying a total charge ``Q`` spread uniformly (density ``λ = Q / L``), an
obstacle is a point charge ``q`` (eqs. 12-15) or another uniform line charge. With Coulomb's law
(eq. 12, constant ``k > 0``) the interaction energies are

* point ``P`` (charge ``q``) and segment ``A→B`` (charge ``Q``, length ``L``)::

      E = k q (Q/L) ∫_0^L ds / |P - x(s)| = k q (Q/L) ln((r_a + r_b + L) / (r_a + r_b - L))

* segment ``A→B`` (``Q1``, ``L1``) and segment ``C→D`` (``Q2``, ``L2``)::

      E = k (Q1/L1) (Q2/L2) ∫_0^L1 ∫_0^L2 ds dt / |P(s) - Q(t)|

Every kernel is exact (closed form, no quadrature) but the far-field rule of line-charge pairs
(Gauss-Legendre over the link of the obstacle's closed-form potential, with a proven error
bound of 1e-15 of the pair's energy and field scales, where the closed form loses digits).
They are vectorised over all link/obstacle pairs by broadcasting, or compiled, and return the
gradient with respect to the link end points with the *total* charge of each segment held
fixed (so stretching a link lowers its density). Units: lengths in whatever unit the
coordinates use, charges in charge units, energies in units of ``k * charge² / length``,
gradients in energy per length. The stable forms, the degenerate cases and the correction of the
paper's eq. 14 are described in ``docs/coulomb.md``.

Modules: :mod:`~hrqp.coulomb.point_segment` (point charges against line charges, and the chain
kernels for them), :mod:`~hrqp.coulomb.segment_segment` (line against line),
:mod:`~hrqp.coulomb.chain` (the segment chain kernels), :mod:`~hrqp.coulomb.far_field` (far
line-charge pairs by Gauss-Legendre with a proven error bound), :mod:`~hrqp.coulomb.distances`
(exact distances) and :mod:`~hrqp.coulomb.common` (what they share).
"""

from hrqp.coulomb import chain, common, distances, far_field, point_segment, segment_segment
from hrqp.coulomb.chain import ss_nodes
from hrqp.coulomb.common import CONTACT_TOL, Distances, EnergyGradient
from hrqp.coulomb.distances import (
    point_segment_distances,
    ps_distances,
    segment_segment_distances,
    ss_distances,
)
from hrqp.coulomb.far_field import ss_far_chain
from hrqp.coulomb.point_segment import (
    RigidChain,
    planar_point_coefficients,
    point_segment_energy,
    point_segment_pair_energies,
    ps_nodes,
    ps_rigid_planar,
    ps_rigid_spatial,
    spatial_point_coefficients,
)
from hrqp.coulomb.segment_segment import segment_segment_energy, segment_segment_pair_energies

__all__ = [
    "CONTACT_TOL",
    "Distances",
    "EnergyGradient",
    "RigidChain",
    "chain",
    "common",
    "distances",
    "far_field",
    "planar_point_coefficients",
    "point_segment",
    "point_segment_distances",
    "point_segment_energy",
    "point_segment_pair_energies",
    "ps_distances",
    "ps_nodes",
    "ps_rigid_planar",
    "ps_rigid_spatial",
    "segment_segment",
    "segment_segment_distances",
    "segment_segment_energy",
    "segment_segment_pair_energies",
    "spatial_point_coefficients",
    "ss_distances",
    "ss_far_chain",
    "ss_nodes",
]
