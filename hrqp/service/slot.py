"""The loop's newest state, shared with the server without a pipe: a seqlock over shared memory.

The loop writes (:meth:`StateSlot.write`) and never waits: a server that reads slowly, or not
at all, cannot hold up a tick, and the two processes never block on each other's pipe. The
server reads (:meth:`StateSlot.read`) the newest snapshot whole, or nothing if it has not
changed since its last read. Layout: ``seq`` (uint64; odd while a write is in progress),
``length`` and ``crc`` (uint64: the payload's CRC-32, so that a copy torn by a concurrent write
is caught whatever order the two processes' stores become visible in), then the pickled
snapshot.
"""

from __future__ import annotations

import pickle
import struct
import zlib
from multiprocessing import shared_memory
from typing import Any

__all__ = ["StateSlot"]

_HEADER = struct.Struct("<QQQ")
SLOT_BYTES = 8 << 20
"""Room for one snapshot (a 1000-link arm's is about 60 kB pickled)."""


class StateSlot:
    """One snapshot slot in shared memory (create in the server, attach in the loop)."""

    def __init__(self, name: str | None = None, size: int = SLOT_BYTES) -> None:
        self._owner = name is None
        self.memory = shared_memory.SharedMemory(name=name, create=self._owner, size=size)
        if self._owner:
            _HEADER.pack_into(self.memory.buf, 0, 0, 0, 0)
        self._seen = 0

    @property
    def name(self) -> str:
        """The shared memory's name (to attach from the other process)."""
        return self.memory.name

    def sequence(self) -> int:
        """The number of the newest write begun (odd while it is in progress), never waiting."""
        return _HEADER.unpack_from(self.memory.buf, 0)[0]

    @property
    def seen(self) -> int:
        """The number of the snapshot :meth:`read` returned last (0: none yet)."""
        return self._seen

    def write(self, snapshot: dict[str, Any]) -> bool:
        """Publish ``snapshot``; ``False`` (and nothing written) if it does not fit."""
        data = pickle.dumps(snapshot, protocol=pickle.HIGHEST_PROTOCOL)
        buf = self.memory.buf
        if _HEADER.size + len(data) > len(buf):
            return False
        seq = _HEADER.unpack_from(buf, 0)[0]
        crc = zlib.crc32(data)
        _HEADER.pack_into(buf, 0, seq + 1, len(data), crc)  # odd: writing
        buf[_HEADER.size : _HEADER.size + len(data)] = data
        _HEADER.pack_into(buf, 0, seq + 2, len(data), crc)
        return True

    def read(self) -> dict[str, Any] | None:
        """The newest snapshot, or ``None`` if none is new since the last read."""
        buf = self.memory.buf
        for _ in range(100):
            seq, length, crc = _HEADER.unpack_from(buf, 0)
            if seq == self._seen or seq == 0:
                return None
            if seq % 2:
                continue
            data = bytes(buf[_HEADER.size : _HEADER.size + length])
            if _HEADER.unpack_from(buf, 0)[0] != seq or zlib.crc32(data) != crc:
                continue  # overwritten while copied
            try:
                snapshot = pickle.loads(data)
            except (EOFError, pickle.UnpicklingError, ValueError):
                continue  # torn all the same (the stores seen out of order): the next read
            self._seen = seq
            return snapshot
        return None

    def close(self) -> None:
        """Detach (and, in the creating process, free) the memory."""
        self.memory.close()
        if self._owner:
            self.memory.unlink()
