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


@numba.njit(cache=True, inline="always")
def _link_min(points, k, rows, radii, n_obs, centres, halves, links, low) -> float:
    """``min(low, distances of link k from the obstacles less their radii)`` (``radii`` empty: 0).

    A pair whose balls (the obstacles' ``centres``, ``halves``; the links' ``links``, from
    :func:`segment_balls`) are farther apart than ``low`` allows cannot be nearer than ``low``
    (the triangle inequality) and is not measured: the result is the exact minimum, found
    with a few multiplications for most pairs.
    """
    segments = rows.shape[0] - n_obs
    m = n_obs - segments
    dim = points.shape[1]
    sized = radii.shape[0] > 0
    link_centres, link_halves = links
    for o in range(n_obs):
        reach = low + link_halves[k] + halves[o] + (radii[o] if sized else 0.0)
        apart = 0.0
        for e in range(dim):
            diff = link_centres[k, e] - centres[o, e]
            apart += diff * diff
        if apart > reach * reach:  # reach is inf while nothing is measured: never true
            continue
        if o < m:
            d = point_segment(points, k, points, k + 1, rows, o)[0]
        else:  # segment o - m runs from row o to row o + L
            d = segment_segment(points, k, points, k + 1, rows, o, rows, o + segments)[0]
        low = min(low, d - radii[o] if sized else d)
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
    no_radii = np.empty(0)
    centres, halves = obstacle_balls(rows, n_obs)
    balls = segment_balls(points[:-1], points[1:])
    low = math.inf
    for i in range(links.shape[0]):
        if not 0 <= links[i] < points.shape[0] - 1:
            raise ShapeError("links must index the links of points (0 <= k < len(points) - 1)")
        low = _link_min(points, links[i], rows, no_radii, n_obs, centres, halves, balls, low)
    return low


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
    centres, halves = obstacle_balls(rows, n_obs)
    balls = segment_balls(points[:-1], points[1:])
    low = math.inf
    for k in range(points.shape[0] - 1):
        low = _link_min(points, k, rows, radii, n_obs, centres, halves, balls, low)
    return low - link_radius
