"""`gcs identify --fly MISSION`: fly the identification flight, as `gcs run` flies a mission.

Without ``--connect`` the bundled sitl-mock is started on free loopback ports flying the
mission's ``[vehicle]`` (``--mock-option plant=px4`` etc. for a vehicle that is not the model)
and stopped afterwards; with it, the vehicle at that URL. The flight itself is
:func:`gcs.engine.excitation.fly_excitation`; its run directory is then fitted by the caller.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import typer


def fly_identification(
    mission_path: Path,
    connect: str | None,
    speed: float,
    mock_option: list[str],
    out: Path | None,
    *,
    lockstep: bool = False,
) -> tuple[int, Path | None]:
    """Fly the excitation; (0, run dir) when it was flown to the end, else (exit code, None)
    after printing why (2: invalid mission/option or a lockstep mismatch, 1: the flight did
    not complete). ``lockstep``: fly on lockstep grants (docs/lockstep.md)."""
    from rich.console import Console

    from gcs.bundled_mock import bundled_mock, parse_mock_options
    from gcs.engine import SessionEvent
    from gcs.engine.excitation import fly_excitation
    from gcs.link import LockstepMismatch
    from gcs.mission import MissionError, load_mission
    from gcs.record import default_run_dir

    try:
        mission = load_mission(mission_path)
    except MissionError as exc:
        typer.echo(str(exc), err=True)
        return 2, None
    try:
        mock_opts = parse_mock_options(mock_option)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        return 2, None
    if connect is not None and mock_opts:
        typer.echo("error: --mock-option applies to the bundled mock only", err=True)
        return 2, None
    if lockstep and connect is None:
        mock_opts["lockstep"] = True
    run_dir = out if out is not None else default_run_dir(mission.name + "_identify")
    console = Console(stderr=True)

    def on_event(ev: SessionEvent) -> None:
        if ev.kind in ("phase", "safety.fallback"):
            return
        style = {"critical": "bold red", "warning": "yellow"}.get(ev.severity, "")
        t = f"{ev.t_vehicle_s:8.2f}" if ev.t_vehicle_s is not None else "       -"
        console.print(f"[dim]{t}[/] {ev.kind}: {ev.message}", style=style, markup=True,
                      highlight=False)

    with contextlib.ExitStack() as stack:
        if connect is None:
            try:
                mock = stack.enter_context(bundled_mock(
                    mission_path.resolve(), speed, None, run_dir / "mock", mock_opts,
                    max_wall_s=max(300.0, 3.0 * 300.0 / speed)))
            except RuntimeError as exc:
                console.print(f"error: bundled sitl-mock did not start: {exc}",
                              style="bold red")
                return 1, None
            url = mock.gcs_url
            console.print(f"bundled sitl-mock started (pid {mock.pid}, speed {speed:g}x)")
        else:
            url = connect
        try:
            res = fly_excitation(mission, url, run_dir, time_scale=speed, on_event=on_event,
                                 lockstep=lockstep)
        except LockstepMismatch as exc:  # at connect, nothing armed
            typer.echo(f"error: {exc}", err=True)
            return 2, None
    if res.result != "completed":
        console.print(f"identification flight {res.result}: {res.reason}", style="bold red")
        console.print(f"run directory: {res.run_dir}")
        return 1, None
    console.print(f"identification flight flown: {res.run_dir}")
    return 0, Path(res.run_dir)
