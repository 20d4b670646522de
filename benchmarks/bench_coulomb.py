"""Median wall times of the Coulomb kernels (value + gradients).

Run: python benchmarks/bench_coulomb.py [--warm-heap]

``--warm-heap`` first allocates and frees one 32 MB array. glibc then raises its mmap/trim
thresholds, so the ~200 kB temporaries of the kernels are recycled instead of being mapped
(and page-faulted) afresh on every call -- the state of any long-running process that has ever
held a large array.
"""

from __future__ import annotations

import sys
import time
from functools import partial

import numpy as np

from hrqp import coulomb as cm


def median_time(fn, reps: int) -> float:
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def arm(n: int, dim: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random planar/spatial chain of n unit-ish links."""
    steps = rng.normal(size=(n, dim))
    steps /= np.linalg.norm(steps, axis=1, keepdims=True) * n / 10.0
    joints = np.vstack([np.zeros(dim), np.cumsum(steps, axis=0)])
    return joints[:-1], joints[1:]


def main() -> None:
    if "--warm-heap" in sys.argv:
        big = np.ones(4_000_000)
        del big
    rng = np.random.default_rng(0)
    print(f"numpy {np.__version__}, warm heap: {'--warm-heap' in sys.argv}")
    for dim in (2, 3):
        for n_seg, n_obs, reps in ((1000, 25, 200), (20, 8, 5000)):
            a, b = arm(n_seg, dim, rng)
            q = np.full(n_seg, 0.1)
            pts = rng.uniform(-3, 3, size=(n_obs, dim)) + 5.0
            qp = np.ones(n_obs)
            c = rng.uniform(-3, 3, size=(n_obs, dim)) + 5.0
            d = c + rng.normal(size=(n_obs, dim))
            qs = np.ones(n_obs)
            pt_args = (a, b, q, pts, qp)
            ss_args = (a, b, q, c, d, qs)
            t_pt = median_time(partial(cm.point_segment_energy, *pt_args), reps)
            t_ss = median_time(partial(cm.segment_segment_energy, *ss_args), reps)
            t_ptv = median_time(partial(cm.point_segment_energy, *pt_args, gradient=False), reps)
            t_ssv = median_time(partial(cm.segment_segment_energy, *ss_args, gradient=False), reps)
            print(
                f"{dim}D  {n_seg:5d} links x {n_obs:3d}:"
                f"  point+grad {t_pt * 1e6:8.1f} us  (value only {t_ptv * 1e6:8.1f} us)"
                f"  segment+grad {t_ss * 1e6:8.1f} us  (value only {t_ssv * 1e6:8.1f} us)"
                f"  total+grad {(t_pt + t_ss) * 1e6:8.1f} us"
            )


if __name__ == "__main__":
    main()
