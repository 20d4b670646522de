"""The service's example, end to end: ``hrqp serve servo20`` and experiments/servo_client.py.

Each test starts the service in a subprocess on a free loopback port (``--port 0``), as a user
would, and stops it with SIGINT (a finalizer kills whatever is left after 5 s).
"""

from __future__ import annotations

import contextlib
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="SIGINT and /proc: Linux only"
)

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "experiments" / "servo_client.py"
START_TIMEOUT = 30.0
"""Seconds the service may take to build the scenario and listen (a loaded machine)."""
MEDIAN_BOUND = 0.1
"""Median tip-to-target distance (m) of a 3 s run. Measured: 0.046 to 0.052 m (a 2-core machine
at 200 Hz): the lag of a 10/s task gain behind a target at 0.39 m/s (0.038 m), plus the part
of the circle where the clearance rows hold the arm back (up to 0.22 m). Twice that, rounded."""


class Served:
    """A running ``hrqp serve`` subprocess: its port and its servo loop's process id."""

    def __init__(self, *args: str) -> None:
        command = [sys.executable, "-m", "hrqp.cli", "serve", "servo20", "--port", "0", *args]
        self.process = subprocess.Popen(
            command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        self.output: list[str] = []
        self.port = self._wait_for_port()
        self.children = _children(self.process.pid)

    def _read(self) -> None:
        for line in self.process.stdout:
            self.lines.put(line)
        self.lines.put(None)

    def _wait_for_port(self) -> int:
        deadline = time.monotonic() + START_TIMEOUT
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                break
            if line is None:
                break
            self.output.append(line)
            found = re.match(r"\s+view: http://127\.0\.0\.1:(\d+)/", line)
            if found:
                return int(found.group(1))
        self.stop()
        pytest.fail(f"the service did not start: {''.join(self.output)!r}")

    @property
    def loop_pid(self) -> int:
        """The servo loop's process (multiprocessing's spawned child)."""
        loops = [pid for pid, cmd in self.children.items() if "spawn_main" in cmd]
        assert len(loops) == 1, self.children
        return loops[0]

    def stop(self) -> None:
        """SIGINT; after 5 s, kill (and kill the children it left, by their ids)."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5.0)
        for pid in getattr(self, "children", {}):
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def _children(pid: int) -> dict[int, str]:
    """The processes whose parent is ``pid``, with their command lines."""
    found = {}
    for child in psutil.Process(pid).children():
        with contextlib.suppress(psutil.Error):
            found[child.pid] = " ".join(child.cmdline())
    return found


def _alive(pid: int) -> bool:
    """Whether ``pid`` still runs (a zombie does not)."""
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


@pytest.fixture
def service():
    served = Served("--rate", "200")
    try:
        yield served
    finally:  # SIGINT, then kill after 5 s
        served.stop()


def test_the_example_tracks_its_circle(service):
    run = subprocess.run(
        [sys.executable, str(EXAMPLE), "--port", str(service.port), "--seconds", "3"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    found = re.search(r"tracking: median ([0-9.]+) m, max ([0-9.]+) m", run.stdout)
    assert found, run.stdout
    median, worst = float(found.group(1)), float(found.group(2))
    assert median <= MEDIAN_BOUND, run.stdout
    assert median <= worst < 1.0, run.stdout  # the target is never more than a circle away
    assert re.search(r"statuses: .*\bok \d+", run.stdout), run.stdout
    assert "deadline misses:" in run.stdout


def test_the_example_exits_nonzero_without_a_service():
    run = subprocess.run(
        [sys.executable, str(EXAMPLE), "--port", "1", "--seconds", "1"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert run.returncode == 1
    assert "cannot connect" in run.stderr


def test_sigint_stops_the_service_cleanly_under_a_streaming_client(service):
    loop = service.loop_pid
    assert _alive(loop)
    example = subprocess.Popen(
        [sys.executable, str(EXAMPLE), "--port", str(service.port), "--seconds", "20"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert example.stdout.readline().startswith("connected:")
        time.sleep(1.0)  # the arm is moving: the service brakes it to rest, then ends
        assert example.poll() is None
        start = time.monotonic()
        service.process.send_signal(signal.SIGINT)
        code = service.process.wait(timeout=10.0)
        took = time.monotonic() - start
        _, stderr = example.communicate(timeout=10.0)
    finally:
        if example.poll() is None:
            example.kill()
            example.wait()
    assert code == 0
    assert took < 4.0  # braking takes at most 2 s (STOP_SECONDS)
    deadline = time.monotonic() + 3.0
    while any(map(_alive, service.children)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(loop), "the servo loop outlived the service"
    left = {pid: cmd for pid, cmd in service.children.items() if _alive(pid)}
    assert not left, f"outlived the service: {left}"  # the resource tracker neither
    assert example.returncode == 1, stderr  # the example saw the connection go
    assert "lost the connection" in stderr
