"""The loop's state slot (hrqp.service.slot): a snapshot written in one process is read whole in
another, only once, and a write never waits for a reader."""

from __future__ import annotations

import multiprocessing

import numpy as np

from hrqp.service.slot import StateSlot


def _writer(name: str, count: int) -> None:
    slot = StateSlot(name)
    for i in range(count):
        slot.write({"i": i, "q": np.full(2000, float(i))})
    slot.memory.close()


def test_snapshots_cross_processes_whole_and_newest_only():
    slot = StateSlot()
    try:
        assert slot.read() is None
        process = multiprocessing.get_context("spawn").Process(
            target=_writer, args=(slot.name, 3000)
        )
        process.start()
        seen = []
        while process.is_alive() or not seen:
            got = slot.read()
            if got is not None:
                assert (got["q"] == got["i"]).all()  # never torn
                seen.append(got["i"])
        process.join(30)
        last = slot.read()
        if last is not None:
            seen.append(last["i"])
        assert seen == sorted(set(seen))  # each new one once, in order
        assert seen[-1] == 2999
        assert slot.read() is None
    finally:
        slot.close()


def test_a_snapshot_too_large_is_refused_not_written():
    slot = StateSlot(size=1024)
    try:
        assert not slot.write({"q": np.zeros(10_000)})
        assert slot.read() is None
        assert slot.write({"q": np.zeros(4)})
        assert slot.read()["q"].shape == (4,)
    finally:
        slot.close()


def test_the_sequence_counts_writes_and_seen_the_one_read():
    slot = StateSlot()
    try:
        assert slot.sequence() == 0
        assert slot.seen == 0
        slot.write({"ticks": 1})
        slot.write({"ticks": 2})
        assert slot.sequence() == 4  # two per write: odd while one is in progress
        assert slot.read() == {"ticks": 2}
        assert slot.seen == 4
        assert slot.read() is None  # nothing new
        assert slot.seen == 4
    finally:
        slot.close()
