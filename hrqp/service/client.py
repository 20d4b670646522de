"""Python clients of the service: :class:`Client` (blocking) and :class:`AsyncClient` (asyncio).

Both speak the protocol of :mod:`hrqp.service.protocol`: each request carries an id, and the
call returns its reply (an ``error`` reply raises :class:`ServiceError`). State frames that
arrive in between are kept; :meth:`Client.state` returns the newest one.
"""

from __future__ import annotations

import itertools
import json
import time
from typing import Any

import numpy as np
from websockets.asyncio.client import connect as async_connect
from websockets.sync.client import connect

from hrqp.errors import HrqpError

__all__ = ["AsyncClient", "Client", "ServiceError"]


class ServiceError(HrqpError, RuntimeError):
    """The service refused a request: ``code`` and ``message`` as it sent them."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code, self.message = code, message


def _url(host: str, port: int, token: str | None) -> str:
    return f"ws://{host}:{port}/ws" + (f"?token={token}" if token else "")


def _frame(kind: str, rid: int, fields: dict[str, Any]) -> str:
    body = {"v": 1, "type": kind, "id": rid}
    body.update(
        {k: np.asarray(v).tolist() if hasattr(v, "__len__") else v for k, v in fields.items()}
    )
    return json.dumps(body)


class _Replies:
    """What both clients share: ids, the newest state, replies matched to their requests."""

    def __init__(self) -> None:
        self._ids = itertools.count(1)
        self.latest: dict[str, Any] | None = None
        self.states = 0

    def take(self, text: str, rid: int) -> dict[str, Any] | None:
        message = json.loads(text)
        if message.get("type") == "state" and message.get("id") == rid:  # get_state's reply
            return message
        if message.get("type") == "state":
            self.latest = message
            self.states += 1
            return None
        unmatched = message.get("type") == "error" and message.get("id") is None
        if message.get("id") != rid and not unmatched:  # an error the server could not match
            return None
        if message["type"] == "error":
            raise ServiceError(message["code"], message["message"])
        return message


class Client(_Replies):
    """A blocking client: ``Client(port=8765).set_target(position=[1.0, 2.0])``."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8765,
        *,
        token: str | None = None,
        timeout: float = 5.0,
    ) -> None:
        super().__init__()
        self.timeout = timeout
        self.connection = connect(
            _url(host, port, token), max_size=None, compression=None, legacy=True
        )

    def request(self, kind: str, **fields: Any) -> dict[str, Any]:
        """Send one request and wait for its reply (``ServiceError`` for an error reply)."""
        rid = next(self._ids)
        self.connection.send(_frame(kind, rid, fields))
        deadline = time.monotonic() + self.timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no reply to {kind} within {self.timeout} s")
            reply = self.take(self.connection.recv(timeout=left), rid)
            if reply is not None:
                return reply

    def state(self, timeout: float | None = None, *, fresh: bool = False) -> dict[str, Any]:
        """The newest state frame of the stream (subscribe first).

        ``fresh``: a state written after this request reached the service instead
        (``get_state``; no subscription needed): it reflects every request acknowledged before.
        """
        if fresh:
            return self.request("get_state")
        self._drain()
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while self.latest is None:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("no state frame")
            self.take(self.connection.recv(timeout=left), -1)
        return self.latest

    def _drain(self) -> None:
        """Read every frame already received (keeping the newest state)."""
        while True:
            try:
                self.take(self.connection.recv(timeout=0), -1)
            except TimeoutError:
                return

    def close(self) -> None:
        """Close the connection (the service's watchdog then brakes a streamed target)."""
        self.connection.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # the protocol's requests
    def hello(self, token: str | None = None) -> dict[str, Any]:
        """Present the token; the reply holds the service's configuration."""
        return self.request("hello", **({"token": token} if token else {}))

    def set_target(self, **target: Any) -> dict[str, Any]:
        """Set the target: ``position=``, ``pose=`` or ``velocity=``.

        ``hold=True`` exempts it from the watchdog (a target set once, not streamed).
        """
        return self.request("set_target", **target)

    def subscribe(self, rate_hz: float) -> dict[str, Any]:
        """Ask for state frames at ``rate_hz``."""
        return self.request("subscribe", rate_hz=rate_hz)

    def measured(self, q: Any) -> dict[str, Any]:
        """Robot mode: report the joints; the reply is the command (``qdot``, ``status``)."""
        return self.request("measured", q=q)


class AsyncClient(_Replies):
    """The asyncio client: ``async with AsyncClient(port=p) as c: await c.request(...)``."""

    def __init__(
        self, host: str = "127.0.0.1", port: int = 8765, *, token: str | None = None
    ) -> None:
        super().__init__()
        self._url = _url(host, port, token)
        self.connection = None

    async def __aenter__(self) -> AsyncClient:
        self.connection = await async_connect(self._url, max_size=None, compression=None)
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.connection.close()

    async def request(self, kind: str, **fields: Any) -> dict[str, Any]:
        """Send one request and wait for its reply (``ServiceError`` for an error reply)."""
        rid = next(self._ids)
        await self.connection.send(_frame(kind, rid, fields))
        while True:
            reply = self.take(await self.connection.recv(), rid)
            if reply is not None:
                return reply

    async def next_state(self) -> dict[str, Any]:
        """The next state frame that arrives."""
        seen = self.states
        while self.states == seen:
            self.take(await self.connection.recv(), -1)
        return self.latest
