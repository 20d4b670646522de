"""The servo loop: a scenario's controller ticked at a fixed rate, with servo semantics.

:class:`ServoCore` is the loop's state and logic, one tick at a time (what the tests drive):
targets (a position held, or a velocity that moves it), obstacles added, moved and removed (in
slots reserved when the scenario is built, so that the controller's packed obstacle arrays and
rows never change size), gains, pause/resume/reset, the command watchdog, and a status per tick
(:class:`~hrqp.service.protocol.ServoCode`). :func:`run_servo` runs a core in its own process
at a fixed rate (``sim``: it integrates its command; ``robot``: each tick waits for the robot's
measured joints), taking requests from one pipe and sending replies and state on another, so
that neither the network nor a slow client can delay a tick.

Braking (watchdog, pause, a robot that stops reporting): the last command is scaled down along
its own direction by ``brake_acceleration`` (rad/s^2, on the fastest joint) each tick, so the arm
never speeds up, never turns, and stops within ``|qdot|_inf / brake_acceleration`` seconds.
"""

from __future__ import annotations

import gc
import math
import os
import signal
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from hrqp.errors import ParameterError
from hrqp.service.protocol import ErrorCode, ProtocolError, Request, ServoCode

FloatArray = NDArray[np.float64]

__all__ = ["ArmDims", "ServoConfig", "ServoCore", "TickRecord", "run_servo"]

PARKED = 1.0e3
"""Where an unused obstacle slot waits (m along every axis), with no charge and no size."""
SINGULAR_SIGMA = 1e-3
"""Smallest singular value of the tip Jacobian below which the status says singularity."""
BOUND_MARGIN = 1e-3
"""A joint within this (rad, m) of a position limit is at its bound."""
SVD_EVERY = 10
"""Ticks between two singularity checks (the tip Jacobian's singular values)."""
STOP_SECONDS = 2.0
"""Longest the loop brakes before it ends when the service stops."""


@dataclass(frozen=True)
class ServoConfig:
    """How the service runs a scenario.

    Attributes
    ----------
    scenario
        A scenario file or shipped name (:func:`hrqp.scenarios.load_scenario`).
    rate_hz
        Ticks per second.
    mode
        ``"sim"`` (the loop integrates its command) or ``"robot"`` (the robot reports).
    command_timeout
        Seconds without a target after which the watchdog brakes (targets sent with
        ``hold = true`` are exempt).
    robot_timeout
        Seconds a robot-mode tick waits for the robot's measured joints.
    brake_acceleration
        Deceleration (rad/s^2 on the fastest joint) of every braking stop.
    cpu
        A CPU to pin the loop's process to (Linux; ``None``: the scheduler's choice). The
        server then keeps to the other CPUs, so the network never preempts a tick.
    spare_points, spare_lines
        Obstacle slots reserved for ``add_obstacle``. A parked point costs the field and the
        rows a little of each tick; a parked line (no charge) costs the field nothing.
    rt_priority
        ``SCHED_FIFO`` priority (1-99) asked for the loop's process (Linux), as ros2_control
        does for its control thread: the scheduler then never makes a tick wait for the
        server or the clients. Taken only where the server keeps a CPU (two or more CPUs this
        process may use, or the loop pinned with ``cpu``): a real-time loop that overruns
        would starve the rest of a single CPU. Where the system refuses it
        (no ``CAP_SYS_NICE``), the loop runs at normal priority. ``describe()`` reports which
        (``realtime``). ``None``: normal priority.
    """

    scenario: str | Path
    rate_hz: float = 500.0
    mode: str = "sim"
    command_timeout: float = 0.1
    robot_timeout: float = 0.05
    brake_acceleration: float = 20.0
    spare_points: int = 4
    spare_lines: int = 2
    cpu: int | None = None
    rt_priority: int | None = 50

    def checked(self) -> ServoConfig:
        """The config, or :class:`~hrqp.errors.ParameterError` naming the bad setting."""
        from hrqp._validation import integer, positive

        if self.mode not in ("sim", "robot"):
            raise ParameterError(f"mode must be 'sim' or 'robot', got {self.mode!r}")
        for name in ("rate_hz", "command_timeout", "robot_timeout", "brake_acceleration"):
            positive(getattr(self, name), name)
        for name in ("spare_points", "spare_lines"):
            integer(getattr(self, name), name, 0)
        if self.rt_priority is not None:
            integer(self.rt_priority, "rt_priority", 1, 99)
        return self


class ArmDims(NamedTuple):
    """The sizes a request's vectors are checked against."""

    task: int
    pose: int
    joints: int


class TickRecord(NamedTuple):
    """What one tick did."""

    qdot: FloatArray
    code: ServoCode
    message: str
    tick_seconds: float


class ServoCore:
    """One scenario's controller with servo semantics (see the module)."""

    def __init__(self, config: ServoConfig) -> None:
        from hrqp.scenarios import build, load_scenario

        self.config = config.checked()
        scenario = load_scenario(config.scenario)
        dim = build(scenario).arm.task_dim  # the spare slots' dimension: the arm's own
        self.scenario = replace(scenario, obstacles=scenario.obstacles + self._spares(dim))
        self.built = build(self.scenario)
        self.arm, self.dt = self.built.arm, 1.0 / config.rate_hz
        self.dims = ArmDims(self.arm.task_dim, 3 if self.arm.is_planar else 6, self.arm.nq)
        self._first_spare = len(scenario.obstacles)
        self.publish_every, self.stopping = 0, False
        self._slots = list(self.built.obstacles)
        self._scene, self._solid = self.built.scene, bool(self.built.solids)  # parked: far
        self.realtime = False
        """Whether the loop's process runs at the real-time priority asked for."""
        self.reset()

    def _spares(self, dim: int) -> tuple:
        from hrqp.scenarios import ObstacleSpec

        far = np.full(dim, PARKED)
        point = {"position": far, "charge": 0.0, "radius": 0.0}
        line = {"start": far, "end": far + 1.0, "charge": 0.0, "radius": 0.0}
        return tuple(
            [ObstacleSpec("point", point)] * self.config.spare_points
            + [ObstacleSpec("line", line)] * self.config.spare_lines
        )

    # ------------------------------------------------------------------ commands
    def reset(self) -> None:
        """Back to the scenario's start: joints, target, obstacles, gains; not paused."""
        built = self.built
        self.q = built.q_init.copy()
        self.qdot = np.zeros(self.arm.nv)
        self.target = np.asarray(built.reference(0.0)[0], dtype=float).copy()
        self.velocity: FloatArray | None = None
        self.hold, self.paused = True, False
        self.last_command = -math.inf
        self.t = 0.0
        self._ticks_to_svd, self._singular = 0, False
        self._used = set()
        for k, o in enumerate(built.obstacles):
            if k >= self._first_spare:
                self._park(o)
        if hasattr(built.controller, "reset"):
            built.controller.reset()

    @staticmethod
    def _park(o) -> None:
        o.charge, o.radius = 0.0, 0.0
        if hasattr(o, "position"):
            o.position = np.full(o.dim, PARKED)
        else:
            o.start, o.end = np.full(o.dim, PARKED), np.full(o.dim, PARKED + 1.0)

    def handle(self, request: Request, now: float) -> dict[str, Any]:
        """Apply a validated request; the reply's fields (raises :class:`ProtocolError`)."""
        f, rid = request.fields, request.id
        kind = request.type
        if kind == "set_target":
            return self._set_target(f, rid, now)
        if kind in ("add_obstacle", "move_obstacle", "remove_obstacle"):
            return getattr(self, f"_{kind}")(f, rid)
        if kind == "set_gains":
            return self._set_gains(f, rid)
        if kind == "pause":
            self.paused = True
        elif kind == "resume":
            self.paused = False
            self.last_command = now
        elif kind == "reset":
            self.reset()
        elif kind == "get_config":
            return {"config": self.describe()}
        else:
            raise ProtocolError(ErrorCode.UNSUPPORTED, f"{kind} is not a loop request", rid)
        return {}

    def _set_target(self, f, rid, now: float) -> dict[str, Any]:
        if f["kind"] == "pose":
            raise ProtocolError(
                ErrorCode.UNSUPPORTED, "this scenario's task is the tip position", rid
            )
        if f["kind"] == "position":
            self.target, self.velocity = f["value"].copy(), None
        else:
            self.velocity = f["value"].copy()
        self.hold, self.last_command = f["hold"], now
        return {}

    def _set_gains(self, f, rid) -> dict[str, Any]:
        controller = self.built.controller
        for key in f:
            if not hasattr(controller, key):
                raise ProtocolError(ErrorCode.UNSUPPORTED, f"the controller has no {key}", rid)
        for key, value in f.items():
            setattr(controller, key, value)
        return {}

    def _slot(self, f, rid) -> Any:
        k = f["obstacle_id"]
        if k not in self._used:
            raise ProtocolError(ErrorCode.UNKNOWN_OBSTACLE, f"no obstacle {k} was added", rid)
        return self._slots[k]

    def _add_obstacle(self, f, rid) -> dict[str, Any]:
        from hrqp.obstacles import PointCharge

        for k, o in enumerate(self.built.obstacles):
            free = k >= self._first_spare and k not in self._used
            if free and isinstance(o, PointCharge) == (f["kind"] == "point"):
                self._used.add(k)
                self._place(o, f)
                o.charge, o.radius = f["charge"], f["radius"]
                return {"obstacle_id": k}
        raise ProtocolError(ErrorCode.NO_SLOT, f"no free {f['kind']} slot left", rid)

    @staticmethod
    def _place(o, f) -> None:
        for key in ("position", "start", "end"):
            if key in f:
                if not hasattr(o, key):
                    raise ProtocolError(ErrorCode.BAD_MESSAGE, f"this obstacle has no {key}")
                setattr(o, key, f[key])

    def _move_obstacle(self, f, rid) -> dict[str, Any]:
        self._place(self._slot(f, rid), f)
        return {}

    def _remove_obstacle(self, f, rid) -> dict[str, Any]:
        o = self._slot(f, rid)
        self._used.discard(f["obstacle_id"])
        self._park(o)
        return {}

    # ------------------------------------------------------------------ the tick
    def warm_up(self, ticks: int = 20) -> None:
        """Run a few ticks (first calls load compiled kernels and fill caches), then reset."""
        now = time.perf_counter()
        for _ in range(ticks):
            self.tick(now)
            self.snapshot()
        self.reset()

    def tick(self, now: float, measured: FloatArray | None = None) -> TickRecord:
        """One control tick at wall time ``now`` (s, monotonic); ``measured``: robot joints."""
        start = time.perf_counter()
        if measured is not None:
            self.q = measured.copy()
        self.built.obstacles.update(self.t)
        stale = not self.hold and now - self.last_command > self.config.command_timeout
        if self.paused or stale:
            qdot = self._brake()
            code = ServoCode.PAUSED if self.paused else ServoCode.WATCHDOG
            message = "paused" if self.paused else "no target within the command timeout"
        else:
            if self.velocity is not None:
                self.target = self.target + self.dt * self.velocity
            qdot = self.built.controller.step(self.q, self.target, self.dt, self.velocity)
            code, message = self._status(qdot)
        if not np.isfinite(qdot).all():  # never a NaN command
            qdot, code, message = self._brake(), ServoCode.SAFE_STOP, "non-finite command"
        self.qdot = qdot
        if self.config.mode == "sim":
            self.q = self.arm.integrate(self.q, self.dt * qdot)
        self.t += self.dt
        return TickRecord(qdot, code, message, time.perf_counter() - start)

    def _brake(self) -> FloatArray:
        fastest = float(np.abs(self.qdot).max(initial=0.0))
        if fastest == 0.0:
            return np.zeros_like(self.qdot)
        keep = max(0.0, 1.0 - self.config.brake_acceleration * self.dt / fastest)
        return keep * self.qdot

    def _status(self, qdot: FloatArray) -> tuple[ServoCode, str]:
        status = getattr(self.built.controller, "status", None)
        code = getattr(getattr(status, "code", None), "value", "optimal")
        text = getattr(status, "message", "") or ""
        if code == "safe_stop":
            return ServoCode.SAFE_STOP, text
        if code == "clearance_relaxed":
            return ServoCode.HALT_FOR_COLLISION, text
        if code == "task_relaxed" and "clear" in text:
            return ServoCode.DECELERATE_FOR_COLLISION, text
        if status is not None and "fallback" in " ".join(getattr(status, "stages", ())):
            return ServoCode.SOLVER_FALLBACK, text
        theta = self.arm.joint_coordinates(self.q)
        at_bound = (theta <= self.arm.position_lower + BOUND_MARGIN) | (
            theta >= self.arm.position_upper - BOUND_MARGIN
        )
        if at_bound.any():
            return ServoCode.JOINT_BOUND, f"joint {int(np.argmax(at_bound))} at its limit"
        self._ticks_to_svd -= 1
        if self._ticks_to_svd <= 0:  # an SVD is a tenth of a tick at N = 20: not every tick
            self._ticks_to_svd = SVD_EVERY
            jac = self.arm.kinematics(self.q).tip_jacobian()
            self._singular = np.linalg.svd(jac, compute_uv=False).min() < SINGULAR_SIGMA
        if self._singular:
            return ServoCode.SINGULARITY, "the tip Jacobian is singular"
        return ServoCode.OK, text or "ok"

    # ------------------------------------------------------------------ what is seen
    def describe(self) -> dict[str, Any]:
        """The service's configuration: arm, rate, mode, obstacles' slots."""
        return {
            "scenario": self.scenario.name,
            "rate_hz": self.config.rate_hz,
            "mode": self.config.mode,
            "planar": bool(self.arm.is_planar),
            "joints": self.arm.nq,
            "links": self.arm.n_links,
            "task_dim": self.arm.task_dim,
            "command_timeout": self.config.command_timeout,
            "realtime": self.realtime,
            "obstacle_slots": {
                "points": self.config.spare_points,
                "lines": self.config.spare_lines,
            },
            "solids": [_describe_solid(s) for s in self.built.solids],
        }

    def snapshot(self) -> dict[str, Any]:
        """The state the stream sends: joints, points, target, obstacles in use, clearance."""
        state = self.arm.kinematics(self.q)
        obstacles = self.built.obstacles
        shown = [
            (k, o) for k, o in enumerate(obstacles) if k < self._first_spare or k in self._used
        ]
        return {
            "t": self.t,
            "q": self.q,
            "qdot": self.qdot,
            "tip": state.tip_position,
            "target": self.target,
            "points": state.points,
            "obstacles": [_describe_obstacle(k, o) for k, o in shown],
            "min_clearance": self._scene.measure(state).minimum if shown or self._solid else None,
        }


def _describe_solid(solid) -> dict[str, Any]:
    """A solid's surface triangles (static: sent once, with the configuration)."""
    surface = solid.surface()
    return {
        "kind": type(solid).__name__.lower(),
        "vertices": surface.vertices.round(5),
        "faces": surface.faces,
    }


def _describe_obstacle(k: int, o) -> dict[str, Any]:
    if hasattr(o, "position"):
        return {"id": k, "kind": "point", "position": o.position, "radius": o.radius}
    return {"id": k, "kind": "line", "start": o.start, "end": o.end, "radius": o.radius}


# ---------------------------------------------------------------------- the loop's process
class _Clock:
    """Tick deadlines at a fixed rate: sleep until shortly before, then spin."""

    SPIN = 3e-4

    def __init__(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz
        self.next = time.perf_counter()
        self.misses = 0
        self.jitter = self.worst_jitter = 0.0

    def wait(self) -> float:
        """Wait for the next deadline; the tick's start time.

        A tick that starts more than a period late is a miss, and the schedule moves on from
        now (no burst of catch-up ticks).
        """
        while True:
            left = self.next - time.perf_counter()
            if left <= 0.0:
                break
            if left > self.SPIN:
                time.sleep(left - self.SPIN)
        start = time.perf_counter()
        self.jitter = start - self.next
        self.worst_jitter = max(self.worst_jitter, self.jitter)
        if self.jitter > self.period:
            self.misses += 1
            self.next = start
        self.next += self.period
        return start


def _drain(core: ServoCore, requests, replies, now: float) -> FloatArray | None:
    """Apply every waiting request; the robot's latest measured joints, if any came."""
    from hrqp.service.protocol import encode, error_reply

    measured = None
    while requests.poll():
        try:
            client, request = requests.recv()
        except EOFError:  # the service is gone: stop at once (nothing is left to command)
            raise SystemExit(0) from None
        if request is None:  # the server's stop: brake to rest, then end
            core.paused, core.stopping = True, True
            continue
        if request.type == "_publish":
            core.publish_every = request.fields["every"]
            continue
        if request.type == "measured":
            measured = (client, request)
            continue
        try:
            fields = core.handle(request, now)
            kind = "config" if request.type == "get_config" else "ok"
            replies.send(("reply", client, encode(kind, request.id, **fields), now))
        except ProtocolError as exc:
            exc.request_id = request.id
            replies.send(("reply", client, error_reply(exc), now))
    return measured


def run_servo(config: ServoConfig, requests, replies, slot_name: str) -> None:
    """The loop's process: tick ``config.rate_hz`` times a second until told to stop.

    ``requests`` yields ``(client, Request)``: ``Request("_publish", fields={"every": k})``
    sets the state's publication to every ``k`` ticks (0: none); ``(client, None)`` stops the
    loop once the arm has braked to rest (at most ``STOP_SECONDS``). ``replies`` gets the small
    messages ``("reply", client, text, t)`` and ``("command", client, text, t)`` (robot mode);
    the state goes to the shared :class:`~hrqp.service.slot.StateSlot` named ``slot_name``,
    which never blocks.
    """
    from hrqp.service.protocol import encode

    # The service's process handles SIGINT/SIGTERM and stops this loop after braking.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if config.cpu is not None:
        os.sched_setaffinity(0, {config.cpu})
    from hrqp.service.slot import StateSlot

    core = ServoCore(config)
    core.realtime = _take_realtime(config.rt_priority, pinned=config.cpu is not None)
    core.warm_up()
    slot = StateSlot(slot_name)
    gc.collect()
    gc.freeze()  # what start-up made is never collected: no long collection in a tick
    replies.send(("ready", core.describe(), core.dims))
    clock, ticks, worst, stop_at = _Clock(config.rate_hz), 0, 0.0, math.inf
    while True:
        start = clock.wait()
        measured = _drain(core, requests, replies, start)
        if config.mode == "robot":
            measured = measured or _await_robot(core, requests, replies, clock)
        q = None if measured is None else measured[1].fields["q"]
        record = core.tick(time.perf_counter(), q)
        ticks += 1
        worst = max(worst, record.tick_seconds)
        if measured is not None:
            body = encode("command", measured[1].id, qdot=record.qdot, status=record.code.value)
            replies.send(("command", measured[0], body, start))
        if core.stopping and (not record.qdot.any() or ticks > stop_at):
            return
        if core.stopping and stop_at == math.inf:
            stop_at = ticks + STOP_SECONDS * config.rate_hz
        if core.publish_every and ticks % core.publish_every == 0:
            snap = core.snapshot()
            snap.update(
                status={"code": record.code.value, "message": record.message},
                tick_us=record.tick_seconds * 1e6,
                worst_tick_us=worst * 1e6,
                jitter_us=clock.jitter * 1e6,
                worst_jitter_us=clock.worst_jitter * 1e6,
                deadline_misses=clock.misses,
                ticks=ticks,
                applied_at=core.last_command,
            )
            slot.write(snap)


def _take_realtime(priority: int | None, pinned: bool = False) -> bool:
    """Ask for ``SCHED_FIFO`` at ``priority`` (see :class:`ServoConfig`); whether it was given.

    Only where the server keeps a CPU of its own: the loop pinned (the server then keeps off
    its CPU), or two or more CPUs that this process may use.
    """
    if priority is None or not hasattr(os, "sched_setscheduler"):
        return False
    if not pinned and len(os.sched_getaffinity(0)) < 2:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError:  # not permitted here: normal priority
        return False
    return True


def _await_robot(core: ServoCore, requests, replies, clock: _Clock):
    """Robot mode: wait (up to the robot timeout) for the robot's measured joints."""
    deadline = time.perf_counter() + core.config.robot_timeout
    while time.perf_counter() < deadline:
        if requests.poll(max(0.0, deadline - time.perf_counter())):
            measured = _drain(core, requests, replies, time.perf_counter())
            if measured is not None:
                return measured
    clock.next = time.perf_counter()  # the robot's clock leads
    core.last_command = -math.inf  # no measurement: brake from the last command
    return None
