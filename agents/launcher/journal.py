"""The run folder's journal (`journal.swr`): everything the launcher knows, appended as the run goes, so that a
launcher that died can be followed by another (`swarm run --resume RUN_DIR`) that knows as much.

The launcher's state is a function of what it was told, in order (every sample, report, planner state, restart
and resume answer): the journal is that sequence, and a resumed launcher replays it through the same methods
(event sourcing). Records are framed (length, CRC-32, kind, payload); a record cut short by the death of its
writer (a torn tail) fails its length or CRC check and is ignored, and the file is cut back to the last whole
record before the new launcher appends. Pure: files only, no zenoh.
"""

from __future__ import annotations

import json
import os
import struct
import threading
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

JOURNAL_NAME = "journal.swr"
FORMAT = "swarm-run-journal"
FORMAT_VERSION = 1
_FRAME = struct.Struct("<IIB")  # payload length, CRC-32 of kind byte + payload, kind


class Kind(Enum):
    """What a record holds (its payload): a header (JSON), a message as received (msgpack bytes), or a small JSON
    value the launcher decided."""

    HEADER = 1  # JSON: the format, its version, the run's configuration and the scenario
    SAMPLE = 2  # a robot's sample message
    OWN_SAMPLE = 3  # the launcher's own stand-in sample for a robot out of the team
    REPORT = 4  # a robot's report message
    PLANNER = 5  # a planner state message the launcher took
    RESUMED = 6  # JSON [robot id, rejoining]: a robot restarted from its checkpoints (its incarnation goes up)
    EXCUSED = 7  # JSON robot id: no report expected from it
    RESTART = 8  # JSON [index, restart message as a map]: metrics' restarts[index], as it stands
    START = 9  # JSON [mode, wall s]: the start signal
    EVENT = 10  # JSON [topic, payload hex]: a partition, a plant's event, a move, a hold
    OUTAGE = 11  # JSON: a launcher outage (from, to, ...), once a resumed launcher knows it
    FINISHED = 12  # JSON: the run went to its end and its folder is written
    STAND_IN = 13  # JSON [robot id, from step, state, incarnation]: the launcher stands in for a robot out of the team
    LEAVING = 14  # JSON [robot id, out from step]: a lost robot runs once more until it is out (lockstep)


class JournalError(ValueError):
    """A folder that cannot be resumed: the message names it and why, on one line."""


@dataclass
class Replay:
    """A journal read back: its header and its whole records in order; `good_bytes` where the last whole record
    ends (a torn tail after it is ignored, and cut off before appending)."""

    header: dict
    records: list[tuple[Kind, bytes]] = field(default_factory=list)
    good_bytes: int = 0
    torn: bool = False

    def of(self, kind: Kind) -> list[bytes]:
        return [p for k, p in self.records if k is kind]

    @property
    def finished(self) -> bool:
        return any(k is Kind.FINISHED for k, _ in self.records)


def frame(kind: Kind, payload: bytes) -> bytes:
    crc = zlib.crc32(payload, zlib.crc32(bytes([kind.value])))
    return _FRAME.pack(len(payload), crc, kind.value) + payload


def read(path: Path) -> Replay:
    """The journal at `path`; JournalError if it is not one this version reads."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise JournalError(f"{path.parent}: not a run folder of swarm run (no {path.name})") from None
    records, pos = [], 0
    torn = False
    while pos < len(data):
        if pos + _FRAME.size > len(data):
            torn = True
            break
        length, crc, kind_value = _FRAME.unpack_from(data, pos)
        payload = data[pos + _FRAME.size: pos + _FRAME.size + length]
        if len(payload) < length or zlib.crc32(payload, zlib.crc32(bytes([kind_value]))) != crc:
            torn = True
            break
        try:
            kind = Kind(kind_value)
        except ValueError:
            torn = True
            break
        records.append((kind, payload))
        pos += _FRAME.size + length
    if not records or records[0][0] is not Kind.HEADER:
        raise JournalError(f"{path.parent}: {path.name} has no header record (not a run folder of swarm run)")
    header = json.loads(records[0][1])
    if header.get("format") != FORMAT:
        raise JournalError(f"{path.parent}: {path.name} is not a swarm run journal")
    if header.get("version") != FORMAT_VERSION:
        raise JournalError(f"{path.parent}: written by an incompatible version of swarm (journal format "
                           f"{header.get('version')!r}; this swarm reads format {FORMAT_VERSION})")
    return Replay(header, records[1:], pos, torn)


class Journal:
    """Appends records (from any thread; in the order they are appended); `flush()` hands them to the kernel, so
    that they survive the death of this process (not of the machine: `sync()` for that)."""

    def __init__(self, path: Path, header: dict | None = None, *, truncate_at: int | None = None):
        self.path = path
        if truncate_at is not None:
            with open(path, "r+b") as f:
                f.truncate(truncate_at)
        self._f = open(path, "ab" if header is None else "wb", buffering=1 << 16)
        self._lock = threading.Lock()
        self.dirty = False
        self.size = os.path.getsize(path)  # the file's length once every record appended is written
        # tap(offset, frame): each record as it is appended, under the lock, in order (the standbys' mirror)
        self.tap: Callable[[int, bytes], None] | None = None
        if header is not None:
            self.append_json(Kind.HEADER, {"format": FORMAT, "version": FORMAT_VERSION, **header})
            self.flush()

    def append(self, kind: Kind, payload: bytes) -> None:
        with self._lock:
            if not self._f.closed:
                record = frame(kind, payload)
                self._f.write(record)
                self.dirty = True
                if self.tap is not None:
                    self.tap(self.size, record)
                self.size += len(record)

    def untap(self) -> None:
        """No tap any more: once this returns none is running either (it runs under the lock), so what it used may
        go (a zenoh publisher undeclared while another thread puts on it raises 'Already borrowed')."""
        with self._lock:
            self.tap = None

    def read_from(self, offset: int, limit: int) -> tuple[bytes, int]:
        """The file's bytes from `offset` (at most `limit`), everything appended so far written first, and its size."""
        self.flush()
        with open(self.path, "rb") as f:
            f.seek(offset)
            return f.read(limit), self.size

    def append_json(self, kind: Kind, value) -> None:
        self.append(kind, json.dumps(value).encode())

    def flush(self) -> None:
        with self._lock:
            if self.dirty and not self._f.closed:
                self._f.flush()
                self.dirty = False

    def sync(self) -> None:
        self.flush()
        with self._lock:
            if not self._f.closed:
                os.fsync(self._f.fileno())

    def close(self) -> None:
        with self._lock:
            if not self._f.closed:
                self._f.flush()
                self._f.close()
