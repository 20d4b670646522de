"""Charged obstacles: point charges, line charges, and walls, boxes and polygons built from them.

An obstacle's state (position, velocity, charge, radius) is what the caller may change between
ticks (``obstacle.position = p``, ``obstacle.velocity = v``, ``obstacle.charge = c``), or a
function of time (``trajectory``) that :meth:`ObstacleSet.update` evaluates. Controllers read the
current state every tick through an :class:`ObstacleSet`, which keeps all obstacles packed in one
array so that the field and distance kernels see them at once, with no Python loop per tick.

One obstacle, one truth: an obstacle belongs to one set; its attributes are views into that set's
array, so every consumer of the set (the field, the clearance rows) reads the same state, and a
second set over the same obstacle is refused (share the first). The state is checked when it is
used (:meth:`ObstacleSet.check`), not only when it is assigned, so an edit in place
(``obstacle.position[0] = nan``) is caught at the next tick.

Velocities (m/s) feed the clearance rows of moving obstacles. An obstacle with a trajectory gets
its velocity from it in :meth:`ObstacleSet.update`; one whose velocity was assigned keeps it; for
the others the consumer estimates it from the positions it saw at its previous tick
(:class:`VelocityEstimator`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp._numba import B1, BOOL, F1, FLOAT, INT, kernel
from hrqp._validation import as_array, positive
from hrqp.errors import NonFiniteError, ParameterError, ShapeError

FloatArray = NDArray[np.float64]

__all__ = [
    "LineCharge",
    "ObstacleSet",
    "ObstacleVelocities",
    "PointCharge",
    "VelocityEstimator",
    "box",
    "polygon",
    "wall",
]

_DERIVATIVE_STEP = 1e-6
"""Time step (s) of the central difference that turns a trajectory into a velocity."""


def _vector(value: ArrayLike, name: str) -> FloatArray:
    arr = as_array(value, (-1,), name)
    if arr.shape[0] not in (2, 3):
        raise ShapeError(f"{name} must be a 2-D or 3-D point, got shape {arr.shape}")
    return arr.copy()


class _Obstacle:
    """State shared by both obstacle kinds: views into the owning set's packed array."""

    _charge: FloatArray  # (1,) views, so that the set sees assignments
    _radius: FloatArray

    def __init__(self, charge: float, radius: float, trajectory: Callable | None) -> None:
        self._charge = np.array([positive(charge, "charge", allow_zero=True)])
        self._radius = np.array([positive(radius, "radius", allow_zero=True)])
        self.trajectory = trajectory
        self._given = trajectory is not None
        self.owner: ObstacleSet | None = None

    @property
    def velocity_given(self) -> bool:
        """Whether the velocity is known (assigned, or from the trajectory), not estimated."""
        return self._given

    def _mark_velocity_given(self) -> None:
        if not self._given:
            self._given = True
            if self.owner is not None:
                self.owner.velocity_flags_changed()

    @property
    def charge(self) -> float:
        """Total charge (> 0: the same polarity as the links, so it repels them)."""
        return float(self._charge[0])

    @charge.setter
    def charge(self, value: float) -> None:
        self._charge[0] = positive(value, "charge", allow_zero=True)

    @property
    def radius(self) -> float:
        """Physical radius or half thickness (m), for clearances and hard constraints."""
        return float(self._radius[0])

    @radius.setter
    def radius(self, value: float) -> None:
        self._radius[0] = positive(value, "radius", allow_zero=True)


class PointCharge(_Obstacle):
    """A point obstacle of total charge ``charge`` (eqs. 12-15).

    Parameters
    ----------
    position
        ``(2,)`` or ``(3,)`` position (m). Assigning ``obstacle.position = p`` between ticks moves
        it; the :class:`ObstacleSet` that holds it sees the change at once.
    charge
        Total charge (> 0: same polarity as the links, so it repels them).
    radius
        Physical radius (m), used by clearance metrics and hard constraints only; the field is
        that of a point.
    trajectory
        Optional ``t -> position``; :meth:`ObstacleSet.update` moves the obstacle along it and
        sets its velocity.
    velocity
        Optional velocity (m/s). Once given (here or by assignment), it is what the clearance
        rows use; otherwise they estimate it from the positions between ticks.
    """

    def __init__(
        self,
        position: ArrayLike,
        charge: float = 1.0,
        radius: float = 0.0,
        trajectory: Callable[[float], ArrayLike] | None = None,
        velocity: ArrayLike | None = None,
    ) -> None:
        super().__init__(charge, radius, trajectory)
        self._position = _vector(position, "position")
        self._velocity = np.zeros_like(self._position)
        if velocity is not None:
            self.velocity = velocity

    @property
    def position(self) -> FloatArray:
        """Current position (m)."""
        return self._position

    @position.setter
    def position(self, value: ArrayLike) -> None:
        self._position[...] = as_array(value, self._position.shape, "position")

    @property
    def velocity(self) -> FloatArray:
        """Velocity (m/s): given, from the trajectory, or zero until given."""
        return self._velocity

    @velocity.setter
    def velocity(self, value: ArrayLike) -> None:
        self._velocity[...] = as_array(value, self._position.shape, "velocity")
        self._mark_velocity_given()

    @property
    def dim(self) -> int:
        """Spatial dimension (2 or 3)."""
        return int(self._position.shape[0])

    def __repr__(self) -> str:
        return f"PointCharge(position={self._position.tolist()}, charge={self.charge})"


class LineCharge(_Obstacle):
    """A straight obstacle segment carrying a uniform total charge ``charge``.

    Parameters
    ----------
    start, end
        End points (m); assignable between ticks like :attr:`PointCharge.position`.
    charge
        Total charge of the segment (density ``charge / length``).
    radius
        Half thickness (m) for clearance metrics and hard constraints.
    trajectory
        Optional ``t -> (start, end)``.
    velocity
        Optional ``(start velocity, end velocity)`` (m/s), or one velocity for both ends (a
        translation); see :class:`PointCharge`.
    """

    def __init__(
        self,
        start: ArrayLike,
        end: ArrayLike,
        charge: float = 1.0,
        radius: float = 0.0,
        trajectory: Callable[[float], tuple[ArrayLike, ArrayLike]] | None = None,
        velocity: ArrayLike | None = None,
    ) -> None:
        super().__init__(charge, radius, trajectory)
        self._start = _vector(start, "start")
        self._end = _vector(end, "end")
        if self._start.shape != self._end.shape:
            raise ShapeError("start and end must have the same dimension")
        if not np.linalg.norm(self._end - self._start) > 0:
            raise ParameterError("a line charge needs start != end")
        self._start_velocity = np.zeros_like(self._start)
        self._end_velocity = np.zeros_like(self._end)
        if velocity is not None:
            self.velocity = velocity

    @property
    def start(self) -> FloatArray:
        """Start point (m)."""
        return self._start

    @start.setter
    def start(self, value: ArrayLike) -> None:
        self._start[...] = as_array(value, self._start.shape, "start")

    @property
    def end(self) -> FloatArray:
        """End point (m)."""
        return self._end

    @end.setter
    def end(self, value: ArrayLike) -> None:
        self._end[...] = as_array(value, self._end.shape, "end")

    @property
    def velocity(self) -> FloatArray:
        """``(2, d)`` velocities of the start and the end (m/s)."""
        return np.stack([self._start_velocity, self._end_velocity])

    @velocity.setter
    def velocity(self, value: ArrayLike) -> None:
        d = self._start.shape[0]
        v = np.asarray(value)
        v = as_array(value, (d,) if v.ndim == 1 else (2, d), "velocity")
        self._start_velocity[...] = v if v.ndim == 1 else v[0]
        self._end_velocity[...] = v if v.ndim == 1 else v[1]
        self._mark_velocity_given()

    @property
    def dim(self) -> int:
        """Spatial dimension (2 or 3)."""
        return int(self._start.shape[0])

    @property
    def length(self) -> float:
        """Length (m)."""
        return float(np.linalg.norm(self._end - self._start))

    def __repr__(self) -> str:
        return f"LineCharge({self._start.tolist()} -> {self._end.tolist()}, charge={self.charge})"


def wall(start: ArrayLike, end: ArrayLike, density: float = 1.0, radius: float = 0.0) -> LineCharge:
    """A wall: one line charge of charge per unit length ``density`` (C/m)."""
    start, end = _vector(start, "start"), _vector(end, "end")
    length = float(np.linalg.norm(end - start))
    return LineCharge(start, end, positive(density, "density", allow_zero=True) * length, radius)


def polygon(
    vertices: ArrayLike, density: float = 1.0, *, closed: bool = True, radius: float = 0.0
) -> list[LineCharge]:
    """The edges of a polygon (or polyline if ``closed=False``) as line charges of ``density``."""
    v = as_array(vertices, (-1, -1), "vertices")
    if v.shape[0] < 2 or v.shape[1] not in (2, 3):
        raise ShapeError(f"vertices must be (k >= 2, 2 or 3), got {v.shape}")
    ends = np.roll(v, -1, axis=0) if closed else v[1:]
    starts = v if closed else v[:-1]
    return [wall(a, b, density, radius) for a, b in zip(starts, ends, strict=True)]


def box(
    center: ArrayLike, size: ArrayLike, density: float = 1.0, *, radius: float = 0.0
) -> list[LineCharge]:
    """An axis-aligned rectangle (2-D, 4 edges) or box (3-D, 12 edges) as line charges."""
    c = _vector(center, "center")
    half = 0.5 * as_array(size, (c.shape[0],), "size")
    if not (half > 0).all():
        raise ParameterError("box size must be > 0 in every direction")
    if c.shape[0] == 2:
        corners = c + half * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])
        return polygon(corners, density, radius=radius)
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=float)
    corners = c + half * signs
    edges = [
        (a, b)
        for a in range(8)
        for b in range(a + 1, 8)
        if np.count_nonzero(signs[a] != signs[b]) == 1
    ]
    return [wall(corners[a], corners[b], density, radius) for a, b in edges]


@kernel((F1, INT))
def _first_invalid(buffer: FloatArray, nonnegative_from: int) -> int:
    """Index of the first NaN/inf entry, or negative one from ``nonnegative_from``; -1 if none."""
    for i in range(buffer.shape[0]):
        x = buffer[i]
        if not math.isfinite(x) or (i >= nonnegative_from and x < 0.0):
            return i
    return -1


@kernel((F1, F1, F1, B1, FLOAT, BOOL, F1))
def _estimate(positions, velocities, previous, given, dt, first, out) -> None:
    """Velocities into ``out``: the given ones, else ``(x - x_prev) / dt`` (0 the first time).

    ``previous`` becomes ``positions``.
    """
    for i in range(positions.shape[0]):
        if given[i]:
            out[i] = velocities[i]
        elif first:
            out[i] = 0.0
        else:
            out[i] = (positions[i] - previous[i]) / dt
        previous[i] = positions[i]


class ObstacleVelocities(NamedTuple):
    """Velocities (m/s) of a set's obstacles at one tick, in the set's packed order."""

    points: FloatArray
    """``(M, d)`` point-obstacle velocities."""
    seg_starts: FloatArray
    """``(L, d)`` velocities of the segments' start points."""
    seg_ends: FloatArray
    """``(L, d)`` velocities of the segments' end points."""


def _flatten(obstacles: Iterable[object]) -> list[PointCharge | LineCharge]:
    flat: list[PointCharge | LineCharge] = []
    for item in obstacles:
        if isinstance(item, PointCharge | LineCharge):
            flat.append(item)
        elif isinstance(item, Iterable) and not isinstance(item, str | bytes):
            flat.extend(_flatten(item))  # a polygon or a box
        else:
            raise ParameterError(f"not an obstacle: {item!r}")
    return flat


class ObstacleSet:
    """All obstacles of a scene, packed in one array for the vectorised kernels.

    The obstacles' attributes become views into the packed array, so moving an obstacle
    (``obstacle.position = p``) updates what the field and constraints read, with no per-tick
    re-packing. An obstacle belongs to one set: building a second set over it raises
    :class:`~hrqp.errors.ParameterError` (pass the first set, e.g. ``potential.obstacles``).

    Attributes
    ----------
    points, point_charges, point_radii
        ``(M, d)``, ``(M,)``, ``(M,)`` of the point charges.
    seg_starts, seg_ends, seg_charges, seg_radii
        ``(L, d)``, ``(L, d)``, ``(L,)``, ``(L,)`` of the line charges.
    point_velocities, seg_start_velocities, seg_end_velocities
        ``(M, d)``, ``(L, d)``, ``(L, d)`` given velocities (m/s; zero where none was given).
    positions, velocities
        The points, segment starts and segment ends (and their velocities) as one flat
        ``((M + 2 L) d,)`` view each, in that order.
    charges
        :attr:`point_charges` then :attr:`seg_charges`, one ``(M + L,)`` view.
    position_rows
        :attr:`positions` as ``(M + 2 L, d)`` rows: point ``o`` is row ``o``, segment ``j``
        runs from row ``M + j`` to row ``M + L + j``.
    radii
        ``(M + L,)`` the point radii, then the segment radii (one view).
    """

    def __init__(self, obstacles: Iterable[PointCharge | LineCharge | Iterable] = ()) -> None:
        flat = _flatten(obstacles)
        if len({id(o) for o in flat}) != len(flat):
            raise ParameterError("the same obstacle is listed twice")
        for o in flat:
            if o.owner is not None:
                raise ParameterError(
                    f"{o!r} already belongs to an ObstacleSet: pass that set (for instance "
                    "potential.obstacles) so that every consumer reads one state"
                )
        dims = {o.dim for o in flat}
        if len(dims) > 1:
            raise ShapeError(f"obstacles of mixed dimension: {sorted(dims)}")
        self.dim: int | None = dims.pop() if dims else None
        self.obstacles = flat
        self._points = [o for o in flat if isinstance(o, PointCharge)]
        self._lines = [o for o in flat if isinstance(o, LineCharge)]
        self._pack()
        self._moving = [o for o in flat if o.trajectory is not None]
        for o in flat:
            o.owner = self

    def _pack(self) -> None:
        """Lay every obstacle's state out in one array and bind the obstacles to views of it."""
        m, n_l, d = len(self._points), len(self._lines), self.dim or 2
        ends = 2 * n_l
        sizes = [m * d, n_l * d, n_l * d, m * d, n_l * d, n_l * d, m, n_l, m, n_l]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).tolist()
        self._buffer = np.zeros(int(offsets[-1]))
        part = [self._buffer[offsets[i] : offsets[i + 1]] for i in range(len(sizes))]
        self.flags_version = 0
        self.points, self.seg_starts, self.seg_ends = (p.reshape(-1, d) for p in part[:3])
        vel = [p.reshape(-1, d) for p in part[3:6]]
        self.point_velocities, self.seg_start_velocities, self.seg_end_velocities = vel
        self.point_charges, self.seg_charges, self.point_radii, self.seg_radii = part[6:]
        self.charges = self._buffer[offsets[6] : offsets[8]]
        positions_end = (m + ends) * d
        self.positions = self._buffer[:positions_end]
        self.velocities = self._buffer[positions_end : 2 * positions_end]
        self.position_rows = self.positions.reshape(-1, d)
        self._nonnegative = self._buffer[2 * positions_end :]
        self.radii = self._buffer[self._buffer.size - m - n_l :]
        for i, o in enumerate(self._points):
            self.points[i], self.point_velocities[i] = o._position, o._velocity
            self.point_charges[i], self.point_radii[i] = o.charge, o.radius
            o._position, o._velocity = self.points[i], self.point_velocities[i]
            o._charge, o._radius = self.point_charges[i : i + 1], self.point_radii[i : i + 1]
        for i, o in enumerate(self._lines):
            self.seg_starts[i], self.seg_ends[i] = o._start, o._end
            self.seg_start_velocities[i] = o._start_velocity
            self.seg_end_velocities[i] = o._end_velocity
            self.seg_charges[i], self.seg_radii[i] = o.charge, o.radius
            o._start, o._end = self.seg_starts[i], self.seg_ends[i]
            o._start_velocity = self.seg_start_velocities[i]
            o._end_velocity = self.seg_end_velocities[i]
            o._charge, o._radius = self.seg_charges[i : i + 1], self.seg_radii[i : i + 1]
        names = (
            "points",
            "seg_starts",
            "seg_ends",
            "point_velocities",
            "seg_start_velocities",
            "seg_end_velocities",
            "point_charges",
            "seg_charges",
            "point_radii",
            "seg_radii",
        )
        views = [getattr(self, name) for name in names]
        self._layout = [
            (name, offsets[i], view)
            for i, (name, view) in enumerate(zip(names, views, strict=True))
        ]

    @classmethod
    def of(cls, obstacles: ObstacleSet | Iterable[PointCharge | LineCharge]) -> ObstacleSet:
        """The set ``obstacles`` is, or already forms, or a new one.

        A list of exactly the obstacles of an existing set (same objects, same order) gives
        that set back, so two consumers built from one list share one state.

        Raises
        ------
        ParameterError
            Some of the obstacles belong to another set.
        """
        if isinstance(obstacles, ObstacleSet):
            return obstacles
        flat = _flatten(obstacles)
        owners = {id(o.owner): o.owner for o in flat}
        owner = next(iter(owners.values())) if len(owners) == 1 else None
        if (
            owner is not None
            and len(owner.obstacles) == len(flat)
            and all(a is b for a, b in zip(owner.obstacles, flat, strict=True))
        ):
            return owner
        return cls(flat)

    def update(self, t: float, dt: float | None = None) -> None:
        """Move every obstacle that has a trajectory to where it is at time ``t`` (s).

        Its velocity becomes the trajectory's mean velocity over the next tick
        ``(x(t + dt) - x(t)) / dt`` when ``dt`` is given (so that ``x + dt v`` is where the
        obstacle will be), else the derivative at ``t`` (a central difference).
        """
        for o in self._moving:  # only the moving ones, usually a handful
            now = self._trajectory_state(o, t)
            if dt is None:
                h = _DERIVATIVE_STEP * max(1.0, abs(t))
                ahead, behind = self._trajectory_state(o, t + h), self._trajectory_state(o, t - h)
                velocity = (ahead - behind) / (2.0 * h)
            else:
                velocity = (self._trajectory_state(o, t + dt) - now) / dt
            if isinstance(o, PointCharge):
                o.position, o.velocity = now, velocity
            else:
                o.start, o.end = now
                o.velocity = velocity

    @staticmethod
    def _trajectory_state(o: PointCharge | LineCharge, t: float) -> FloatArray:
        return np.asarray(o.trajectory(t), dtype=float)

    def check(self) -> None:
        """Raise a typed error if any obstacle state is NaN, inf or negative (edited in place).

        Cheap enough for every tick: one dot product over the packed array and one minimum.

        Raises
        ------
        NonFiniteError
            A position, velocity, charge or radius holds NaN or inf.
        ParameterError
            A charge or radius is negative.
        """
        index = _first_invalid(self._buffer, self._buffer.size - self._nonnegative.size)
        if index >= 0:
            what = "is negative" if np.isfinite(self._buffer[index]) else "holds NaN or inf"
            error = ParameterError if what == "is negative" else NonFiniteError
            raise error(self._describe(index, what))

    def _describe(self, index: int, what: str) -> str:
        """Name the obstacle attribute of entry ``index`` of the packed array."""
        for name, start, view in self._layout:
            if start <= index < start + view.size:
                row = (index - start) // (view.size // view.shape[0])
                return f"obstacle state {name}[{row}] {what} (edited in place?)"
        return f"obstacle state {what}"

    def velocity_flags_changed(self) -> None:
        """Record that an obstacle's velocity became given (consumers re-read the flags)."""
        self.flags_version += 1

    def velocity_given_mask(self) -> NDArray[np.bool_]:
        """``((M + 2 L) d,)`` flags, laid out as :attr:`positions`: whose velocity is known."""
        d = self.dim or 2
        points = [o.velocity_given for o in self._points]
        lines = [o.velocity_given for o in self._lines]
        return np.repeat(np.array(points + lines + lines, dtype=bool), d)

    @property
    def n_points(self) -> int:
        """Number of point charges."""
        return len(self._points)

    @property
    def n_segments(self) -> int:
        """Number of line charges."""
        return len(self._lines)

    def __len__(self) -> int:
        return len(self.obstacles)

    def __iter__(self) -> Iterator[PointCharge | LineCharge]:
        return iter(self.obstacles)


class VelocityEstimator:
    """The velocities a consumer of an :class:`ObstacleSet` uses at each of its ticks.

    Given velocities (assigned, or from a trajectory) are used as they are; the others are the
    finite difference of the positions between this consumer's consecutive ticks, ``dt`` apart
    (zero at the first tick: an obstacle is taken as static until it is seen to move).

    Parameters
    ----------
    obstacles
        The set to watch.
    """

    def __init__(self, obstacles: ObstacleSet) -> None:
        self.obstacles = obstacles
        self._previous: FloatArray | None = None
        self._given: NDArray[np.bool_] = obstacles.velocity_given_mask()
        self._version = obstacles.flags_version
        self._out = np.empty_like(obstacles.velocities)
        n, d = obstacles.n_points, obstacles.dim or 2
        split = [n * d, (n + obstacles.n_segments) * d]
        self._rows = self._out.reshape(-1, d)
        self._views = ObstacleVelocities(*(p.reshape(-1, d) for p in np.split(self._out, split)))

    def reset(self) -> None:
        """Forget the previous positions (the next tick takes unknown velocities as zero)."""
        self._previous = None

    @property
    def velocities(self) -> ObstacleVelocities:
        """The last estimate by obstacle kind (views of the rows :meth:`estimate` returned)."""
        return self._views

    def estimate(self, dt: float) -> FloatArray:
        """Velocities for this tick as ``(M + 2 L, d)`` rows.

        Laid out as :attr:`ObstacleSet.position_rows`; one array that the next call overwrites.
        """
        obs = self.obstacles
        if self._version != obs.flags_version:
            self._given = obs.velocity_given_mask()
            self._version = obs.flags_version
        first = self._previous is None
        if first:
            self._previous = obs.positions.copy()
        _estimate(obs.positions, obs.velocities, self._previous, self._given, dt, first, self._out)
        return self._rows
