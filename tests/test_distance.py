"""The compiled closest-point kernels of :mod:`hrqp.distance` against independent oracles."""

from __future__ import annotations

import numpy as np
import pytest

import hrqp.coulomb as cm
from hrqp.distance import (
    block_balls,
    min_link_distance,
    min_surface_distance,
    obstacle_balls,
    pair_distances,
    segment_balls,
)


def _sampled(a, b, c, d, samples=401):
    """Brute-force distance of segments ``a-b`` and ``c-d`` on a grid of both parameters."""
    s = np.linspace(0.0, 1.0, samples)
    x = a + s[:, None] * (b - a)
    y = c + s[:, None] * (d - c)
    return np.sqrt(((x[:, None, :] - y[None, :, :]) ** 2).sum(-1)).min()


def _scene(rng, dim, n=9, points=4, segments=3):
    chain = np.cumsum(rng.normal(scale=0.4, size=(n + 1, dim)), axis=0)
    chain[4] = chain[3]  # a zero-length link (coincident joint origins): a point
    pts = rng.uniform(-1.5, 1.5, size=(points, dim))
    starts = rng.uniform(-1.5, 1.5, size=(segments, dim))
    ends = starts + rng.normal(scale=0.5, size=(segments, dim))
    ends[0] = starts[0]  # a degenerate segment obstacle
    ends[1] = starts[1] + 0.3 * (chain[6] - chain[5])  # parallel to a link
    return chain, pts, starts, ends


@pytest.mark.parametrize("dim", [2, 3])
def test_pair_distances_match_sampling_and_the_vectorised_distances(dim, rng):
    chain, pts, starts, ends = _scene(rng, dim)
    n, m, segs = len(chain) - 1, len(pts), len(starts)
    link, obstacle = (g.ravel() for g in np.meshgrid(np.arange(n), np.arange(m + segs)))
    out = np.empty(link.size)
    pair_distances(chain[:-1], chain[1:], pts, starts, ends, link, obstacle, out)
    ps = cm.point_segment_distances(chain[:-1], chain[1:], pts).distance
    ss = cm.segment_segment_distances(chain[:-1], chain[1:], starts, ends).distance
    vectorised = np.concatenate([ps, ss], axis=1)[link, obstacle]
    np.testing.assert_allclose(out, vectorised, rtol=1e-12, atol=1e-12)
    for p in range(0, link.size, 5):
        k, o = link[p], obstacle[p]
        c, d = (pts[o], pts[o]) if o < m else (starts[o - m], ends[o - m])
        sampled = _sampled(chain[k], chain[k + 1], c, d)
        assert out[p] <= sampled + 1e-12  # the exact minimum is never above a sample ...
        assert out[p] == pytest.approx(sampled, abs=5e-3)  # ... and close to the grid's


@pytest.mark.parametrize("dim", [2, 3])
def test_min_link_distance_is_the_smallest_pair_distance_of_the_chosen_links(dim, rng):
    for _ in range(5):
        chain, pts, starts, ends = _scene(rng, dim)
        rows = np.concatenate([pts, starts, ends])
        n_obs = len(pts) + len(starts)
        ps = cm.point_segment_distances(chain[:-1], chain[1:], pts).distance
        ss = cm.segment_segment_distances(chain[:-1], chain[1:], starts, ends).distance
        every = np.concatenate([ps, ss], axis=1)
        links = np.array([0, 2, 3, 5, 8])
        got = min_link_distance(chain, links, rows, n_obs)
        assert got == pytest.approx(every[links].min(), rel=1e-12)
        assert min_link_distance(chain, links, pts.copy(), len(pts)) == pytest.approx(
            ps[links].min(), rel=1e-12
        )  # point obstacles only
    assert min_link_distance(chain, np.array([], dtype=np.int64), rows, n_obs) == np.inf
    assert min_link_distance(chain, links, np.empty((0, dim)), 0) == np.inf


@pytest.mark.parametrize("dim", [2, 3])
def test_the_pruned_minimum_is_the_brute_force_minimum_exactly(dim, rng):
    """Long chains among many obstacles, thick ones too (negative clearances): the minimum
    that skips pairs whose bounding balls are too far apart equals the one over every pair,
    bit for bit."""
    for n, radius in ((60, 0.0), (200, 0.0), (60, 0.8), (1000, 0.0), (1000, 0.8)):
        chain = np.cumsum(rng.normal(scale=0.1, size=(n + 1, dim)), axis=0)
        chain[7] = chain[6]  # a zero-length link
        pts = chain[rng.integers(0, n, 12)] + rng.normal(scale=0.5, size=(12, dim))
        starts = chain[rng.integers(0, n, 8)] + rng.normal(scale=0.5, size=(8, dim))
        ends = starts + rng.normal(scale=0.3, size=(8, dim))
        rows, n_obs = np.concatenate([pts, starts, ends]), 20
        radii = rng.uniform(0.0, radius, n_obs) if radius else np.zeros(n_obs)
        # every pair, by the same compiled pair distances
        link, obstacle = (g.ravel() for g in np.meshgrid(np.arange(n), np.arange(n_obs)))
        every = np.empty(link.size)
        pair_distances(chain[:-1], chain[1:], pts, starts, ends, link, obstacle, every)
        assert min_link_distance(chain, np.arange(n), rows, n_obs) == every.min()
        chosen = np.sort(rng.choice(n, size=n // 2 + 1, replace=False))  # blocks of any links
        by_link = every.reshape(n_obs, n)
        assert min_link_distance(chain, chosen, rows, n_obs) == by_link[:, chosen].min()
        got = min_surface_distance(chain, rows, radii, n_obs, 0.01)
        assert got == (every - radii[obstacle]).min() - 0.01


def test_a_block_whose_ball_is_tight_is_measured_after_a_nearer_looking_one():
    """A straight 1000-link chain: one obstacle 0.3 m beside its middle (its block is the
    nearest by the blocks' balls), one 0.29 m beyond its tip, where the last block's ball
    bound is within a few millimetres of the true distance. The minimum is the tip's."""
    chain = np.zeros((1001, 2))
    chain[:, 0] = np.linspace(0.0, 10.0, 1001)
    rows = np.array([[5.005, 0.3], [10.29, 0.0]])
    assert min_link_distance(chain, np.arange(1000), rows, 2) == pytest.approx(0.29, abs=1e-12)
    got = min_surface_distance(chain, rows, np.array([0.0, 0.0]), 2, 0.0)
    assert got == pytest.approx(0.29, abs=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_min_surface_distance_is_the_smallest_clearance(dim, rng):
    from hrqp import Arm
    from hrqp.electric import clearances, min_clearance
    from hrqp.obstacles import LineCharge, ObstacleSet, PointCharge

    arm = Arm.planar(8, 0.3) if dim == 2 else Arm.snake(8, 0.3)
    for _ in range(5):
        obstacles = ObstacleSet(
            [PointCharge(rng.uniform(-1, 1, dim), radius=r) for r in (0.0, 0.05)]
            + [LineCharge(rng.uniform(-1, 1, dim), rng.uniform(-1, 1, dim), radius=0.02)]
        )
        state = arm.kinematics(arm.random_configuration(rng))
        expect = clearances(state, obstacles).minimum
        assert min_clearance(state, obstacles) == pytest.approx(expect, rel=1e-12, abs=1e-15)
        rows, n_obs = obstacles.position_rows, len(obstacles)
        got = min_surface_distance(state.points, rows, obstacles.radii, n_obs, 0.01)
        assert got == pytest.approx(expect - 0.01, rel=1e-12, abs=1e-15)
    assert min_clearance(state, ObstacleSet([])) == np.inf


def test_bad_shapes_raise_shape_errors():
    from hrqp.errors import ShapeError

    chain = np.zeros((4, 2))
    chain[:, 0] = np.arange(4)
    rows = np.array([[0.5, 1.0], [2.0, 1.0], [2.5, 1.0]])  # one point, one segment
    with pytest.raises(ShapeError, match="links"):
        min_link_distance(chain, np.array([3]), rows, 2)  # only links 0..2
    with pytest.raises(ShapeError, match="rows"):
        min_link_distance(chain, np.array([0]), rows, 1)  # 3 rows cannot be 1 obstacle
    with pytest.raises(ShapeError, match="radii"):
        min_surface_distance(chain, rows, np.zeros(1), 2, 0.0)
    with pytest.raises(ShapeError, match="rows"):
        obstacle_balls(rows, 1)
    with pytest.raises(ShapeError, match="starts and ends"):
        segment_balls(np.zeros((2, 3)), np.zeros((3, 3)))


def test_obstacle_balls_hold_their_obstacles(rng):
    """A point's ball is itself; a segment's is centred on its midpoint, its radius half the
    length: every sampled point of the segment lies in it, both ends on its surface."""
    pts = rng.normal(size=(3, 3))
    starts, ends = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    centres, halves = obstacle_balls(np.concatenate([pts, starts, ends]), 7)
    np.testing.assert_array_equal(centres[:3], pts)
    np.testing.assert_array_equal(halves[:3], 0.0)
    t = np.linspace(0.0, 1.0, 11)[:, None, None]
    along = np.linalg.norm(starts + t * (ends - starts) - centres[3:], axis=2)
    assert (along <= halves[3:] * (1 + 1e-12)).all()
    np.testing.assert_allclose(along[[0, -1]], np.broadcast_to(halves[3:], (2, 4)), rtol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_block_balls_hold_their_links(dim, rng):
    """Every sampled point of each block's links lies in the block's ball, centred on the box
    of the links' midpoints, of radius the farthest midpoint's distance plus its half length;
    bad arguments are shape errors."""
    from hrqp.errors import ShapeError

    points = np.cumsum(rng.normal(scale=0.1, size=(42, dim)), axis=0)
    centres_l, halves_l = segment_balls(points[:-1], points[1:])
    links = rng.permutation(41)[:37]
    centres, radii = block_balls(centres_l, halves_l, links, 8)
    assert centres.shape == (5, dim)
    t = np.linspace(0.0, 1.0, 11)[:, None]
    for b in range(5):
        block = links[8 * b : 8 * b + 8]
        on = np.concatenate([points[k] + t * (points[k + 1] - points[k]) for k in block])
        apart = np.linalg.norm(on - centres[b], axis=1)
        assert (apart <= radii[b] * (1 + 1e-12)).all()
        mids = 0.5 * (points[block] + points[block + 1])
        box = 0.5 * (mids.min(axis=0) + mids.max(axis=0))
        np.testing.assert_allclose(centres[b], box, rtol=0, atol=1e-15)
        reach = np.linalg.norm(mids - box, axis=1) + 0.5 * np.linalg.norm(
            points[block + 1] - points[block], axis=1
        )
        assert radii[b] == pytest.approx(reach.max(), rel=1e-12)
    with pytest.raises(ShapeError, match="link_halves"):
        block_balls(centres_l, halves_l[:-1], links, 8)
    with pytest.raises(ShapeError, match="index"):
        block_balls(centres_l, halves_l, np.array([0, 41]), 8)
    with pytest.raises(ShapeError, match="size"):
        block_balls(centres_l, halves_l, links, 0)


def test_a_link_obstacle_distance_out_of_range_is_a_shape_error():
    from hrqp.distance import link_obstacle_distance
    from hrqp.errors import ShapeError

    chain = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    rows = np.array([[0.5, 1.0], [2.0, 1.0], [2.5, 1.0]])  # one point, one segment
    assert link_obstacle_distance(chain, 0, rows, 2, 0) == pytest.approx(1.0)
    assert link_obstacle_distance(chain, 1, rows, 2, 1) == pytest.approx(1.0)  # the segment
    for k, o in ((2, 0), (-1, 0), (0, 2), (0, -1)):
        with pytest.raises(ShapeError, match="index"):
            link_obstacle_distance(chain, k, rows, 2, o)
