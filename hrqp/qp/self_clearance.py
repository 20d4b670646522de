"""Self-clearance: velocity-damper rows between non-adjacent links, and a check of the true step.

:class:`SelfClearanceLimit` keeps the chain's links apart from one another the way
:class:`~hrqp.qp.ClearanceLimit` keeps them from obstacles: a row per close pair (found by the
broadphase of :mod:`hrqp.selfcollision`), the velocity damper

    d_dot >= -xi (d - d_s) / (d_i - d_s),     d_dot = grad_q d . qdot,
    grad_q d = n^T (J(x_i) - J(x_j)),   n = (x_i - x_j) / |x_i - x_j|,

(``x_i``, ``x_j`` the pair's closest points, each moved by the joints up to its own link), and
after the solve a check of the true distances at the end of the step: a rowed pair that falls
short of its damper's promise gets its row tightened by the measured shortfall, a pair without
a row that loses clearance gets one (a spare), and the controller solves again. The guarantee is
the obstacle rows': a pair at or above ``d_s`` before a checked step stays at or above
``d_s - 1e-6`` after it, and one below never gets closer (docs/qp.md).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from hrqp.arm import Arm
from hrqp.distance import segment_segment
from hrqp.errors import ParameterError
from hrqp.kinematics import ChainState
from hrqp.qp.clearance import CORRECTION_FACTOR, CORRECTION_TOL, GUARANTEE_TOL, SLACK, Damper
from hrqp.qp.limits import RowLimit, StepCheck
from hrqp.selfcollision import close_pairs, state_pairs

FloatArray = NDArray[np.float64]

__all__ = ["SelfClearanceLimit"]

SPARE_ROWS = 2
"""Rows held per row of the closeness budget (the rest for pairs the step check finds short)."""


class SelfClearanceLimit(RowLimit):
    """Hard clearance ``d_s`` between the chain's non-adjacent links (revolute chains).

    Parameters
    ----------
    arm
        The arm (revolute joints: a link is a rigid body of one joint).
    safety_distance, influence_distance, gain
        ``d_s`` and ``d_i`` (m, surface to surface) and the damper's ``xi`` (m/s).
    link_radius
        The links' half thickness (m): a pair's surface distance is its centre-line distance
        less twice this.
    min_gap
        Pairs ``(i, j)`` with ``j - i >= min_gap`` are kept apart (2: every non-adjacent pair).
        The ``min_gap - 1`` links between a pair must span more than ``safety_distance``
        (a chain of links shorter than that needs a larger gap; the error says how large).
    max_rows
        Rows for the closest pairs (default ``2 nv``); ``SPARE_ROWS`` times as many are held.
    """

    checks_steps = True

    def __init__(
        self,
        arm: Arm,
        *,
        safety_distance: float = 0.05,
        influence_distance: float = 0.3,
        gain: float = 1.0,
        link_radius: float = 0.0,
        min_gap: int = 2,
        max_rows: int | None = None,
    ) -> None:
        if not arm.revolute.all():
            raise ParameterError("self-clearance rows need a chain of revolute joints")
        self.arm = arm
        damper = Damper.checked(safety_distance, influence_distance, gain, link_radius)
        self.safety_distance, self.influence_distance, self.gain, self.link_radius = damper
        if isinstance(min_gap, bool) or not isinstance(min_gap, int) or min_gap < 2:
            raise ParameterError(f"min_gap must be an integer >= 2, got {min_gap!r}")
        # Links min_gap apart along a straight chain are (min_gap - 1) links apart: closer
        # than d_s they would start in violation, with no motion of the chain to recover.
        shortest = float(arm.link_lengths().min())
        if (min_gap - 1) * shortest <= self.safety_distance:
            needed = math.floor(self.safety_distance / shortest) + 2
            raise ParameterError(
                f"min_gap = {min_gap} pairs links {(min_gap - 1) * shortest:g} m apart along "
                f"the chain, within safety_distance; with links {shortest:g} m long use "
                f"min_gap >= {needed}"
            )
        self.min_gap = min_gap
        select = 2 * arm.nv if max_rows is None else max_rows
        if isinstance(select, bool) or not isinstance(select, int) or select < 0:
            raise ParameterError(f"max_rows must be an integer >= 0, got {max_rows!r}")
        self.n_select = select
        self.n_rows = SPARE_ROWS * select
        self._G = np.zeros((self.n_rows, arm.nv))
        self._h = np.full(self.n_rows, np.inf)
        self._base = np.zeros(self.n_rows)
        self._rows: dict[tuple[int, int], int] = {}
        self._short: set[tuple[int, int]] = set()
        self._state: ChainState | None = None
        self._dt = math.nan
        self.last_active = 0
        self.last_min_distance = math.inf

    @property
    def pairs(self) -> tuple[tuple[int, int], ...]:
        """The pairs ``(i, j)`` holding rows now, in row order."""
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
                f"self-clearance gain * dt = {self.gain * dt:g} m must be below d_i - d_s"
            )
        self._state, self._dt = state, dt
        found = state_pairs(state, self.influence_distance + 2.0 * self.link_radius, self.min_gap)
        surface = found.distance - 2.0 * self.link_radius
        self.last_min_distance = float(surface.min()) if surface.size else math.inf
        order = np.argsort(surface, kind="stable")
        pairs = [(int(found.pairs[p, 0]), int(found.pairs[p, 1])) for p in range(len(surface))]
        short = [p for p in order[self.n_select :] if pairs[p] in self._short]
        chosen = [*order[: self.n_select], *short[: self.n_rows - min(len(order), self.n_select)]]
        self._short.clear()
        self._G[:] = 0.0
        self._h[:] = np.inf
        self._rows = {}
        for p in chosen:  # the broadphase's closest points, not measured again
            self._write_row(pairs[p], (found.distance[p], found.s[p], found.t[p]))
        self.last_active = len(self._rows)
        return self._G, self._h

    def _pair_geometry(self, points: FloatArray, pair: tuple[int, int], measured=None):
        """Surface distance, closest points and unit separation of ``pair`` at ``points``.

        ``measured`` = (centre-line distance, s, t) where the broadphase has them.
        """
        i, j = pair
        if measured is None:
            measured = segment_segment(points, i, points, i + 1, points, j, points, j + 1)
        d, s, t = measured
        x_i = points[i] + s * (points[i + 1] - points[i])
        x_j = points[j] + t * (points[j + 1] - points[j])
        normal = (x_i - x_j) / d if d > 1e-12 else np.zeros_like(x_i)
        return d - 2.0 * self.link_radius, x_i, x_j, normal

    def _write_row(self, pair: tuple[int, int], measured=None) -> int:
        """A row for ``pair`` in the next free slot; its index (-1 when none is free)."""
        r = len(self._rows)
        if r >= self.n_rows:
            return -1
        state = self._state
        d, x_i, x_j, normal = self._pair_geometry(state.points, pair, measured)
        grad = state.attached_point_gradients(
            np.array(pair), np.array([x_i, x_j]), np.array([normal, -normal])
        ).sum(axis=0)
        self._G[r] = -grad
        self._base[r] = self._h[r] = (d - self._required(d, self._dt)) / self._dt
        self._rows[pair] = r
        return r

    def check_step(
        self, state: ChainState, after: FloatArray, qdot: FloatArray, dt: float
    ) -> StepCheck:
        """The true distances at ``after``; rows tightened (or given) where pairs fell short.

        Rowed pairs are held to their damper's promise, the others to their clearance.
        """
        if state is not self._state:
            return StepCheck(True, False, math.inf, 0)
        d_s = self.safety_distance
        pairs = set(self._rows)
        near = close_pairs(after, d_s + 2.0 * self.link_radius + CORRECTION_TOL, self.min_gap)
        pairs.update((int(i), int(j)) for i, j in near.pairs)
        safe, corrected, low, short = True, False, math.inf, 0
        for pair in sorted(pairs):
            before = self._pair_geometry(state.points, pair)[0]
            end = self._pair_geometry(after, pair)[0]
            low = min(low, end)
            if end < min(before, d_s) - GUARANTEE_TOL:
                safe = False
            r = self._rows.get(pair, -1)
            need = self._required(before, dt)
            slack = max(CORRECTION_TOL, SLACK * self.rate * dt * abs(before - d_s))
            floor = need - slack if r >= 0 else min(before, d_s) - CORRECTION_TOL
            if end >= floor:
                continue
            short += 1
            self._short.add(pair)
            if r < 0:
                r = self._write_row(pair)
                if r < 0:
                    continue
            predicted = before - dt * float(self._G[r] @ qdot)
            tight = (
                self._base[r]
                - (CORRECTION_FACTOR * max(predicted - end, 0.0) + CORRECTION_TOL) / dt
            )
            if tight < self._h[r]:
                self._h[r] = tight
                corrected = True
        self.last_active = len(self._rows)
        return StepCheck(safe, corrected, low, short)

    def check_path(self, states: list[ChainState], time: float) -> bool:
        """Whether every pair that starts ``states`` at ``>= d_s`` stays at ``>= d_s - 1e-6``."""
        d_s = self.safety_distance
        first = states[0].points
        for state in states[1:]:
            near = close_pairs(state.points, d_s + 2.0 * self.link_radius, self.min_gap)
            for i, j in near.pairs:
                pair = (int(i), int(j))
                before = self._pair_geometry(first, pair)[0]
                end = self._pair_geometry(state.points, pair)[0]
                if end < min(before, d_s) - GUARANTEE_TOL:
                    return False
        return True
