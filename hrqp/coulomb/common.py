"""Shared pieces of the Coulomb kernels (see docs/coulomb.md).

Constants, result records, input checks, vector algebra and the end-point potentials of a
uniform line charge.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp.errors import NonFiniteError, ParameterError, ShapeError

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
Vec = Sequence[NDArray]  # a vector as a tuple of broadcastable component arrays

#: Relative contact tolerance. A point charge is "on" a link when the semi-minor axis of the
#: prolate spheroid with foci at the link end points through the point (an equipotential of the
#: line charge) is at most ``CONTACT_TOL * L``; this bounds the energy by ≈ ``-2 ln CONTACT_TOL``
#: times ``k q Q / L`` and keeps every returned number finite.
CONTACT_TOL = 1e-12

# Below this sine of the angle between two segments the general segment-segment closed form
# loses ~eps/sin (values) to ~eps/sin² (some gradient components); such pairs are re-evaluated in
# extended precision (np.longdouble, 64-bit mantissa on x86-64 Linux).
SIN_EXTENDED = 1e-3
# Below these sines the segments are treated as exactly parallel (seg. 2 rotated about its
# midpoint onto the direction of seg. 1), whose closed form errs by O(sin θ). The crossovers
# balance that against the measured extended-precision errors (~0.05 eps/sin for values,
# ~4e-3 eps/sin² for gradients); they adapt if np.longdouble is only double precision.
_EPS_EXT = float(np.finfo(np.longdouble).eps)
SIN_PARALLEL_VALUE = float(np.sqrt(0.05 * _EPS_EXT / 3.0))
SIN_PARALLEL_GRAD = float(np.cbrt(4e-3 * _EPS_EXT / 2.0))
# Smallest sine² used in divisions of the general form (the affected pairs are recomputed).
S2_FLOOR = 1e-60
TINY = 1e-300
# Far from the link the general form is ill-conditioned as well: its gradient errs by about
# 3.5 eps (R/L1)² (L1/min(L1, L2)) / sin²θ (R the distance, measured: up to 8e-5 at
# sin θ = 1.4e-3, R = 600 L1), as the large terms σ_A (φ2(B) - φ2(A)) and τ_C (φ1(D) - φ1(C)),
# each ~ R/sin θ times a far-field difference of potentials, cancel. Pairs whose estimate
# exceeds _GRAD_TOL are re-evaluated: by Gauss-Legendre over the link of the obstacle's
# cancellation-free potential and field (_ss_far) when at least 2 L1 apart, otherwise as the
# nearly parallel pairs. Tiers: (distance / L1 at least, nodes), errors <= 6e-13 measured.
_GRAD_TOL = 1e-6
FAR_K = _GRAD_TOL / (3.5 * float(np.finfo(np.float64).eps))
FAR_TIERS = ((100.0, 3), (25.0, 4), (4.0, 6), (2.0, 8))


@dataclass(frozen=True)
class EnergyGradient:
    """Total interaction energy and its gradient with respect to the link end points.

    Attributes
    ----------
    value : float
        Energy summed over all link/obstacle pairs (units of ``k * charge² / length``).
    grad_start : NDArray[np.float64] or None
        ``(S, d)`` derivative of ``value`` with respect to each link's start point
        (energy / length); ``None`` when the gradient was not requested.
    grad_end : NDArray[np.float64] or None
        ``(S, d)`` derivative with respect to each link's end point; ``None`` likewise.
    """

    value: float
    grad_start: FloatArray | None
    grad_end: FloatArray | None


class Distances:
    """Minimum Euclidean distances between link segments and obstacles.

    Only ``distance`` is computed up front; the ``(S, M, d)`` closest points and gradients are
    built on first access (most callers read a handful of pairs: :meth:`pair_gradients`).

    Attributes
    ----------
    distance : NDArray[np.float64]
        ``(S, M)`` minimum distance (length units).
    closest_on_segment : NDArray[np.float64]
        ``(S, M, d)`` closest point on each link segment.
    closest_on_obstacle : NDArray[np.float64]
        ``(S, M, d)`` closest point on each obstacle (the point itself for point obstacles).
    grad_start : NDArray[np.float64]
        ``(S, M, d)`` (sub)gradient of ``distance`` with respect to the link start point,
        ``(1 - u) n`` with ``u`` the link parameter of the closest point and ``n`` the unit
        separation (zero where the distance is zero).
    grad_end : NDArray[np.float64]
        ``(S, M, d)`` (sub)gradient with respect to the link end point, ``u n``.
    """

    __slots__ = ("_a0", "_ab", "_c0", "_d2", "_lazy", "_sep", "_t", "_u", "distance")

    def __init__(self, distance, sep, a0, ab, u, c0, d2=None, t=None) -> None:
        # sep[i, j]: closest point on link i minus closest point on obstacle j, (S, M, d);
        # closest points: a0[i] + u[i, j] ab[i] on the links, c0[j] + t[i, j] d2[j] on the
        # obstacles (c0[j] itself for point obstacles: d2 is None)
        self.distance = distance
        self._sep = sep
        self._a0, self._ab, self._u, self._c0, self._d2, self._t = a0, ab, u, c0, d2, t
        self._lazy: dict = {}

    def _gradients(self, i, j) -> tuple[FloatArray, FloatArray]:
        dist = self.distance[i, j]
        n = self._sep[i, j] / np.where(dist > 0.0, dist, 1.0)[..., None]  # zero sep.: zero
        u = self._u[i, j][..., None]
        return n - u * n, u * n

    def pair_gradients(
        self, link: NDArray[np.intp], obstacle: NDArray[np.intp]
    ) -> tuple[FloatArray, FloatArray]:
        """``(P, d)`` gradients with respect to the start and end of pairs ``(link, obstacle)``."""
        return self._gradients(link, obstacle)

    def pair_contacts(
        self, link: NDArray[np.intp], obstacle: NDArray[np.intp]
    ) -> tuple[FloatArray, FloatArray]:
        """``(P, d)`` closest points on the obstacles and unit separations of pairs.

        The separation points from the obstacle to the link (zero where the distance is zero),
        so it is the gradient of the distance with respect to the link's closest point.
        """
        dist = self.distance[link, obstacle]
        normal = self._sep[link, obstacle] / np.where(dist > 0.0, dist, 1.0)[:, None]
        if self._d2 is None:
            return self._c0[obstacle], normal
        return self._c0[obstacle] + self._t[link, obstacle][:, None] * self._d2[obstacle], normal

    def _full(self, name: str) -> FloatArray:
        lazy = self._lazy
        if name not in lazy:
            s, m = self.distance.shape
            i, j = np.arange(s)[:, None], np.arange(m)[None, :]
            u = self._u[..., None]
            p = self._a0[:, None, :] + u * self._ab[:, None, :]
            q = self._c0[None] if self._d2 is None else self._c0 + self._t[..., None] * self._d2
            lazy["closest_on_segment"] = p
            lazy["closest_on_obstacle"] = np.broadcast_to(q, p.shape).copy()
            lazy["grad_start"], lazy["grad_end"] = self._gradients(i, j)
        return lazy[name]

    @property
    def closest_on_segment(self) -> FloatArray:
        """``(S, M, d)`` closest point on each link segment."""
        return self._full("closest_on_segment")

    @property
    def closest_on_obstacle(self) -> FloatArray:
        """``(S, M, d)`` closest point on each obstacle."""
        return self._full("closest_on_obstacle")

    @property
    def grad_start(self) -> FloatArray:
        """``(S, M, d)`` gradient of ``distance`` with respect to the link start point."""
        return self._full("grad_start")

    @property
    def grad_end(self) -> FloatArray:
        """``(S, M, d)`` gradient of ``distance`` with respect to the link end point."""
        return self._full("grad_end")


# --------------------------------------------------------------------------------------------
# input checking
# --------------------------------------------------------------------------------------------


def as_coords(x: ArrayLike, name: str, dim: int | None) -> FloatArray:
    """``x`` as a float ``(n, d)`` array of points (``d`` 2 or 3, or ``dim``); ShapeError if not."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise ShapeError(f"{name} must have shape (n, 2) or (n, 3), got {a.shape}")
    if dim is not None and a.shape[1] != dim:
        raise ShapeError(f"{name} has dimension {a.shape[1]}, expected {dim}")
    return a


def as_charges(x: ArrayLike, n: int, name: str) -> FloatArray:
    """``x`` as a float ``(n,)`` array of charges; ShapeError if not."""
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (n,):
        raise ShapeError(f"{name} must have shape ({n},), got {a.shape}")
    return a


def check_finite(**arrays: FloatArray | float) -> None:
    """NonFiniteError naming the first argument that holds NaN or inf."""
    # one reduction for the common all-finite case; the per-array pass names the culprit
    if np.isfinite(sum(float(np.sum(a)) for a in arrays.values())):
        return
    for name, a in arrays.items():
        if not np.isfinite(a).all():
            raise NonFiniteError(f"{name} contains NaN or inf")


def as_segments(starts: ArrayLike, ends: ArrayLike, name: str, dim: int | None = None):
    """Segment start and end points as two float ``(n, d)`` arrays of the same shape."""
    a = as_coords(starts, f"{name} starts", dim)
    b = as_coords(ends, f"{name} ends", a.shape[1])
    if b.shape != a.shape:
        raise ShapeError(f"{name} starts {a.shape} and ends {b.shape} differ in shape")
    return a, b


def unit_lengths(a: FloatArray, b: FloatArray, name: str) -> tuple[FloatArray, FloatArray]:
    """Return (d, n) unit directions and (n,) lengths; zero-length segments are rejected."""
    ab = (b - a).T
    length = np.sqrt((ab * ab).sum(0))
    if (length == 0.0).any():
        raise ParameterError(
            f"{name} contain zero-length segments; pass them as point charges instead"
        )
    return ab / length, length


# --------------------------------------------------------------------------------------------
# point charge / line charge
# --------------------------------------------------------------------------------------------


def vec_dot(u: Vec, v: Vec) -> NDArray:
    """Dot product of two vectors given as tuples of (broadcastable) component arrays."""
    out = u[0] * v[0]
    for x, y in zip(u[1:], v[1:], strict=True):
        out = out + x * y
    return out


def vec_cross(u: Vec, v: Vec) -> Vec:
    """Cross product of two 3-vectors given as component tuples."""
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def end_delta(ra: NDArray, rb: NDArray, ua: Vec, ub: Vec) -> NDArray:
    """``delta = (S² - L²)/2 = ra rb (1 + cos γ)`` of a point X and a segment, cancellation-free.

    ``ra, rb`` are the distances of X to the end points, ``ua, ub`` the unit vectors from X to
    them and γ the angle between those. ``ra rb + a·b`` cancels beside the segment (γ → π), the
    equal ``ra rb |ua + ub|² / 2`` does not. ``sqrt(delta/2)`` is the semi-minor axis of the
    prolate spheroid with foci at the end points through X (an equipotential surface).
    """
    hs = [x + y for x, y in zip(ua, ub, strict=True)]
    return (0.5 * ra) * rb * vec_dot(hs, hs)


def end_potential(ra: NDArray, rb: NDArray, delta: NDArray, length: NDArray) -> NDArray:
    """Dimensionless potential ``∫_0^L ds / |X - x(s)| = ln((S+L)/(S-L))`` of a segment.

    Evaluated as ``log1p(L (S+L) / delta)`` (``S - L = 2 delta / (S + L)``), which keeps full
    relative accuracy in the far field, where ``(S+L)/(S-L) → 1``, and near the segment, where
    ``S - L`` would cancel.
    """
    return np.log1p(length * (ra + rb + length) / delta)
