"""Median wall times of the Coulomb kernels and of ElectricPotential (value + gradients).

Run: python benchmarks/bench_coulomb.py [--warm-heap]

The field lines time ``ElectricPotential.value_and_gradient`` (kernels plus the O(N) joint
mapping, the issue's quantity) with its per-state cache cleared before each call, and one
control tick (``value_and_gradient`` then ``singular_distance`` on the same state).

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

from hrqp import Arm
from hrqp import coulomb as cm
from hrqp.electric import ElectricPotential
from hrqp.obstacles import LineCharge, PointCharge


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


def field_scene(kind: str, n: int, n_pt: int, n_seg: int, rng: np.random.Generator):
    """An arm of total length 10 m and obstacles in a 6 m box off its reach's centre."""
    arm = (Arm.planar if kind == "planar" else Arm.snake)(n, 10.0 / n)
    d = arm.task_dim
    q = rng.uniform(-0.3, 0.3, size=arm.nq)
    centre = np.r_[5.0, 4.0, np.zeros(d - 2)]
    obs: list = [PointCharge(rng.uniform(-3, 3, size=d) + centre) for _ in range(n_pt)]
    for _ in range(n_seg):
        c = rng.uniform(-3, 3, size=d) + centre
        obs.append(LineCharge(c, c + rng.normal(size=d)))
    return arm, q, ElectricPotential(arm, obs)


def bench_field(rng: np.random.Generator) -> None:
    for kind in ("planar", "snake"):
        for n, n_pt, n_seg, reps in ((20, 8, 0, 5000), (1000, 25, 25, 200)):
            arm, q, field = field_scene(kind, n, n_pt, n_seg, rng)
            state = arm.kinematics(q)

            def once(field=field, q=q, state=state):
                field._cache = None  # time a fresh evaluation, not the per-state cache
                return field.value_and_gradient(state)

            def tick(field=field, q=q, state=state):
                field._cache = None
                field.value_and_gradient(state)
                return field.singular_distance(state)

            t_vg = median_time(once, reps)
            t_tick = median_time(tick, reps)
            t_map = median_time(partial(state.joint_torques, np.ones_like(state.points)), reps)
            seg = ""
            if n_seg:  # the field's segment-segment part: the chain kernel on the chain points
                obs, pts = field.obstacles, state.points
                m = pts.shape[0]
                chain = partial(
                    cm.ss_nodes, np.ascontiguousarray(pts.T), slice(0, m - 1), slice(1, m),
                    obs.seg_starts, obs.seg_ends, field.link_charge, obs.seg_charges, field.k, True,
                )  # fmt: skip
                seg = f"  (segment-segment part {median_time(chain, reps) * 1e6:8.1f} us)"
            print(
                f"field {kind:6s} {n:5d} links x ({n_pt} points + {n_seg} segments):"
                f"  value+joint grad {t_vg * 1e6:8.1f} us{seg}"
                f"  (joint mapping alone {t_map * 1e6:6.1f} us)"
                f"  tick incl. singular_distance {t_tick * 1e6:8.1f} us"
            )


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
    bench_field(rng)


if __name__ == "__main__":
    main()
