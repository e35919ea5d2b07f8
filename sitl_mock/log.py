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
import json
import os
from pathlib import Path
from typing import Any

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
    """Writer for the files above in ``directory`` (created if missing)."""

    def __init__(self, directory: str | Path, epoch_start_s: float) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.epoch_start_s = epoch_start_s
        self._state_f = open(self.dir / "state.csv", "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._sp_f = open(self.dir / "setpoints.csv", "w", newline="", encoding="utf-8")  # noqa: SIM115
        (self.dir / "traffic.tlog").write_bytes(b"")  # a fresh log per run
        self._tlog = TlogWriter(self.dir / "traffic.tlog")
        self._state = csv.writer(self._state_f)
        self._sp = csv.writer(self._sp_f)
        self._state.writerow(STATE_FIELDS)
        self._sp.writerow(SETPOINT_FIELDS)
        self.closed = False

    def state(self, row: list[Any]) -> None:
        """One state.csv row (see STATE_FIELDS)."""
        self._state.writerow(row)

    def setpoint(self, row: list[Any]) -> None:
        """One setpoints.csv row (see SETPOINT_FIELDS)."""
        self._sp.writerow(row)

    def frame(self, t_sim: float, raw: bytes) -> None:
        """Append one raw frame to the tlog at simulated time ``t_sim`` (s)."""
        self._tlog.write_frame(raw, self.epoch_start_s + t_sim)

    def flush(self) -> None:
        if self.closed:
            return
        for f in (self._state_f, self._sp_f):
            f.flush()

    def write_summary(self, summary: dict[str, Any]) -> None:
        """Atomically (tmp + rename) write summary.json."""
        tmp = self.dir / "summary.json.tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(summary, f, indent=2, sort_keys=True, default=float)
        os.replace(tmp, self.dir / "summary.json")

    def close(self) -> None:
        if self.closed:
            return
        self.flush()
        for f in (self._state_f, self._sp_f):
            f.close()
        self._tlog.close()
        self.closed = True
