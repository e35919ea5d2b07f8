"""`gcs report RUN_DIR`: PNG plots and a Markdown summary (report.md) of one flight record.

Reads only the run directory (control.csv, summary.json, events.jsonl, mission.toml,
flight.csv). Plots (matplotlib, Agg backend): top-down trajectory against the reference with
obstacles and their r_s circles (and the whole flight's path), altitude, position/yaw errors,
inputs against u_max, V(t), solve times, and the whole flight (flight.csv: altitude and
clearance to the nearest obstacle's physical surface from arming to disarm, phases shaded).
Paper frame throughout (ENU m, rad, FLU m/s); times are reference time t (s, 0 at OFFBOARD),
vehicle time in the whole-flight plot.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from gcs.record import INPUT_NAMES, read_control_csv, read_events

PLOTS = (
    "trajectory_xy.png",
    "altitude.png",
    "errors.png",
    "inputs.png",
    "lyapunov.png",
    "solve_times.png",
    "whole_flight.png",
)
#: Shading colour of each flight phase in the whole-flight plot.
PHASE_COLOURS = {
    "takeoff": "C0",
    "transit": "C4",
    "tracking": "C2",
    "hold": "C7",
    "landing": "C1",
    "abort": "C3",
}


class ReportError(RuntimeError):
    """The run directory cannot be reported on (one-line reason)."""


def _load_obstacles(run_dir: Path) -> tuple[list[Any], Any | None]:
    """Obstacles (and the mission) from the run's mission.toml; ([], None) if unreadable."""
    path = run_dir / "mission.toml"
    if not path.exists():
        return [], None
    try:
        from gcs.mission import load_mission

        m = load_mission(path)
        return list(m.obstacles), m
    except Exception:
        return [], None


def make_report(run_dir: str | Path) -> Path:
    """Write the plots and report.md into ``run_dir``; returns the report.md path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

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

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        fig.savefig(run / name, dpi=110)
        plt.close(fig)

    # trajectory, top-down
    fig, ax = plt.subplots(figsize=(6.5, 6))
    flight = _read_flight(run / "flight.csv")
    if flight is not None:
        ax.plot(flight["x"], flight["y"], color="0.75", lw=0.8, label="whole flight")
    if n:
        ax.plot(cols["ref_x"], cols["ref_y"], "--", color="0.5", label="reference")
        ax.plot(cols["x"], cols["y"], color="C0", label="flown")
        ax.plot(cols["x"][0], cols["y"][0], "o", color="C0", ms=4)
    for i, ob in enumerate(obstacles):
        cx, cy = ob.center[0], ob.center[1]
        ax.add_patch(
            Circle((cx, cy), ob.radius, color="C3", alpha=0.5, label="obstacle" if i == 0 else None)
        )
        ax.add_patch(
            Circle(
                (cx, cy),
                ob.safety_radius,
                fill=False,
                ls=":",
                color="C3",
                label="r_s" if i == 0 else None,
            )
        )
        ax.annotate(ob.name, (cx, cy), ha="center", va="center", fontsize=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title("Top-down trajectory")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    save(fig, "trajectory_xy.png")

    # altitude
    fig, ax = plt.subplots(figsize=(7, 3.2))
    if n:
        ax.plot(t, cols["ref_z"], "--", color="0.5", label="reference")
        ax.plot(t, cols["z"], color="C0", label="flown")
    if mission is not None:
        ax.axhline(mission.safety.max_altitude, color="C3", ls=":", label="max_altitude")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("z up (m)")
    ax.set_title("Altitude")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, "altitude.png")

    # errors
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    if n:
        a1.plot(t, cols["pos_err_m"], color="C0", label="|p_r - p|")
        a2.plot(t, cols["yaw_err_rad"], color="C1", label="yaw error")
    if mission is not None:
        a1.axhline(mission.safety.max_tracking_error, color="C3", ls=":", label="limit")
    a1.set_ylabel("position error (m)")
    a2.set_ylabel("yaw error (rad)")
    a2.set_xlabel("t (s)")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    a1.set_title("Tracking errors")
    save(fig, "errors.png")

    # inputs against u_max
    fig, axes = plt.subplots(4, 1, figsize=(7, 7), sharex=True)
    units = ("m/s", "m/s", "m/s", "rad/s")
    for i, (a, name) in enumerate(zip(axes, INPUT_NAMES, strict=True)):
        if n:
            a.plot(t, cols[f"sent_{name}"], color="C0", label="sent")
            a.plot(t, cols[f"h_{name}"], color="0.6", lw=0.8, label="h(x)")
        a.axhline(u_max[i], color="C3", ls=":")
        a.axhline(-u_max[i], color="C3", ls=":")
        lim = 1.3 * u_max[i]
        a.set_ylim(-lim, lim)
        a.set_ylabel(f"{name} ({units[i]})")
        a.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[0].set_title("Inputs (dotted: ±u_max)")
    axes[-1].set_xlabel("t (s)")
    save(fig, "inputs.png")

    # V(t)
    fig, ax = plt.subplots(figsize=(7, 3.2))
    if n:
        ax.semilogy(t, np.maximum(cols["V"], 1e-9), color="C2")
        fb = cols["fallback"] > 0.5
        if np.any(fb):
            ax.semilogy(
                t[fb], np.maximum(cols["V"][fb], 1e-9), "x", color="C3", ms=3, label="fallback h(x)"
            )
            ax.legend(fontsize=8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("V")
    ax.set_title("Lyapunov function V(t)")
    ax.grid(True, alpha=0.3, which="both")
    save(fig, "lyapunov.png")

    # solve times
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(8, 3.2))
    if n:
        sm = cols["solve_ms"]
        a1.plot(t, sm, ".", ms=2)
        finite = sm[np.isfinite(sm)]
        if finite.size:
            a2.hist(finite, bins=40, color="C0")
    a1.set_xlabel("t (s)")
    a1.set_ylabel("solve (ms)")
    a2.set_xlabel("solve (ms)")
    a2.set_ylabel("steps")
    a1.set_title("Solve time")
    a2.set_title("Histogram")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    save(fig, "solve_times.png")

    # the whole flight: altitude and clearance, phases shaded
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    if flight is not None and flight["t"].size:
        ft, phases = flight["t"], flight["phase"]
        a1.plot(ft, flight["z"], color="k", lw=1.0, label="z (vehicle)")
        if np.any(np.isfinite(flight["clear"])):
            a2.plot(ft, flight["clear"], color="k", lw=1.0, label="nearest obstacle")
        a2.axhline(0.0, color="C3", lw=1.0, label="physical surface")
        seen: set[str] = set()
        for ph, t0, t1 in _phase_spans(ft, phases):
            colour = PHASE_COLOURS.get(ph, "0.9")
            for a in (a1, a2):
                a.axvspan(t0, t1, color=colour, alpha=0.15, lw=0,
                          label=None if ph in seen or a is a2 else ph)
            seen.add(ph)
    else:
        a1.text(0.5, 0.5, "no flight.csv (not armed, or an older record)",
                transform=a1.transAxes, ha="center")
    if mission is not None:
        a1.axhline(mission.safety.max_altitude, color="C3", ls=":", label="max_altitude")
    a1.set_ylabel("z up (m)")
    a2.set_ylabel("clearance (m)")
    a2.set_xlabel("vehicle time (s)")
    a1.set_title("Whole flight, arming to disarm (phases shaded)")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
        if a.get_legend_handles_labels()[0]:  # a record without flight.csv has none
            a.legend(fontsize=7, loc="upper right", ncol=2)
    save(fig, "whole_flight.png")
    if mission is not None and mission.origin is not None:  # a geographic mission: the map
        from gcs.track_geojson import write_map

        if flight is not None and flight["t"].size:
            flown = np.column_stack([flight["x"], flight["y"], flight["z"]])
        else:
            flown = np.column_stack([cols["x"], cols["y"], cols["z"]]) if n else np.zeros((0, 3))
        write_map(run, mission, flown)

    md = _markdown(run, summary, cols, n, events, obstacles, mission)
    out = run / "report.md"
    out.write_text(md, encoding="utf-8")
    return out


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


def _phase_spans(t: np.ndarray, phases: np.ndarray) -> list[tuple[str, float, float]]:
    """Consecutive runs of one phase as (phase, t_start, t_end)."""
    out: list[tuple[str, float, float]] = []
    start = 0
    for i in range(1, len(phases) + 1):
        if i == len(phases) or phases[i] != phases[start]:
            end = t[i] if i < len(phases) else t[-1]
            out.append((str(phases[start]), float(t[start]), float(end)))
            start = i
    return out


def _f(v: Any, fmt: str = ".3f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, list):
        return "[" + ", ".join(_f(x, fmt) for x in v) + "]"
    return format(v, fmt) if isinstance(v, int | float) else str(v)


def _markdown(
    run: Path,
    s: dict[str, Any],
    cols: dict[str, np.ndarray],
    n: int,
    events: list[dict[str, Any]],
    obstacles: list[Any],
    mission: Any,
) -> str:
    name = s.get("mission") or (mission.name if mission else run.name)
    lines = [f"# Flight report: {name}", ""]
    lines.append(f"Run directory: `{run}`")
    lines.append("")
    result = s.get("result", "unknown (no summary.json: the GCS was killed?)")
    lines.append(f"**Result: {result}** — {s.get('reason', '')}")
    lines.append("")
    lines += ["| figure | value |", "|---|---|"]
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
    if obstacles:
        lines += [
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
    per_phase = s.get("phases") or {}
    if per_phase:
        lines += [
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
    lines += ["## Plots", ""]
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
    return "\n".join(lines)


