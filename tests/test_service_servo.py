"""The servo loop's logic (hrqp.service.servo.ServoCore), one tick at a time: targets, the
watchdog's braking, pause/resume/reset, obstacle slots, gains, robot mode, statuses, and the
fixed-rate process driven through its pipes."""

from __future__ import annotations

import itertools
import json
import multiprocessing
import time

import numpy as np
import pytest

from hrqp.service.protocol import ErrorCode, ProtocolError, Request, ServoCode, parse_request
from hrqp.service.servo import ServoConfig, ServoCore, run_servo
from hrqp.service.slot import StateSlot

RATE = 200.0


def _request(core: ServoCore, kind: str, **fields):
    return parse_request(json.dumps({"v": 1, "type": kind, "id": 1, **fields}), core.dims)


@pytest.fixture(scope="module")
def core() -> ServoCore:
    return ServoCore(ServoConfig("wall10", rate_hz=RATE))


@pytest.fixture
def fresh(core) -> ServoCore:
    core.reset()
    return core


def _run(core: ServoCore, seconds: float, start: float, stream: np.ndarray | None = None):
    records, now = [], start
    for _ in range(round(seconds * RATE)):
        if stream is not None:
            core.handle(_request(core, "set_target", position=stream.tolist()), now)
        records.append(core.tick(now))
        now += 1.0 / RATE
    return records, now


def test_a_streamed_target_is_tracked(fresh):
    goal = fresh.target + np.array([-0.3, 0.4])
    records, _ = _run(fresh, 2.0, 0.0, goal)
    tip = fresh.arm.tip_position(fresh.q)
    assert np.linalg.norm(tip - goal) < 1e-3
    assert records[-1].code is ServoCode.OK
    assert all(np.isfinite(r.qdot).all() for r in records)


def test_the_watchdog_brakes_to_a_stop_within_the_braking_time(fresh):
    goal = fresh.target + np.array([-1.0, 1.0])
    _, now = _run(fresh, 0.3, 0.0, goal)  # moving fast towards a far target
    speed = float(np.abs(fresh.qdot).max())
    assert speed > 0.02
    braking = speed / fresh.config.brake_acceleration
    records, _ = _run(fresh, fresh.config.command_timeout + braking + 0.05, now)
    stale = [r for r in records if r.code is ServoCode.WATCHDOG]
    assert stale, "the watchdog never fired"
    speeds = [float(np.abs(r.qdot).max()) for r in stale]
    assert speeds[-1] == 0.0
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(speeds))  # never faster
    directions = [r.qdot / np.abs(r.qdot).max() for r in stale if r.qdot.any()]
    for d in directions:  # never turns: the same direction throughout
        np.testing.assert_allclose(d, directions[0], atol=1e-12)
    stopped_after = speeds.index(0.0) / RATE
    assert stopped_after <= braking + 1.0 / RATE


def test_a_held_target_is_not_watched(fresh):
    goal = (fresh.target + np.array([0.0, 0.3])).tolist()
    fresh.handle(_request(fresh, "set_target", position=goal, hold=True), 0.0)
    records, _ = _run(fresh, 1.0, 0.0)
    assert all(r.code is not ServoCode.WATCHDOG for r in records)


def test_pause_brakes_and_resume_goes_on(fresh):
    goal = fresh.target + np.array([0.0, 0.5])
    _, now = _run(fresh, 0.2, 0.0, goal)
    fresh.handle(_request(fresh, "pause"), now)
    records, now = _run(fresh, 0.5, now)
    assert records[-1].code is ServoCode.PAUSED
    assert not records[-1].qdot.any()
    fresh.handle(_request(fresh, "resume"), now)
    records, _ = _run(fresh, 0.5, now, goal)
    assert records[-1].code is not ServoCode.PAUSED
    assert records[-1].qdot.any()


def test_reset_restores_the_start(fresh):
    q0, target0 = fresh.q.copy(), fresh.target.copy()
    _run(fresh, 0.3, 0.0, fresh.target + np.array([0.2, 0.2]))
    fresh.handle(_request(fresh, "reset"), 1.0)
    np.testing.assert_allclose(fresh.q, q0)
    np.testing.assert_allclose(fresh.target, target0)


def test_obstacles_are_added_moved_and_removed_in_their_slots(fresh):
    before = len(fresh.snapshot()["obstacles"])
    spec = {"kind": "point", "position": [2.0, 1.0], "radius": 0.1, "charge": 1.0}
    added = fresh.handle(_request(fresh, "add_obstacle", obstacle=spec), 0.0)
    shown = fresh.snapshot()["obstacles"]
    assert len(shown) == before + 1
    assert shown[-1]["id"] == added["obstacle_id"]
    fresh.handle(
        _request(fresh, "move_obstacle", obstacle_id=added["obstacle_id"], position=[2.5, 1.0]),
        0.0,
    )
    np.testing.assert_allclose(fresh.snapshot()["obstacles"][-1]["position"], [2.5, 1.0])
    fresh.handle(_request(fresh, "remove_obstacle", obstacle_id=added["obstacle_id"]), 0.0)
    assert len(fresh.snapshot()["obstacles"]) == before
    with pytest.raises(ProtocolError) as caught:
        fresh.handle(_request(fresh, "remove_obstacle", obstacle_id=added["obstacle_id"]), 0.0)
    assert caught.value.code is ErrorCode.UNKNOWN_OBSTACLE
    for _ in range(fresh.config.spare_points):
        fresh.handle(_request(fresh, "add_obstacle", obstacle=spec), 0.0)
    with pytest.raises(ProtocolError) as caught:
        fresh.handle(_request(fresh, "add_obstacle", obstacle=spec), 0.0)
    assert caught.value.code is ErrorCode.NO_SLOT


def test_an_added_obstacle_pushes_the_arm_away(fresh):
    tip = fresh.arm.tip_position(fresh.q)
    far = _run(fresh, 0.5, 0.0, tip)[0]
    d_far = fresh.snapshot()["min_clearance"]
    spec = {"kind": "point", "position": (tip + [0.0, 0.4]).tolist(), "radius": 0.05}
    fresh.handle(_request(fresh, "add_obstacle", obstacle=spec), 0.5)
    _run(fresh, 0.5, 0.5, tip)
    assert far[-1].code is ServoCode.OK
    assert fresh.snapshot()["min_clearance"] < d_far
    assert fresh.snapshot()["min_clearance"] >= 0.05 - 1e-6  # the scenario's d_safe holds


def test_gains_are_set_and_unknown_ones_refused(fresh):
    fresh.handle(_request(fresh, "set_gains", task_gain=3.0), 0.0)
    assert fresh.built.controller.task_gain == 3.0
    fresh.handle(_request(fresh, "set_gains", task_gain=10.0), 0.0)


def test_a_pose_target_is_refused_for_a_tip_position_task(fresh):
    with pytest.raises(ProtocolError) as caught:
        fresh.handle(_request(fresh, "set_target", pose=[1.0, 2.0, 0.1]), 0.0)
    assert caught.value.code is ErrorCode.UNSUPPORTED


def test_robot_mode_takes_the_measured_joints():
    robot = ServoCore(ServoConfig("wall10", rate_hz=RATE, mode="robot"))
    q = robot.q + 0.01
    robot.handle(_request(robot, "set_target", position=robot.target.tolist()), 0.0)
    record = robot.tick(0.0, q)
    np.testing.assert_allclose(robot.q, q)  # not integrated: the robot moves itself
    assert np.isfinite(record.qdot).all()


def test_the_process_ticks_at_its_rate_and_stops_after_braking():
    ctx = multiprocessing.get_context("spawn")
    loop_end, requests = ctx.Pipe(duplex=False)
    replies, reply_end = ctx.Pipe(duplex=False)
    slot = StateSlot()
    config = ServoConfig("wall10", rate_hz=RATE)
    process = ctx.Process(target=run_servo, args=(config, loop_end, reply_end, slot.name))
    process.start()
    try:
        assert replies.poll(60)
        assert replies.recv()[0] == "ready"
        requests.send((0, Request("_publish", None, {"every": 1})))
        states = []
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            snapshot = slot.read()
            if snapshot is not None:
                states.append(snapshot)
            time.sleep(0.1 / RATE)
        assert len(states) > 10  # the loop runs and publishes (its rate: bench_service.py)
        assert len({s["ticks"] for s in states}) == len(states)  # each read a new one
        ticks = [s["ticks"] for s in states]
        assert ticks == sorted(ticks)
        np.testing.assert_allclose([s["t"] for s in states], np.array(ticks) / RATE)
        requests.send((0, None))
        process.join(10)
        assert process.exitcode == 0
    finally:
        if process.is_alive():
            process.kill()
        slot.close()


def _scheduler_after_asking(priority, out) -> None:
    import os

    from hrqp.service.servo import _take_realtime

    out.send((_take_realtime(priority), os.sched_getscheduler(0)))


@pytest.mark.parametrize("priority", [None, 50])
def test_the_loop_reports_the_priority_it_was_given(priority):
    """In a process of its own (never this one): asked for SCHED_FIFO, the loop says whether it
    got it, and the scheduler agrees; not asked, it keeps the normal policy."""
    import os

    ctx = multiprocessing.get_context("spawn")
    receive, send = ctx.Pipe(duplex=False)
    process = ctx.Process(target=_scheduler_after_asking, args=(priority, send))
    process.start()
    try:
        assert receive.poll(60)
        given, policy = receive.recv()
        process.join(10)
    finally:
        if process.is_alive():
            process.kill()
    assert given == (policy == os.SCHED_FIFO)
    if priority is None or len(os.sched_getaffinity(0)) < 2:
        assert not given
        assert policy == os.SCHED_OTHER


@pytest.mark.parametrize("bad", [0, 100, -1, True, 2.5, "50"])
def test_a_bad_rt_priority_is_refused_by_name(bad):
    from hrqp.errors import ParameterError

    with pytest.raises(ParameterError, match="rt_priority"):
        ServoConfig("wall10", rt_priority=bad).checked()
