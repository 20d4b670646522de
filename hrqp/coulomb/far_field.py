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

**One rule per link** (:func:`link_rules`, :func:`ss_far_chain`). A link far enough from
every obstacle takes one rule for all its pairs, found on a ball that holds it (its block's
of :data:`BLOCK` links, or its own) by the same monotonicity: the most nodes any of its pairs
needs, or more, and a rule with more nodes meets a smaller bound. Its nodes are then laid
out once and the obstacles' fields summed at them in vector instructions.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import types
from numpy.typing import ArrayLike, NDArray

from hrqp._numba import B1, BOOL, F1, F2, FLOAT, I1, kernel
from hrqp._validation import as_array, as_vector
from hrqp.distance import segment_balls, segment_segment
from hrqp.errors import ShapeError

FloatArray = NDArray[np.float64]

__all__ = [
    "MAX_NODES",
    "MAX_PIECES",
    "TOLERANCE",
    "error_bounds",
    "link_rules",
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


BLOCK = 8
"""Consecutive links ruled together on one ball around them (:func:`link_rules`)."""

BLOCK_NODES = 6
"""Most nodes a block's rule may give its links; a block that needs more is ruled link by link."""

CHUNK = 256
"""Nodes evaluated together against every obstacle, whole links at a time."""

MARGIN = 1e-9
"""Relative shortening of a ball's distance lower bound, against its rounding."""


@numba.njit(cache=True)
def _ball_rule(centre, radius, length, starts, ends) -> int:
    """Nodes that meet the bound for every link in a ball against every obstacle (0: none).

    Every link of at most ``length`` inside the ball of ``radius`` about ``centre`` is at
    ``R >= dist(centre, C D) - radius`` from obstacle ``C -> D``, its end points at most
    ``max(|centre - C|, |centre - D|) + radius`` from the obstacle's: the smallest of those
    ``R`` and the largest ``Rmax / R`` over the obstacles bound every pair's (both bounds rise
    as ``R`` falls, as ``Rmax / R`` rises and as the link lengthens). 0 when an obstacle
    reaches into the ball or no rule of :data:`MAX_NODES` nodes meets the bound.
    """
    dim = starts.shape[1]
    low, spread = math.inf, 1.0
    for j in range(starts.shape[0]):
        along = squared = 0.0
        for c in range(dim):
            e = ends[j, c] - starts[j, c]
            along += (centre[c] - starts[j, c]) * e
            squared += e * e
        t = min(max(along / squared, 0.0), 1.0) if squared > 0.0 else 0.0
        near2 = to_start2 = to_end2 = 0.0
        for c in range(dim):
            p = centre[c] - starts[j, c]
            r = p - t * (ends[j, c] - starts[j, c])
            near2 += r * r
            to_start2 += p * p
            to_end2 += (centre[c] - ends[j, c]) ** 2
        near = (math.sqrt(near2) - radius) * (1.0 - MARGIN)
        if not near > 0.0:
            return 0
        low = min(low, near)
        spread = max(spread, (math.sqrt(max(to_start2, to_end2)) + radius) / near)
    return _nodes_for(low / length, spread, _CENTRAL, TOLERANCE)


@numba.njit(cache=True)
def _block_rule(points, links, first, last, link_halves, starts, ends, low, high) -> int:
    """:func:`_ball_rule` for links ``first:last`` on the box around their end points.

    The ball is the box's circumscribed one (centre the box's, radius half its diagonal), which
    holds every link of the block; ``link_halves`` are the links' half lengths, ``low`` and
    ``high`` scratch of the chain's dimension.
    """
    dim = points.shape[1]
    longest = 0.0
    low[:] = math.inf
    high[:] = -math.inf
    for s in range(first, last):
        a = links[s]
        longest = max(longest, 2.0 * link_halves[a])
        for c in range(dim):
            low[c] = min(low[c], points[a, c], points[a + 1, c])
            high[c] = max(high[c], points[a, c], points[a + 1, c])
    diagonal = 0.0
    for c in range(dim):
        diagonal += (high[c] - low[c]) ** 2
    return _ball_rule(0.5 * (low + high), 0.5 * math.sqrt(diagonal), longest, starts, ends)


@numba.njit(cache=True)
def _link_rules(points, links, link_centres, link_halves, starts, ends, rules) -> None:
    """``rules[s]``: the nodes link ``links[s]`` takes against every obstacle (0: pair by pair).

    Blocks of :data:`BLOCK` links are ruled on one ball (:func:`_block_rule`); a block whose
    rule needs more than :data:`BLOCK_NODES` nodes, or has none, is ruled link by link on each
    link's own ball (``link_centres``, ``link_halves``: :func:`~hrqp.distance.segment_balls`).
    """
    dim = points.shape[1]
    low, high = np.empty(dim), np.empty(dim)
    for first in range(0, links.shape[0], BLOCK):
        last = min(links.shape[0], first + BLOCK)
        nodes = _block_rule(points, links, first, last, link_halves, starts, ends, low, high)
        if 0 < nodes <= BLOCK_NODES:
            rules[first:last] = nodes
            continue
        for s in range(first, last):
            a = links[s]
            half = link_halves[a]
            rules[s] = _ball_rule(link_centres[a], half, 2.0 * half, starts, ends)


@numba.njit(cache=True, inline="always")
def _place_nodes(points, a, n, nodes, count) -> int:
    """Write link ``a``'s ``n`` nodes into columns ``count:count + n`` of ``nodes``."""
    for i in range(n):
        u = _NODES[n, i]
        for c in range(points.shape[1]):
            nodes[c, count + i] = points[a, c] + u * (points[a + 1, c] - points[a, c])
    return count + n


@numba.njit(cache=True, error_model="numpy")
def _planar_field(x0, x1, count, starts_t, ends_t, q2, f0, f1) -> None:
    """``f[i] = sum_j 2 q2[j] t / |t|^2`` at the nodes ``(x0[i], x1[i])``, ``i < count``.

    ``t = rb (C - x) + ra (D - x) = ra rb (ua + ub)``, so the term is ``q2 (ua + ub) / delta``
    (module docstring). The obstacles in the outer loop, the nodes in the inner one: a loop of
    independent columns with no branch, which the compiler turns into vector instructions (the
    numpy error model leaves out the division's zero test: a far pair's ``|t|`` is never zero).
    """
    for i in range(count):
        f0[i] = 0.0
        f1[i] = 0.0
    for j in range(q2.shape[0]):
        c0, c1, d0, d1 = starts_t[0, j], starts_t[1, j], ends_t[0, j], ends_t[1, j]
        weight = 2.0 * q2[j]
        for i in range(count):
            p0, p1 = c0 - x0[i], c1 - x1[i]
            r0, r1 = d0 - x0[i], d1 - x1[i]
            ra = math.sqrt(p0 * p0 + p1 * p1)
            rb = math.sqrt(r0 * r0 + r1 * r1)
            t0, t1 = p0 * rb + r0 * ra, p1 * rb + r1 * ra
            f = weight / (t0 * t0 + t1 * t1)
            f0[i] += f * t0
            f1[i] += f * t1


@numba.njit(cache=True, error_model="numpy")
def _spatial_field(x0, x1, x2, count, starts_t, ends_t, q2, f0, f1, f2) -> None:
    """:func:`_planar_field` in space."""
    for i in range(count):
        f0[i] = 0.0
        f1[i] = 0.0
        f2[i] = 0.0
    for j in range(q2.shape[0]):
        c0, c1, c2 = starts_t[0, j], starts_t[1, j], starts_t[2, j]
        d0, d1, d2 = ends_t[0, j], ends_t[1, j], ends_t[2, j]
        weight = 2.0 * q2[j]
        for i in range(count):
            p0, p1, p2 = c0 - x0[i], c1 - x1[i], c2 - x2[i]
            r0, r1, r2 = d0 - x0[i], d1 - x1[i], d2 - x2[i]
            ra = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
            rb = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
            t0, t1, t2 = p0 * rb + r0 * ra, p1 * rb + r1 * ra, p2 * rb + r2 * ra
            f = weight / (t0 * t0 + t1 * t1 + t2 * t2)
            f0[i] += f * t0
            f1[i] += f * t1
            f2[i] += f * t2


@numba.njit(cache=True, inline="always")
def _add_link_sums(points, links, rules, first, last, field, k, q1, grad) -> None:
    """Add links ``first:last``'s end gradients from the field at their nodes.

    ``k q1`` times the nodes' sums of ``(1 - u) w`` and ``u w`` times the field, the nodes in
    :func:`_place_nodes`'s order.
    """
    m = 0
    for s in range(first, last):
        n, a = rules[s], links[s]
        scale = k * q1[s]
        for c in range(points.shape[1]):
            ga = gb = 0.0
            for i in range(n):
                u, w = _NODES[n, i], _WEIGHTS[n, i]
                ga += (1.0 - u) * w * field[c, m + i]
                gb += u * w * field[c, m + i]
            grad[a, c] += scale * ga
            grad[a + 1, c] += scale * gb
        m += n


@numba.njit(cache=True)
def _chain_gradient(points, links, rules, starts, ends, q1, q2, k, grad) -> None:
    """Add the gradient of every link with ``rules[s] > 0`` against every obstacle.

    Whole links' nodes fill chunks of about :data:`CHUNK`; the field at a chunk's nodes is
    summed obstacle by obstacle (:func:`_planar_field`, :func:`_spatial_field`), then each link
    sums its nodes (:func:`_add_link_sums`).
    """
    dim = points.shape[1]
    nodes = np.empty((dim, CHUNK + MAX_NODES))
    field = np.empty((dim, CHUNK + MAX_NODES))
    starts_t, ends_t = np.ascontiguousarray(starts.T), np.ascontiguousarray(ends.T)
    s = 0
    while s < links.shape[0]:
        first, count = s, 0
        while s < links.shape[0] and count < CHUNK:
            count = _place_nodes(points, links[s], rules[s], nodes, count)
            s += 1
        if dim == 2:
            _planar_field(nodes[0], nodes[1], count, starts_t, ends_t, q2, field[0], field[1])
        else:
            _spatial_field(
                nodes[0], nodes[1], nodes[2], count, starts_t, ends_t, q2,
                field[0], field[1], field[2],
            )  # fmt: skip
        _add_link_sums(points, links, rules, first, s, field, k, q1, grad)


@numba.njit(cache=True)
def _link_pairs(points, a, s, starts, ends, lengths, centres, link_centres, link_halves,
                plan, split, k, q1, q2, gradient, grad, energy, near):  # fmt: skip
    """Link ``links[s] = a`` pair by pair: each pair's own rule; ``near[s]`` when one has none.

    Returns the link's energy (0 unless ``energy``); with ``near[s]`` set nothing is added.
    """
    n_obs = starts.shape[0]
    near[s] = False
    length = 2.0 * link_halves[a]
    for j in range(n_obs):
        # _pair_rule from the links' balls found once, written out: a shared inlined helper
        # (tried returning the rule, and writing it into plan/split) made this loop 1.1 to
        # 1.3 times slower
        apart2, half = _apart2(link_centres, a, centres, j), 0.5 * (length + lengths[j])
        plan[j], split[j] = _screened_nodes(apart2, half, length), 1
        if plan[j] == 0:
            plan[j], split[j] = _unscreened_rule(points, a, starts, ends, j, length, apart2, half)
        if plan[j] == 0:
            near[s] = True
            return 0.0
    value = 0.0
    for j in range(n_obs):
        scale = k * q1[s] * q2[j]
        value += scale * _pair(
            points, a, starts, ends, j, lengths[j], plan[j], split[j], scale, gradient, grad,
            energy,
        )  # fmt: skip
    return value


@kernel((F2, I1, F2, F2, F1, F1, FLOAT, BOOL, F2, B1, BOOL))
def ss_far_chain(points, links, starts, ends, q1, q2, k, gradient, grad, near, energy) -> float:
    """Energy of the far pairs of chain links and line obstacles; gradients added to ``grad``.

    The energy is NaN unless ``energy``. Each link gets one rule for all its pairs
    (:func:`link_rules`: the most nodes any of them needs, found on a ball around the link or
    its block); the gradient sums the field at every such link's nodes obstacle by obstacle,
    in vector instructions (:func:`_chain_gradient`), and the energy takes the same nodes
    pair by pair (the logarithm is most of a node's cost, and a control tick needs the
    gradient only). A rule with more nodes than a pair needs meets a smaller bound, so every
    pair meets :data:`TOLERANCE`; the gradient is the same to the last bit whether the energy
    is asked for or not. The links without such a rule (an obstacle within about two link
    lengths) are taken pair by pair, each pair with its own rule (parts of the link for pairs
    that close).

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
    link_centres, link_halves = segment_balls(points[:-1], points[1:])
    rules = np.zeros(n_links, dtype=np.int64)
    if n_obs:
        _link_rules(points, links, link_centres, link_halves, starts, ends, rules)
    if gradient:
        _chain_gradient(points, links, rules, starts, ends, q1, q2, k, grad)
    centres, halves = segment_balls(starts, ends)
    lengths = 2.0 * halves
    plan = np.empty(n_obs, dtype=np.int64)  # one link's rules, all found before any is used
    split = np.empty(n_obs, dtype=np.int64)
    value = 0.0
    for s in range(n_links):
        near[s] = False
        if rules[s] == 0:
            value += _link_pairs(
                points, links[s], s, starts, ends, lengths, centres, link_centres, link_halves,
                plan, split, k, q1, q2, gradient, grad, energy, near,
            )  # fmt: skip
            continue
        for j in range(n_obs if energy else 0):
            scale = k * q1[s] * q2[j]
            value += scale * _pair(
                points, links[s], starts, ends, j, lengths[j], rules[s], 1, scale, False, grad,
                True,
            )  # fmt: skip
    return value if energy else math.nan


def link_rules(points: ArrayLike, links: ArrayLike, starts: ArrayLike, ends: ArrayLike) -> NDArray:
    """The nodes :func:`ss_far_chain`'s gradient alone gives each link against every obstacle.

    0: the link is taken pair by pair (an obstacle near it). ``points`` ``(n + 1, d)``,
    ``links`` indices of its links, ``starts``/``ends`` ``(m, d)`` the obstacles' ends.

    Raises
    ------
    ShapeError, NonFiniteError, InputTypeError
        The arrays are not finite real points of one dimension, or ``links`` does not index
        the links of ``points``.
    """
    pts = np.ascontiguousarray(as_array(points, (-1, -1), "points"))
    dim = pts.shape[1]
    if dim not in (2, 3) or pts.shape[0] < 2:
        raise ShapeError(f"points must be (n + 1, 2) or (n + 1, 3) with n >= 1, got {pts.shape}")
    c = np.ascontiguousarray(as_array(starts, (-1, dim), "starts"))
    d = np.ascontiguousarray(as_array(ends, (c.shape[0], dim), "ends"))
    index = np.asarray(links)
    if index.ndim != 1 or index.dtype.kind not in "iu":
        raise ShapeError(f"links must be a 1-D integer array, got {index.dtype} {index.shape}")
    if index.size and not (index.min() >= 0 and index.max() < pts.shape[0] - 1):
        raise ShapeError("links must index the links of points (0 <= k < len(points) - 1)")
    rules = np.zeros(index.size, dtype=np.int64)
    if c.shape[0]:
        centres, halves = segment_balls(pts[:-1], pts[1:])
        _link_rules(pts, np.ascontiguousarray(index, dtype=np.int64), centres, halves, c, d, rules)
    return rules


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
