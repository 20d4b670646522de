"""The closed-loop safety audit at scale: many more seeded scenes than the test suite runs.

Run: ``python benchmarks/bench_audit.py [--scenes N]`` (prints the Markdown table of
docs/performance.md). Each category draws ``N`` scenes with :func:`hrqp.audit.random_scene`
(planar arms and spatial snakes, point and line obstacles, reachable, unreachable and moving
targets) and runs them with :func:`hrqp.audit.audit`, whose oracle is the closed-form distances
of :mod:`hrqp.coulomb`. A violation is a tick that leaves the clearance below
``min(before, d_s) - 1e-6``; an unflagged one is a violation after which the status still
claimed the clearance.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

from _timing import machine
from rich.progress import Progress

from hrqp.audit import AuditResult, audit, random_scene

CATEGORIES = {
    # name: (first seed, scene options, solver)
    "static, OSQP": (100_000, {"moving": False}, "osqp"),
    "static, Clarabel": (200_000, {"moving": False}, "clarabel"),
    "static, acceleration limit": (300_000, {"moving": False, "accelerated": True}, "osqp"),
    "moving <= 5 cm/s": (400_000, {"moving": True, "max_speed": 0.05}, "osqp"),
    "moving <= 5 cm/s, acceleration limit": (
        500_000,
        {"moving": True, "max_speed": 0.05, "accelerated": True},
        "osqp",
    ),
    "moving <= 25 cm/s (beyond the bound)": (600_000, {"moving": True, "max_speed": 0.25}, "osqp"),
}


def summarise(name: str, results: list[AuditResult], seconds: float) -> str:
    """One Markdown row for a category."""
    codes: Counter[str] = Counter()
    for r in results:
        codes.update(r.codes)
    ticks = sum(r.ticks for r in results)
    errors = sum(r.error is not None for r in results)
    excess = max(max(r.position_excess, r.speed_excess) for r in results)
    lowest = min(r.min_clearance for r in results)
    others = ", ".join(f"{c}: {n}" for c, n in codes.most_common() if c != "optimal")
    return (
        f"| {name} | {len(results)} | {ticks} | {sum(r.nan_commands for r in results)} "
        f"| {excess:.1e} | {sum(r.violations for r in results)} "
        f"| {sum(r.unflagged for r in results)} | {lowest:.4f} | {errors} "
        f"| {others} | {seconds:.0f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=200, help="scenes per category")
    args = parser.parse_args()
    print(f"machine: {machine()}\n")
    print(
        "| category | scenes | ticks | NaN commands | largest limit excess | violations "
        "| unflagged | lowest clearance (m) | errors | other status codes (ticks) | seconds |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|")
    rows = []
    with Progress(transient=True) as progress:
        for name, (first, options, solver) in CATEGORIES.items():
            task = progress.add_task(name, total=args.scenes)
            start, results = time.perf_counter(), []
            for seed in range(first, first + args.scenes):
                results.append(audit(random_scene(seed, **options), solver))
                progress.advance(task)
            rows.append(summarise(name, results, time.perf_counter() - start))
    print("\n".join(rows))


if __name__ == "__main__":
    main()
