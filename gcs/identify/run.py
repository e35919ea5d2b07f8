"""What `gcs identify` does, apart from its command line, in its phases: the request checked
(:func:`check_request`), the NMPC horizon the model's prediction error is measured over (the
mission to be written, else the one flown, else 1 s), the excitation flown with ``--fly``
(:func:`gcs.identify.flight.fly_identification`), the flights read (tlog, ULog, DataFlash:
:func:`gcs.identify.onboard.read_any`) and fitted (:func:`gcs.identify.fit.fit_flights`), the
fit printed, then written (``--json``, ``--write``: :mod:`gcs.identify.write`).

:func:`identify` returns OK when at least one requested axis was fitted, FAILED when every one
was refused or the excitation flight did not complete, and raises
:class:`~gcs.terminal.BadInput` for bad input (before anything flies where it can be known)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from rich import box
from rich.console import Console
from rich.table import Table

from gcs.terminal import BadInput, ExitCode, echo

from .data import FlightData, IdentifyDataError
from .fit import AXES, AXIS_UNITS, AxisFit, AxisRefused, fit_flights
from .onboard import read_any


@dataclass(frozen=True)
class IdentifyRequest:
    """The options of `gcs identify` as given (see its ``--help``): ``sources`` (run
    directories or logs) or ``fly`` (a mission: fly the excitation first, with ``connect``,
    ``speed``, ``lockstep``, ``mock_option``, ``out``); ``axes`` (``"x,y,z,yaw"``), ``delay``
    and ``max_delay`` (s) for the fit; ``write`` (a mission to update), ``json_out``."""

    sources: list[Path] = field(default_factory=list)
    fly: Path | None = None
    connect: str | None = None
    speed: float = 1.0
    lockstep: bool = False
    mock_option: list[str] = field(default_factory=list)
    out: Path | None = None
    axes: str = "x,y,z,yaw"
    delay: bool = False
    max_delay: float = 0.5
    write: Path | None = None
    json_out: Path | None = None


def parse_axes(text: str) -> list[str]:
    """``"x,y,yaw"`` -> ["x", "y", "yaw"]; ValueError naming a bad axis."""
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
    def num(v: float) -> float | None:
        return v if math.isfinite(v) else None

    return {
        "axes": {ax: {k: num(v) for k, v in r.as_json().items()}
                 for ax, r in results.items() if isinstance(r, AxisFit)},
        "refused": {ax: r.reason for ax, r in results.items() if isinstance(r, AxisRefused)},
    }


def check_request(req: IdentifyRequest) -> list[str]:
    """The axes to fit; :class:`BadInput` for bad ``axes`` or ``max_delay``, no source (or
    both sources and ``fly``), ``--fly``-only options without it, lockstep with a speed."""
    try:
        ax_list = parse_axes(req.axes)
    except ValueError as exc:
        raise BadInput(f"error: {exc}") from None
    if not (math.isfinite(req.max_delay) and 0 < req.max_delay <= 2.0):
        raise BadInput(f"error: --max-delay: must be in (0, 2] s, got {req.max_delay}")
    if req.fly is None and not req.sources:
        raise BadInput("error: give RUN_DIR_OR_TLOG... or --fly MISSION")
    if req.fly is not None and req.sources:
        raise BadInput("error: --fly flies and fits its own flight: give no RUN_DIR_OR_TLOG")
    if req.fly is None and (req.connect is not None or req.mock_option or req.out is not None
                            or req.lockstep):
        raise BadInput("error: --connect, --mock-option, --out and --lockstep apply to --fly "
                       "only")
    if req.lockstep and req.speed != 1.0:
        raise BadInput("error: --lockstep and --speed exclude each other")
    return ax_list


def horizon_s(req: IdentifyRequest) -> float:
    """The NMPC horizon (s) the model's prediction error is measured over: that of the mission
    to be written (read now, so that a broken one stops us before anything flies), else of the
    one flown, else 1 s. :class:`BadInput` for a mission that cannot be read."""
    horizon_mission, flag = (req.write, "--write") if req.write is not None else (req.fly, "--fly")
    if horizon_mission is None:
        return 1.0
    # lazy: pydantic (gcs.mission) only with --write or --fly; a fit of recorded flights needs none
    from gcs.mission import MissionError, load_mission

    try:
        m = load_mission(horizon_mission)
    except MissionError as exc:
        raise BadInput(f"error: {flag}: {exc}") from None
    return m.controller.N * m.controller.delta


def identify(req: IdentifyRequest) -> ExitCode:
    """`gcs identify`: check, fly (``req.fly``), read, fit, print, write; see the module."""
    ax_list = check_request(req)
    horizon = horizon_s(req)
    sources = list(req.sources)
    if req.fly is not None:
        # lazy: the engine and the link (pymavlink) only with --fly
        from .flight import fly_identification

        code, run_dir = fly_identification(req.fly, req.connect, req.speed, req.mock_option,
                                           req.out, lockstep=req.lockstep)
        if run_dir is None:
            return code
        sources = [run_dir]
    try:
        flights = [read_any(p) for p in sources]
    except IdentifyDataError as exc:
        raise BadInput(f"error: {exc}") from None
    results = fit_flights(flights, ax_list, req.delay, req.max_delay, horizon_s=horizon)
    print_fit(flights, results, req.delay, horizon)
    if req.json_out is not None:
        req.json_out.write_text(json.dumps(results_json(results), indent=2) + "\n",
                                encoding="utf-8")
    fitted = {ax: r for ax, r in results.items() if isinstance(r, AxisFit)}
    if req.write is not None:
        return write_fit(req.write, fitted, req.delay)
    return ExitCode.OK if fitted else ExitCode.FAILED


def print_fit(flights: list[FlightData], results: dict[str, AxisFit | AxisRefused],
              delay: bool, horizon_s: float) -> None:
    """The flights read (their notes), the fit per axis as a table, what its columns mean,
    each refused axis with its reason, the units."""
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
    fitted = [ax for ax, r in results.items() if isinstance(r, AxisFit)]
    if fitted:
        units = ", ".join(f"{ax} {AXIS_UNITS[AXES.index(ax)]}" for ax in fitted)
        console.print(f"(inputs/outputs: {units})")


def write_fit(mission: Path, fitted: dict[str, AxisFit], delay: bool) -> ExitCode:
    """``--write``: the fitted axes into ``mission``'s [vehicle] (and the model's horizon
    error as [controller] obstacle_margin), said on stdout; FAILED (said on stderr, the file
    unchanged) with no fitted axis; :class:`BadInput` if the file cannot be updated."""
    # lazy: tomlkit and pydantic (gcs.mission) only with --write
    from .write import WriteError, obstacle_margin, write_mission

    if not fitted:
        echo(f"error: --write: no fitted axis; {mission} left unchanged", err=True)
        return ExitCode.FAILED
    try:
        write_mission(mission, fitted, delay)
    except WriteError as exc:
        raise BadInput(f"error: --write: {exc}") from None

    console = Console(markup=False)
    console.print(f"updated [vehicle] of {mission}: axes {', '.join(fitted)}")
    margin = obstacle_margin(fitted)
    if margin is not None:
        console.print(f"updated [controller] obstacle_margin of {mission}: {margin:.3g} m "
                      f"(the model's horizon error; r_s of every obstacle widened by it)")
    return ExitCode.OK
