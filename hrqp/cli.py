"""The ``hrqp`` command line."""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hrqp import __version__
from hrqp.errors import HrqpError, ParameterError
from hrqp.scenarios import LAWS
from hrqp.sweep import KINDS

__all__ = ["main"]


def _cmd_urdf(args: argparse.Namespace) -> int:
    from hrqp.urdf import planar_urdf, snake_urdf

    make = planar_urdf if args.kind == "planar" else snake_urdf
    kwargs = {"velocity": args.velocity}
    if args.lower is not None:
        kwargs["lower"] = args.lower
    if args.upper is not None:
        kwargs["upper"] = args.upper
    text = make(args.links, args.link_length, **kwargs)
    if args.output in (None, "-"):
        sys.stdout.write(text)
    else:
        path = Path(args.output)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        print(f"wrote {path}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from hrqp.demo import run_demo

    metrics = run_demo(args.out, loops=args.loops)
    for name, drift in metrics.items():
        print(f"{name:28s} max |q_end - q_start| = {drift:.3e} rad")
    print(f"figure and metrics in {args.out}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from hrqp.runner import run_scenario, write_outputs
    from hrqp.scenarios import load_scenario

    scenario = load_scenario(args.scenario).with_controller(args.controller, args.solver)
    if args.duration_factor != 1.0:
        scenario = scenario.shortened(args.duration_factor)
    if args.self_collision == "off":
        scenario = scenario.without_self_collision()
    from hrqp.plotting import write_figures

    result = run_scenario(scenario, progress=not args.quiet)
    written = write_outputs(result, args.out)
    written += write_figures(result, args.out, gif=not args.no_gif)
    for path in written:
        print(f"wrote {path}")
    for key, value in result.summary().items():
        print(f"  {key:20s} {value}")
    return 0


def _cmd_paper(args: argparse.Namespace) -> int:
    from hrqp.paper import reproduce

    reproduce(
        args.out,
        experiments=args.experiments,
        quick=args.quick,
        gif=not args.no_gif,
        jobs=args.jobs,
    )
    return 0


def _cmd_compare_laws(args: argparse.Namespace) -> int:
    from hrqp.compare import compare_laws

    solvers = [name.strip() for name in args.solvers.split(",") if name.strip()]
    print(compare_laws(args.scenario, solvers, steps=args.steps).table())
    return 0


def _split_list(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


def _cmd_compare(args: argparse.Namespace) -> int:
    import shlex

    from hrqp.report import REFERENCE_LAW, compare_solvers, write_report
    from hrqp.scenarios import load_scenario

    scenarios = [load_scenario(path) for path in args.scenario]
    solvers = _split_list(args.solvers)
    if args.with_gp:
        solvers.append(REFERENCE_LAW)
    links = _int_list(args.links, "--links") if args.links else None

    def show(r: Any) -> None:
        median = r.metrics.tick_us_median if r.metrics is not None else float("nan")
        if not args.quiet:
            print(
                f"{r.scenario:20s} N={r.links:<5d} {r.solver:20s} {r.status:9s} "
                f"success={'yes' if r.success else 'no ':3s} median={median:9.0f} us"
                + (f"  ({r.message[:80]})" if r.message else "")
            )

    runs = compare_solvers(
        scenarios,
        solvers,
        links,
        duration_factor=args.duration_factor,
        time_budget=args.budget,
        progress=show,
    )
    parts = ["hrqp", "compare"]
    for path in args.scenario:
        parts += ["--scenario", path]
    parts += ["--solvers", args.solvers]
    if args.links:
        parts += ["--links", args.links]
    parts += ["--out", args.out]
    if args.duration_factor != 1.0:
        parts += ["--duration-factor", f"{args.duration_factor:g}"]
    if args.budget is not None:
        parts += ["--budget", f"{args.budget:g}"]
    if args.with_gp:
        parts.append("--with-gp")
    command = " ".join(shlex.quote(p) for p in parts)
    md = write_report(runs, args.out, name=args.name, command=command)
    print(f"wrote {md}")
    return 0


def _int_list(text: str, option: str) -> list[int]:
    try:
        return [int(n) for n in _split_list(text)]
    except ValueError as exc:
        raise ParameterError(f"{option} must be comma-separated integers: {exc}") from exc


def _cmd_sweep(args: argparse.Namespace) -> int:
    from hrqp.sweep import SceneConfig, plot_sweep, run_sweep, write_sweep

    sizes = _int_list(args.links, "--links")
    for links in sizes:
        config = SceneConfig(
            links=links,
            obstacles=args.obstacles,
            kinds=None if args.kinds is None else tuple(_split_list(args.kinds)),
            duration=args.duration,
            hold=min(1.0, args.duration / 3) if args.hold is None else args.hold,
            dim=args.dim,
        )
        seeds = range(args.seed, args.seed + args.scenes)
        result = run_sweep(
            config,
            seeds,
            _split_list(args.controllers),
            workers=args.workers,
            batch_size=args.batch_size,
            scheduler=args.scheduler,
            dask_local=args.dask,
        )
        print(f"links: {links}\n{result.table()}")
        print(
            f"{result.n_episodes} episodes in {result.seconds:.1f} s on {result.backend}: "
            f"{result.throughput:.2f} episodes/s"
        )
        if args.out:
            out = Path(args.out) if len(sizes) == 1 else Path(args.out) / f"links{links}"
            written = write_sweep(result, out)
            if args.plot:
                written.append(plot_sweep(result, out / "sweep.png"))
            for path in written:
                print(f"wrote {path}")
    return 0


def _add_urdf(sub: Any) -> None:
    urdf = sub.add_parser("urdf", help="generate the URDF of a planar or snake chain")
    urdf.add_argument("kind", choices=["planar", "snake"], help="chain kind")
    urdf.add_argument("--links", type=int, required=True, help="number of links (joints)")
    urdf.add_argument("--link-length", type=float, default=0.5, help="link length, m")
    urdf.add_argument("--lower", type=float, default=None, help="joint lower limit, rad")
    urdf.add_argument("--upper", type=float, default=None, help="joint upper limit, rad")
    urdf.add_argument("--velocity", type=float, default=2.0, help="joint speed limit, rad/s")
    urdf.add_argument("-o", "--output", default=None, help="output file (none: stdout)")
    urdf.set_defaults(func=_cmd_urdf)


def _add_demo(sub: Any) -> None:
    demo = sub.add_parser("demo", help="repeatability demo of the elastic chain")
    demo.add_argument("--out", default="out/demo", help="output folder")
    demo.add_argument("--loops", type=int, default=10, help="times round the closed tip path")
    demo.set_defaults(func=_cmd_demo)


def _add_run(sub: Any) -> None:
    run = sub.add_parser("run", help="run one scenario file")
    run.add_argument("scenario", help=_SCENARIO_HELP)
    run.add_argument("--out", required=True, help="output folder")
    run.add_argument(
        "--controller",
        default=None,
        choices=list(LAWS),
        help="override the scenario's law (none: the scenario's own)",
    )
    run.add_argument("--solver", default=None, help="override the QP solver (osqp, clarabel, ...)")
    run.add_argument(
        "--duration-factor",
        type=float,
        default=1.0,
        help="run this fraction of the scenario (times scaled alike)",
    )
    run.add_argument(
        "--self-collision",
        choices=("on", "off"),
        default="on",
        help="off: without the scenario's self-repulsion and self-clearance rows (still measured)",
    )
    run.add_argument("--no-gif", action="store_true", help="skip the animation")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=_cmd_run)


def _add_paper(sub: Any) -> None:
    paper = sub.add_parser("paper", help="reproduce the paper's three examples (main job)")
    paper.add_argument("--out", default="out/paper", help="output folder")
    paper.add_argument(
        "--experiments", default=None, help="folder of scenario files (none: the shipped ones)"
    )
    paper.add_argument("--quick", action="store_true", help="shortened runs (smoke test)")
    paper.add_argument("--no-gif", action="store_true", help="skip the animations")
    paper.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="runs at a time, one process each (none: one per CPU core; 1: in this process)",
    )
    paper.set_defaults(func=_cmd_paper)


def _add_compare_laws(sub: Any) -> None:
    compare = sub.add_parser(
        "compare-laws", help="gradient projection against the QP controller on one scenario"
    )
    compare.add_argument("scenario", help=_SCENARIO_HELP)
    compare.add_argument("--solvers", default="osqp,clarabel", help="comma-separated QP backends")
    compare.add_argument(
        "--steps", type=int, default=None, help="run this many ticks (none: the whole scenario)"
    )
    compare.set_defaults(func=_cmd_compare_laws)


def _add_compare(sub: Any) -> None:
    solvers = sub.add_parser(
        "compare",
        help="QP solvers on scenario files at several arm sizes: Markdown report and plots",
    )
    solvers.add_argument("--scenario", action="append", required=True, help=_SCENARIO_HELP)
    solvers.add_argument(
        "--solvers",
        default="osqp,clarabel,daqp,proxqp,quadprog,piqp",
        help="comma-separated QP backends (one not installed is recorded, not fatal)",
    )
    solvers.add_argument(
        "--links", default=None, help="comma-separated arm sizes, e.g. 10,20,100 (none: own)"
    )
    solvers.add_argument("--out", default="out/compare", help="report folder")
    solvers.add_argument("--name", default="solver_comparison", help="report file stem")
    solvers.add_argument(
        "--duration-factor", type=float, default=1.0, help="run this fraction of each scenario"
    )
    solvers.add_argument(
        "--budget", type=float, default=None, help="seconds per run before it is stopped"
    )
    solvers.add_argument(
        "--with-gp", action="store_true", help="add gradient projection (eq. 11) as a reference"
    )
    solvers.add_argument("--quiet", action="store_true", help="no per-run lines")
    solvers.set_defaults(func=_cmd_compare)


def _add_sweep(sub: Any) -> None:
    from hrqp.sweep import KINDS_3D

    sweep = sub.add_parser(
        "sweep",
        help="success rates of controllers on seeded random cluttered scenes (2-D or 3-D)",
        description=(
            "Success rates (target reached, no collision, no limit violation) of controllers on "
            "seeded random scenes, with 95 % Wilson and exact intervals. --dim 2 (default): a "
            "planar arm of 5 m among charged points, walls and boxes. --dim 3: a spatial snake "
            "(alternating yaw/pitch joints, 0.1 m links 2 cm thick, a gently curved start) "
            "reaching for targets (some at the edge of its reach) among solid boxes of random "
            "size and orientation and capsules (beams), placed near its body and the tip's path "
            "but clear of both; the QP keeps d_s = 3 cm from them (exact coal distances). "
            "Example: hrqp sweep --dim 3 --scenes 30 --links 12 --obstacles 6 --controllers "
            "gradient_projection,qp:osqp,qp:clarabel,pseudo_inverse --out DIR --plot"
        ),
    )
    sweep.add_argument("--scenes", type=int, default=20, help="number of scenes (seeds)")
    sweep.add_argument("--seed", type=int, default=0, help="first seed")
    sweep.add_argument(
        "--dim",
        type=int,
        choices=(2, 3),
        default=2,
        help="2: planar arm among charged obstacles; 3: spatial snake among solids",
    )
    sweep.add_argument(
        "--links", default="10", help="comma-separated arm sizes (links), one sweep per size"
    )
    sweep.add_argument("--obstacles", type=int, default=4, help="obstacles (solids) per scene")
    sweep.add_argument(
        "--kinds",
        default=None,
        help=f"obstacle kinds to draw from, among {KINDS} (2-D) or {KINDS_3D} (3-D) "
        "(none: all of the dimension's)",
    )
    sweep.add_argument("--duration", type=float, default=3.0, help="episode length, s")
    sweep.add_argument(
        "--hold", type=float, default=None, help="time at the goal, s (none: min(1, T/3))"
    )
    sweep.add_argument(
        "--controllers",
        default="gradient_projection,qp:osqp",
        help="comma-separated: gradient_projection, pseudo_inverse, impedance, qp:SOLVER",
    )
    sweep.add_argument("--workers", type=int, default=None, help="local processes (none: CPUs)")
    sweep.add_argument("--batch-size", type=int, default=4, help="episodes per task")
    sweep.add_argument(
        "--scheduler", default=None, help="tcp://HOST:PORT of an existing Dask scheduler"
    )
    sweep.add_argument(
        "--dask",
        choices=["local"],
        default=None,
        help="'local': start a Dask LocalCluster with --workers workers",
    )
    sweep.add_argument(
        "--out", default=None, help="folder for sweep.json and sweep.md (per size if several)"
    )
    sweep.add_argument(
        "--plot", action="store_true", help="also write sweep.png (success rates and failures)"
    )
    sweep.set_defaults(func=_cmd_sweep)


def _cmd_serve(args: argparse.Namespace) -> int:
    import asyncio

    from hrqp.service.server import Service, ServiceConfig
    from hrqp.service.servo import ServoConfig

    servo = ServoConfig(
        args.scenario,
        rate_hz=args.rate,
        mode=args.mode,
        command_timeout=args.command_timeout,
        robot_timeout=args.robot_timeout,
        spare_points=args.spare_points,
        spare_lines=args.spare_lines,
        cpu=args.loop_cpu,
        rt_priority=None if args.rt_priority == 0 else args.rt_priority,
    )
    service = Service(ServiceConfig(servo, args.host, args.port, args.token, args.max_rate))

    async def run() -> None:
        ready = asyncio.Event()
        task = asyncio.create_task(service.serve(ready))
        await ready.wait()
        print(f"hrqp: serving {args.scenario} at {args.rate:g} Hz ({args.mode})", flush=True)
        print(f"  view: http://{args.host}:{service.port}/", flush=True)
        print(f"  API:  ws://{args.host}:{service.port}/ws (docs/service.md)", flush=True)
        await task

    asyncio.run(run())
    return 0


def _add_serve(sub: Any) -> None:
    serve = sub.add_parser(
        "serve", help="run a scenario's controller as a service (WebSocket API, live view)"
    )
    serve.add_argument("scenario", help=_SCENARIO_HELP)
    serve.add_argument("--rate", type=float, default=500.0, help="control rate, Hz")
    serve.add_argument("--host", default="127.0.0.1", help="bind address (not loopback: --token)")
    serve.add_argument("--port", type=int, default=8765, help="port (0: any free one)")
    serve.add_argument("--mode", choices=("sim", "robot"), default="sim", help="who integrates")
    serve.add_argument("--token", default=None, help="token every client must present")
    serve.add_argument(
        "--command-timeout", type=float, default=0.1, help="watchdog: s without a target"
    )
    serve.add_argument(
        "--robot-timeout", type=float, default=0.05, help="robot mode: s to wait for joints"
    )
    serve.add_argument("--max-rate", type=float, default=500.0, help="messages/s per client")
    serve.add_argument(
        "--spare-points", type=int, default=4, help="point-obstacle slots for add_obstacle"
    )
    serve.add_argument("--spare-lines", type=int, default=2, help="line-obstacle slots")
    serve.add_argument(
        "--loop-cpu", type=int, default=None, help="pin the loop to this CPU (the server: the rest)"
    )
    serve.add_argument(
        "--rt-priority",
        type=int,
        default=50,
        help="SCHED_FIFO priority for the loop where permitted (0: normal priority)",
    )
    serve.set_defaults(func=_cmd_serve)


_SCENARIO_HELP = "scenario TOML file, or a shipped scenario's name (e.g. limits10)"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``hrqp`` command."""
    parser = argparse.ArgumentParser(prog="hrqp", description=__doc__)
    parser.add_argument("--version", action="version", version=f"hrqp {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser = functools.partial(
        sub.add_parser, formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    for add in (_add_urdf, _add_demo, _add_run, _add_paper, _add_compare_laws, _add_compare):
        add(sub)
    _add_sweep(sub)
    _add_serve(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``hrqp`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except HrqpError as exc:
        print(f"hrqp: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
