"""Benchmark: hrqp against pink on the same planar arms and the same task, N = 10 to 1000.

Run: ``python benchmarks/bench_pink.py [--quick] [--sizes 10,20,...] [--budget-gb 4]``
(needs the ``bench`` extra: ``pip install -e ".[bench]"``). Prints Markdown tables for
docs/performance.md.

Arm: ``hrqp.urdf.planar_urdf(N, 10/N)`` (total length 10 m, URDF default limits +-pi rad and
2 rad/s), the same URDF text for both libraries, starting at ``q = 0.02`` rad per joint.
Task: the tip follows a circle of radius 0.8 m (``x0 + 0.8 (cos t - 1, sin t)``), dt = 10 ms,
as a P-controller with the same gain on both sides (hrqp ``task_gain = 10/s``; pink FrameTask
``gain = 0.1`` per tick = 10/s, position cost 1, orientation cost 0), no feed-forward, plus a
low-weight posture toward the start (pink PostureTask cost 1e-3; hrqp StiffnessPotential K = 1
in the null space). Limits: the URDF position and velocity limits on both sides (pink's
default ``ConfigurationLimit`` + ``VelocityLimit``; hrqp's ``default_limits``).

Timed per tick: the controller step plus the integration (``solve_ik`` +
``Configuration.integrate_inplace``, which recomputes pink's kinematics; ``QPController.step`` +
``Arm.integrate``). Each (library, N) runs in a fresh process, which also gives its peak RSS.
Pink needs a Pinocchio ``Data`` (about 67 N^3 bytes, measured); sizes where that exceeds the
memory budget are skipped and reported as such.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time

import numpy as np
from _timing import machine

SIZES = [10, 20, 50, 100, 200, 300, 500, 1000]
DT = 0.01
TASK_GAIN = 10.0
DATA_BYTES_PER_N3 = 67.0  # measured: pin.Data of a planar chain, 50 <= N <= 200
HRQP_VARIANTS = ("qp:osqp", "qp:daqp", "qp:clarabel", "gradient_projection")
PINK_VARIANTS = ("daqp", "osqp")


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _reference(x0: np.ndarray, t: float) -> np.ndarray:
    return x0 + 0.8 * np.array([np.cos(t) - 1.0, np.sin(t)])


def _ticks(n: int, quick: bool) -> int:
    if quick:
        return 60
    return 400 if n <= 100 else (150 if n <= 300 else 60)


def child_hrqp(n: int, ticks: int) -> dict:
    from hrqp import Arm, GradientProjection, StiffnessPotential
    from hrqp.qp import QPController
    from hrqp.urdf import planar_urdf

    base = _rss_mb()
    arm = Arm.from_urdf(planar_urdf(n, 10.0 / n, lower=-np.pi, upper=np.pi, velocity=2.0))
    q0 = np.full(n, 0.02)
    x0 = arm.tip_position(q0)
    out: dict = {"base_mb": base}
    for variant in HRQP_VARIANTS:
        posture = StiffnessPotential(1.0, q0, arm)
        if variant == "gradient_projection":
            ctrl = GradientProjection(arm, posture, task_gain=TASK_GAIN)
        else:
            ctrl = QPController(arm, posture, variant.split(":")[1], task_gain=TASK_GAIN)
        q = q0.copy()
        samples, errors = np.empty(ticks), np.empty(ticks)
        for i in range(ticks):
            target = _reference(x0, i * DT)
            start = time.perf_counter()
            qdot = ctrl.step(q, target, DT)
            q = arm.integrate(q, DT * qdot)
            samples[i] = time.perf_counter() - start
            errors[i] = np.linalg.norm(arm.tip_position(q) - _reference(x0, (i + 1) * DT))
        out[variant] = {
            "tick_us": float(np.median(samples[ticks // 10 :]) * 1e6),
            "error_m": float(np.mean(errors[ticks // 10 :])),
        }
    out["peak_mb"] = _rss_mb()
    return out


def child_pink(n: int, ticks: int) -> dict:
    import warnings

    warnings.filterwarnings("ignore")  # qpsolvers' dense-to-sparse conversion notice
    import pink
    import pinocchio as pin
    from pink.tasks import FrameTask, PostureTask

    from hrqp import Arm
    from hrqp.urdf import planar_urdf

    base = _rss_mb()
    text = planar_urdf(n, 10.0 / n, lower=-np.pi, upper=np.pi, velocity=2.0)
    model = pin.buildModelFromXML(text)
    data = model.createData()
    after_data = _rss_mb()
    arm = Arm.from_urdf(text)  # only for the task-plane mapping
    q0 = np.full(n, 0.02)
    x0 = arm.tip_position(q0)
    out: dict = {"base_mb": base, "data_mb": after_data - base}
    for solver in PINK_VARIANTS:
        config = pink.Configuration(model, data, q0.copy(), copy_data=False)
        tip = FrameTask("tip", position_cost=1.0, orientation_cost=0.0, gain=TASK_GAIN * DT)
        posture = PostureTask(cost=1e-3)
        posture.set_target(q0)
        tasks = [tip, posture]
        samples, errors = np.empty(ticks), np.empty(ticks)
        for i in range(ticks):
            target = arm.to_world(_reference(x0, i * DT))
            tip.set_target(pin.SE3(np.eye(3), target))
            start = time.perf_counter()
            v = pink.solve_ik(config, tasks, DT, solver=solver, safety_break=False)
            config.integrate_inplace(v, DT)
            samples[i] = time.perf_counter() - start
            reached = config.get_transform_frame_to_world("tip").translation
            errors[i] = np.linalg.norm(reached - arm.to_world(_reference(x0, (i + 1) * DT)))
        out[solver] = {
            "tick_us": float(np.median(samples[ticks // 10 :]) * 1e6),
            "error_m": float(np.mean(errors[ticks // 10 :])),
        }
    out["peak_mb"] = _rss_mb()
    return out


def run_child(lib: str, n: int, ticks: int, timeout: float) -> dict:
    cmd = [sys.executable, __file__, "--child", lib, str(n), str(ticks)]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"over {timeout:.0f} s"}
    if res.returncode != 0:
        tail = (res.stderr.strip().splitlines() or ["?"])[-1]
        return {"error": f"exit {res.returncode}: {tail[:120]}"}
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    args = sys.argv[1:]
    if args and args[0] == "--child":
        lib, n, ticks = args[1], int(args[2]), int(args[3])
        print(json.dumps(child_hrqp(n, ticks) if lib == "hrqp" else child_pink(n, ticks)))
        return
    quick = "--quick" in args
    sizes = SIZES
    budget_gb = 4.0
    if "--sizes" in args:
        sizes = [int(s) for s in args[args.index("--sizes") + 1].split(",")]
    if "--budget-gb" in args:
        budget_gb = float(args[args.index("--budget-gb") + 1])
    print(f"machine: {machine()}")
    print(f"command: python benchmarks/bench_pink.py {' '.join(args)}".rstrip())
    print(f"pink memory budget for pin.Data: {budget_gb:g} GB (predicted 67 N^3 bytes)\n")
    rows = []
    for n in sizes:
        ticks = _ticks(n, quick)
        h = run_child("hrqp", n, ticks, timeout=600)
        predicted_gb = DATA_BYTES_PER_N3 * n**3 / 1e9
        if predicted_gb > budget_gb:
            p = {"skipped": f"pin.Data would need ~{predicted_gb:.1f} GB > {budget_gb:g} GB"}
        else:
            p = run_child("pink", n, ticks, timeout=600)
        rows.append((n, ticks, h, p))
        print(f"N={n}: hrqp {h}\n      pink {p}", file=sys.stderr)

    def cell(d: dict, key: str, field: str = "tick_us", fmt: str = ".0f") -> str:
        return format(d[key][field], fmt) if key in d else "—"

    print(
        "| N | ticks | hrqp qp:osqp (µs) | hrqp qp:daqp | hrqp qp:clarabel | hrqp GP (eq. 11) "
        "| pink daqp (µs) | pink osqp | osqp hrqp/pink | daqp hrqp/pink "
        "| peak RSS hrqp / pink (MB) | pink Data (MB) |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    notes = []
    for n, ticks, h, p in rows:
        if "error" in h:
            notes.append(f"N = {n}: hrqp failed: {h['error']}")
        if "skipped" in p or "error" in p:
            notes.append(f"N = {n}: pink {p.get('skipped') or 'failed: ' + p['error']}")
        r_osqp = r_daqp = "—"
        if "osqp" in p and "qp:osqp" in h:
            r_osqp = f"{h['qp:osqp']['tick_us'] / p['osqp']['tick_us']:.2f}"
        if "daqp" in p and "qp:daqp" in h:
            r_daqp = f"{h['qp:daqp']['tick_us'] / p['daqp']['tick_us']:.2f}"
        mem_p = f"{p['peak_mb']:.0f}" if "peak_mb" in p else "—"
        mem_h = f"{h['peak_mb']:.0f}" if "peak_mb" in h else "—"
        data = f"{p['data_mb']:.0f}" if "data_mb" in p else "—"
        print(
            f"| {n} | {ticks} | {cell(h, 'qp:osqp')} | {cell(h, 'qp:daqp')} "
            f"| {cell(h, 'qp:clarabel')} | {cell(h, 'gradient_projection')} "
            f"| {cell(p, 'daqp')} | {cell(p, 'osqp')} | {r_osqp} | {r_daqp} "
            f"| {mem_h} / {mem_p} | {data} |"
        )
    print("\nMean tip error over the run (m), same task on both sides:\n")
    print("| N | hrqp qp:osqp | hrqp qp:daqp | hrqp GP | pink daqp | pink osqp |")
    print("|---:|---:|---:|---:|---:|---:|")
    for n, _, h, p in rows:
        print(
            f"| {n} | {cell(h, 'qp:osqp', 'error_m', '.2e')}"
            f" | {cell(h, 'qp:daqp', 'error_m', '.2e')}"
            f" | {cell(h, 'gradient_projection', 'error_m', '.2e')}"
            f" | {cell(p, 'daqp', 'error_m', '.2e')} | {cell(p, 'osqp', 'error_m', '.2e')} |"
        )
    if notes:
        print("\n" + "\n".join(f"- {line}" for line in notes))
    if "--plot" in args:
        plot(rows, args[args.index("--plot") + 1])


def plot(rows: list, path: str) -> None:
    """Tick time against N on log-log axes, hrqp and pink, one line per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    series = [
        ("hrqp", "qp:osqp", "hrqp QP, OSQP", "-o"),
        ("hrqp", "qp:clarabel", "hrqp QP, Clarabel", "-s"),
        ("hrqp", "qp:daqp", "hrqp QP, daqp (qpsolvers)", "-^"),
        ("hrqp", "gradient_projection", "hrqp gradient projection", "-d"),
        ("pink", "daqp", "pink, daqp", "--^"),
        ("pink", "osqp", "pink, osqp", "--o"),
    ]
    for lib, key, label, style in series:
        pts = [
            (n, (h if lib == "hrqp" else p)[key]["tick_us"])
            for n, _, h, p in rows
            if key in (h if lib == "hrqp" else p)
        ]
        if pts:
            ax.loglog(*zip(*pts, strict=True), style, label=label)
    ax.set_xlabel("links N")
    ax.set_ylabel("tick median (µs)")
    ax.set_title("hrqp against pink, same task (pink stops where pin.Data exceeds 4 GB)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
