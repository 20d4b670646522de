"""The far-field rule of line-charge pairs (:mod:`hrqp.coulomb.far_field`): mpmath, its bound."""

from __future__ import annotations

import mpmath as mp
import numpy as np
import pytest

import hrqp.coulomb as cm
from hrqp.coulomb.far_field import (
    BLOCK,
    MAX_NODES,
    SCREEN,
    TOLERANCE,
    error_bounds,
    link_rules,
    nodes_needed,
    pair_rule,
    rule_for,
    ss_far_chain,
)

EPS = float(np.finfo(float).eps)


def _rule(a, b, c, d, n):
    """The n-node rule in NumPy: energy and gradients per ``k q1 q2`` (an independent copy)."""
    x, w = np.polynomial.legendre.leggauss(n)
    u, w = 0.5 * (x + 1.0), 0.5 * w
    p = a + u[:, None] * (b - a)
    va, vb = c - p, d - p
    ra, rb = np.linalg.norm(va, axis=1), np.linalg.norm(vb, axis=1)
    s = va / ra[:, None] + vb / rb[:, None]
    delta = 0.5 * ra * rb * (s * s).sum(1)
    l2 = np.linalg.norm(d - c)
    energy = w @ np.log1p(l2 * (ra + rb + l2) / delta) / l2
    field = s / delta[:, None]
    return energy, (w * (1.0 - u)) @ field, (w * u) @ field


def _mpmath(a, b, c, d):
    """Energy and start gradient per ``k q1 q2``: the double integral, 20 digits."""
    mp.mp.dps = 20
    a, b, c, d = ([mp.mpf(float(v)) for v in p] for p in (a, b, c, d))
    dim = len(a)

    def gap(u, v):
        return [(a[i] + u * (b[i] - a[i])) - (c[i] + v * (d[i] - c[i])) for i in range(dim)]

    def r(u, v):
        return mp.sqrt(sum(g * g for g in gap(u, v)))

    energy = mp.quad(lambda u, v: 1 / r(u, v), [0, 1], [0, 1])
    grad = [
        -mp.quad(lambda u, v, i=i: (1 - u) * gap(u, v)[i] / r(u, v) ** 3, [0, 1], [0, 1])
        for i in range(dim)
    ]
    return float(energy), np.array([float(g) for g in grad])


def _far_pair(rng, dim, ratio):
    """A link of length 0.1 and an obstacle segment about ``ratio`` link lengths from it."""
    a = rng.normal(size=dim)
    b = a + 0.1 * _unit(rng, dim)
    c = a + ratio * 0.1 * _unit(rng, dim) + 0.05 * rng.normal(size=dim)
    d = c + rng.uniform(0.05, 0.4) * _unit(rng, dim)
    return a, b, c, d


def _unit(rng, dim):
    v = rng.normal(size=dim)
    return v / np.linalg.norm(v)


def _one(a, b, c, d, energy=True):
    """:func:`ss_far_chain` on one link and one obstacle, unit charges and k."""
    points = np.ascontiguousarray(np.stack([a, b]))
    grad, near = np.zeros_like(points), np.zeros(1, dtype=bool)
    value = ss_far_chain(
        points, np.array([0]), c[None].copy(), d[None].copy(), np.ones(1), np.ones(1), 1.0,
        True, grad, near, energy,
    )  # fmt: skip
    return value, grad, bool(near[0])


@pytest.mark.parametrize("dim", [2, 3])
def test_the_gradient_alone_is_the_same_gradient_and_no_energy(dim, rng):
    """The gradient with and without the energy, and, where the pair is far, the 60-node
    rule's."""
    for ratio in (0.3, 3.0, 40.0):
        a, b, c, d = _far_pair(rng, dim, ratio)
        value, grad, near = _one(a, b, c, d)
        alone, grad_alone, near_alone = _one(a, b, c, d, energy=False)
        assert np.isfinite(value)
        assert np.isnan(alone)
        assert near_alone == near
        np.testing.assert_array_equal(grad_alone, grad)
        if ratio > 1.0:
            field = np.stack(_rule(a, b, c, d, 60)[1:])
            np.testing.assert_allclose(grad_alone, field, rtol=0, atol=1e-14 * np.abs(field).max())


def _long_chain(rng, dim, links=200):
    """A random chain of ``links`` links of 1 to 10 cm, wandering about one direction, and
    five obstacles 0.5 to 300 link lengths from random links, with charges of both signs."""
    heading = _unit(rng, dim)
    turns = np.array([heading + 0.6 * _unit(rng, dim) for _ in range(links)])
    turns /= np.linalg.norm(turns, axis=1, keepdims=True)
    steps = rng.uniform(0.01, 0.1, (links, 1)) * turns
    points = np.ascontiguousarray(np.cumsum(np.vstack([np.zeros(dim), steps]), axis=0))
    mid = 0.5 * (points[:-1] + points[1:])[rng.integers(0, links, size=5)]
    away = 0.05 * np.array([[0.5], [2.0], [10.0], [40.0], [300.0]])
    at = mid + away * np.array([_unit(rng, dim) for _ in range(5)])
    starts = np.ascontiguousarray(at)
    ends = np.ascontiguousarray(at + rng.uniform(0.05, 0.8, (5, 1)) * _unit(rng, dim))
    return points, starts, ends, rng.uniform(0.2, 2.0, links), rng.uniform(-1.0, 2.0, 5)


def _pair_by_pair(points, starts, ends, q1, q2, near):
    """The chain's far gradient in NumPy, each pair by its own rule (:func:`pair_rule`), k = 0.7."""
    grad = np.zeros_like(points)
    for s in np.flatnonzero(~near):
        for j in range(starts.shape[0]):
            nodes, parts = pair_rule(points[s], points[s + 1], starts[j], ends[j])
            rule = _rule_in_parts(points[s], points[s + 1], starts[j], ends[j], nodes, parts)
            grad[s] += 0.7 * q1[s] * q2[j] * rule[0]
            grad[s + 1] += 0.7 * q1[s] * q2[j] * rule[1]
    return grad


def _rule_in_parts(a, b, c, d, n, parts):
    """:func:`_rule`'s two end gradients on ``parts`` equal parts of the link ``a -> b``."""
    ga, gb = np.zeros_like(a), np.zeros_like(a)
    for i in range(parts):
        lo, hi = a + (b - a) * i / parts, a + (b - a) * (i + 1) / parts
        _, fa, fb = _rule(lo, hi, c, d, n)
        ga += fa * (parts - i) / parts + fb * (parts - i - 1) / parts
        gb += fa * i / parts + fb * (i + 1) / parts
    return ga / parts, gb / parts


@pytest.mark.parametrize("dim", [2, 3])
def test_a_chains_gradient_alone_is_the_same_to_the_last_bit(dim, rng):
    """On long chains, where links take their block's rule, their own, or go pair by pair:
    the gradient with and without the energy, and against each pair by its own rule."""
    kinds = set()
    for _ in range(4):
        points, starts, ends, q1, q2 = _long_chain(rng, dim)
        links = np.arange(q1.size)
        both, alone = np.zeros_like(points), np.zeros_like(points)
        near_both, near_alone = np.zeros(q1.size, dtype=bool), np.zeros(q1.size, dtype=bool)
        ss_far_chain(points, links, starts, ends, q1, q2, 0.7, True, both, near_both, True)
        ss_far_chain(points, links, starts, ends, q1, q2, 0.7, True, alone, near_alone, False)
        np.testing.assert_array_equal(near_alone, near_both)
        np.testing.assert_array_equal(alone, both)
        np.testing.assert_allclose(alone, _pair_by_pair(points, starts, ends, q1, q2, near_both),
                                   rtol=0, atol=1e-14 * np.abs(both).max())  # fmt: skip
        rules = link_rules(points, links, starts, ends)
        blocks = rules[: rules.size // BLOCK * BLOCK].reshape(-1, BLOCK)
        ruled_together = (blocks > 0).all(axis=1) & (blocks == blocks[:, :1]).all(axis=1)
        kinds |= {"block"} if ruled_together.any() else set()
        kinds |= {"pairs"} if (rules == 0).any() else set()
        kinds |= {"alone"} if (~ruled_together & (blocks > 0).any(axis=1)).any() else set()
    assert kinds == {"block", "alone", "pairs"}


@pytest.mark.parametrize("dim", [2, 3])
def test_each_links_rule_meets_the_bound_against_every_obstacle(dim, rng):
    """The rule a link takes for all its pairs (from a ball around its block or itself) meets
    the tolerance at every pair's true ``R`` and ``Rmax``."""
    checked = 0
    for _ in range(6):
        points, starts, ends, _, _ = _long_chain(rng, dim)
        rules = link_rules(points, np.arange(points.shape[0] - 1), starts, ends)
        dist = cm.segment_segment_distances(points[:-1], points[1:], starts, ends).distance
        for s in np.flatnonzero(rules):
            length = np.linalg.norm(points[s + 1] - points[s])
            for j in range(starts.shape[0]):
                ends_of = (points[s], points[s + 1]), (starts[j], ends[j])
                r_max = max(np.linalg.norm(p - o) for p in ends_of[0] for o in ends_of[1])
                bounds = error_bounds(rules[s], dist[s, j], r_max / dist[s, j], length)
                assert max(bounds) <= TOLERANCE
                checked += 1
        assert rules.max() <= MAX_NODES
    assert checked > 4000


def test_link_rules_refuses_bad_arguments():
    from hrqp.errors import NonFiniteError, ShapeError

    points, starts, ends = np.zeros((3, 2)), np.ones((1, 2)), np.full((1, 2), 2.0)
    with pytest.raises(ShapeError, match="links"):
        link_rules(points, np.array([0, 2]), starts, ends)
    with pytest.raises(ShapeError, match="links"):
        link_rules(points, np.array([0.0]), starts, ends)
    with pytest.raises(ShapeError, match="ends"):
        link_rules(points, np.array([0]), starts, np.ones((1, 3)))
    with pytest.raises(NonFiniteError, match="starts"):
        link_rules(points, np.array([0]), np.full((1, 2), np.nan), ends)
    with pytest.raises(ShapeError, match="points"):
        link_rules(np.zeros((3, 4)), np.array([0]), starts, ends)


@pytest.mark.parametrize("dim", [2, 3])
def test_far_pairs_match_mpmath_to_the_last_digits(dim, rng):
    for ratio in (3.0, 40.0):
        a, b, c, d = _far_pair(rng, dim, ratio)
        value, grad, near = _one(a, b, c, d)
        if near:
            continue
        energy, grad_a = _mpmath(a, b, c, d)
        r_max = max(np.linalg.norm(p - o) for p in (a, b) for o in (c, d))
        assert value == pytest.approx(energy, rel=5e-15)
        np.testing.assert_allclose(grad[0], grad_a, rtol=0, atol=5e-15 / r_max**2)


def test_the_bounds_hold_where_the_rule_is_chosen_and_where_it_is_not(rng):
    """At the distance where ``n`` nodes first meet the tolerance, and for fewer nodes."""
    for dim in (2, 3):
        for _ in range(6):
            a, b, c0, d0 = _far_pair(rng, dim, 1.0)
            axis = _unit(rng, dim)
            for ratio in np.geomspace(2.5, 200.0, 9):
                c, d = c0 + ratio * 0.1 * axis, d0 + ratio * 0.1 * axis
                dist = cm.segment_segment_distances(a[None], b[None], c[None], d[None])
                big_r = float(dist.distance[0, 0])
                r_max = max(np.linalg.norm(p - o) for p in (a, b) for o in (c, d))
                spread = r_max / big_r
                n = nodes_needed(big_r, spread, 0.1)
                exact = _rule(a, b, c, d, 60)
                for m in range(2, (n or 12) + 1):
                    e_bound, g_bound = error_bounds(m, big_r, spread, 0.1)
                    got = _rule(a, b, c, d, m)
                    err_e = abs(got[0] - exact[0]) * r_max
                    err_g = max(np.abs(got[1] - exact[1]).max(), np.abs(got[2] - exact[2]).max())
                    # the bound is on the rule; the sums themselves round by a few ulp
                    rounding_e = 16 * EPS * exact[0] * r_max
                    rounding_g = 16 * EPS * np.abs(np.stack(exact[1:])).max() * r_max**2
                    assert err_e <= e_bound + rounding_e
                    assert err_g * r_max**2 <= g_bound + rounding_g
                if n:
                    assert max(error_bounds(n, big_r, spread, 0.1)) <= TOLERANCE
                    value, grad, near = _one(a, b, c, d)
                    assert not near
                    rule = _rule(a, b, c, d, n)
                    assert value == pytest.approx(rule[0], rel=1e-14)
                    np.testing.assert_allclose(grad, np.stack(rule[1:]), rtol=1e-13, atol=0)


def _screened_pair(rng, dim, length, times):
    """A link of ``length`` and a random obstacle segment, midpoints ``times`` the screen apart.

    Returns the four points, the link length, and the pair's true ``R`` and ``Rmax``.
    """
    a = rng.normal(size=dim)
    b = a + length * _unit(rng, dim)
    l2 = rng.uniform(0.05, 0.6)
    half = 0.5 * (length + l2)
    centre = 0.5 * (a + b) + times * SCREEN * half * _unit(rng, dim)
    axis = _unit(rng, dim)
    c, d = centre - 0.5 * l2 * axis, centre + 0.5 * l2 * axis
    big_r = float(cm.segment_segment_distances(a[None], b[None], c[None], d[None]).distance[0, 0])
    r_max = max(np.linalg.norm(p - o) for p in (a, b) for o in (c, d))
    return (a, b, c, d), big_r, r_max


@pytest.mark.parametrize("dim", [2, 3])
def test_pairs_ruled_on_their_midpoints_meet_the_bound_at_their_true_distance(dim, rng):
    """Across the screen's boundary (midpoints ``SCREEN (L1 + L2) / 2`` apart, where the rule
    starts to be chosen on bounds of ``R`` and ``Rmax``), the rule taken meets the tolerance
    at the pair's true ``R`` and ``Rmax``, and the kernel matches the 60-node rule."""
    for _ in range(40):
        length = rng.uniform(0.01, 0.5)
        pair, big_r, r_max = _screened_pair(rng, dim, length, rng.uniform(0.9, 1.2))
        nodes, parts = pair_rule(*pair)
        assert nodes > 0
        assert max(error_bounds(nodes, big_r, r_max / big_r, length / parts)) <= TOLERANCE
        value, grad, near = _one(*pair)
        reference = _rule(*pair, 60)
        assert not near
        assert value == pytest.approx(reference[0], rel=1e-14)
        field = np.stack(reference[1:])
        np.testing.assert_allclose(grad, field, rtol=0, atol=1e-14 * np.abs(field).max())


@pytest.mark.parametrize("dim", [2, 3])
def test_far_pairs_take_the_fewest_nodes_the_bound_allows_or_one_more(dim, rng):
    """Far beyond the screen (midpoints 1.2 to 400 times ``SCREEN (L1 + L2) / 2`` apart) the
    rule comes from a table of the bounds (no division): its nodes meet the tolerance at the
    pair's true ``R`` and ``Rmax``, and are at most one more than the fewest that do."""
    for _ in range(200):
        length = 10.0 ** rng.uniform(-3.0, -0.3)
        times = 10.0 ** rng.uniform(np.log10(1.2), np.log10(400.0))
        pair, big_r, r_max = _screened_pair(rng, dim, length, times)
        nodes, parts = pair_rule(*pair)
        fewest = nodes_needed(big_r, r_max / big_r, length)
        assert parts == 1
        assert fewest > 0
        assert max(error_bounds(nodes, big_r, r_max / big_r, length)) <= TOLERANCE
        assert fewest <= nodes <= fewest + 1


@pytest.mark.parametrize("dim", [2, 3])
def test_pairs_closer_than_a_link_length_split_the_link_and_match_mpmath(dim, rng):
    for ratio in (0.08, 0.3, 1.2):
        a = rng.normal(size=dim)
        b = a + _unit(rng, dim)
        foot = a + rng.uniform(0.2, 0.8) * (b - a)
        side = _unit(rng, dim)
        side -= side @ (b - a) * (b - a)  # perpendicular to the link
        side /= np.linalg.norm(side)
        c = foot + ratio * side
        away = _unit(rng, dim)
        away += (1.0 - away @ side) * side  # leaves the link behind: no crossing
        d = c + rng.uniform(0.3, 1.5) * away / np.linalg.norm(away)
        dist = cm.segment_segment_distances(a[None], b[None], c[None], d[None])
        big_r = float(dist.distance[0, 0])
        r_max = max(np.linalg.norm(p - o) for p in (a, b) for o in (c, d))
        nodes, parts = rule_for(big_r, r_max / big_r, 1.0)
        assert nodes
        assert parts > 1
        value, grad, near = _one(a, b, c, d)
        assert not near
        pair = cm.segment_segment_energy(a[None], b[None], [1.0], c[None], d[None], [1.0])
        assert value == pytest.approx(pair.value, rel=1e-13)  # the closed form, exact here
        np.testing.assert_allclose(grad[0], pair.grad_start[0], rtol=0, atol=1e-12 / r_max**2)
        np.testing.assert_allclose(grad[1], pair.grad_end[0], rtol=0, atol=1e-12 / r_max**2)
        if ratio == 0.3:  # mpmath on one (its quadrature is slow near the link)
            energy, grad_a = _mpmath(a, b, c, d)
            assert value == pytest.approx(energy, rel=5e-15)
            np.testing.assert_allclose(grad[0], grad_a, rtol=0, atol=5e-15 / r_max**2)


def test_close_pairs_are_left_to_the_closed_form():
    a, b = np.array([0.0, 0.0]), np.array([1.0, 0.0])
    c, d = np.array([0.2, 0.02]), np.array([0.8, 0.03])  # 2 % of a link length away
    assert nodes_needed(0.02, 2.0, 1.0) == 0
    assert rule_for(0.02, 30.0, 1.0)[0] == 0
    value, grad, near = _one(a, b, c, d)
    assert near
    assert value == 0.0
    assert not grad.any()


@pytest.mark.parametrize("dim", [2, 3])
def test_the_field_splits_far_and_close_pairs_without_counting_one_twice(dim, rng):
    """ElectricPotential's line-charge energy and gradient against the closed form, on chains
    with links both close to and far from the obstacles (where the closed form is accurate)."""
    from hrqp import Arm, ElectricPotential
    from hrqp.obstacles import LineCharge

    arm = Arm.planar(12, 0.25) if dim == 2 else Arm.snake(12, 0.25)
    q = arm.random_configuration(rng, margin=0.5) * 0.3
    pts = arm.points(q)
    lines = [
        LineCharge(pts[2] + 0.1 * _unit(rng, dim), pts[3] + 0.1 * _unit(rng, dim), 1.3),
        LineCharge(pts[11] + 2.0 * _unit(rng, dim), pts[11] + 2.4 * _unit(rng, dim), 0.7),
    ]
    field = ElectricPotential(arm, lines, link_charge=0.4, k=0.9)
    state = arm.kinematics(q)
    energy, grad = field.point_forces(state)
    starts = np.array([o.start for o in lines])
    ends = np.array([o.end for o in lines])
    dist = cm.segment_segment_distances(pts[:-1], pts[1:], starts, ends).distance
    spread = 2.0  # (a lower bound of Rmax / R: a pair with no rule at 2 has none)
    rules = np.array([[nodes_needed(r, spread, 0.25) for r in row] for row in dist])
    assert (rules == 0).any()  # links close to the first obstacle: the closed form
    assert (rules[:, 1] > 0).sum() >= 6  # most pairs with the far obstacle: the far rule
    ref = cm.segment_segment_energy(
        pts[:-1], pts[1:], np.full(12, 0.4), starts, ends, np.array([1.3, 0.7]), 0.9
    )
    expect = np.zeros_like(pts)
    expect[:-1] += ref.grad_start
    expect[1:] += ref.grad_end
    assert energy == pytest.approx(ref.value, rel=1e-12)
    np.testing.assert_allclose(grad, expect, rtol=0, atol=1e-9 * np.abs(expect).max())


def test_bad_shapes_raise_shape_errors():
    from hrqp.errors import ShapeError

    points = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    starts, ends = np.array([[0.0, 5.0]]), np.array([[1.0, 5.0]])
    grad, near = np.zeros_like(points), np.zeros(2, dtype=bool)

    good = {"links": np.array([0, 1]), "q1": np.ones(2), "q2": np.ones(1), "e": ends, "g": grad}

    def call(**bad):
        a = {**good, **bad}
        return ss_far_chain(
            points, a["links"], starts, a["e"], a["q1"], a["q2"], 1.0, True, a["g"], near, True
        )

    assert call() > 0.0
    with pytest.raises(ShapeError, match="links"):
        call(links=np.array([0, 2]))
    with pytest.raises(ShapeError, match="q1"):
        call(q1=np.ones(3))
    with pytest.raises(ShapeError, match="q2"):
        call(q2=np.ones(2))
    with pytest.raises(ShapeError, match="grad"):
        call(g=np.zeros((2, 2)))
    with pytest.raises(ShapeError, match="ends"):
        call(e=np.array([[1.0, 5.0], [2.0, 5.0]]))


def test_pair_rule_refuses_bad_points():
    from hrqp.errors import InputTypeError, NonFiniteError, ShapeError

    with pytest.raises(ShapeError, match="b"):
        pair_rule([0.0, 0.0], [0.1, 0.0, 0.0], [1.0, 1.0], [1.3, 1.0])
    with pytest.raises(NonFiniteError, match="d"):
        pair_rule([0.0, 0.0], [0.1, 0.0], [1.0, 1.0], [np.nan, 1.0])
    with pytest.raises(InputTypeError, match="a"):
        pair_rule("ab", [0.1, 0.0], [1.0, 1.0], [1.3, 1.0])
    with pytest.raises(ShapeError, match="a"):
        pair_rule(np.zeros(4), np.ones(4), np.ones(4), np.ones(4))
