"""Solid obstacles (hrqp.solids): coal's distances against closed forms and brute-force sampling
of the exact surfaces, the broadphase against all pairs, the charge models, meshes from files."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from hrqp.distance import point_segment, segment_segment
from hrqp.errors import ModelError, ParameterError, ShapeError
from hrqp.solids import (
    Box,
    Capsule,
    Cylinder,
    LinkGeometry,
    Mesh,
    SolidBounds,
    Sphere,
    candidate_pairs,
    min_solid_distance,
    pipe,
)

LINK_RADIUS = 0.02


def _random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _box_surface(box: Box, h: float) -> np.ndarray:
    """Points on the box's faces on a grid of spacing <= h (own sampling, local frame)."""
    half, faces = 0.5 * box.size, []
    for axis in range(3):
        u, v = [c for c in range(3) if c != axis]
        gu = np.linspace(-half[u], half[u], math.ceil(box.size[u] / h) + 1)
        gv = np.linspace(-half[v], half[v], math.ceil(box.size[v] / h) + 1)
        a, b = np.meshgrid(gu, gv, indexing="ij")
        for side in (-1, 1):
            pts = np.zeros((a.size, 3))
            pts[:, axis], pts[:, u], pts[:, v] = side * half[axis], a.ravel(), b.ravel()
            faces.append(pts)
    return np.vstack(faces) @ box.rotation.T + box.translation


def _cylinder_surface(cyl: Cylinder, h: float) -> np.ndarray:
    n_phi = math.ceil(2 * math.pi * cyl.radius / h)
    phi = np.linspace(0, 2 * math.pi, n_phi, endpoint=False)
    z = np.linspace(-cyl.length / 2, cyl.length / 2, math.ceil(cyl.length / h) + 1)
    p, zz = np.meshgrid(phi, z, indexing="ij")
    side = np.stack([cyl.radius * np.cos(p).ravel(), cyl.radius * np.sin(p).ravel(), zz.ravel()], 1)
    rr = np.linspace(0, cyl.radius, math.ceil(cyl.radius / h) + 1)
    r, p = np.meshgrid(rr, phi, indexing="ij")
    disc = np.stack([(r * np.cos(p)).ravel(), (r * np.sin(p)).ravel()], 1)
    caps = [np.c_[disc, np.full(len(disc), s * cyl.length / 2)] for s in (-1, 1)]
    return np.vstack([side, *caps]) @ cyl.rotation.T + cyl.translation


def _sampled_distance(surface: np.ndarray, a: np.ndarray, b: np.ndarray, h: float) -> float:
    t = np.linspace(0.0, 1.0, math.ceil(np.linalg.norm(b - a) / h) + 1)
    d, _ = cKDTree(surface).query(a + t[:, None] * (b - a))
    return float(d.min()) - LINK_RADIUS


def _outside_link(rng, solid, reach: float) -> np.ndarray:
    """A random 0.1 m link whose centre line is outside the solid's bounding sphere."""
    while True:
        a = solid.center + rng.normal(size=3) * reach
        u = rng.normal(size=3)
        b = a + 0.1 * u / np.linalg.norm(u)
        pts = np.array([a, b])
        if point_segment(pts, 0, pts, 1, solid.center[None], 0)[0] > solid.bounding_radius + 0.03:
            return pts


@pytest.mark.parametrize("seed", range(4))
def test_box_and_cylinder_distances_match_brute_force_sampling(seed):
    rng = np.random.default_rng(seed)
    geometry, h = LinkGeometry(np.array([0.1]), LINK_RADIUS), 0.004
    shapes = [
        (Box(rng.normal(size=3), rng.uniform(0.1, 0.5, 3), _random_rotation(rng)), _box_surface),
        (Cylinder(*rng.normal(size=(2, 3)) * 0.3, rng.uniform(0.05, 0.2)), _cylinder_surface),
    ]
    for solid, sample in shapes:
        surface = sample(solid, h)
        for _ in range(5):
            pts = _outside_link(rng, solid, 0.5)
            exact = geometry.distance(pts, 0, solid)
            sampled = _sampled_distance(surface, pts[0], pts[1], h)
            # sampling only overestimates, by at most the grids' half diagonals
            assert exact.distance <= sampled + 1e-9
            assert sampled - exact.distance <= 1.5 * h
            # the witness points are that far apart, the one on the link on its centre line
            gap = np.linalg.norm(exact.on_link - exact.on_solid)
            assert gap == pytest.approx(exact.distance + LINK_RADIUS, abs=1e-8)
            t = np.dot(exact.on_link - pts[0], pts[1] - pts[0]) / 0.01
            np.testing.assert_allclose(pts[0] + t * (pts[1] - pts[0]), exact.on_link, atol=1e-8)


def test_sphere_and_capsule_distances_match_the_closed_forms(rng):
    geometry = LinkGeometry(np.array([0.1]), LINK_RADIUS)
    for _ in range(50):
        centre, radius = rng.normal(size=3), rng.uniform(0.05, 0.3)
        ball = Sphere(centre, radius)
        pts = _outside_link(rng, ball, 0.5)
        closed = point_segment(pts, 0, pts, 1, centre[None], 0)[0] - radius - LINK_RADIUS
        assert geometry.distance(pts, 0, ball).distance == pytest.approx(closed, abs=1e-9)
        ends = rng.normal(size=(2, 3)) * 0.3
        beam = Capsule(ends[0], ends[1], radius)
        pts = _outside_link(rng, beam, 0.6)
        closed = segment_segment(pts, 0, pts, 1, ends, 0, ends, 1)[0] - radius - LINK_RADIUS
        assert geometry.distance(pts, 0, beam).distance == pytest.approx(closed, abs=1e-8)


def test_a_link_inside_a_box_has_its_depth_and_the_way_out():
    box = Box([0, 0, 0], [1.0, 1.0, 1.0])
    pts = np.array([[0.3, -0.05, 0.0], [0.3, 0.05, 0.0]])
    inside = LinkGeometry(np.array([0.1]), LINK_RADIUS).distance(pts, 0, box)
    assert inside.distance == pytest.approx(-(0.2 + LINK_RADIUS), abs=1e-8)
    np.testing.assert_allclose(inside.normal, [1.0, 0.0, 0.0], atol=1e-8)


def test_the_broadphase_keeps_every_pair_within_the_cutoff(rng):
    solids = [Box(rng.normal(size=3), rng.uniform(0.1, 0.4, 3)) for _ in range(6)]
    solids += [Capsule(*rng.normal(size=(2, 3)), 0.05) for _ in range(3)]
    points = np.cumsum(rng.normal(scale=0.1, size=(60, 3)), axis=0)
    geometry, cutoff = LinkGeometry(np.linalg.norm(np.diff(points, axis=0), axis=1), 0.0), 0.3
    links, index, bound = candidate_pairs(points, SolidBounds.of(solids), cutoff)
    kept = set(zip(links.tolist(), index.tolist(), strict=True))
    all_pairs = [(k, o) for k in range(59) for o in range(len(solids))]
    exact = {p: geometry.distance(points, p[0], solids[p[1]]).distance for p in all_pairs}
    assert {p for p, d in exact.items() if d < cutoff} <= kept
    for k, o, b in zip(links, index, bound, strict=True):
        assert b <= exact[(int(k), int(o))] + 1e-9  # a lower bound
    assert min_solid_distance(points, solids, geometry) == pytest.approx(min(exact.values()))
    assert len(kept) < len(all_pairs)


def test_charges_share_the_total_and_cover_the_faces():
    box = Box([0, 0, 0], [1.0, 2.0, 0.5])
    lines = box.charges(density=2.0, spacing=0.25)
    assert sum(c.charge for c in lines) == pytest.approx(2.0 * box.area)
    top = [c for c in lines if np.allclose([c.start[2], c.end[2]], 0.25)]
    offsets = sorted({round(float(c.start[0]), 9) for c in top if c.start[1] != c.end[1]})
    assert max(np.diff(offsets)) <= 0.25 + 1e-12
    assert (offsets[0], offsets[-1]) == (-0.5, 0.5)
    ends = {tuple(np.round(np.r_[c.start, c.end], 9)) for c in lines}
    assert len(ends) == len(lines)  # no line twice
    ball = Sphere([1, 2, 3], 0.5)
    (point,) = ball.charges(1.5)
    assert point.charge == pytest.approx(1.5 * 4 * math.pi * 0.25)
    np.testing.assert_allclose(point.position, [1, 2, 3])


def test_mesh_charges_keep_the_total_and_the_centroid():
    v = np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0], [0, 1, 0]], dtype=float)
    mesh = Mesh(v, np.array([[0, 1, 2], [0, 2, 3]]))
    charges = mesh.charges(density=1.0, spacing=0.3)
    total = sum(c.charge for c in charges)
    assert total == pytest.approx(2.0)
    centroid = sum(c.charge * c.position for c in charges) / total
    np.testing.assert_allclose(centroid, mesh.vertices[mesh.faces].mean(axis=1).mean(axis=0))


def _cube_mesh(size: float):
    box = Box([0, 0, 0], [size] * 3)
    return box, box.surface()


def test_meshes_load_from_stl_and_obj_and_measure_like_the_box(tmp_path):
    box, surface = _cube_mesh(0.4)
    stl = ["solid cube"]
    for f in surface.faces:
        stl += ["facet normal 0 0 0", "outer loop"]
        stl += [f"vertex {x} {y} {z}" for x, y, z in surface.vertices[f]]
        stl += ["endloop", "endfacet"]
    (tmp_path / "cube.stl").write_text("\n".join([*stl, "endsolid cube"]) + "\n")
    obj = [f"v {x} {y} {z}" for x, y, z in surface.vertices]
    obj += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in surface.faces]
    (tmp_path / "cube.obj").write_text("\n".join(obj) + "\n")
    geometry = LinkGeometry(np.array([0.1]), LINK_RADIUS)
    pts = np.array([[0.5, 0.1, 0.05], [0.5, 0.2, 0.05]])
    expected = geometry.distance(pts, 0, box).distance
    for name in ("cube.stl", "cube.obj"):
        mesh = Mesh.load(tmp_path / name)
        assert len(mesh.faces) == 12
        assert geometry.distance(pts, 0, mesh).distance == pytest.approx(expected, abs=1e-8)
    twice = Mesh.load(tmp_path / "cube.obj", scale=2.0)
    np.testing.assert_allclose(np.abs(twice.vertices).max(), 0.4)
    with pytest.raises(ModelError, match="not found"):
        Mesh.load(tmp_path / "missing.stl")


def test_a_pipe_has_no_gap_at_its_bends_and_measures_from_inside():
    axis = np.array([[0, 0, 0], [1, 0, 0], [1.6, 0.6, 0.2], [1.6, 1.5, 0.2]], dtype=float)
    sections = pipe(axis, 0.2, sides=16)
    assert len(sections) == 3
    for i in range(2):  # consecutive sections share their ring
        np.testing.assert_allclose(sections[i].vertices[16:], sections[i + 1].vertices[:16])
    for i, section in enumerate(sections):  # every wall vertex on its section's cylinder
        a, b = axis[i], axis[i + 1]
        u = (b - a) / np.linalg.norm(b - a)
        rel = section.vertices - a
        radial = rel - np.outer(rel @ u, u)
        np.testing.assert_allclose(np.linalg.norm(radial, axis=1), 0.2, atol=1e-12)
    geometry = LinkGeometry(np.array([0.1]), LINK_RADIUS)
    on_axis = np.array([[0.4, 0, 0], [0.5, 0, 0]])
    inner = 0.2 * math.cos(math.pi / 16)  # the polygon's inradius
    assert geometry.distance(on_axis, 0, sections[0]).distance == pytest.approx(
        inner - LINK_RADIUS, abs=1e-8
    )


def test_bad_shapes_are_refused():
    with pytest.raises(ParameterError, match="radius"):
        Sphere([0, 0, 0], -1.0)
    with pytest.raises(ParameterError, match="size"):
        Box([0, 0, 0], [1, 0, 1])
    with pytest.raises(ParameterError, match="rotation"):
        Box([0, 0, 0], [1, 1, 1], np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ShapeError, match="center"):
        Sphere([0, 0], 1.0)
    with pytest.raises(ParameterError, match="differ"):
        Capsule([0, 0, 0], [0, 0, 0], 0.1)
    with pytest.raises(ShapeError, match="faces"):
        Mesh(np.zeros((3, 3)), np.array([[0, 1, 5]]))
    with pytest.raises(ShapeError, match="axis"):
        pipe([[0, 0, 0]], 0.1)
    with pytest.raises(ShapeError, match="spatial"):
        LinkGeometry(np.array([0.1]), 0.0).distance(np.zeros((2, 2)), 0, Sphere([0, 0, 0], 1))
