"""The ``hrqp`` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from hrqp import __version__
from hrqp.errors import HrqpError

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
    result = run_scenario(scenario, progress=not args.quiet)
    for path in write_outputs(result, args.out, gif=not args.no_gif):
        print(f"wrote {path}")
    for key, value in result.metrics.items():
        print(f"  {key:20s} {value}")
    return 0


def _cmd_paper(args: argparse.Namespace) -> int:
    from hrqp.paper import reproduce

    reproduce(args.out, experiments=args.experiments, quick=args.quick, gif=not args.no_gif)
    return 0


def _cmd_compare_laws(args: argparse.Namespace) -> int:
    from hrqp.compare import compare_laws

    solvers = [name.strip() for name in args.solvers.split(",") if name.strip()]
    print(compare_laws(args.scenario, solvers, steps=args.steps).table())
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``hrqp`` command."""
    parser = argparse.ArgumentParser(prog="hrqp", description=__doc__)
    parser.add_argument("--version", action="version", version=f"hrqp {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    urdf = sub.add_parser("urdf", help="generate the URDF of a planar or snake chain")
    urdf.add_argument("kind", choices=["planar", "snake"])
    urdf.add_argument("--links", type=int, required=True, help="number of links (joints)")
    urdf.add_argument("--link-length", type=float, default=0.5, help="metres (default 0.5)")
    urdf.add_argument("--lower", type=float, default=None, help="joint lower limit, rad")
    urdf.add_argument("--upper", type=float, default=None, help="joint upper limit, rad")
    urdf.add_argument("--velocity", type=float, default=2.0, help="joint speed limit, rad/s")
    urdf.add_argument("-o", "--output", default=None, help="output file (default: stdout)")
    urdf.set_defaults(func=_cmd_urdf)

    demo = sub.add_parser("demo", help="repeatability demo of the elastic chain")
    demo.add_argument("--out", default="out/demo", help="output folder")
    demo.add_argument("--loops", type=int, default=10)
    demo.set_defaults(func=_cmd_demo)

    run = sub.add_parser("run", help="run one scenario file")
    run.add_argument("scenario", help="scenario TOML file")
    run.add_argument("--out", required=True, help="output folder")
    run.add_argument(
        "--controller",
        default=None,
        help="override: gradient_projection, pseudo_inverse, impedance or qp",
    )
    run.add_argument("--solver", default=None, help="override the QP solver (osqp, clarabel, ...)")
    run.add_argument(
        "--duration-factor",
        type=float,
        default=1.0,
        help="run this fraction of the scenario (times scaled alike)",
    )
    run.add_argument("--no-gif", action="store_true", help="skip the animation")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=_cmd_run)

    paper = sub.add_parser("paper", help="reproduce the paper's three examples (main job)")
    paper.add_argument("--out", default="out/paper", help="output folder")
    paper.add_argument("--experiments", default="experiments", help="folder of scenario files")
    paper.add_argument("--quick", action="store_true", help="shortened runs (smoke test)")
    paper.add_argument("--no-gif", action="store_true", help="skip the animations")
    paper.set_defaults(func=_cmd_paper)

    compare = sub.add_parser(
        "compare-laws", help="gradient projection against the QP controller on one scenario"
    )
    compare.add_argument("scenario", help="scenario file, e.g. experiments/limits10.toml")
    compare.add_argument("--solvers", default="osqp,clarabel", help="comma-separated QP backends")
    compare.add_argument("--steps", type=int, default=None, help="override the number of ticks")
    compare.set_defaults(func=_cmd_compare_laws)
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
