"""`gcs identify --fly MISSION`: fly the identification flight, as `gcs run` flies a mission.

Without ``--connect`` the bundled sitl-mock is started on free loopback ports flying the
mission's ``[vehicle]`` (``--mock-option plant=px4`` etc. for a vehicle that is not the model)
and stopped afterwards; with it, the vehicle at that URL. The flight itself is
:func:`gcs.engine.excitation.fly_excitation`; its run directory is then fitted by the caller.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

from rich.console import Console

import gcs.bundled_mock as bundled
from gcs.engine import SessionEvent
from gcs.engine.excitation import fly_excitation
from gcs.events import EventKind
from gcs.link import LockstepMismatch
from gcs.mission import MissionError, load_mission
from gcs.record import check_run_dir, default_run_dir
from gcs.terminal import BadInput, ExitCode, echo


def fly_identification(
    mission_path: Path,
    connect: str | None,
    speed: float,
    mock_option: list[str],
    out: Path | None,
    *,
    lockstep: bool = False,
) -> tuple[ExitCode, Path | None]:
    """Fly the excitation; (OK, run dir) when it was flown to the end, else (exit code, None)
    after printing why (BAD_INPUT: the vehicle refused lockstep at connect, FAILED: the
    flight did not complete). :class:`BadInput` for an invalid mission or option, before
    anything starts. ``lockstep``: fly on lockstep grants (docs/lockstep.md)."""
    try:
        mission = load_mission(mission_path)
    except MissionError as exc:
        raise BadInput(str(exc)) from None
    try:
        mock_opts = bundled.parse_mock_options(mock_option)
    except ValueError as exc:
        raise BadInput(f"error: {exc}") from None
    if connect is not None and mock_opts:
        raise BadInput("error: --mock-option applies to the bundled mock only")
    if lockstep and connect is None:
        mock_opts["lockstep"] = True
    run_dir = out if out is not None else default_run_dir(mission.name + "_identify")
    check_run_dir(run_dir, "--out" if out is not None else "run directory")
    console = Console(stderr=True)

    def on_event(ev: SessionEvent) -> None:
        if ev.kind in (EventKind.PHASE, EventKind.SAFETY_FALLBACK):
            return
        style = {"critical": "bold red", "warning": "yellow"}.get(ev.severity, "")
        t = f"{ev.t_vehicle_s:8.2f}" if ev.t_vehicle_s is not None else "       -"
        console.print(f"[dim]{t}[/] {ev.kind}: {ev.message}", style=style, markup=True,
                      highlight=False)

    with contextlib.ExitStack() as stack:
        if connect is None:
            try:
                mock = stack.enter_context(bundled.bundled_mock(
                    mission_path.resolve(), speed, None, run_dir / "mock", mock_opts,
                    max_wall_s=max(300.0, 3.0 * 300.0 / speed)))
            except RuntimeError as exc:
                console.print(f"error: bundled sitl-mock did not start: {exc}",
                              style="bold red")
                return ExitCode.FAILED, None
            url = mock.gcs_url
            console.print(f"bundled sitl-mock started (pid {mock.pid}, speed {speed:g}x)")
        else:
            url = connect
        try:
            res = fly_excitation(mission, url, run_dir, time_scale=speed, on_event=on_event,
                                 lockstep=lockstep)
        except LockstepMismatch as exc:  # at connect, nothing armed
            echo(f"error: {exc}", err=True)
            return ExitCode.BAD_INPUT, None
    if res.result != "completed":
        console.print(f"identification flight {res.result}: {res.reason}", style="bold red")
        console.print(f"run directory: {res.run_dir}")
        return ExitCode.FAILED, None
    console.print(f"identification flight flown: {res.run_dir}")
    return ExitCode.OK, Path(res.run_dir)
