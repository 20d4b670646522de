"""Input checks shared by the public entry points (cheap enough for the hot path).

Every check names the argument it rejects and raises a typed :mod:`hrqp.errors` error: text,
complex numbers, booleans and objects are :class:`~hrqp.errors.InputTypeError`, wrong sizes
:class:`~hrqp.errors.ShapeError`, NaN or inf :class:`~hrqp.errors.NonFiniteError` and values out
of range :class:`~hrqp.errors.ParameterError`.
"""

from __future__ import annotations

import math
import numbers

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hrqp._numba import F1, READONLY_F1, kernel
from hrqp.errors import InputTypeError, NonFiniteError, ParameterError, ShapeError

FloatArray = NDArray[np.float64]

_F64 = np.dtype(np.float64)
_REAL_KINDS = frozenset("iuf")


def real_array(value: ArrayLike, name: str) -> FloatArray:
    """``value`` as a float64 array (any shape), refusing anything that is not real numbers."""
    if type(value) is np.ndarray and value.dtype is _F64:
        return value
    try:
        arr = np.asarray(value)
    except ValueError as exc:  # ragged nesting
        raise ShapeError(f"{name} must be a rectangular array of numbers: {exc}") from exc
    except TypeError as exc:
        raise InputTypeError(f"{name} must be real numbers, got {value!r}") from exc
    if arr.dtype.kind not in _REAL_KINDS:
        raise InputTypeError(
            f"{name} must be real numbers, got {arr.dtype.name} values ({_short(value)})"
        )
    return arr.astype(np.float64, copy=False)


@kernel((F1,), (READONLY_F1,))
def _finite(flat: FloatArray) -> bool:
    for x in flat:  # noqa: SIM110 - numba compiles the loop, not a generator in all()
        if not math.isfinite(x):
            return False
    return True


def all_finite(arr: FloatArray) -> bool:
    """Whether every entry of a float array is finite.

    A compiled loop that stops at the first NaN or inf: exact for entries of any size (no
    overflow), silent (no floating-point warnings), and cheaper than one NumPy call.
    """
    return _finite(arr.ravel())


def as_vector(value: ArrayLike, size: int, name: str) -> FloatArray:
    """Return ``value`` as a finite float vector of length ``size`` or raise a typed error."""
    # the hot path's own arrays: one compiled check (ravel: a contiguous copy of a view)
    if (
        type(value) is np.ndarray
        and value.dtype is _F64
        and value.shape == (size,)
        and _finite(value if value.flags.c_contiguous else value.ravel())
    ):
        return value
    arr = real_array(value, name)
    if arr.shape != (size,):
        raise ShapeError(f"{name} must have shape ({size},), got {arr.shape}")
    if not all_finite(arr):
        raise NonFiniteError(f"{name} holds NaN or inf: {arr}")
    return arr


def as_array(value: ArrayLike, shape: tuple[int, ...], name: str) -> FloatArray:
    """Return ``value`` as a finite float array of ``shape`` (``-1`` matches any size)."""
    arr = real_array(value, name)
    if arr.ndim != len(shape) or any(
        s not in (-1, a) for s, a in zip(shape, arr.shape, strict=True)
    ):
        raise ShapeError(f"{name} must have shape {shape}, got {arr.shape}")
    if not all_finite(arr):
        raise NonFiniteError(f"{name} holds NaN or inf")
    return arr


def per_joint(value: ArrayLike, size: int, name: str, *, allow_inf: bool = False) -> FloatArray:
    """A scalar or ``(size,)`` array as a fresh ``(size,)`` float vector (NaN refused).

    ``allow_inf``: ``+-inf`` entries are kept (an absent limit); otherwise they are refused.
    """
    arr = real_array(value, name)
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    elif arr.shape != (size,):
        raise ShapeError(f"{name} must be a scalar or have shape ({size},), got {arr.shape}")
    else:
        arr = arr.copy()
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if bad.any():
        what = "NaN" if allow_inf else "NaN or inf"
        raise NonFiniteError(f"{name} holds {what} at index {int(np.flatnonzero(bad)[0])}")
    return arr


def real_number(value: object, name: str) -> float:
    """``value`` as a float; text, booleans, complex numbers and arrays are refused."""
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in _REAL_KINDS:
        return float(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputTypeError(f"{name} must be a real number, got {_short(value)}")
    return float(value)


def positive(value: object, name: str, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a finite float that is > 0 (or >= 0), or raise a typed error."""
    v = real_number(value, name)
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ParameterError(f"{name} must be finite and {bound}, got {value!r}")
    return v


def integer(value: object, name: str, low: int, high: int | None = None) -> int:
    """Return ``value`` as an ``int`` in ``low..high``, or raise a typed error naming it.

    Booleans, floats (even integral ones) and text are refused; NumPy integers are taken.
    """
    ok = not isinstance(value, bool) and isinstance(value, int | np.integer)
    if ok and low <= value and (high is None or value <= high):
        return int(value)
    bound = f">= {low}" if high is None else f"in {low}..{high}"
    raise ParameterError(f"{name} must be an integer {bound}, got {_short(value)}")


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
