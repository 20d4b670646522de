"""Hard link/obstacle clearance: velocity-damper rows, and a check of the true step.

:class:`ClearanceLimit` gives the QP one row per close link/obstacle pair (the velocity damper of
NEO, with the obstacle's own velocity) and, after the solve, checks the *true* distances at the
end of the step (:meth:`ClearanceLimit.check_step`): first-order rows alone let a link sink into
an obstacle by the curvature of the distance along the step (about 1 mm per tick at 2 rad/s). A
pair whose true distance falls short of what its row promised gets its row tightened by the
measured shortfall (or a row, if it had none), and the controller solves again; the largest
shortfall of the last tick's candidate steps pre-tightens the next tick's row of the same pair,
so that a pair sliding along ``d_s`` rarely needs the second solve. That pre-tightening stops at
standing still (the tick's QP stays feasible); a correction tightens in full, below standing
still if need be: a pair at ``d_s`` that slides along its obstacle must move out by the
curvature of its path, or it could never slide at all. The guarantee and its proof are
in docs/qp.md.

The per-pair work (distances of all pairs, the closest ``K``, their joint rows, the post-step
distances) runs in compiled kernels: at 20 links and 8 obstacles a chain of NumPy calls would
cost several times the arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import NamedTuple

import numba
import numpy as np
from numpy.typing import NDArray

from hrqp._numba import B1, BOOL, F1, F2, F3, FLOAT, I1, INT, LIMITS, kernel, row_dot
from hrqp._validation import positive
from hrqp.arm import Arm
from hrqp.distance import (
    block_balls,
    link_obstacle_distance,
    obstacle_balls,
    point_segment,
    segment_balls,
    segment_segment,
)
from hrqp.errors import ParameterError, ShapeError
from hrqp.kinematics import ChainState
from hrqp.obstacles import LineCharge, ObstacleSet, PointCharge, VelocityEstimator
from hrqp.qp.limits import RowLimit, StepCheck

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["CORRECTION_TOL", "GUARANTEE_TOL", "ClearanceLimit", "Damper", "kept_distance"]

GUARANTEE_TOL = 1e-6
"""Largest shortfall (m) below ``d_s`` that a checked step may leave (the stated guarantee)."""

MEASURE_TOL = 1e-9
"""Loss (m) of a pair's distance over a step that counts as none (the distances' rounding)."""

CORRECTION_TOL = 1e-7
"""Shortfall (m) below a pair's required distance from which its row is corrected."""


@numba.njit(cache=True, inline="always")
def kept_distance(before: float, d_s: float) -> float:
    """The distance a checked step must keep for a pair ``before`` (m) apart: the guarantee.

    At or above ``d_s``: ``d_s - GUARANTEE_TOL``. Below it: no closer than before, and never
    out of the band ``[d_s - GUARANTEE_TOL, d_s)`` once in it; so a pair cannot creep inwards
    by a sub-tolerance loss tick after tick.
    """
    return min(before - MEASURE_TOL, d_s - GUARANTEE_TOL)


CONTACT_SEPARATION = 1e-12
"""Centre-line separation (m) below which a pair has no direction (its row is zero)."""

SLACK = 0.25
"""Fraction of a pair's damper rate (approach allowed, or recovery) by which its true distance
may miss the damper's promise before its row is corrected."""

EXACT_WITHIN = 1.0
"""Multiple of ``d_i`` within which every pair's distance is measured exactly each tick; beyond,
a pair far from the nearest gets a lower bound (its requirement there does not depend on it)."""

CORRECTION_FACTOR = 1.25
"""A short pair's row is tightened by its measured shortfall times this: the corrected step
differs from the one measured, and its second-order term with it, so a correction by the
shortfall alone tends to fall just short again and cost one more solve."""

MEMORY_FACTOR = 1.25
"""The last tick's shortfall of a pair, times this, pre-tightens the pair's next row."""

_TINY = float(np.finfo(float).tiny)

SPARE_ROWS = 2
"""Rows held per row of the closeness budget: the rest go to pairs the step check finds short.

With rows for the closest pairs only, a crowded scene (more pairs near ``d_s`` than rows) can
starve: a row given to a short pair is taken from another, which then falls short in turn, and
the arm brakes to a stop and stays. Spare rows are unused (``h = +inf``) until needed, and a
pair that fell short keeps its row on the next tick (:func:`_select_pairs`)."""


class Damper(NamedTuple):
    """A velocity damper's settings, checked once for every kind of clearance row.

    ``d_s``, ``d_i`` (m, surface to surface), ``xi`` (m/s) and the links' half thickness (m).
    """

    safety_distance: float
    influence_distance: float
    gain: float
    link_radius: float

    @classmethod
    def checked(
        cls, safety_distance: float, influence_distance: float, gain: float, link_radius: float
    ) -> Damper:
        """The settings, each checked (finite, positive, ``d_i > d_s``), or a typed error."""
        d_s = positive(safety_distance, "safety_distance", allow_zero=True)
        d_i = positive(influence_distance, "influence_distance")
        if d_i <= d_s:
            raise ParameterError("influence_distance must exceed safety_distance")
        r = positive(link_radius, "link_radius", allow_zero=True)
        return cls(d_s, d_i, positive(gain, "gain"), r)


# ---------------------------------------------------------------------------------- kernels
# Obstacles travel as one (M + 2 L, d) array of rows (ObstacleSet.position_rows: the M points,
# the L segment starts, the L segment ends), their velocities alike; obstacle o < M is point o,
# o >= M is segment j = o - M from row M + j to row M + L + j. Link k runs from chain point k to
# k + 1. The kernels take arrays one by one: a tuple argument costs numba more to unbox.


@numba.njit(cache=True, inline="always")
def _required(d: float, d_s: float, d_i: float, rate_dt: float) -> float:
    """The distance a pair must keep after the step: the damper's promise, ``d_s`` beyond ``d_i``.

    Below ``d_s`` this is the recovery ``d + rate dt (d_s - d)``.
    """
    return d_s if d > d_i else d - rate_dt * (d - d_s)


@numba.njit(cache=True, inline="always")
def _split(obs, n_obs) -> tuple[int, int]:
    """``(M, L)``: the numbers of point and segment obstacles in the rows ``obs``."""
    segments = obs.shape[0] - n_obs
    return n_obs - segments, segments


@numba.njit(cache=True, inline="always")
def _ball_bounds(link_centres, half, k, centres, halves, radii, out) -> None:
    """``out[k]``: link ``k``'s lower bounds from the balls (a loop the compiler vectorises).

    ``half`` is the link's half length plus its radius.
    """
    if centres.shape[1] == 2:
        x, y = link_centres[k, 0], link_centres[k, 1]
        for o in range(centres.shape[0]):
            dx, dy = x - centres[o, 0], y - centres[o, 1]
            out[k, o] = math.sqrt(dx * dx + dy * dy) - half - halves[o] - radii[o]
        return
    x, y, z = link_centres[k, 0], link_centres[k, 1], link_centres[k, 2]
    for o in range(centres.shape[0]):
        dx, dy, dz = x - centres[o, 0], y - centres[o, 1], z - centres[o, 2]
        out[k, o] = math.sqrt(dx * dx + dy * dy + dz * dz) - half - halves[o] - radii[o]


PRUNE_BLOCK = 8
"""Consecutive links that one ball holds in the surface distances' first pruning level."""


@numba.njit(cache=True, fastmath={"nnan", "ninf", "nsz"})
def _row_min(out, k) -> float:
    """``min(out[k])`` of finite entries, in vector lanes (a minimum is exact in any order)."""
    low = math.inf
    for o in range(out.shape[1]):
        low = min(low, out[k, o])
    return low


@kernel((F2, F2, F1, FLOAT, FLOAT, FLOAT, F2, I1, F1))
def _surface_distances(points, obs, radii, link_radius, exact_within, d_i, out, close, nearest):
    """``(n, M)`` surface distances of the link/obstacle pairs into ``out``; ``(minimum, count)``.

    Exact for every pair that may be within ``exact_within`` (at least ``d_i``) and for the
    nearest one; a pair whose bounding balls (:func:`hrqp.distance.obstacle_balls`) are
    farther apart than both gets that lower bound instead. Beyond ``d_i`` a pair's
    requirement is ``d_s`` whatever its distance, so the step check and the rows read a lower
    bound there as they read the distance, only more cautiously: more pairs measured exactly
    after the step, a row added for one allowing a slower approach.

    The pairs are measured in pair order, each where its bound is within ``exact_within`` or
    below the smallest distance so far. Once that is within ``exact_within``, a block of
    :data:`PRUNE_BLOCK` links (:func:`~hrqp.distance.block_balls`) looks only at the
    obstacles its own ball is within reach of (the others' bounds, on each link's ball, are
    farther still). ``close`` gets the pairs ``k M + o`` measured below ``d_i``, in pair
    order, ``count`` is their number, and ``nearest[k]`` is the smallest of ``out[k]``.
    """
    n, n_obs = out.shape
    centres, halves = obstacle_balls(obs, n_obs)
    link_centres, link_halves = segment_balls(points[:-1], points[1:])
    block_centres, block_radii = block_balls(link_centres, link_halves, np.arange(n), PRUNE_BLOCK)
    block_bounds = np.empty((block_radii.shape[0], n_obs))
    reached = np.empty(n_obs, dtype=np.int64)  # the obstacles within reach of a block's ball
    everyone = np.arange(n_obs)
    low, count = math.inf, 0
    for b in range(block_radii.shape[0]):
        _ball_bounds(block_centres, block_radii[b] + link_radius, b, centres, halves, radii,
                     block_bounds)  # fmt: skip
        m = 0
        for o in range(n_obs):
            if not block_bounds[b, o] > exact_within:
                reached[m] = o
                m += 1
        for k in range(b * PRUNE_BLOCK, min(n, (b + 1) * PRUNE_BLOCK)):
            _ball_bounds(link_centres, link_halves[k] + link_radius, k, centres, halves, radii,
                         out)  # fmt: skip
            for o in everyone if low > exact_within else reached[:m]:
                lower = out[k, o]
                if lower > exact_within and lower > low:
                    continue
                d = link_obstacle_distance(points, k, obs, n_obs, o) - radii[o] - link_radius
                out[k, o] = d
                low = min(low, d)
                if d < d_i:
                    close[count] = k * n_obs + o
                    count += 1
            nearest[k] = _row_min(out, k)
    return low, count


@numba.njit(cache=True, inline="always")
def _closest(points, obs, vel, n_obs, k, o, x, c, v) -> float:
    """Closest points ``x`` (link ``k``) and ``c`` (obstacle ``o``), ``c``'s velocity ``v``.

    Returns the link parameter of ``x``.
    """
    m, segments = _split(obs, n_obs)
    dim = points.shape[1]
    if o < m:
        u = point_segment(points, k, points, k + 1, obs, o)[1]
        for i in range(dim):
            c[i] = obs[o, i]
            v[i] = vel[o, i]
    else:
        e = o + segments  # the segment runs from row o to row e
        _, u, t = segment_segment(points, k, points, k + 1, obs, o, obs, e)
        for i in range(dim):
            c[i] = obs[o, i] + t * (obs[e, i] - obs[o, i])
            v[i] = vel[o, i] + t * (vel[e, i] - vel[o, i])
    for i in range(dim):
        x[i] = points[k, i] + u * (points[k + 1, i] - points[k, i])
    return u


@numba.njit(cache=True)
def _select_pairs(dist, close, select, memory, out) -> int:
    """The pairs ``close`` (those with ``d < d_i``, in pair order) into ``out``; their count.

    The closest ``select`` of them, then those that fell short on the last tick (``memory > 0``),
    closest first, while ``out`` has room: a pair the step check had to give a row keeps one.
    """
    if close.size > select:
        order = close[np.argsort(dist.ravel()[close], kind="mergesort")]
        rest = order[select:]
        short = rest[memory[rest] > 0.0][: out.shape[0] - select]
        close = np.sort(np.concatenate((order[:select], short)))
    out[: close.size] = close
    return close.size


@numba.njit(cache=True, inline="always")
def _planar_turn(columns, j, x0, x1, n0, n1) -> float:
    """Revolute joint ``j``'s entry in the plane: ``(omega_j x (x - o_j)) . n``.

    ``omega x r = (a_x r_x - a_y r_y, a_x r_y + a_y r_x)`` with the joint's axis ``a``; the
    joints' origins and axes are read from :func:`_planar_columns`.
    """
    r0 = x0 - columns[0, j]
    r1 = x1 - columns[1, j]
    g0 = columns[2, j] * r0 - columns[3, j] * r1
    g1 = columns[2, j] * r1 + columns[3, j] * r0
    return g0 * n0 + g1 * n1


@numba.njit(cache=True)
def _joint_row(axes, revolute, points, columns, k, u, x, normal, planar, row) -> None:
    """``row = grad_q d`` of a pair: the closest point ``x`` on link ``k`` moving along ``n``.

    Joints ``j <= k`` move link ``k`` rigidly (a revolute joint ``k`` turns it about its start,
    a prismatic one slides its own origin with it), so joint ``j`` moves ``x`` by
    ``omega_j x (x - o_j)`` or by its axis. A prismatic joint ``k + 1`` slides the link's end
    alone (the link stretches): ``u`` times its axis, ``u`` the link parameter of ``x``.
    ``columns`` are the plane's :func:`_planar_columns`; a planar chain of revolute joints
    takes :func:`_planar_row` instead.
    """
    row[:] = 0.0
    for j in range(min(k + 2, row.shape[0])):
        if not revolute[j]:
            s = 0.0
            for i in range(x.shape[0]):
                s += axes[j, i] * normal[i]
            row[j] = s if j <= k else u * s
        elif j <= k and planar:
            row[j] = _planar_turn(columns, j, x[0], x[1], normal[0], normal[1])
        elif j <= k:  # in space
            r0, r1, r2 = x[0] - points[j, 0], x[1] - points[j, 1], x[2] - points[j, 2]
            w0, w1, w2 = axes[j, 0], axes[j, 1], axes[j, 2]
            row[j] = (
                (w1 * r2 - w2 * r1) * normal[0]
                + (w2 * r0 - w0 * r2) * normal[1]
                + (w0 * r1 - w1 * r0) * normal[2]
            )


@numba.njit(cache=True, inline="always")
def _planar_columns(points, axes):
    """``(4, n)``: the joints' origins and axes of a planar chain, coordinate by coordinate.

    :func:`_planar_row` reads them down a row in contiguous columns (vector instructions).
    """
    n = axes.shape[0]
    columns = np.empty((4, n))
    for j in range(n):
        columns[0, j], columns[1, j] = points[j, 0], points[j, 1]
        columns[2, j], columns[3, j] = axes[j, 0], axes[j, 1]
    return columns


@numba.njit(cache=True, inline="always")
def _planar_row(columns, k, x0, x1, n0, n1, row) -> None:
    """:func:`_joint_row` of a planar chain of revolute joints, in a loop without branches."""
    for j in range(k + 1):
        row[j] = _planar_turn(columns, j, x0, x1, n0, n1)
    row[k + 1 :] = 0.0


@kernel((F2, F2, B1, BOOL, BOOL, F2, F2, F2, LIMITS, FLOAT, F1, I1, INT, INT, F2, F1, F1))
def _fill_rows(
    points, axes, revolute, rigid, planar, obs, vel, dist, limits, dt, memory, pairs, first,
    count, G, h, base,
) -> None:  # fmt: skip
    """Rows ``-grad_q d . qdot <= (d - required) / dt + d_dot_obstacle`` of ``pairs[first:count]``.

    ``limits`` = (d_s, d_i, rate); ``rigid``: every joint is revolute. ``base`` gets each row's
    bound before the pre-tightening by ``memory`` (the pairs' last shortfalls).
    """
    d_s, d_i, rate = limits
    n_obs = dist.shape[1]
    dim = points.shape[1]
    x, c, v, normal = np.empty(dim), np.empty(dim), np.empty(dim), np.empty(dim)
    inward = np.empty(dim)
    columns = _planar_columns(points, axes) if planar else np.empty((4, 0))
    for r in range(first, count):
        p = pairs[r]
        k, o = p // n_obs, p % n_obs
        u = _closest(points, obs, vel, n_obs, k, o, x, c, v)
        norm = 0.0
        for i in range(dim):
            normal[i] = x[i] - c[i]
            norm += normal[i] * normal[i]
        norm = math.sqrt(norm)
        approach = 0.0
        for i in range(dim):
            # Crossing centre lines (a link through a segment obstacle) have no direction.
            normal[i] = normal[i] / norm if norm > CONTACT_SEPARATION else 0.0
            approach -= normal[i] * v[i]  # d_dot of the obstacle's own motion
            inward[i] = -normal[i]
        # -grad_q d along the normal is grad_q d along -normal, to the last bit (negation is
        # exact): the row comes out negated without a pass over it
        if planar and rigid:  # the common chain, in a loop without branches
            _planar_row(columns, k, x[0], x[1], inward[0], inward[1], G[r])
        else:
            _joint_row(axes, revolute, points, columns, k, u, x, inward, planar, G[r])
        d = dist[k, o]
        base[r] = (d - _required(d, d_s, d_i, rate * dt)) / dt + approach
        # The pre-tightening never asks more than the row's own demand or standing still,
        # whichever is more (a row that allows an approach is tightened to 0 at most, one that
        # asks for a retreat not at all), so that memory never makes the tick's QP infeasible:
        # a large shortfall of a violent candidate (the elastic QP's) would otherwise demand a
        # retreat faster than the arm can go, tick after tick. The step check's corrections
        # tighten in full.
        ahead = base[r] - MEMORY_FACTOR * memory[p] / dt
        h[r] = max(ahead, min(base[r], 0.0))


@kernel((F2, F2, B1, BOOL, BOOL, F2, F2, F2, I1, LIMITS, FLOAT, F1, INT, INT, I1, I1, F2, F1, F1))
def _build_rows(
    points, axes, revolute, rigid, planar, obs, vel, dist, close, limits, dt, memory, select,
    used, pairs, row_index, G, h, base,
):  # fmt: skip
    """Select among the pairs within ``d_i`` (``close``), write their rows; their number.

    The selection is :func:`_select_pairs`'s.

    Rows from the count to ``used`` (the last tick's count) go back to zero with ``h = inf``;
    ``row_index`` maps each pair to its row (``-1`` for none).
    """
    for r in range(used):
        row_index[pairs[r]] = -1
    count = _select_pairs(dist, close, select, memory, pairs)
    for r in range(count, used):
        G[r, :] = 0.0
        h[r] = math.inf
    for r in range(count):
        row_index[pairs[r]] = r
    _fill_rows(
        points, axes, revolute, rigid, planar, obs, vel, dist, limits, dt, memory, pairs, 0,
        count, G, h, base,
    )  # fmt: skip
    return count


@numba.njit(cache=True)
def _moves(vel, n_obs, dt, out) -> None:
    """How far each obstacle may move in ``dt`` (a segment: its faster end), into ``out``."""
    m, segments = _split(vel, n_obs)
    for o in range(n_obs):
        fast = 0.0
        for row in (o, o + segments) if o >= m else (o, o):
            s = 0.0
            for c in range(vel.shape[1]):
                s += vel[row, c] ** 2
            fast = max(fast, s)
        out[o] = dt * math.sqrt(fast)


@numba.njit(cache=True, inline="always")
def _link_bound(dist, k, move_link, move_obs) -> tuple[float, float]:
    """Link ``k``'s nearest distance and its pairs' smallest bound after the step, in one pass.

    The bound is each pair's ``dist - move_link - move_obs`` as :func:`_check_step` takes it.
    """
    nearest = bound = math.inf
    for o in range(dist.shape[1]):
        d = dist[k, o]
        nearest = min(nearest, d)
        bound = min(bound, d - move_link - move_obs[o])
    return nearest, bound


@kernel((F2, F2, F2, F1, F2, F2, F1, FLOAT, LIMITS, FLOAT, F1, F2, F1, F1, I1, I1, INT, F1, F2))
def _check_step(
    before, after, dist, nearest, obs, vel, radii, link_radius, limits, dt, qdot, G, h, base,
    pairs, row_index, count, gathered, out,
):  # fmt: skip
    """The step check on every pair; tightens the rows of the pairs that fell short.

    A link point moves at most as far as the farther of the link's ends (the segment maps onto
    the moved segment), and an obstacle point at most ``dt`` times its fastest end, so a pair
    whose distance exceeds its requirement by more than both moves together is safe without an
    exact distance. While every obstacle is still, a link whose nearest pair (``nearest``,
    :func:`_surface_distances`) is beyond ``d_i`` and clears the requirement needs no pair's
    bound: its smallest is the nearest one's, less the link's move. ``count`` rows of ``G``,
    ``h``, ``base`` are in use, ``row_index`` maps a pair to its row. A rowed pair is short
    when it misses its damper's promise by more than :data:`SLACK` of the damper's rate, one
    without a row when it loses clearance (below ``min(d, d_s)``); a short pair without a row
    goes to ``out`` (pair, distance after, the damper's requirement) for the caller to give
    one.

    Returns
    -------
    n_out, short, corrected, safe, low
        Entries in ``out``; pairs short of their requirement; whether a row was tightened;
        whether every pair ends at ``>= min(d, d_s) - GUARANTEE_TOL`` (``d`` its distance
        before: kept at or above ``d_s``, never worse below it); and a
        lower bound of the smallest distance after the step (exact near ``d_s``).
    """
    d_s, d_i, rate = limits
    n, n_obs = dist.shape
    moved = obs + dt * vel
    move_obs = np.empty(n_obs)
    _moves(vel, n_obs, dt, move_obs)
    n_out = short = 0
    corrected, safe, low = False, True, math.inf
    # Beyond d_i every pair's requirement is d_s, and the bound at which it is measured the
    # larger of the two forms below (rowed, and not): a link whose pairs are all beyond d_i
    # and whose smallest bound clears that needs no pair's bookkeeping.
    clear = max(d_s + CORRECTION_TOL, (d_s - CORRECTION_TOL) + 2.0 * CORRECTION_TOL)
    still = not (move_obs > 0.0).any()
    for k in range(n):
        m0 = m1 = 0.0
        for c in range(before.shape[1]):
            m0 += (after[k, c] - before[k, c]) ** 2
            m1 += (after[k + 1, c] - before[k + 1, c]) ** 2
        move_link = math.sqrt(max(m0, m1))
        # with every obstacle still, the pairs' smallest bound below, to the last bit
        bound = nearest[k] - move_link
        if still and nearest[k] > d_i and bound >= clear:
            low = min(low, bound)
            continue
        closest, bound = _link_bound(dist, k, move_link, move_obs)
        if closest > d_i and bound >= clear:
            low = min(low, bound)
            continue
        for o in range(n_obs):
            d = dist[k, o]
            p = k * n_obs + o
            r = row_index[p]
            need = _required(d, d_s, d_i, rate * dt)
            # A rowed pair is held to its damper's promise (with SLACK of its rate); one
            # without a row (a farther neighbour of a rowed one) only to the clearance.
            if r >= 0:
                floor = need - max(CORRECTION_TOL, SLACK * rate * dt * abs(d - d_s))
                exact_below = need + CORRECTION_TOL  # measured near it: the row's memory
            else:
                floor = min(d, d_s) - CORRECTION_TOL
                exact_below = floor + 2.0 * CORRECTION_TOL
            bound = d - move_link - move_obs[o]
            if bound >= exact_below:
                low = min(low, bound)
                continue
            end = link_obstacle_distance(after, k, moved, n_obs, o) - radii[o] - link_radius
            low = min(low, end)
            if end < kept_distance(d, d_s):
                safe = False
            predicted = end
            if r >= 0:
                grad_dot = -row_dot(G, r, qdot, G.shape[1])
                approach = base[r] - (d - need) / dt
                predicted = d + dt * (grad_dot + approach)
                gathered[p] = max(gathered[p], predicted - end)
            if end >= floor:
                continue
            short += 1
            if r < 0:
                if n_out < out.shape[0]:
                    out[n_out, 0], out[n_out, 1], out[n_out, 2] = p, end, need
                    n_out += 1
                continue
            tight = base[r] - (CORRECTION_FACTOR * gathered[p] + CORRECTION_TOL) / dt
            if tight < h[r]:
                h[r] = tight
                corrected = True
    return n_out, short, corrected, safe, low


@kernel((F3, FLOAT, F2, F2, F1, FLOAT, FLOAT))
def _path_clear(paths, time, obs, vel, radii, link_radius, d_s) -> tuple[bool, float]:
    """Whether every pair keeps ``min(d_s, its distance on paths[0])`` along the whole path.

    ``paths`` is ``(R, n + 1, d)``: the chain points of the path; the obstacles are where they
    will be ``time`` from now. A pair whose distance on ``paths[0]`` exceeds ``d_s`` by more
    than its link moves along the path is skipped. Returns the verdict and the smallest
    distance found (exact where computed).
    """
    n_steps, n_points, dim = paths.shape
    n_obs = radii.shape[0]
    moved = obs + time * vel
    travel = np.zeros(n_points)
    for r in range(1, n_steps):
        for i in range(n_points):
            s = 0.0
            for c in range(dim):
                s += (paths[r, i, c] - paths[r - 1, i, c]) ** 2
            travel[i] += math.sqrt(s)
    low = math.inf
    for k in range(n_points - 1):
        reach = max(travel[k], travel[k + 1])
        for o in range(n_obs):
            size = radii[o] + link_radius
            start = link_obstacle_distance(paths[0], k, moved, n_obs, o) - size
            low = min(low, start)
            floor = min(start, d_s) - GUARANTEE_TOL
            if start - reach >= floor:
                continue
            for r in range(1, n_steps):
                d = link_obstacle_distance(paths[r], k, moved, n_obs, o) - size
                low = min(low, d)
                if d < floor:
                    return False, low
    return True, low


# ---------------------------------------------------------------------------------- the limit
class _Tick(NamedTuple):
    """What :meth:`ClearanceLimit.compute_qp_inequalities` measured, for the step check."""

    state: ChainState
    dt: float
    velocities: FloatArray  # (M + 2 L, d) rows, as the obstacles' position rows


class ClearanceLimit(RowLimit):
    """Velocity damper on each close link/obstacle pair, checked on the true step.

    ``d`` is the surface distance of link ``k`` (segment ``points[k] -> points[k + 1]``, a point
    when the two coincide) from an obstacle (point or segment, minus the obstacle's and the
    link's radius). Each pair with ``d < d_i`` gets one row: the ``max_rows`` closest, and
    those the step check found short on the last tick, up to :data:`SPARE_ROWS` times
    ``max_rows`` (in pair order; the rest zero with ``h = +inf``)::

        -grad_q d . qdot <= xi (d - d_s) / (d_i - d_s) + d_dot_obstacle

    where ``d_dot_obstacle = -n . v`` is the rate at which the obstacle's own velocity ``v``
    closes the gap (``n`` the unit separation, obstacle to link). After the solve,
    :meth:`check_step` measures the true distances at ``q + dt qdot`` with the obstacles at
    ``x + dt v`` and tightens the rows of pairs that fell short (docs/qp.md).

    Parameters
    ----------
    arm
        The arm.
    obstacles
        The obstacles (an :class:`ObstacleSet` is read live each tick; a list of the
        obstacles of an existing set gives that set).
    safety_distance
        ``d_s`` (m): the distance never to go below.
    influence_distance
        ``d_i > d_s`` (m): pairs farther than this get no row.
    gain
        ``xi`` (m/s): the largest approach speed allowed at ``d_i``; the gap ``d - d_s``
        shrinks per tick by at most the factor ``1 - xi dt / (d_i - d_s)``, which must stay
        positive (checked per tick).
    link_radius
        Half thickness of the links (m): a real arm's links are modelled as capsules of this
        radius around the segments between joint origins.
    max_rows
        Rows for the closest pairs (default ``2 * (number of obstacles) + 4``); the limit
        holds ``K = SPARE_ROWS * max_rows`` rows (at most the number of pairs), the spares for
        pairs the step check finds short.
    check_steps
        Check each solved step on the true distances (:meth:`check_step`); ``False`` gives the
        first-order rows only.

    Attributes
    ----------
    n_select
        Rows given to the closest pairs each tick.
    n_rows
        ``K``: rows held (the closest pairs' and the spares).
    last_active
        Rows in use after the last call.
    last_min_distance
        Smallest link/obstacle surface distance at the last call (m; ``inf`` before the first).
    """

    checks_steps = True

    def __init__(
        self,
        arm: Arm,
        obstacles: ObstacleSet | Iterable[PointCharge | LineCharge],
        *,
        safety_distance: float = 0.05,
        influence_distance: float = 0.3,
        gain: float = 1.0,
        link_radius: float = 0.0,
        max_rows: int | None = None,
        check_steps: bool = True,
    ) -> None:
        self.obstacles = ObstacleSet.of(obstacles)
        if self.obstacles.dim not in (None, arm.task_dim):
            raise ShapeError(
                f"obstacles are {self.obstacles.dim}-D, the arm's task space is {arm.task_dim}-D"
            )
        damper = Damper.checked(safety_distance, influence_distance, gain, link_radius)
        self.safety_distance, self.influence_distance, self.gain, self.link_radius = damper
        self.checks_steps = bool(check_steps)
        self.nv = arm.nv
        self._planar = arm.is_planar
        self._rigid = bool(arm.revolute.all())  # the joint rows' loop without branches
        n_obs = self.obstacles.n_points + self.obstacles.n_segments
        pairs = arm.n_links * n_obs
        if max_rows is not None and (
            isinstance(max_rows, bool) or not isinstance(max_rows, int | np.integer) or max_rows < 0
        ):
            raise ParameterError(f"max_rows must be an integer >= 0, got {max_rows!r}")
        self.n_select = int(min(pairs, 2 * n_obs + 4 if max_rows is None else max_rows))
        self.n_rows = int(min(pairs, SPARE_ROWS * self.n_select))
        self._G = np.zeros((self.n_rows, arm.nv))
        self._h = np.full(self.n_rows, np.inf)
        self._base = np.zeros(self.n_rows)
        self._pairs = np.zeros(self.n_rows, dtype=np.int64)
        self._row_index = np.full(pairs, -1, dtype=np.int64)
        self._distance = np.empty((arm.n_links, n_obs))
        self._close = np.empty(pairs, dtype=np.int64)  # the pairs within d_i, each tick
        self._nearest = np.empty(arm.n_links)  # each link's smallest distance (or bound)
        # A pair's shortfall (true distance below the rows' first-order promise) on the last
        # tick's steps, which pre-tightens its row; and the largest on this tick's candidates,
        # gathered by the checks (a braking candidate's own, smaller one must not erase it).
        self._memory = np.zeros(pairs)
        self._gathered = np.zeros(pairs)
        self._short = np.empty((max(pairs, 1), 3))
        self._estimator = VelocityEstimator(self.obstacles)
        self._axes_source: FloatArray | None = None
        self._axes_view: FloatArray | None = None
        self._tick: _Tick | None = None
        self.last_min_distance = np.inf
        self.last_active = 0

    def reset(self) -> None:
        """Forget the obstacles' last positions and the pairs' last shortfalls."""
        self._estimator.reset()
        self._memory[:] = 0.0
        self._gathered[:] = 0.0
        self._tick = None

    @property
    def rate(self) -> float:
        """``xi / (d_i - d_s)`` (1/s): the damper's rate of approach per metre of gap."""
        return self.gain / (self.influence_distance - self.safety_distance)

    def _limits(self) -> tuple[float, float, float]:
        return self.safety_distance, self.influence_distance, self.rate

    def _axes(self, state: ChainState) -> FloatArray:
        """The joint axes as the kernels take them (``(n, 2)`` reals in the plane)."""
        if not self._planar:
            return state.axes
        if state.axes is not self._axes_source:  # a revolute chain's axes are one constant
            self._axes_source = state.axes
            self._axes_view = state.axes.view(np.float64).reshape(self.nv, 2)
        return self._axes_view

    def compute_qp_inequalities(
        self, state: ChainState, dt: float
    ) -> tuple[FloatArray, FloatArray]:
        """Rows of the closest pairs within ``d_i``; ``(n_rows, nv)`` and ``(n_rows,)``.

        Raises
        ------
        ParameterError
            ``xi dt >= d_i - d_s`` (the damper would overshoot ``d_s`` between ticks), or an
            obstacle charge or radius was made negative in place.
        NonFiniteError
            An obstacle state holds NaN or inf (an edit in place).
        """
        d_s, d_i = self.safety_distance, self.influence_distance
        if self.gain * dt >= d_i - d_s:
            raise ParameterError(
                f"clearance gain * dt = {self.gain * dt:g} m must be below d_i - d_s = "
                f"{d_i - d_s:g} m, or the damper overshoots d_s between ticks"
            )
        obs = self.obstacles
        obs.check()
        velocities = self._estimator.estimate(dt)
        self._tick = _Tick(state, dt, velocities)
        self._memory, self._gathered = self._gathered, self._memory
        self._gathered[:] = 0.0
        if self._distance.size == 0:
            self.last_min_distance = math.inf
            return self._G, self._h
        self.last_min_distance, count = _surface_distances(
            state.points, obs.position_rows, obs.radii, self.link_radius, EXACT_WITHIN * d_i,
            d_i, self._distance, self._close, self._nearest,
        )  # fmt: skip
        if self.n_rows:
            self.last_active = _build_rows(
                state.points, self._axes(state), state.revolute, self._rigid, self._planar,
                obs.position_rows, velocities, self._distance, self._close[:count],
                self._limits(), dt, self._memory, self.n_select, self.last_active, self._pairs,
                self._row_index, self._G, self._h, self._base,
            )  # fmt: skip
        return self._G, self._h

    def check_step(
        self, state: ChainState, after: FloatArray, qdot: FloatArray, dt: float
    ) -> StepCheck:
        """Check the step ``qdot`` on the true distances at its end; tighten rows that fell short.

        Every pair is checked: those within reach of their requirement exactly (the links at
        ``after``, the obstacles at ``x + dt v``), the others by a bound on how far they can
        move. A rowed pair's requirement is its damper's promise,
        ``d - dt xi (d - d_s) / (d_i - d_s)`` (the recovery below ``d_s``); one that misses it
        by more than :data:`SLACK` of its damper rate (and :data:`CORRECTION_TOL`) gets its row
        tightened by the measured shortfall. A pair without a row (beyond the ``max_rows``
        closest) is only required to keep its clearance (``min(d, d_s)``); one that does not
        gets a row.

        Parameters
        ----------
        state
            The tick's state (the one :meth:`compute_qp_inequalities` saw).
        after
            ``(nv + 1, task_dim)`` chain points at ``q + dt qdot``.
        qdot
            The candidate command (rad/s).
        dt
            Tick length (s).
        """
        tick = self._tick
        if tick is None or tick.state is not state or self._distance.size == 0:
            return StepCheck(True, False, math.inf, 0)
        n_out, short, corrected, safe, low = _check_step(
            state.points, after, self._distance, self._nearest, self.obstacles.position_rows,
            tick.velocities, self.obstacles.radii, self.link_radius, self._limits(), dt, qdot,
            self._G, self._h, self._base, self._pairs, self._row_index, self.last_active,
            self._gathered, self._short,
        )  # fmt: skip
        for p, end, need in self._short[:n_out].tolist():
            corrected |= self._add_row(int(p), end, need, qdot, tick)
        return StepCheck(safe, corrected, low, short)

    def _add_row(self, pair: int, end: float, need: float, qdot: FloatArray, tick: _Tick) -> bool:
        """Give a short pair that had no row one (in place of the row with the most room)."""
        used = self.last_active
        if self.n_rows == 0:
            return False
        if used < self.n_rows:
            r = used
            self.last_active = used + 1
        else:
            k_all, o_all = np.divmod(self._pairs[:used], self._distance.shape[1])
            r = int(np.argmax(self._distance[k_all, o_all]))
            self._row_index[self._pairs[r]] = -1
        self._pairs[r] = pair
        self._row_index[pair] = r
        state = tick.state
        _fill_rows(
            state.points, self._axes(state), state.revolute, self._rigid, self._planar,
            self.obstacles.position_rows, tick.velocities, self._distance, self._limits(),
            tick.dt, self._memory, self._pairs, r, r + 1, self._G, self._h, self._base,
        )  # fmt: skip
        k, o = divmod(pair, self._distance.shape[1])
        d = self._distance[k, o]
        approach = self._base[r] - (d - need) / tick.dt
        predicted = d + tick.dt * (approach - float(self._G[r] @ qdot))
        shortfall = max(0.0, predicted - end)
        # A positive memory also marks the pair as short for the next tick's selection.
        self._gathered[pair] = max(self._gathered[pair], shortfall, _TINY)
        self._h[r] = self._base[r] - (CORRECTION_FACTOR * shortfall + CORRECTION_TOL) / tick.dt
        return True

    def check_path(self, states: list[ChainState], time: float) -> bool:
        """Whether the clearance holds along the path ``states``.

        Every pair that starts the path at ``>= d_s`` must stay at ``>= d_s - GUARANTEE_TOL``,
        against the obstacles where this tick's velocities take them ``time`` s from now. The
        controller checks a braking trajectory with it.
        """
        tick = self._tick
        if tick is None or self._distance.size == 0:
            return True
        clear, _ = _path_clear(
            np.stack([s.points for s in states]),
            float(time),
            self.obstacles.position_rows,
            tick.velocities,
            self.obstacles.radii,
            self.link_radius,
            self.safety_distance,
        )
        return bool(clear)
