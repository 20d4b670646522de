"""The network side of the service: WebSocket API, state streams and the browser view.

:class:`Service` starts the servo loop (:func:`hrqp.service.servo.run_servo`) in its own process
and serves, on one port, the live view at ``/`` and the WebSocket API at ``/ws``. Requests are
validated here (:func:`hrqp.service.protocol.parse_request`): a bad one gets an ``error`` reply
and never reaches the loop. The loop's state is fanned out to each subscriber at its own rate;
a client that cannot keep up loses frames, never delays the loop or the others.

Security: the service binds to loopback by default; any other address needs a ``token``, which
every connection presents (``?token=...`` in the URL, or a ``hello`` message first). Frames
over :data:`~hrqp.service.protocol.MAX_MESSAGE_BYTES` are refused, and each connection may
send at most ``max_rate`` messages a second (a token bucket; the excess is refused).
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import hmac
import ipaddress
import itertools
import math
import multiprocessing
import os
import signal
import time
from dataclasses import dataclass
from http import HTTPStatus
from importlib import resources
from typing import Any
from urllib.parse import parse_qs, urlparse

from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request as HttpRequest
from websockets.http11 import Response

from hrqp.errors import ParameterError
from hrqp.service.protocol import (
    ErrorCode,
    ProtocolError,
    Request,
    encode,
    error_reply,
    parse_request,
)
from hrqp.service.servo import ServoConfig, run_servo
from hrqp.service.slot import StateSlot

__all__ = ["Service", "ServiceConfig", "is_loopback"]

MIN_PUBLISH_HZ = 20.0
"""The loop sends its state at least this often: ``get_state`` waits for at most two periods."""

FRAME_LIMIT = 1 << 20
"""Frames over this (bytes) close the connection (websockets' own limit); between
MAX_MESSAGE_BYTES and this they get a ``too_large`` reply."""


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (or ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class ServiceConfig:
    """Where and how the service listens (the loop's own settings are ``servo``)."""

    servo: ServoConfig
    host: str = "127.0.0.1"
    port: int = 8765
    token: str | None = None
    max_rate: float = 500.0
    """Messages per second a connection may send (bursts of twice that)."""

    def checked(self) -> ServiceConfig:
        """The config, or :class:`ParameterError` for a bind that needs a token."""
        if not is_loopback(self.host) and not self.token:
            raise ParameterError(
                f"binding to {self.host} (not loopback) needs --token; every client presents it"
            )
        self.servo.checked()
        cpu = self.servo.cpu
        if cpu is not None and cpu not in os.sched_getaffinity(0):
            raise ParameterError(f"loop CPU {cpu} is not one this process may use")
        if not 0 < self.port < 65536 and self.port != 0:
            raise ParameterError(f"port must be in 1..65535 (or 0: any), got {self.port}")
        return self


class _Client:
    """One connection: its rate budget, subscription and send state."""

    def __init__(self, ident: int, connection: ServerConnection, authorized: bool) -> None:
        self.id, self.connection, self.authorized = ident, connection, authorized
        self.tokens, self.stamp = math.inf, time.monotonic()  # a full bucket to start
        self.rate_hz = 0.0
        self.next_due = 0.0
        self.busy = False
        self.dropped = 0

    def allow(self, max_rate: float) -> bool:
        now = time.monotonic()
        self.tokens = min(2.0 * max_rate, self.tokens + (now - self.stamp) * max_rate)
        self.stamp = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


class Service:
    """The servo loop's process and the server in front of it (see the module)."""

    def __init__(self, config: ServiceConfig) -> None:
        self.config = config.checked()
        self._clients: dict[int, _Client] = {}
        self._ids = itertools.count(1)
        self._waiting: list[tuple[_Client, Any, int]] = []
        """``get_state`` requests: client, id, the slot write that must be done before it."""
        self._stopping = asyncio.Event()
        self._tasks: set[asyncio.Task] = set()
        self._read_period = 1.0 / MIN_PUBLISH_HZ
        self.port: int | None = None

    # ------------------------------------------------------------------ the loop's process
    def _start_loop(self) -> None:
        ctx = multiprocessing.get_context("spawn")
        loop_end, self._requests = ctx.Pipe(duplex=False)  # the loop reads, we write
        self._replies, reply_end = ctx.Pipe(duplex=False)  # we read, the loop writes
        self._loop_end, self._reply_end = loop_end, reply_end
        self.slot = StateSlot()
        self.process = ctx.Process(
            target=run_servo,
            args=(self.config.servo, loop_end, reply_end, self.slot.name),
            daemon=True,
        )
        self.process.start()
        cpu = self.config.servo.cpu
        if cpu is not None:  # the server keeps off the loop's CPU
            others = os.sched_getaffinity(0) - {cpu}
            if others:
                os.sched_setaffinity(0, others)
        kind, self.description, self.dims = self._replies.recv()  # blocks until built
        if kind != "ready":
            raise RuntimeError("the servo loop did not start")
        self._publish_rate()

    def _on_loop_message(self) -> None:
        while self._replies.poll():
            message = self._replies.recv()
            client = self._clients.get(message[1])
            if client is not None:
                self._send(client, message[2])

    async def _read_states(self) -> None:
        """Take the loop's newest state from the slot at the publication rate, and pass it on."""
        while True:
            await asyncio.sleep(self._read_period)
            snapshot = self.slot.read()
            if snapshot is not None:
                self._answer_waiting(snapshot)
                self._fan_out(snapshot)

    def _answer_waiting(self, snapshot: dict[str, Any]) -> None:
        """Answer the ``get_state`` requests that ``snapshot`` (the slot's last read) is new for."""
        seen, still = self.slot.seen, []
        for client, rid, after in self._waiting:
            if seen <= after:
                still.append((client, rid, after))
            elif client.id in self._clients:
                self._send(client, encode("state", rid, **snapshot))
        self._waiting = still

    def _fan_out(self, snapshot: dict[str, Any]) -> None:
        text = None
        now = time.monotonic()
        for client in list(self._clients.values()):
            if client.rate_hz <= 0.0 or now < client.next_due:
                continue
            client.next_due = max(now, client.next_due + 1.0 / client.rate_hz)
            if client.busy:  # a slow client loses the frame
                client.dropped += 1
                continue
            text = text or encode("state", None, **snapshot)
            self._send(client, text)

    def _send(self, client: _Client, text: str) -> None:
        async def send() -> None:
            client.busy = True
            try:
                await client.connection.send(text)
            except ConnectionClosed:
                pass
            finally:
                client.busy = False

        task = asyncio.get_running_loop().create_task(send())
        self._tasks.add(task)  # the loop keeps only weak references to its tasks
        task.add_done_callback(self._tasks.discard)

    def _publish_rate(self) -> None:
        fastest = max((c.rate_hz for c in self._clients.values()), default=0.0)
        fastest = max(fastest, MIN_PUBLISH_HZ)  # get_state's snapshot stays this fresh
        every = max(1, math.floor(self.config.servo.rate_hz / fastest))
        self._read_period = every / self.config.servo.rate_hz / 2.0  # twice per publication
        self._requests.send((0, Request("_publish", None, {"every": every})))

    # ------------------------------------------------------------------ connections
    def _http(self, connection: ServerConnection, request: HttpRequest) -> Response | None:
        url = urlparse(request.path)
        if url.path == "/ws":
            return None
        if url.path not in ("/", "/index.html"):
            return connection.respond(HTTPStatus.NOT_FOUND, "not found\n")
        if self.config.token and not self._token_ok(parse_qs(url.query).get("token", [None])[0]):
            return connection.respond(HTTPStatus.UNAUTHORIZED, "token required\n")
        page = resources.files("hrqp.service").joinpath("static/index.html").read_bytes()
        headers = Headers({"Content-Type": "text/html; charset=utf-8"})
        headers["Content-Length"] = str(len(page))
        headers["Cache-Control"] = "no-store"
        return Response(HTTPStatus.OK, "OK", headers, page)

    def _token_ok(self, given: str | None) -> bool:
        return given is not None and hmac.compare_digest(given, self.config.token or "")

    async def _handle(self, connection: ServerConnection) -> None:
        query = parse_qs(urlparse(connection.request.path).query)
        authorized = not self.config.token or self._token_ok(query.get("token", [None])[0])
        client = _Client(next(self._ids), connection, authorized)
        self._clients[client.id] = client
        try:
            async for text in connection:
                self._receive(client, text)
        except ConnectionClosed:
            pass
        finally:
            self._clients.pop(client.id, None)
            if client.rate_hz > 0:
                self._publish_rate()

    def _receive(self, client: _Client, text: str | bytes) -> None:
        try:
            if not client.allow(self.config.max_rate):
                raise ProtocolError(ErrorCode.RATE_LIMITED, "over the message rate limit")
            request = parse_request(text, self.dims)
            if request.type == "hello":
                self._hello(client, request)
                return
            if not client.authorized:
                raise ProtocolError(ErrorCode.UNAUTHORIZED, "present the token first", request.id)
            if request.type == "get_state":
                # Answered with a snapshot whose write began after now: one that reflects
                # every request the loop acknowledged before this one (a write already begun,
                # or done but not yet read, may predate them).
                begun = self.slot.sequence()
                self._waiting.append((client, request.id, begun + begun % 2))
                return
            if request.type in ("subscribe", "unsubscribe"):
                client.rate_hz = request.fields.get("rate_hz", 0.0)
                client.next_due = 0.0
                self._publish_rate()
                self._send(client, encode("ok", request.id))
                return
            if request.type == "measured" and self.config.servo.mode != "robot":
                raise ProtocolError(ErrorCode.UNSUPPORTED, "measured is for robot mode", request.id)
            self._requests.send((client.id, request))
        except ProtocolError as exc:
            self._send(client, error_reply(exc))

    def _hello(self, client: _Client, request: Request) -> None:
        given = request.fields["token"]
        if self.config.token and not client.authorized and not self._token_ok(given):
            raise ProtocolError(ErrorCode.UNAUTHORIZED, "wrong or missing token", request.id)
        if self.config.token and given is not None and not self._token_ok(given):
            raise ProtocolError(ErrorCode.UNAUTHORIZED, "wrong token", request.id)
        client.authorized = True
        self._send(client, encode("welcome", request.id, protocol=1, config=self.description))

    # ------------------------------------------------------------------ running
    async def serve(self, ready: asyncio.Event | None = None) -> None:
        """Run until :meth:`stop` (or SIGINT/SIGTERM): then brake the arm to rest and exit."""
        self._start_loop()
        loop = asyncio.get_running_loop()
        loop.add_reader(self._replies.fileno(), self._on_loop_message)
        reader = asyncio.create_task(self._read_states())
        gc.collect()
        gc.freeze()
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):  # not main thread
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, self._stopping.set)
        async with serve(
            self._handle,
            self.config.host,
            self.config.port,
            process_request=self._http,
            max_size=FRAME_LIMIT,
            compression=None,
        ) as server:
            self.port = server.sockets[0].getsockname()[1]
            if ready is not None:
                ready.set()
            await self._stopping.wait()
        reader.cancel()
        loop.remove_reader(self._replies.fileno())
        self._requests.send((0, None))  # the loop brakes to rest, then exits
        await loop.run_in_executor(None, self.process.join, 5.0)
        if self.process.is_alive():
            self.process.terminate()
        self.slot.close()

    def stop(self) -> None:
        """Ask :meth:`serve` to stop (thread-safe from the serving loop only)."""
        self._stopping.set()
