"""The closed-loop safety suite: 300 seeded random scenes, every guarantee checked tick by tick.

Planar arms and spatial snakes, point and line obstacles near the links, static and moving at a
bounded speed, reachable, unreachable and moving targets, with and without acceleration limits,
OSQP and Clarabel (:mod:`hrqp.audit` draws and runs them; its clearance oracle is the closed-form
distances of :mod:`hrqp.coulomb`, not the controller's kernels). `benchmarks/bench_audit.py`
runs many more.
"""

from __future__ import annotations

import numpy as np
import pytest

from hrqp.audit import AuditResult, audit, random_scene
from hrqp.qp.clearance import GUARANTEE_TOL


def _limits_kept(r: AuditResult) -> None:
    assert r.error is None, r
    assert r.nan_commands == 0, r
    assert r.position_excess <= 1e-9, r
    assert r.speed_excess <= 1e-9, r


CATEGORIES = {
    # name: (first seed, scenes, scene options, solver)
    "static": (0, 90, {"moving": False}, "osqp"),
    "static-clarabel": (1000, 30, {"moving": False}, "clarabel"),
    "static-accelerated": (2000, 50, {"moving": False, "accelerated": True}, "osqp"),
    "moving": (3000, 60, {"moving": True, "max_speed": 0.05}, "osqp"),
    "moving-clarabel": (4000, 20, {"moving": True, "max_speed": 0.05}, "clarabel"),
}


@pytest.mark.parametrize("category", CATEGORIES)
def test_clearance_holds_on_every_tick(category):
    """Static obstacles, and obstacles moving at up to 5 cm/s: no tick ever loses ``d_s`` (by
    more than 1e-6) or, below it, loses more; no NaN, no limit excess."""
    first, count, options, solver = CATEGORIES[category]
    results = [audit(random_scene(seed, **options), solver) for seed in range(first, first + count)]
    for r in results:
        _limits_kept(r)
        assert r.violations == 0, r
    kinds = {random_scene(seed, **options).arm.is_planar for seed in range(first, first + count)}
    assert kinds == {True, False}  # planar arms and spatial snakes both ran
    assert min(r.min_clearance for r in results) >= 0.05 - GUARANTEE_TOL


def test_an_obstacle_faster_than_the_arm_can_retreat_is_reported():
    """Obstacles at up to 25 cm/s can push in faster than a link can retreat: the clearance may
    then be lost, but never silently (the status says CLEARANCE_RELAXED or SAFE_STOP, or the
    predicted step clearance is below ``d_s``)."""
    results = [audit(random_scene(seed, moving=True, max_speed=0.25)) for seed in range(5000, 5050)]
    for r in results:
        _limits_kept(r)
        assert r.unflagged == 0, r
    assert sum(r.codes.get("clearance_relaxed", 0) for r in results) > 0


def test_the_scenes_cover_what_they_claim():
    scenes = [random_scene(seed) for seed in range(200)]
    assert {s.target for s in scenes} == {"reachable", "unreachable", "moving"}
    assert {s.acceleration is not None for s in scenes} == {True, False}
    assert {s.moving for s in scenes} == {True, False}
    assert {s.given_velocity for s in scenes} == {True, False}
    assert all(len(s.segments) + len(s.points) >= 3 for s in scenes)
    assert any(len(s.segments) for s in scenes)
    assert any(len(s.points) for s in scenes)
    again = random_scene(17)
    np.testing.assert_array_equal(again.points, random_scene(17).points)  # seeded


def _longest_run(flags: list[bool]) -> int:
    longest = run = 0
    for flag in flags:
        run = run + 1 if flag else 0
        longest = max(longest, run)
    return longest


def test_a_crowded_arm_keeps_moving_instead_of_standing_in_safe_stop():
    """Liveness in clutter: a planar N = 100 arm among 12 obstacles, ten seeded scenes.

    The arm must not stand at ``d_s`` in ``SAFE_STOP`` tick after tick while its tip is asked
    to move: three defects did exactly that (rows taken from a short pair to give another, a
    pair's memory asking a row for an impossible retreat, corrections stopped as soon as one
    moved the shortfall to another pair), each in its own scenes of this set.
    """
    stops, longest = 0, 0
    for seed in range(10):
        flags = _safe_stops(seed)
        stops += sum(flags)
        longest = max(longest, _longest_run(flags))
    assert stops <= 32  # at most 1 % of the 3200 ticks
    assert longest <= 5


def test_a_pressed_tip_whose_corrected_step_falls_short_keeps_moving():
    """A fourth defect, on seed 0 of the scenes above with ``spare_limited``: a tip link 1 um
    inside ``d_s`` beside a point obstacle while the target pulls it along stood 14 ticks in
    ``SAFE_STOP``: no fraction of the best step passed (it had almost no first-order retreat),
    and the corrected step, which retreats, was never shortened."""
    flags = _safe_stops(0, spare_limited=True)
    assert sum(flags) == 0


def _safe_stops(seed: int, spare_limited: bool = False) -> list[bool]:
    """Per tick, whether a planar N = 100 clutter scene's controller stood in ``SAFE_STOP``."""
    from hrqp.audit import clutter_scene

    scene = clutter_scene("planar", 100, seed)
    ctrl, q = scene.controller(), scene.q0
    if spare_limited:
        ctrl.control.parallel, ctrl.control.spare_limited = False, True
    x0 = scene.arm.tip_position(q)
    flags = []
    for i in range(320):
        t = 0.007 * i
        target = x0 + 0.8 * np.array([np.cos(t) - 1.0, np.sin(t)])
        qdot = ctrl.step(q, target, 0.01)
        q = scene.arm.integrate(q, 0.01 * qdot)
        flags.append(ctrl.status.code.value == "safe_stop")
    return flags
