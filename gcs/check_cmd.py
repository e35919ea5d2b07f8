"""`gcs check MISSION`: validate a mission and print the preflight numbers; nothing is flown."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:  # the command imports the engine when it runs: `gcs --help` stays cheap
    from gcs.mission import Mission


def print_plan_report(mission: Mission, strict: bool = False) -> bool:
    """Print the whole-flight plan and the reference's feasibility (``gcs.plan.plan_report``),
    one plain line each (no wrapping: every WARNING/ERROR is one line). Returns True if the
    flight is refused (an error; or a warning under ``strict``), after printing the first
    reason as ``mission refused: ...`` on stderr."""
    from gcs.plan import plan_report

    report = plan_report(mission)
    for line in report.lines():
        typer.echo(line)
    if report.refused(strict):
        tag = " (--strict: warnings are errors)" if strict and not report.errors else ""
        typer.echo(f"mission refused{tag}: {report.reason(strict)}", err=True)
        return True
    return False


def print_autopilot_notes() -> None:
    """What a user must know about each autopilot the station flies (from its module), one
    plain line each: ports, modes, take-off, what happens when the station is killed."""
    from gcs.autopilot import registered

    typer.echo("autopilots (detected from HEARTBEAT; the mission file is the same for all):")
    for ap in registered():
        for note in ap.notes:
            typer.echo(f"  {ap.name}: {note}")


def print_nmpc_backend(mission: Mission) -> None:
    """The solver back-end the mission's NMPC runs (built as the flight builds it: compiled
    once, then loaded from the cache) and where its compiled code is cached; a missing compiler
    is a WARNING line saying what it costs (never a refusal: the flight runs slower)."""
    from controller.nmpc import NmpcController

    try:
        info = NmpcController(mission.vehicle.model, mission.controller,
                              list(mission.obstacles)).backend_info
    except Exception as exc:  # reported here; the preflight refuses such a flight
        typer.echo(f"NMPC back-end: the NMPC could not be built ({exc})")
        return
    typer.echo(f"NMPC back-end: {info.describe()}")
    if info.warning:
        typer.echo(f"WARNING: {info.warning}")


def print_vehicle_param_checks(mission: Mission, url: str, lockstep: bool = False) -> bool:
    """Read the vehicle's offboard parameters on ``url`` and print one line per check against
    ``mission`` (:mod:`gcs.params.offboard`). True if one refuses; typer.Exit(2) if the
    vehicle cannot be reached."""
    from gcs.params.offboard import Dialect, Verdict
    from gcs.params.preflight import vehicle_checks
    from gcs.params.vehicles import VehicleParamsError, open_link
    from gcs.params.wire import MAV_AUTOPILOT_ARDUPILOTMEGA

    try:
        with open_link(url, lockstep) as link:
            st = link.telemetry()
            dialect = (Dialect.ARDUPILOT if st.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA
                       else Dialect.PX4)
            checks = vehicle_checks(link, dialect, mission)
    except VehicleParamsError as exc:
        typer.echo(f"--connect: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"offboard parameters of the {dialect.value} vehicle on {url}:")
    for c in checks:
        typer.echo(f"  {c.line()}")
    refused = [c for c in checks if c.verdict is Verdict.REFUSE]
    if refused:
        typer.echo(f"mission refused: {refused[0].name}: {refused[0].detail}", err=True)
    return bool(refused)


def register(app: typer.Typer) -> None:
    @app.command(
        "check", short_help="Validate a mission: preflight, whole-flight plan, feasibility."
    )
    def check(
        mission: Path = typer.Argument(..., help="Mission or fleet file (TOML)."),
        strict: bool = typer.Option(
            False, "--strict", help="Treat every plan/feasibility WARNING as an error (exit 2)."
        ),
        origin: str = typer.Option(
            "", "--origin", help="LAT,LON,ALT (m AMSL) standing in for the vehicle's origin of "
            "an [origin] source = ... mission (docs/missions-geo.md)."
        ),
        connect: str = typer.Option(
            "", "--connect", help="Also read the vehicle's offboard parameters (speed limits, "
            "loss timeout and action, RC-loss exceptions) and check them against the mission."
        ),
    ) -> None:
        """Validate MISSION and print preflight numbers (Theorem 1 margin), the whole-flight
        plan (clearance per phase) and the reference's feasibility; exit 2 if invalid or
        refused (with --strict also on any warning)."""
        import numpy as np
        from rich.console import Console
        from rich.table import Table

        from gcs.engine.preflight import mission_numbers
        from gcs.fleet import check_fleet, is_fleet_document
        from gcs.mission import MissionError, load_mission

        if is_fleet_document(mission):  # a fleet file (top-level [fleet] / [[vehicles]])
            raise typer.Exit(check_fleet(mission, strict))
        console = Console(soft_wrap=True)  # no hard breaks: the terminal wraps
        from gcs.geo_origin import describe_origin, parse_origin_arg

        try:
            m = load_mission(mission, parse_origin_arg(origin) if origin else None)
        except (MissionError, ValueError) as exc:  # ValueError: a bad --origin
            typer.echo(f"invalid mission: {exc}", err=True)
            raise typer.Exit(2) from None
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
        print_autopilot_notes()
        refused = print_plan_report(m, strict)
        if connect and print_vehicle_param_checks(m, connect):
            refused = True
        if refused:
            raise typer.Exit(2)
        console.print("[green]mission valid[/]")
