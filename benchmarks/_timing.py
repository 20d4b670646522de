"""Timing helpers shared by the benchmarks: medians of many repetitions, machine description."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from hrqp.report import machine

__all__ = ["loglog_slope", "machine", "median_us"]


def median_us(fn: Callable[[], object], *, repeat: int = 2000, warmup: int = 200) -> float:
    """Median wall time of ``fn()`` in microseconds."""
    for _ in range(warmup):
        fn()
    samples = np.empty(repeat)
    for i in range(repeat):
        start = time.perf_counter()
        fn()
        samples[i] = time.perf_counter() - start
    return float(np.median(samples) * 1e6)


def loglog_slope(sizes: list[int], times: list[float]) -> float:
    """Slope of log(time) against log(size) between the last two sizes."""
    return float(np.log(times[-1] / times[-2]) / np.log(sizes[-1] / sizes[-2]))
