"""Benchmark: ``hrqp serve`` under load: deadline misses, jitter, latency, memory.

Run: ``python benchmarks/bench_service.py [--seconds 60] [--seconds-1000 10]`` (``--skip-1000``,
``--skip-20``: one arm only; ``--rates-1000``, ``--subscribe-hz-1000``: other N = 1000 rates
and streams; ``--probe``: see below). Prints a Markdown table. Linux only (scheduler calls).

What it does, per case: starts ``python -m hrqp.cli serve SCENARIO --rate HZ --port 0`` in a
subprocess (loopback), connects 10 subscribers asking for the state at 100 Hz and one client that
sends a new position target every 10 ms (streamed, ``hold = false``: the 0.5 m circle of
experiments/servo_client.py about the tip's start, one turn in 8 s), all asyncio clients in this
one process; after 2 s of warm-up it measures for ``--seconds``:

- deadline misses: the loop's ``deadline_misses`` counter over the run, as a fraction of its
  ``ticks`` over the run (both from the state frames);
- tick-start jitter: ``jitter_us`` of the state frames received (each published tick once: the
  10 subscribers get copies of the same ticks), its p99 and max. The frames sample one tick in
  ``rate / 100`` only: the tick right before a publication, not the one right after it (which
  the snapshot and its send delay). ``--probe`` adds an eleventh subscriber at the loop's rate
  so that every tick is published and seen, which loads the service more;
- end-to-end latency of a target: ``time.perf_counter()`` in the sending client right before
  the send, against the first state frame whose ``target`` is the one sent and whose
  ``applied_at`` (the loop's ``perf_counter`` at the start of the tick that took it; the same
  CLOCK_MONOTONIC in both processes on Linux) is not earlier: ``applied_at - sent``, its p50 and
  p99 over the targets matched. A target that the next one replaced before any tick was
  published is never seen; the requests reach the loop in order, so the next target a frame
  showed bounds its latency from above: "latency p99, all targets, bound" counts every target
  so (the matched ones exactly). A target taken by a tick that started before it was sent (a
  preempted loop) has no such frame: left out and counted. "Longest gap between sends" shows
  whether the sending client itself stalled (the watchdog brakes after 100 ms without one);
- memory: the resident set of the service's process and of its servo loop's process (psutil),
  sampled every second: at the start of the measured run, at its end, and the trend (least
  squares, MB a minute) of their sum;
- CPU: the seconds of CPU of the loop's process, the server's process, this process, and of
  every other process of the machine (its busy time, less ours) over the run, as a
  share of one core; and the time stolen from a virtual machine's cores by its host;
- how the service stops: SIGINT, its exit status and how long it took (killed after 10 s).

The loop runs as ``hrqp serve`` runs it by default: at ``SCHED_FIFO`` priority 50 where the
system permits (``--no-rt``: at normal priority); the table's ``rt`` column says which.

The clients' process runs without its garbage collector during the run: a full collection
here (hrqp imported: ~190 000 objects) takes ~0.1 s, and would stall every client, the sender's
targets with them (the service's watchdog then brakes the arm). The state frames of a 1000-link
arm are ~85 kB of JSON; the subscribers take the fields they need out of the frame's text (its
tail, its ``target`` and ``tip``) instead of decoding all of it, so that the clients' side
starves less on a small machine (checked against ``json.loads`` on each client's first
frame).

Then the same at N = 1000: a planar 1000-link arm written to a temporary scenario file, the
same 10 m as servo20 (link length 0.01 m), the same bend (0.001 rad a joint: the same 1 rad in
all), so the same obstacles fit beside it (their positions scaled by the arms' length ratio,
here 1; ``--link-length-1000 0.5`` gives a 500 m arm with the obstacles scaled by 50, the circle
still 0.5 m), at the highest rate it holds: 1000, 500, 250, 100 Hz for ``--seconds-1000`` each,
the first with deadline misses <= 0.1 % (every rate tried is reported).

Targets (the issue's, reported, not asserted): misses <= 0.1 %, jitter p99 <= 200 µs, latency
p99 <= 5 ms, memory flat.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import itertools
import json
import math
import os
import queue
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import psutil
from websockets.asyncio.client import connect

from hrqp.report import machine

ROOT = Path(__file__).resolve().parent.parent
SERVO20 = ROOT / "experiments" / "servo20.toml"
CLIENTS, SUBSCRIBE_HZ, TARGET_HZ = 10, 100.0, 100.0
WARMUP = 2.0
RADIUS, PERIOD = 0.5, 8.0
LADDER = (1000.0, 500.0, 250.0, 100.0)
MAX_STREAM_HZ = 1000.0
"""The fastest state stream the service gives a client (protocol.MAX_RATE_HZ)."""
HOLDS = 0.001
"""Largest share of ticks that may miss their deadline for a rate to count as held."""
START_TIMEOUT = 180.0


# ---------------------------------------------------------------------- the service process
def _children(pid: int) -> dict[int, str]:
    """The processes whose parent is ``pid``, with their command lines."""
    found = {}
    for child in psutil.Process(pid).children():
        with contextlib.suppress(psutil.Error):
            found[child.pid] = " ".join(child.cmdline())
    return found


def rss_bytes(pid: int) -> int:
    """Resident set of one process (bytes)."""
    return psutil.Process(pid).memory_info().rss


def machine_busy() -> tuple[float, float]:
    """The whole machine's busy and stolen CPU seconds so far (every core).

    Busy: user, nice, system, irq, softirq; stolen: the time a virtual machine's cores were
    ready but the host ran something else.
    """
    t = psutil.cpu_times()
    return t.user + t.nice + t.system + t.irq + t.softirq, t.steal


def scheduling(pid: int) -> str:
    """The process's scheduling policy (and its real-time priority)."""
    policy = os.sched_getscheduler(pid)
    if policy in (os.SCHED_FIFO, os.SCHED_RR):
        name = "SCHED_FIFO" if policy == os.SCHED_FIFO else "SCHED_RR"
        return f"{name} {os.sched_getparam(pid).sched_priority}"
    return "normal"


def cpu_seconds(pid: int) -> float:
    """User plus system CPU of one process so far (s)."""
    times = psutil.Process(pid).cpu_times()
    return times.user + times.system


PIN: list[str] = []
"""Extra ``hrqp serve`` arguments of ``--pin``."""
ALL_CPUS = frozenset(os.sched_getaffinity(0))


class Service:
    """``hrqp serve`` in a subprocess: its port, its loop's process, its memory."""

    def __init__(self, scenario: Path, rate: float) -> None:
        self.command = [
            sys.executable, "-m", "hrqp.cli", "serve", str(scenario),
            "--rate", f"{rate:g}", "--port", "0", *PIN,
        ]  # fmt: skip
        os.sched_setaffinity(0, ALL_CPUS)  # the service pins itself (--pin)
        self.process = subprocess.Popen(
            self.command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        if PIN:  # the clients keep off the loop's CPU too
            os.sched_setaffinity(0, ALL_CPUS - {max(ALL_CPUS)})
        lines: queue.Queue[str | None] = queue.Queue()

        def read() -> None:
            for line in self.process.stdout:
                lines.put(line)
            lines.put(None)

        threading.Thread(target=read, daemon=True).start()
        self.output: list[str] = []
        deadline = time.monotonic() + START_TIMEOUT
        self.port = None
        while self.port is None:
            try:
                line = lines.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                line = None
            if line is None:
                self.stop()
                raise RuntimeError(f"the service did not start: {''.join(self.output)}")
            self.output.append(line)
            found = re.match(r"\s+view: http://127\.0\.0\.1:(\d+)/", line)
            self.port = int(found.group(1)) if found else None
        self._lines = lines
        loops = [p for p, cmd in _children(self.process.pid).items() if "spawn_main" in cmd]
        if len(loops) != 1:
            self.stop()
            raise RuntimeError(f"cannot tell the servo loop's process: {loops}")
        self.loop_pid = loops[0]

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws"

    def rss(self) -> tuple[int, int]:
        """Resident sets (bytes) of the server's process and the loop's."""
        return rss_bytes(self.process.pid), rss_bytes(self.loop_pid)

    def cpu(self) -> tuple[float, float]:
        return cpu_seconds(self.process.pid), cpu_seconds(self.loop_pid)

    def stop(self) -> tuple[int | None, float, list[str]]:
        """SIGINT (the loop brakes, then ends), SIGKILL after 10 s.

        The exit status, the seconds it took, and what went wrong (the loop outliving the
        service, what the service printed after its banner).
        """
        problems, start = [], time.perf_counter()
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                problems.append("the service ignored SIGINT for 10 s: killed")
                self.process.kill()
                self.process.wait(timeout=10.0)
        took = time.perf_counter() - start
        loop = getattr(self, "loop_pid", None)
        deadline = time.monotonic() + 3.0
        while loop is not None and _alive(loop) and time.monotonic() < deadline:
            time.sleep(0.05)
        if loop is not None and _alive(loop):
            problems.append(f"the servo loop (pid {loop}) outlived the service by 3 s: killed")
            os.kill(loop, signal.SIGKILL)
        lines = getattr(self, "_lines", None)
        while lines is not None:
            try:
                line = lines.get(timeout=1.0)
            except queue.Empty:
                break
            if line is None:
                break
            self.output.append(line)
        said = [line.rstrip() for line in self.output[3:] if line.strip()]
        if said:
            problems.append("the service printed: " + " | ".join(said[-6:]))
        return self.process.returncode, took, problems


def _alive(pid: int) -> bool:
    """Whether ``pid`` still runs (a zombie does not)."""
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


# ---------------------------------------------------------------------- the clients
_TAIL = b',"tick_us":'
_STATUS = b'"status":'


@dataclass
class Frame:
    """What the measurement needs of one state frame."""

    at: float
    ticks: int
    misses: int
    jitter_us: float
    tick_us: float
    applied_at: float | None
    target: tuple[float, ...]
    code: str
    message: str


def _vector(text: bytes, key: bytes) -> tuple[float, ...]:
    start = text.index(key) + len(key)
    return tuple(float(x) for x in text[start : text.index(b"]", start)].split(b","))


def parse_frame(text: bytes, at: float) -> Frame | None:
    """The measured fields of a state frame's text (``None``: not a state frame)."""
    if not text.startswith(b'{"v":1,"type":"state"'):
        return None
    cut = text.rindex(_TAIL)
    tail = json.loads(b"{" + text[cut + 1 :])
    status = json.loads(text[text.rindex(_STATUS, 0, cut) + len(_STATUS) : cut])
    return Frame(
        at,
        tail["ticks"],
        tail["deadline_misses"],
        tail["jitter_us"],
        tail["tick_us"],
        tail["applied_at"],
        _vector(text, b'"target":['),
        status["code"],
        status["message"],
    )


def _check_parse(text: bytes, frame: Frame) -> None:
    full = json.loads(text)
    assert full["ticks"] == frame.ticks
    assert full["jitter_us"] == frame.jitter_us
    assert full["applied_at"] == frame.applied_at
    assert tuple(full["target"]) == frame.target
    assert full["status"] == {"code": frame.code, "message": frame.message}


@dataclass
class Clients:
    """What the clients saw: frames per subscriber, targets sent, replies."""

    frames: list[list[Frame]] = field(default_factory=list)
    sent: list[tuple[tuple[float, ...], float]] = field(default_factory=list)
    send_took: list[float] = field(default_factory=list)
    """How long each ``await send`` took (s)."""
    lag: list[tuple[float, float]] = field(default_factory=list)
    """This process's event loop: (when, how late a 5 ms sleep woke, s)."""
    replies: dict[str, int] = field(default_factory=dict)
    tip: tuple[float, ...] | None = None
    lost: list[str] = field(default_factory=list)


async def subscriber(
    url: str, rate: float, end: float, got: list[Frame], clients: Clients, tip_known
) -> None:
    """Subscribe at ``rate`` and keep every state frame until ``end`` (perf_counter)."""
    async with connect(url, max_size=None, compression=None) as ws:
        await ws.send(json.dumps({"v": 1, "type": "subscribe", "id": 1, "rate_hz": rate}))
        checked = False
        limit = int((end - time.perf_counter() + 1.0) * rate * 2) + 10
        for _ in range(limit):  # bounded: twice the frames asked for
            left = end - time.perf_counter()
            if left <= 0:
                break
            try:
                text = await asyncio.wait_for(ws.recv(decode=False), timeout=left)
            except TimeoutError:
                break
            frame = parse_frame(text, time.perf_counter())
            if frame is None:
                continue
            if not checked:
                _check_parse(text, frame)
                checked = True
            if clients.tip is None:
                clients.tip = _vector(text, b'"tip":[')
                tip_known.set()
            got.append(frame)


async def sender(url: str, end: float, clients: Clients, tip_known) -> None:
    """A new position target every 10 ms until ``end``: the send time right before the send."""
    await asyncio.wait_for(tip_known.wait(), timeout=max(0.0, end - time.perf_counter()))
    center = clients.tip
    async with connect(url, max_size=None, compression=None) as ws:
        start = time.perf_counter()

        async def replies() -> None:
            async for text in ws:
                reply = json.loads(text)
                kind = reply.get("code") or reply["type"]  # an error's code, else "ok"
                clients.replies[kind] = clients.replies.get(kind, 0) + 1

        reader = asyncio.create_task(replies())
        period = 1.0 / TARGET_HZ
        for k in range(int((end - start) * TARGET_HZ) + 1):  # bounded by count and by `end`
            due = start + k * period
            now = time.perf_counter()
            if now >= end:
                break
            if due > now:
                await asyncio.sleep(due - now)
            t = time.perf_counter() - start
            angle = 2.0 * math.pi * t / PERIOD
            target = [center[0] + RADIUS * math.cos(angle), center[1] + RADIUS * math.sin(angle)]
            text = json.dumps({"v": 1, "type": "set_target", "id": k, "position": target})
            before = time.perf_counter()
            clients.sent.append((tuple(target), before))  # right before the send
            await ws.send(text)
            clients.send_took.append(time.perf_counter() - before)
        await asyncio.sleep(0.05)  # the last replies
        reader.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await reader


async def heartbeat(end: float, clients: Clients) -> None:
    """Measure this process's event-loop lag: a 5 ms sleep, over and over, until ``end``."""
    for _ in range(int((end - time.perf_counter()) / 0.005) + 1):  # bounded
        if time.perf_counter() >= end:
            break
        before = time.perf_counter()
        await asyncio.sleep(0.005)
        clients.lag.append((before, time.perf_counter() - before - 0.005))


async def drive(url: str, seconds: float, rates: list[float]) -> tuple[Clients, float, float]:
    """The subscribers (one a rate) and the sender; the measured window's start and end."""
    clients = Clients(frames=[[] for _ in rates])
    tip_known = asyncio.Event()
    start = time.perf_counter() + WARMUP
    end = start + seconds
    tasks = [
        subscriber(url, rate, end, got, clients, tip_known)
        for rate, got in zip(rates, clients.frames, strict=True)
    ]
    tasks.append(sender(url, end, clients, tip_known))
    tasks.append(heartbeat(end, clients))
    try:  # bounded: every task ends at `end`; this is the backstop
        results = await asyncio.wait_for(
            asyncio.gather(*tasks, return_exceptions=True), timeout=WARMUP + seconds + 30.0
        )
    except TimeoutError:
        results = [TimeoutError("the clients did not finish")]
    lost = [f"{type(r).__name__}: {r}" for r in results if isinstance(r, BaseException)]
    clients.lost = [f"{n} x {text}" for text, n in Counter(lost).items()]
    return clients, start, end


# ---------------------------------------------------------------------- one case
@dataclass
class Result:
    """One case's measurements (NaN where no state frame came)."""

    name: str
    rate: float
    seconds: float
    subscribers: list[float]
    scheduling: str = "?"
    """The loop's policy: ``SCHED_FIFO 50`` (hrqp serve's default, where permitted) or other."""
    ticks: int = 0
    misses: int = 0
    jitter_p99: float = math.nan
    jitter_max: float = math.nan
    jitter_count: int = 0
    latency_p50: float = math.nan
    latency_p99: float = math.nan
    latency_bound_p99: float = math.nan
    send_gap_max: float = math.nan
    matched: int = 0
    sent: int = 0
    send_took_max: float = math.nan
    lag_max: float = math.nan
    frame_gap: tuple[float, int] = (math.nan, 0)
    """The longest wait between two frames of one client (ms), and the ticks the loop made in
    it: a stalled loop makes few, a stalled server or client the usual ones."""
    frames_min: float = 0.0
    frames_median: float = 0.0
    tick_median: float = math.nan
    tick_p99: float = math.nan
    rss_start: tuple[int, int] = (0, 0)
    rss_end: tuple[int, int] = (0, 0)
    rss_max: int = 0
    rss_slope: float = math.nan
    """MB a minute, the least-squares line through the samples of the run (server + loop)."""
    cpu: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    others: float = math.nan
    stolen: float = math.nan
    """The other processes' CPU over the run (share of one core): the machine's busy time
    less the loop's, the server's and this process's."""
    codes: dict[str, int] = field(default_factory=dict)
    messages: dict[str, int] = field(default_factory=dict)
    exit_code: int | None = None
    stop_seconds: float = math.nan
    problems: list[str] = field(default_factory=list)

    @property
    def miss_share(self) -> float:
        return self.misses / self.ticks if self.ticks else math.nan


def run_case(name: str, scenario: Path, rate: float, seconds: float, rates: list[float]) -> Result:
    """Start the service, load it for ``seconds`` (after the warm-up), stop it; measure.

    ``rates``: the subscribers' rates (Hz), one each.
    """
    service = Service(scenario, rate)
    samples: list[tuple[float, int, int]] = []
    stop_sampling = threading.Event()

    def sample() -> None:
        for _ in range(int(seconds + WARMUP + 60)):  # bounded; stopped at the end
            with contextlib.suppress(OSError, ProcessLookupError):
                samples.append((time.perf_counter(), *service.rss()))
            if stop_sampling.wait(1.0):
                return

    sampler = threading.Thread(target=sample, daemon=True)
    result = Result(name, rate, seconds, rates)
    try:
        result.scheduling = scheduling(service.loop_pid)
        sampler.start()
        cpu0, own0, wall0 = service.cpu(), time.process_time(), time.perf_counter()
        busy0 = machine_busy()
        gc.collect()
        gc.freeze()  # a full collection of this process (hrqp imported) takes ~0.1 s:
        gc.disable()  # the clients would stall, the sender too, and the watchdog would brake
        try:
            clients, start, end = asyncio.run(drive(service.url, seconds, rates))
        finally:
            gc.enable()
            gc.unfreeze()
        cpu1, own1, wall1 = service.cpu(), time.process_time(), time.perf_counter()
        busy1 = machine_busy()
        with contextlib.suppress(OSError, ProcessLookupError):
            samples.append((time.perf_counter(), *service.rss()))
    finally:
        stop_sampling.set()
        sampler.join(timeout=2.0)
        result.exit_code, result.stop_seconds, stopped = service.stop()
    wall = wall1 - wall0
    result.cpu = ((cpu1[1] - cpu0[1]) / wall, (cpu1[0] - cpu0[0]) / wall, (own1 - own0) / wall)
    result.others = max(0.0, (busy1[0] - busy0[0]) / wall - sum(result.cpu))
    result.stolen = (busy1[1] - busy0[1]) / wall
    measure(result, clients, start, end, samples)
    result.problems += stopped
    if result.exit_code != 0:
        result.problems.append(f"the service exited with {result.exit_code}")
    return result


def measure(r: Result, clients: Clients, start: float, end: float, samples) -> None:
    """Fill in the case's figures from what the clients saw."""
    r.problems += clients.lost
    in_window = [s for s in samples if s[0] >= start - 1.0]
    r.rss_start = tuple(in_window[0][1:]) if in_window else (0, 0)
    r.rss_end = tuple(samples[-1][1:]) if samples else (0, 0)
    r.rss_max = max((s[1] + s[2] for s in in_window), default=0)
    if len(in_window) > 2:
        t = np.array([s[0] for s in in_window])
        mb = np.array([s[1] + s[2] for s in in_window]) / 2**20
        r.rss_slope = float(np.polyfit(t - t[0], mb, 1)[0] * 60.0)
    window = [[f for f in got if start <= f.at <= end] for got in clients.frames]
    rates = [len(got) / r.seconds for got in window]
    r.frames_min, r.frames_median = min(rates), float(np.median(rates))
    r.sent = sum(start <= s <= end for _, s in clients.sent)
    errors = {k: v for k, v in clients.replies.items() if k != "ok"}
    if errors:
        r.problems.append(f"error replies to the targets: {errors}")
    every = sorted((f for got in window for f in got), key=lambda f: f.ticks)
    if not every:
        r.problems.append("no state frame in the measured window")
        return
    r.ticks, r.misses = every[-1].ticks - every[0].ticks, every[-1].misses - every[0].misses
    unique = list({f.ticks: f for f in every}.values())  # each published tick once
    jitter = np.array([f.jitter_us for f in unique])
    ticks = np.array([f.tick_us for f in unique])
    r.jitter_p99, r.jitter_max = float(np.percentile(jitter, 99)), float(jitter.max())
    r.jitter_count = len(unique)
    r.tick_median, r.tick_p99 = float(np.median(ticks)), float(np.percentile(ticks, 99))
    r.codes = dict(Counter(f.code for f in unique).most_common())
    r.messages = dict(
        Counter(f"{f.code}: {f.message}" for f in unique if f.code != "ok").most_common(4)
    )
    applied: dict[tuple[float, ...], float] = {}
    for f in sorted((f for got in clients.frames for f in got), key=lambda f: f.at):
        if f.applied_at is not None:
            applied.setdefault(f.target, f.applied_at)
    latencies, bounds, early, bound = [], [], 0, math.nan
    for target, sent in reversed(clients.sent):
        # A target no frame showed was taken no later than the next one that a frame showed
        # (the requests reach the loop in order): that one's applied_at bounds its latency.
        seen = applied.get(target)
        if seen is not None and seen >= sent:
            bound = seen
        if not start <= sent <= end:
            continue
        if seen is not None and seen < sent:
            early += 1  # taken by a tick that started before the send: see the report
        elif seen is not None:
            latencies.append(seen - sent)
        bounds.append(bound - sent)
    if early:
        r.problems.append(
            f"{early} targets were taken by a tick that started before they were sent "
            "(applied_at is the tick's start, not the receipt): left out"
        )
    r.matched = len(latencies)
    if latencies:
        latency = np.array(latencies) * 1e3
        r.latency_p50 = float(np.percentile(latency, 50))
        r.latency_p99 = float(np.percentile(latency, 99))
    bounded = np.array(bounds) * 1e3
    if np.isfinite(bounded).any():  # NaN: sent after the last target any frame showed
        r.latency_bound_p99 = float(np.percentile(bounded[np.isfinite(bounded)], 99))
    sends = np.array([sent for _, sent in clients.sent if start <= sent <= end])
    if len(sends) > 1:
        r.send_gap_max = float(np.diff(sends).max() * 1e3)
    if clients.send_took:
        r.send_took_max = max(clients.send_took) * 1e3
    lags = [lag for at, lag in clients.lag if start <= at <= end]
    if lags:
        r.lag_max = max(lags) * 1e3
    gaps = [(b.at - a.at, b.ticks - a.ticks) for got in window for a, b in itertools.pairwise(got)]
    if gaps:
        gap, ticks = max(gaps)
        r.frame_gap = (gap * 1e3, ticks)


# ---------------------------------------------------------------------- N = 1000
def scenario_1000(folder: Path, link_length: float) -> Path:
    """servo20's scene with a planar 1000-link arm of the same shape (see the module)."""
    text = SERVO20.read_text()
    scale = 1000 * link_length / (20 * 0.5)

    def scaled(found: re.Match) -> str:
        x, y = (float(v) * scale for v in found.group(1).split(","))
        return f"position = [{x:.6g}, {y:.6g}]"

    text = re.sub(r"position = \[([^\]]*)\]", scaled, text)
    text = text.replace('name = "servo20"', 'name = "servo1000"')
    text = text.replace("links = 20", "links = 1000")
    text = text.replace("link_length = 0.5", f"link_length = {link_length:g}")
    text = text.replace("initial = 0.05", "initial = 0.001")
    if scale != 1.0:
        text = text.replace("radius = 0.05", f"radius = {0.05 * scale:g}")
    path = folder / "servo1000.toml"
    path.write_text(text)
    return path


# ---------------------------------------------------------------------- the report
def _mb(value: float) -> str:
    return f"{value / 2**20:.1f}"


HEADER = (
    "| case | rate (Hz) | loop's scheduling | s | ticks (per s) | deadline misses "
    "| jitter p99 / max (µs; ticks seen) "
    "| latency p50 / p99 (ms) | targets matched | latency p99, all targets, bound (ms) "
    "| longest gap between sends (ms) | frames/s per client (min / median) "
    "| tick median / p99 (µs) | RSS server, loop: start → end (MB) "
    "| CPU loop / server / clients / other processes, stolen (% of a core) "
    "| statuses (ticks seen) "
    "| SIGINT → exit |\n"
    "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|"
)


def row(r: Result, mark: str = "") -> str:
    """The case's line of the table."""
    start, end = sum(r.rss_start), sum(r.rss_end)
    codes = ", ".join(f"{k} {v}" for k, v in r.codes.items()) or "—"
    exit_text = f"{r.exit_code} in {r.stop_seconds:.1f} s"
    return (
        f"| {r.name}{mark} | {r.rate:g} | {r.scheduling} | {r.seconds:g} "
        f"| {r.ticks} ({r.ticks / r.seconds:.0f}) "
        f"| {r.misses} ({100 * r.miss_share:.2f} %) "
        f"| {r.jitter_p99:.1f} / {r.jitter_max:.1f} ({r.jitter_count}) "
        f"| {r.latency_p50:.2f} / {r.latency_p99:.2f} | {r.matched} / {r.sent} "
        f"| {r.latency_bound_p99:.2f} | {r.send_gap_max:.1f} "
        f"| {r.frames_min:.0f} / {r.frames_median:.0f} "
        f"| {r.tick_median:.0f} / {r.tick_p99:.0f} "
        f"| {_mb(r.rss_start[0])} → {_mb(r.rss_end[0])}, {_mb(r.rss_start[1])} → "
        f"{_mb(r.rss_end[1])} (sum {(end - start) / 2**20:+.1f}, {r.rss_slope:+.1f}/min) "
        f"| {100 * r.cpu[0]:.0f} / {100 * r.cpu[1]:.0f} / {100 * r.cpu[2]:.0f} "
        f"/ {100 * r.others:.0f}, {100 * r.stolen:.0f} | {codes} "
        f"| {exit_text} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="the N = 20 run (s)")
    parser.add_argument("--rate", type=float, default=1000.0, help="the N = 20 rate (Hz)")
    parser.add_argument("--seconds-1000", type=float, default=10.0, help="each N = 1000 rate")
    parser.add_argument(
        "--rates-1000", default=",".join(f"{x:g}" for x in LADDER), help="N = 1000 rates, Hz"
    )
    parser.add_argument(
        "--subscribe-hz-1000", type=float, default=SUBSCRIBE_HZ, help="the N = 1000 streams"
    )
    parser.add_argument("--link-length-1000", type=float, default=0.01, help="m (10 m arm)")
    parser.add_argument("--skip-1000", action="store_true", help="the 20-link case only")
    parser.add_argument("--skip-20", action="store_true", help="the 1000-link cases only")
    parser.add_argument(
        "--probe",
        action="store_true",
        help="one more subscriber at the loop's rate: every tick published, its jitter seen",
    )
    parser.add_argument(
        "--pin",
        action="store_true",
        help="the loop on the last CPU (hrqp serve --loop-cpu), server and clients on the rest",
    )
    parser.add_argument(
        "--no-rt",
        action="store_true",
        help="the loop at normal priority (hrqp serve --rt-priority 0; default: SCHED_FIFO 50)",
    )
    args = parser.parse_args()
    if args.no_rt:
        PIN.extend(["--rt-priority", "0"])
    if args.pin:
        PIN.extend(["--loop-cpu", str(max(ALL_CPUS))])
    ladder = [float(x) for x in args.rates_1000.split(",")]
    if not (0 < args.seconds <= 3600 and 0 < args.seconds_1000 <= 600 and len(ladder) <= 8):
        parser.error("--seconds in (0, 3600], --seconds-1000 in (0, 600], at most 8 rates")

    def rates(loop_hz: float, stream_hz: float) -> list[float]:
        probe = [min(loop_hz, MAX_STREAM_HZ)] if args.probe else []
        return [stream_hz] * CLIENTS + probe

    results: list[tuple[Result, str]] = []
    if not args.skip_20:
        r20 = run_case("servo20", SERVO20, args.rate, args.seconds, rates(args.rate, SUBSCRIBE_HZ))
        results.append((r20, ""))
    held = None
    if not args.skip_1000:
        with tempfile.TemporaryDirectory() as folder:
            path = scenario_1000(Path(folder), args.link_length_1000)
            for rate in ladder:
                r = run_case(
                    "servo1000", path, rate, args.seconds_1000,
                    rates(rate, args.subscribe_hz_1000),
                )  # fmt: skip
                results.append((r, ""))
                if r.miss_share <= HOLDS:  # NaN (no frames) is not held
                    held = r
                    results[-1] = (r, " **held**")
                    break

    print(f"Machine: {machine()}; load average at the end {os.getloadavg()[0]:.2f}")
    print(f"Command: `python benchmarks/{Path(__file__).name} {' '.join(sys.argv[1:])}`".rstrip())
    streams = f"{SUBSCRIBE_HZ:g} Hz"
    if not args.skip_1000 and args.subscribe_hz_1000 != SUBSCRIBE_HZ:
        streams += f" ({args.subscribe_hz_1000:g} Hz at N = 1000)"
    print(
        f"Load: {CLIENTS} subscribers at {streams}"
        + (" plus one at the loop's rate (--probe)" if args.probe else "")
        + f" and one client sending a target every {1000 / TARGET_HZ:g} ms, asyncio, one "
        f"process; {WARMUP:g} s warm-up first. servo20: 20 links, 10 m; servo1000: 1000 links, "
        f"{1000 * args.link_length_1000:g} m, the same obstacles scaled.\n"
    )
    print(HEADER)
    for r, mark in results:
        print(row(r, mark))
    print()
    if not args.skip_1000:
        if held is None:
            print(f"N = 1000: no rate of {', '.join(f'{x:g}' for x in ladder)} Hz held "
                  f"(misses <= {100 * HOLDS:g} %).")  # fmt: skip
        else:
            print(f"N = 1000: the highest rate held is {held.rate:g} Hz.")
    if not args.skip_20:
        print(
            "Targets: misses <= 0.1 %, jitter p99 <= 200 µs, latency p99 <= 5 ms, memory flat. "
            f"N = 20 at {args.rate:g} Hz: misses {100 * r20.miss_share:.3f} %, "
            f"jitter p99 {r20.jitter_p99:.1f} µs, latency p99 {r20.latency_p99:.2f} ms, "
            f"RSS {(sum(r20.rss_end) - sum(r20.rss_start)) / 2**20:+.1f} MB over "
            f"{r20.seconds:g} s."
        )
    print()
    for r, _ in results:
        print(
            f"- {r.name} at {r.rate:g} Hz: the clients' event loop woke at most "
            f"{r.lag_max:.1f} ms late; the slowest send took {r.send_took_max:.1f} ms; the "
            f"longest wait between two frames of a client was {r.frame_gap[0]:.1f} ms, in "
            f"which the loop made {r.frame_gap[1]} ticks"
        )
    for r, _ in results:
        for text, n in r.messages.items():
            print(f"- {r.name} at {r.rate:g} Hz: status {text} ({n} ticks seen)")
        for problem in r.problems:
            print(f"- {r.name} at {r.rate:g} Hz: {problem}")


if __name__ == "__main__":
    main()
