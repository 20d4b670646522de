"""Eager compilation of the compiled kernels that Python calls.

A kernel declared with :func:`kernel` and its argument types is compiled (or loaded from
numba's on-disk cache) when its module is imported, never at its first call: that call may come
in the middle of a control loop, on a rarely taken path (the braking check, a row added by the
step check), where loading it would cost a tick many times its usual time. Kernels called only
from other kernels are compiled with their callers and need no declaration.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numba
from numba import types

__all__ = [
    "A1",
    "A2",
    "B1",
    "BOOL",
    "C1",
    "C2",
    "F1",
    "F2",
    "F3",
    "FLOAT",
    "I1",
    "I8",
    "INT",
    "LIMITS",
    "READONLY_F1",
    "kernel",
]

FLOAT, INT, BOOL = types.float64, types.int64, types.boolean
F1, F2, F3 = types.float64[::1], types.float64[:, ::1], types.float64[:, :, ::1]
"""C-contiguous float arrays of 1, 2 and 3 dimensions."""
A1, A2 = types.float64[:], types.float64[:, :]
"""Float arrays of 1 and 2 dimensions, any layout (strided views)."""
READONLY_F1 = types.Array(types.float64, 1, "C", readonly=True)
C1 = types.complex128[::1]
C2 = types.complex128[:, ::1]
I1, I8, B1 = types.int64[::1], types.int8[::1], types.boolean[::1]
LIMITS = types.UniTuple(types.float64, 3)
"""The clearance kernels' ``(d_s, d_i, rate)``."""

_F = TypeVar("_F", bound=Callable[..., Any])


def kernel(*signatures: tuple[types.Type, ...]) -> Callable[[_F], _F]:
    """``numba.njit`` compiled at import for each tuple of argument types, with the disk cache."""
    return numba.njit(list(signatures), cache=True)
