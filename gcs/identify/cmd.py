"""`gcs identify RUN_DIR_OR_TLOG...`: fit the first-order model per axis from recorded flights.
`gcs identify --fly MISSION`: fly the excitation (:mod:`gcs.engine.excitation`) first — on the
bundled sitl-mock flying the mission's vehicle (``--mock-option plant=px4`` etc.) or, with
``--connect``, on a real vehicle — then fit that flight's run directory.

Exit codes: 0 when at least one requested axis was fitted (refused axes are reported with
their reason), 1 when every requested axis was refused or the excitation flight did not
complete, 2 for bad input (unreadable tlog, nothing to identify from, bad ``--axes``, an
invalid mission or option, a mission that cannot be updated, an excitation that does not fit
the mission's limits is exit 1 with the reason).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:  # the fit (scipy) is imported when the command runs: `gcs --help` is cheap
    from .fit import AxisFit, AxisRefused


def parse_axes(text: str) -> list[str]:
    """``"x,y,yaw"`` -> ["x", "y", "yaw"]; ValueError naming a bad axis."""
    from .fit import AXES

    axes = [a.strip() for a in text.split(",") if a.strip()]
    bad = [a for a in axes if a not in AXES]
    if bad or not axes:
        raise ValueError(f"--axes: unknown axis {bad[0] if bad else text!r} "
                         f"(choose from {', '.join(AXES)})")
    return list(dict.fromkeys(axes))


def results_json(results: dict[str, AxisFit | AxisRefused]) -> dict:
    """``{"axes": {ax: {tau_s, gain, delay_s, nrmse, r2, gain_dynamic, steady_s,
    horizon_error, horizon_s, horizon_windows}},
    "refused": {ax: reason}}``."""
    from .fit import AxisFit, AxisRefused

    def num(v: float) -> float | None:
        return v if math.isfinite(v) else None

    return {
        "axes": {ax: {k: num(v) for k, v in r.as_json().items()}
                 for ax, r in results.items() if isinstance(r, AxisFit)},
        "refused": {ax: r.reason for ax, r in results.items() if isinstance(r, AxisRefused)},
    }


def register(app: typer.Typer) -> None:
    @app.command(
        "identify", short_help="Fit the vehicle model (tau, gain, delay per axis) to flight logs."
    )
    def identify(
        sources: list[Path] = typer.Argument(
            None, metavar="[RUN_DIR_OR_TLOG...]",
            help="Run directories (their telemetry.tlog), .tlog files from any GCS, or the "
            "autopilot's own logs (PX4 ULog .ulg, ArduPilot DataFlash .bin; by content)."),
        fly: Path | None = typer.Option(
            None, "--fly", metavar="MISSION",
            help="Fly the excitation first (the mission's vehicle, limits, geofence and "
            "take-off altitude as the hover height): doublets, steps and a chirp per axis and "
            "a 20 s orbit on x and y (constant body speed and yaw rate, for the steady "
            "gain; left out if the room is too small), then fit that flight."),
        connect: str | None = typer.Option(
            None, "--connect", help="With --fly: pymavlink connection to the vehicle; "
            "default: the bundled sitl-mock."),
        speed: float = typer.Option(1.0, "--speed", min=0.01,
                                    help="With --fly: vehicle time / wall time."),
        lockstep: bool = typer.Option(
            False, "--lockstep", help="With --fly: fly in lockstep (the bundled mock, or a "
            "sitl-mock --lockstep at --connect): as fast as the CPU allows, the same fit every "
            "run (docs/lockstep.md). Excludes --speed."),
        mock_option: list[str] = typer.Option(
            [], "--mock-option", help="With --fly, bundled mock only: KEY=VALUE sitl-mock "
            "option, e.g. plant=px4, wind=0.5,0.3,0 (repeatable)."),
        out: Path | None = typer.Option(
            None, "--out", help="With --fly: run directory (default runs/<UTC>_<mission>)."),
        axes: str = typer.Option("x,y,z,yaw", "--axes", help="Axes to fit (x,y,z,yaw)."),
        delay: bool = typer.Option(False, "--delay", help="Also fit a transport delay."),
        max_delay: float = typer.Option(0.5, "--max-delay", help="Largest delay tried (s)."),
        write: Path | None = typer.Option(
            None, "--write", metavar="MISSION",
            help="Update MISSION's vehicle table on the fitted axes: tau/gain (or S/F), "
            "and delay with --delay; and the controller table's obstacle_margin, the "
            "model's position error over MISSION's horizon (largest of x, y, z)."),
        json_out: Path | None = typer.Option(None, "--json", metavar="FILE",
                                             help="Write the fit as JSON."),
    ) -> None:
        """Fit tau*v' = -v + gain*u(t - delay) per axis to the setpoints sent and the body
        velocities reported; quality by simulation on a held-out part of the data.

        tau and delay come from the changing commands; the gain, where the flight holds an
        open-loop command for >= 10 s (the excitation's orbits on x, y and yaw), is the
        steady-state one measured there ("steady s" > 0), else the dynamic fit's."""
        from rich import box
        from rich.console import Console
        from rich.table import Table

        from .data import IdentifyDataError
        from .fit import AXES, AXIS_UNITS, AxisFit, AxisRefused, fit_flights
        from .onboard import read_any
        from .write import WriteError, obstacle_margin, write_mission

        try:
            ax_list = parse_axes(axes)
        except ValueError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        if not (math.isfinite(max_delay) and 0 < max_delay <= 2.0):
            typer.echo(f"error: --max-delay: must be in (0, 2] s, got {max_delay}", err=True)
            raise typer.Exit(2)
        if fly is None and not sources:
            typer.echo("error: give RUN_DIR_OR_TLOG... or --fly MISSION", err=True)
            raise typer.Exit(2)
        if fly is not None and sources:
            typer.echo("error: --fly flies and fits its own flight: give no RUN_DIR_OR_TLOG",
                       err=True)
            raise typer.Exit(2)
        if fly is None and (connect is not None or mock_option or out is not None or lockstep):
            typer.echo("error: --connect, --mock-option, --out and --lockstep apply to --fly "
                       "only", err=True)
            raise typer.Exit(2)
        if lockstep and speed != 1.0:
            typer.echo("error: --lockstep and --speed exclude each other", err=True)
            raise typer.Exit(2)
        # the NMPC horizon the model's prediction error is measured over: the mission to be
        # written (read now, so that a broken one stops us before anything flies), else the
        # one flown, else 1 s
        horizon_s = 1.0
        horizon_mission, flag = (write, "--write") if write is not None else (fly, "--fly")
        if horizon_mission is not None:
            from gcs.mission import MissionError, load_mission

            try:
                m = load_mission(horizon_mission)
            except MissionError as exc:
                typer.echo(f"error: {flag}: {exc}", err=True)
                raise typer.Exit(2) from None
            horizon_s = m.controller.N * m.controller.delta
        if fly is not None:
            from .flight import fly_identification

            code, run_dir = fly_identification(fly, connect, speed, mock_option, out,
                                               lockstep=lockstep)
            if run_dir is None:
                raise typer.Exit(code)
            sources = [run_dir]
        try:
            flights = [read_any(p) for p in sources]
        except IdentifyDataError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        results = fit_flights(flights, ax_list, delay, max_delay, horizon_s=horizon_s)

        console = Console(markup=False)  # file paths and reasons may hold [brackets]
        for fd in flights:
            console.print(f"{fd.source}: {fd.n_setpoints} setpoints, "
                          f"{fd.duration_s:.1f} s usable in {len(fd.segments)} segment(s)")
            for note in fd.notes:
                console.print(f"note: {note}")
        # two-line headers, one space between columns: ten columns of numbers fit an
        # 80-column terminal unshortened
        table = Table(title="first-order fit per axis", box=box.SIMPLE_HEAD,
                      collapse_padding=True, pad_edge=False)
        for col in ("axis", "tau\ns", "gain", "delay\ns", "NRMSE", "R²", "samples\nfit/test",
                    "gain\ndyn", "steady\ns", "hor.\nerror"):
            table.add_column(col, no_wrap=True)
        for ax, r in results.items():
            if isinstance(r, AxisFit):
                table.add_row(ax, f"{r.tau_s:.4f}", f"{r.gain:.4f}",
                              f"{r.delay_s:.3f}" if delay else "-", f"{r.nrmse:.4f}",
                              f"{r.r2:.4f}", f"{r.n_train}/{r.n_test}",
                              f"{r.gain_dynamic:.4f}", f"{r.steady_s:.1f}",
                              f"{r.horizon_error:.3f}")
            else:
                table.add_row(ax, "refused", "-", "-", "-", "-", "-", "-", "-", "-")
        console.print(table)
        console.print(f"NRMSE, R²: the model simulated on the held-out part; hor. error (horizon): "
                      f"p95 of its position error over {horizon_s:g} s windows (m; rad on yaw)")
        for ax, r in results.items():
            if isinstance(r, AxisRefused):
                console.print(f"{ax} refused: {r.reason}", highlight=False)
        fitted = {ax: r for ax, r in results.items() if isinstance(r, AxisFit)}
        if fitted:
            units = ", ".join(f"{ax} {AXIS_UNITS[AXES.index(ax)]}" for ax in fitted)
            console.print(f"(inputs/outputs: {units})")
        if json_out is not None:
            json_out.write_text(json.dumps(results_json(results), indent=2) + "\n",
                                encoding="utf-8")
        if write is not None:
            if not fitted:
                typer.echo(f"error: --write: no fitted axis; {write} left unchanged", err=True)
                raise typer.Exit(1)
            try:
                write_mission(write, fitted, delay)
            except WriteError as exc:
                typer.echo(f"error: --write: {exc}", err=True)
                raise typer.Exit(2) from None
            console.print(f"updated [vehicle] of {write}: axes {', '.join(fitted)}")
            margin = obstacle_margin(fitted)
            if margin is not None:
                console.print(f"updated [controller] obstacle_margin of {write}: {margin:.3g} m "
                              f"(the model's horizon error; r_s of every obstacle widened by it)")
        raise typer.Exit(0 if fitted else 1)
