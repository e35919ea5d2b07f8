"""Flight record: ``runs/<UTC time>_<mission>/`` with telemetry.tlog (both directions, written
by :class:`gcs.link.TlogWriter`), control.csv (one row per control step: ``phase`` ``track``
for the mission's reference, ``transit``/``landing``/``abort`` for a planned route's steps),
events.jsonl, summary.json, flight.csv (the whole flight from arming to disarm as the vehicle
reported it, written with the summary) and a copy of the mission (mission.toml).

Tracking metrics (rmse, max error, solve times, u_max, fallbacks) are over the ``track``
steps; ``min_clearance_m`` over every step (the engine replaces it by the whole flight's).

Every file is written continually (each row/line written whole, unbuffered) so a killed GCS
leaves a readable record up to the kill. No write raises into the caller (the control loop):
on a full disk or a failed write the file ends at its last whole row and takes no more
(:mod:`mavcommon.guarded_file`), and summary.json's ``record`` section says the record is
incomplete and where it stopped. Paper frame (ENU m, rad, FLU m/s) in control.csv; times are vehicle
time in s (``t_vehicle_s`` = time_boot_ms / 1000 of the state, ``t_ref_s`` = reference time,
0 at the OFFBOARD start: the governed clock s of ``gcs.engine.progress`` for the mission's
reference), ``t_nominal_s`` = vehicle time since the OFFBOARD start less pauses, ``ref_rate`` =
the reference clock's rate ds/dt then (1: full speed; ``ref_v*`` are the governed reference
velocities, eta_r_dot(s) ds/dt); summary.json's ``reference_time_lost_s`` is the last tracking
step's t_nominal_s - t_ref_s (the start ramp's half and the governor's waits). ``constraint``
is what the step imposed of (1d) (enforced, released, relaxed, off; ``+guarded`` appended where a
fleet's separation guard changed the command, ``nmpc_u_*`` then being the guarded one);
``wind_est_x/y/z`` the disturbance observer's wind estimate (ENU m/s) given to the NMPC (nan when
the estimate is off).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import sys
import tempfile
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from controller.frames import wrap_angle
from gcs.safety import forced_deviation
from gcs.terminal import BadInput
from mavcommon.guarded_file import GuardedFile, WriteWatch, write_atomic

if TYPE_CHECKING:
    from gcs.mission import Mission

STATE_NAMES = ("x", "y", "z", "psi", "u", "v", "w", "r")
INPUT_NAMES = ("u_x", "u_y", "u_z", "u_psi")
SUMMARY_KEYS = (
    "result",
    "reason",
    "rmse_m",
    "max_err_m",
    "yaw_rmse_rad",
    "min_clearance_m",
    "max_abs_u",
    "u_max",
    "u_max_violations",
    "fallbacks",
    "solve_ms_median",
    "solve_ms_p99",
    "duration_s",
    "reference_time_lost_s",
)


def default_run_dir(mission_name: str, root: str | Path = "runs") -> Path:
    """``root/<UTC time>_<mission>`` (e.g. runs/20261213T051500Z_paper_obstacle); not created."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")[:-4] + "Z"
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", mission_name) or "mission"
    return Path(root) / f"{stamp}_{safe}"


def run_dir_problem(path: str | Path) -> str | None:
    """Why a run directory cannot be made or written at ``path``, in words (None: it can).
    Tried, not guessed from permission bits (which root ignores): a probe file is created and
    removed in ``path``, or, when it does not exist yet, in its nearest existing ancestor
    (nothing is created)."""
    p = Path(path)
    base = p
    while not base.exists() and base.parent != base:
        base = base.parent
    if not base.is_dir():
        return ("exists and is not a directory" if base == p
                else f"cannot be created: {base} is not a directory")
    try:
        fd, probe = tempfile.mkstemp(prefix=".gcs-probe-", dir=base)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        why = exc.strerror or str(exc)
        return f"not writable ({why})" if base == p else f"cannot be created in {base} ({why})"
    return None


def check_run_dir(path: str | Path, what: str) -> None:
    """:class:`gcs.terminal.BadInput` (``error: <what> <path>: <why>``, exit 2) when no run
    directory can be written at ``path`` (:func:`run_dir_problem`); called before anything
    connects or arms."""
    problem = run_dir_problem(path)
    if problem is not None:
        raise BadInput(f"error: {what} {path}: {problem}")


def control_columns(obstacle_names: Sequence[str]) -> list[str]:
    """The control.csv header for a mission with these obstacles."""
    cols = ["step", "t_vehicle_s", "t_ref_s", "t_nominal_s", "ref_rate", "phase"]
    cols += list(STATE_NAMES)
    cols += ["ref_x", "ref_y", "ref_z", "ref_psi", "ref_vx", "ref_vy", "ref_vz", "ref_r"]
    cols += ["pos_err_m", "yaw_err_rad"]
    cols += [f"sent_{n}" for n in INPUT_NAMES]
    cols += [f"nmpc_{n}" for n in INPUT_NAMES]
    cols += [f"h_{n}" for n in INPUT_NAMES]
    cols += [
        "V",
        "margin",
        "solve_ms",
        "iterations",
        "status",
        "fallback",
        "fallback_reason",
        "deadline_missed",
        "sent",
        "safety_action",
        "age_vehicle_s",
        "age_wall_s",
        "constraint",
        "loop_ms",
    ]
    cols += [f"wind_est_{a}" for a in ("x", "y", "z")]
    cols += [f"clearance_{n}_m" for n in obstacle_names]
    return cols


def _fmt(v: Any) -> str:
    t = type(v)
    if t is float:  # the common case first: a step row is mostly Python floats
        return "nan" if v != v else repr(round(v, 9))
    if isinstance(v, bool | np.bool_):
        return "1" if v else "0"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        f = float(v)
        return "nan" if math.isnan(f) else repr(round(f, 9))
    return "" if v is None else str(v)


@dataclass
class StepRow:
    """One control step as logged (paper frame)."""

    step: int
    t_vehicle_s: float
    t_ref_s: float
    phase: str
    x: np.ndarray  # (8,)
    ref_eta: np.ndarray  # (4,)
    ref_eta_dot: np.ndarray  # (4,) world rates
    u_sent: np.ndarray | None  # (4,) or None when nothing was sent
    u_nmpc: np.ndarray  # (4,)
    h: np.ndarray  # (4,) unsaturated h(x)
    V: float
    margin: float
    solve_ms: float
    iterations: int
    status: str
    fallback: bool
    fallback_reason: str
    deadline_missed: bool
    safety_action: str
    age_vehicle_s: float
    age_wall_s: float
    #: what the step imposed of (1d): enforced / released / relaxed / off ("" if no solve)
    constraint: str = ""
    #: the disturbance observer's wind estimate (3,) ENU m/s fed to the NMPC; None: off
    wind_estimate: np.ndarray | None = None
    #: vehicle time since the OFFBOARD start less pauses (s); None: = t_ref_s (ungoverned)
    t_nominal_s: float | None = None
    #: the reference clock's rate d t_ref / d t_nominal at this step (1: ungoverned)
    ref_rate: float = 1.0
    #: the step's latency: wall ms from the state's arrival at the station to the setpoint
    #: sent (NaN: not measured)
    loop_ms: float = math.nan


class FlightRecord:
    """Writes one run directory. Thread-safe (events may come from any thread)."""

    def __init__(self, out_dir: str | Path, mission: Mission) -> None:
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.mission = mission
        self.obstacles = list(mission.obstacles)
        self.obstacle_names = [o.name or f"obstacle{i}" for i, o in enumerate(self.obstacles)]
        self.u_max = np.asarray(mission.vehicle.model.u_max, dtype=float)
        self._lock = threading.Lock()
        #: the latest vehicle time a row or event carried (s): where a failed write happened
        self._t_vehicle_last: float | None = None
        #: the run directory's write failures (the tlog's too, once the session attaches it)
        self.watch = WriteWatch(clock=lambda: self._t_vehicle_last)
        write_atomic(self.dir / "mission.toml", mission.text.encode("utf-8"), self.watch)
        self._row_buf = io.StringIO()
        self._row_csv = csv.writer(self._row_buf)
        self._csv_file = GuardedFile(self.dir / "control.csv", watch=self.watch)
        self._write_row(control_columns(self.obstacle_names))
        self._events_file = GuardedFile(self.dir / "events.jsonl", append=True, watch=self.watch)
        # metrics accumulated over tracking steps
        self._sq_err: list[float] = []
        self._yaw_sq: list[float] = []
        self._max_err = 0.0
        self._max_err_unforced = 0.0  # error beyond what the obstacles force (gcs.safety)
        self._min_clear = [math.inf] * len(self.obstacles)
        self._max_abs_u = np.zeros(4)
        self._solve_ms: list[float] = []
        self._t_first: float | None = None
        self._t_last: float | None = None
        self._time_lost = 0.0
        self.rows = 0
        self.route_rows = 0  # control steps of planned routes (phase != "track")
        self.fallbacks = 0
        self.u_max_violations = 0
        self._closed = False
        self.summary_written = False

    @property
    def tlog_path(self) -> Path:
        return self.dir / "telemetry.tlog"

    # ------------------------------------------------------------------ rows
    def clearances(self, p: np.ndarray) -> list[float]:
        """Distance (m) from p (3,) to each obstacle's physical surface."""
        return [float(o.clearance(np.asarray(p, dtype=float)[0:3])) for o in self.obstacles]

    def log_step(self, row: StepRow) -> None:
        """Append one control.csv row (flushed) and update the metrics."""
        x = np.asarray(row.x, dtype=float)
        ref = np.asarray(row.ref_eta, dtype=float)
        err = float(np.linalg.norm(ref[0:3] - x[0:3]))
        yaw_err = float(wrap_angle(ref[3] - x[3]))
        clear = self.clearances(x)
        sent = row.u_sent is not None
        u_sent = np.asarray(row.u_sent, dtype=float) if sent else np.full(4, np.nan)
        t_nom = row.t_ref_s if row.t_nominal_s is None else row.t_nominal_s
        values: list[Any] = [row.step, row.t_vehicle_s, row.t_ref_s, t_nom, row.ref_rate,
                             row.phase]
        values += x.tolist() + ref.tolist() + np.asarray(row.ref_eta_dot, dtype=float).tolist()
        values += [err, yaw_err]
        values += u_sent.tolist() + np.asarray(row.u_nmpc, dtype=float).tolist()
        values += np.asarray(row.h, dtype=float).tolist()
        values += [
            row.V,
            row.margin,
            row.solve_ms,
            row.iterations,
            row.status,
            row.fallback,
            row.fallback_reason,
            row.deadline_missed,
            sent,
            row.safety_action,
            row.age_vehicle_s,
            row.age_wall_s,
            row.constraint,
            row.loop_ms,
        ]
        w = row.wind_estimate
        values += [math.nan] * 3 if w is None else np.asarray(w, dtype=float).reshape(3).tolist()
        values += clear
        with self._lock:
            if self._closed:
                return
            self._t_vehicle_last = float(row.t_vehicle_s)
            self._write_row([_fmt(v) for v in values])
            for i, c in enumerate(clear):
                self._min_clear[i] = min(self._min_clear[i], c)
            if row.phase != "track":  # a route's step: not part of the tracking metrics
                self.route_rows += 1
                return
            self.rows += 1
            self._sq_err.append(err * err)
            self._yaw_sq.append(yaw_err * yaw_err)
            self._max_err = max(self._max_err, err)
            self._max_err_unforced = max(
                self._max_err_unforced, err - forced_deviation(ref[0:3], self.obstacles))
            if sent:
                self._max_abs_u = np.maximum(self._max_abs_u, np.abs(u_sent))
                if np.any(np.abs(u_sent) > self.u_max * (1 + 1e-9)):
                    self.u_max_violations += 1
            if math.isfinite(row.solve_ms):
                self._solve_ms.append(row.solve_ms)
            if row.fallback or row.deadline_missed:
                self.fallbacks += 1
            if self._t_first is None:
                self._t_first = row.t_ref_s
            self._t_last = row.t_ref_s
            self._time_lost = float(t_nom - row.t_ref_s)

    def log_event(
        self, kind: str, message: str, t_vehicle_s: float | None = None, **data: Any
    ) -> dict[str, Any]:
        """Append one events.jsonl line (flushed); returns the event dict."""
        ev = {
            "wall_utc": datetime.now(UTC).isoformat(timespec="milliseconds"),
            "t_vehicle_s": t_vehicle_s,
            "kind": kind,
            "message": message,
        }
        ev.update({k: _jsonable(v) for k, v in data.items()})
        with self._lock:
            if not self._closed:
                if t_vehicle_s is not None:
                    self._t_vehicle_last = float(t_vehicle_s)
                self._events_file.write((json.dumps(ev) + "\n").encode("utf-8"))
        return ev

    def _write_row(self, cells: Sequence[str]) -> None:
        """One control.csv line (csv quoting, CRLF), written whole or not at all."""
        self._row_buf.seek(0)
        self._row_buf.truncate()
        self._row_csv.writerow(cells)
        self._csv_file.write(self._row_buf.getvalue().encode("utf-8"))

    @property
    def complete(self) -> bool:
        """Every write of the record so far reached the disk (see :attr:`watch`)."""
        return self.watch.complete

    def write_flight_csv(
        self, series: Sequence[tuple[float, str, float, float, float, float]]
    ) -> Path:
        """Write flight.csv: the whole flight as measured from the tlog, one row per state
        the vehicle reported between arming and disarm: ``t_vehicle_s``, ``phase``, ``x``,
        ``y``, ``z`` (ENU m) and ``min_clearance_m`` (to the nearest obstacle's physical
        surface; empty without obstacles)."""
        path = self.dir / "flight.csv"
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(["t_vehicle_s", "phase", "x", "y", "z", "min_clearance_m"])
        for t, ph, x, y, z, c in series:
            w.writerow([_fmt(t), ph, _fmt(x), _fmt(y), _fmt(z),
                        "" if math.isinf(c) else _fmt(c)])
        write_atomic(path, buf.getvalue().encode("utf-8"), self.watch)
        return path

    # ------------------------------------------------------------------ summary
    def metrics(self) -> dict[str, Any]:
        """Tracking metrics so far (paper-order 4-lists; None where undefined)."""
        with self._lock:
            sq, ysq, solve = list(self._sq_err), list(self._yaw_sq), list(self._solve_ms)
            return {
                "rmse_m": float(math.sqrt(np.mean(sq))) if sq else None,
                "max_err_m": float(self._max_err) if sq else None,
                "max_err_unforced_m": float(self._max_err_unforced) if sq else None,
                "yaw_rmse_rad": float(math.sqrt(np.mean(ysq))) if ysq else None,
                "min_clearance_m": [None if math.isinf(c) else float(c) for c in self._min_clear],
                "max_abs_u": [float(v) for v in self._max_abs_u],
                "u_max": [float(v) for v in self.u_max],
                "u_max_violations": int(self.u_max_violations),
                "fallbacks": int(self.fallbacks),
                "solve_ms_median": float(np.median(solve)) if solve else None,
                "solve_ms_p99": float(np.percentile(solve, 99)) if solve else None,
                "duration_s": (
                    float(self._t_last - self._t_first)
                    if self._t_first is not None and self._t_last is not None
                    else 0.0
                ),
                "steps": int(self.rows),
                "reference_time_lost_s": float(self._time_lost),
            }

    def write_summary(self, result: str, reason: str, **extra: Any) -> dict[str, Any]:
        """Write summary.json (atomically: temp file + rename) and return it. Its ``record``
        section says whether every file of the run directory holds all that was written to it
        (``complete``; else the first write that failed: file, error, vehicle time). When
        summary.json itself cannot be written, one line on stderr says so (the run directory
        then has no summary.json: it never looks complete) and :attr:`summary_written` stays
        False."""
        if result not in ("completed", "aborted", "failed"):
            raise ValueError(f"result must be completed|aborted|failed, got {result!r}")
        summary: dict[str, Any] = {"result": result, "reason": reason}
        summary.update(self.metrics())
        summary["obstacles"] = self.obstacle_names
        summary["mission"] = self.mission.name
        summary["written_utc"] = datetime.now(UTC).isoformat(timespec="seconds")
        summary.update({k: _jsonable(v) for k, v in extra.items()})
        summary["record"] = self.watch.as_dict()
        text = json.dumps(summary, indent=2) + "\n"
        failures = WriteWatch()
        if write_atomic(self.dir / "summary.json", text.encode("utf-8"), failures):
            self.summary_written = True
        else:
            why = failures.first.error if failures.first is not None else "unknown error"
            print(f"gcs: {self.dir / 'summary.json'} not written ({why}): the run directory "
                  "has no summary and its record is incomplete", file=sys.stderr, flush=True)
        return summary

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._csv_file.close()
            self._events_file.close()


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return [_jsonable(x) for x in v.tolist()]
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, np.floating | float):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, str | int | bool) or v is None:
        return v
    return str(v)


def read_control_csv(path: str | Path) -> dict[str, np.ndarray]:
    """control.csv as columns: numeric columns as float arrays, others as str arrays."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ValueError(f"{path}: empty control.csv")
    header, body = rows[0], [r for r in rows[1:] if len(r) == len(rows[0])]
    out: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        col = [r[j] for r in body]
        try:
            out[name] = np.array([float(c) if c != "" else math.nan for c in col], dtype=float)
        except ValueError:
            out[name] = np.array(col, dtype=object)
    return out


def read_events(path: str | Path) -> list[dict[str, Any]]:
    """events.jsonl as a list of dicts (a torn last line is skipped)."""
    out: list[dict[str, Any]] = []
    p = Path(path)
    if not p.exists():
        return out
    for line in p.read_text(encoding="utf-8").splitlines():
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out
