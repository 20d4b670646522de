"""Exact closest-point distances between link segments and obstacle points or segments.

Compiled kernels (numba, cached on disk) for the per-pair work that the clearance rows and their
post-step check do: a Python call per pair, or a chain of NumPy calls on a few pairs, would cost
more than the arithmetic. Every kernel takes coordinates as ``(k, d)`` float arrays with
``d = 2`` (plane) or ``d = 3`` and handles degenerate segments (zero length: a point), so the
links of real arms whose consecutive joints share an origin are points of the chain here.

The segment-segment closest points follow the clamped-parameter method (both parameters in
``[0, 1]``, the degenerate and parallel cases first); the tests check every kernel against
brute-force sampling and against :mod:`hrqp.coulomb`'s vectorised distances.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["pair_distances", "point_segment", "segment_segment"]

_PARALLEL = 1e-14
"""Relative size of ``|u x v|^2`` below which two segments are treated as parallel."""


@numba.njit(cache=True, inline="always")
def _dot(x: FloatArray, i: int, y: FloatArray, j: int) -> float:
    s = 0.0
    for c in range(x.shape[1]):
        s += x[i, c] * y[j, c]
    return s


@numba.njit(cache=True)
def point_segment(a: FloatArray, b: FloatArray, p: FloatArray) -> tuple[float, float]:
    """Distance from point ``p`` to segment ``a -> b`` and the closest point's parameter ``t``.

    Parameters
    ----------
    a, b, p
        ``(d,)`` coordinates (m).

    Returns
    -------
    distance, t
        ``|p - (a + t (b - a))|`` with ``t`` in ``[0, 1]`` (``0`` for a point segment).
    """
    uu = 0.0
    up = 0.0
    for c in range(a.shape[0]):
        u = b[c] - a[c]
        uu += u * u
        up += u * (p[c] - a[c])
    t = 0.0
    if uu > 0.0:
        t = min(max(up / uu, 0.0), 1.0)
    s = 0.0
    for c in range(a.shape[0]):
        r = p[c] - (a[c] + t * (b[c] - a[c]))
        s += r * r
    return math.sqrt(s), t


@numba.njit(cache=True)
def segment_segment(
    a: FloatArray, b: FloatArray, c: FloatArray, d: FloatArray
) -> tuple[float, float, float]:
    """Distance between segments ``a -> b`` and ``c -> d``, and the closest points' parameters.

    Returns
    -------
    distance, s, t
        The closest points are ``a + s (b - a)`` and ``c + t (d - c)``, ``s, t`` in ``[0, 1]``.
    """
    dim = a.shape[0]
    uu = uv = vv = ur = vr = 0.0
    for k in range(dim):
        u = b[k] - a[k]
        v = d[k] - c[k]
        r = a[k] - c[k]
        uu += u * u
        uv += u * v
        vv += v * v
        ur += u * r
        vr += v * r
    if uu <= 0.0 and vv <= 0.0:
        s = t = 0.0
    elif uu <= 0.0:
        s = 0.0
        t = min(max(vr / vv, 0.0), 1.0)
    elif vv <= 0.0:
        t = 0.0
        s = min(max(-ur / uu, 0.0), 1.0)
    else:
        denom = uu * vv - uv * uv
        s = 0.0
        if denom > _PARALLEL * uu * vv:
            s = min(max((uv * vr - vv * ur) / denom, 0.0), 1.0)
        t = (uv * s + vr) / vv
        if t < 0.0:
            t = 0.0
            s = min(max(-ur / uu, 0.0), 1.0)
        elif t > 1.0:
            t = 1.0
            s = min(max((uv - ur) / uu, 0.0), 1.0)
    q = 0.0
    for k in range(dim):
        r = (a[k] + s * (b[k] - a[k])) - (c[k] + t * (d[k] - c[k]))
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
    """Center-line distances of chosen (link, obstacle) pairs, written into ``out``.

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
            out[p] = point_segment(starts[k], ends[k], points[o])[0]
        else:
            j = o - m
            out[p] = segment_segment(starts[k], ends[k], seg_starts[j], seg_ends[j])[0]
