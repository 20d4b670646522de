"""Follow-the-leader: the tip advances along a path and the body stays inscribed in it.

A :class:`GuidePath` is a curve ``c(s)`` by arc length ``s`` (a polyline, or a cubic spline
through the given points, sampled densely enough that the polyline's length is the
spline's to 1e-7). :class:`FollowTheLeader` is a task (the :mod:`hrqp.tasks`
contract) whose rows hold the tip at ``c(s_tip)`` and every chain point that has passed the
path's entry (``s = 0``) at its place on the path: the chain *inscribed* in the curve,

    s_n = s_tip,   s_(k) < s_(k+1) with |c(s_k) - c(s_(k+1))| = L_k   (walking back from the tip),

``L_k`` the length of link ``k``; the points with ``s_k < 0`` (not yet in) are free. Only the
joint points are held: a straight link between two points on a curve of curvature ``kappa``
strays from it by its sagitta, at most ``kappa L^2 / 8``, which is the smallest body deviation
a chain of links of length ``L`` can have (:meth:`GuidePath.sagitta_bound`). The task has
``(n + 1) d`` rows, those of free points zero; its Jacobian costs O(n^2) (one row block per held
point), fine for the tens of links snake arms carry through a pipe.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline

from hrqp._validation import as_array, positive
from hrqp.arm import Arm
from hrqp.errors import ParameterError, ShapeError
from hrqp.kinematics import ChainState
from hrqp.tasks import Task

FloatArray = NDArray[np.float64]

__all__ = ["FollowTheLeader", "GuidePath"]

_SPLINE_SAMPLES = 4000


class GuidePath:
    """A curve by arc length, through ``points`` (``(K, d)``, K >= 2).

    Parameters
    ----------
    points
        The polyline's vertices, or the spline's knots, entry first (m).
    kind
        ``"polyline"`` or ``"spline"`` (a natural cubic spline by chord length).
    """

    def __init__(self, points: ArrayLike, kind: str = "polyline") -> None:
        pts = as_array(points, (-1, -1), "points")
        if pts.shape[0] < 2 or pts.shape[1] not in (2, 3):
            raise ShapeError(f"points must be (K >= 2, 2 or 3), got shape {pts.shape}")
        chords = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        if not np.all(chords > 0.0):
            raise ParameterError("points must not repeat (a zero-length piece has no direction)")
        if kind == "spline":
            knots = np.concatenate([[0.0], np.cumsum(chords)])
            self._spline: CubicSpline | None = CubicSpline(knots, pts, bc_type="natural")
            dense = self._spline(np.linspace(0.0, knots[-1], _SPLINE_SAMPLES))
        elif kind == "polyline":
            self._spline = None
            dense = pts
        else:
            raise ParameterError(f"kind must be 'polyline' or 'spline', got {kind!r}")
        self.kind = kind
        self.vertices = dense
        self.s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])

    @property
    def length(self) -> float:
        """Arc length (m)."""
        return float(self.s[-1])

    @property
    def dim(self) -> int:
        """2 (plane) or 3."""
        return int(self.vertices.shape[1])

    def point(self, s: float) -> FloatArray:
        """``c(s)``, ``s`` clamped to ``[0, length]``."""
        s = min(max(float(s), 0.0), self.length)
        i = int(np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.s) - 2))
        u = (s - self.s[i]) / (self.s[i + 1] - self.s[i])
        return self.vertices[i] + u * (self.vertices[i + 1] - self.vertices[i])

    def tangent(self, s: float) -> FloatArray:
        """Unit tangent at ``s`` (of the polyline piece there)."""
        s = min(max(float(s), 0.0), self.length)
        i = int(np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.s) - 2))
        step = self.vertices[i + 1] - self.vertices[i]
        return step / np.linalg.norm(step)

    def back_by_chord(self, s: float, chord: float) -> float:
        """The ``s' < s`` with ``|c(s') - c(s)| = chord`` nearest ``s``; -inf if it leaves the path.

        The polyline's vertices behind ``s`` are measured at once; the last piece whose far end
        is a chord away or more holds the answer, exactly (the root of a quadratic along it).
        The nearest crossing is taken: the distance need not grow monotonically along a path
        that turns back on itself.
        """
        s = min(max(float(s), 0.0), self.length)
        here = self.point(s)
        top = int(np.searchsorted(self.s, s, side="left"))  # vertices [0, top) lie behind s
        behind = np.linalg.norm(self.vertices[:top] - here, axis=1)
        out = np.flatnonzero(behind >= chord)
        if out.size == 0:
            return -math.inf
        i = int(out[-1])  # vertex i is a chord away or more, vertices i+1 .. top-1 are not
        a = self.vertices[i]
        b = self.point(s) if i + 1 >= top else self.vertices[i + 1]
        end = s if i + 1 >= top else self.s[i + 1]
        # |a + u (b - a) - here| = chord: the largest root in [0, 1] (the crossing nearest s;
        # the distance is >= chord at u = 0 and < chord at u = 1, so one lies there).
        d, f = b - a, a - here
        qa, qb, qc = d @ d, 2.0 * (d @ f), f @ f - chord * chord
        root = math.sqrt(max(qb * qb - 4.0 * qa * qc, 0.0))
        roots = [(-qb + root) / (2.0 * qa), (-qb - root) / (2.0 * qa)] if qa > 0 else [0.0]
        inside = [u for u in roots if -1e-12 <= u <= 1.0 + 1e-12]
        u = min(max(max(inside, default=0.0), 0.0), 1.0)
        return float(self.s[i] + u * (end - self.s[i]))

    def distance(self, points: ArrayLike) -> FloatArray:
        """Distance of each point (``(P, d)``) to the path (m)."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        a, b = self.vertices[:-1], self.vertices[1:]
        ab = b - a
        t = np.einsum("pkd,kd->pk", p[:, None, :] - a[None], ab) / np.einsum("kd,kd->k", ab, ab)
        closest = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
        return np.linalg.norm(p[:, None, :] - closest, axis=2).min(axis=1)

    def max_curvature(self) -> float:
        """Largest curvature (1/m): the spline's, or 0 for a polyline (its corners: inf)."""
        if self._spline is None:
            turns = np.diff(self.vertices, axis=0)
            straight = np.allclose(np.cross(turns[:-1], turns[1:]), 0.0) if len(turns) > 1 else True
            return 0.0 if straight else math.inf
        u = np.linspace(0.0, self._spline.x[-1], _SPLINE_SAMPLES)
        d1, d2 = self._spline(u, 1), self._spline(u, 2)
        if d1.shape[1] == 2:
            cross = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
        else:
            cross = np.linalg.norm(np.cross(d1, d2), axis=1)
        return float((cross / np.linalg.norm(d1, axis=1) ** 3).max())

    def sagitta_bound(self, link_length: float) -> float:
        """``kappa_max L^2 / 8``: how far a link inscribed in the path may stray from it (m)."""
        return self.max_curvature() * link_length**2 / 8.0


class FollowTheLeader(Task):
    """The tip at ``c(progress)``; every chain point past the entry inscribed in the path.

    Parameters
    ----------
    arm
        The arm (its chain points are the joint origins and the tip).
    path
        The :class:`GuidePath` (in task coordinates).
    gain, weight
        As for :class:`~hrqp.tasks.PositionTask`.

    Attributes
    ----------
    progress
        ``s_tip`` (m along the path), set by the caller each tick (the leader's advance).
    rate
        ``ds_tip/dt`` (m/s): the leader's speed, fed forward to every held point along the
        path's tangent (an inscribed chain slides along its curve at about the leader's speed).
    """

    def __init__(self, arm: Arm, path: GuidePath, *, gain: float = 5.0, weight: float = 1.0):
        super().__init__(arm, arm.nv, gain)
        if path.dim != arm.task_dim:
            raise ShapeError(f"path is {path.dim}-D, the arm's task space is {arm.task_dim}-D")
        self.path = path
        self.dim = (arm.nv + 2) * arm.task_dim
        self._set_weights(np.full(self.dim, positive(weight, "weight")))
        self._frames = [arm.frame(k) for k in range(arm.nv + 1)]
        self._lengths = arm.link_lengths()
        self.progress = 0.0
        self.rate = 0.0
        self._places: tuple[float, FloatArray] | None = None

    @property
    def weights(self) -> FloatArray:
        """``(dim,)`` the rows' weights."""
        return self._weights

    def places(self) -> FloatArray:
        """``(n + 1,)`` each chain point's arc length on the path (``-inf``: not yet in).

        Found once per progress (the error, velocity and Jacobian of a tick share them).
        """
        if self._places is not None and self._places[0] == self.progress:
            return self._places[1]
        s = np.full(self.arm.nv + 1, -math.inf)
        s[-1] = self.progress
        for k in range(self.arm.nv - 1, -1, -1):
            if s[k + 1] == -math.inf:
                break
            s[k] = self.path.back_by_chord(s[k + 1], self._lengths[k])
        self._places = (self.progress, s)
        return s

    def _entry(
        self, places: FloatArray, state: ChainState
    ) -> tuple[int, FloatArray, FloatArray] | None:
        """The link through the entry: its index, the foot of ``c(0)`` on it, the rows across.

        The entry link joins the last point out to the first one in.

        The body slides through the hole along itself, so only the offset of ``c(0)`` across
        the link is held at zero: one row (the link's normal) in the plane, where its Jacobian
        is exact; in space the two across the link, exact wherever the hole is met.
        """
        outside = np.flatnonzero(places == -math.inf)
        if outside.size == 0 or outside[-1] == self.arm.nv:
            return None
        k = int(outside[-1])
        inner, outer = state.points[k + 1], state.points[k]
        along = (outer - inner) / self._lengths[k]
        foot = inner + float(along @ (self.path.point(0.0) - inner)) * along
        if self.arm.task_dim == 2:
            across = np.array([[-along[1], along[0]], [0.0, 0.0]])
        else:
            across = np.eye(3) - np.outer(along, along)
        return k, foot, across

    def compute_error(self, state: ChainState) -> FloatArray:
        """``c(s_k) - p_k`` for the points on the path (zero for the others); the entry.

        The last block is ``c(0)`` minus the entry link's point at the chord from its inner
        end (m).
        """
        d = self.arm.task_dim
        places = self.places()
        error = np.zeros((self.arm.nv + 2, d))
        for k, s in enumerate(places):
            if s > -math.inf:
                error[k] = self.path.point(s) - state.points[k]
        entry = self._entry(places, state)
        if entry is not None:
            error[-1] = entry[2] @ (self.path.point(0.0) - entry[1])
        return error.ravel()

    def velocity(self, state: ChainState) -> FloatArray:
        """``gain e`` plus ``rate`` along the path's tangent at each held point (m/s)."""
        d = self.arm.task_dim
        feed = np.zeros((self.arm.nv + 2, d))
        if self.rate:
            for k, s in enumerate(self.places()):
                if s > -math.inf and s < self.path.length:
                    feed[k] = self.rate * self.path.tangent(s)
        return self.gain * self.compute_error(state) + feed.ravel()

    def compute_jacobian(self, state: ChainState) -> FloatArray:
        """Row block ``k``: chain point ``k``'s Jacobian if it is held; the entry link point's."""
        d, nv = self.arm.task_dim, self.arm.nv
        places = self.places()
        jac = np.zeros((nv + 2, d, nv))
        held = np.flatnonzero(places > -math.inf)
        unit = np.eye(d)
        rows = state.point_gradients(np.repeat(held, d), np.tile(unit, (held.size, 1)))
        jac[held] = rows.reshape(held.size, d, nv)
        entry = self._entry(places, state)
        if entry is not None:
            k, point, across = entry
            jac[-1] = state.attached_point_gradients(np.full(d, k), np.tile(point, (d, 1)), across)
        return jac.reshape(self.dim, nv)

    def deviation(self, state: ChainState) -> float:
        """The body's largest deviation from the path (m).

        The distances to the curve of the points on it and of their links' midpoints (where a
        link's sagitta is largest).
        """
        inside = np.flatnonzero(self.places() > -math.inf)
        if inside.size == 0:
            return 0.0
        points = state.points[inside]
        links = inside[inside < self.arm.nv]
        links = links[np.isin(links + 1, inside)]
        mids = 0.5 * (state.points[links] + state.points[links + 1])
        return float(self.path.distance(np.concatenate([points, mids])).max())
