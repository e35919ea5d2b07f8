"""The plots of `gcs report` (:func:`gcs.report.make_report`), one function per figure, each
drawn from a :class:`gcs.report.RunRecord` and saved as PNG into the run directory
(matplotlib, Agg backend). Paper frame throughout (ENU m, rad, FLU m/s); times are reference
time t (s, 0 at OFFBOARD), vehicle time in the whole-flight plot."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")  # files only, never a window
import matplotlib.pyplot as plt  # noqa: E402 - after the backend is chosen
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from gcs.record import INPUT_NAMES  # noqa: E402

if TYPE_CHECKING:
    from gcs.report import RunRecord

#: Shading colour of each flight phase in the whole-flight plot.
PHASE_COLOURS = {
    "takeoff": "C0",
    "transit": "C4",
    "tracking": "C2",
    "hold": "C7",
    "landing": "C1",
    "abort": "C3",
}


def _save(rec: RunRecord, fig: Any, name: str) -> None:
    fig.tight_layout()
    fig.savefig(rec.run / name, dpi=110)
    plt.close(fig)


def plot_trajectory(rec: RunRecord) -> None:
    """trajectory_xy.png: top-down, flown against the reference, obstacles with r_s, and the
    whole flight's path."""
    cols, n = rec.cols, rec.n
    fig, ax = plt.subplots(figsize=(6.5, 6))
    if rec.flight is not None:
        ax.plot(rec.flight["x"], rec.flight["y"], color="0.75", lw=0.8, label="whole flight")
    if n:
        ax.plot(cols["ref_x"], cols["ref_y"], "--", color="0.5", label="reference")
        ax.plot(cols["x"], cols["y"], color="C0", label="flown")
        ax.plot(cols["x"][0], cols["y"][0], "o", color="C0", ms=4)
    for i, ob in enumerate(rec.obstacles):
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
    _save(rec, fig, "trajectory_xy.png")


def plot_altitude(rec: RunRecord) -> None:
    """altitude.png: z flown against the reference, and the mission's max_altitude."""
    cols, t = rec.cols, rec.t
    fig, ax = plt.subplots(figsize=(7, 3.2))
    if rec.n:
        ax.plot(t, cols["ref_z"], "--", color="0.5", label="reference")
        ax.plot(t, cols["z"], color="C0", label="flown")
    if rec.mission is not None:
        ax.axhline(rec.mission.safety.max_altitude, color="C3", ls=":", label="max_altitude")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("z up (m)")
    ax.set_title("Altitude")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    _save(rec, fig, "altitude.png")


def plot_errors(rec: RunRecord) -> None:
    """errors.png: position error (and the mission's limit), yaw error."""
    cols, t = rec.cols, rec.t
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    if rec.n:
        a1.plot(t, cols["pos_err_m"], color="C0", label="|p_r - p|")
        a2.plot(t, cols["yaw_err_rad"], color="C1", label="yaw error")
    if rec.mission is not None:
        a1.axhline(rec.mission.safety.max_tracking_error, color="C3", ls=":", label="limit")
    a1.set_ylabel("position error (m)")
    a2.set_ylabel("yaw error (rad)")
    a2.set_xlabel("t (s)")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    a1.set_title("Tracking errors")
    _save(rec, fig, "errors.png")


def plot_inputs(rec: RunRecord) -> None:
    """inputs.png: each input sent and h(x), against ±u_max."""
    cols, t, u_max = rec.cols, rec.t, rec.u_max
    fig, axes = plt.subplots(4, 1, figsize=(7, 7), sharex=True)
    units = ("m/s", "m/s", "m/s", "rad/s")
    for i, (a, name) in enumerate(zip(axes, INPUT_NAMES, strict=True)):
        if rec.n:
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
    _save(rec, fig, "inputs.png")


def plot_lyapunov(rec: RunRecord) -> None:
    """lyapunov.png: V(t) on a log scale, the steps that fell back to h(x) marked."""
    cols, t = rec.cols, rec.t
    fig, ax = plt.subplots(figsize=(7, 3.2))
    if rec.n:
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
    _save(rec, fig, "lyapunov.png")


def plot_solve_times(rec: RunRecord) -> None:
    """solve_times.png: solve time per step, and their histogram."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(8, 3.2))
    if rec.n:
        sm = rec.cols["solve_ms"]
        a1.plot(rec.t, sm, ".", ms=2)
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
    _save(rec, fig, "solve_times.png")


def plot_whole_flight(rec: RunRecord) -> None:
    """whole_flight.png: altitude and clearance from arming to disarm, phases shaded."""
    flight = rec.flight
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    if flight is not None and flight["t"].size:
        ft, phases = flight["t"], flight["phase"]
        a1.plot(ft, flight["z"], color="k", lw=1.0, label="z (vehicle)")
        if np.any(np.isfinite(flight["clear"])):
            a2.plot(ft, flight["clear"], color="k", lw=1.0, label="nearest obstacle")
        a2.axhline(0.0, color="C3", lw=1.0, label="physical surface")
        seen: set[str] = set()
        for ph, t0, t1 in phase_spans(ft, phases):
            colour = PHASE_COLOURS.get(ph, "0.9")
            for a in (a1, a2):
                a.axvspan(t0, t1, color=colour, alpha=0.15, lw=0,
                          label=None if ph in seen or a is a2 else ph)
            seen.add(ph)
    else:
        a1.text(0.5, 0.5, "no flight.csv (not armed, or an older record)",
                transform=a1.transAxes, ha="center")
    if rec.mission is not None:
        a1.axhline(rec.mission.safety.max_altitude, color="C3", ls=":", label="max_altitude")
    a1.set_ylabel("z up (m)")
    a2.set_ylabel("clearance (m)")
    a2.set_xlabel("vehicle time (s)")
    a1.set_title("Whole flight, arming to disarm (phases shaded)")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
        if a.get_legend_handles_labels()[0]:  # a record without flight.csv has none
            a.legend(fontsize=7, loc="upper right", ncol=2)
    _save(rec, fig, "whole_flight.png")


def phase_spans(t: np.ndarray, phases: np.ndarray) -> list[tuple[str, float, float]]:
    """Consecutive runs of one phase as (phase, t_start, t_end)."""
    out: list[tuple[str, float, float]] = []
    start = 0
    for i in range(1, len(phases) + 1):
        if i == len(phases) or phases[i] != phases[start]:
            end = t[i] if i < len(phases) else t[-1]
            out.append((str(phases[start]), float(t[start]), float(end)))
            start = i
    return out


#: Every plot, in the order of :data:`gcs.report.PLOTS`.
PLOTTERS = (plot_trajectory, plot_altitude, plot_errors, plot_inputs, plot_lyapunov,
            plot_solve_times, plot_whole_flight)
