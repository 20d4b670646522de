"""The chain's broadphase (hrqp.selfcollision) against the brute-force pair list."""

from __future__ import annotations

import numpy as np
import pytest

from hrqp.arm import Arm
from hrqp.coulomb.distances import segment_segment_distances
from hrqp.errors import ParameterError, ShapeError
from hrqp.selfcollision import close_pairs


def _brute(points: np.ndarray, cutoff: float, gap: int):
    d = segment_segment_distances(points[:-1], points[1:], points[:-1], points[1:]).distance
    i, j = np.triu_indices(d.shape[0], gap)
    keep = d[i, j] < cutoff
    return {
        (int(a), int(b)): float(x) for a, b, x in zip(i[keep], j[keep], d[i, j][keep], strict=True)
    }


@pytest.mark.parametrize("make", [Arm.planar, Arm.snake])
@pytest.mark.parametrize("seed", range(4))
def test_the_broadphase_finds_exactly_the_brute_force_pairs_on_random_coils(make, seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(20, 120))
    arm = make(n, 0.1)
    coil = rng.uniform(0.2, 0.6) * np.sign(rng.normal(size=arm.nv))
    q = arm.configuration(coil + rng.normal(scale=0.2, size=arm.nv))
    points = arm.points(q)
    for cutoff, gap in ((0.05, 2), (0.3, 2), (0.3, 4)):
        found = close_pairs(points, cutoff, gap)
        expected = _brute(points, cutoff, gap)
        got = {(int(a), int(b)): d for (a, b), d in zip(found.pairs, found.distance, strict=True)}
        assert set(got) == set(expected)
        for pair, d in got.items():
            assert d == pytest.approx(expected[pair], abs=1e-12)
        # the closest points' parameters give the distance
        i, j = found.pairs[:, 0], found.pairs[:, 1]
        x = points[i] + found.s[:, None] * (points[i + 1] - points[i])
        y = points[j] + found.t[:, None] * (points[j + 1] - points[j])
        np.testing.assert_allclose(np.linalg.norm(x - y, axis=1), found.distance, atol=1e-12)


def test_the_broadphase_measures_o_n_pairs_on_a_chain_that_does_not_fold():
    """A gently bent 1000-link snake: each link is measured against its neighbours along the
    chain only (about cutoff / link length of them), not against all 1000."""
    arm = Arm.snake(1000, 0.01)
    points = arm.points(arm.configuration(np.full(arm.nv, 0.004)))
    found = close_pairs(points, 0.05)
    assert found.candidates <= 15 * 1000  # of 499500 pairs
    assert len(found.pairs) == len(_brute(points, 0.05, 2))


def test_bad_arguments_are_refused():
    points = np.zeros((4, 2))
    with pytest.raises(ShapeError, match="points"):
        close_pairs(np.zeros((4, 4)), 0.1)
    with pytest.raises(ParameterError, match="cutoff"):
        close_pairs(points, 0.0)
    with pytest.raises(ParameterError, match="min_gap"):
        close_pairs(points, 0.1, 0)
