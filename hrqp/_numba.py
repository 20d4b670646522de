"""Eager compilation of the compiled kernels that Python calls.

A kernel declared with :func:`kernel` and its argument types is compiled (or loaded from
numba's on-disk cache) when its module is imported, never at its first call: that call may come
in the middle of a control loop, on a rarely taken path (the braking check, a row added by the
step check), where loading it would cost a tick many times its usual time. Kernels called only
from other kernels are compiled with their callers and need no declaration.

On a cold cache (a fresh install, another numba) the first import compiles in parallel. The
first kernel's compilation finds no cache entry; the import then starts ``jobs - 1`` helper
Python processes that import hrqp and compile their share of the kernels (every ``jobs``-th in
declaration order, which is the same in every process) into the same on-disk cache, while this
process compiles its own share. The processes go through the kernels in the same order
(declaration order) and each compiles those it claims first (an exclusive file per kernel in a
shared folder), so the work spreads by itself. The other kernels are loaded from the cache
when ``hrqp``'s import ends (:func:`finish_cold_compile`), or compiled here where a helper
failed: every kernel is compiled by then, as on one core. ``HRQP_COMPILE_JOBS`` sets ``jobs``
(default: the CPUs this process may run on, at most :data:`MAX_JOBS`; ``1`` compiles in this
process alone).

Shared with the kernels: their argument types, and :func:`row_dot`, the long dot product summed
in vector lanes (:data:`SUMS`).
"""

from __future__ import annotations

import atexit
import itertools
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from typing import Any, TypeVar

import numba
from numba import types

from hrqp.errors import ParameterError

__all__ = [
    "A1",
    "A2",
    "B1",
    "BOOL",
    "C1",
    "C2",
    "CLAIMS_ENV",
    "COMPLEX",
    "F1",
    "F2",
    "F3",
    "FLOAT",
    "I1",
    "I8",
    "INT",
    "JOBS_ENV",
    "LIMITS",
    "MAX_JOBS",
    "READONLY_F1",
    "SUMS",
    "ColdCompile",
    "finish_cold_compile",
    "kernel",
    "row_dot",
]

FLOAT, INT, BOOL = types.float64, types.int64, types.boolean
F1, F2, F3 = types.float64[::1], types.float64[:, ::1], types.float64[:, :, ::1]
"""C-contiguous float arrays of 1, 2 and 3 dimensions."""
A1, A2 = types.float64[:], types.float64[:, :]
"""Float arrays of 1 and 2 dimensions, any layout (strided views)."""
READONLY_F1 = types.Array(types.float64, 1, "C", readonly=True)
COMPLEX = types.complex128
C1 = types.complex128[::1]
C2 = types.complex128[:, ::1]
I1, I8, B1 = types.int64[::1], types.int8[::1], types.boolean[::1]
LIMITS = types.UniTuple(types.float64, 3)
"""The clearance kernels' ``(d_s, d_i, rate)``."""

SUMS = {"reassoc", "contract"}
"""Fast-math flags for long dot products: reassociation lets the compiler sum in vector lanes
(about twice as fast over 1000 entries), contraction fuses multiply and add. Neither changes
how NaN and inf propagate; such a sum differs from a sequential one by rounding only, and is
the same from run to run on one machine (the compiled code is)."""


@numba.njit(cache=True, fastmath=SUMS)
def row_dot(a, r, v, n) -> float:
    """``a[r, :n] . v[:n]``, summed in vector lanes (:data:`SUMS`)."""
    s = 0.0
    for j in range(n):
        s += a[r, j] * v[j]
    return s


JOBS_ENV = "HRQP_COMPILE_JOBS"
"""Environment variable: processes that share a cold compilation (``1``: this one alone)."""
CLAIMS_ENV = "HRQP_COMPILE_CLAIMS"
"""Environment variable of a helper process: the folder of a cold compilation's claims."""
MAX_JOBS = 8
HELPER_TIMEOUT = 1800.0
"""Seconds this process waits for the helpers before it compiles their share itself."""

_F = TypeVar("_F", bound=Callable[..., Any])


class ColdCompile:
    """A cold compilation shared between processes through a folder of ``claims``.

    Kernel ``index`` (in declaration order) is the process's that creates the file ``index``
    in ``claims`` first; the others are ``deferred``. The importing process holds the
    ``helpers`` it started, waits for them and then compiles its deferred kernels (loaded from
    the cache, or compiled where a helper failed).
    """

    def __init__(self, claims: str) -> None:
        self.claims = claims
        self.helpers: list[subprocess.Popen] = []
        self.deferred: list[tuple[Any, tuple[tuple[types.Type, ...], ...]]] = []

    def owns(self, index: int) -> bool:
        """Claim kernel ``index``: whether this process is the first to, and so compiles it."""
        try:
            os.close(os.open(os.path.join(self.claims, str(index)), _CLAIM))
        except OSError:  # claimed already (or the folder is gone: the importer has finished)
            return False
        return True

    def finish(self) -> None:
        """Wait for the helpers, then compile the deferred kernels (cache hits where they did)."""
        for helper in self.helpers:
            try:
                helper.wait(timeout=HELPER_TIMEOUT)
            except subprocess.TimeoutExpired:
                helper.kill()
        for dispatcher, signatures in self.deferred:
            _compile(dispatcher, signatures)
        self.deferred.clear()
        shutil.rmtree(self.claims, ignore_errors=True)


_CLAIM = os.O_CREAT | os.O_EXCL | os.O_WRONLY


def _compile(dispatcher: Any, signatures: tuple[tuple[types.Type, ...], ...]) -> None:
    """What ``numba.njit(signatures)`` does: compile each, then allow no other."""
    for signature in signatures:
        dispatcher.compile(signature)
    dispatcher.disable_compile()


def _helper_share() -> ColdCompile | None:
    """A helper process's part in a cold compilation (:data:`CLAIMS_ENV`), else ``None``."""
    claims = os.environ.get(CLAIMS_ENV)
    return ColdCompile(claims) if claims else None


def _jobs() -> int:
    value = os.environ.get(JOBS_ENV)
    if value:
        if not value.isdigit() or int(value) < 1:
            raise ParameterError(f"{JOBS_ENV} must be a whole number >= 1, got {value!r}")
        return int(value)
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(MAX_JOBS, cpus or 1))


def _start_helpers(first: Any) -> ColdCompile | None:
    """A cold compilation shared with helper processes, if ``first`` found the cache cold."""
    stats = first.stats
    jobs = _jobs()
    if jobs == 1 or not sum(stats.cache_misses.values()):
        return None
    if not os.access(stats.cache_path, os.W_OK):  # nothing a helper compiles could be shared
        return None
    try:
        claims = tempfile.mkdtemp(prefix="hrqp-compile-")
    except OSError:  # no temporary folder: compile here alone
        return None
    atexit.register(shutil.rmtree, claims, ignore_errors=True)  # should the import fail
    session = ColdCompile(claims)
    session.owns(0)  # compiled already, here
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    code = f"import sys; sys.path.insert(0, {root!r}); import hrqp"
    for _ in range(1, jobs):
        try:
            helper = subprocess.Popen(
                [sys.executable, "-c", code],
                env={**os.environ, CLAIMS_ENV: claims},
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        except OSError:  # no more processes: those started share the work
            break
        session.helpers.append(helper)
    return session if session.helpers else None


_session: ColdCompile | None = _helper_share()
_count = itertools.count()


def kernel(*signatures: tuple[types.Type, ...]) -> Callable[[_F], _F]:
    """``numba.njit`` compiled at import for each tuple of argument types, with the disk cache.

    Kernels release the GIL (they touch no Python object), so that two threads can run them at
    once (the step control's probe beside the tick's own field evaluation). During a cold
    compilation shared with helper processes (module docstring), a kernel that is not this
    process's share is compiled (or loaded) at :func:`finish_cold_compile`.
    """

    def decorate(function: _F) -> _F:
        global _session
        index = next(_count)
        dispatcher = numba.njit(cache=True, nogil=True)(function)
        if _session is not None and not _session.owns(index):
            _session.deferred.append((dispatcher, signatures))
            return dispatcher
        _compile(dispatcher, signatures)
        if index == 0 and _session is None:
            _session = _start_helpers(dispatcher)
        return dispatcher

    return decorate


def finish_cold_compile() -> None:
    """End a cold compilation shared with helpers: every kernel compiled (``hrqp``'s import).

    In a helper process the deferred kernels are the other processes' and stay uncompiled.
    """
    global _session
    session, _session = _session, None
    if session is not None and session.helpers:
        session.finish()
