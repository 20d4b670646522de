"""Velocity-damper rows on pairs of bodies, with the true-step check: the shared machinery.

A *pair* is two things that must stay ``d_s`` apart, at least one of them a link of the chain:
two non-adjacent links (:class:`~hrqp.qp.SelfClearanceLimit`) or a link and a solid obstacle
(:class:`~hrqp.qp.SolidClearanceLimit`). Each pair within ``d_i`` gets the damper row

    d_dot >= -xi (d - d_s) / (d_i - d_s),     d_dot = sum_b n_b^T J(x_b) qdot,

(``x_b`` the pair's closest point on each moving body ``b``, ``n_b`` the unit direction in
which moving that point opens the distance), the closest pairs first up to the row budget.
After the solve, :meth:`PairClearance.check_step` measures the true distances at the end of the
step: a rowed pair that falls short of its damper's promise gets its row tightened by the
measured shortfall, a pair without a row that loses clearance gets one (a spare), and the
controller solves again. The guarantee is the obstacle rows' (docs/qp.md): a pair at or above
``d_s`` before a checked step stays at or above ``d_s - 1e-6`` after it, and one below gets no
closer.

A subclass says what its pairs are and how they are measured: :meth:`PairClearance._close`
(the pairs within a distance, measured) and :meth:`PairClearance._measure` (one pair).
"""

from __future__ import annotations

import math
from abc import abstractmethod
from collections.abc import Hashable, Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from hrqp.arm import Arm
from hrqp.errors import ParameterError
from hrqp.kinematics import ChainState
from hrqp.qp.clearance import (
    CORRECTION_FACTOR,
    CORRECTION_TOL,
    GUARANTEE_TOL,
    SLACK,
    Damper,
    kept_distance,
)
from hrqp.qp.limits import RowLimit, StepCheck

FloatArray = NDArray[np.float64]

__all__ = ["PairClearance", "PairGeometry"]

SPARE_ROWS = 2
"""Rows held per row of the closeness budget (the rest for pairs the step check finds short)."""


class PairGeometry(NamedTuple):
    """A pair's distance and how the chain moves it."""

    distance: float
    """Surface to surface (m)."""
    links: NDArray[np.intp]
    """``(m,)`` the links that carry the pair's moving closest points (one or two)."""
    points: FloatArray
    """``(m, d)`` those closest points (m)."""
    normals: FloatArray
    """``(m, d)`` unit directions in which moving each point opens the distance."""


class PairClearance(RowLimit):
    """Damper rows on pairs (see the module); subclasses define the pairs.

    Parameters
    ----------
    arm
        The arm.
    damper
        ``d_s``, ``d_i`` (m, surface to surface), ``xi`` (m/s) and the links' half thickness.
    max_rows
        Rows for the closest pairs; ``SPARE_ROWS`` times as many are held.
    """

    checks_steps = True

    def __init__(self, arm: Arm, damper: Damper, max_rows: int) -> None:
        self.arm = arm
        self.safety_distance, self.influence_distance, self.gain, self.link_radius = damper
        if isinstance(max_rows, bool) or not isinstance(max_rows, int) or max_rows < 0:
            raise ParameterError(f"max_rows must be an integer >= 0, got {max_rows!r}")
        self.n_select = max_rows
        self.n_rows = SPARE_ROWS * max_rows
        self._G = np.zeros((self.n_rows, arm.nv))
        self._h = np.full(self.n_rows, np.inf)
        self._base = np.zeros(self.n_rows)
        self._rows: dict[Hashable, int] = {}
        self._before: dict[Hashable, float] = {}
        self._short: set[Hashable] = set()
        self._state: ChainState | None = None
        self._dt = math.nan
        self.last_active = 0
        self.last_min_distance = math.inf

    # ------------------------------------------------------------------ what subclasses say
    @abstractmethod
    def _close(
        self, state: ChainState | None, points: FloatArray, cutoff: float
    ) -> tuple[list[Hashable], list[PairGeometry]]:
        """The pairs closer than ``cutoff`` (m, surface) at ``points``, measured.

        ``state`` is the chain state of ``points`` where there is one (it may hold a memo).
        """

    @abstractmethod
    def _measure(self, points: FloatArray, pair: Hashable) -> PairGeometry:
        """One pair at ``points``."""

    # ------------------------------------------------------------------ the contract
    @property
    def pairs(self) -> tuple[Hashable, ...]:
        """The pairs holding rows now, in row order."""
        return tuple(self._rows)

    @property
    def rate(self) -> float:
        """``xi / (d_i - d_s)`` (1/s)."""
        return self.gain / (self.influence_distance - self.safety_distance)

    def reset(self) -> None:
        """Forget the pairs that fell short on the last tick."""
        self._short.clear()

    def _required(self, d: float, dt: float) -> float:
        """The distance the damper promises after the step (``d_s`` beyond ``d_i``)."""
        d_s, d_i = self.safety_distance, self.influence_distance
        return d_s if d > d_i else d - self.rate * dt * (d - d_s)

    def compute_qp_inequalities(
        self, state: ChainState, dt: float
    ) -> tuple[FloatArray, FloatArray]:
        """Rows of the closest pairs within ``d_i`` (and of last tick's short pairs)."""
        if self.gain * dt >= self.influence_distance - self.safety_distance:
            raise ParameterError(
                f"{type(self).__name__}: gain * dt = {self.gain * dt:g} m must be below d_i - d_s"
            )
        self._state, self._dt = state, dt
        pairs, found = self._close(state, state.points, self.influence_distance)
        surface = np.array([g.distance for g in found])
        self.last_min_distance = float(surface.min()) if surface.size else math.inf
        order = np.argsort(surface, kind="stable")
        short = [p for p in order[self.n_select :] if pairs[p] in self._short]
        chosen = [*order[: self.n_select], *short[: self.n_rows - min(len(order), self.n_select)]]
        self._short.clear()
        self._G[:] = 0.0
        self._h[:] = np.inf
        self._rows, self._before = {}, {}
        for p in chosen:
            self._write_row(pairs[p], found[p])
        self.last_active = len(self._rows)
        return self._G, self._h

    def _write_row(self, pair: Hashable, geometry: PairGeometry) -> int:
        """A row for ``pair`` in the next free slot; its index (-1 when none is free)."""
        r = len(self._rows)
        if r >= self.n_rows:
            return -1
        grad = self._state.attached_point_gradients(
            geometry.links, geometry.points, geometry.normals
        ).sum(axis=0)
        d = geometry.distance
        self._G[r] = -grad
        self._base[r] = self._h[r] = (d - self._required(d, self._dt)) / self._dt
        self._rows[pair] = r
        self._before[pair] = d
        return r

    def _distance_before(self, pair: Hashable) -> float:
        if pair not in self._before:
            self._before[pair] = self._measure(self._state.points, pair).distance
        return self._before[pair]

    def check_step(
        self, state: ChainState, after: FloatArray, qdot: FloatArray, dt: float
    ) -> StepCheck:
        """The true distances at ``after``; rows tightened (or given) where pairs fell short.

        Rowed pairs are held to their damper's promise, the others to their clearance.
        """
        if state is not self._state:
            return StepCheck(True, False, math.inf, 0)
        d_s = self.safety_distance
        ends = dict(zip(*self._close(None, after, d_s + CORRECTION_TOL), strict=True))
        for pair in self._rows:
            if pair not in ends:
                ends[pair] = self._measure(after, pair)
        safe, corrected, low, short = True, False, math.inf, 0
        for pair in ends:  # the pairs found at the end of the step, then the rowed ones
            before, end = self._distance_before(pair), ends[pair].distance
            low = min(low, end)
            if end < kept_distance(before, d_s):
                safe = False
            r = self._rows.get(pair, -1)
            slack = max(CORRECTION_TOL, SLACK * self.rate * dt * abs(before - d_s))
            need = self._required(before, dt)
            floor = need - slack if r >= 0 else min(before, d_s) - CORRECTION_TOL
            if end >= floor:
                continue
            short += 1
            self._short.add(pair)
            if r < 0:
                r = self._write_row(pair, self._measure(state.points, pair))
                if r < 0:
                    continue
            predicted = before - dt * float(self._G[r] @ qdot)
            shortfall = CORRECTION_FACTOR * max(predicted - end, 0.0) + CORRECTION_TOL
            tight = self._base[r] - shortfall / dt
            if tight < self._h[r]:
                self._h[r] = tight
                corrected = True
        self.last_active = len(self._rows)
        return StepCheck(safe, corrected, low, short)

    def check_path(self, states: Sequence[ChainState], time: float) -> bool:
        """Whether every pair that starts ``states`` at ``>= d_s`` stays at ``>= d_s - 1e-6``."""
        d_s = self.safety_distance
        first = states[0].points
        for state in states[1:]:
            pairs, found = self._close(state, state.points, d_s)
            for pair, end in zip(pairs, found, strict=True):
                before = self._measure(first, pair).distance
                if end.distance < min(before, d_s) - GUARANTEE_TOL:
                    return False
        return True
