"""`gcs check FLEET`: validate a fleet file, print every vehicle's preflight numbers (Theorem 1)
and whole-flight plan, and the separation of the references over time; nothing is flown."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs.fleet.schema import Fleet, MissionError, load_fleet
from gcs.fleet.separation import PairApproach, reference_separation
from gcs.terminal import BadInput, ExitCode, echo


@dataclass
class FleetFindings:
    """The fleet-level findings of a check (per-vehicle plan findings are in ``plans``)."""

    approaches: list[PairApproach]
    warnings: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


def separation_findings(fleet: Fleet) -> FleetFindings:
    """Closest approach of every pair of references; a pair closer than ``min_separation`` is
    a WARNING (the references collide; each vehicle's cross-vehicle term has to keep them
    apart), one closer than the separation radius r_s is noted."""
    out = FleetFindings(reference_separation(fleet))
    for ap in out.approaches:
        if ap.min_m < fleet.min_separation:
            out.warnings.append(
                f"separation: references {ap.key} collide: {ap.min_m:.2f} m at t = {ap.t_s:.2f} s "
                f"(limit {fleet.min_separation:g} m)"
                + (
                    "; the cross-vehicle term must keep them apart"
                    if fleet.avoidance
                    else "; the cross-vehicle term is OFF ([fleet] avoidance = false)"
                )
            )
    return out


def _fmt(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:.2f}" for x in p) + ")"


def check_fleet(path: Path, strict: bool) -> ExitCode:
    """Print the check of the fleet at ``path`` (stdout; the refusal on stderr): OK when
    valid, BAD_INPUT when refused (any vehicle's plan ERROR, or with ``strict`` any WARNING);
    :class:`BadInput` (``invalid fleet: ...``) when the file is invalid."""
    # lazy: the engine and the planner only to check a fleet: the gcs.fleet package
    # (is_fleet_document, fleet files for `gcs report` and `gcs params`) loads this module
    from gcs.engine import mission_numbers
    from gcs.plan import plan_report

    try:
        fleet = load_fleet(path)
    except MissionError as exc:
        raise BadInput(f"invalid fleet: {exc}") from None
    echo(f"fleet {fleet.name}: {fleet.description}")
    echo(
        f"{len(fleet.vehicles)} vehicles, min separation {fleet.min_separation:g} m, "
        f"separation radius r_s {fleet.separation_radius:g} m, on separation loss "
        f"{fleet.on_separation_loss}, cross-vehicle term {'on' if fleet.avoidance else 'OFF'}"
        f" ({fleet.neighbour_shape}s, lambda "
        f"{'= obstacles' if fleet.neighbour_lambda is None else f'{fleet.neighbour_lambda:g}'}, "
        f"{fleet.yielding}); {len(fleet.obstacles)} shared obstacle(s)"
    )
    errors: list[str] = []
    warnings: list[str] = []
    for v in fleet.vehicles:
        m = v.mission
        cfg = m.controller
        echo("")
        echo(
            f"vehicle {v.name}: sysid {v.sysid}, "
            f"{'bundled sitl-mock (instance ' + str(v.index) + ')' if v.bundled else v.connection}"
            f", home {_fmt(v.home)}, mission {v.source}"
        )
        echo(
            f"  {m.trajectory_type}, tracking {m.plan.track_duration_s:.1f} s, NMPC N={cfg.N}, "
            f"delta={cfg.delta * 1000:.0f} ms, solver {cfg.solver}, "
            f"u_max {np.round(m.vehicle.model.u_max, 3).tolist()}"
        )
        nums = mission_numbers(m)
        echo(f"  start: {nums.start_error_m:.2f} m from the reference; {nums.theorem.describe()}")
        report = plan_report(m)
        echo(f"  {v.name}: (plan positions in {v.name}'s local frame: shared = local + home)")
        for line in report.lines():
            echo(f"  {v.name}: {line}")
        errors += [f"{v.name}: {e}" for e in report.errors]
        warnings += [f"{v.name}: {w}" for w in report.warnings]
    echo("")
    sep = separation_findings(fleet)
    echo(
        f"separation: references over 0.00..{fleet.track_duration_s:.2f} s (common start, "
        f"each holding at its end), closest approach per pair (limit {fleet.min_separation:g} "
        f"m, r_s {fleet.separation_radius:g} m)"
    )
    for ap in sep.approaches:
        if ap.min_m < fleet.min_separation:
            verdict = "COLLIDE"
        elif ap.min_m < fleet.separation_radius:
            verdict = "inside r_s (the cross-vehicle term acts)"
        else:
            verdict = "clear"
        echo(
            f"  {ap.key}: {ap.min_m:.2f} m at t = {ap.t_s:.2f} s, {ap.a} at {_fmt(ap.pos_a)}, "
            f"{ap.b} at {_fmt(ap.pos_b)}: {verdict}"
        )
    for w in sep.warnings:
        echo(f"WARNING: {w}")
    warnings += sep.warnings
    errors += sep.errors
    if errors or (strict and warnings):
        tag = " (--strict: warnings are errors)" if not errors else ""
        echo(f"fleet refused{tag}: {(errors or warnings)[0]}", err=True)
        return ExitCode.BAD_INPUT
    echo(f"fleet valid ({len(warnings)} warning(s))")
    return ExitCode.OK
