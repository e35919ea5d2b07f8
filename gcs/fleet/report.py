"""`gcs report FLEET_RUN_DIR`: every vehicle on one top view (shared ENU frame) with the
references, shared obstacles and their r_s circles, and separation circles; a per-vehicle
report in each subdirectory; ``report.md`` with the fleet's separation table.

Separation circles: for every pair, at its closest approach (from the tlogs), both vehicles
are drawn with a circle of radius min_separation / 2 around each; the circles overlap
exactly when the pair was closer than the limit."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from gcs.fleet.schema import Fleet, load_fleet
from gcs.fleet.separation import pairwise_min
from gcs.fleet.tracks import fleet_tracks
from gcs.mission import MissionError
from gcs.report import ReportError, make_report


def is_fleet_run(run_dir: str | Path) -> bool:
    """A fleet run directory holds fleet.toml (written by ``gcs run FLEET``)."""
    return (Path(run_dir) / "fleet.toml").exists()


def make_fleet_report(run_dir: str | Path) -> Path:
    """Write fleet_top_view.png, every vehicle's own report and report.md; returns the
    report.md path. Raises ReportError (gcs.report) when the directory is unusable."""
    run = Path(run_dir)
    try:
        fleet = load_fleet(run / "fleet.toml")
    except MissionError as exc:
        raise ReportError(f"{run}: fleet.toml: {exc}") from None
    summary: dict[str, Any] = {}
    if (run / "summary.json").exists():
        summary = json.loads((run / "summary.json").read_text(encoding="utf-8"))
    tracks = fleet_tracks(fleet, run)
    closest = pairwise_min(tracks)
    _plot_top_view(fleet, tracks, closest, run / "fleet_top_view.png")
    for v in fleet.vehicles:
        if (run / v.name / "control.csv").exists():
            make_report(run / v.name)
    out = run / "report.md"
    out.write_text(_markdown(fleet, summary, closest), encoding="utf-8")
    return out


def _plot_top_view(fleet: Fleet, tracks: dict[str, tuple[np.ndarray, np.ndarray]],
                   closest: dict[str, tuple[float, float]], path: Path) -> None:
    """Every vehicle's reference (dashed), flown track and home, the shared obstacles with
    r_s, and each pair's separation circles at its closest approach, saved as PNG."""
    import matplotlib  # lazy: matplotlib (heavy) only when the figure is drawn

    matplotlib.use("Agg")
    # lazy: after matplotlib.use("Agg"), a headless backend
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, ax = plt.subplots(figsize=(7.5, 7))
    ts = np.linspace(0.0, fleet.track_duration_s, 600)
    for i, v in enumerate(fleet.vehicles):
        c = colours[i % len(colours)]
        ref = v.reference_positions(ts)
        ax.plot(ref[:, 0], ref[:, 1], "--", color=c, lw=1, alpha=0.7)
        t, p = tracks[v.name]
        if len(t):
            ax.plot(p[:, 0], p[:, 1], "-", color=c, lw=1.6, label=f"{v.name} (sysid {v.sysid})")
        ax.plot(v.home[0], v.home[1], "s", color=c, ms=6)
    for ob in fleet.obstacles:
        ax.add_patch(Circle(ob.center[:2], ob.radius, color="k", alpha=0.6))
        ax.add_patch(Circle(ob.center[:2], ob.safety_radius, fill=False, ls=":", color="k"))
    half = fleet.min_separation / 2.0
    for key, (d, when) in closest.items():
        if not np.isfinite(d):
            continue
        a, b = key.split("-", 1)
        for name in (a, b):
            t, p = tracks[name]
            k = int(np.argmin(np.abs(t - when)))
            i = [v.name for v in fleet.vehicles].index(name)
            ax.add_patch(
                Circle(p[k, :2], half, fill=False, color=colours[i % len(colours)],
                       ls="-" if d >= fleet.min_separation else "-.", lw=1.0)
            )
        ta, pa = tracks[a]
        ka = int(np.argmin(np.abs(ta - when)))
        ax.annotate(f"{key} {d:.2f} m", pa[ka, :2], fontsize=7, xytext=(4, 4),
                    textcoords="offset points")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x east (m, fleet frame)")
    ax.set_ylabel("y north (m)")
    ax.set_title(
        f"{fleet.name}: flown (solid), references (dashed), homes (squares); circles r = "
        f"{half:g} m at each pair's closest approach",
        fontsize=8,
    )
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _markdown(fleet: Fleet, summary: dict[str, Any],
              closest: dict[str, tuple[float, float]]) -> str:
    """report.md: the result, the top view, the separation per pair, a row per vehicle
    (linked to its own report), the breaches."""
    lines = [
        f"# Fleet {fleet.name}",
        "",
        f"Result: {summary.get('result', '?')} ({summary.get('reason', '')}). Limit "
        f"{fleet.min_separation:g} m, r_s {fleet.separation_radius:g} m, cross-vehicle term "
        f"{'on' if fleet.avoidance else 'off'}.",
        "",
        "![top view](fleet_top_view.png)",
        "",
        "| pair | min separation m (tlogs) | |",
        "|---|---|---|",
    ]
    for key, (d, _) in closest.items():
        ok = "ok" if d >= fleet.min_separation else "**below the limit**"
        lines.append(f"| {key} | {d:.3f} | {ok} |")
    lines += ["", "| vehicle | result | RMSE m | solve median ms | p99 ms | missed periods | "
              "guarded commands |", "|---|---|---|---|---|---|---|"]
    guarded = summary.get("guarded_steps") or {}
    for name, vs in (summary.get("vehicles") or {}).items():
        lines.append(
            f"| [{name}]({name}/report.md) | {vs.get('result')} | {_num(vs.get('rmse_m'), 3)} | "
            f"{_num(vs.get('solve_ms_median'), 2)} | {_num(vs.get('solve_ms_p99'), 2)} | "
            f"{vs.get('missed_periods')} | {guarded.get(name, '-')} |"
        )
    breaches = summary.get("breaches") or []
    lines += ["", f"Breaches: {len(breaches)}"]
    lines += [f"- {b['pair']} {b['distance_m']} m at fleet t = {b['t_fleet_s']} s: "
              f"{b['action']}" for b in breaches]
    return "\n".join(lines) + "\n"


def _num(value: object, digits: int) -> str:
    """A summary's number rounded for a table, '-' when absent."""
    return f"{value:.{digits}f}" if isinstance(value, int | float) else "-"
