"""``gcs params pull|diff|push``: the vehicle's parameters as QGroundControl .params files.
Thin over :mod:`gcs.params` (the library modules never import typer)."""

from __future__ import annotations

import enum
from pathlib import Path
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:  # the parameter library loads when a command runs: `gcs --help` is cheap
    from gcs.params.qgc import ParamSet


class Action(enum.StrEnum):
    PULL = "pull"
    DIFF = "diff"
    PUSH = "push"


def _fail(message: str) -> typer.Exit:
    typer.echo(message, err=True)
    return typer.Exit(2)


def _pull_one(label: str, url: str | None, lockstep: bool, autopilot: str = "px4",
              sysid: int = 1) -> ParamSet:
    from rich.progress import Progress

    from gcs.params.vehicles import VehicleParamsError, VehicleSource, pull

    src = VehicleSource(label, url, autopilot, sysid)
    with Progress(transient=True) as bar:
        task = bar.add_task(f"{label}: parameters", total=None)
        try:
            return pull(src, lockstep, lambda n, total: bar.update(task, completed=n,
                                                                    total=total or None))
        except VehicleParamsError as exc:
            raise _fail(f"params: {exc}") from None


def _sources(files: list[Path], connect: str, lockstep: bool) -> dict[str, ParamSet]:
    """label -> parameters: each .params file read, each fleet file's vehicles pulled, and
    the --connect vehicle pulled."""
    from gcs.fleet.schema import is_fleet_document
    from gcs.mission import MissionError
    from gcs.params import qgc
    from gcs.params.vehicles import fleet_sources

    out: dict[str, ParamSet] = {}
    for f in files:
        if f.suffix == ".toml" and is_fleet_document(f):
            try:
                vehicles = fleet_sources(f)
            except MissionError as exc:
                raise _fail(f"invalid fleet: {exc}") from None
            for v in vehicles:
                out[v.label] = _pull_one(v.label, v.url, lockstep, v.autopilot, v.sysid)
            continue
        try:
            out[str(f)] = qgc.read(f)
        except qgc.ParamFileError as exc:
            raise _fail(f"params: {exc}") from None
    if connect:
        out[connect] = _pull_one(connect, connect, lockstep)
    return out


def _print_diff(sets: dict[str, ParamSet]) -> int:
    """Two sets: one line per difference; more: a table per differing parameter with the
    vehicles that differ from the majority marked. Returns how many parameters differ."""
    from gcs.params.diff import diff, fleet_diff

    labels = list(sets)
    if len(sets) == 2:
        rows = diff(sets[labels[0]], sets[labels[1]])
        typer.echo(f"A = {labels[0]} ({len(sets[labels[0]])} parameters)")
        typer.echo(f"B = {labels[1]} ({len(sets[labels[1]])} parameters)")
        for r in rows:
            typer.echo(f"  {r.change.value:<9} {r.text()}")
        typer.echo(f"{len(rows)} parameter(s) differ")
        return len(rows)
    frows = fleet_diff(sets)
    for fr in frows:
        cells = "  ".join(f"{k}={'-' if v is None else v}{' <' if k in fr.odd else ''}"
                          for k, v in fr.values.items())
        typer.echo(f"  {fr.name:<16} {cells}")
    odd: dict[str, int] = {}
    for fr in frows:
        for k in fr.odd:
            odd[k] = odd.get(k, 0) + 1
    typer.echo(f"{len(frows)} parameter(s) differ across {len(sets)} vehicles/files"
               + ("; differing from the majority (<): "
                  + ", ".join(f"{k} {n}" for k, n in odd.items()) if odd else ""))
    return len(frows)


def _push(file: Path, connect: str, yes: bool, lockstep: bool) -> int:
    from gcs.params import qgc
    from gcs.params.client import ParamClient, ParamProtocolError
    from gcs.params.push import apply_push, plan_push
    from gcs.params.vehicles import VehicleParamsError, open_link

    try:
        wanted = qgc.read(file)
    except qgc.ParamFileError as exc:
        raise _fail(f"params: {exc}") from None
    try:
        with open_link(connect, lockstep) as link, ParamClient(link) as pc:
            try:
                have = pc.fetch_all()
            except ParamProtocolError as exc:
                raise _fail(f"params: {connect}: {exc}; nothing written") from None
            plan = plan_push(wanted, have)
            for r in plan.refused:
                typer.echo(f"  refused  {r.text()}")
            for ch in plan.changes:
                typer.echo(f"  change   {ch.text()}")
            typer.echo(f"{len(plan.changes)} change(s), {len(plan.refused)} refused, "
                       f"{plan.unchanged} already equal")
            if not plan.changes:
                return 1 if plan.refused else 0
            if not yes and not typer.confirm(f"write {len(plan.changes)} parameter(s) to "
                                             f"{connect}?", default=False):
                typer.echo("nothing written")
                return 1
            outcomes = apply_push(pc, plan, lambda o: typer.echo(f"  {o.text()}"))
    except VehicleParamsError as exc:
        raise _fail(f"params: {exc}; nothing written") from None
    bad = [o.change.name for o in outcomes if not o.ok] + [r.name for r in plan.refused]
    typer.echo(f"{sum(o.ok for o in outcomes)} written and verified"
               + (f"; not written: {', '.join(bad)}" if bad else ""))
    return 1 if bad else 0


def register(app: typer.Typer) -> None:
    @app.command("params", short_help="The vehicle's parameters: pull, diff or push .params.")
    def params(
        action: Action = typer.Argument(..., help="pull, diff or push."),
        files: list[Path] = typer.Argument(None, help="pull: a fleet file; diff: .params "
                                           "and/or fleet files; push: one .params file."),
        connect: str = typer.Option("", "--connect", help="The vehicle (pymavlink connection "
                                    "string, e.g. udpin:0.0.0.0:14540)."),
        out: Path = typer.Option(None, "--out", help="pull: the .params file (one vehicle) "
                                 "or directory (a fleet)."),
        yes: bool = typer.Option(False, "--yes", help="push: write without asking."),
        lockstep: bool = typer.Option(False, "--lockstep", help="The vehicle is a "
                                      "sitl-mock --lockstep."),
    ) -> None:
        """The vehicle's parameters as QGroundControl .params files (tab-separated: vehicle
        id, component id, name, value, MAV_PARAM_TYPE).

        PULL --connect URL --out FILE, or FLEET.toml --out DIR (one file per vehicle, and
        the parameters that differ between them). DIFF two sources (files, or a file and
        --connect), or a fleet file: each difference, the odd vehicle marked; exit 1 if any
        differ. PUSH FILE --connect URL: shows each change, asks (unless --yes), writes each
        and reads it back; an unknown name, a wrong type or a value the vehicle rejects is
        named and the rest still written (exit 1). Bad input: exit 2."""
        files = list(files or [])
        if action is Action.PUSH:
            if len(files) != 1 or not connect:
                raise _fail("params push: give one .params FILE and --connect URL")
            raise typer.Exit(_push(files[0], connect, yes, lockstep))
        if action is Action.PULL:
            if (not files) == (not connect):
                raise _fail("params pull: give --connect URL or a fleet file, not both")
            if out is None:
                raise _fail("params pull: give --out (a .params file; a directory for a fleet)")
        sets = _sources(files, connect, lockstep)
        if action is Action.PULL:
            from gcs.params import qgc

            if connect:
                qgc.write(sets[connect], out)
                typer.echo(f"{len(sets[connect])} parameters -> {out}")
                return
            out.mkdir(parents=True, exist_ok=True)
            for label, ps in sets.items():
                qgc.write(ps, out / f"{label}.params")
                typer.echo(f"{label}: {len(ps)} parameters -> {out / (label + '.params')}")
            if len(sets) > 1:
                _print_diff(sets)
            return
        if len(sets) < 2:
            raise _fail("params diff: give two sources (files, a file and --connect) or a "
                        "fleet file")
        raise typer.Exit(1 if _print_diff(sets) else 0)
