"""Example client of ``hrqp serve``: stream a circle to the servo loop and report the tracking.

Run the service in one terminal, this script in another::

    hrqp serve servo20 --rate 500            # ws://127.0.0.1:8765/ws, the view at :8765/
    python experiments/servo_client.py --seconds 10

(``--port`` if the service runs on another port, ``--host`` and ``--token`` for a service bound
beyond loopback with ``hrqp serve ... --host ADDR --token SECRET``.) Open the view in a browser
beside it to watch the arm.

What it does: connects (:class:`hrqp.service.client.Client`), presents the token, subscribes to
the state at 50 Hz, and streams ``set_target`` at ``--rate`` (100 Hz) for ``--seconds``: the
target goes round a circle of ``--radius`` (0.5 m) about the tip's position at the start, once
every ``--period`` (8 s), the radius growing from 0 over the first second and shrinking back to 0
over the last one, so that the target never jumps. The targets are streamed (``hold = false``:
if the script dies, the service's watchdog brakes the arm to rest after its command timeout);
the last one, the circle's center, is held (``hold = true``), so that the next run starts from
the same place.

At the end it prints the tracking (the tip-to-target distance of every state frame after the
first second: median and max), the statuses the frames carried (counts), the loop's deadline
misses during the run, and its tick time (median of the frames' last tick, and the worst tick
since the service started). Exit status: 0; 1 if the connection was lost (or the service never
answered); 2 if the service refused a request.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections import Counter
from typing import Any

from websockets.exceptions import ConnectionClosed

from hrqp.service.client import Client, ServiceError

SUBSCRIBE_HZ = 50.0
SETTLE_SECONDS = 1.0
"""Frames of the first second (the radius growing, the first lag) are not counted."""


class RecordingClient(Client):
    """A :class:`Client` that keeps every state frame it receives, not only the newest."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.frames: list[tuple[float, dict[str, Any]]] = []

    def take(self, text: str, rid: int) -> dict[str, Any] | None:
        """Sort one message (see :class:`Client`); a state frame is kept with its arrival."""
        seen = self.states
        reply = super().take(text, rid)
        if self.states != seen:
            self.frames.append((time.perf_counter(), self.latest))
        return reply


def circle_target(
    center: list[float], radius: float, period: float, t: float, seconds: float = math.inf
) -> list[float]:
    """The target ``t`` of ``seconds`` in: on the circle about ``center``, the radius ramped.

    The radius grows from 0 over the first second and, in runs of 2 s or more, shrinks back to
    0 over the last one.
    """
    envelope = min(1.0, t / SETTLE_SECONDS)
    if seconds >= 2.0 * SETTLE_SECONDS:
        envelope = min(envelope, (seconds - t) / SETTLE_SECONDS)
    r = radius * max(0.0, envelope)
    angle = 2.0 * math.pi * t / period
    return [center[0] + r * math.cos(angle), center[1] + r * math.sin(angle), *center[2:]]


def drive(client: RecordingClient, args: argparse.Namespace) -> float:
    """Stream the circle for ``args.seconds``; the time (``perf_counter``) it started."""
    first = client.state(fresh=True)
    center = list(first["tip"])
    period = 1.0 / args.rate
    start = time.perf_counter()
    sends = max(1, round(args.seconds * args.rate))
    for k in range(sends):  # bounded: one target per period, at most `sends`
        due = start + k * period
        now = time.perf_counter()
        if now < due:
            time.sleep(due - now)
        elif now - due > period:  # a slow reply: skip the targets already overdue
            continue
        t = time.perf_counter() - start
        target = circle_target(center, args.radius, args.period, t, args.seconds)
        client.set_target(position=target, hold=False)
    client.set_target(position=center, hold=True)  # then hold the tip where it started
    return start


def distance(a: list[float], b: list[float]) -> float:
    """Euclidean distance between two points given as lists."""
    return math.dist(a, b)


def summary(client: RecordingClient, start: float) -> list[str]:
    """The report's lines, from the frames received while driving."""
    run = [f for at, f in client.frames if at >= start]
    late = [f for at, f in client.frames if at >= start + SETTLE_SECONDS]
    if not run:
        return ["no state frames arrived"]
    errors = [distance(f["tip"], f["target"]) for f in late]
    lines = []
    if errors:
        lines.append(
            f"tracking: median {statistics.median(errors):.4f} m, max {max(errors):.4f} m "
            f"(tip to target, {len(errors)} frames after the first {SETTLE_SECONDS:g} s)"
        )
    else:
        lines.append("tracking: no frames after the first second")
    codes = Counter(f["status"]["code"] for f in run)
    lines.append("statuses: " + ", ".join(f"{code} {n}" for code, n in codes.most_common()))
    ticks = run[-1]["ticks"] - run[0]["ticks"]
    misses = run[-1]["deadline_misses"] - run[0]["deadline_misses"]
    lines.append(
        f"deadline misses: {misses} of {ticks} ticks during the run "
        f"({run[-1]['deadline_misses']} since the service started)"
    )
    tick = statistics.median(f["tick_us"] for f in run)
    lines.append(
        f"tick: median {tick:.0f} us, worst {run[-1]['worst_tick_us']:.0f} us (since start); "
        f"clearance min {min(_clearance(f) for f in run):.3f} m"
    )
    return lines


def _clearance(frame: dict[str, Any]) -> float:
    value = frame.get("min_clearance")
    return math.inf if value is None else float(value)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line."""
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--host", default="127.0.0.1", help="the service's address")
    parser.add_argument("--port", type=int, default=8765, help="the service's port")
    parser.add_argument("--token", default=None, help="the service's token, if it has one")
    parser.add_argument("--seconds", type=float, default=10.0, help="how long to drive")
    parser.add_argument("--rate", type=float, default=100.0, help="set_target messages a second")
    parser.add_argument("--radius", type=float, default=0.5, help="the circle's radius (m)")
    parser.add_argument("--period", type=float, default=8.0, help="seconds per revolution")
    args = parser.parse_args(argv)
    if not (args.seconds > 0 and 0 < args.rate <= 400 and args.radius >= 0 and args.period > 0):
        parser.error("need --seconds > 0, 0 < --rate <= 400, --radius >= 0, --period > 0")
    return args


def main(argv: list[str] | None = None) -> int:
    """Connect, drive, report; the exit status (see the module)."""
    args = parse_args(argv)
    try:
        client = RecordingClient(args.host, args.port, token=args.token)
    except OSError as exc:
        print(f"servo_client: cannot connect to {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 1
    try:
        with client:
            config = client.hello(args.token)["config"]
            print(
                f"connected: {config['scenario']}, {config['joints']} joints, "
                f"{config['rate_hz']:g} Hz ({config['mode']})",
                flush=True,
            )
            client.subscribe(SUBSCRIBE_HZ)
            start = drive(client, args)
            client.state(timeout=0.05)  # the frames still on the way
    except (ConnectionClosed, TimeoutError, OSError) as exc:
        print(f"servo_client: lost the connection: {exc!r}", file=sys.stderr)
        for line in summary(client, -math.inf) if client.frames else []:
            print(line)
        return 1
    except ServiceError as exc:
        print(f"servo_client: the service refused a request: {exc}", file=sys.stderr)
        return 2
    for line in summary(client, start):
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
