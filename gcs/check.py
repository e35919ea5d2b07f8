"""What `gcs check MISSION` prints, apart from its command line: the mission read (with a
stand-in ``--origin`` for a geographic one), its preflight numbers (the NMPC and its solver
back-end, Lemma 1's bounds, Theorem 1's condition), the autopilots' notes, the whole-flight
plan and the reference's feasibility (:func:`gcs.plan.plan_report`), and with ``connect`` the
vehicle's offboard parameters against the mission. Nothing is flown. A fleet file goes to
:func:`gcs.fleet.check_fleet`. `gcs run --strict` prints the same plan report first."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gcs.autopilot import registered
from gcs.fleet import check_fleet, is_fleet_document
from gcs.geo_origin import describe_origin, parse_origin_arg
from gcs.mission import MissionError, load_mission
from gcs.params.offboard import Dialect, Verdict
from gcs.params.preflight import vehicle_checks
from gcs.params.wire import MAV_AUTOPILOT_ARDUPILOTMEGA
from gcs.terminal import BadInput, ExitCode, echo

if TYPE_CHECKING:
    from rich.console import Console

    from gcs.engine.preflight import MissionNumbers
    from gcs.mission import Mission


def check(path: Path, strict: bool = False, origin: str = "", connect: str = "") -> ExitCode:
    """`gcs check`: OK when the mission (or fleet) is valid and its plan accepted (``strict``:
    no warning either; ``connect``: the vehicle's parameters too), BAD_INPUT when refused
    (the first reason on stderr); :class:`BadInput` when the file, ``origin`` (``LAT,LON,ALT``)
    or the vehicle at ``connect`` cannot be read."""
    if is_fleet_document(path):  # a fleet file (top-level [fleet] / [[vehicles]])
        return check_fleet(path, strict)
    m = _load(path, origin)
    _print_numbers(m)
    print_autopilot_notes()
    refusals = [print_plan_report(m, strict)]
    if refusals[0] is not None:
        echo(refusals[0], err=True)
    if connect:
        refusals.append(print_vehicle_param_checks(m, connect))
    if any(r is not None for r in refusals):
        return ExitCode.BAD_INPUT
    from rich.console import Console  # lazy: see print_plan_report

    Console(soft_wrap=True).print("[green]mission valid[/]")
    return ExitCode.OK


def _load(path: Path, origin: str) -> Mission:
    try:
        return load_mission(path, parse_origin_arg(origin) if origin else None)
    except (MissionError, ValueError) as exc:  # ValueError: a bad --origin
        raise BadInput(f"invalid mission: {exc}") from None


def _print_numbers(m: Mission) -> None:
    """The mission, its NMPC and back-end, u_max, the origin, then Theorem 1's numbers."""
    # lazy: see print_plan_report
    from rich.console import Console

    from gcs.engine.preflight import mission_numbers

    console = Console(soft_wrap=True)  # no hard breaks: the terminal wraps
    nums = mission_numbers(m)
    cfg = m.controller
    constraint = (
        f"on ({cfg.constraint_near_obstacles} near obstacles, {cfg.infeasible_constraint} "
        "when infeasible)"
        if cfg.stability_constraint
        else "off"
    )
    console.print(f"[bold]{m.name}[/]: {m.description}")
    console.print(
        f"trajectory {m.trajectory_type}, tracking {m.plan.track_duration_s:.1f} s, "
        f"hold {m.plan.hold_s:.1f} s, land {m.plan.land}; {len(m.obstacles)} obstacle(s)"
    )
    console.print(
        f"NMPC: N={cfg.N}, delta={cfg.delta * 1000:.0f} ms "
        f"(horizon {cfg.N * cfg.delta:.2f} s), solver {cfg.solver}, "
        f"stability constraint {constraint}, "
        f"obstacle cost {'on' if cfg.obstacle_cost else 'off'}"
        + (f" (every r_s widened by obstacle_margin {cfg.obstacle_margin:g} m)"
           if cfg.obstacle_cost and cfg.obstacle_margin > 0 and m.obstacles else "")
    )
    print_nmpc_backend(m)
    console.print(
        f"u_max = {np.round(m.vehicle.model.u_max, 3).tolist()} (m/s, m/s, m/s, rad/s)"
    )
    for line in describe_origin(m):
        console.print(line, markup=False)
    _print_theorem(nums, console)


def _print_theorem(nums: MissionNumbers, console: Console) -> None:
    """Lemma 1's bounds, the start error and h(x0), Theorem 1's condition (2) term by term."""
    from rich.table import Table  # lazy: see print_plan_report

    b = nums.bounds
    console.print(
        f"Lemma 1 bounds: sup|eta_r| {b.eta_sup:.3f}, sup|eta_r_dot| {b.eta_dot_sup:.3f}, "
        f"sup|eta_r_ddot| {b.eta_ddot_sup:.3f}"
    )
    console.print(
        f"start: {nums.start_error_m:.2f} m from the reference; "
        f"|h(x0)|_inf = {np.max(np.abs(nums.h0)):.3f}"
    )
    t = nums.theorem
    table = Table(title="Theorem 1, condition (2)")
    for k in ("term", "value"):
        table.add_column(k)
    for k, v in t.terms.items():
        table.add_row(k, f"{v:.4f}")
    table.add_row("lhs (as written)", f"{t.lhs:.4f}")
    table.add_row("lhs (|1-alpha1^2|)", f"{t.conservative_lhs:.4f}")
    table.add_row("u_max (min axis)", f"{t.u_max:.4f}")
    console.print(table)
    console.print(t.describe())
    if not t.satisfied:
        console.print(
            "[yellow]The recursive-feasibility guarantee does not hold for this mission; "
            "the certified fallback h(x) may saturate. The flight may still be fine.[/]"
        )


def print_plan_report(mission: Mission, strict: bool = False) -> str | None:
    """Print the whole-flight plan and the reference's feasibility (``gcs.plan.plan_report``),
    one plain line each (no wrapping: every WARNING/ERROR is one line). Returns the refusal
    line ``mission refused: ...`` (not printed) if the flight is refused (an error; or a
    warning under ``strict``), else None."""
    # lazy: rich, the engine, the planner and CasADi (~1 s) once the mission is read: an
    # invalid file exits 2 without them
    from gcs.plan import plan_report

    report = plan_report(mission)
    for line in report.lines():
        echo(line)
    if report.refused(strict):
        tag = " (--strict: warnings are errors)" if strict and not report.errors else ""
        return f"mission refused{tag}: {report.reason(strict)}"
    return None


def print_autopilot_notes() -> None:
    """What a user must know about each autopilot the station flies (from its module), one
    plain line each: ports, modes, take-off, what happens when the station is killed."""
    echo("autopilots (detected from HEARTBEAT; the mission file is the same for all):")
    for ap in registered():
        for note in ap.notes:
            echo(f"  {ap.name}: {note}")


def print_nmpc_backend(mission: Mission) -> None:
    """The solver back-end the mission's NMPC runs (built as the flight builds it: compiled
    once, then loaded from the cache) and where its compiled code is cached; a missing compiler
    is a WARNING line saying what it costs (never a refusal: the flight runs slower)."""
    from controller.nmpc import NmpcController  # lazy: see print_plan_report

    try:
        info = NmpcController(mission.vehicle.model, mission.controller,
                              list(mission.obstacles)).backend_info
    except Exception as exc:  # reported here; the preflight refuses such a flight
        echo(f"NMPC back-end: the NMPC could not be built ({exc})")
        return
    echo(f"NMPC back-end: {info.describe()}")
    if info.warning:
        echo(f"WARNING: {info.warning}")


def print_vehicle_param_checks(mission: Mission, url: str, lockstep: bool = False) -> str | None:
    """Read the vehicle's offboard parameters on ``url`` and print one line per check against
    ``mission`` (:mod:`gcs.params.offboard`); the first refusal is printed on stderr and
    returned (None: none). :class:`BadInput` if the vehicle cannot be reached."""
    # lazy: the parameter client (gcs.params.vehicles) only with --connect
    from gcs.params.vehicles import VehicleParamsError, open_link

    try:
        with open_link(url, lockstep) as link:
            st = link.telemetry()
            dialect = (Dialect.ARDUPILOT if st.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA
                       else Dialect.PX4)
            checks = vehicle_checks(link, dialect, mission)
    except VehicleParamsError as exc:
        raise BadInput(f"--connect: {exc}") from None
    echo(f"offboard parameters of the {dialect.value} vehicle on {url}:")
    for c in checks:
        echo(f"  {c.line()}")
    refused = [c for c in checks if c.verdict is Verdict.REFUSE]
    if not refused:
        return None
    line = f"mission refused: {refused[0].name}: {refused[0].detail}"
    echo(line, err=True)
    return line
