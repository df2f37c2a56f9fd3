"""MAVLink telemetry logs (``.tlog``): what a ground station saw on its link, as QGroundControl writes it.

A tlog is a plain sequence of records, one per MAVLink frame: the receive or send time as a big-endian
``uint64`` of microseconds since the Unix epoch, then the frame's bytes exactly as on the wire. That is
the layout QGroundControl writes and replays and pymavlink's ``mavlogfile`` reads (``mavutil.
mavlink_connection("x.tlog")``, ``mavlogdump.py``). The stamps are wall time: the ground link is the one
part of a session that lives in wall time, as a real ground station does.
"""

from __future__ import annotations

import struct
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

_STAMP = struct.Struct(">Q")


def tlog_record(unix_time_us: int, frame: bytes) -> bytes:
    """One tlog record: the stamp, then one whole MAVLink frame (never several: a reader takes the
    8 bytes after each frame for the next stamp)."""
    return _STAMP.pack(unix_time_us) + frame


class TlogWriter:
    """Appends records to a tlog file; buffered, flushed on close (and by the OS when the buffer fills)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._file: BinaryIO | None = open(self.path, "wb")  # noqa: SIM115 - closed by close()
        self.records = 0

    def write(self, unix_time_us: int, frame: bytes) -> None:
        if self._file is not None:
            self._file.write(tlog_record(unix_time_us, frame))
            self.records += 1

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
