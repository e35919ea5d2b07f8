"""Checks of flights computed from their records, not from the station's own account:

- :func:`check_record`: is a run directory complete? Every file the station writes is there
  and parses to its end: ``summary.json`` (with a ``result``, and ``record.complete``),
  ``events.jsonl`` (every line one JSON event, the last the ``result``), ``control.csv`` (as
  many rows as the summary's ``steps``), ``flight.csv`` (when the summary's whole flight was
  measured: a flight that never armed has none), ``telemetry.tlog`` (every frame
  parses, frames from the vehicle and from the station, the last vehicle HEARTBEAT disarmed
  when the summary says the flight ended landed and disarmed).
- :func:`audit_vehicle_log`: from the bundled mock's own log (its ``setpoints.csv``: every
  setpoint the vehicle accepted, as sent; its ``state.csv``: the true plant at 50 Hz), the
  setpoints above the vehicle's ``u_max`` and the samples inside an obstacle (physical radius)
  while armed, per arming (one flight each: a mock that flew several flights has one armed
  interval per flight, in order).

Frames: the mock's state is local ENU metres from its home, the mission's frame; setpoints are
body-frame velocities (m/s) and yaw rate (rad/s), compared by magnitude with ``u_max``.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.link.wire import mavutil

#: slack (m/s, rad/s) on u_max: the mock's log writes 5 decimals
U_MAX_SLACK = 2e-5
#: the raw NED/FRD setpoint columns of the mock's setpoints.csv, in u_max's order (fwd, right,
#: down, yaw rate: the magnitudes of FLU's u_x, u_y, u_z, u_psi)
SETPOINT_COLUMNS = ("vx", "vy", "vz", "yaw_rate")


@dataclass(frozen=True)
class RecordCheck:
    """A run directory's completeness: ``problems`` empty when complete (one line each,
    naming the file); ``steps`` control.csv rows, ``tlog_frames`` frames in the tlog."""

    run_dir: Path
    problems: tuple[str, ...]
    steps: int = 0
    tlog_frames: int = 0

    @property
    def complete(self) -> bool:
        return not self.problems


def check_record(run_dir: str | Path) -> RecordCheck:
    """Check the run directory of one flight (see the module docstring)."""
    d = Path(run_dir)
    problems: list[str] = []
    summary: dict[str, Any] = {}
    try:
        summary = json.loads((d / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        problems.append(f"summary.json: {type(exc).__name__}: {exc}")
    if summary and "result" not in summary:
        problems.append("summary.json: no result")
    if summary and not (summary.get("record") or {}).get("complete", False):
        problems.append(f"summary.json: record not complete: {summary.get('record')}")
    problems += _check_events(d / "events.jsonl")
    steps = _csv_rows(d / "control.csv", problems)
    if summary and steps is not None and steps != summary.get("steps"):
        problems.append(f"control.csv: {steps} rows, summary.json steps {summary.get('steps')}")
    if (summary.get("whole_flight") or {}).get("measured") or (d / "flight.csv").exists():
        _csv_rows(d / "flight.csv", problems)
    frames = _check_tlog(d / "telemetry.tlog", bool(summary.get("ended_landed_disarmed")),
                         problems)
    return RecordCheck(d, tuple(problems), steps or 0, frames)


def _check_events(path: Path) -> list[str]:
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        return [f"events.jsonl: {exc}"]
    last = None
    for i, line in enumerate(lines):
        try:
            last = json.loads(line)
        except ValueError:
            return [f"events.jsonl line {i + 1}: not JSON"]
    if not isinstance(last, dict) or last.get("kind") != "result":
        return ["events.jsonl: the last event is not the result"]
    return []


def _csv_rows(path: Path, problems: list[str]) -> int | None:
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader)
            n = 0
            for n, row in enumerate(reader, start=1):  # noqa: B007 - counted
                if len(row) != len(header):
                    problems.append(f"{path.name} row {n}: {len(row)} fields, header "
                                    f"{len(header)}")
                    return None
            return n
    except (OSError, StopIteration, csv.Error) as exc:
        problems.append(f"{path.name}: {type(exc).__name__}: {exc}")
        return None


def _check_tlog(path: Path, ended_disarmed: bool, problems: list[str]) -> int:
    if not path.exists():
        problems.append("telemetry.tlog: missing")
        return 0
    log = mavutil.mavlink_connection(str(path), dialect="common")
    frames = bad = 0
    sources: set[int] = set()
    armed: bool | None = None
    try:  # closed: an open one keeps its parser's buffers (a soak checks hundreds)
        while True:
            m = log.recv_msg()
            if m is None:
                break
            if m.get_type() == "BAD_DATA":
                bad += 1
                continue
            frames += 1
            src = m.get_srcSystem()
            sources.add(src)
            if m.get_type() == "HEARTBEAT" and src != 255 and m.type != 6:  # 6: MAV_TYPE_GCS
                armed = bool(m.base_mode & 128)
    finally:
        log.close()
    if bad:
        problems.append(f"telemetry.tlog: {bad} frames do not parse")
    if 255 not in sources or not sources - {255}:
        problems.append(f"telemetry.tlog: frames from systems {sorted(sources)} only")
    if ended_disarmed and armed is not False:
        problems.append("telemetry.tlog: the last vehicle HEARTBEAT is not disarmed")
    return frames


@dataclass(frozen=True)
class ArmedFlight:
    """One armed interval of the vehicle (vehicle time s) and what it did in it: the least
    true clearance per obstacle (m; negative: inside) and the samples inside any."""

    t_arm_s: float
    t_disarm_s: float
    min_clearance_m: tuple[float, ...]
    samples_inside: int


@dataclass(frozen=True)
class VehicleAudit:
    """The vehicle's log audited: ``setpoints`` accepted in all, ``u_max_excess`` of them
    above u_max on some axis (+ :data:`U_MAX_SLACK`), ``worst_excess`` per axis (m/s, rad/s),
    ``flights`` (one :class:`ArmedFlight` per arming), ``problems`` (the log does not match
    the flights given: one line each)."""

    setpoints: int
    u_max_excess: int
    worst_excess: tuple[float, float, float, float]
    flights: tuple[ArmedFlight, ...]
    problems: tuple[str, ...] = field(default=())

    @property
    def obstacle_entries(self) -> int:
        """Armed samples inside an obstacle, over every flight."""
        return sum(f.samples_inside for f in self.flights)


def audit_vehicle_log(mock_dir: str | Path, u_max: Sequence[float],
                      obstacles_per_flight: Sequence[Sequence[Any]]) -> VehicleAudit:
    """Audit the bundled mock's log in ``mock_dir`` (see the module docstring): ``u_max`` the
    vehicle's (4 values), ``obstacles_per_flight`` the obstacles of each flight in order
    (``controller.obstacles`` objects with ``clearance(points)``)."""
    d = Path(mock_dir)
    lim = [float(a) for a in u_max]
    n_sp, excess, worst = 0, 0, [0.0, 0.0, 0.0, 0.0]
    with open(d / "setpoints.csv", newline="", encoding="utf-8") as fh:
        for rec in csv.DictReader(fh):
            n_sp += 1
            over = [abs(float(rec[c])) - lim[i] for i, c in enumerate(SETPOINT_COLUMNS)]
            worst = [max(w, o) for w, o in zip(worst, over, strict=True)]
            excess += int(any(o > U_MAX_SLACK for o in over))
    flights, problems = _armed_flights(d / "state.csv", obstacles_per_flight)
    return VehicleAudit(n_sp, excess, (worst[0], worst[1], worst[2], worst[3]),
                        tuple(flights), tuple(problems))


def _armed_flights(state_csv: Path, obstacles_per_flight: Sequence[Sequence[Any]]
                   ) -> tuple[list[ArmedFlight], list[str]]:
    flights: list[ArmedFlight] = []
    pts: list[tuple[float, float, float]] = []
    t_arm = t_last = 0.0

    def close_flight() -> None:
        k = len(flights)
        obs = obstacles_per_flight[k] if k < len(obstacles_per_flight) else ()
        arr = np.asarray(pts, dtype=float).reshape(-1, 3)
        clear = [np.asarray(ob.clearance(arr), dtype=float) for ob in obs]
        inside = np.zeros(len(arr), dtype=bool)
        for c in clear:
            inside |= c < 0.0
        flights.append(ArmedFlight(
            t_arm, t_last, tuple(float(c.min()) if c.size else math.inf for c in clear),
            int(inside.sum())))

    with open(state_csv, newline="", encoding="utf-8") as fh:
        armed = False
        for rec in csv.DictReader(fh):
            t = float(rec["t"])
            now = rec["armed"] == "1"
            if now and not armed:
                t_arm, pts = t, []
            if now:
                pts.append((float(rec["x"]), float(rec["y"]), float(rec["z"])))
                t_last = t
            elif armed:
                close_flight()
            armed = now
        if armed:
            close_flight()
    problems = []
    if len(flights) != len(obstacles_per_flight):
        problems.append(f"state.csv: {len(flights)} armed intervals for "
                        f"{len(obstacles_per_flight)} flights")
    return flights, problems
