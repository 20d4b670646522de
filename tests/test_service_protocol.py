"""The service's protocol (hrqp.service.protocol): every request type parsed, every kind of bad
message refused with its code, replies encoded as strict JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hrqp.service.protocol import (
    MAX_MESSAGE_BYTES,
    REQUEST_TYPES,
    ErrorCode,
    ProtocolError,
    encode,
    error_reply,
    parse_request,
)
from hrqp.service.servo import ArmDims

DIMS = ArmDims(task=2, pose=3, joints=4)

GOOD = {
    "hello": {"token": "abc"},
    "set_target": {"position": [1.0, 2.0], "hold": True},
    "add_obstacle": {"obstacle": {"kind": "line", "start": [0, 0], "end": [1, 0], "radius": 0.1}},
    "move_obstacle": {"obstacle_id": 3, "position": [1.0, 1.0]},
    "remove_obstacle": {"obstacle_id": 3},
    "set_gains": {"task_gain": 5.0},
    "pause": {},
    "resume": {},
    "reset": {},
    "get_config": {},
    "get_state": {},
    "subscribe": {"rate_hz": 100},
    "unsubscribe": {},
    "measured": {"q": [0.1, 0.2, 0.3, 0.4]},
}


def _text(kind: str, **fields) -> str:
    return json.dumps({"v": 1, "type": kind, "id": 7, **fields})


@pytest.mark.parametrize("kind", REQUEST_TYPES)
def test_every_request_type_parses_with_its_fields(kind):
    request = parse_request(_text(kind, **GOOD[kind]), DIMS)
    assert (request.type, request.id) == (kind, 7)
    for key, value in GOOD[kind].items():
        got = request.fields.get(key, request.fields.get("value"))
        if isinstance(value, list):
            np.testing.assert_allclose(got, value)


def test_targets_keep_their_kind_and_hold_flag():
    pose = parse_request(_text("set_target", pose=[1, 2, 0.5]), DIMS)
    assert pose.fields["kind"] == "pose"
    assert not pose.fields["hold"]
    speed = parse_request(_text("set_target", velocity=[0.1, 0.0]), DIMS)
    np.testing.assert_allclose(speed.fields["value"], [0.1, 0.0])


BAD = [
    ("not json", ErrorCode.BAD_JSON),
    ("[1, 2]", ErrorCode.BAD_MESSAGE),
    (json.dumps({"v": 2, "type": "pause"}), ErrorCode.UNSUPPORTED),
    (json.dumps({"v": 1, "type": "fly"}), ErrorCode.UNKNOWN_TYPE),
    (json.dumps({"v": 1, "type": "pause", "id": [1]}), ErrorCode.BAD_VALUE),
    (_text("set_target", position=[1.0]), ErrorCode.BAD_SHAPE),
    (_text("set_target", position=[1.0, "x"]), ErrorCode.BAD_VALUE),
    ('{"v": 1, "type": "set_target", "position": [1.0, NaN]}', ErrorCode.NOT_FINITE),
    (_text("set_target", position=[1e308 * 10, 0.0]), ErrorCode.NOT_FINITE),
    (_text("set_target", position=[1, 2], velocity=[0, 0]), ErrorCode.BAD_MESSAGE),
    (_text("set_target", position=[1, 2], speed=3), ErrorCode.BAD_MESSAGE),
    (_text("set_target", position=[1, 2], hold="yes"), ErrorCode.BAD_VALUE),
    (_text("add_obstacle", obstacle={"kind": "cube"}), ErrorCode.BAD_VALUE),
    (_text("add_obstacle", obstacle={"kind": "point", "position": [0, 0], "radius": -1}),
     ErrorCode.BAD_VALUE),
    (_text("move_obstacle", obstacle_id=-1, position=[0, 0]), ErrorCode.BAD_VALUE),
    (_text("move_obstacle", obstacle_id=1), ErrorCode.BAD_MESSAGE),
    (_text("set_gains"), ErrorCode.BAD_MESSAGE),
    (_text("subscribe", rate_hz=0), ErrorCode.BAD_VALUE),
    (_text("subscribe", rate_hz=1e6), ErrorCode.BAD_VALUE),
    (_text("measured", q=[0.0, 0.0]), ErrorCode.BAD_SHAPE),
    (_text("pause", extra=1), ErrorCode.BAD_MESSAGE),
    ("x" * (MAX_MESSAGE_BYTES + 1), ErrorCode.TOO_LARGE),
]  # fmt: skip


@pytest.mark.parametrize(("text", "code"), BAD)
def test_bad_messages_are_refused_with_a_code_that_names_the_problem(text, code):
    with pytest.raises(ProtocolError) as caught:
        parse_request(text, DIMS)
    assert caught.value.code is code
    reply = json.loads(error_reply(caught.value))
    assert (reply["type"], reply["code"]) == ("error", code.value)
    assert reply["message"]


def test_binary_frames_are_refused():
    with pytest.raises(ProtocolError, match="text"):
        parse_request(b"{}", DIMS)


def test_replies_are_strict_json_with_arrays_and_no_nan():
    text = encode("state", None, q=np.array([1.0, np.nan]), t=np.float64(0.5), n=np.int64(3))
    body = json.loads(text)
    assert body == {"v": 1, "type": "state", "q": [1.0, None], "t": 0.5, "n": 3}
