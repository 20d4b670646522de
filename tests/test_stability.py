"""Null-space step control of gradient projection: stability of the discrete eq. 11 flow.

Explicit Euler on ``qdot = J+ xdot - null_gain P grad V`` is stable only while
``null_gain dt lambda_max(P (H - Gamma) P) < 2``. The electric field's joint-space curvature grows
with the number of links, so Example 1 rescaled to 1000 links (or the 20-link arm with a high
null-space gain) breaks that at ``dt = 0.01``; the law's step control must keep the flow stable,
monotone and at the same equilibrium, and leave eq. 11 alone where the fixed step is fine.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hrqp.arm import Arm
from hrqp.errors import ScenarioError
from hrqp.laws import GradientProjection
from hrqp.potentials import StiffnessPotential
from hrqp.report import scale_scenario
from hrqp.scenarios import ControllerSpec, _settle, build, load_scenario

EXAMPLE1 = Path(__file__).resolve().parents[1] / "experiments" / "example1_wiggle.toml"
DT = 0.01


def _example1(n_links: int | None = None, *, settle: bool = False):
    sc = load_scenario(EXAMPLE1)
    if n_links is not None:
        sc = scale_scenario(sc, n_links)
    built = build(replace(sc, arm=replace(sc.arm, settle=settle)))
    built.obstacles.update(0.0)
    return sc, built


def _flow(law, arm, potential, q, target, dt, steps):
    """Integrate the law on a held target; per tick: V, eq. 11's rate, alpha, the command."""
    values, rates, alphas, commands = [], [], [], []
    for _ in range(steps):
        values.append(potential.value(arm.kinematics(q)))
        qdot = law.step(q, target, dt)
        rates.append(law.rate)
        alphas.append(law.null_scale)
        commands.append(qdot)
        q = arm.integrate(q, dt * qdot)
    return q, np.array(values), np.array(rates), np.array(alphas), np.array(commands)


def _cosines(commands):
    a, b = commands[1:], commands[:-1]
    return np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))


@pytest.fixture(scope="module")
def stiff_case():
    """Example 1's 20-link arm and field with null_gain 15: null_gain dt kappa ~ 3.6 > 2."""
    _, built = _example1()
    arm, pot, q0 = built.arm, built.potential, built.q_init
    target = arm.tip_position(q0)  # hold the tip: all the motion is the null-space flow
    gains = {"null_gain": 15.0, "task_gain": 10.0}
    # reference: the fixed-step law at dt / 16 (null_gain dt kappa ~ 0.25, stable)
    reference = GradientProjection(arm, pot, null_step_limit=None, **gains)
    q_ref, *_ = _flow(reference, arm, pot, q0, target, DT / 16, 3200)
    assert reference.rate < 1e-8
    return arm, pot, q0, target, gains, q_ref


def test_fixed_step_oscillates_where_the_adaptive_step_converges(stiff_case):
    arm, pot, q0, target, gains, q_ref = stiff_case
    fixed = GradientProjection(arm, pot, null_step_limit=None, **gains)
    fixed_q, _, r_fix, _, c_fix = _flow(fixed, arm, pot, q0, target, DT, 500)
    # the fixed step never comes to rest: a sustained period-2 oscillation
    assert r_fix[-100:].min() > 1.0
    assert _cosines(c_fix[-100:]).max() < -0.9
    assert np.abs(fixed_q - q_ref).max() > 0.02

    law = GradientProjection(arm, pot, **gains)
    q, v, _, alpha, _ = _flow(law, arm, pot, q0, target, DT, 500)
    assert alpha.min() < 0.5  # the step control was needed ...
    assert law.rate < 1e-9  # ... and the arm comes to rest
    np.testing.assert_allclose(q, q_ref, atol=1e-8)  # at the small-step equilibrium
    assert abs(v[-1] - pot.value(arm.kinematics(q_ref))) < 1e-9


def _stiff_mode_start(arm, pot, target, gains, q_ref):
    """The equilibrium perturbed along the stiffest null-space mode (the law's probe
    direction), back on the task manifold, where the fixed step diverges; and V there."""
    probe = GradientProjection(arm, pot, **gains)
    state = arm.kinematics(q_ref)
    for _ in range(50):
        kappa = probe.null_curvature(state)
    assert gains["null_gain"] * DT * kappa > 2.0  # the fixed step is unstable here
    q_start = arm.integrate(q_ref, 1e-3 * probe.control._probe)
    for _ in range(3):  # back onto the task manifold (Gauss-Newton on the tip)
        jac = arm.tip_jacobian(q_start)
        step = jac.T @ np.linalg.solve(jac @ jac.T, target - arm.tip_position(q_start))
        q_start = arm.integrate(q_start, step)
    fixed = GradientProjection(arm, pot, null_step_limit=None, **gains)
    q_fix, *_ = _flow(fixed, arm, pot, q_start, target, DT, 40)
    assert np.abs(q_fix - q_ref).max() > 100 * np.abs(q_start - q_ref).max()  # diverges
    return q_start, pot.value(arm.kinematics(q_ref))


def test_adaptive_null_flow_is_monotone_near_equilibrium(stiff_case):
    arm, pot, _, target, gains, q_ref = stiff_case
    q_start, v_eq = _stiff_mode_start(arm, pot, target, gains, q_ref)

    law = GradientProjection(arm, pot, **gains)
    q, v, _, alpha, c = _flow(law, arm, pot, q_start, target, DT, 200)
    states = [arm.kinematics(q_start)]
    for qdot in c[:-1]:
        states.append(arm.kinematics(arm.integrate(arm.configuration(states[-1].theta), DT * qdot)))
    # The null-space flow contracts, without the fixed step's growth: the stiff mode decays by
    # the designed factor |1 - null_step_limit| = 1/2 per tick, and the projected gradient
    # |P grad V| never grows (beyond a few per cent of task-feedback coupling) down to rounding.
    p = np.array([law.control.project(st.tip_jacobian(), pot.gradient(st)) for st in states])
    p_norm = np.linalg.norm(p, axis=1)
    assert p_norm[0] > 1e-3
    ratio = p_norm[1:] / p_norm[:-1]
    np.testing.assert_allclose(ratio[:8], 0.5, atol=0.01)
    live = p_norm[:-1] > 1e-10
    assert np.all(ratio[live] < 1.05)
    assert np.all(alpha[:-1][live] < 1.0)
    np.testing.assert_allclose(q, q_ref, atol=1e-9)
    assert abs(v[-1] - v_eq) < 1e-8


def test_adaptive_null_flow_with_spared_limited_ticks_is_monotone_above_the_floor(stiff_case):
    """The same flow with ``spare_limited``: spared ticks contract the stiff mode faster."""
    arm, pot, _, target, gains, q_ref = stiff_case
    q_start, v_eq = _stiff_mode_start(arm, pot, target, gains, q_ref)

    law = GradientProjection(arm, pot, **gains)
    law.control.parallel, law.control.spare_limited = False, True  # in turn, sparing
    q, states, probed, alpha = q_start, [], [], []
    for _ in range(200):
        states.append(arm.kinematics(q))
        q = arm.integrate(q, DT * law.step(q, target, DT))
        probed.append(law.control.probed)
        alpha.append(law.null_scale)
    v = pot.value(arm.kinematics(q))
    # The null-space flow contracts, without the fixed step's growth: the stiff mode decays by
    # the designed factor |1 - null_step_limit| = 1/2 on a tick that probes, and by about
    # |1 - probe_margin null_step_limit| = 1/4 on one that a settled probe spares (its stale
    # kappa is a few per cent off); the projected gradient |P grad V| never grows while it is
    # above the floor that the task feedback on the tip's ~1e-8 m error keeps it at (a few
    # 1e-7, 3e-5 of the start), never rises above that floor once down to it, and decays below
    # it to rounding.
    p = np.array([law.control.project(st.tip_jacobian(), pot.gradient(st)) for st in states])
    p_norm = np.linalg.norm(p, axis=1)
    assert p_norm[0] > 1e-3
    ratio = p_norm[1:] / p_norm[:-1]
    first = np.array(probed[:8])
    assert first.any()  # both kinds of tick among the first eight
    assert not first.all()
    np.testing.assert_allclose(ratio[:8][first], 0.5, atol=0.01)
    np.testing.assert_allclose(ratio[:8][~first], 0.25, atol=0.06)
    floor = 1e-6
    above = p_norm[:-1] > floor
    assert np.all(ratio[above] < 1.05)
    assert p_norm[np.argmax(p_norm < floor) :].max() < floor
    assert p_norm[-1] < 1e-3 * floor
    alpha = np.array(alpha)
    live = p_norm[:-1] > 1e-10
    assert np.all(alpha[:-1][live] < 1.0)
    np.testing.assert_allclose(q, q_ref, atol=1e-9)
    assert abs(v - v_eq) < 1e-8


def test_curvature_estimate_is_the_reduced_hessian_and_bounds_the_step(stiff_case):
    arm, pot, _, _, gains, q_ref = stiff_case
    law = GradientProjection(arm, pot, **gains)
    state = arm.kinematics(q_ref)
    for _ in range(80):
        kappa = law.null_curvature(state)

    # reduced Hessian Z^T dp/dq Z by central differences, Z an orthonormal null-space basis
    def projected_gradient(q):
        st = arm.kinematics(q)
        return law.control.project(st.tip_jacobian(), pot.gradient(st))

    n, h = arm.nv, 1e-6
    dp = np.column_stack(
        [
            (projected_gradient(q_ref + h * e) - projected_gradient(q_ref - h * e)) / (2 * h)
            for e in np.eye(n)
        ]
    )
    z = np.linalg.svd(arm.tip_jacobian(q_ref))[2][arm.task_dim :].T
    reduced = z.T @ dp @ z
    lam = np.linalg.eigvalsh(0.5 * (reduced + reduced.T))
    assert kappa == pytest.approx(np.abs(lam).max(), rel=1e-3)
    assert lam.min() > 0  # a minimum of V on the task manifold

    law.step(q_ref, arm.tip_position(q_ref), DT)
    nd = gains["null_gain"] * DT * law.curvature
    assert law.null_scale == pytest.approx(min(1.0, 1.5 / nd), rel=1e-12)


def test_law_is_eq11_wherever_the_fixed_step_is_stable():
    # Example 1 as shipped (20 links, null_gain 1): the tip rises to the obstacles' channel in
    # the first 3 s with null_gain dt kappa < 1.5 (eq. 11 unchanged, bit for bit); in the
    # channel the links pass within a few cm of the charges and the fixed step is unstable
    # (null_gain dt kappa up to ~7), where the control acts.
    _, built = _example1(settle=True)
    arm, pot = built.arm, built.potential
    laws = [
        GradientProjection(arm, pot, null_gain=1.0, task_gain=10.0),
        GradientProjection(arm, pot, null_gain=1.0, task_gain=10.0, null_step_limit=None),
    ]
    qs = [built.q_init.copy(), built.q_init.copy()]
    for i in range(300):
        t = i * DT
        built.obstacles.update(t)
        target, velocity = built.reference(t)
        commands = [law.step(q, target, DT, velocity) for law, q in zip(laws, qs, strict=True)]
        assert DT * laws[0].curvature <= 1.5
        assert laws[0].null_scale == 1.0
        np.testing.assert_array_equal(commands[0], commands[1])
        qs = [arm.integrate(q, DT * c) for q, c in zip(qs, commands, strict=True)]
    unstable = 0
    for i in range(300, 800):  # in the channel: alpha < 1 exactly where the limit is exceeded
        t = i * DT
        built.obstacles.update(t)
        target, velocity = built.reference(t)
        laws[0].step(qs[0], target, DT, velocity)
        nd = DT * laws[0].curvature
        assert laws[0].null_scale == (1.0 if nd <= 1.5 else pytest.approx(1.5 / nd, rel=1e-12))
        unstable += nd > 2.0
        qs[0] = arm.integrate(qs[0], DT * laws[0].step(qs[0], target, DT, velocity))
    assert unstable > 100


def test_example1_rescaled_to_1000_links_settles():
    sc, _ = _example1(1000)
    built = build(sc)  # settle = true: raised "did not come to rest" before the step control
    arm, pot = built.arm, built.potential
    built.obstacles.update(0.0)
    target = built.reference(0.0)[0]
    law = GradientProjection(arm, pot, null_gain=1.0, task_gain=10.0)
    law.step(built.q_init, target, DT)
    assert law.rate < 1e-7  # at rest: eq. 11 commands nothing
    assert np.linalg.norm(arm.tip_position(built.q_init) - target) < 1e-8
    state = arm.kinematics(built.q_init)
    for _ in range(30):  # power iteration up to the stiffest null-space mode
        kappa = law.null_curvature(state)
    assert DT * kappa > 2.0  # where the fixed step is unstable ...

    fixed = GradientProjection(arm, pot, null_step_limit=None, null_gain=1.0, task_gain=10.0)
    q0 = arm.configuration(np.broadcast_to(np.asarray(sc.arm.initial, float), (arm.nv,)))
    *_, r, _, c = _flow(fixed, arm, pot, q0, target, DT, 300)
    assert r[-50:].min() > 0.1  # ... and locks into a period-2 oscillation
    assert _cosines(c[-50:]).max() < -0.99


def test_settle_still_fails_where_rest_is_impossible():
    arm = Arm.planar(10, 0.5)  # 5 m long
    potential = StiffnessPotential(1.0, np.zeros(10), arm)
    q = arm.configuration(np.full(10, 0.1))
    with pytest.raises(ScenarioError, match=r"did not come to rest within 2\.0 s"):
        _settle(arm, potential, np.array([0.0, 30.0]), q, DT, ControllerSpec(), max_seconds=2.0)


def test_qp_controller_takes_the_same_controlled_null_step(stiff_case):
    from hrqp.qp import QPController

    arm, pot, _, target, gains, q_ref = stiff_case
    gp = GradientProjection(arm, pot, **gains)
    qp = QPController(arm, pot, "clarabel", limits=[], **gains)
    q = arm.integrate(q_ref, np.full(arm.nv, 1e-3))
    for _ in range(20):
        expected = gp.step(q, target, DT)
        got = qp.step(q, target, DT)
        assert qp.null_scale == pytest.approx(gp.null_scale, rel=1e-9)
        np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-8)
        q = arm.integrate(q, DT * got)
    assert gp.null_scale < 1.0  # the control was acting


@pytest.mark.parametrize("kind", ["planar", "snake"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_skipped_probe_commands_what_probing_every_tick_does(kind, seed):
    """On seeded clutter (static and moving obstacles, a target swept out of reach and back),
    the ticks on which the step control reused a recent probe command what probing every tick
    commands wherever that confirms ``alpha = 1``: all but a few in a hundred (where the
    curvature grew faster than its scaling, which the every-tick probe then lags as well);
    where the step is limited, a skipped tick's null step is never longer than the probing
    one's, and the skipped ticks' flow is stable (``alpha null_gain dt kappa < 2``) on every
    one."""
    from hrqp.audit import clutter_scene

    scene = clutter_scene(kind, 20, seed)
    arm, potential = scene.arm, scene.potential
    skipping = GradientProjection(arm, potential, task_gain=10.0)
    every = GradientProjection(arm, potential, task_gain=10.0)
    every.control.probe_every = 1
    moving = list(scene.obstacles)[::2]
    homes = [o.position.copy() if hasattr(o, "position") else None for o in moving]
    q, x0 = scene.q0.copy(), arm.tip_position(scene.q0)
    skipped, limited, differ = 0, 0, 0
    for i in range(300):
        t = i * DT
        for o, home in zip(moving, homes, strict=True):
            if home is not None:
                o.position = home + 0.1 * np.sin(2.0 * t) * np.ones(arm.task_dim)
        reach = 3.0 if i < 150 else 12.0  # the second half asks for more than the arm's 10 m
        target = x0 + reach * np.array([np.cos(0.5 * t) - 1.0, np.sin(0.5 * t), 0.0][: len(x0)])
        expected = every.step(q, target, DT)
        got = skipping.step(q, target, DT)
        assert every.control.probed
        if not skipping.control.probed:
            skipped += 1
            assert DT * skipping.null_scale * every.curvature < 2.0  # stable
            if skipping.null_scale < 1.0:  # limited: never a longer null step than probing's
                assert skipping.null_scale <= every.null_scale * (1.0 + 1e-12)
                limited += 1
            elif every.null_scale == 1.0:
                np.testing.assert_array_equal(got, expected)
            else:
                differ += 1
        q = arm.integrate(q, DT * expected)
    assert skipped - limited > 30  # the rule did spare probes where alpha = 1 ...
    assert differ <= 0.03 * skipped  # ... and almost always where a probe confirms it


def _far_obstacle_law(null_gain: float = 1.0):
    from hrqp.electric import ElectricPotential
    from hrqp.obstacles import ObstacleSet, PointCharge

    arm = Arm.planar(10, 0.5)
    q = arm.configuration(np.full(10, 0.1))
    far = PointCharge(arm.points(q)[5] + np.array([0.0, 2.0]), 1.0)
    potential = StiffnessPotential(1.0, np.zeros(10), arm) + ElectricPotential(
        arm, ObstacleSet([far]), k=0.01
    )
    return GradientProjection(arm, potential, null_gain=null_gain), q, far


@pytest.mark.parametrize("below", [1.2, 2.5, 10.0])
def test_a_probe_serves_longer_the_farther_its_curvature_is_below_the_margin(below):
    """``probe_every - 1`` skipped ticks near the margin, ``m`` times as many where
    ``null_gain dt kappa`` is ``m`` times below it, at most ``MAX_STRETCH`` times."""
    from hrqp.laws import MAX_STRETCH

    law, q, _ = _far_obstacle_law()
    kappa = law.null_curvature(law.arm.kinematics(q))
    room = law.control.probe_margin * law.control.limit
    law, q, _ = _far_obstacle_law(null_gain=room / (below * DT * kappa))
    target = law.arm.tip_position(q)
    probes = []
    for _ in range(40):
        law.step(q, target, DT)
        probes.append(law.control.probed)
    skips = min(MAX_STRETCH, below) * (law.control.probe_every - 1)
    period = [True] + [False] * int(skips)
    # two probes that agree (a converged power iteration), then the period
    assert probes == ([True] + period * 40)[:40]


def test_a_probe_runs_when_the_links_close_in_and_when_it_ages():
    law, q, far = _far_obstacle_law()
    target = law.arm.tip_position(q)
    probes = []
    for _ in range(30):
        law.step(q, target, DT)
        probes.append(law.control.probed)
    # far below the margin: a probe at least every 1 + MAX_STRETCH (probe_every - 1) ticks
    assert probes == ([True] + ([True] + [False] * 12) * 3)[:30]
    # the obstacle comes 8 times closer: the last probe's kappa, scaled by 8^3, can no longer
    # vouch for alpha = 1, and the next tick probes
    far.position = law.arm.points(q)[5] + np.array([0.0, 0.25])
    law.step(q, target, DT)
    assert law.control.probed


def test_a_limited_step_spares_probes_at_the_probe_margin(stiff_case):
    """With ``spare_limited``, where the probe limits the step, its settled value spares
    ``probe_every - 1`` ticks, each at ``g dt alpha kappa = probe_margin limit`` on the value
    scaled to the tick; by default every limited tick probes."""
    arm, pot, _, target, gains, q_ref = stiff_case
    law = GradientProjection(arm, pot, **gains)
    control = law.control
    control.parallel, control.spare_limited = False, True  # in turn, sparing
    q = arm.integrate(q_ref, np.full(arm.nv, 2e-3))
    probes, last = [], math.nan
    for _ in range(40):
        q = arm.integrate(q, DT * law.step(q, target, DT))
        probes.append(control.probed)
        step = gains["null_gain"] * DT * law.curvature
        assert step > control.limit  # limited on every tick
        if control.probed:
            last = law.curvature
            assert law.null_scale == pytest.approx(control.limit / step, rel=1e-12)
        else:
            assert law.curvature >= last  # the value scaled up, never down
            room = control.probe_margin * control.limit
            assert law.null_scale == pytest.approx(room / step, rel=1e-12)
    start = probes.index(False)  # once two probes agree, the period
    period = [True] + [False] * (control.probe_every - 1)
    assert start <= 4
    assert probes[start - 1 :] == (period * 40)[: 41 - start]
    default = GradientProjection(arm, pot, **gains)
    default.control.parallel = False
    for _ in range(10):
        q = arm.integrate(q, DT * default.step(q, target, DT))
        assert default.control.probed


def test_the_second_thread_probes_only_where_the_tick_will(monkeypatch):
    """Where a probe's value spares the ticks after it (far below the margin), the second
    thread starts a probe for the ticks that probe (all but the first), none for a spared one."""
    from hrqp.laws import NullStepControl

    started = []
    kept = NullStepControl._kept_probe
    monkeypatch.setattr(
        NullStepControl, "_kept_probe", lambda self, *a: started.append(1) or kept(self, *a)
    )
    law, q, _ = _far_obstacle_law()
    law.control.parallel = True
    target = law.arm.tip_position(q)
    probed = 0
    for _ in range(40):
        q = law.arm.integrate(q, DT * law.step(q, target, DT))
        probed += law.control.probed
    assert probed < 10  # ticks were spared ...
    assert law.control.parallel_probes == probed - 1  # ... and every later probe ran beside
    assert len(started) == probed - 1  # ... with none started for a spared tick


def test_a_limited_step_beside_the_tick_probes_every_tick(stiff_case):
    """On the second thread a probe costs the tick little: a limited step keeps probing every
    tick there (the full null step), and the commands are those probing every tick in turn."""
    arm, pot, _, target, gains, q_ref = stiff_case
    beside = GradientProjection(arm, pot, **gains)
    beside.control.parallel, beside.control.spare_limited = True, True
    every = GradientProjection(arm, pot, **gains)
    every.control.parallel, every.control.probe_every = False, 1
    q = arm.integrate(q_ref, np.full(arm.nv, 2e-3))
    for _ in range(20):
        expected = every.step(q, target, DT)
        np.testing.assert_array_equal(beside.step(q, target, DT), expected)
        assert beside.control.probed
        q = arm.integrate(q, DT * expected)
    assert beside.control.parallel_probes == 19


@pytest.mark.parametrize("bad", [0, -1, 2.5, True, "10"])
def test_probe_every_must_be_a_positive_integer(bad):
    from hrqp.errors import ParameterError
    from hrqp.laws import NullStepControl

    arm = Arm.planar(4, 0.5)
    with pytest.raises(ParameterError, match="probe_every"):
        NullStepControl(arm, StiffnessPotential(1.0, np.zeros(4), arm), probe_every=bad)


def _commands(law, arm, q0, ticks):
    """Closed-loop commands of ``law`` (the tip pulled 0.3 m aside) and its step control's
    curvature estimates, one row per tick."""
    q, target, found = q0.copy(), arm.tip_position(q0), []
    target[1] += 0.3
    for _ in range(ticks):
        qdot = law.step(q, target, DT)
        found.append(np.append(qdot, law.curvature))
        q = arm.integrate(q, DT * qdot)
    return np.array(found)


@pytest.mark.parametrize("kind", ["planar", "snake"])
def test_the_probe_beside_the_tick_gives_the_same_commands_to_the_last_bit(kind):
    """The step control's probe evaluated on a second thread, beside the tick's own field
    (forced on at 40 links), against the same law probing in turn: the same commands, tick
    for tick, for gradient projection and the QP controller, among point and line obstacles."""
    from hrqp.audit import clutter_scene

    scene = clutter_scene(kind, 40, 3)
    for make in (
        lambda: GradientProjection(scene.arm, scene.potential, task_gain=10.0),
        scene.controller,
    ):
        found = {}
        for parallel in (False, True):
            law = make()
            law.control.parallel = parallel
            found[parallel] = _commands(law, scene.arm, scene.q0, 80)
        assert law.control.parallel_probes >= 5  # the second thread served about half
        np.testing.assert_array_equal(found[True], found[False])


def test_the_probe_goes_to_a_second_thread_where_its_evaluation_is_long():
    from hrqp.laws import PARALLEL_PROBE_SECONDS, NullStepControl

    arm = Arm.planar(8, 0.5)
    control = NullStepControl(arm, StiffnessPotential(1.0, np.zeros(8), arm))
    assert control.parallel is None  # automatic: by the last probe's time
    for seconds, expect in ((0.5 * PARALLEL_PROBE_SECONDS, False), (PARALLEL_PROBE_SECONDS, True)):
        control.probe_seconds = seconds
        assert control.in_parallel() is expect
    control.parallel = False
    assert not control.in_parallel()
    unsafe = StiffnessPotential(1.0, np.zeros(8), arm)
    unsafe.thread_safe = False  # a potential that does not declare it is never shared
    assert not NullStepControl(arm, unsafe, parallel=True).in_parallel()


def test_a_probe_that_waits_is_not_taken_for_a_long_one(monkeypatch):
    """The probe's time is its thread's CPU time: one that waits (for the GIL beside a busy
    tick, or for a CPU the machine gave to other work; here a sleep) does not move the next
    probe to the second thread, which then never measures it short again."""
    import time

    law, q, _ = _far_obstacle_law()
    potential = law.control.potential
    gradient = potential.gradient
    monkeypatch.setattr(potential, "gradient", lambda state: time.sleep(0.002) or gradient(state))
    law.null_curvature(law.arm.kinematics(q))
    assert law.control.probe_seconds < 1e-3  # the 2 ms asleep not counted
    assert not law.control.in_parallel()


def test_a_law_probing_on_a_second_thread_can_be_pickled_and_forked():
    """The second thread does not travel: a pickled copy and a forked child start their own
    (the parent's thread is gone in a fork, and its pending probe never completes)."""
    import multiprocessing
    import pickle

    from hrqp.audit import clutter_scene

    scene = clutter_scene("planar", 40, 3)
    law = GradientProjection(scene.arm, scene.potential, task_gain=10.0)
    law.control.parallel = True
    ticks = _commands(law, scene.arm, scene.q0, 30)
    assert law.control.parallel_probes > 0
    copy = pickle.loads(pickle.dumps(law))
    q = scene.q0 + 0.01
    np.testing.assert_array_equal(
        copy.step(q, scene.arm.tip_position(q), DT), law.step(q, scene.arm.tip_position(q), DT)
    )
    child = multiprocessing.get_context("fork").Process(
        target=_commands, args=(law, scene.arm, scene.q0, 30)
    )
    child.start()
    child.join(timeout=30)
    if child.is_alive():  # hung on the parent's thread
        child.kill()
    assert child.exitcode == 0
    assert ticks.shape == (30, law.arm.nv + 1)


@pytest.mark.parametrize("name", ["parallel", "spare_limited"])
@pytest.mark.parametrize("bad", [1, "yes", 0.5])
def test_the_step_controls_switches_must_be_true_or_false(name, bad):
    """``parallel`` (also ``None``) and ``spare_limited`` take booleans only."""
    from hrqp.errors import InputTypeError
    from hrqp.laws import NullStepControl

    arm = Arm.planar(4, 0.5)
    with pytest.raises(InputTypeError, match=name):
        NullStepControl(arm, StiffnessPotential(1.0, np.zeros(4), arm), **{name: bad})
