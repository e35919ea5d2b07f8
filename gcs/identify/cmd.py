"""`gcs identify RUN_DIR_OR_TLOG...`: fit the first-order model per axis from recorded flights.
`gcs identify --fly MISSION`: fly the excitation (:mod:`gcs.engine.excitation`) first — on the
bundled sitl-mock flying the mission's vehicle (``--mock-option plant=px4`` etc.) or, with
``--connect``, on a real vehicle — then fit that flight's run directory.

Exit codes: 0 when at least one requested axis was fitted (refused axes are reported with
their reason), 1 when every requested axis was refused or the excitation flight did not
complete, 2 for bad input (unreadable tlog, nothing to identify from, bad ``--axes``, an
invalid mission or option, a mission that cannot be updated, an excitation that does not fit
the mission's limits is exit 1 with the reason).

This module is the command line only; what it does is :func:`gcs.identify.run.identify`.
"""

from __future__ import annotations

from pathlib import Path

import typer

from gcs.flight_options import check_connect
from gcs.terminal import BadInput, ExitCode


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
            None, "--connect", callback=check_connect,
            help="With --fly: pymavlink connection to the vehicle; "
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
        # lazy: the command module imports its library only when run (gcs --help stays fast)
        from .run import IdentifyRequest
        from .run import identify as run_identify

        req = IdentifyRequest(
            sources=list(sources or []), fly=fly, connect=connect, speed=speed,
            lockstep=lockstep, mock_option=list(mock_option), out=out, axes=axes, delay=delay,
            max_delay=max_delay, write=write, json_out=json_out,
        )
        try:
            code = run_identify(req)
        except BadInput as exc:
            typer.echo(str(exc), err=True)
            raise typer.Exit(int(ExitCode.BAD_INPUT)) from None
        raise typer.Exit(int(code))
