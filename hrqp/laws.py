"""Redundancy-resolution laws of the paper's section 2, behind one contract.

Every law answers ``step(q, target, dt, target_velocity=None)`` with the joint velocity command
``qdot`` ``(nv,)``. The commanded task velocity closes the loop on the tip position,

    xdot = target_velocity + task_gain (target - f(q)),

so tracking error does not accumulate under discrete integration.

The pseudo-inverse is always taken through the small ``task_dim x task_dim`` system ``J J^T``
(never an ``nv x nv`` matrix), damped only near singularities:
``J+ = J^T (J J^T + mu^2 I)^-1`` with ``mu^2 = mu_max^2 (1 - (sigma_min/eps)^2)`` when the smallest
singular value ``sigma_min`` falls below ``eps`` and ``mu = 0`` otherwise.
"""

from __future__ import annotations

import math
import os
import time
from abc import ABC, abstractmethod
from concurrent.futures import Future, ThreadPoolExecutor
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp._validation import all_finite, as_vector, integer, positive, real_number
from hrqp.arm import Arm
from hrqp.errors import InputTypeError, NonFiniteError, ParameterError, ShapeError
from hrqp.kinematics import ChainState
from hrqp.potentials import Potential
from hrqp.pseudoinverse import (
    damped_gram_solve,
    gradient_projection_terms,
    null_project,
    null_split,
    probe_direction,
    probe_response,
)

FloatArray = NDArray[np.float64]

_REAL = (int, float)  # exact types: a bool or a string is refused by ``positive``

__all__ = [
    "GradientProjection",
    "ImpedanceExtrapolation",
    "NullSpaceLaw",
    "NullStepControl",
    "PseudoInverse",
    "ResolutionLaw",
    "damped_gram_solve",
    "kkt_step",
]


class ResolutionLaw(ABC):
    """Common machinery of the laws: input checks and the closed-loop task velocity.

    Parameters
    ----------
    arm
        The arm.
    task_gain
        Proportional gain on the tip position error (1/s).
    singular_eps
        Smallest singular value of ``J`` (m/rad) below which the inverse is damped.
    damping
        Damping ``mu_max`` at a singularity (m/rad).
    max_point_step
        Step control: the most any chain point may move in one tick (m); ``None`` for no cap.
    clearance_fraction
        Step control near obstacles: no chain point moves more than this fraction of the current
        distance from the links to the obstacles' charges in one tick, so a discrete tick cannot
        carry a link through an obstacle that the continuous field would repel (line charges are
        no barrier). Applies when the law's potential has a singular set (an electric field);
        ``None`` disables it.

    Notes
    -----
    The step control scales the whole command ``qdot`` by one factor, so its direction (and the
    task/null-space split) is kept; the tick is just shorter in effect.
    """

    potential: Potential | None = None

    def __init__(
        self,
        arm: Arm,
        *,
        task_gain: float = 10.0,
        singular_eps: float = 1e-3,
        damping: float = 1e-2,
        max_point_step: float | None = None,
        clearance_fraction: float | None = 0.5,
    ) -> None:
        self.arm = arm
        self.task_gain = positive(task_gain, "task_gain", allow_zero=True)
        self.singular_eps = positive(singular_eps, "singular_eps")
        self.damping = positive(damping, "damping", allow_zero=True)
        self.max_point_step = (
            math.inf if max_point_step is None else positive(max_point_step, "max_point_step")
        )
        self.clearance_fraction = (
            None
            if clearance_fraction is None
            else positive(clearance_fraction, "clearance_fraction")
        )
        self._m = arm.task_dim
        self._travel_state: ChainState | None = None  # the state _travel was found for
        self._travel = math.inf

    def task_velocity(
        self, state: ChainState, target: ArrayLike, target_velocity: ArrayLike | None
    ) -> FloatArray:
        """``xdot = target_velocity + task_gain (target - x)`` (m/s)."""
        xdot = self.task_gain * (as_vector(target, self._m, "target") - state.tip_position)
        if target_velocity is not None:
            xdot += as_vector(target_velocity, self._m, "target_velocity")
        return xdot

    def step(
        self,
        q: ArrayLike,
        target: ArrayLike,
        dt: float,
        target_velocity: ArrayLike | None = None,
    ) -> FloatArray:
        """Joint velocity command ``qdot`` ``(nv,)`` (rad/s) for one control tick of ``dt`` s.

        Raises
        ------
        ShapeError, NonFiniteError, InputTypeError
            ``q``, ``target`` or ``target_velocity`` has the wrong shape, holds NaN/inf or is
            not real numbers.
        ParameterError
            ``dt`` is not a finite positive number.
        NonFiniteError
            The command itself overflowed (huge gains or stiffness): no NaN/inf command is
            ever returned.
        """
        if not (type(dt) in _REAL and 0.0 < dt < math.inf):
            dt = positive(dt, "dt")
        state = self.arm.kinematics(q)
        qdot = self.command(state, self.task_velocity(state, target, target_velocity), dt)
        qdot = self.limit_step(state, qdot, dt)
        if not all_finite(qdot):
            raise NonFiniteError(
                f"{type(self).__name__} computed a command that is not finite (a gain, the "
                "stiffness or the field overflowed, or an obstacle state holds NaN/inf)"
            )
        return qdot

    def limit_step(self, state: ChainState, qdot: FloatArray, dt: float) -> FloatArray:
        """Scale ``qdot`` so that no chain point moves farther than allowed in one tick."""
        room = self.step_room(state, qdot, dt)
        return qdot if not room < 1.0 else qdot * room  # as min(1, room): NaN keeps qdot

    def step_room(self, state: ChainState, qdot: FloatArray, dt: float) -> float:
        """How many times the step ``dt qdot`` fits in the travel allowed (``inf``: no cap).

        The travel allowed is ``max_point_step`` and ``clearance_fraction`` times the distance
        from the links to the potential's singular set (the obstacles' charges); the travel is
        the fastest chain point's.
        """
        allowed = self._allowed_travel(state)
        if allowed == math.inf:
            return math.inf
        travel = state.max_point_speed(qdot) * dt
        return allowed / travel if travel > 0.0 else math.inf

    def _allowed_travel(self, state: ChainState) -> float:
        """The travel allowed at ``state`` (m), kept for the state's further steps."""
        if state is self._travel_state:
            return self._travel
        allowed = self.max_point_step
        if self.clearance_fraction is not None and self.potential is not None:
            distance = self._singular_distance(state)
            if distance < math.inf:
                allowed = min(allowed, self.clearance_fraction * distance)
        self._travel_state, self._travel = state, allowed
        return allowed

    def _singular_distance(self, state: ChainState) -> float:
        """The potential's singular distance at ``state`` (m)."""
        return self.potential.singular_distance(state)

    @abstractmethod
    def command(self, state: ChainState, xdot: FloatArray, dt: float) -> FloatArray:
        """Joint velocity for the task velocity ``xdot`` at ``state``."""


class PseudoInverse(ResolutionLaw):
    """The baseline ``qdot = J+ xdot`` (eq. 8 per unit time): minimum-norm, not repeatable."""

    def command(self, state: ChainState, xdot: FloatArray, dt: float) -> FloatArray:
        """``J+ xdot``."""
        jac = state.tip_jacobian()
        return jac.T @ damped_gram_solve(jac, xdot, self.singular_eps, self.damping)


class NullStepControl:
    """Null-space step control: keeps the discrete null-space flow of eq. 11 stable.

    Under explicit Euler at ``dt`` the projected gradient ``p = (I - J+ J) grad V`` evolves as
    ``p <- (I - g dt A) p`` (``g`` the null-space gain, ``A = P (H - Gamma) P`` the reduced Hessian,
    ``H`` the Hessian of ``V``, ``Gamma = sum_i lambda_i d^2 f_i/dq^2``), so the flow is stable
    only while ``g dt lambda_max(A) < 2``. The electric field's joint-space curvature grows with
    the number of links (moving joint ``j`` swings every link beyond it; ``lambda_max ~ 320`` for
    Example 1 rescaled to 1000 links, against ``2 / (g dt) = 200`` at ``dt = 0.01``), so a fixed
    gain that is fine at 20 links falls into a period-2 oscillation at 1000.

    Each tick estimates ``kappa ~ |lambda|_max(A)`` with one extra gradient evaluation:
    ``w = (p(q + eps u) - p(q)) / eps`` along a unit null-space direction ``u``,
    ``kappa = |P w|``, ``u <- P w / |P w|`` for the next tick (one warm-started power-iteration
    step per tick, so ``kappa`` tracks the stiffest null-space mode as the arm moves; the first
    tick probes along ``p`` itself; ``eps`` moves no chain point more than 1 um). The tick's gain
    is then scaled by

        alpha = min(1, limit / (g dt kappa)).

    The default ``limit = 1.5`` leaves a 25 % margin below 2 and contracts every null-space mode
    by at least a factor 2 per tick. Where ``alpha = 1`` the command is eq. 11 exactly, so the
    equilibria are those of eq. 11; only the speed of convergence to them changes. The probe
    reads ``V`` at the current instant, so a moving field is not mistaken for curvature.

    The probe is skipped while its last value shows that ``alpha = 1`` with room to spare: its
    ``kappa``, scaled up by ``(d_probe / d)^3`` when the links came closer to the potential's
    singular set (``d``: :meth:`~hrqp.potentials.Potential.singular_distance`; an inverse-
    distance field's second derivatives grow at most that fast), is used as long as
    ``g dt kappa <= probe_margin limit`` for ``probe_every - 1`` ticks after the probe, and for
    ``m`` times as many where ``g dt kappa`` is ``m`` times below that margin (at most
    :data:`MAX_STRETCH` times: a curvature far from the limit has as many times farther to
    grow before a skipped tick could go unstable).
    The task's part of the curvature (``Gamma``) is scaled the same way, by the growth of the
    task-space force ``|lambda|`` and of ``1 / sigma_min(J)^2``; and only a probe that agreed
    within :data:`SETTLED` with the one before it (a converged power iteration) spares any.
    Those ticks take ``alpha = 1`` (eq. 11 exactly), which a probe would confirm unless the
    curvature grew more than ``1 / probe_margin`` times (twice by default) beyond that scaling
    within ``probe_every`` ticks, and which stays stable unless it grew
    ``2 / (probe_margin limit)`` times (2.7). Where the step is near its limit
    (``probe_margin limit < g dt kappa <= limit``: a probe may find ``alpha = 1``) the probe
    runs every tick, and by default also where the last probe limited the step
    (``g dt kappa > limit``). With ``spare_limited``, where the probe runs in turn (not on the
    second thread below, where it costs the tick little), a limited probe's scaled value
    spares the next ``probe_every - 1`` ticks with the same guarantee: a spared tick takes
    ``alpha = min(1, probe_margin limit / (g dt kappa))``, so ``g dt alpha kappa`` stays at
    the skipped ticks' ``probe_margin limit`` (0.75: stable unless the curvature grew 2.7
    times beyond the scaling; the stiffest mode contracts by about 4 on such a tick, the
    slowest modes at half the probing ticks' speed). (The probe itself lags a curvature that
    grows that fast: one power-iteration step per probe.)

    Where the probe's field evaluation is long (the last one took :data:`PARALLEL_PROBE_SECONDS`
    of CPU time or more: long chains among many obstacles; a thread-safe potential, more than
    one CPU) it runs on a second thread beside the tick's own, on the ticks that the last one's
    value will not spare as far as it can tell before the tick's own distances are known: the
    probe's direction is the last one's projected onto the null space, known before the tick's
    gradient (:meth:`prepare`). The probe reads the same state and direction as in turn, so
    its estimate is the same to the last bit, and so is the command (with ``spare_limited``,
    but on the limited ticks that a probe in turn spares: here they probe); a probe the tick
    then spares is left unused.

    Parameters
    ----------
    arm, potential
        The chain and ``V``.
    limit
        Largest ``g dt kappa`` one tick may take.
    singular_eps, damping
        The law's pseudo-inverse damping (see :func:`damped_gram_solve`).
    probe_every
        A probe runs at least once in this many ticks while ``g dt kappa`` is near
        ``probe_margin limit``; far below it, in up to :data:`MAX_STRETCH` times as many
        skipped ticks (1: every tick).
    probe_margin
        Fraction of ``limit`` below which a recent probe's value spares the next probe.
    parallel
        Whether the probe's field evaluation runs on a second thread (``None``: where it is
        long and there is more than one CPU, as above, and here instead where the second
        thread has not started on it when the tick needs it; ``True``: always, waiting for
        it; never for a potential that is not thread-safe).
    spare_limited
        Whether a probe that limited the step spares the next ticks' probes (in turn only, at
        ``probe_margin limit``, as above). Off by default: it halves the spared ticks' null
        step in the limited regime, which is where the obstacles are near, and so slows the
        avoidance there (Example 1 tracks worse with it); on, a long chain among obstacles
        probes on a quarter of its limited ticks (the figures: docs/qp.md).
    """

    def __init__(
        self,
        arm: Arm,
        potential: Potential,
        limit: float = 1.5,
        *,
        singular_eps: float = 1e-3,
        damping: float = 1e-2,
        probe_every: int = 4,
        probe_margin: float = 0.5,
        parallel: bool | None = None,
        spare_limited: bool = False,
    ) -> None:
        self.arm = arm
        self.potential = potential
        self.limit = positive(limit, "null_step_limit")
        self.singular_eps, self.damping = singular_eps, damping
        self.probe_every = integer(probe_every, "probe_every", 1)
        self.probe_margin = positive(probe_margin, "probe_margin")
        if parallel is not None and not isinstance(parallel, bool):
            raise InputTypeError(f"parallel must be True, False or None, got {parallel!r}")
        self.parallel = parallel
        if not isinstance(spare_limited, bool):
            raise InputTypeError(f"spare_limited must be True or False, got {spare_limited!r}")
        self.spare_limited = spare_limited
        self._cpus = os.cpu_count() or 1
        self.probe_seconds = 0.0
        """The CPU time the last probe's kinematics and field evaluation took (s)."""
        self._worker: ThreadPoolExecutor | None = None
        self._worker_pid = 0  # the process the worker thread runs in (a forked child has none)
        self._pending: _PendingProbe | None = None
        self.parallel_probes = 0
        """How many probes took their field evaluation from the second thread."""
        self.curvature = math.nan
        self.probed = False
        """Whether the last :meth:`scale` ran the probe (``False``: a recent value served)."""
        self._gain_dt = math.nan  # the last tick's g dt: whether the next will probe (prepare)
        self._probe: FloatArray | None = None
        self._last = _Probe(math.nan, math.inf, 0.0, 0.0, probe_every)
        self._distance_state: ChainState | None = None
        self._distance = math.inf

    def reset(self) -> None:
        """Forget the warm-started probe direction and the last probe's value."""
        self._take_pending(None)
        self._probe = None
        self._last = _Probe(math.nan, math.inf, 0.0, 0.0, self.probe_every)
        self._gain_dt = math.nan
        self.curvature = math.nan

    def singular_distance(self, state: ChainState) -> float:
        """The potential's :meth:`~hrqp.potentials.Potential.singular_distance`, kept per state."""
        if state is not self._distance_state:
            self._distance_state = state
            self._distance = self.potential.singular_distance(state)
        return self._distance

    def project(self, jac: FloatArray, v: FloatArray) -> FloatArray:
        """``(I - J+ J) v`` with the law's damped pseudo-inverse."""
        return null_project(jac, v, self.singular_eps, self.damping)

    def estimate(self, state: ChainState, p: FloatArray | None = None) -> float:
        """``kappa``: one power-iteration step on the reduced Hessian at ``state``.

        ``p`` is the projected gradient at ``state`` when the caller has it. Returns 0 where
        there is no null-space direction to probe.
        """
        jac = state.tip_jacobian()
        if p is None:
            p = self.project(jac, self.potential.gradient(state))
        # the last direction, if it is still in the null space, else p
        previous = _NO_DIRECTION if self._probe is None else self._probe
        step = self._probe_step(state, jac, previous, p)
        pending = self._take_pending(state)
        if step is None:
            return 0.0
        u, eps = step
        # chosen by time, a probe that the second thread has not started on (the machine's
        # other work took its CPU) would only be waited for: it is evaluated here instead
        found = None
        if pending is not None and (self.parallel or not pending.probe.cancel()):
            found = pending.probe.result()
        if found is not None and np.array_equal(found[0], u):
            _, probe, gradient, self.probe_seconds = found
            self.parallel_probes += 1
        else:
            probe, gradient, self.probe_seconds = self._probe_at(state, eps * u)
        w, kappa = probe_response(
            jac, probe.tip_jacobian(), gradient, p, eps, self.singular_eps, self.damping
        )
        self._probe = w / kappa if kappa > 0.0 else u
        return kappa

    def prepare(self, state: ChainState) -> None:
        """Start the probe's field evaluation on a second thread, where it will likely run.

        Where the tick will likely probe (and :meth:`in_parallel`), the direction is the last
        probe's projected onto the null space at ``state`` (:func:`probe_direction` takes it
        whenever that keeps a squared norm above ``1e-6``, whatever the gradient): the probe's
        state is known before the gradient at ``state``. Call before the tick's own gradient,
        after the state's tip Jacobian (the second thread reads it).
        """
        self._take_pending(None)
        if self._probe is None or not self.in_parallel():
            return
        # as far as the tick before can tell (this state's distances are not known yet)
        if self._serves(self._last, self._last.kappa, self._gain_dt):
            return
        if self._worker_pid != os.getpid():  # none yet, or the parent's, gone in a fork
            self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hrqp-probe")
            self._worker_pid = os.getpid()
        probe = self._worker.submit(self._kept_probe, state, self._probe)
        self._pending = _PendingProbe(state, probe)

    def _kept_probe(
        self, state: ChainState, previous: FloatArray
    ) -> tuple[FloatArray, ChainState, FloatArray, float] | None:
        """The probe along ``previous`` kept in the null space (on the second thread).

        Its unit direction, then :meth:`_probe_at`'s state, gradient and time; ``None`` where
        the kept direction is too short to be taken whatever the gradient (the tick then
        probes along its own).
        """
        jac = state.tip_jacobian()
        unknown = np.zeros(jac.shape[1])  # the gradient's part: only the kept direction starts
        step = self._probe_step(state, jac, previous, unknown)
        if step is None:
            return None
        u, eps = step
        probe, gradient, seconds = self._probe_at(state, eps * u)
        probe.tip_jacobian()  # cached in the probe's state, for the tick's response
        return u, probe, gradient, seconds

    def __getstate__(self) -> dict:
        """Pickled without the second thread (a copy starts its own)."""
        state = self.__dict__.copy()
        state.update(_worker=None, _worker_pid=0, _pending=None)
        return state

    def in_parallel(self) -> bool:
        """Whether the next probe's field evaluation goes to the second thread."""
        if not self.potential.thread_safe:
            return False
        if self.parallel is None:
            return self._cpus > 1 and self.probe_seconds >= PARALLEL_PROBE_SECONDS
        return bool(self.parallel)

    def _probe_step(
        self, state: ChainState, jac: FloatArray, previous: FloatArray, p: FloatArray
    ) -> tuple[FloatArray, float] | None:
        """The probe's unit direction and its length ``eps`` (rad); ``None`` where none.

        The direction is :func:`probe_direction`'s; ``eps`` moves no chain point more than 1 um.
        """
        u = probe_direction(jac, previous, p, self.singular_eps, self.damping)
        if not u.size:
            return None
        speed = state.max_point_speed(u)
        return (u, 1e-6 / speed) if speed > 0.0 else None

    def _probe_at(
        self, state: ChainState, step: FloatArray
    ) -> tuple[ChainState, FloatArray, float]:
        """The probe's chain state ``step`` (rad) from ``state``, the gradient there, the time.

        The time is the running thread's CPU time: on the second thread the waits for the GIL
        (and, either way, for a CPU the machine gave to other work) would make a short probe
        look long, and keep it there.
        """
        start = time.thread_time()
        probe = self.arm.advance(state, step)
        return probe, self.potential.gradient(probe), time.thread_time() - start

    def _take_pending(self, state: ChainState | None) -> _PendingProbe | None:
        """The probe started for ``state``, if any; any other is waited for and dropped."""
        pending, self._pending = self._pending, None
        if pending is None or self._worker_pid != os.getpid():  # a fork's copy never completes
            return None
        if pending.state is state:
            return pending
        pending.probe.exception()  # waits; an error of a probe not taken is not the tick's
        return None

    def split(self, jac: FloatArray, grad: FloatArray) -> NullSplit:
        """The gradient's null-space part, the task-space force balancing it, ``sigma_min^2``."""
        return NullSplit(*null_split(jac, grad, self.singular_eps, self.damping))

    def scale(self, state: ChainState, split: NullSplit, gain: float, dt: float) -> float:
        """``alpha`` for this tick (and ``self.curvature``), given :meth:`split` at ``state``."""
        now = _Probe(math.nan, self.singular_distance(state), _norm(split.force), split.sigma2, 0)
        kappa = self._recent(now, gain * dt)
        self.probed = kappa is None
        bound = self.probe_margin * self.limit  # a skipped tick's: room for the value's age
        if kappa is None:
            kappa = self.estimate(state, split.p)
            settled = abs(kappa - self._last.kappa) <= SETTLED * kappa  # False after a NaN
            self._last = _Probe(kappa, now.distance, now.force, now.sigma2, 0, settled)
            bound = self.limit
        self._gain_dt = gain * dt
        self.curvature = kappa
        step = gain * dt * kappa
        return 1.0 if step <= bound else bound / step

    def _recent(self, now: _Probe, gain_dt: float) -> float | None:
        """The last probe's ``kappa`` scaled to ``now``, where it spares a probe (else None).

        The field's part of the curvature grows as the links close in (``(d_probe / d)^3``);
        the task's part (``Gamma``, eq. 7) with the task-space force ``|lambda|`` and as the
        Jacobian nears a singularity (``sigma_probe^2 / sigma^2``).
        """
        last = self._last
        kappa = last.kappa
        # grown closer, larger or nearer singular: scaled up
        if now.distance < last.distance:
            kappa *= _growth(last.distance, now.distance, 3)
        if last.force < now.force:
            kappa *= _growth(now.force, last.force, 1)
        if now.sigma2 < last.sigma2:
            kappa *= _growth(last.sigma2, now.sigma2, 1)
        if not self._serves(last, kappa, gain_dt):
            return None
        self._last = _Probe(last.kappa, last.distance, last.force, last.sigma2, last.age + 1, True)
        return kappa

    def _serves(self, last: _Probe, kappa: float, gain_dt: float) -> bool:
        """Whether ``last``, its ``kappa`` scaled to now, spares one more tick's probe."""
        skips = self.probe_every - 1  # ticks a value near the margin serves
        if last.age + 1 > MAX_STRETCH * skips or not last.settled:
            return False
        room = self.probe_margin * self.limit
        step = gain_dt * kappa
        if step <= room:
            # room / (g dt kappa) times below the margin, the value serves as many times longer
            return step * (last.age + 1) <= room * skips
        # limited: a probe would give alpha < 1 as well (near the limit it may confirm
        # alpha = 1); a probe beside the tick costs it little, and keeps the full null step
        limited = gain_dt * last.kappa > self.limit
        return self.spare_limited and limited and last.age < skips and not self.in_parallel()


class NullSplit(NamedTuple):
    """A gradient split by the task (:func:`hrqp.pseudoinverse.null_split`)."""

    p: FloatArray
    """``(I - J+ J) grad V``, the null-space part."""
    force: FloatArray
    """``lambda = (J J^T + mu^2 I)^-1 J grad V``, the task-space force."""
    sigma2: float
    """``sigma_min(J)^2``."""


class _Probe(NamedTuple):
    """A probe's ``kappa`` and the state's singular distance (m), ``|lambda|``, ``sigma_min^2``.

    ``settled``: the probe agreed with the one before it (the power iteration has converged).
    """

    kappa: float
    distance: float
    force: float
    sigma2: float
    age: int
    settled: bool = False


class _PendingProbe(NamedTuple):
    """A probe started by :meth:`NullStepControl.prepare`, being computed on the second thread.

    For ``state``; ``probe`` gives :meth:`NullStepControl._kept_probe`'s direction, chain
    state, gradient and time (or ``None``).
    """

    state: ChainState
    probe: Future


SETTLED = 0.1
"""Relative change between two probes below which the power iteration counts as converged."""

PARALLEL_PROBE_SECONDS = 3e-4
"""A probe whose kinematics and field evaluation took this much CPU time (s) or more moves the
next to a second thread. Measured here: a 1000-link chain among 12 or 50 obstacles gains (a probe
of 0.4 to 1.3 ms mostly hidden), 100 to 300 links among 12 to 18 lose (a probe of 0.05 to
0.2 ms costs less than the handover between the threads)."""

MAX_STRETCH = 4
"""A probe's value far below the margin spares at most this many times ``probe_every - 1``."""


_NO_DIRECTION = np.empty(0)


def _growth(then: float, current: float, power: int) -> float:
    """``(then / current)^power`` for ``current < then``, infinite at zero."""
    return (then / current) ** power if current > 0.0 else math.inf


def _norm(v: FloatArray) -> float:
    return math.sqrt(v.dot(v))  # the bits of float(v @ v), at half the cost


def make_null_step_control(law: ResolutionLaw, limit: float | str | None) -> NullStepControl | None:
    """The step control a law asked for: ``"auto"`` turns it on for potentials that need it.

    ``"auto"`` enables it when the potential reports :attr:`~hrqp.potentials.Potential.stiff`
    (an electric field, whose curvature is unbounded near its charges); a pure stiffness
    potential has the constant curvature ``K``, for which the caller picks ``null_gain`` (stable
    while ``null_gain dt lambda_max(K) < 2``). A number enables it with that limit; ``None``
    gives the literal eq. 11.
    """
    if isinstance(limit, str):
        if limit != "auto":
            raise ParameterError(f"null_step_limit must be 'auto', None or a number, got {limit!r}")
        if not law.potential.stiff:
            return None
        limit = 1.5
    if limit is None:
        return None
    return NullStepControl(
        law.arm,
        law.potential,
        real_number(limit, "null_step_limit"),
        singular_eps=law.singular_eps,
        damping=law.damping,
    )


class NullSpaceLaw(ResolutionLaw):
    """A law whose potential acts in the task's null space, with its null-space step control.

    Shared by :class:`GradientProjection` and :class:`~hrqp.qp.QPController`: both move
    ``-null_gain grad V`` in the null space and both need :class:`NullStepControl`.

    Parameters
    ----------
    arm
        The arm.
    potential
        ``V`` (stiffness, electric field or their sum).
    null_gain
        Gain on the projected gradient (rad/s per N m).
    null_step_limit
        Null-space step control (:class:`NullStepControl`): the largest ``null_gain dt kappa``
        one tick may take, ``kappa`` the null-space curvature of ``V``. ``"auto"`` (default):
        1.5 for potentials whose curvature is unbounded (electric fields), off for a pure
        stiffness; ``None``: no control, no curvature probe.
    **kwargs
        ``task_gain``, ``singular_eps``, ``damping``, ``max_point_step``,
        ``clearance_fraction`` of :class:`ResolutionLaw`.

    Attributes
    ----------
    null_scale
        The factor ``alpha`` (in ``(0, 1]``) applied to ``null_gain`` at the last tick.
    """

    def __init__(
        self,
        arm: Arm,
        potential: Potential,
        *,
        null_gain: float = 1.0,
        null_step_limit: float | str | None = "auto",
        **kwargs: float,
    ) -> None:
        super().__init__(arm, **kwargs)
        if potential.nv != arm.nv:
            raise ShapeError(f"potential has nv={potential.nv}, arm has nv={arm.nv}")
        self.potential = potential
        self.null_gain = positive(null_gain, "null_gain", allow_zero=True)
        self.control = make_null_step_control(self, null_step_limit)
        self.null_step_limit = None if self.control is None else self.control.limit
        self.null_scale = 1.0

    @property
    def curvature(self) -> float:
        """The null-space curvature estimate ``kappa`` of the last tick; NaN when none ran."""
        return math.nan if self.control is None else self.control.curvature

    def _singular_distance(self, state: ChainState) -> float:
        """The step control's (one evaluation a state serves both)."""
        if self.control is None:
            return self.potential.singular_distance(state)
        return self.control.singular_distance(state)

    def reset(self) -> None:
        """Forget the warm-started curvature probe direction."""
        if self.control is not None:
            self.control.reset()
        self.null_scale = 1.0

    def _gradient(self, state: ChainState) -> FloatArray:
        """``grad V`` at ``state``, the step control's probe started beside it (if it can be)."""
        if self.control is not None:
            self.control.prepare(state)
        return self.potential.gradient(state)


class GradientProjection(NullSpaceLaw):
    """Gradient projection, eq. 11: ``qdot = J+ xdot - null_gain (I - J+ J) grad V``.

    This is the paper's *unconstrained* law, by design: it ignores the joint position, speed
    and acceleration limits (on random scenes it overshoots position limits by radians) and has
    no hard clearance; the electric field only repels. Use :class:`~hrqp.qp.QPController` for
    limits and a guaranteed clearance; it equals this law whenever no limit is active.

    Parameters
    ----------
    arm
        The arm.
    potential
        ``V`` (stiffness, electric field or their sum).
    null_gain
        Gain on the projected gradient (rad/s per N m).
    null_step_limit
        Null-space step control (:class:`NullStepControl`): the largest ``null_gain dt kappa``
        one tick may take, ``kappa`` the null-space curvature of ``V``. ``"auto"`` (default):
        1.5 for potentials whose curvature is unbounded (electric fields), off for a pure
        stiffness; ``None``: the literal eq. 11 at every tick, with no curvature probe.
    **kwargs
        ``task_gain``, ``singular_eps``, ``damping``, ``max_point_step``,
        ``clearance_fraction`` of :class:`ResolutionLaw`.

    Attributes
    ----------
    null_scale
        The factor ``alpha`` (in ``(0, 1]``) applied to ``null_gain`` at the last tick (1: eq. 11).
    curvature
        The null-space curvature estimate ``kappa`` of the last tick (1/s per ``null_gain``;
        N m/rad^2; on a tick that skipped the probe, the last probe's scaled up as in
        :class:`NullStepControl`), NaN when no probe ran.
    rate
        ``max |qdot|`` that eq. 11 itself (``alpha = 1``, no step control) commanded at the
        last tick (rad/s): zero exactly at an equilibrium whatever the step control does.

    Raises
    ------
    ContactError
        (from :meth:`step`) a link touches a point charge, where the Coulomb energy and its
        gradient are infinite: the law has no command there. Line charges are no barrier
        (their field diverges only logarithmically), so a link can also reach one; the step
        control (``clearance_fraction``) keeps each tick's motion below a fraction of the
        distance to the charges, and the QP's clearance rows make the clearance hard.

    Notes
    -----
    Both terms share one solve: ``qdot = J^T y - a g`` with ``(J J^T) y = xdot + a J g`` and
    ``a = alpha null_gain``; with ``mu = 0`` and ``alpha = 1`` this is exactly eq. 11.

    With the step control (:class:`NullStepControl`) the null-space term is scaled by
    ``alpha = min(1, limit / (null_gain dt kappa))``: ``qdot = J+ xdot - alpha null_gain p``,
    ``p = (I - J+ J) grad V``. Where ``alpha = 1`` (all of Example 1 at its own 20 links) the
    command is eq. 11 exactly; a probe costs one kinematics and one gradient evaluation.
    """

    def __init__(
        self,
        arm: Arm,
        potential: Potential,
        *,
        null_gain: float = 1.0,
        null_step_limit: float | str | None = "auto",
        **kwargs: float,
    ) -> None:
        super().__init__(
            arm, potential, null_gain=null_gain, null_step_limit=null_step_limit, **kwargs
        )
        self.rate = math.nan

    def reset(self) -> None:
        """Forget the warm-started curvature probe direction."""
        super().reset()
        self.rate = math.nan

    def null_curvature(self, state: ChainState, p: FloatArray | None = None) -> float:
        """Estimate ``|lambda|_max`` of the reduced Hessian at ``state`` (see NullStepControl)."""
        control = self.control or NullStepControl(
            self.arm, self.potential, singular_eps=self.singular_eps, damping=self.damping
        )
        return control.estimate(state, p)

    def command(self, state: ChainState, xdot: FloatArray, dt: float) -> FloatArray:
        """Eq. 11 at ``state``, its null-space gain bounded by the step control."""
        jac = state.tip_jacobian()
        grad = self._gradient(state)
        ng = self.null_gain
        eps, mu = self.singular_eps, self.damping
        qdot, p, y, sigma2, self.rate = gradient_projection_terms(jac, grad, xdot, ng, eps, mu)
        if self.control is None or ng == 0.0:
            self.null_scale = 1.0
            return qdot
        # the split of grad the step control reads: eq. 11's own terms (y_1 is lambda)
        split = NullSplit(p, y[:, 1], sigma2)
        alpha = self.control.scale(state, split, ng, dt)
        self.null_scale = alpha
        if alpha == 1.0:
            return qdot
        # J+ xdot - alpha ng p, with J+ xdot = J^T (y0 - ng y1)
        return jac.T @ (y[:, 0] - (1.0 - alpha) * ng * y[:, 1]) - (alpha * ng) * grad


def kkt_step(
    state: ChainState, potential: Potential, dx: FloatArray, *, correct: bool = True
) -> tuple[FloatArray, FloatArray]:
    """Newton step on the stationarity conditions of eq. 4 for a tip displacement ``dx``.

    Solves ``[K - Gamma, -J^T; J, 0] [dq; dlambda] = [-r; dx]`` with the equilibrium residual
    ``r = grad V - J^T lambda`` and ``lambda = (J J^T)^-1 J grad V`` the end-effector force. At an
    equilibrium (``r = 0``) ``dq`` is exactly eq. 7,
    ``dq = (K - Gamma)^-1 J^T (J (K - Gamma)^-1 J^T)^-1 dx``; away from it the ``r`` term pulls the
    chain back onto the equilibrium manifold (``correct=False`` drops it: the literal eq. 7).

    Returns
    -------
    dq, lam
        ``(nv,)`` joint displacement and ``(task_dim,)`` end-effector force ``lambda``.
    """
    jac = state.tip_jacobian()
    grad = potential.gradient(state)
    lam = _solve(jac @ jac.T, jac @ grad)
    hess = potential.hessian(state) - state.tip_hessian_contraction(lam)
    # One factorisation serves both H^-1 J^T and H^-1 r.
    rhs = np.column_stack([jac.T, grad - jac.T @ lam]) if correct else jac.T
    sol = _solve(hess, rhs)
    h_jt = sol[:, : jac.shape[0]]
    schur = jac @ h_jt
    if correct:
        h_r = sol[:, -1]
        dlam = _solve(schur, dx + jac @ h_r)
        return h_jt @ dlam - h_r, lam
    return h_jt @ _solve(schur, dx), lam


def _solve(matrix: FloatArray, rhs: FloatArray) -> FloatArray:
    """``matrix^-1 rhs``, or the minimum-norm least-squares solution where it is singular.

    A singular arm, or ``K - Gamma`` losing rank, must not make eq. 7 return NaN.
    """
    try:
        out = np.linalg.solve(matrix, rhs)
        if np.isfinite(out).all():
            return out
    except np.linalg.LinAlgError:
        pass
    return np.linalg.lstsq(matrix, rhs, rcond=1e-12)[0]


class ImpedanceExtrapolation(ResolutionLaw):
    """Mussa-Ivaldi and Hogan's impedance extrapolation, eq. 7.

    ``dq = (K - Gamma)^-1 J^T (J (K - Gamma)^-1 J^T)^-1 dx`` with ``dx = xdot dt`` and
    ``Gamma_jk = sum_i lambda_i d^2 f_i / dq_j dq_k`` from the kinematic Hessians; the command is
    ``dq / dt``. By default each tick also removes the equilibrium residual (see :func:`kkt_step`),
    which keeps the chain on the equilibrium manifold under discrete integration.

    Parameters
    ----------
    arm
        The arm.
    potential
        A potential with a Hessian (``K`` for :class:`~hrqp.potentials.StiffnessPotential`).
    correct
        Whether to add the residual correction (``False``: the literal eq. 7).
    **kwargs
        ``task_gain`` etc. of :class:`ResolutionLaw`.
    """

    def __init__(
        self, arm: Arm, potential: Potential, *, correct: bool = True, **kwargs: float
    ) -> None:
        super().__init__(arm, **kwargs)
        if potential.nv != arm.nv:
            raise ShapeError(f"potential has nv={potential.nv}, arm has nv={arm.nv}")
        if not potential.has_hessian:
            raise ParameterError(
                f"potential: ImpedanceExtrapolation needs a Hessian, and "
                f"{type(potential).__name__} has none (has_hessian is False)"
            )
        self.potential = potential
        self.correct = bool(correct)

    def command(self, state: ChainState, xdot: FloatArray, dt: float) -> FloatArray:
        """Eq. 7 displacement for ``dx = xdot dt``, divided by ``dt``."""
        dq, _ = kkt_step(state, self.potential, xdot * dt, correct=self.correct)
        return dq / dt
