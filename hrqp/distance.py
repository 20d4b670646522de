"""Exact closest-point distances between link segments and obstacle points or segments.

Compiled kernels (numba, cached on disk) for the per-pair work that the clearance rows and their
post-step check do: a Python call per pair, or a chain of NumPy calls on a few pairs, would cost
more than the arithmetic. The kernels read coordinates by index from ``(k, d)`` float arrays
(``d = 2`` in the plane, ``3`` in space), so that the inner loops make no array views, and handle
degenerate segments (zero length: a point), so the links of real arms whose consecutive joints
share an origin are points of the chain here.

The segment-segment closest points follow the clamped-parameter method (both parameters in
``[0, 1]``, the degenerate and parallel cases first); the tests check every kernel against
brute-force sampling and against :mod:`hrqp.coulomb`'s vectorised distances.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from hrqp._numba import F1, F2, FLOAT, I1, INT, kernel
from hrqp.errors import ShapeError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = [
    "block_balls",
    "link_obstacle_distance",
    "min_link_distance",
    "min_surface_distance",
    "obstacle_balls",
    "pair_distances",
    "point_segment",
    "segment_balls",
    "segment_segment",
]

PARALLEL = 1e-14
"""Relative size of ``|u x v|^2`` below which two segments are treated as parallel."""


@numba.njit(cache=True, inline="always")
def _clamp01(x: float) -> float:
    return min(max(x, 0.0), 1.0)


@numba.njit(cache=True, inline="always")
def point_segment(
    a: FloatArray, i: int, b: FloatArray, j: int, p: FloatArray, m: int
) -> tuple[float, float]:
    """Distance from point ``p[m]`` to segment ``a[i] -> b[j]``; the closest point's parameter.

    Returns
    -------
    distance, t
        ``|p - (a + t (b - a))|`` with ``t`` in ``[0, 1]`` (``0`` for a point segment).
    """
    uu = up = 0.0
    for c in range(a.shape[1]):
        u = b[j, c] - a[i, c]
        uu += u * u
        up += u * (p[m, c] - a[i, c])
    t = _clamp01(up / uu) if uu > 0.0 else 0.0
    s = 0.0
    for c in range(a.shape[1]):
        r = p[m, c] - (a[i, c] + t * (b[j, c] - a[i, c]))
        s += r * r
    return math.sqrt(s), t


@numba.njit(cache=True, inline="always")
def segment_segment(
    a: FloatArray, i: int, b: FloatArray, j: int, c: FloatArray, k: int, d: FloatArray, m: int
) -> tuple[float, float, float]:
    """Distance between segments ``a[i] -> b[j]`` and ``c[k] -> d[m]``; the closest parameters.

    Returns
    -------
    distance, s, t
        The closest points are ``a + s (b - a)`` and ``c + t (d - c)``, ``s, t`` in ``[0, 1]``.
    """
    uu = uv = vv = ur = vr = 0.0
    for e in range(a.shape[1]):
        u = b[j, e] - a[i, e]
        v = d[m, e] - c[k, e]
        r = a[i, e] - c[k, e]
        uu += u * u
        uv += u * v
        vv += v * v
        ur += u * r
        vr += v * r
    if uu <= 0.0 and vv <= 0.0:
        s = t = 0.0
    elif uu <= 0.0:
        s = 0.0
        t = _clamp01(vr / vv)
    elif vv <= 0.0:
        t = 0.0
        s = _clamp01(-ur / uu)
    else:
        denom = uu * vv - uv * uv
        s = _clamp01((uv * vr - vv * ur) / denom) if denom > PARALLEL * uu * vv else 0.0
        t = (uv * s + vr) / vv
        if t < 0.0:
            t = 0.0
            s = _clamp01(-ur / uu)
        elif t > 1.0:
            t = 1.0
            s = _clamp01((uv - ur) / uu)
    q = 0.0
    for e in range(a.shape[1]):
        r = (a[i, e] + s * (b[j, e] - a[i, e])) - (c[k, e] + t * (d[m, e] - c[k, e]))
        q += r * r
    return math.sqrt(q), s, t


@numba.njit(cache=True, inline="always")
def link_obstacle_distance(
    points: FloatArray, k: int, rows: FloatArray, n_obs: int, o: int
) -> float:
    """Centre-line distance of link ``k`` of ``points`` from obstacle ``o`` of ``rows``.

    ``rows`` hold the ``M`` points, the ``L`` segment starts and the ``L`` segment ends
    (:attr:`hrqp.obstacles.ObstacleSet.position_rows`), ``n_obs = M + L``; obstacle ``o >= M``
    is the segment from row ``o`` to row ``o + L``.
    """
    segments = rows.shape[0] - n_obs
    if not (0 <= k < points.shape[0] - 1 and 0 <= o < n_obs and 0 <= segments <= n_obs):
        raise ShapeError("k must index a link of points, o an obstacle of rows (M + L = n_obs)")
    if o < n_obs - segments:
        return point_segment(points, k, points, k + 1, rows, o)[0]
    return segment_segment(points, k, points, k + 1, rows, o, rows, o + segments)[0]


@numba.njit(cache=True)
def pair_distances(
    starts: FloatArray,
    ends: FloatArray,
    points: FloatArray,
    seg_starts: FloatArray,
    seg_ends: FloatArray,
    link: IntArray,
    obstacle: IntArray,
    out: FloatArray,
) -> None:
    """Centre-line distances of chosen (link, obstacle) pairs, written into ``out``.

    Parameters
    ----------
    starts, ends
        ``(n, d)`` link end points.
    points
        ``(M, d)`` point obstacles.
    seg_starts, seg_ends
        ``(L, d)`` segment obstacles; obstacle index ``M + j`` is segment ``j``.
    link, obstacle
        ``(P,)`` pair indices.
    out
        ``(P,)`` distances (m), radii not subtracted.
    """
    m = points.shape[0]
    for p in range(link.shape[0]):
        k, o = link[p], obstacle[p]
        if o < m:
            out[p] = point_segment(starts, k, ends, k, points, o)[0]
        else:
            out[p] = segment_segment(starts, k, ends, k, seg_starts, o - m, seg_ends, o - m)[0]


@numba.njit(cache=True, inline="always")
def _check_rows(rows, n_obs) -> None:
    """Raise :class:`ShapeError` unless ``rows`` holds points and segment ends of ``n_obs``."""
    segments = rows.shape[0] - n_obs
    if n_obs < 0 or segments < 0 or segments > n_obs:
        raise ShapeError("rows must hold M points and 2 L segment ends with M + L = n_obs")


@numba.njit(cache=True)
def segment_balls(starts, ends) -> tuple[FloatArray, FloatArray]:
    """Each segment's midpoint and half length ``(L, d)``, ``(L,)``: a ball that holds it."""
    if ends.shape != starts.shape:
        raise ShapeError("starts and ends must have one shape, (L, d)")
    n, dim = starts.shape
    centres = np.empty((n, dim))
    halves = np.empty(n)
    for o in range(n):
        total = 0.0
        for e in range(dim):
            centres[o, e] = 0.5 * (starts[o, e] + ends[o, e])
            total += (ends[o, e] - starts[o, e]) ** 2
        halves[o] = 0.5 * math.sqrt(total)
    return centres, halves


@numba.njit(cache=True)
def obstacle_balls(rows, n_obs) -> tuple[FloatArray, FloatArray]:
    """Each obstacle's centre and half length (0 for a point): a ball that holds it.

    ``rows`` are obstacle rows as :func:`min_link_distance` takes them; ``(n_obs, d)`` and
    ``(n_obs,)``. A link's distance from an obstacle is at least the distance of their centres
    less both half lengths (the triangle inequality).
    """
    _check_rows(rows, n_obs)
    segments = rows.shape[0] - n_obs
    m = n_obs - segments
    centres = np.empty((n_obs, rows.shape[1]))
    halves = np.zeros(n_obs)
    centres[:m] = rows[:m]
    centres[m:], halves[m:] = segment_balls(rows[m:n_obs], rows[n_obs:])
    return centres, halves


LINK_BLOCK = 32
"""Consecutive links that one bounding ball holds in the minimum's first pruning level."""

SLACK = 1e-9
"""Relative widening of a pruning test's reach: a rounding error never prunes a pair that is
within it (the pruning then only skips fewer pairs; the minimum stays exact)."""


@numba.njit(cache=True)
def block_balls(link_centres, link_halves, links, size) -> tuple[FloatArray, FloatArray]:
    """Balls that hold ``size`` consecutive links of ``links`` each: centres, radii.

    The centre is the middle of the links' centres' bounding box, the radius the farthest
    link centre's distance from it plus that link's half length.

    Raises
    ------
    ShapeError
        ``link_halves`` does not match ``link_centres``, ``links`` does not index them, or
        ``size < 1``.
    """
    if link_halves.shape[0] != link_centres.shape[0] or size < 1:
        raise ShapeError("link_halves needs one entry per link centre, and size must be >= 1")
    for i in range(links.shape[0]):
        if not 0 <= links[i] < link_centres.shape[0]:
            raise ShapeError("links must index the link centres")
    count = links.shape[0]
    blocks, dim = (count + size - 1) // size, link_centres.shape[1]
    centres, radii = np.empty((blocks, dim)), np.zeros(blocks)
    for b in range(blocks):
        first, stop = b * size, min((b + 1) * size, count)
        for e in range(dim):
            low, high = math.inf, -math.inf
            for i in range(first, stop):
                low = min(low, link_centres[links[i], e])
                high = max(high, link_centres[links[i], e])
            centres[b, e] = 0.5 * (low + high)
        for i in range(first, stop):
            k, apart = links[i], 0.0
            for e in range(dim):
                apart += (link_centres[k, e] - centres[b, e]) ** 2
            radii[b] = max(radii[b], math.sqrt(apart) + link_halves[k])
    return centres, radii


@numba.njit(cache=True, inline="always")
def _ball_gap(a, i, b, j) -> float:
    """Distance between the centres ``a[i]`` and ``b[j]``."""
    apart = 0.0
    for e in range(a.shape[1]):
        apart += (a[i, e] - b[j, e]) ** 2
    return math.sqrt(apart)


@numba.njit(cache=True)
def _block_min(points, links, first, stop, rows, n_obs, o, obstacles, radius, links_balls, low):
    """``min(low, distances of links[first:stop] from obstacle o less its radius)``.

    ``obstacles`` are the obstacles' balls (:func:`obstacle_balls`), ``links_balls`` the
    links' (:func:`segment_balls`): a link whose ball is farther from the obstacle's than
    ``low`` allows is not measured.
    """
    centres, halves = obstacles
    link_centres, link_halves = links_balls
    for i in range(first, stop):
        k = links[i]
        reach = (low + link_halves[k] + halves[o] + radius) * (1.0 + SLACK)
        if _ball_gap(link_centres, k, centres, o) > reach:  # reach is inf until a measure
            continue
        low = min(low, link_obstacle_distance(points, k, rows, n_obs, o) - radius)
    return low


@numba.njit(cache=True)
def _chain_min(points, links, rows, radii, n_obs) -> float:
    """Smallest distance of the links ``links`` from every obstacle, less its radius.

    Exact, in two pruning levels: balls of :data:`LINK_BLOCK` consecutive links, then each
    link's ball. The block and obstacle nearest by their balls are measured first (so that
    the bound is tight from the start), then every other block and obstacle whose balls are
    closer than the smallest distance so far allows (the triangle inequality: no pair of a
    farther block can be nearer).
    """
    if not (links.shape[0] and n_obs):
        return math.inf
    obstacles = obstacle_balls(rows, n_obs)
    links_balls = segment_balls(points[:-1], points[1:])
    count, sized = links.shape[0], radii.shape[0] > 0
    low = math.inf
    if count <= LINK_BLOCK:  # one block: its ball prunes nothing that the links' do not
        for o in range(n_obs):
            radius = radii[o] if sized else 0.0
            low = _block_min(points, links, 0, count, rows, n_obs, o, obstacles, radius,
                             links_balls, low)  # fmt: skip
        return low
    centres, radii_b = block_balls(links_balls[0], links_balls[1], links, LINK_BLOCK)
    blocks = radii_b.shape[0]
    gaps = np.empty((blocks, n_obs))
    seed_b, seed_o = 0, 0
    for b in range(blocks):
        for o in range(n_obs):
            gap = _ball_gap(centres, b, obstacles[0], o) - radii_b[b] - obstacles[1][o]
            gaps[b, o] = gap - (radii[o] if sized else 0.0)
            if gaps[b, o] < gaps[seed_b, seed_o]:
                seed_b, seed_o = b, o
    for p in range(-1, blocks * n_obs):
        b, o = (seed_b, seed_o) if p < 0 else (p // n_obs, p % n_obs)
        if p >= 0 and (b == seed_b and o == seed_o):
            continue
        if gaps[b, o] > low + SLACK * (abs(low) + radii_b[b] + obstacles[1][o]):
            continue
        first, stop = b * LINK_BLOCK, min((b + 1) * LINK_BLOCK, count)
        radius = radii[o] if sized else 0.0
        low = _block_min(points, links, first, stop, rows, n_obs, o, obstacles, radius,
                         links_balls, low)  # fmt: skip
    return low


@kernel((F2, I1, F2, INT))
def min_link_distance(points: FloatArray, links: IntArray, rows: FloatArray, n_obs: int) -> float:
    """Smallest centre-line distance of the links ``links`` from every obstacle (m).

    Parameters
    ----------
    points
        ``(n + 1, d)`` chain points; link ``k`` runs from ``points[k]`` to ``points[k + 1]``.
    links
        Indices of the links to measure.
    rows
        ``(M + 2 L, d)`` obstacle rows (:attr:`hrqp.obstacles.ObstacleSet.position_rows`: the
        ``M`` points, the ``L`` segment starts, the ``L`` segment ends).
    n_obs
        ``M + L``.

    Returns
    -------
    float
        The distance, radii not subtracted; ``inf`` without links or obstacles.
    """
    _check_rows(rows, n_obs)
    for i in range(links.shape[0]):
        if not 0 <= links[i] < points.shape[0] - 1:
            raise ShapeError("links must index the links of points (0 <= k < len(points) - 1)")
    return _chain_min(points, links, rows, np.empty(0), n_obs)


@kernel((F2, F2, F1, INT, FLOAT))
def min_surface_distance(
    points: FloatArray, rows: FloatArray, radii: FloatArray, n_obs: int, link_radius: float
) -> float:
    """Smallest surface distance of any link from any obstacle: the scene's clearance (m).

    Parameters
    ----------
    points
        ``(n + 1, d)`` chain points; link ``k`` runs from ``points[k]`` to ``points[k + 1]``.
    rows
        ``(M + 2 L, d)`` obstacle rows, as :func:`min_link_distance` takes them.
    radii
        ``(M + L,)`` obstacle radii.
    n_obs
        ``M + L``.
    link_radius
        Half thickness of the links.

    Returns
    -------
    float
        ``min (centre-line distance - radius - link_radius)``; ``inf`` without obstacles.
    """
    _check_rows(rows, n_obs)
    if radii.shape[0] != n_obs:
        raise ShapeError("radii must have one value per obstacle (n_obs)")
    links = np.arange(points.shape[0] - 1)
    return _chain_min(points, links, rows, radii, n_obs) - link_radius
