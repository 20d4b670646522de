"""The service over WebSocket (hrqp.service.server, hrqp.service.client): every request type
round-trips, bad messages are answered and change nothing, a disconnect leaves the arm braking,
tokens and limits hold, many clients, and robot mode against a simulated robot."""

from __future__ import annotations

import asyncio
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

from hrqp.errors import ParameterError
from hrqp.service.client import Client, ServiceError
from hrqp.service.protocol import MAX_MESSAGE_BYTES
from hrqp.service.server import Service, ServiceConfig
from hrqp.service.servo import ServoConfig


class Running:
    """A service on a free loopback port, served from a thread."""

    def __init__(self, config: ServiceConfig) -> None:
        self.service = Service(config)
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        assert self._ready.wait(90), "the service did not start"
        self.port = self.service.port

    def _run(self) -> None:
        async def main() -> None:
            self.loop = asyncio.get_running_loop()
            ready = asyncio.Event()
            task = asyncio.create_task(self.service.serve(ready))
            await ready.wait()
            self._ready.set()
            await task

        asyncio.run(main())

    def stop(self) -> None:
        self.loop.call_soon_threadsafe(self.service.stop)
        self._thread.join(20)
        assert not self.service.process.is_alive()


@pytest.fixture(scope="module")
def service():
    running = Running(ServiceConfig(ServoConfig("wall10", rate_hz=200.0), port=0))
    yield running
    running.stop()


def _client(service, **kw) -> Client:
    return Client(port=service.port, **kw)


def test_every_request_round_trips(service):
    with _client(service) as c:
        assert c.hello()["config"]["scenario"] == "wall10"
        assert c.request("get_config")["config"]["rate_hz"] == 200.0
        c.subscribe(50)
        tip = np.array(c.state(fresh=True)["tip"])
        assert c.set_target(position=tip + [0.0, 0.1], hold=True)["type"] == "ok"
        spec = {"kind": "point", "position": [3.0, 2.0], "radius": 0.1}
        added = c.request("add_obstacle", obstacle=spec)["obstacle_id"]
        c.request("move_obstacle", obstacle_id=added, position=[3.0, 2.5])
        ids = [o["id"] for o in c.state(fresh=True)["obstacles"]]
        assert added in ids
        c.request("remove_obstacle", obstacle_id=added)
        c.request("set_gains", task_gain=8.0)
        c.request("pause")
        time.sleep(0.3)
        assert c.state(fresh=True)["status"]["code"] == "paused"
        c.request("resume")
        c.request("reset")
        assert c.request("unsubscribe")["type"] == "ok"


def test_get_state_reflects_every_request_acknowledged_before_it(service):
    """``get_state`` answers with a snapshot written after it arrived: never one that predates
    a target the loop already acknowledged (the slot and the replies are separate channels)."""
    with _client(service) as c:
        c.subscribe(200)  # frames in flight while the targets change
        tip = np.array(c.state(fresh=True)["tip"])
        for k in range(40):
            target = (tip + [0.0, 1e-4 * (k % 7)]).tolist()
            c.set_target(position=target, hold=True)
            assert c.state(fresh=True)["target"] == target
        c.request("reset")


def test_bad_messages_get_errors_and_change_nothing(service):
    with _client(service) as c:
        c.subscribe(50)
        tip = np.array(c.state(fresh=True)["tip"])
        c.set_target(position=tip, hold=True)
        before = c.state(fresh=True)["target"]
        assert before == tip.tolist()  # get_state's snapshot reflects the acknowledged target
        bad = [
            ("set_target", {"position": [1.0]}, "bad_shape"),
            ("set_target", {"position": [1.0, 1e400]}, "not_finite"),
            ("fly", {}, "unknown_type"),
            ("remove_obstacle", {"obstacle_id": 999}, "unknown_obstacle"),
            ("measured", {"q": [0.0] * 10}, "unsupported"),
        ]
        for kind, fields, code in bad:
            with pytest.raises(ServiceError) as caught:
                c.request(kind, **fields)
            assert caught.value.code == code
        for raw, code in (("{not json", "bad_json"), ("x" * (MAX_MESSAGE_BYTES + 10), "too_large")):
            c.connection.send(raw)
            with pytest.raises(ServiceError) as caught:
                c.request("get_config")
            assert caught.value.code == code
        assert c.state(fresh=True)["target"] == before


def test_a_client_that_disconnects_mid_stream_leaves_the_arm_braking(service):
    """The driver goes away mid-motion: the watchdog takes over and brakes the arm to rest
    within the braking time of the speed it had (|qdot| / 20 rad/s^2, in the loop's time)."""
    watcher = _client(service)
    watcher.subscribe(100)
    with _client(service) as driver:
        tip = np.array(watcher.state(fresh=True)["tip"])
        for _ in range(20):
            driver.set_target(position=tip + [0.0, 1.0])
            time.sleep(0.01)
    first, state = None, None
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        state = watcher.state(fresh=True)
        speed = max(abs(v) for v in state["qdot"])
        if state["status"]["code"] == "watchdog":
            first = first or (state["t"], speed)
            if speed == 0.0:
                break
    watcher.close()
    assert first is not None
    assert state["status"]["code"] == "watchdog"
    assert max(abs(v) for v in state["qdot"]) == 0.0
    # one tick for the last partial step, one frame period for the frame that shows the stop
    rate, frames = 200.0, 100.0  # the fixture's loop, the subscription
    assert state["t"] - first[0] <= first[1] / 20.0 + 1.0 / rate + 1.0 / frames + 1e-9


def test_many_clients_stream_at_once(service):
    clients = [_client(service) for _ in range(8)]
    try:
        for c in clients:
            c.subscribe(40)
        states = [c.state(fresh=True) for c in clients]
        assert all(s["type"] == "state" for s in states)
    finally:
        for c in clients:
            c.close()


def test_the_message_rate_is_limited():
    running = Running(ServiceConfig(ServoConfig("wall10", rate_hz=100.0), port=0, max_rate=20.0))
    try:
        with Client(port=running.port) as c:
            codes = set()
            for _ in range(80):
                try:
                    c.request("get_config")
                except ServiceError as exc:
                    codes.add(exc.code)
            assert "rate_limited" in codes
    finally:
        running.stop()


def test_a_non_loopback_bind_needs_a_token():
    with pytest.raises(ParameterError, match="token"):
        Service(ServiceConfig(ServoConfig("wall10"), host="0.0.0.0"))


def test_with_a_token_every_connection_must_present_it():
    running = Running(ServiceConfig(ServoConfig("wall10", rate_hz=100.0), port=0, token="s3cret"))
    try:
        with Client(port=running.port) as anonymous:
            with pytest.raises(ServiceError) as caught:
                anonymous.request("get_config")
            assert caught.value.code == "unauthorized"
            with pytest.raises(ServiceError):
                anonymous.hello("wrong")
            assert anonymous.hello("s3cret")["type"] == "welcome"
            assert anonymous.request("get_config")["type"] == "config"
        with Client(port=running.port, token="s3cret") as c:
            assert c.request("get_config")["type"] == "config"
        url = f"http://127.0.0.1:{running.port}/"
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(url, timeout=5)
        assert refused.value.code == 401
        with urllib.request.urlopen(url + "?token=s3cret", timeout=5) as page:
            assert page.status == 200
            assert b"<html" in page.read().lower()
    finally:
        running.stop()


def test_robot_mode_against_a_simulated_robot():
    running = Running(ServiceConfig(ServoConfig("wall10", rate_hz=100.0, mode="robot"), port=0))
    try:
        from hrqp.arm import Arm
        from hrqp.scenarios import build, load_scenario

        arm = Arm.planar(10, 0.5)  # the simulated robot: wall10's arm
        with Client(port=running.port) as robot:
            config = robot.hello()["config"]
            assert config["mode"] == "robot"
            assert isinstance(config["realtime"], bool)  # SCHED_FIFO taken or refused
            q = build(load_scenario("wall10")).q_init.copy()
            goal = arm.tip_position(q) + [-0.2, 0.2]
            start = np.linalg.norm(arm.tip_position(q) - goal)
            robot.set_target(position=goal, hold=True)
            for _ in range(200):  # the robot's own clock: report, get the command, move
                command = robot.measured(q)
                q = arm.integrate(q, 0.01 * np.array(command["qdot"]))
            assert np.linalg.norm(arm.tip_position(q) - goal) < 0.05 * start
    finally:
        running.stop()


def test_the_loop_cpu_must_be_one_this_process_may_use():
    with pytest.raises(ParameterError, match="CPU"):
        Service(ServiceConfig(ServoConfig("wall10", cpu=10_000)))


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"rate_hz": float("nan")}, "rate_hz"),
        ({"mode": "fly"}, "mode"),
        ({"command_timeout": -1.0}, "command_timeout"),
        ({"spare_points": -1}, "spare_points"),
    ],
)
def test_bad_loop_settings_are_refused_before_the_loop_starts(setting, message):
    with pytest.raises(ParameterError, match=message):
        Service(ServiceConfig(ServoConfig("wall10", **setting)))
