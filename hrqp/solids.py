"""Obstacles with real geometry: spheres, boxes, capsules, cylinders, pipes and triangle meshes.

A :class:`Solid` is one rigid shape in the world (3-D). It keeps three views of itself, each for
the consumer that needs it:

geometry
    A coal shape and its placement (:attr:`Solid.shape`, :attr:`Solid.transform`): the exact
    surface, from which the clearance rows take distances and witness points
    (:class:`LinkGeometry`, :class:`hrqp.qp.SolidClearanceLimit`). Never the charges.
charges
    :meth:`Solid.charges`: the point and line charges by which the solid joins the electric
    field of eqs. 13-16 (:class:`hrqp.electric.ElectricPotential`). The model per shape, with
    the solid's total charge ``Q = density * area`` (C, ``density`` in C/m^2) shared out:

    - sphere: one point charge at the centre; outside a uniformly charged sphere this *is* its
      field (Newton's shell theorem), so the model is exact;
    - capsule and cylinder: one line charge on the axis; every point of the side wall is
      equidistant from it, so the wall is near an equipotential (the caps of a cylinder are
      where the model is rougher);
    - box: its 12 edges as line charges, and lines across each face no farther apart than
      ``spacing``, so that a link facing the middle of a wide face still feels it;
    - mesh: the triangles' area-weighted centroids merged on a grid of cells ``spacing`` wide
      (one point charge per occupied cell at the cell's area-weighted centroid), unless it
      carries its own charge lines (the pipe's wall generators, see :func:`pipe`).
surface
    :meth:`Solid.surface`: a triangle mesh to draw.

A start inside a convex solid (sphere, box, capsule, cylinder) is a documented recovery, not an
error: coal gives the penetration depth as a negative distance and its normal, and the rows push
the link out at the damper's recovery rate (docs/qp.md). An open mesh (a pipe's wall) has no
inside: its distance is to the nearest triangle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import coal
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp._numba import F1, F2, F3, FLOAT, INT, kernel
from hrqp._validation import as_array, integer, positive
from hrqp.distance import point_segment
from hrqp.errors import ModelError, ParameterError, ShapeError
from hrqp.obstacles import LineCharge, PointCharge

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = [
    "Box",
    "Capsule",
    "Cylinder",
    "LinkGeometry",
    "Mesh",
    "Solid",
    "SolidBounds",
    "SolidDistance",
    "Sphere",
    "SurfaceMesh",
    "candidate_pairs",
    "min_solid_distance",
    "pipe",
]

GJK_TOLERANCE = 1e-10
"""coal's GJK/EPA tolerance (m): distances and witness points to well below the 1e-6 m of the
clearance guarantee."""

DEFAULT_SPACING = 0.25
"""Largest gap (m) between a box face's charge lines, and the cell of a mesh's charge grid."""


class SurfaceMesh(NamedTuple):
    """A triangle mesh of a surface, to draw."""

    vertices: FloatArray
    """``(V, 3)`` vertex positions (m, world)."""
    faces: IntArray
    """``(F, 3)`` vertex indices of each triangle."""


class SolidDistance(NamedTuple):
    """The distance between a link and a solid, with the witness points."""

    distance: float
    """Surface to surface (m), the link's radius subtracted; negative inside a convex solid
    (the penetration depth)."""
    on_link: FloatArray
    """``(3,)`` the closest point on the link's centre line (m)."""
    on_solid: FloatArray
    """``(3,)`` the closest point on the solid's surface (m)."""
    normal: FloatArray
    """``(3,)`` unit direction from the solid to the link: the gradient of ``distance`` with
    respect to a motion of ``on_link``."""


def _point(value: ArrayLike, name: str) -> FloatArray:
    return as_array(value, (3,), name).copy()


def axis_rotation(axis: FloatArray) -> FloatArray:
    """A rotation whose third column is the unit vector ``axis`` (any roll about it)."""
    z = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _rotation(value: ArrayLike | None) -> FloatArray:
    if value is None:
        return np.eye(3)
    rot = as_array(value, (3, 3), "rotation")
    if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-9) or np.linalg.det(rot) < 0:
        raise ParameterError("rotation must be a proper rotation matrix (R^T R = I, det R = 1)")
    return rot.copy()


def _lines_sharing(lines: Sequence[tuple[FloatArray, FloatArray]], total: float, radius: float):
    """Line charges that share ``total`` in proportion to their lengths."""
    lengths = np.array([np.linalg.norm(b - a) for a, b in lines])
    return [
        LineCharge(a, b, total * length / lengths.sum(), radius)
        for (a, b), length in zip(lines, lengths, strict=True)
    ]


class Solid:
    """A rigid obstacle of real geometry (3-D); see the module's notes for its three views.

    Attributes
    ----------
    shape
        The coal collision geometry, in the solid's own frame.
    rotation, translation
        The solid's placement: world point = ``rotation @ local + translation``.
    transform
        The same placement as a ``coal.Transform3s``.
    center, bounding_radius
        A sphere that holds the solid (m): the clearance rows' broadphase.
    half_extents
        ``(3,)`` half sizes (m) of a box about :attr:`center`, along the columns of
        :attr:`rotation`, that holds the solid: the broadphase's sharper bound.
    convex
        Whether the solid is a convex volume (a start inside it has a depth; see the module).
    area
        Surface area (m^2), which ``density`` of :meth:`charges` multiplies.
    """

    shape: coal.CollisionGeometry
    rotation: FloatArray
    translation: FloatArray
    center: FloatArray
    bounding_radius: float
    half_extents: FloatArray
    convex: bool = True
    area: float

    def _place(self, rotation: FloatArray, translation: FloatArray) -> None:
        self.rotation, self.translation = rotation, translation
        self.transform = coal.Transform3s(rotation, translation)

    def charges(self, density: float = 1.0) -> list[PointCharge | LineCharge]:
        """The point and line charges that stand for the solid in the field.

        Their total is ``density`` (C/m^2) times :attr:`area`; the model per shape is the
        module's.
        """
        raise NotImplementedError

    def surface(self) -> SurfaceMesh:
        """A triangle mesh of the surface (world frame), to draw."""
        raise NotImplementedError

    def _world(self, local: FloatArray) -> FloatArray:
        return local @ self.rotation.T + self.translation

    def __repr__(self) -> str:
        return f"{type(self).__name__}(center={self.center.round(4).tolist()})"


class Sphere(Solid):
    """A ball of ``radius`` (m) about ``center``."""

    def __init__(self, center: ArrayLike, radius: float) -> None:
        self.radius = positive(radius, "radius")
        self.center = _point(center, "center")
        self.shape = coal.Sphere(self.radius)
        self._place(np.eye(3), self.center)
        self.bounding_radius = self.radius
        self.half_extents = np.full(3, self.radius)
        self.area = 4.0 * math.pi * self.radius**2

    def charges(self, density: float = 1.0) -> list[PointCharge | LineCharge]:
        """One point charge at the centre (exact outside the ball)."""
        q = positive(density, "density", allow_zero=True) * self.area
        return [PointCharge(self.center, q, self.radius)]

    def surface(self) -> SurfaceMesh:
        """A UV sphere."""
        return _uv_sphere(self.center, self.radius)


class Box(Solid):
    """A box of edge lengths ``size`` (m) about ``center``, turned by ``rotation``."""

    def __init__(
        self, center: ArrayLike, size: ArrayLike, rotation: ArrayLike | None = None
    ) -> None:
        self.size = as_array(size, (3,), "size").copy()
        if not (self.size > 0).all():
            raise ParameterError(f"size must be > 0 in every direction, got {self.size}")
        self.center = _point(center, "center")
        self.shape = coal.Box(*self.size)
        self._place(_rotation(rotation), self.center)
        self.bounding_radius = 0.5 * float(np.linalg.norm(self.size))
        self.half_extents = 0.5 * self.size
        a, b, c = self.size
        self.area = 2.0 * (a * b + b * c + a * c)

    def corners(self) -> FloatArray:
        """``(8, 3)`` corners (world); corner ``i`` has signs from the bits of ``i``."""
        signs = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)]) * 2.0 - 1.0
        return self._world(0.5 * signs * self.size)

    def charges(
        self, density: float = 1.0, spacing: float = DEFAULT_SPACING
    ) -> list[PointCharge | LineCharge]:
        """The edges and lines across each face, at most ``spacing`` (m) apart."""
        q = positive(density, "density", allow_zero=True) * self.area
        spacing = positive(spacing, "spacing")
        half = 0.5 * self.size
        lines: dict[tuple, tuple[FloatArray, FloatArray]] = {}
        for normal in range(3):
            along, across = sorted({0, 1, 2} - {normal}, key=lambda c: -self.size[c])
            count = max(1, math.ceil(self.size[across] / spacing))
            for side in (-1.0, 1.0):
                for k in range(count + 1):  # k = 0 and count are the face's edges
                    a = np.zeros(3)
                    a[normal] = side * half[normal]
                    a[across] = -half[across] + k * self.size[across] / count
                    a[along], b = -half[along], a.copy()
                    b[along] = half[along]
                    lines[tuple(np.round(np.concatenate([a, b]), 12))] = (a, b)
        corners = (
            0.5
            * self.size
            * (np.array([[(i >> s) & 1 for s in (2, 1, 0)] for i in range(8)]) * 2.0 - 1.0)
        )
        for i in range(8):
            for bit in (1, 2, 4):  # the 12 edges: corners one bit apart
                if not i & bit:
                    a, b = corners[i], corners[i | bit]
                    lines[tuple(np.round(np.concatenate([a, b]), 12))] = (a, b)
        world = [(self._world(a), self._world(b)) for a, b in lines.values()]
        return _lines_sharing(world, q, 0.0)

    def surface(self) -> SurfaceMesh:
        """Two triangles per face."""
        faces = [
            (0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
            (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3),
        ]  # fmt: skip
        return SurfaceMesh(self.corners(), np.array(faces, dtype=np.int64))


class _Axial(Solid):
    """A solid about the segment ``start`` -> ``end`` (capsule, cylinder)."""

    def __init__(self, start: ArrayLike, end: ArrayLike, radius: float) -> None:
        self.start, self.end = _point(start, "start"), _point(end, "end")
        self.radius = positive(radius, "radius")
        self.length = float(np.linalg.norm(self.end - self.start))
        if self.length <= 0.0:
            raise ParameterError("start and end must differ")
        self.center = 0.5 * (self.start + self.end)
        self._place(axis_rotation(self.end - self.start), self.center)

    def charges(self, density: float = 1.0) -> list[PointCharge | LineCharge]:
        q = positive(density, "density", allow_zero=True) * self.area
        return [LineCharge(self.start, self.end, q, self.radius)]


class Capsule(_Axial):
    """All points within ``radius`` (m) of the segment ``start`` -> ``end`` (a beam, a pole)."""

    def __init__(self, start: ArrayLike, end: ArrayLike, radius: float) -> None:
        super().__init__(start, end, radius)
        self.shape = coal.Capsule(self.radius, self.length)
        self.bounding_radius = 0.5 * self.length + self.radius
        self.half_extents = np.array([self.radius, self.radius, self.bounding_radius])
        self.area = 2.0 * math.pi * self.radius * self.length + 4.0 * math.pi * self.radius**2

    def surface(self) -> SurfaceMesh:
        """A cylinder with hemispherical ends."""
        return _tube(self, caps="round")


class Cylinder(_Axial):
    """A closed cylinder of ``radius`` (m) with flat ends at ``start`` and ``end``."""

    def __init__(self, start: ArrayLike, end: ArrayLike, radius: float) -> None:
        super().__init__(start, end, radius)
        self.shape = coal.Cylinder(self.radius, self.length)
        self.bounding_radius = math.hypot(0.5 * self.length, self.radius)
        self.half_extents = np.array([self.radius, self.radius, 0.5 * self.length])
        self.area = 2.0 * math.pi * self.radius * (self.length + self.radius)

    def surface(self) -> SurfaceMesh:
        """A cylinder with flat ends."""
        return _tube(self, caps="flat")


class Mesh(Solid):
    """A triangle mesh (an open surface or a closed one, convex or not), e.g. from STL/OBJ.

    Parameters
    ----------
    vertices, faces
        ``(V, 3)`` points (m, world) and ``(F, 3)`` vertex indices.
    charge_lines
        ``(K, 2, 3)`` line charges that stand for the mesh in the field, instead of the
        default grid of centroid charges (see the module).
    """

    convex = False

    def __init__(
        self, vertices: ArrayLike, faces: ArrayLike, *, charge_lines: ArrayLike | None = None
    ) -> None:
        v = as_array(vertices, (-1, 3), "vertices").copy()
        f = np.asarray(faces)
        if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0 or f.dtype.kind not in "iu":
            raise ShapeError(f"faces must be a non-empty (F, 3) integer array, got {f.shape}")
        if f.min() < 0 or f.max() >= len(v):
            raise ShapeError(f"faces index vertices 0..{len(v) - 1}, got {f.min()}..{f.max()}")
        self.vertices, self.faces = v, f.astype(np.int64)
        tri = v[self.faces]
        self._areas = 0.5 * np.linalg.norm(
            np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1
        )
        self.area = float(self._areas.sum())
        if self.area <= 0.0:
            raise ShapeError("the mesh has no area (every triangle degenerate)")
        self.shape = coal.BVHModelOBBRSS()
        self.shape.beginModel(len(self.faces), len(v))
        self.shape.addVertices(v)
        self.shape.addTriangles(self.faces)
        self.shape.endModel()
        self._place(np.eye(3), np.zeros(3))
        low, high = v.min(axis=0), v.max(axis=0)
        self.center = 0.5 * (low + high)
        self.bounding_radius = float(np.linalg.norm(v - self.center, axis=1).max())
        self.half_extents = 0.5 * (high - low)
        self.charge_lines = (
            None if charge_lines is None else as_array(charge_lines, (-1, 2, 3), "charge_lines")
        )

    @classmethod
    def load(cls, path: str | Path, scale: float | ArrayLike = 1.0) -> Mesh:
        """A mesh from an STL, OBJ (or any format coal's loader reads), scaled by ``scale``."""
        path = Path(path)
        if not path.is_file():
            raise ModelError(f"mesh file not found: {path}")
        factor = np.broadcast_to(np.asarray(scale, dtype=float), (3,))
        if not (np.isfinite(factor).all() and (factor > 0).all()):
            raise ParameterError(f"scale must be finite and > 0, got {scale!r}")
        try:
            model = coal.MeshLoader().load(str(path), factor)
        except Exception as exc:  # coal raises its own exception types from C++
            raise ModelError(f"cannot read mesh {str(path)!r}: {exc}") from exc
        faces = [model.tri_indices(i) for i in range(model.num_tris)]
        faces = np.array([[t[0], t[1], t[2]] for t in faces], dtype=np.int64)
        return cls(np.array(model.vertices()), faces)

    def charges(
        self, density: float = 1.0, spacing: float = DEFAULT_SPACING
    ) -> list[PointCharge | LineCharge]:
        """The charge lines, or the centroid charges merged on cells ``spacing`` (m) wide."""
        q = positive(density, "density", allow_zero=True) * self.area
        if self.charge_lines is not None:
            return _lines_sharing([(a, b) for a, b in self.charge_lines], q, 0.0)
        centroids = self.vertices[self.faces].mean(axis=1)
        cells = np.floor(centroids / positive(spacing, "spacing")).astype(np.int64)
        _, group = np.unique(cells, axis=0, return_inverse=True)
        group = group.reshape(-1)
        weight = np.bincount(group, self._areas)
        where = np.stack([np.bincount(group, self._areas * centroids[:, c]) for c in range(3)], 1)
        where /= weight[:, None]
        return [PointCharge(p, q * w / self.area) for p, w in zip(where, weight, strict=True)]

    def surface(self) -> SurfaceMesh:
        """The mesh itself."""
        return SurfaceMesh(self.vertices, self.faces)


def pipe(axis: ArrayLike, radius: float, *, sides: int = 16, charge_lines: int = 6) -> list[Mesh]:
    """An open pipe of ``radius`` (m) about the polyline ``axis``: one wall mesh per section.

    The rings at the axis' inner points lie in the bisecting planes of the sections they join
    (mitre joints), so consecutive sections share a ring and the wall has no gap. Each section
    carries ``charge_lines`` generator lines of its wall as its charges: inside a pipe they
    push a link away from the wall and leave the axis nearly free (a uniform charged tube would
    have no field inside at all).
    """
    pts = as_array(axis, (-1, 3), "axis")
    if len(pts) < 2 or (np.linalg.norm(np.diff(pts, axis=0), axis=1) <= 0).any():
        raise ShapeError("axis needs at least two distinct consecutive points")
    radius = positive(radius, "radius")
    sides = integer(sides, "sides", 3)
    rings = _mitre_rings(pts, radius, sides)
    step = max(1, sides // max(1, charge_lines))
    sections = []
    for i in range(len(pts) - 1):
        a, b = rings[i], rings[i + 1]
        j = np.arange(sides)
        k = (j + 1) % sides
        faces = np.concatenate(
            [np.stack([j, k, sides + k], 1), np.stack([j, sides + k, sides + j], 1)]
        )
        lines = np.stack([a[::step], b[::step]], axis=1)
        sections.append(Mesh(np.vstack([a, b]), faces, charge_lines=lines))
    return sections


def _mitre_rings(pts: FloatArray, radius: float, sides: int) -> list[FloatArray]:
    """The wall's vertex ring at each axis point, on the plane that bisects the joint.

    Section ``s``'s circle (its frame carried along the axis by the smallest rotations, so the
    wall does not twist) is slid along the section's tangent onto the bisecting plane; the
    circles of the two sections meeting there land on the same ring (mirror images).
    """
    tangents = np.diff(pts, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    frames = [axis_rotation(tangents[0])]
    for s in range(1, len(tangents)):
        frames.append(_transport(frames[-1], tangents[s - 1], tangents[s]))
    angles = 2.0 * math.pi * np.arange(sides) / sides
    circle = np.stack([np.cos(angles), np.sin(angles)], 1)
    rings = []
    for i, p in enumerate(pts):
        s = max(i - 1, 0)
        t_in, t_out = tangents[s], tangents[min(i, len(tangents) - 1)]
        bisector = (t_in + t_out) / np.linalg.norm(t_in + t_out)
        ring = p + radius * circle @ frames[s][:, :2].T
        shift = -((ring - p) @ bisector) / (t_in @ bisector)
        rings.append(ring + shift[:, None] * t_in)
    return rings


def _transport(frame: FloatArray, t_from: FloatArray, t_to: FloatArray) -> FloatArray:
    """``frame`` turned by the smallest rotation that takes ``t_from`` onto ``t_to``."""
    v = np.cross(t_from, t_to)
    c = float(t_from @ t_to)
    if np.linalg.norm(v) < 1e-15:
        return frame
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return (np.eye(3) + vx + vx @ vx / (1.0 + c)) @ frame


def _uv_sphere(center: FloatArray, radius: float, rings: int = 12, sectors: int = 24):
    theta = np.linspace(0, math.pi, rings + 1)
    phi = np.linspace(0, 2 * math.pi, sectors, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    v = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    return SurfaceMesh(center + radius * v, _grid_faces(rings + 1, sectors))


def _grid_faces(rows: int, cols: int) -> IntArray:
    """Triangles of a grid of ``rows`` x ``cols`` vertices, closed around the columns."""
    i, j = np.meshgrid(np.arange(rows - 1), np.arange(cols), indexing="ij")
    a = (i * cols + j).ravel()
    b = (i * cols + (j + 1) % cols).ravel()
    c, d = a + cols, b + cols
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int64)


def _tube(solid: _Axial, caps: str, sectors: int = 24, cap_rings: int = 6) -> SurfaceMesh:
    """A capsule's or cylinder's surface: rings along the axis, round or flat ends."""
    if caps == "round":
        polar = np.linspace(0.0, 0.5 * math.pi, cap_rings + 1)
        z_low = -0.5 * solid.length - solid.radius * np.cos(polar)
        r_low = solid.radius * np.sin(polar)
        z = np.concatenate([z_low, -z_low[::-1]])
        r = np.concatenate([r_low, r_low[::-1]])
    else:
        half = 0.5 * solid.length
        z = np.array([-half, -half, half, half])
        r = np.array([0.0, solid.radius, solid.radius, 0.0])
    phi = np.linspace(0, 2 * math.pi, sectors, endpoint=False)
    local = np.stack(
        [np.outer(r, np.cos(phi)), np.outer(r, np.sin(phi)), np.repeat(z[:, None], sectors, 1)],
        -1,
    ).reshape(-1, 3)
    return SurfaceMesh(solid._world(local), _grid_faces(len(z), sectors))


@kernel((F2, INT, F2))
def _link_frame(points: FloatArray, k: int, out: FloatArray) -> None:
    """Link ``k``'s capsule placement.

    ``out[:3]``: a rotation whose third column is the link's direction; ``out[3]``: its
    midpoint.
    """
    z0 = points[k + 1, 0] - points[k, 0]
    z1 = points[k + 1, 1] - points[k, 1]
    z2 = points[k + 1, 2] - points[k, 2]
    size = math.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
    z0, z1, z2 = z0 / size, z1 / size, z2 / size
    h0, h1 = (1.0, 0.0) if abs(z0) < 0.9 else (0.0, 1.0)
    x0, x1, x2 = h1 * z2, -h0 * z2, h0 * z1 - h1 * z0  # helper x z
    size = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    x0, x1, x2 = x0 / size, x1 / size, x2 / size
    y0, y1, y2 = z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0
    out[0, 0], out[1, 0], out[2, 0] = x0, x1, x2
    out[0, 1], out[1, 1], out[2, 1] = y0, y1, y2
    out[0, 2], out[1, 2], out[2, 2] = z0, z1, z2
    for c in range(3):
        out[3, c] = 0.5 * (points[k, c] + points[k + 1, c])


@numba.njit(cache=True, inline="always")
def _slab_gap(points, k, center, axes, half) -> float:
    """A lower bound of link ``k``'s signed distance to a box: its widest gap along a box axis.

    Negative inside the box (no deeper than the true depth), so it bounds a penetration too.
    """
    gap = -math.inf
    for c in range(3):
        a = b = 0.0
        for r in range(3):
            a += (points[k, r] - center[r]) * axes[r, c]
            b += (points[k + 1, r] - center[r]) * axes[r, c]
        gap = max(gap, min(a, b) - half[c], -half[c] - max(a, b))
    return gap


@kernel((F2, F2, F1, F3, F2, FLOAT))
def _bounds(points, centers, radii, axes, halves, cutoff):
    """Pairs (link, solid) whose lower bound of distance is below ``cutoff``, and the bound.

    The bound is the larger of the centre line's distance to the solid's bounding sphere and
    its widest gap along an axis of the solid's bounding box (each alone a lower bound).
    """
    n, m = points.shape[0] - 1, centers.shape[0]
    links = np.empty(n * m, np.int64)
    solids = np.empty(n * m, np.int64)
    bound = np.empty(n * m)
    count = 0
    for k in range(n):
        for o in range(m):
            d = point_segment(points, k, points, k + 1, centers, o)[0] - radii[o]
            if d < cutoff:
                d = max(d, _slab_gap(points, k, centers[o], axes[o], halves[o]))
            if d < cutoff:
                links[count], solids[count], bound[count] = k, o, d
                count += 1
    return links[:count], solids[:count], bound[:count]


class SolidBounds(NamedTuple):
    """The solids' bounding spheres and boxes, packed for the broadphase."""

    centers: FloatArray
    radii: FloatArray
    axes: FloatArray
    halves: FloatArray

    @classmethod
    def of(cls, solids: Sequence[Solid]) -> SolidBounds:
        """The bounds of ``solids`` (built once; solids are static)."""
        return cls(
            np.array([s.center for s in solids], dtype=float).reshape(-1, 3),
            np.array([s.bounding_radius for s in solids], dtype=float),
            np.array([s.rotation for s in solids], dtype=float).reshape(-1, 3, 3),
            np.array([s.half_extents for s in solids], dtype=float).reshape(-1, 3),
        )


def candidate_pairs(
    points: FloatArray, bounds: SolidBounds, cutoff: float
) -> tuple[IntArray, IntArray, FloatArray]:
    """The (link, solid) pairs that may be closer than ``cutoff`` (m, centre line to surface).

    A broadphase by bounding spheres and boxes: a pair is kept unless a bound shows the link's
    centre line ``cutoff`` or more from the solid. Returns the links, the solids' indices and
    each pair's lower bound of the distance. O(n m) compiled tests.
    """
    return _bounds(np.ascontiguousarray(points, dtype=float), *bounds, cutoff)


class LinkGeometry:
    """The arm's links as coal capsules of ``radius`` (m), placed from the chain points.

    :meth:`distance` places one link on its segment and measures it against one solid with
    coal (GJK, EPA inside a convex solid). The shapes and transforms are built once; a call
    only updates them.
    """

    def __init__(self, link_lengths: FloatArray, radius: float) -> None:
        self.radius = positive(radius, "link_radius", allow_zero=True)
        self.shapes = [coal.Capsule(self.radius, float(length)) for length in link_lengths]
        self._transform = coal.Transform3s()
        self._frame = np.zeros((4, 3))
        self._request = coal.DistanceRequest()
        self._request.gjk_tolerance = GJK_TOLERANCE
        self._request.epa_tolerance = GJK_TOLERANCE
        self._result = coal.DistanceResult()

    def distance(self, points: FloatArray, k: int, solid: Solid) -> SolidDistance:
        """Link ``k`` (the segment ``points[k]`` -> ``points[k + 1]``) against ``solid``."""
        if points.shape[1] != 3:
            raise ShapeError("solid obstacles need a spatial arm (3-D chain points)")
        _link_frame(points, k, self._frame)
        self._transform.setRotation(self._frame[:3])
        self._transform.setTranslation(self._frame[3])
        result = self._result
        result.clear()
        coal.distance(
            solid.shape, solid.transform, self.shapes[k], self._transform, self._request, result
        )
        normal = np.array(result.normal, dtype=float)
        size = float(np.linalg.norm(normal))
        on_solid = np.array(result.getNearestPoint1(), dtype=float)
        on_link_surface = np.array(result.getNearestPoint2(), dtype=float)
        if size > 0.0:
            normal /= size
        else:  # touching with no direction: away from the solid's centre
            normal = on_link_surface - solid.center
            normal /= max(float(np.linalg.norm(normal)), 1e-300)
        return SolidDistance(
            float(result.min_distance), on_link_surface + self.radius * normal, on_solid, normal
        )


def min_solid_distance(
    points: FloatArray,
    solids: Sequence[Solid],
    geometry: LinkGeometry,
    bounds: SolidBounds | None = None,
) -> float:
    """The smallest link-to-solid distance (m, surfaces), exact (``inf`` without solids).

    Pairs are measured in order of their broadphase lower bound, until the bound passes the
    smallest distance found. ``bounds``: the solids' :class:`SolidBounds`, if kept.
    """
    if not solids:
        return math.inf
    bounds = SolidBounds.of(solids) if bounds is None else bounds
    links, index, bound = candidate_pairs(points, bounds, math.inf)
    best = math.inf
    for p in np.argsort(bound):
        if bound[p] - geometry.radius >= best:
            break
        best = min(best, geometry.distance(points, int(links[p]), solids[index[p]]).distance)
    return best
