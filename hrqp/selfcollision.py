"""Link-link proximity of a chain with itself: a broadphase and the pairs' exact distances.

:func:`close_pairs` finds every pair of links ``(i, j)``, ``j - i >= min_gap`` (adjacent links
share a joint and are never apart), whose centre-line segments come closer than ``cutoff``,
without looking at all ``n^2 / 2`` pairs: each link is binned by its midpoint on a uniform grid
of cells ``h = cutoff + L_max`` wide (``L_max`` the longest link), so two links within
``cutoff`` have midpoints less than ``h`` apart and sit in the same or adjacent cells; the
cells are found by sorting the links' cell keys, and each link looks only at its ``3^d``
neighbouring cells. A pair found is measured exactly (:func:`hrqp.distance.segment_segment`:
distance and closest-point parameters). The cost is O(n log n + candidates); for a chain that
does not fold onto itself the candidates are the O(n) neighbours along it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np
from numba import types
from numpy.typing import NDArray

from hrqp._numba import F1, F2, FLOAT, INT, kernel
from hrqp.distance import segment_segment
from hrqp.errors import ParameterError, ShapeError
from hrqp.kinematics import ChainState

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["SelfPairs", "close_pairs", "state_pairs"]

I2 = types.int64[:, ::1]


class SelfPairs(NamedTuple):
    """Link pairs closer than a cut-off, with their closest points."""

    pairs: IntArray
    """``(P, 2)`` link indices ``i < j``."""
    distance: FloatArray
    """``(P,)`` centre-line distances (m)."""
    s: FloatArray
    """``(P,)`` parameter of the closest point on link ``i`` (``points[i] + s (points[i+1] -
    points[i])``)."""
    t: FloatArray
    """``(P,)`` the same on link ``j``."""
    candidates: int
    """Pairs the broadphase measured (its cost), before the cut-off."""


@numba.njit(cache=True)
def _cell_keys(points, h, keys, cells):
    """Each link's cell (of its midpoint) and a collision-free key for it; the keys' spans."""
    n, dim = points.shape[0] - 1, points.shape[1]
    low = np.full(dim, np.inf)
    for k in range(n):
        for c in range(dim):
            mid = 0.5 * (points[k, c] + points[k + 1, c])
            cells[k, c] = math.floor(mid / h)
            low[c] = min(low[c], cells[k, c])
    span = np.zeros(dim, dtype=np.int64)
    for k in range(n):
        for c in range(dim):
            cells[k, c] -= int(low[c]) - 1  # from 1, so that neighbours never go negative
            span[c] = max(span[c], cells[k, c] + 2)
    for k in range(n):
        key = 0
        for c in range(dim):
            key = key * span[c] + cells[k, c]
        keys[k] = key
    return span


@kernel((F2, INT, FLOAT, I2, F1, F1, F1))
def _close_pairs(points, min_gap, cutoff, out_pairs, out_d, out_s, out_t):
    """The pairs into the ``out`` arrays; ``(count, candidates)`` (count may exceed capacity)."""
    n, dim = points.shape[0] - 1, points.shape[1]
    if n < 1:
        return 0, 0
    longest = 0.0
    for k in range(n):
        total = 0.0
        for c in range(dim):
            total += (points[k + 1, c] - points[k, c]) ** 2
        longest = max(longest, math.sqrt(total))
    h = cutoff + longest
    keys = np.empty(n, dtype=np.int64)
    cells = np.empty((n, dim), dtype=np.int64)
    span = _cell_keys(points, h, keys, cells)
    order = np.argsort(keys, kind="mergesort")
    sorted_keys = keys[order]
    count = candidates = 0
    capacity = out_pairs.shape[0]
    offsets = 3**dim
    for i in range(n):
        for o in range(offsets):
            key, rest = 0, o
            for c in range(dim):
                key = key * span[c] + cells[i, c] + (rest % 3) - 1
                rest //= 3
            lo = np.searchsorted(sorted_keys, key, side="left")
            hi = np.searchsorted(sorted_keys, key, side="right")
            for r in range(lo, hi):
                j = order[r]
                if j - i < min_gap:  # each pair once (i < j), non-adjacent only
                    continue
                candidates += 1
                d, s, t = segment_segment(points, i, points, i + 1, points, j, points, j + 1)
                if d < cutoff:
                    if count < capacity:
                        out_pairs[count, 0], out_pairs[count, 1] = i, j
                        out_d[count], out_s[count], out_t[count] = d, s, t
                    count += 1
    return count, candidates


def close_pairs(points: FloatArray, cutoff: float, min_gap: int = 2) -> SelfPairs:
    """Every link pair ``j - i >= min_gap`` of the chain ``points`` closer than ``cutoff`` (m).

    Parameters
    ----------
    points
        ``(n + 1, d)`` chain points (link ``k`` runs from ``points[k]`` to ``points[k + 1]``).
    cutoff
        Centre-line distance below which a pair is returned (m, > 0).
    min_gap
        Smallest index difference of a pair (2: all but adjacent links).
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise ShapeError(f"points must be (n + 1, 2 or 3), got shape {pts.shape}")
    if not (cutoff > 0.0 and math.isfinite(cutoff)):
        raise ParameterError(f"cutoff must be a finite positive distance, got {cutoff!r}")
    if isinstance(min_gap, bool) or not isinstance(min_gap, int | np.integer) or min_gap < 1:
        raise ParameterError(f"min_gap must be an integer >= 1, got {min_gap!r}")
    capacity = max(16, 4 * pts.shape[0])
    while True:
        pairs = np.empty((capacity, 2), dtype=np.int64)
        d, s, t = np.empty(capacity), np.empty(capacity), np.empty(capacity)
        count, candidates = _close_pairs(pts, int(min_gap), float(cutoff), pairs, d, s, t)
        if count <= capacity:
            return SelfPairs(pairs[:count], d[:count], s[:count], t[:count], int(candidates))
        capacity = count


def state_pairs(state: ChainState, cutoff: float, min_gap: int = 2) -> SelfPairs:
    """:func:`close_pairs` of a tick's chain state, found once per state and cut-off.

    The tick's consumers (the self-repulsion's gradient and step control, the self-clearance
    rows) share the broadphase through the state's memo.
    """
    key = ("close_pairs", float(cutoff), int(min_gap))
    found = state.memo.get(key)
    if found is None:
        found = state.memo[key] = close_pairs(state.points, cutoff, min_gap)
    return found  # type: ignore[return-value]
