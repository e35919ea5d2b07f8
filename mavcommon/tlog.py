"""The .tlog record format: an 8-byte big-endian microsecond timestamp, then one raw MAVLink
frame (mavutil's ``setup_logfile`` format; mavlogdump.py and ``mavutil.mavlink_connection(path)``
read it). Used by the ground station's flight record and the mock's traffic log.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

from mavcommon.guarded_file import GuardedFile, WriteWatch


class TlogWriter:
    """Thread-safe .tlog writer: each record is an 8-byte big-endian usec timestamp + one raw
    MAVLink frame (the format of mavutil's ``setup_logfile``; readable by mavlogdump.py and
    ``mavutil.mavlink_connection(path)``), one unbuffered write per record so a killed process
    leaves every complete record on disk. Never raises on a full disk or a failed write
    (:class:`mavcommon.guarded_file.GuardedFile`: the log then ends at its last whole record
    and takes no more; ``failed`` says so). ``append``: after what the file holds (else it is
    emptied)."""

    def __init__(self, path: str | Path, *, append: bool = True) -> None:
        self.path = Path(path)
        self._file = GuardedFile(self.path, append=append)

    @property
    def failed(self) -> bool:
        """A write failed: the log ends at the last whole record before it."""
        return self._file.failed

    def watch(self, watch: WriteWatch) -> None:
        """Report this log's write failures to ``watch`` (the run directory's)."""
        self._file.watch(watch)

    def write(self, data: bytes) -> None:
        """Write one already-framed record (used by mavutil for incoming frames); dropped once
        the file is closed or has failed."""
        if not self._file.closed:
            self._file.write(bytes(data))

    def write_frame(self, frame: bytes, wall_time: float | None = None) -> None:
        """Write a timestamp (wall clock, us) and a raw frame."""
        usec = int((time.time() if wall_time is None else wall_time) * 1.0e6) & ~3
        self.write(struct.pack(">Q", usec) + bytes(frame))

    def close(self) -> None:
        self._file.close()
