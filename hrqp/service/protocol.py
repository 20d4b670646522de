"""The service's message protocol (version 1): JSON objects over WebSocket, validated here.

Every message is a JSON object with ``"v": 1`` and a ``"type"``; a request may carry an ``"id"``
(a string or an integer) that its reply repeats. :func:`parse_request` turns a text frame into a
typed :class:`Request` or raises :class:`ProtocolError` with a code and a message that names the
problem; the server answers such an error with an ``error`` reply and changes nothing. The full
description, with examples, is docs/service.md.

Requests: ``hello``, ``set_target``, ``add_obstacle``, ``move_obstacle``, ``remove_obstacle``,
``set_gains``, ``pause``, ``resume``, ``reset``, ``get_config``, ``get_state``, ``subscribe``,
``unsubscribe``, ``measured`` (robot mode). Replies: ``welcome``, ``ok``, ``config``,
``error``, ``state``, ``command``.
"""

from __future__ import annotations

import enum
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "MAX_MESSAGE_BYTES",
    "PROTOCOL_VERSION",
    "ErrorCode",
    "ProtocolError",
    "Request",
    "ServoCode",
    "encode",
    "error_reply",
    "parse_request",
]

PROTOCOL_VERSION = 1
MAX_MESSAGE_BYTES = 64 * 1024
"""Largest text frame the server reads (bytes); larger ones are refused (``too_large``)."""
MAX_RATE_HZ = 1000.0
"""Fastest state stream a client may ask for."""


class ErrorCode(enum.StrEnum):
    """Why a request was refused (the ``code`` of an ``error`` reply)."""

    BAD_JSON = "bad_json"
    BAD_MESSAGE = "bad_message"
    UNKNOWN_TYPE = "unknown_type"
    BAD_VALUE = "bad_value"
    BAD_SHAPE = "bad_shape"
    NOT_FINITE = "not_finite"
    UNKNOWN_OBSTACLE = "unknown_obstacle"
    NO_SLOT = "no_slot"
    UNSUPPORTED = "unsupported"
    UNAUTHORIZED = "unauthorized"
    TOO_LARGE = "too_large"
    RATE_LIMITED = "rate_limited"


class ServoCode(enum.StrEnum):
    """The servo loop's status (MoveIt Servo's, plus the QP's own outcomes)."""

    OK = "ok"
    DECELERATE_FOR_COLLISION = "decelerate_for_collision"
    HALT_FOR_COLLISION = "halt_for_collision"
    JOINT_BOUND = "joint_bound"
    SINGULARITY = "singularity"
    SOLVER_FALLBACK = "solver_fallback"
    SAFE_STOP = "safe_stop"
    PAUSED = "paused"
    WATCHDOG = "watchdog"


class ProtocolError(Exception):
    """A request the server refuses: ``code`` (:class:`ErrorCode`) and a readable message."""

    def __init__(self, code: ErrorCode, message: str, request_id: Any = None) -> None:
        super().__init__(message)
        self.code, self.message, self.request_id = code, message, request_id


@dataclass(frozen=True)
class Request:
    """A validated request: its ``type``, ``id`` and fields (vectors as float arrays)."""

    type: str
    id: Any = None
    fields: Mapping[str, Any] = field(default_factory=dict)


def encode(kind: str, request_id: Any = None, **fields: Any) -> str:
    """A reply or event as a JSON text frame (arrays as lists, non-finite numbers as null)."""
    body: dict[str, Any] = {"v": PROTOCOL_VERSION, "type": kind}
    if request_id is not None:
        body["id"] = request_id
    body.update({k: _plain(v) for k, v in fields.items()})
    return json.dumps(body, separators=(",", ":"), allow_nan=False)


def error_reply(error: ProtocolError) -> str:
    """The ``error`` reply to a refused request."""
    return encode("error", error.request_id, code=error.code.value, message=error.message)


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f" and np.isfinite(value).all():
            return value.tolist()  # one call, not a walk over every number
        return _plain(value.tolist())
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


# ---------------------------------------------------------------------- validation
def _vector(data: Mapping[str, Any], key: str, size: int | None, rid: Any) -> FloatArray:
    value = data.get(key)
    if not isinstance(value, list) or not all(
        isinstance(x, int | float) and not isinstance(x, bool) for x in value
    ):
        raise ProtocolError(ErrorCode.BAD_VALUE, f"{key} must be a list of numbers", rid)
    arr = np.array(value, dtype=float)
    if size is not None and arr.shape != (size,):
        raise ProtocolError(
            ErrorCode.BAD_SHAPE, f"{key} must have {size} numbers, got {arr.shape[0]}", rid
        )
    if not np.isfinite(arr).all():
        raise ProtocolError(ErrorCode.NOT_FINITE, f"{key} holds NaN or inf", rid)
    return arr


def _number(data: Mapping[str, Any], key: str, rid: Any, *, low: float = 0.0) -> float:
    value = data.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ProtocolError(ErrorCode.BAD_VALUE, f"{key} must be a number", rid)
    if not math.isfinite(value):
        raise ProtocolError(ErrorCode.NOT_FINITE, f"{key} must be finite", rid)
    if value < low:
        raise ProtocolError(ErrorCode.BAD_VALUE, f"{key} must be >= {low}, got {value}", rid)
    return float(value)


def _only(data: Mapping[str, Any], allowed: set[str], rid: Any) -> None:
    unknown = sorted(set(data) - allowed - {"v", "type", "id"})
    if unknown:
        raise ProtocolError(ErrorCode.BAD_MESSAGE, f"unknown field(s) {unknown}", rid)


def _target(data, rid, dims) -> dict[str, Any]:
    keys = [k for k in ("position", "pose", "velocity") if k in data]
    if len(keys) != 1:
        raise ProtocolError(
            ErrorCode.BAD_MESSAGE, "set_target needs exactly one of position, pose, velocity", rid
        )
    kind = keys[0]
    size = dims.task if kind != "pose" else dims.pose
    out: dict[str, Any] = {"kind": kind, "value": _vector(data, kind, size, rid)}
    hold = data.get("hold", False)
    if not isinstance(hold, bool):
        raise ProtocolError(ErrorCode.BAD_VALUE, "hold must be true or false", rid)
    out["hold"] = hold
    _only(data, {kind, "hold"}, rid)
    return out


def _obstacle(data, rid, dims) -> dict[str, Any]:
    spec = data.get("obstacle")
    if not isinstance(spec, dict):
        raise ProtocolError(ErrorCode.BAD_MESSAGE, "obstacle must be an object", rid)
    kind = spec.get("kind")
    if kind not in ("point", "line"):
        raise ProtocolError(ErrorCode.BAD_VALUE, "obstacle.kind must be 'point' or 'line'", rid)
    out: dict[str, Any] = {"kind": kind}
    ends = ("position",) if kind == "point" else ("start", "end")
    for key in ends:
        out[key] = _vector(spec, key, dims.task, rid)
    for key, default in (("radius", 0.0), ("charge", 1.0)):
        out[key] = _number(spec, key, rid) if key in spec else default
    _only(spec, {"kind", *ends, "radius", "charge"}, rid)
    _only(data, {"obstacle"}, rid)
    return out


def _obstacle_id(data, rid) -> int:
    value = data.get("obstacle_id")
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ProtocolError(ErrorCode.BAD_VALUE, "obstacle_id must be an integer >= 0", rid)
    return value


def _fields(kind: str, data: Mapping[str, Any], rid: Any, dims: Any) -> dict[str, Any]:
    """The request's validated fields (``dims``: the arm's task, pose and joint sizes)."""
    if kind == "set_target":
        return _target(data, rid, dims)
    if kind == "add_obstacle":
        return _obstacle(data, rid, dims)
    if kind == "move_obstacle":
        out = {"obstacle_id": _obstacle_id(data, rid)}
        for key in ("position", "start", "end"):
            if key in data:
                out[key] = _vector(data, key, dims.task, rid)
        if len(out) == 1:
            raise ProtocolError(ErrorCode.BAD_MESSAGE, "move_obstacle needs a position", rid)
        _only(data, set(out), rid)
        return out
    if kind == "remove_obstacle":
        _only(data, {"obstacle_id"}, rid)
        return {"obstacle_id": _obstacle_id(data, rid)}
    if kind == "set_gains":
        out = {k: _number(data, k, rid) for k in ("task_gain", "null_gain") if k in data}
        if not out:
            raise ProtocolError(
                ErrorCode.BAD_MESSAGE, "set_gains needs task_gain or null_gain", rid
            )
        _only(data, set(out), rid)
        return out
    if kind == "subscribe":
        rate = _number(data, "rate_hz", rid)
        if not 0.0 < rate <= MAX_RATE_HZ:
            raise ProtocolError(
                ErrorCode.BAD_VALUE, f"rate_hz must be in (0, {MAX_RATE_HZ:g}]", rid
            )
        _only(data, {"rate_hz"}, rid)
        return {"rate_hz": rate}
    if kind == "measured":
        _only(data, {"q"}, rid)
        return {"q": _vector(data, "q", dims.joints, rid)}
    if kind == "hello":
        token = data.get("token")
        if token is not None and not isinstance(token, str):
            raise ProtocolError(ErrorCode.BAD_VALUE, "token must be a string", rid)
        _only(data, {"token"}, rid)
        return {"token": token}
    _only(data, set(), rid)
    return {}


REQUEST_TYPES = (
    "hello",
    "set_target",
    "add_obstacle",
    "move_obstacle",
    "remove_obstacle",
    "set_gains",
    "pause",
    "resume",
    "reset",
    "get_config",
    "get_state",
    "subscribe",
    "unsubscribe",
    "measured",
)


def parse_request(text: str | bytes, dims: Any) -> Request:
    """Validate one text frame against the arm's sizes ``dims`` (``task``, ``pose``, ``joints``).

    Raises
    ------
    ProtocolError
        Not JSON, not an object, wrong version, unknown type or field, a value of the wrong
        type, shape or range, NaN or inf.
    """
    if isinstance(text, bytes):
        raise ProtocolError(ErrorCode.BAD_MESSAGE, "messages are JSON text frames, not binary")
    if len(text.encode()) > MAX_MESSAGE_BYTES:
        raise ProtocolError(ErrorCode.TOO_LARGE, f"message over {MAX_MESSAGE_BYTES} bytes")
    try:
        data = json.loads(text, parse_constant=_no_constant)
    except (ValueError, RecursionError) as exc:
        raise ProtocolError(ErrorCode.BAD_JSON, f"not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ProtocolError(ErrorCode.BAD_MESSAGE, "a message must be a JSON object")
    rid = data.get("id")
    if rid is not None and (isinstance(rid, bool) or not isinstance(rid, str | int)):
        raise ProtocolError(ErrorCode.BAD_VALUE, "id must be a string or an integer")
    if data.get("v") != PROTOCOL_VERSION:
        raise ProtocolError(
            ErrorCode.UNSUPPORTED, f"protocol version must be {PROTOCOL_VERSION}", rid
        )
    kind = data.get("type")
    if kind not in REQUEST_TYPES:
        raise ProtocolError(ErrorCode.UNKNOWN_TYPE, f"unknown message type {kind!r}", rid)
    return Request(kind, rid, _fields(kind, data, rid, dims))


def _no_constant(name: str) -> float:
    raise ProtocolError(ErrorCode.NOT_FINITE, f"{name} is not a number in this protocol")
