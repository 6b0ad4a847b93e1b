"""The replay's log of the chunks it stored since its last snapshot (a write-ahead log).

Each stored chunk's payload, as it arrived, is appended to ``runs/<run>/replay/chunks.log``;
the replay writes the appended records to disk (write, fsync) at least once a second and
empties the log whenever it writes a snapshot, which then holds them all. A replay killed
comes back with its snapshot plus the log.

The file: ``MAGIC``, the length of the base (u32, little-endian) and the base, then the
records, each the length (u32) and CRC-32 (u32) of its payload followed by the payload. The
base names the snapshot the log goes on from (its ``log_base``; "" for an empty replay), so
that a log left by a crash between a snapshot and the log's emptying is not read twice. A
record cut short or with a wrong CRC (the process died while writing it) ends the log there.
"""
from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path
from typing import NamedTuple

MAGIC = b"DINOLOG1"
_BASE = struct.Struct("<I")
_RECORD = struct.Struct("<II")  # a record's payload length and CRC-32


class LogRead(NamedTuple):
    """What a log file holds: its base, the payloads of its whole records, whether its tail
    was torn (a record cut short or corrupt, dropped with everything after it), and the
    length of its good part."""

    base: str | None  # None: no log there, or no readable header
    payloads: list[bytes]
    torn: bool
    good_bytes: int


def read(path: Path) -> LogRead:
    """The records of the log at ``path``."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return LogRead(None, [], False, 0)
    head = len(MAGIC) + _BASE.size
    if len(data) < head or not data.startswith(MAGIC):
        return LogRead(None, [], True, 0)
    (base_len,) = _BASE.unpack_from(data, len(MAGIC))
    pos = head + base_len
    if pos > len(data):
        return LogRead(None, [], True, 0)
    base = data[head:pos].decode("utf-8", "replace")
    payloads = []
    while pos + _RECORD.size <= len(data):
        length, crc = _RECORD.unpack_from(data, pos)
        end = pos + _RECORD.size + length
        payload = data[pos + _RECORD.size:end]
        if end > len(data) or zlib.crc32(payload) != crc:
            break
        payloads.append(payload)
        pos = end
    return LogRead(base, payloads, pos < len(data), pos)


class ChunkLog:
    """The log file of one replay process: records appended in memory (``append``, under
    the replay's lock), taken (``take``, under it too) and written to disk (``write``,
    outside it, so that inserts go on meanwhile)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._pending = bytearray()
        self._file = None
        self.size = 0  # bytes in the file, the written records included

    def start(self, base: str) -> None:
        """Empty the log: a new file, going on from the snapshot ``base`` names."""
        self.close()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        head = MAGIC + _BASE.pack(len(base.encode())) + base.encode()
        with open(tmp, "wb") as f:
            f.write(head)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)
        self._open(len(head))

    def resume(self, good_bytes: int) -> None:
        """Go on appending to the file as it was read, its torn tail cut off."""
        self.close()
        self._open(good_bytes)

    def _open(self, size: int) -> None:
        self._file = open(self.path, "r+b")
        self._file.truncate(size)
        self._file.seek(size)
        self._pending.clear()
        self.size = size

    def append(self, payload: bytes) -> None:
        self._pending += _RECORD.pack(len(payload), zlib.crc32(payload))
        self._pending += payload

    def take(self) -> bytes:
        """The records appended since the last call, for ``write``."""
        data = bytes(self._pending)
        self._pending.clear()
        return data

    def write(self, data: bytes) -> None:
        """Append ``data`` to the file and wait until the disk has it."""
        if data:
            self._file.write(data)
            self._file.flush()
            os.fsync(self._file.fileno())
            self.size += len(data)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
