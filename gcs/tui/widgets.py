"""Panels of the ground station. Each has ``show(view, ...)``; none keeps vehicle state itself.

Frames: ENU metres from home (x east, y north, z up); see :mod:`gcs.tui.view`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from rich.console import RenderableType
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text
from textual.widget import Widget
from textual.widgets import RichLog
from textual_plotext import PlotextPlot

from gcs.tui.view import (
    INPUT_AXES,
    FlightHistory,
    FlightView,
    UiEvent,
    circle_xy,
    equal_aspect_limits,
    fmt,
    fmt_vec,
    thin,
)

_LINK_STYLE = {
    "connected": "bold green",
    "connecting": "yellow",
    "lost": "bold red reverse",
    "disconnected": "dim",
}


class Panel(Widget):
    """A text panel whose content is replaced wholesale on each poll.

    Unlike ``Static.update`` (which asks for a new layout of the whole screen every time),
    :meth:`set` only repaints this widget: panel heights are fixed in app.tcss. This keeps the
    UI thread's share of the GIL small (the control loop is a thread of the same process).
    """

    DEFAULT_CSS = "Panel { height: auto; }"

    def __init__(self, *, id: str | None = None, classes: str | None = None) -> None:  # noqa: A002
        super().__init__(id=id, classes=classes)
        self._content: RenderableType = Text("")

    @property
    def content(self) -> RenderableType:
        """What the panel shows now (a Rich renderable)."""
        return self._content

    def set(self, content: RenderableType) -> None:
        self._content = content
        self.refresh()

    def render(self) -> RenderableType:
        return self._content


def _kv_table() -> Table:
    t = Table.grid(padding=(0, 1))
    t.add_column(style="dim", no_wrap=True, min_width=9)
    t.add_column(no_wrap=True, overflow="ellipsis")
    return t


class StatusPanel(Panel):
    """Link and vehicle: link, heartbeat age, autopilot and its modes (external control,
    Hold, land), mode, armed, landed, battery,
    position (ENU m), velocity (ENU m/s), yaw (deg CCW from east), vehicle time (s)."""

    def show(self, v: FlightView) -> None:
        t = _kv_table()
        link = Text(v.link.upper(), style=_LINK_STYLE.get(v.link, ""))
        if v.url:
            link.append(f"  {v.url}", style="dim")
        t.add_row("link", link)
        hb = fmt(v.heartbeat_age_s, ".1f", "s")
        hb_style = "red" if (v.heartbeat_age_s or 0.0) > 1.5 else ""
        t.add_row("heartbeat", Text(f"{hb} ago" if hb != "-" else "-", style=hb_style))
        ap = Text(v.autopilot, no_wrap=True, overflow="ellipsis")  # one line: the panel
        if v.modes != "-":  # has a fixed height
            ap.append(f"  {v.modes}", style="dim")
        t.add_row("autopilot", ap)
        t.add_row("mode", Text(v.mode, style="bold cyan"))
        t.add_row(
            "armed",
            Text("ARMED", style="bold red") if v.armed else Text("disarmed", style="green"),
        )
        t.add_row("landed", v.landed)
        batt = "-"
        if v.battery_v is not None:
            batt = f"{v.battery_v:.2f} V"
            if v.battery_pct is not None:
                batt += f"  {v.battery_pct:.0f} %"
        t.add_row("battery", batt)
        t.add_row("pos ENU", f"{fmt_vec(v.position)} m")
        t.add_row("vel ENU", f"{fmt_vec(v.velocity)} m/s")
        t.add_row("yaw", fmt(v.yaw_deg, "+.1f", "deg"))
        t.add_row("time", fmt(v.vehicle_time_s, ".1f", "s"))
        self.set(t)


class MissionPanel(Panel):
    """Mission name, phase, progress bar, elapsed/remaining time (s), preflight verdict."""

    def show(
        self, v: FlightView, name: str, preflight: str, preflight_ok: bool | None, hint: str = ""
    ) -> None:
        t = _kv_table()
        t.add_row("mission", Text(name, style="bold"))
        t.add_row("phase", Text(v.phase.upper(), style="bold magenta"))
        frac = min(max(v.progress, 0.0), 1.0)
        bar = Table.grid(padding=(0, 1))
        bar.add_row(ProgressBar(total=1.0, completed=frac, width=22), f"{100 * frac:3.0f} %")
        t.add_row("progress", bar)
        t.add_row(
            "elapsed", f"{fmt(v.elapsed_s, '.1f', 's')}  remaining {fmt(v.remaining_s, '.1f', 's')}"
        )
        style = {True: "green", False: "bold red", None: "dim"}[preflight_ok]
        t.add_row("preflight", Text(preflight, style=style))
        t.add_row("next", Text(hint, style="bold yellow"))
        self.set(t)


class InputBars(Panel):
    """One bar per input axis: |u_i| against u_max_i (red when at the bound)."""

    BAR_WIDTH = 18

    def show(self, v: FlightView) -> None:
        t = Table.grid(padding=(0, 1))
        t.add_column(no_wrap=True, style="bold")
        t.add_column(no_wrap=True)
        t.add_column(no_wrap=True, justify="right")
        u_max = v.u_max if v.u_max is not None else np.ones(4)
        stale = v.u is not None and not v.streaming
        for i, (label, unit) in enumerate(INPUT_AXES):
            ui = None if v.u is None else float(v.u[i])
            frac = 0.0 if ui is None else min(abs(ui) / float(u_max[i]), 1.0)
            n = int(round(frac * self.BAR_WIDTH))
            style = "red" if frac >= 0.98 else ("yellow" if frac >= 0.8 else "green")
            if stale:
                style = "dim " + style
            bar = Text("█" * n, style=style)
            bar.append("░" * (self.BAR_WIDTH - n), style="dim")
            val = "-" if ui is None else f"{ui:+.2f}"
            t.add_row(label, bar, f"{val:>6} / {float(u_max[i]):.2f} {unit}")
        self.border_subtitle = "last sent · not streaming" if stale else ""
        self.set(t)


class HealthPanel(Panel):
    """Controller health: solve time median/p99 (ms), iterations, fallbacks, V (and the
    disturbance observer's wind estimate, ENU m/s, when it is on), margin, missed control
    periods, safety event counts."""

    def show(self, v: FlightView) -> None:
        t = _kv_table()
        t.add_row(
            "solve", f"median {fmt(v.solve_ms_median, '.2f')}  p99 {fmt(v.solve_ms_p99, '.2f')} ms"
        )
        t.add_row(
            "steps", f"{v.steps}   iterations {v.iterations if v.iterations is not None else '-'}"
        )
        t.add_row("fallbacks", Text(str(v.fallbacks), style="bold red" if v.fallbacks else ""))
        vrow = fmt(v.lyapunov_v, ".4f")
        if v.wind_estimate is not None:  # the disturbance observer's estimate (ENU m/s)
            vrow += f"   wind est {fmt_vec(v.wind_estimate, '+.2f')} m/s"
        t.add_row("V", vrow)
        margin_style = "" if v.margin is None or v.margin >= -1e-9 else "bold red"
        t.add_row("margin", Text(fmt(v.margin, "+.4f"), style=margin_style))
        missed = Text(str(v.missed_periods), style="bold red reverse" if v.missed_periods else "")
        if v.missed_periods:
            missed.append("  control loop missed periods!", style="bold red")
        t.add_row("missed", missed)
        if v.safety_counts:
            counts = ", ".join(f"{k} {n}" for k, n in sorted(v.safety_counts.items()))
            t.add_row("safety", Text(counts, style="yellow"))
        else:
            t.add_row("safety", Text("no events", style="dim"))
        self.set(t)


class EventLog(RichLog):
    """STATUSTEXT, safety events, mode changes and operator actions, newest at the bottom."""

    _STYLE = {"info": "", "warning": "yellow", "critical": "bold red"}

    def add(self, ev: UiEvent) -> None:
        line = Text()
        line.append(f"{ev.t:7.1f} " if ev.t is not None else "    -   ", style="dim")
        line.append(f"{ev.source:<9} ", style="cyan")
        line.append(ev.text, style=self._STYLE.get(ev.severity, ""))
        self.write(line)


class TopDownPlot(PlotextPlot):
    """Top-down view (x east, y north, m): reference, flown path, NMPC predicted horizon,
    obstacles (radius solid, r_s dotted) and the vehicle."""

    MAX_POINTS = 400  # flown-path points drawn (older ones thinned)

    def show(
        self,
        ref_path: np.ndarray | None,
        history: FlightHistory,
        view: FlightView,
        obstacles: Sequence,
    ) -> None:
        plt = self.plt
        plt.clear_data()
        plt.clear_figure()
        plt.title("top view (x east, y north) m")
        xs: list[float] = [0.0]
        ys: list[float] = [0.0]
        if ref_path is not None and len(ref_path):
            plt.plot(
                ref_path[:, 0].tolist(),
                ref_path[:, 1].tolist(),
                marker="braille",
                color="gray",
                label="reference",
            )
            xs += ref_path[:, 0].tolist()
            ys += ref_path[:, 1].tolist()
        for ob in obstacles:
            c = np.asarray(ob.center, float)
            cx, cy = circle_xy(c, float(ob.radius))
            plt.plot(cx, cy, marker="braille", color="red")
            sx, sy = circle_xy(c, float(ob.safety_radius))
            plt.scatter(sx[::2], sy[::2], marker="dot", color="orange")
            xs += sx
            ys += sy
        if len(history):
            pts = thin(list(history.pos), self.MAX_POINTS)
            px = [p[0] for p in pts]
            py = [p[1] for p in pts]
            plt.plot(px, py, marker="braille", color="cyan", label="flown")
            xs += px
            ys += py
        if view.predicted is not None and len(view.predicted):
            pr = np.asarray(view.predicted)
            plt.plot(
                pr[:, 0].tolist(),
                pr[:, 1].tolist(),
                marker="braille",
                color="magenta",
                label="horizon",
            )
        if view.position is not None:
            p = view.position
            if view.yaw_deg is not None:  # heading tick, 0.4 m, under the marker
                a = math.radians(view.yaw_deg)
                plt.plot(
                    [float(p[0]), float(p[0]) + 0.4 * math.cos(a)],
                    [float(p[1]), float(p[1]) + 0.4 * math.sin(a)],
                    marker="braille",
                    color="yellow",
                )
            plt.scatter([float(p[0])], [float(p[1])], marker="@", color="yellow")
        w, h = max(self.size.width - 8, 10), max(self.size.height - 4, 5)
        (x0, x1), (y0, y1) = equal_aspect_limits(np.array(xs), np.array(ys), w, h)
        plt.xlim(x0, x1)
        plt.ylim(y0, y1)
        self.refresh()


class AltitudePlot(PlotextPlot):
    """Altitude z (m, up) over vehicle time (s): flown and reference."""

    MAX_POINTS = 400

    def show(self, history: FlightHistory, window_s: float = 60.0) -> None:
        plt = self.plt
        plt.clear_data()
        plt.clear_figure()
        plt.title("altitude z (m) over time (s)")
        if len(history):
            t = list(history.t)
            t_end = t[-1]
            keep = thin([i for i, ti in enumerate(t) if ti >= t_end - window_s], self.MAX_POINTS)
            ts = [t[i] for i in keep]
            zs = [history.pos[i][2] for i in keep]
            rz = [(t[i], history.ref_z[i]) for i in keep if history.ref_z[i] is not None]
            if rz:
                plt.plot(
                    [a for a, _ in rz],
                    [b for _, b in rz],
                    marker="braille",
                    color="gray",
                    label="reference",
                )
            plt.plot(ts, zs, marker="braille", color="cyan", label="flown")
            lo = min(min(zs), min((b for _, b in rz), default=0.0), 0.0)
            hi = max(max(zs), max((b for _, b in rz), default=0.0), 0.5)
            plt.ylim(lo - 0.1, hi + 0.2)
        else:
            plt.ylim(0.0, 2.0)
        self.refresh()
