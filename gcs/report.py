"""`gcs report RUN_DIR`: PNG plots and a Markdown summary (report.md) of one flight record.

Reads only the run directory (control.csv, summary.json, events.jsonl, mission.toml,
flight.csv). Plots (:mod:`gcs.report_plots`; matplotlib, Agg backend): top-down trajectory
against the reference with obstacles and their r_s circles (and the whole flight's path),
altitude, position/yaw errors,
inputs against u_max, V(t), solve times, and the whole flight (flight.csv: altitude and
clearance to the nearest obstacle's physical surface from arming to disarm, phases shaded).
Paper frame throughout (ENU m, rad, FLU m/s); times are reference time t (s, 0 at OFFBOARD),
vehicle time in the whole-flight plot.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.geo_origin import recorded_origin, vehicle_source
from gcs.mission import load_mission
from gcs.record import read_control_csv, read_events
from gcs.track_geojson import write_map

PLOTS = (
    "trajectory_xy.png",
    "altitude.png",
    "errors.png",
    "inputs.png",
    "lyapunov.png",
    "solve_times.png",
    "whole_flight.png",
)
class ReportError(RuntimeError):
    """The run directory cannot be reported on (one-line reason)."""


def _load_obstacles(run_dir: Path) -> tuple[list[Any], Any | None]:
    """Obstacles (and the mission) from the run's mission.toml; ([], None) if unreadable."""
    path = run_dir / "mission.toml"
    if not path.exists():
        return [], None
    try:
        origin = None
        if vehicle_source(path) is not None:  # placed at the origin the flight resolved
            summary = run_dir / "summary.json"
            if summary.exists():
                origin = recorded_origin(json.loads(summary.read_text(encoding="utf-8")))
        m = load_mission(path, origin=origin)
        return list(m.obstacles), m
    except Exception:
        return [], None


@dataclass(frozen=True)
class RunRecord:
    """One run directory as read for the report: control.csv's columns (``n`` rows; ``t`` the
    reference time, s), summary.json (empty without one), events.jsonl, the mission and its
    obstacles from mission.toml (None / []: unreadable), u_max (m/s, m/s, m/s, rad/s: the
    summary's, else the mission's, else ones) and flight.csv (None: absent)."""

    run: Path
    cols: dict[str, np.ndarray]
    n: int
    t: np.ndarray
    summary: dict[str, Any]
    events: list[dict[str, Any]]
    obstacles: list[Any]
    mission: Any
    u_max: np.ndarray
    flight: dict[str, np.ndarray] | None


def read_run(run_dir: str | Path) -> RunRecord:
    """The run directory read (:class:`RunRecord`); ReportError without control.csv."""
    run = Path(run_dir)
    csv_path = run / "control.csv"
    if not csv_path.exists():
        raise ReportError(f"{run}: no control.csv (not a run directory?)")
    cols = read_control_csv(csv_path)
    n = len(cols.get("t_ref_s", []))
    summary: dict[str, Any] = {}
    if (run / "summary.json").exists():
        summary = json.loads((run / "summary.json").read_text(encoding="utf-8"))
    events = read_events(run / "events.jsonl")
    obstacles, mission = _load_obstacles(run)
    u_max = np.asarray(
        summary.get("u_max") or (mission.vehicle.model.u_max if mission else [1] * 4), dtype=float
    )
    t = cols["t_ref_s"] if n else np.zeros(0)
    return RunRecord(run, cols, n, t, summary, events, obstacles, mission, u_max,
                     _read_flight(run / "flight.csv"))


def make_report(run_dir: str | Path) -> Path:
    """Write the plots (:data:`PLOTS`), a geographic mission's map and report.md into
    ``run_dir``; returns the report.md path. ReportError when it is not a run directory."""
    # lazy: matplotlib (gcs.report_plots, ~0.5 s) once the run is read: a directory that is not
    # a run exits 2 without it
    from gcs.report_plots import PLOTTERS

    rec = read_run(run_dir)
    for plot in PLOTTERS:
        plot(rec)
    if rec.mission is not None and rec.mission.origin is not None:  # geographic: the map
        _write_map(rec)
    out = rec.run / "report.md"
    out.write_text(_markdown(rec), encoding="utf-8")
    return out


def _write_map(rec: RunRecord) -> None:
    """The map of a geographic mission (:func:`gcs.track_geojson.write_map`): the whole
    flight's track, else the tracking's."""
    flight, cols = rec.flight, rec.cols
    if flight is not None and flight["t"].size:
        flown = np.column_stack([flight["x"], flight["y"], flight["z"]])
    else:
        flown = np.column_stack([cols["x"], cols["y"], cols["z"]]) if rec.n else np.zeros((0, 3))
    write_map(rec.run, rec.mission, flown)


def _read_flight(path: Path) -> dict[str, np.ndarray] | None:
    """flight.csv as arrays t, phase, x, y, z, clear (None if absent or unreadable)."""
    if not path.exists():
        return None
    try:
        c = read_control_csv(path)
    except ValueError:
        return None
    return {
        "t": np.asarray(c["t_vehicle_s"], dtype=float),
        "phase": np.asarray(c["phase"], dtype=object).astype(str),
        "x": np.asarray(c["x"], dtype=float),
        "y": np.asarray(c["y"], dtype=float),
        "z": np.asarray(c["z"], dtype=float),
        "clear": np.asarray(c["min_clearance_m"], dtype=float),
    }


def _f(v: Any, fmt: str = ".3f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, list):
        return "[" + ", ".join(_f(x, fmt) for x in v) + "]"
    return format(v, fmt) if isinstance(v, int | float) else str(v)


def _markdown(rec: RunRecord) -> str:
    """report.md: the result and its figures, then the sections that apply (obstacles, the
    whole flight, safety events, warnings), then the plots."""
    s = rec.summary
    name = s.get("mission") or (rec.mission.name if rec.mission else rec.run.name)
    lines = [f"# Flight report: {name}", ""]
    lines.append(f"Run directory: `{rec.run}`")
    lines.append("")
    result = s.get("result", "unknown (no summary.json: the GCS was killed?)")
    lines.append(f"**Result: {result}** — {s.get('reason', '')}")
    lines.append("")
    rec_state = s.get("record") or {}
    if rec_state.get("complete") is False:
        first = rec_state.get("first_failure") or {}
        lines.append(f"**Record incomplete**: {first.get('file')} stopped at vehicle time "
                     f"{first.get('t_vehicle_s')} s ({first.get('error')}); "
                     f"{rec_state.get('dropped_writes', 0)} writes dropped after it.")
        lines.append("")
    lines += _figures(s, rec.n)
    lines += _obstacles_section(s, rec.obstacles)
    lines += _whole_flight_section(s)
    lines += _events_section(s, rec.events)
    lines += _plots_section()
    return "\n".join(lines)


def _figures(s: dict[str, Any], n: int) -> list[str]:
    """The table of the flight's figures (from summary.json; ``n``: control steps recorded)."""
    lines = ["| figure | value |", "|---|---|"]
    rows = [
        ("tracking time (s)", _f(s.get("duration_s"), ".2f")),
        ("control steps", str(s.get("steps", n))),
        ("position RMSE (m)", _f(s.get("rmse_m"))),
        ("max position error (m)", _f(s.get("max_err_m"))),
        ("yaw RMSE (rad)", _f(s.get("yaw_rmse_rad"))),
        ("max abs u (u_x, u_y, u_z, u_psi)", _f(s.get("max_abs_u"))),
        ("u_max", _f(s.get("u_max"))),
        ("u_max violations", str(s.get("u_max_violations", "–"))),
        ("fallbacks (certified h(x))", str(s.get("fallbacks", "–"))),
        ("missed periods", str(s.get("missed_periods", "–"))),
        (
            "solve median / p99 (ms)",
            f"{_f(s.get('solve_ms_median'), '.2f')} / {_f(s.get('solve_ms_p99'), '.2f')}",
        ),
        (
            "Theorem 1 margin",
            _f(s.get("theorem1_margin"))
            + (
                ""
                if s.get("theorem1_satisfied") in (None, True)
                else " (not met: the recursive-feasibility guarantee does not hold)"
            ),
        ),
        ("within the mission's limits", str(s.get("within_limits", "–"))),
        ("ended landed and disarmed", str(s.get("ended_landed_disarmed", "–"))),
        ("speed factor", _f(s.get("time_scale"), "g")),
    ]
    lines += [f"| {a} | {b} |" for a, b in rows]
    lines.append("")
    return lines


def _obstacles_section(s: dict[str, Any], obstacles: list[Any]) -> list[str]:
    """Each obstacle's radius, r_s and the flight's minimum clearance (none: no section)."""
    if not obstacles:
        return []
    lines = [
        "## Obstacles",
        "",
        "| obstacle | radius (m) | r_s (m) | min clearance (m) |",
        "|---|---|---|---|",
    ]
    clear = s.get("min_clearance_m") or [None] * len(obstacles)
    for ob, c in zip(obstacles, clear, strict=False):
        lines.append(f"| {ob.name} | {ob.radius:g} | {ob.safety_radius:g} | {_f(c)} |")
    lines.append("")
    lines.append("Clearance is measured to the physical surface (negative: inside).")
    lines.append("")
    return lines


def _whole_flight_section(s: dict[str, Any]) -> list[str]:
    """The whole flight per phase (from telemetry.tlog), the phase timeline and a missing
    clear landing (no per-phase figures: no section)."""
    per_phase = s.get("phases") or {}
    if not per_phase:
        return []
    lines = [
        "## Whole flight (arming to disarm, from telemetry.tlog)",
        "",
        "| phase | states | setpoints | min clearance (m) | max altitude (m) | "
        "geofence / altitude / u_max breaches |",
        "|---|---|---|---|---|---|",
    ]
    for ph, f in per_phase.items():
        lines.append(
            f"| {ph} | {f.get('samples')} | {f.get('setpoints')} | "
            f"{_f(f.get('min_clearance_m'))} | {_f(f.get('max_altitude_m'), '.2f')} | "
            f"{f.get('geofence_breaches')} / {f.get('altitude_breaches')} / "
            f"{f.get('u_max_violations')} |"
        )
    lines.append("")
    timeline = s.get("phase_timeline") or []
    if timeline:
        lines.append(
            "Phases: "
            + " → ".join(f"{e['phase']} ({_f(e.get('t_vehicle_s'), '.2f')} s)"
                         for e in timeline)
        )
        lines.append("")
    if s.get("no_clear_landing"):
        lines += [f"**No clear landing:** {s['no_clear_landing']}", ""]
    return lines


def _events_section(s: dict[str, Any], events: list[dict[str, Any]]) -> list[str]:
    """The safety-event counts, then the first 50 warning and critical events (the certified
    fallback left out: it is counted)."""
    lines: list[str] = []
    counts = s.get("safety_events") or {}
    if counts:
        lines += ["## Safety events", ""]
        lines += [f"- {k}: {v}" for k, v in sorted(counts.items())]
        lines.append("")
    notable = [
        e
        for e in events
        if e.get("severity") in ("warning", "critical") and e.get("kind") != "safety.fallback"
    ]
    if notable:
        lines += ["## Warnings and critical events", ""]
        for e in notable[:50]:
            t = e.get("t_vehicle_s")
            lines.append(f"- t={_f(t, '.2f')} s `{e.get('kind')}`: {e.get('message')}")
        if len(notable) > 50:
            lines.append(f"- … {len(notable) - 50} more in events.jsonl")
        lines.append("")
    return lines


def _plots_section() -> list[str]:
    """Each plot under its title."""
    lines = ["## Plots", ""]
    titles = (
        "Top-down trajectory",
        "Altitude",
        "Tracking errors",
        "Inputs against u_max",
        "Lyapunov function",
        "Solve times",
        "Whole flight",
    )
    for title, png in zip(titles, PLOTS, strict=True):
        lines.append(f"### {title}")
        lines.append("")
        lines.append(f"![{title}]({png})")
        lines.append("")
    return lines
