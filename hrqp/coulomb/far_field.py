"""Line-charge pairs far apart: Gauss-Legendre over the link of the obstacle's exact potential.

For a link ``A -> B`` (total charge ``q1``, length ``L1``) and an obstacle segment ``C -> D``
(``q2``, ``L2``) the energy is a single integral over the link of the obstacle's closed-form
potential ``φ2(X) = ∫_0^L2 dt / |X - y(t)| = log1p(L2 (S + L2) / δ)`` (``S = ra + rb``,
``δ = ra rb (1 + cos γ)``, :func:`~hrqp.coulomb.common.end_potential`)::

    E = k q1 (q2 / L2) ∫_0^1 φ2(A + u (B - A)) du,
    dE/dA = k q1 q2 ∫_0^1 (1 - u) (ua + ub) / δ du,   dE/dB = k q1 q2 ∫_0^1 u (ua + ub) / δ du

(``ua``, ``ub`` the unit vectors from the point to ``C`` and ``D``; the total link charge held
fixed, as everywhere in :mod:`hrqp.coulomb`). Nothing in the integrand cancels at any distance
or angle, unlike the closed form of the double integral far from the link.

**The error bound** (:func:`nodes_needed`). Let ``R`` be the distance between the two segments
and ``Rmax`` the largest distance of their end points (so ``E >= k q1 q2 / Rmax``). Along the
link, ``1/|x(u) - y(t)|`` is analytic in ``u`` except at two complex points at distance
``r / L1`` from the real ``u`` (``r = |x(u) - y(t)|``), so Cauchy's estimate on a circle of
radius ``(k / (k + 1)) r / L1`` bounds its ``k``-th ``u``-derivative by
``k! e (k + 1) L1^k / r^(k+1)``. With the n-point rule's remainder
``(n!)^4 / ((2n + 1) ((2n)!)^3) max |f^(2n)|`` this gives, for the energy,

    |E - E_n| <= k q1 q2 e (L1 / R)^(2n) / (R C(2n, n)^2),

and for each component of the gradient (the integrand ``(y - x)/r^3``, its Cauchy radius
``(k / (k + 3)) r / L1``, times ``1 - u`` or ``u``)

    |dE/dA - (dE/dA)_n| <= k q1 q2 (2 e^3 / 27) (L1 / R)^(2n) ((2n + 3)^3 + (2n + 2)^3 R / L1)
                           / ((2n + 1) C(2n, n)^2 R^2).

A pair is evaluated with the fewest nodes (at most :data:`MAX_NODES`) for which the energy's
bound is below :data:`TOLERANCE` times ``k q1 q2 / Rmax`` and the gradient's below
:data:`TOLERANCE` times ``k q1 q2 / Rmax^2`` (the field's scale), on the whole link or, for
a pair closer than about two link lengths, on each of 2, 4, ..., :data:`MAX_PIECES` equal
parts of it (:func:`rule_for`); pairs closer still (near contact) are left to the closed
form. Both bounds, over their scales, fall as ``R`` grows and rise with ``Rmax / R``, so a
rule chosen on a lower bound of ``R`` and an upper bound of ``Rmax`` meets the tolerance as
well: pairs far apart are ruled on their midpoints' distance (:data:`SCREEN`), without the
segment-segment distance, and there from a table of the distances, in link lengths, at which
each number of nodes meets both bounds (:data:`SPREADS` classes of ``Rmax / R``, each at its
upper end: as many nodes as the bound needs, or one more), compared in squares: a far pair's
rule costs no root and no division. The tests check the bounds
against a 60-node reference at the smallest distances each rule is taken for.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import types
from numpy.typing import ArrayLike, NDArray

from hrqp._numba import B1, BOOL, F1, F2, FLOAT, I1, kernel
from hrqp._validation import as_vector
from hrqp.distance import segment_balls, segment_segment
from hrqp.errors import ShapeError

FloatArray = NDArray[np.float64]

__all__ = [
    "MAX_NODES",
    "MAX_PIECES",
    "TOLERANCE",
    "error_bounds",
    "nodes_needed",
    "pair_rule",
    "rule_for",
    "ss_far_chain",
    "ss_far_pairs",
]

I2 = types.int64[:, ::1]

TOLERANCE = 1e-15
"""Bound on a far pair's error, relative to its energy and field scales ``k q1 q2 / Rmax^(1,2)``."""

MAX_NODES = 12
"""Most Gauss-Legendre nodes a pair is given on one part of its link."""

MAX_PIECES = 64
"""Most equal parts a link is split into for a pair closer than the whole link's rule allows.

On a part of length ``L1 / m`` the bounds hold with ``L1 / m`` for ``L1`` (the parts' errors
add up to the whole link's bound with the shorter length), so a pair at ``R >= L1 / 20`` or so
is still evaluated by the rule; closer pairs (and contact) go to the closed form."""

SCREEN = 4.0
"""Midpoint separation, in half the two lengths' sum, beyond which a pair is ruled on bounds."""

_NODES = np.zeros((MAX_NODES + 1, MAX_NODES))
_WEIGHTS = np.zeros((MAX_NODES + 1, MAX_NODES))
for _n in range(1, MAX_NODES + 1):
    _x, _w = np.polynomial.legendre.leggauss(_n)
    _NODES[_n, :_n] = 0.5 * (_x + 1.0)
    _WEIGHTS[_n, :_n] = 0.5 * _w
_CENTRAL = np.array([float(math.comb(2 * n, n)) ** 2 for n in range(MAX_NODES + 1)])


@numba.njit(cache=True, inline="always")
def _bounds(n, ratio, spread, central) -> tuple[float, float]:
    """The energy's and the gradient's bounds over their scales, ``n`` nodes, ``ratio = R / L1``.

    ``spread = Rmax / R``; ``central[n] = C(2n, n)^2``.
    """
    decay = ratio ** (-2.0 * n)
    energy = math.e * spread * decay / central[n]
    shape = (2 * n + 3) ** 3 + (2 * n + 2) ** 3 * ratio
    grad = (2.0 * math.e**3 / 27.0) * spread * spread * decay * shape / ((2 * n + 1) * central[n])
    return energy, grad


@numba.njit(cache=True, inline="always")
def _nodes_for(ratio, spread, central, tolerance) -> int:
    """Fewest nodes whose bounds are below ``tolerance``; 0 when none up to ``MAX_NODES``.

    The same bounds as :func:`_bounds`, with ``ratio^(-2n)`` built up by multiplication.
    """
    if ratio <= 1.0:
        return 0
    step = 1.0 / (ratio * ratio)
    decay = step
    energy_scale = math.e * spread
    grad_scale = (2.0 * math.e**3 / 27.0) * spread * spread
    for n in range(2, central.shape[0]):
        decay *= step
        shape = (2 * n + 3) ** 3 + (2 * n + 2) ** 3 * ratio
        if (
            energy_scale * decay <= tolerance * central[n]
            and grad_scale * decay * shape <= tolerance * (2 * n + 1) * central[n]
        ):
            return n
    return 0


SPREADS = (1.03, 1.1, 1.25, 1.45, (SCREEN + 1.0) / (SCREEN - 1.0) * (1.0 + 1e-12))
"""Classes of ``Rmax / R`` (upper ends) for the screened pairs' rule table; a screened pair's
``Rmax / R`` bound is at most ``(SCREEN + 1) / (SCREEN - 1)``, the last class."""


def _threshold(n: int, spread: float) -> float:
    """Smallest ``R / L1`` at which ``n`` nodes meet :data:`TOLERANCE` with ``Rmax / R = spread``.

    Bisection in ``log(R / L1)`` on the bounds (both fall as ``R / L1`` grows), ending on the
    side where they hold, raised by a relative ``1e-9`` against their rounding.
    """

    def holds(ratio: float) -> bool:
        return max(_bounds.py_func(n, ratio, spread, _CENTRAL)) <= TOLERANCE

    low, high = 0.0, 40.0  # log(R / L1): from 1 to about 2e17
    for _ in range(200):
        mid = 0.5 * (low + high)
        low, high = (low, mid) if holds(math.exp(mid)) else (mid, high)
    return math.exp(high) * (1.0 + 1e-9)


_THRESHOLDS = np.array(
    [[math.inf, math.inf] + [_threshold(n, s) for n in range(2, MAX_NODES + 1)] for s in SPREADS]
)
"""``_THRESHOLDS[b, n]``: the ``R / L1`` from which ``n`` nodes suffice in spread class ``b``
(``n < 2`` never: :func:`_nodes_for` starts at 2)."""


def error_bounds(n: int, distance: float, spread: float, link_length: float) -> tuple[float, float]:
    """The n-node rule's error bounds over ``k q1 q2 / Rmax`` (energy) and ``/ Rmax^2`` (gradient).

    ``distance`` is ``R``, ``spread`` is ``Rmax / R``, ``link_length`` is ``L1``.
    """
    return _bounds(int(n), distance / link_length, spread, _CENTRAL)


def nodes_needed(distance: float, spread: float, link_length: float) -> int:
    """Nodes the rule needs on a link (or a part of one) of ``link_length`` (0: none suffices)."""
    return int(_nodes_for(distance / link_length, spread, _CENTRAL, TOLERANCE))


def rule_for(distance: float, spread: float, link_length: float) -> tuple[int, int]:
    """``(nodes, parts)`` :func:`ss_far_chain` gives a pair; ``(0, ...)``: the closed form's."""
    return _rule(distance / link_length, spread, _CENTRAL, TOLERANCE)


@numba.njit(cache=True)
def _rule(ratio, spread, central, tolerance) -> tuple[int, int]:
    """Nodes per part and parts (1, 2, 4, ... up to :data:`MAX_PIECES`) for ``ratio = R / L1``.

    On a part of ``L1 / m`` the bounds are :func:`_nodes_for`'s with ``m R / L1``.
    """
    pieces = 1
    while pieces <= MAX_PIECES:
        nodes = _nodes_for(pieces * ratio, spread, central, tolerance)
        if nodes:
            return nodes, pieces
        pieces *= 2
    return 0, pieces


@numba.njit(cache=True, inline="always")
def _spread(points, k, starts, ends, j, distance) -> float:
    """``Rmax / R``: the largest end-point distance of link ``k`` and obstacle ``j`` over ``R``."""
    dim = points.shape[1]
    far = 0.0
    for a in (k, k + 1):
        for other in (starts, ends):
            total = 0.0
            for c in range(dim):
                diff = points[a, c] - other[j, c]
                total += diff * diff
            far = max(far, total)
    return math.sqrt(far) / distance


@numba.njit(cache=True, inline="always")
def _node_weights(n, piece, node, width) -> tuple[float, float]:
    """Position ``u`` along the link and weight of node ``node`` of part ``piece``."""
    return (piece + _NODES[n, node]) * width, _WEIGHTS[n, node] * width


@numba.njit(cache=True, inline="always")
def _node_terms(ra, rb, inverse, u, w, l2, energy) -> tuple[float, float, float]:
    """A node's energy term and the factors of ``t`` in the two ends' gradients.

    ``inverse = 2 / |t|^2`` (so ``1 / delta = inverse ra rb``); the energy term is 0 unless
    ``energy``.
    """
    term = w * math.log1p(l2 * (ra + rb + l2) * (ra * rb * inverse)) if energy else 0.0
    f = w * inverse
    return term, (1.0 - u) * f, u * f


@numba.njit(cache=True, inline="always")
def _pair(points, k, starts, ends, j, l2, n, pieces, weight, gradient, grad, energy) -> float:
    """One pair by ``n`` nodes on each of ``pieces`` equal parts of the link.

    Returns its energy over ``k q1 q2`` (0 unless ``energy``: the logarithm is most of a node's
    cost, and a control tick needs the gradient only); the gradients are added to ``grad``.
    ``weight`` is ``k q1 q2``, ``l2`` the obstacle's length. The node loops are written out
    for the plane and for space, free of arrays (a zero third coordinate, or a loop over the
    coordinates, costs the plane's node loop 1.6 times).
    """
    if points.shape[1] == 2:
        return _pair_planar(
            points, k, starts, ends, j, l2, n, pieces, weight, gradient, grad, energy
        )
    return _pair_spatial(points, k, starts, ends, j, l2, n, pieces, weight, gradient, grad, energy)


@numba.njit(cache=True, inline="always")
def _pair_planar(points, k, starts, ends, j, l2, n, pieces, weight, gradient, grad, energy):
    """:func:`_pair` in the plane."""
    a0, a1 = points[k, 0], points[k, 1]
    e0, e1 = points[k + 1, 0] - a0, points[k + 1, 1] - a1
    c0, c1 = starts[j, 0], starts[j, 1]
    d0, d1 = ends[j, 0], ends[j, 1]
    total = 0.0
    ga0 = ga1 = gb0 = gb1 = 0.0
    width = 1.0 / pieces
    for piece in range(pieces):
        for node in range(n):
            u, w = _node_weights(n, piece, node, width)
            p0, p1 = c0 - (a0 + u * e0), c1 - (a1 + u * e1)
            q0, q1 = d0 - (a0 + u * e0), d1 - (a1 + u * e1)
            ra = math.sqrt(p0 * p0 + p1 * p1)
            rb = math.sqrt(q0 * q0 + q1 * q1)
            # t = ra rb (ua + ub): (ua + ub) / delta = 2 t / |t|^2, one division per node
            t0, t1 = p0 * rb + q0 * ra, p1 * rb + q1 * ra
            term, fa, fb = _node_terms(ra, rb, 2.0 / (t0 * t0 + t1 * t1), u, w, l2, energy)
            total += term
            ga0 += fa * t0
            ga1 += fa * t1
            gb0 += fb * t0
            gb1 += fb * t1
    if gradient:
        grad[k, 0] += weight * ga0
        grad[k, 1] += weight * ga1
        grad[k + 1, 0] += weight * gb0
        grad[k + 1, 1] += weight * gb1
    return total / l2


@numba.njit(cache=True, inline="always")
def _pair_spatial(points, k, starts, ends, j, l2, n, pieces, weight, gradient, grad, energy):
    """:func:`_pair` in space."""
    a0, a1, a2 = points[k, 0], points[k, 1], points[k, 2]
    e0, e1, e2 = points[k + 1, 0] - a0, points[k + 1, 1] - a1, points[k + 1, 2] - a2
    c0, c1, c2 = starts[j, 0], starts[j, 1], starts[j, 2]
    d0, d1, d2 = ends[j, 0], ends[j, 1], ends[j, 2]
    total = 0.0
    ga0 = ga1 = ga2 = gb0 = gb1 = gb2 = 0.0
    width = 1.0 / pieces
    for piece in range(pieces):
        for node in range(n):
            u, w = _node_weights(n, piece, node, width)
            x0, x1, x2 = a0 + u * e0, a1 + u * e1, a2 + u * e2
            p0, p1, p2 = c0 - x0, c1 - x1, c2 - x2
            q0, q1, q2 = d0 - x0, d1 - x1, d2 - x2
            ra = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
            rb = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
            t0, t1, t2 = p0 * rb + q0 * ra, p1 * rb + q1 * ra, p2 * rb + q2 * ra
            inverse = 2.0 / (t0 * t0 + t1 * t1 + t2 * t2)
            term, fa, fb = _node_terms(ra, rb, inverse, u, w, l2, energy)
            total += term
            ga0 += fa * t0
            ga1 += fa * t1
            ga2 += fa * t2
            gb0 += fb * t0
            gb1 += fb * t1
            gb2 += fb * t2
    if gradient:
        grad[k, 0] += weight * ga0
        grad[k, 1] += weight * ga1
        grad[k, 2] += weight * ga2
        grad[k + 1, 0] += weight * gb0
        grad[k + 1, 1] += weight * gb1
        grad[k + 1, 2] += weight * gb2
    return total / l2


def pair_rule(a: ArrayLike, b: ArrayLike, c: ArrayLike, d: ArrayLike) -> tuple[int, int]:
    """``(nodes, parts)`` :func:`ss_far_chain` gives link ``a -> b`` against ``c -> d``.

    ``(0, ...)``: the closed form's. Pairs far apart are ruled on bounds (:data:`SCREEN`).

    Raises
    ------
    ShapeError, NonFiniteError, InputTypeError
        The four points are not finite real points of one dimension, 2 or 3.
    """
    dim = np.shape(a)[0] if np.ndim(a) == 1 and np.shape(a)[0] in (2, 3) else 3
    points = np.stack([as_vector(a, dim, "a"), as_vector(b, dim, "b")])
    starts = as_vector(c, dim, "c")[None].copy()
    ends = as_vector(d, dim, "d")[None].copy()
    centres, halves = segment_balls(starts, ends)
    return _pair_rule(points, 0, starts, ends, 0, 2.0 * halves[0], centres)


_CLASS_REACH = np.array([(s + 1.0) / (s - 1.0) for s in SPREADS])
"""Spread class ``b`` holds every pair whose midpoints are ``_CLASS_REACH[b] h`` apart or more
(``Rmax / R <= (A + h) / (A - h)`` for midpoints ``A`` apart); its last entry is :data:`SCREEN`."""


@numba.njit(cache=True, inline="always")
def _screened_nodes(apart2, half, length) -> int:
    """Nodes for a pair ruled on its midpoints' distance ``sqrt(apart2)`` (0: none, or too close).

    With ``A`` the midpoints' distance and ``h`` the half sum of the lengths, ``R >= A - h``
    and ``Rmax <= A + h``; pairs with ``A > SCREEN h`` take the fewest nodes of
    :data:`_THRESHOLDS` in the first spread class that holds them: the same bounds as
    :func:`_nodes_for` at that class's upper end (as many nodes, or one more), all compared
    in squares (no root, no division).
    """
    if not apart2 > (SCREEN * half) ** 2:
        return 0
    for b in range(_THRESHOLDS.shape[0]):
        if apart2 >= (_CLASS_REACH[b] * half) ** 2:
            for n in range(2, MAX_NODES + 1):
                if apart2 >= (half + _THRESHOLDS[b, n] * length) ** 2:
                    return n
            return 0
    return 0


@numba.njit(cache=True, inline="always")
def _apart2(link_centres, a, centres, j) -> float:
    """Squared distance of link ``a``'s midpoint from obstacle ``j``'s."""
    total = 0.0
    for c in range(centres.shape[1]):
        total += (link_centres[a, c] - centres[j, c]) ** 2
    return total


@numba.njit(cache=True, inline="always")
def _pair_rule(points, a, starts, ends, j, l2, centres) -> tuple[int, int]:
    """:func:`_rule` for link ``a`` and obstacle ``j``; ``(0, ...)``: the closed form's.

    A pair whose midpoints are more than :data:`SCREEN` times ``h = (L1 + L2) / 2`` apart is
    ruled on ``R >= |m1 - m2| - h`` and ``Rmax <= |m1 - m2| + h`` without its exact distance
    (:func:`_screened_nodes`, else :func:`_rule` on those bounds with parts): both bounds grow
    as ``R`` falls and as ``Rmax`` rises, so the rule found meets the tolerance at the true
    ``R`` and ``Rmax`` too (at most a node more, seldom).
    """
    link_centres, link_halves = segment_balls(points[a : a + 1], points[a + 1 : a + 2])
    length = 2.0 * link_halves[0]
    apart2 = _apart2(link_centres, 0, centres, j)
    half = 0.5 * (length + l2)
    nodes = _screened_nodes(apart2, half, length)
    if nodes:
        return nodes, 1
    return _unscreened_rule(points, a, starts, ends, j, length, apart2, half)


@numba.njit(cache=True)
def _unscreened_rule(points, a, starts, ends, j, length, apart2, half) -> tuple[int, int]:
    """:func:`_pair_rule` for a pair the table does not rule (close, or needing parts).

    ``length`` is the link's, ``apart2`` the squared distance of the midpoints, ``half`` the
    half sum of the two lengths. Not inlined: the far pairs' loop stays small.
    """
    apart = math.sqrt(apart2)
    if apart > SCREEN * half:
        lower = apart - half
        nodes, pieces = _rule(lower / length, (apart + half) / lower, _CENTRAL, TOLERANCE)
        if nodes:
            return nodes, pieces
    distance = segment_segment(points, a, points, a + 1, starts, j, ends, j)[0]
    if not distance > 0.0:
        return 0, 1
    spread = _spread(points, a, starts, ends, j, distance)
    return _rule(distance / length, spread, _CENTRAL, TOLERANCE)


@numba.njit(cache=True)
def _link_gradient(points, a, starts, ends, plan, split, link_scale, q2, grad, scratch):
    """Add link ``a``'s gradient against every obstacle, by the rules ``plan``/``split``.

    The same terms as :func:`_pair` without the energy, to the last bit, in three passes over
    the link's nodes (pair by pair, in order): their offsets from each obstacle's ends, their
    terms (:func:`_node_forces`, in vector instructions), and the pairs' sums in node order
    times ``k q1 q2`` (``link_scale`` is ``k q1``). ``scratch`` holds the nodes
    (``(4 d + 2, nodes)``); a larger one is returned when it is too small.
    """
    dim = points.shape[1]
    total = 0
    for j in range(plan.shape[0]):
        total += plan[j] * split[j]
    if total > scratch.shape[1]:
        scratch = np.empty((4 * dim + 2, 2 * total))
    if dim == 2:
        _planar_offsets(points, a, starts, ends, plan, split, scratch)
    else:
        _spatial_offsets(points, a, starts, ends, plan, split, scratch)
    _node_forces(scratch, total, dim)
    if dim == 2:
        _add_planar_sums(a, plan, split, link_scale, q2, grad, scratch)
    else:
        _add_spatial_sums(a, plan, split, link_scale, q2, grad, scratch)
    return scratch


@numba.njit(cache=True, inline="always")
def _add_planar_sums(a, plan, split, link_scale, q2, grad, scratch) -> None:
    """Add each pair's node terms (rows 6-9), summed in node order, times ``k q1 q2``.

    The four sums run side by side (each alone is a chain of dependent additions). Written out
    for the plane and for space (:func:`_add_spatial_sums`): one loop over the coordinates,
    with the sums in an array, costs the whole pass 1.5 times.
    """
    e = 0
    for j in range(plan.shape[0]):
        ga0 = ga1 = gb0 = gb1 = 0.0
        for i in range(e, e + plan[j] * split[j]):
            ga0 += scratch[6, i]
            ga1 += scratch[7, i]
            gb0 += scratch[8, i]
            gb1 += scratch[9, i]
        e += plan[j] * split[j]
        weight = link_scale * q2[j]
        grad[a, 0] += weight * ga0
        grad[a, 1] += weight * ga1
        grad[a + 1, 0] += weight * gb0
        grad[a + 1, 1] += weight * gb1


@numba.njit(cache=True, inline="always")
def _add_spatial_sums(a, plan, split, link_scale, q2, grad, scratch) -> None:
    """:func:`_add_planar_sums` in space (rows 8-13)."""
    e = 0
    for j in range(plan.shape[0]):
        ga0 = ga1 = ga2 = gb0 = gb1 = gb2 = 0.0
        for i in range(e, e + plan[j] * split[j]):
            ga0 += scratch[8, i]
            ga1 += scratch[9, i]
            ga2 += scratch[10, i]
            gb0 += scratch[11, i]
            gb1 += scratch[12, i]
            gb2 += scratch[13, i]
        e += plan[j] * split[j]
        weight = link_scale * q2[j]
        grad[a, 0] += weight * ga0
        grad[a, 1] += weight * ga1
        grad[a, 2] += weight * ga2
        grad[a + 1, 0] += weight * gb0
        grad[a + 1, 1] += weight * gb1
        grad[a + 1, 2] += weight * gb2


@numba.njit(cache=True, inline="always")
def _planar_offsets(points, a, starts, ends, plan, split, scratch) -> None:
    """Rows 0-3 of ``scratch``: each node's offsets from the obstacle's ends; rows 4-5: u, w."""
    a0, a1 = points[a, 0], points[a, 1]
    e0, e1 = points[a + 1, 0] - a0, points[a + 1, 1] - a1
    e = 0
    for j in range(plan.shape[0]):
        n, pieces = plan[j], split[j]
        c0, c1, d0, d1 = starts[j, 0], starts[j, 1], ends[j, 0], ends[j, 1]
        width = 1.0 / pieces
        for piece in range(pieces):
            for node in range(n):
                u, w = _node_weights(n, piece, node, width)
                scratch[0, e], scratch[1, e] = c0 - (a0 + u * e0), c1 - (a1 + u * e1)
                scratch[2, e], scratch[3, e] = d0 - (a0 + u * e0), d1 - (a1 + u * e1)
                scratch[4, e], scratch[5, e] = u, w
                e += 1


@numba.njit(cache=True, inline="always")
def _spatial_offsets(points, a, starts, ends, plan, split, scratch) -> None:
    """:func:`_planar_offsets` in space: rows 0-5 the offsets, rows 6-7 u and w."""
    a0, a1, a2 = points[a, 0], points[a, 1], points[a, 2]
    e0, e1, e2 = points[a + 1, 0] - a0, points[a + 1, 1] - a1, points[a + 1, 2] - a2
    e = 0
    for j in range(plan.shape[0]):
        n, pieces = plan[j], split[j]
        width = 1.0 / pieces
        for piece in range(pieces):
            for node in range(n):
                u, w = _node_weights(n, piece, node, width)
                x0, x1, x2 = a0 + u * e0, a1 + u * e1, a2 + u * e2
                scratch[0, e], scratch[1, e] = starts[j, 0] - x0, starts[j, 1] - x1
                scratch[2, e], scratch[3, e] = starts[j, 2] - x2, ends[j, 0] - x0
                scratch[4, e], scratch[5, e] = ends[j, 1] - x1, ends[j, 2] - x2
                scratch[6, e], scratch[7, e] = u, w
                e += 1


@numba.njit(cache=True, error_model="numpy")
def _node_forces(scratch, count, dim) -> None:
    """Each node's two ends' gradient terms (:func:`_node_terms` without the energy).

    Rows ``2 d + 2`` on of ``scratch`` get ``(1 - u) f t`` and ``u f t``. A loop of independent
    columns with no branch, which the compiler turns into vector instructions (several nodes'
    roots and divisions at once); the numpy error model leaves out the division's zero test,
    the only branch (a far pair's ``|t|`` is never zero).
    """
    if dim == 2:
        for e in range(count):
            p0, p1, q0, q1 = scratch[0, e], scratch[1, e], scratch[2, e], scratch[3, e]
            u, w = scratch[4, e], scratch[5, e]
            ra = math.sqrt(p0 * p0 + p1 * p1)
            rb = math.sqrt(q0 * q0 + q1 * q1)
            t0, t1 = p0 * rb + q0 * ra, p1 * rb + q1 * ra
            f = w * (2.0 / (t0 * t0 + t1 * t1))
            fa, fb = (1.0 - u) * f, u * f
            scratch[6, e], scratch[7, e] = fa * t0, fa * t1
            scratch[8, e], scratch[9, e] = fb * t0, fb * t1
        return
    for e in range(count):
        p0, p1, p2 = scratch[0, e], scratch[1, e], scratch[2, e]
        q0, q1, q2 = scratch[3, e], scratch[4, e], scratch[5, e]
        u, w = scratch[6, e], scratch[7, e]
        ra = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
        rb = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
        t0, t1, t2 = p0 * rb + q0 * ra, p1 * rb + q1 * ra, p2 * rb + q2 * ra
        f = w * (2.0 / (t0 * t0 + t1 * t1 + t2 * t2))
        fa, fb = (1.0 - u) * f, u * f
        scratch[8, e], scratch[9, e], scratch[10, e] = fa * t0, fa * t1, fa * t2
        scratch[11, e], scratch[12, e], scratch[13, e] = fb * t0, fb * t1, fb * t2


@kernel((F2, I1, F2, F2, F1, F1, FLOAT, BOOL, F2, B1, BOOL))
def ss_far_chain(points, links, starts, ends, q1, q2, k, gradient, grad, near, energy) -> float:
    """Energy of the far pairs of chain links and line obstacles; gradients added to ``grad``.

    The energy is NaN unless ``energy``. The gradient alone (a control tick's) takes each
    link's nodes against every obstacle in columns (:func:`_link_gradient`, vector
    instructions): the same gradient to the last bit, at about 35-45 % of both's cost.

    Link ``links[s]`` runs from ``points[links[s]]`` to the next point and carries ``q1[s]``;
    obstacle ``j`` from ``starts[j]`` to ``ends[j]`` with ``q2[j]``. ``near[s]`` is set for a
    link with any pair that no rule of at most :data:`MAX_NODES` nodes meets the bound for:
    all of that link's pairs are left out (for the closed form), so none is counted twice.
    ``grad`` is ``(n + 1, d)``, with respect to the chain points.
    """
    n_obs = starts.shape[0]
    n_links = links.shape[0]
    if ends.shape != starts.shape or q2.shape[0] != n_obs or starts.shape[1] != points.shape[1]:
        raise ShapeError("starts, ends and q2 must describe the same obstacles, in the chain's dim")
    if q1.shape[0] != n_links or near.shape[0] != n_links or grad.shape != points.shape:
        raise ShapeError("q1 and near need one value per link, grad the shape of points")
    for s in range(n_links):
        if not 0 <= links[s] < points.shape[0] - 1:
            raise ShapeError("links must index the links of points (0 <= k < len(points) - 1)")
    centres, halves = segment_balls(starts, ends)
    lengths = 2.0 * halves
    link_centres, link_halves = segment_balls(points[:-1], points[1:])
    plan = np.empty(n_obs, dtype=np.int64)  # one link's rules, all found before any is used
    split = np.empty(n_obs, dtype=np.int64)
    scratch = np.empty((4 * points.shape[1] + 2, 8 * n_obs))  # the nodes of _link_gradient
    value = 0.0
    for s in range(n_links):
        a = links[s]
        near[s] = False
        length = 2.0 * link_halves[a]
        for j in range(n_obs):
            # _pair_rule from the links' balls found once, written out: a shared inlined helper
            # (tried returning the rule, and writing it into plan/split) made this loop 1.1 to
            # 1.3 times slower
            apart2, half = _apart2(link_centres, a, centres, j), 0.5 * (length + lengths[j])
            plan[j], split[j] = _screened_nodes(apart2, half, length), 1
            if plan[j] == 0:
                plan[j], split[j] = _unscreened_rule(
                    points, a, starts, ends, j, length, apart2, half
                )
            if plan[j] == 0:
                near[s] = True
                break
        if near[s]:
            continue
        if gradient and not energy:
            scratch = _link_gradient(
                points, a, starts, ends, plan, split, k * q1[s], q2, grad, scratch
            )
            continue
        for j in range(n_obs):
            scale = k * q1[s] * q2[j]
            value += scale * _pair(
                points, a, starts, ends, j, lengths[j], plan[j], split[j], scale, gradient, grad,
                energy,
            )  # fmt: skip
    return value if energy else math.nan


@kernel((F2, I2, F1, F1, FLOAT, BOOL, F2, F1, B1))
def ss_far_pairs(points, pairs, q, weight, k, gradient, grad, energies, near) -> float:
    """Energy of the chain's link pairs ``pairs[p] = (i, j)`` by the far-field rule, weighted.

    Pair ``p`` counts ``weight[p] k q[i] q[j]`` times its integral; its gradient with respect
    to both links' end points is added to ``grad`` (each link in turn on the rule's nodes, the
    other's closed-form potential fixed: the two halves of the symmetric pair). ``energies[p]``
    gets the unweighted energy. A pair that no rule of :data:`MAX_NODES` nodes meets the bound
    for (closer than about a twentieth of a link) is flagged in ``near`` and left out.
    """
    ends = points[1:]
    total = 0.0
    for p in range(pairs.shape[0]):
        i, j = pairs[p, 0], pairs[p, 1]
        distance = segment_segment(points, i, points, i + 1, points, j, points, j + 1)[0]
        li, lj = 0.0, 0.0
        for c in range(points.shape[1]):
            li += (points[i + 1, c] - points[i, c]) ** 2
            lj += (points[j + 1, c] - points[j, c]) ** 2
        li, lj = math.sqrt(li), math.sqrt(lj)
        near[p] = True
        energies[p] = 0.0
        if distance <= 0.0 or li <= 0.0 or lj <= 0.0:
            continue
        ni, pi = _rule(
            distance / li, _spread(points, i, points, ends, j, distance), _CENTRAL, TOLERANCE
        )
        nj, pj = _rule(
            distance / lj, _spread(points, j, points, ends, i, distance), _CENTRAL, TOLERANCE
        )
        if ni == 0 or nj == 0:
            continue
        near[p] = False
        scale = k * q[i] * q[j]
        energies[p] = scale * _pair(
            points, i, points, ends, j, lj, ni, pi, weight[p] * scale, gradient, grad, True
        )
        if gradient:
            _pair(points, j, points, ends, i, li, nj, pj, weight[p] * scale, True, grad, False)
        total += weight[p] * energies[p]
    return total
