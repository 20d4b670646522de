"""Charged obstacles: point charges, line charges, and walls, boxes and polygons built from them.

An obstacle's position is state that the caller may change between ticks (``obstacle.position =``
or ``obstacle.start``/``obstacle.end``), or a function of time (``trajectory``) that
:meth:`ObstacleSet.update` evaluates. Controllers read the current state every tick through an
:class:`ObstacleSet`, which keeps all obstacles packed in arrays so that the field and distance
kernels see them at once, with no Python loop per tick.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp._validation import as_array, positive
from hrqp.errors import ParameterError, ShapeError

FloatArray = NDArray[np.float64]

__all__ = ["LineCharge", "ObstacleSet", "PointCharge", "box", "polygon", "wall"]


def _vector(value: ArrayLike, name: str) -> FloatArray:
    arr = as_array(value, (-1,), name)
    if arr.shape[0] not in (2, 3):
        raise ShapeError(f"{name} must be a 2-D or 3-D point, got shape {arr.shape}")
    return arr.copy()


class PointCharge:
    """A point obstacle of total charge ``charge`` (eqs. 12-15).

    Parameters
    ----------
    position
        ``(2,)`` or ``(3,)`` position (m). Assigning ``obstacle.position = p`` between ticks moves
        it; the :class:`ObstacleSet` that holds it sees the change at once (the position is a
        view into the set's packed array).
    charge
        Total charge (> 0: same polarity as the links, so it repels them).
    radius
        Physical radius (m), used by clearance metrics and hard constraints only; the field is
        that of a point.
    trajectory
        Optional ``t -> position``; :meth:`ObstacleSet.update` moves the obstacle along it.
    """

    def __init__(
        self,
        position: ArrayLike,
        charge: float = 1.0,
        radius: float = 0.0,
        trajectory: Callable[[float], ArrayLike] | None = None,
    ) -> None:
        self._position = _vector(position, "position")
        self.charge = positive(charge, "charge", allow_zero=True)
        self.radius = positive(radius, "radius", allow_zero=True)
        self.trajectory = trajectory

    @property
    def position(self) -> FloatArray:
        """Current position (m)."""
        return self._position

    @position.setter
    def position(self, value: ArrayLike) -> None:
        self._position[...] = as_array(value, self._position.shape, "position")

    @property
    def dim(self) -> int:
        """Spatial dimension (2 or 3)."""
        return int(self._position.shape[0])

    def __repr__(self) -> str:
        return f"PointCharge(position={self._position.tolist()}, charge={self.charge})"


class LineCharge:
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
    """

    def __init__(
        self,
        start: ArrayLike,
        end: ArrayLike,
        charge: float = 1.0,
        radius: float = 0.0,
        trajectory: Callable[[float], tuple[ArrayLike, ArrayLike]] | None = None,
    ) -> None:
        self._start = _vector(start, "start")
        self._end = _vector(end, "end")
        if self._start.shape != self._end.shape:
            raise ShapeError("start and end must have the same dimension")
        if not np.linalg.norm(self._end - self._start) > 0:
            raise ParameterError("a line charge needs start != end")
        self.charge = positive(charge, "charge", allow_zero=True)
        self.radius = positive(radius, "radius", allow_zero=True)
        self.trajectory = trajectory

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


class ObstacleSet:
    """All obstacles of a scene, packed in arrays for the vectorised kernels.

    The obstacles' positions become views into the packed arrays, so moving an obstacle
    (``obstacle.position = p``) updates what the field and constraints read, with no per-tick
    re-packing. An obstacle belongs to one set at a time.

    Attributes
    ----------
    points, point_charges, point_radii
        ``(M, d)``, ``(M,)``, ``(M,)`` of the point charges.
    seg_starts, seg_ends, seg_charges, seg_radii
        ``(L, d)``, ``(L, d)``, ``(L,)``, ``(L,)`` of the line charges.
    """

    def __init__(self, obstacles: Iterable[PointCharge | LineCharge | Iterable] = ()) -> None:
        flat: list[PointCharge | LineCharge] = []
        for item in obstacles:
            if isinstance(item, PointCharge | LineCharge):
                flat.append(item)
            elif isinstance(item, Iterable):
                flat.extend(item)  # a polygon or a box
            else:
                raise ParameterError(f"not an obstacle: {item!r}")
        if not all(isinstance(o, PointCharge | LineCharge) for o in flat):
            raise ParameterError("obstacles must be PointCharge or LineCharge objects")
        dims = {o.dim for o in flat}
        if len(dims) > 1:
            raise ShapeError(f"obstacles of mixed dimension: {sorted(dims)}")
        self.dim: int | None = dims.pop() if dims else None
        d = self.dim or 2
        self.obstacles = flat
        self._points = [o for o in flat if isinstance(o, PointCharge)]
        self._lines = [o for o in flat if isinstance(o, LineCharge)]
        self.points = np.array([o.position for o in self._points], dtype=float).reshape(-1, d)
        self.seg_starts = np.array([o.start for o in self._lines], dtype=float).reshape(-1, d)
        self.seg_ends = np.array([o.end for o in self._lines], dtype=float).reshape(-1, d)
        for i, o in enumerate(self._points):
            o._position = self.points[i]
        for i, o in enumerate(self._lines):
            o._start, o._end = self.seg_starts[i], self.seg_ends[i]
        self.point_charges = np.array([o.charge for o in self._points], dtype=float)
        self.point_radii = np.array([o.radius for o in self._points], dtype=float)
        self.seg_charges = np.array([o.charge for o in self._lines], dtype=float)
        self.seg_radii = np.array([o.radius for o in self._lines], dtype=float)
        self._moving = [o for o in flat if o.trajectory is not None]

    @classmethod
    def of(cls, obstacles: ObstacleSet | Iterable[PointCharge | LineCharge]) -> ObstacleSet:
        """An ObstacleSet from a set (returned as is) or an iterable of obstacles."""
        return obstacles if isinstance(obstacles, ObstacleSet) else cls(obstacles)

    def update(self, t: float) -> None:
        """Move every obstacle that has a trajectory to where it is at time ``t`` (s)."""
        for o in self._moving:  # only the moving ones, usually a handful
            if isinstance(o, PointCharge):
                o.position = o.trajectory(t)
            else:
                o.start, o.end = o.trajectory(t)

    @property
    def n_points(self) -> int:
        """Number of point charges."""
        return len(self._points)

    @property
    def n_segments(self) -> int:
        """Number of line charges."""
        return len(self._lines)

    @property
    def has_moving(self) -> bool:
        """Whether any obstacle has a trajectory."""
        return bool(self._moving)

    def __len__(self) -> int:
        return len(self.obstacles)

    def __iter__(self) -> Iterator[PointCharge | LineCharge]:
        return iter(self.obstacles)
