"""Input checks shared by the public entry points (cheap enough for the hot path)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp.errors import NonFiniteError, ParameterError, ShapeError


def as_vector(value: ArrayLike, size: int, name: str) -> NDArray[np.float64]:
    """Return ``value`` as a finite float vector of length ``size`` or raise a typed error."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (size,):
        raise ShapeError(f"{name} must have shape ({size},), got {arr.shape}")
    # One dot product catches NaN and inf (inf - inf and 0 * inf are NaN).
    # (ndarray.dot: half the overhead of the @ operator on a short vector.)
    if not math.isfinite(arr.dot(arr)):
        raise NonFiniteError(f"{name} holds NaN or inf: {arr}")
    return arr


def as_array(value: ArrayLike, shape: tuple[int, ...], name: str) -> NDArray[np.float64]:
    """Return ``value`` as a finite float array of ``shape`` (``-1`` matches any size)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != len(shape) or any(
        s not in (-1, a) for s, a in zip(shape, arr.shape, strict=True)
    ):
        raise ShapeError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise NonFiniteError(f"{name} holds NaN or inf")
    return arr


def positive(value: float, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a finite float that is > 0 (or >= 0) or raise ParameterError."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be a number, got {value!r}") from exc
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ParameterError(f"{name} must be finite and {bound}, got {value!r}")
    return v
