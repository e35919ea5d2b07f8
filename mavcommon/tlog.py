"""The .tlog record format: an 8-byte big-endian microsecond timestamp, then one raw MAVLink
frame (mavutil's ``setup_logfile`` format; mavlogdump.py and ``mavutil.mavlink_connection(path)``
read it). Used by the ground station's flight record and the mock's traffic log.
"""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path
from typing import BinaryIO


class TlogWriter:
    """Thread-safe .tlog writer: each record is an 8-byte big-endian usec timestamp + one raw
    MAVLink frame (the format of mavutil's ``setup_logfile``; readable by mavlogdump.py and
    ``mavutil.mavlink_connection(path)``), one unbuffered write per record so a killed process
    leaves every complete record on disk."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file: BinaryIO = open(self.path, "ab", buffering=0)  # noqa: SIM115
        self._lock = threading.Lock()

    def write(self, data: bytes) -> None:
        """Write one already-framed record (used by mavutil for incoming frames)."""
        with self._lock:
            if not self._file.closed:
                self._file.write(bytes(data))

    def write_frame(self, frame: bytes, wall_time: float | None = None) -> None:
        """Write a timestamp (wall clock, us) and a raw frame."""
        usec = int((time.time() if wall_time is None else wall_time) * 1.0e6) & ~3
        self.write(struct.pack(">Q", usec) + bytes(frame))

    def close(self) -> None:
        with self._lock:
            self._file.close()
