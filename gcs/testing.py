"""Loop-in-the-mock testing in lockstep, for your own tests (and the pytest plugin
:mod:`gcs.pytest_plugin`, which wraps these two helpers in fixtures).

:func:`fly_lockstep` flies a mission end to end: the bundled ``sitl-mock --lockstep`` as a
real process on free loopback ports, this station (the same engine, safety monitor and flight
record as ``gcs run --headless --lockstep``) in the calling process, over UDP MAVLink. The
vehicle's world advances only when the station has finished each step, so the flight runs as
fast as the CPU allows and is a function of the mission, the mock options and the seed: two
calls give the same ``control.csv``, the same summary (but for the wall-time fields) and tlogs
whose payloads match message for message in each direction (docs/lockstep.md).

:func:`lockstep_link` yields a connected, engaged :class:`gcs.link.VehicleLink` to such a mock,
for tests that drive the vehicle themselves (every wait on the link advances its world).

:func:`simulated_full_disk` (from :mod:`mavcommon.guarded_file`) is the full-disk fault: the
station's record files opened under a directory while it is active share a capacity in bytes,
and the write that would pass it fails with ENOSPC, as a full disk's does
(``with simulated_full_disk(out, 100_000): fly_lockstep(mission, out)``; docs/flight-engine.md).
"""

from __future__ import annotations

import contextlib
import csv
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.bundled_mock import bundled_mock, mock_options
from gcs.engine.headless import run_mission
from gcs.engine.types import Result
from gcs.link import VehicleLink
from gcs.link.wire import mavutil  # MAVLink 2, set up once for the station
from gcs.mission import Mission, load_mission
from mavcommon.guarded_file import simulated_full_disk

__all__ = ["LockstepFlight", "compare_flights", "fly_lockstep", "lockstep_link",
           "simulated_full_disk"]


@dataclass(frozen=True)
class LockstepFlight:
    """A lockstep flight's outcome: ``result`` and ``reason`` as ``gcs run`` prints them,
    ``exit_code`` as it returns it, ``run_dir`` (control.csv, summary.json, telemetry.tlog,
    events.jsonl, mock/ with the vehicle's own log), ``summary`` (summary.json) and the mock's
    own ``mock_summary`` (its ``mock/summary.json``: the true plant, u_max violations, mode
    changes, failsafes)."""

    result: Result
    reason: str
    exit_code: int
    run_dir: Path
    summary: dict[str, Any]
    mock_summary: dict[str, Any]

    @property
    def control_csv(self) -> Path:
        return self.run_dir / "control.csv"

    @property
    def tlog(self) -> Path:
        return self.run_dir / "telemetry.tlog"


def _mock_opts(seed: int, options: dict[str, Any] | list[str] | None) -> dict[str, Any]:
    if isinstance(options, list):
        opts = mock_options(options)
    else:
        opts = mock_options([f"{k}={v}" for k, v in (options or {}).items()])
    opts.setdefault("seed", str(seed))
    opts["lockstep"] = True
    return opts


def fly_lockstep(
    mission: str | Path,
    out_dir: str | Path,
    *,
    seed: int = 0,
    mock_options: dict[str, Any] | list[str] | None = None,
    strict: bool = False,
) -> LockstepFlight:
    """Fly the mission file ``mission`` in lockstep into ``out_dir`` (see the module
    docstring). ``mock_options``: sitl-mock options as for ``gcs run --mock-option``
    (``{"wind": "1,0,0", "autopilot": "ardupilot"}`` or ``["loss=0.1"]``); ``seed`` is the
    mock's (noise, gusts, loss). Raises ``gcs.mission.MissionError`` for a bad mission file
    and ValueError for a bad mock option, before anything starts."""
    path = Path(mission).resolve()
    m: Mission = load_mission(path)
    opts = _mock_opts(seed, mock_options)
    out = Path(out_dir)
    with bundled_mock(path, 1.0, log_dir=out / "mock", options=opts, max_wall_s=600.0) as mock:
        res = run_mission(m, mock.gcs_url, out, lockstep=True, strict=strict)
    mock_summary: dict[str, Any] = {}
    with contextlib.suppress(OSError, ValueError):
        mock_summary = json.loads((out / "mock" / "summary.json").read_text())
    return LockstepFlight(res.result, res.reason, res.exit_code, res.run_dir, res.summary,
                          mock_summary)


@contextlib.contextmanager
def lockstep_link(
    mission: str | Path,
    *,
    seed: int = 0,
    mock_options: dict[str, Any] | list[str] | None = None,
    tlog_path: str | Path | None = None,
) -> Iterator[Any]:
    """A :class:`gcs.link.VehicleLink` connected to a ``sitl-mock --lockstep`` flying the
    mission's vehicle, lockstep engaged (its world at t = 0); closed, and the mock stopped, on
    exit."""
    opts = _mock_opts(seed, mock_options)
    with bundled_mock(Path(mission).resolve(), 1.0, options=opts, max_wall_s=600.0) as mock:
        link = VehicleLink(mock.gcs_url, lockstep=True, tlog_path=tlog_path)
        link.start()
        try:
            link.wait_heartbeat(10.0)
            link.engage_lockstep()
            yield link
        finally:
            link.close()


#: control.csv columns that measure wall time (solve time, the state's wall age)
WALL_COLUMNS = frozenset({"solve_ms", "age_wall_s", "loop_ms"})
#: summary.json keys (dotted paths; list items as [i]) that measure wall time
WALL_SUMMARY_KEYS = ("solve_ms", "wall", "written_utc", "cpu_")


def compare_flights(a: str | Path, b: str | Path) -> list[str]:
    """What differs between two run directories, apart from what measures wall time: every
    control.csv field (but :data:`WALL_COLUMNS`), every summary.json value (but keys
    containing a :data:`WALL_SUMMARY_KEYS` part) and the MAVLink payloads of the tlog, message
    for message in each direction (the interleaving of the two directions is wall time).
    Empty: the same flight. One line per difference (at most 20)."""
    da, db = Path(a), Path(b)
    out: list[str] = []
    with open(da / "control.csv", newline="") as fa, open(db / "control.csv", newline="") as fb:
        ra, rb = list(csv.DictReader(fa)), list(csv.DictReader(fb))
    if len(ra) != len(rb):
        out.append(f"control.csv: {len(ra)} rows against {len(rb)}")
    for i, (x, y) in enumerate(zip(ra, rb, strict=False)):
        out += [f"control.csv row {i + 1} {k}: {x[k]} != {y.get(k)}"
                for k in x if k not in WALL_COLUMNS and x[k] != y.get(k)]
    fa_, fb_ = (_flat(json.loads((d / "summary.json").read_text())) for d in (da, db))
    for k in sorted(set(fa_) | set(fb_)):
        if not any(w in k for w in WALL_SUMMARY_KEYS) and fa_.get(k) != fb_.get(k):
            out.append(f"summary {k}: {fa_.get(k)!r} != {fb_.get(k)!r}")
    ta, tb = _tlog_payloads(da / "telemetry.tlog"), _tlog_payloads(db / "telemetry.tlog")
    for src in sorted(set(ta) | set(tb)):
        xa, xb = ta.get(src, []), tb.get(src, [])
        if len(xa) != len(xb):
            out.append(f"tlog from system {src}: {len(xa)} messages against {len(xb)}")
        for i, (x, y) in enumerate(zip(xa, xb, strict=False)):
            if x != y:
                out.append(f"tlog from system {src}, message {i + 1}: {x[0]} != {y[0]}")
                break
    return out[:20]


def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        items: dict[str, Any] = {}
        for k, v in d.items():
            items.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return items
    if isinstance(d, list):
        items = {}
        for i, v in enumerate(d):
            items.update(_flat(v, f"{prefix}[{i}]"))
        return items
    return {prefix: d}


def _tlog_payloads(path: Path) -> dict[int, list[tuple[str, bytes]]]:
    """Per source system: (type, payload) of every message in the tlog, in order."""
    log = mavutil.mavlink_connection(str(path), dialect="common")
    out: dict[int, list[tuple[str, bytes]]] = {}
    try:
        while True:
            m = log.recv_msg()
            if m is None:
                return out
            if m.get_type() == "BAD_DATA":
                continue
            out.setdefault(m.get_srcSystem(), []).append((m.get_type(),
                                                          bytes(m.get_payload())))
    finally:
        log.close()
