"""Exact point-segment and segment-segment distances and closest points."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from hrqp.coulomb.common import (
    TINY,
    ComplexArray,
    Distances,
    FloatArray,
    as_coords,
    as_segments,
    check_finite,
)

# --------------------------------------------------------------------------------------------
# distances
# --------------------------------------------------------------------------------------------


def point_segment_distances(starts: ArrayLike, ends: ArrayLike, points: ArrayLike) -> Distances:
    """Minimum distance between each link segment and each point.

    Parameters
    ----------
    starts, ends : array_like, shape (S, d)
        Link end points (zero-length links are allowed: they are points).
    points : array_like, shape (M, d)
        Obstacle points.

    Returns
    -------
    Distances
        ``(S, M)`` distances, closest points and the gradient ``(1-u) n``, ``u n`` with respect
        to the link start and end (``u`` the link parameter of the closest point).
    """
    a0, b0 = as_segments(starts, ends, "link")
    p = as_coords(points, "points", a0.shape[1])
    check_finite(starts=a0, ends=b0, points=p)
    return ps_distances(a0, b0, p)


def ps_distances(a0: FloatArray, b0: FloatArray, p: FloatArray) -> Distances:
    """:func:`point_segment_distances` on finite float arrays, without validation."""
    ab = b0 - a0
    if ab.shape[1] == 2:  # the plane: complex coordinates, a third of the array operations
        za = a0.view(np.complex128).ravel()
        dist, sep, u = _planar_separations(
            za, b0.view(np.complex128).ravel() - za, p.view(np.complex128).ravel()
        )
        sep = sep.view(np.float64).reshape(*dist.shape, 2)
    else:
        aa = np.einsum("ij,ij->i", ab, ab)
        sep = a0[:, None, :] - p[None, :, :]
        u = np.einsum("smd,sd->sm", sep, ab)
        u /= -np.where(aa > 0.0, aa, 1.0)[:, None]
        np.clip(u, 0.0, 1.0, out=u)
        sep += u[..., None] * ab[:, None, :]
        dist = np.sqrt(np.einsum("smd,smd->sm", sep, sep))
    return Distances(dist, sep, a0, ab, u, p)


def _planar_separations(
    za: ComplexArray, ab: ComplexArray, p: ComplexArray
) -> tuple[FloatArray, ComplexArray, FloatArray]:
    """Distances between planar segments and points, in complex coordinates.

    ``za`` are the ``(S,)`` complex segment starts, ``ab`` the segment vectors (end - start),
    ``p`` the ``(M,)`` complex points. Returns the ``(S, M)`` distances, the ``(S, M)``
    separations ``closest point on segment - point`` and the segment parameters ``u`` of the
    closest points (0 for a zero-length segment), in about ten array operations.
    """
    offset = p - za[:, None]  # point - segment start
    scale = ab.conj()
    scale /= np.maximum((ab * scale).real, TINY)
    u = np.clip((offset * scale[:, None]).real, 0.0, 1.0)
    sep = u * ab[:, None]
    sep -= offset  # closest point - point
    return np.abs(sep), sep, u


def segment_segment_distances(
    starts: ArrayLike, ends: ArrayLike, src_starts: ArrayLike, src_ends: ArrayLike
) -> Distances:
    """Minimum distance between each link segment and each obstacle segment.

    Uses the clamped closest-point iteration of Ericson (Real-Time Collision Detection, 5.1.9):
    the line-line parameter ``u`` is clamped to [0, 1], the obstacle parameter is re-optimised
    for it and, if that one clamps, ``u`` is re-optimised once more. Parallel pairs (vanishing
    determinant) start from ``u = 0``; degenerate (zero-length) segments are points.

    Parameters
    ----------
    starts, ends : array_like, shape (S, d)
        Link end points.
    src_starts, src_ends : array_like, shape (M, d)
        Obstacle segment end points.

    Returns
    -------
    Distances
        ``(S, M)`` distances, closest points and the (sub)gradients with respect to the link
        end points.
    """
    a0, b0 = as_segments(starts, ends, "link")
    c0, d0 = as_segments(src_starts, src_ends, "obstacle", a0.shape[1])
    check_finite(starts=a0, ends=b0, src_starts=c0, src_ends=d0)
    return ss_distances(a0, b0, c0, d0)


def ss_distances(a0: FloatArray, b0: FloatArray, c0: FloatArray, d0: FloatArray) -> Distances:
    """:func:`segment_segment_distances` on finite float arrays, without validation."""
    d1 = b0 - a0
    d2 = d0 - c0
    r = a0[:, None, :] - c0[None, :, :]
    a = (d1 * d1).sum(1)[:, None]
    e = (d2 * d2).sum(1)[None, :]
    f = (r * d2[None, :, :]).sum(-1)
    c = (r * d1[:, None, :]).sum(-1)
    b = d1 @ d2.T
    denom = a * e - b * b
    a_s = np.where(a > 0.0, a, 1.0)
    e_s = np.where(e > 0.0, e, 1.0)
    ok = denom > 1e-14 * a * e
    u = np.where(ok, np.clip((b * f - c * e) / np.where(ok, denom, 1.0), 0.0, 1.0), 0.0)
    u = np.where(a > 0.0, u, 0.0)
    t = np.where(e > 0.0, (b * u + f) / e_s, 0.0)
    u = np.where(
        t < 0.0, np.clip(-c / a_s, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a_s, 0.0, 1.0), u)
    )
    u = np.where(e > 0.0, u, np.clip(-c / a_s, 0.0, 1.0))  # point obstacle
    u = np.where(a > 0.0, u, 0.0)
    t = np.clip(t, 0.0, 1.0)
    diff = (a0[:, None, :] + u[..., None] * d1[:, None, :]) - (
        c0[None, :, :] + t[..., None] * d2[None, :, :]
    )
    dist = np.sqrt((diff * diff).sum(-1))
    return Distances(dist, diff, a0, d1, u, c0, d2, t)
