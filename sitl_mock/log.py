"""The mock's own flight log (``--log DIR``).

Files (all flushed periodically so a killed process leaves data):

- ``state.csv``: true plant state at a fixed simulated rate: ``t`` (s), ENU position ``x,y,z``
  (m), ``psi`` (rad, CCW from east), body FLU velocity ``u,v,w`` (m/s), ``r`` (rad/s), applied
  plant input ``ux,uy,uz,upsi`` (FLU m/s, rad/s), ``mode``, ``armed``, ``landed_state``.
- ``setpoints.csv``: every accepted SET_POSITION_TARGET_LOCAL_NED: raw NED/FRD fields as sent
  plus the FLU command ``u_*`` after the u_max monitor and ``clamped`` (0/1).
- ``traffic.tlog``: every frame received (valid) and sent, in :mod:`mavcommon.tlog`'s format
  (the ground station's too), time-stamped with start wall-clock epoch + simulated time.
- ``summary.json``: counters (u_max violations, rejected messages by reason, failsafes,
  signing rejections, ...), rewritten periodically and at exit.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

from mavcommon.guarded_file import GuardedFile, WriteWatch, write_atomic
from mavcommon.tlog import TlogWriter

STATE_FIELDS = [
    "t", "x", "y", "z", "psi", "u", "v", "w", "r",
    "ux", "uy", "uz", "upsi", "mode", "armed", "landed_state",
]
SETPOINT_FIELDS = [
    "t", "link", "frame", "type_mask", "x", "y", "z", "vx", "vy", "vz", "yaw", "yaw_rate",
    "u_fwd", "u_left", "u_up", "u_yawrate", "clamped", "mode",
]


class FlightLog:
    """Writer for the files above in ``directory`` (created if missing). No write raises: on
    a full disk each file ends at its last whole row or record and takes no more
    (:mod:`mavcommon.guarded_file`); summary.json's ``log`` section then says which file
    stopped first, at which simulated time, and the vehicle flies on."""

    def __init__(self, directory: str | Path, epoch_start_s: float) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.epoch_start_s = epoch_start_s
        self._t_last: float | None = None
        self.watch = WriteWatch(clock=lambda: self._t_last)
        self._state_f = GuardedFile(self.dir / "state.csv", watch=self.watch)
        self._sp_f = GuardedFile(self.dir / "setpoints.csv", watch=self.watch)
        self._tlog = TlogWriter(self.dir / "traffic.tlog", append=False)  # a fresh log per run
        self._tlog.watch(self.watch)
        self._state_rows: list[list[Any]] = [STATE_FIELDS]
        self._sp_rows: list[list[Any]] = [SETPOINT_FIELDS]
        self._buf = io.StringIO()
        self._csv = csv.writer(self._buf)
        self.closed = False

    def state(self, row: list[Any]) -> None:
        """One state.csv row (see STATE_FIELDS)."""
        self._state_rows.append(row)

    def setpoint(self, row: list[Any]) -> None:
        """One setpoints.csv row (see SETPOINT_FIELDS)."""
        self._sp_rows.append(row)

    def frame(self, t_sim: float, raw: bytes) -> None:
        """Append one raw frame to the tlog at simulated time ``t_sim`` (s)."""
        self._t_last = t_sim
        self._tlog.write_frame(raw, self.epoch_start_s + t_sim)

    def flush(self) -> None:
        """Write the rows given since the last flush (each file's in one write)."""
        if self.closed:
            return
        for f, rows in ((self._state_f, self._state_rows), (self._sp_f, self._sp_rows)):
            if rows:
                self._buf.seek(0)
                self._buf.truncate()
                self._csv.writerows(rows)
                rows.clear()
                f.write(self._buf.getvalue().encode("utf-8"))

    def write_summary(self, summary: dict[str, Any]) -> None:
        """Atomically (tmp + rename) write summary.json, with its ``log`` section (complete,
        the first failed write); a summary that cannot be written is skipped."""
        summary = dict(summary, log=self.watch.as_dict())
        text = json.dumps(summary, indent=2, sort_keys=True, default=float)
        write_atomic(self.dir / "summary.json", text.encode("utf-8"))

    def close(self) -> None:
        if self.closed:
            return
        self.flush()
        for f in (self._state_f, self._sp_f):
            f.close()
        self._tlog.close()
        self.closed = True
