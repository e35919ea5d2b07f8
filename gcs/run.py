"""What `gcs run MISSION` does, apart from its command line: a fleet file goes to
:func:`gcs.fleet.console.fleet_command`; a mission without ``headless`` opens the terminal
station on it (:func:`gcs.station.open_station`); a headless mission is checked (options,
signing key, the whole-flight plan: :func:`gcs.plan.plan_report`, ``strict``: its warnings
too), then flown on the console (:func:`gcs.run_console.fly_on_console`).

Every refusal is a :class:`~gcs.terminal.BadInput` raised before anything is started or
armed (exit 2); a flight returns :class:`~gcs.terminal.ExitCode` OK only when it completed
within its limits over the whole flight."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcs.bundled_mock import SpawnedMock, mock_options, spawn_bundled
from gcs.fleet import is_fleet_document
from gcs.geo_origin import OriginError, load_for_flight, vehicle_source
from gcs.link import LinkError, load_signing_key
from gcs.mission import Mission, MissionError
from gcs.station import StationRequest, open_station
from gcs.terminal import BadInput, echo
from gcs.web.server import WebError

if TYPE_CHECKING:
    from gcs.plan import PlanReport
    from gcs.web.flags import WebFlags


@dataclass(frozen=True)
class RunRequest:
    """The options of `gcs run` as given (see its ``--help``): ``mission`` (a mission or fleet
    file), ``headless`` (else the terminal station), ``connect`` (vehicle URL; None: the
    bundled sitl-mock), ``out`` (run directory; None: runs/<UTC>_<mission>), ``speed``
    (vehicle time / wall time), ``signing_key`` (passphrase file), ``quiet``, ``strict``,
    ``mock_option`` (``KEY=VALUE`` items), ``lockstep``, ``web`` (the web view's flags),
    ``pull_log``, ``keep_guid_timeout``."""

    mission: Path
    web: WebFlags
    headless: bool = False
    connect: str | None = None
    out: Path | None = None
    speed: float = 1.0
    signing_key: Path | None = None
    quiet: bool = False
    strict: bool = False
    mock_option: list[str] = field(default_factory=list)
    lockstep: bool = False
    pull_log: bool = False
    keep_guid_timeout: bool = False


@dataclass(frozen=True)
class HeadlessFlight:
    """A headless flight checked and ready to fly: the mission, its plan, the run directory,
    the signing key's bytes, the bundled mock's options and the web view's options."""

    mission: Mission
    plan: PlanReport
    run_dir: Path
    key: bytes | None
    mock_opts: dict[str, Any]
    web: Any


def run(req: RunRequest) -> int:
    """`gcs run`: the exit code of the fleet, the station or the headless flight;
    :class:`BadInput` for a refused file, option or plan (nothing started)."""
    if is_fleet_document(req.mission):  # a fleet file: one session per vehicle
        return _run_fleet(req)
    m = _load(req)
    if not req.headless:
        return _open_station(req, m)
    flight = prepare_headless(req, m)
    # the bundled mock's process starts now, once every check has passed, and starts up (its
    # imports) on the other core while this process loads the engine below
    spawned = None if req.connect is not None else _spawn_mock(flight, req)
    try:
        # lazy: the engine (~1 s) only for a headless flight, once its checks have passed:
        # refused input exits 2 without it
        from gcs.run_console import fly_on_console

        return fly_on_console(flight, req, spawned)
    finally:
        if spawned is not None:  # stopped already when the flight ended; idempotent
            spawned.stop()


def _spawn_mock(flight: HeadlessFlight, req: RunRequest) -> SpawnedMock:
    """Start the bundled mock's process for ``flight`` (it exits by itself well after the
    planned flight should this process be killed)."""
    m = flight.mission
    flight_s = m.plan.track_duration_s + m.plan.hold_s + 180.0
    return spawn_bundled(
        req.mission.resolve(),
        req.speed,
        req.signing_key,
        flight.run_dir / "mock",
        flight.mock_opts,
        max_wall_s=max(300.0, 3.0 * flight_s / req.speed),
    )


def _load(req: RunRequest) -> Mission:
    """The mission as the flight places it (:func:`gcs.geo_origin.load_for_flight`: one whose
    ``[origin]`` is the vehicle's, at the origin read from ``--connect`` or at the bundled
    mock's home). BadInput for a refused file or an origin the vehicle does not tell."""
    key = None
    if req.signing_key is not None and req.connect is not None:
        try:
            key = load_signing_key(req.signing_key)
        except LinkError as exc:
            raise BadInput(f"error: {exc}") from None
    try:
        say = None if req.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
        return load_for_flight(req.mission, req.connect, _mock_opts(req), key, say=say)
    except MissionError as exc:
        raise BadInput(str(exc)) from None
    except (OriginError, ValueError) as exc:
        src = vehicle_source(req.mission)
        raise BadInput(f"{req.mission}: [origin] source = {str(src)!r}: {exc}") from None


def _web(req: RunRequest, runs_root: Path) -> Any:
    """The web view's flags checked against ``runs_root``: WebOptions or None; BadInput."""
    try:
        if not req.web.wanted():
            return None
        # lazy: the web view (gcs.web) only with --web
        from gcs.web.live import web_from_flags

        return web_from_flags(req.web, runs_root)
    except WebError as exc:
        raise BadInput(f"error: {exc}") from None


def _mock_opts(req: RunRequest) -> dict[str, Any]:
    try:
        return mock_options(list(req.mock_option))
    except ValueError as exc:
        raise BadInput(f"error: {exc}") from None


def _run_fleet(req: RunRequest) -> int:
    # lazy: the fleet's flight (engine, CasADi) only for a fleet file
    from gcs.fleet.console import FleetRequest, fleet_command

    opts = _mock_opts(req)
    web = _web(req, req.out.parent if req.out is not None else Path("runs"))
    return fleet_command(req.mission, FleetRequest(
        headless=req.headless, connect=req.connect, out=req.out, speed=req.speed,
        signing_key=req.signing_key, quiet=req.quiet, mock_options=opts, lockstep=req.lockstep,
        web=web))


def _open_station(req: RunRequest, m: Mission) -> int:
    """The terminal station on the mission; the headless-only options refused, and with
    ``strict`` the plan printed and checked first (as `gcs check --strict`)."""
    only = [
        name
        for name, given in (
            ("--out", req.out is not None),
            ("--quiet", req.quiet),
            ("--keep-guid-timeout", req.keep_guid_timeout),
            ("--lockstep", req.lockstep),
        )
        if given
    ]
    if only:
        raise BadInput(f"error: {', '.join(only)} applies to --headless only (the TUI opens "
                       "without it)")
    if req.strict:
        # lazy: rich, the planner and CasADi only with --strict (a plan made before the station)
        from gcs.check import print_plan_report

        refusal = print_plan_report(m, strict=True)
        if refusal is not None:
            raise BadInput(refusal)
    web = _web(req, Path("runs"))
    return open_station(StationRequest(req.mission, req.connect, req.signing_key, req.speed,
                                       mock_option=list(req.mock_option), web=web))


def prepare_headless(req: RunRequest, m: Mission) -> HeadlessFlight:
    """The headless flight's inputs checked, in this order: the signing key, the mock options
    (refused with ``connect``), lockstep against ``speed``, the run directory (one that
    cannot be written: ``error: --out DIR: <why>``), the whole-flight plan (its warnings
    printed on stderr; refused: BadInput ``mission refused: <phase>: <why>``), the web view."""
    key = None
    if req.signing_key is not None:
        try:
            key = load_signing_key(req.signing_key)
        except LinkError as exc:
            raise BadInput(f"error: {exc}") from None
    mock_opts = _mock_opts(req)
    if req.connect is not None and mock_opts:
        raise BadInput("error: --mock-option applies to the bundled mock only")
    if req.lockstep and req.speed != 1.0:
        raise BadInput("error: --lockstep and --speed exclude each other (lockstep runs as "
                       "fast as the CPU allows)")
    if req.lockstep and req.connect is None:
        mock_opts["lockstep"] = True
    # lazy: the planner (CasADi) and the record once the options are checked: a refused one
    # exits 2 without them
    from gcs.plan import plan_report
    from gcs.record import check_run_dir, default_run_dir

    run_dir = req.out if req.out is not None else default_run_dir(m.name)
    check_run_dir(run_dir, "--out" if req.out is not None else "run directory")
    plan = plan_report(m)
    for line in plan.warnings:
        echo(line, err=True)
    if plan.refused(req.strict):
        tag = " (--strict: warnings are errors)" if req.strict and not plan.errors else ""
        raise BadInput(f"mission refused{tag}: {plan.reason(req.strict)}")
    return HeadlessFlight(m, plan, run_dir, key, mock_opts, _web(req, run_dir.parent))
