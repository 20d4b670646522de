"""Timing helpers shared by the benchmarks: medians of many repetitions, machine description."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable

import numpy as np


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


def machine() -> str:
    """One line describing this machine and the numerical stack."""
    import numpy
    import pinocchio

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if "model name" in line)
    except (OSError, StopIteration):
        pass
    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {numpy.__version__}, pinocchio {pinocchio.__version__}"
    )


def loglog_slope(sizes: list[int], times: list[float]) -> float:
    """Slope of log(time) against log(size) between the last two sizes."""
    return float(np.log(times[-1] / times[-2]) / np.log(sizes[-1] / sizes[-2]))
