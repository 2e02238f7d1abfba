"""The .tlog writer: every MAVLink packet in and out, as MAVProxy and mavlogdump.py read it.

Format: per packet an 8-byte big-endian UNIX time in microseconds, then the raw packet.
Wall time appears only here (a log for people, not an interval for control).
"""
from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO, Callable


class TlogWriter:
    """Append raw MAVLink packets with an 8-byte big-endian UNIX-microsecond stamp.

    Args:
        path: the .tlog file (appended to; its folder is created).
        wall_time_s: UNIX time [s] for the stamps.

    Write errors are counted in `errors`, never raised: a full disk must not stop the links.
    """

    def __init__(self, path: Path, wall_time_s: Callable[[], float]) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._f: BinaryIO | None = open(path, "ab")
        self._wall = wall_time_s
        self.errors = 0

    def write(self, buf: bytes) -> None:
        """Append one packet (bytes as on the wire)."""
        if self._f is None:
            return
        try:
            # low two bits clear, like the stamps of MAVProxy's own .tlog
            self._f.write(struct.pack(">Q", int(self._wall() * 1e6) & ~3) + buf)
        except (OSError, ValueError):
            self.errors += 1

    def flush(self) -> None:
        if self._f is not None:
            try:
                self._f.flush()
            except OSError:
                self.errors += 1

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._f is not None:
            self._f.close()
            self._f = None
