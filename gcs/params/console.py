"""What ``gcs params pull|diff|push`` does, apart from its command line
(:func:`params_command`): the sources read (.params files, a fleet's vehicles, the
``--connect`` vehicle) and written, their differences printed, a push planned, confirmed and
written with each value read back. Bad input is :class:`~gcs.terminal.BadInput` (exit 2)."""

from __future__ import annotations

import enum
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from gcs.terminal import BadInput, ExitCode, echo

if TYPE_CHECKING:
    from gcs.params.qgc import ParamSet


class Action(enum.StrEnum):
    PULL = "pull"
    DIFF = "diff"
    PUSH = "push"


def params_command(action: Action, files: list[Path], connect: str, out: Path | None,
                   yes: bool, lockstep: bool, confirm: Callable[[str], bool]) -> ExitCode:
    """PULL (to ``out``), DIFF (FAILED if any parameter differs) or PUSH (``confirm`` asks
    before writing, unless ``yes``); see `gcs params --help`."""
    files = list(files or [])
    if action is Action.PUSH:
        if len(files) != 1 or not connect:
            raise BadInput("params push: give one .params FILE and --connect URL")
        return _push(files[0], connect, yes, lockstep, confirm)
    if action is Action.PULL:
        if (not files) == (not connect):
            raise BadInput("params pull: give --connect URL or a fleet file, not both")
        if out is None:
            raise BadInput("params pull: give --out (a .params file; a directory for a fleet)")
    sets = _sources(files, connect, lockstep)
    if action is Action.PULL:
        # lazy: gcs --help loads this module (for its Action enum); the command's library only when
        # run
        from gcs.params import qgc

        if connect:
            qgc.write(sets[connect], out)
            echo(f"{len(sets[connect])} parameters -> {out}")
            return ExitCode.OK
        out.mkdir(parents=True, exist_ok=True)
        for label, ps in sets.items():
            qgc.write(ps, out / f"{label}.params")
            echo(f"{label}: {len(ps)} parameters -> {out / (label + '.params')}")
        if len(sets) > 1:
            _print_diff(sets)
        return ExitCode.OK
    if len(sets) < 2:
        raise BadInput("params diff: give two sources (files, a file and --connect) or a "
                       "fleet file")
    return ExitCode.FAILED if _print_diff(sets) else ExitCode.OK


def _pull_one(label: str, url: str | None, lockstep: bool, autopilot: str = "px4",
              sysid: int = 1) -> ParamSet:
    """One vehicle's parameters pulled, with a progress bar."""
    # lazy: gcs --help loads this module (for its Action enum); the command's library only when run
    from rich.progress import Progress

    from gcs.params.vehicles import VehicleParamsError, VehicleSource, pull

    src = VehicleSource(label, url, autopilot, sysid)
    with Progress(transient=True) as bar:
        task = bar.add_task(f"{label}: parameters", total=None)
        try:
            return pull(src, lockstep, lambda n, total: bar.update(task, completed=n,
                                                                    total=total or None))
        except VehicleParamsError as exc:
            raise BadInput(f"params: {exc}") from None


def _sources(files: list[Path], connect: str, lockstep: bool) -> dict[str, ParamSet]:
    """label -> parameters: each .params file read, each fleet file's vehicles pulled, and
    the --connect vehicle pulled."""
    # lazy: gcs --help loads this module (for its Action enum); the command's library only when run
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
                raise BadInput(f"invalid fleet: {exc}") from None
            for v in vehicles:
                out[v.label] = _pull_one(v.label, v.url, lockstep, v.autopilot, v.sysid)
            continue
        try:
            out[str(f)] = qgc.read(f)
        except qgc.ParamFileError as exc:
            raise BadInput(f"params: {exc}") from None
    if connect:
        out[connect] = _pull_one(connect, connect, lockstep)
    return out


def _print_diff(sets: dict[str, ParamSet]) -> int:
    """Two sets: one line per difference; more: a table per differing parameter with the
    vehicles that differ from the majority marked. Returns how many parameters differ."""
    # lazy: gcs --help loads this module (for its Action enum); the command's library only when run
    from gcs.params.diff import diff, fleet_diff

    labels = list(sets)
    if len(sets) == 2:
        rows = diff(sets[labels[0]], sets[labels[1]])
        echo(f"A = {labels[0]} ({len(sets[labels[0]])} parameters)")
        echo(f"B = {labels[1]} ({len(sets[labels[1]])} parameters)")
        for r in rows:
            echo(f"  {r.change.value:<9} {r.text()}")
        echo(f"{len(rows)} parameter(s) differ")
        return len(rows)
    frows = fleet_diff(sets)
    for fr in frows:
        cells = "  ".join(f"{k}={'-' if v is None else v}{' <' if k in fr.odd else ''}"
                          for k, v in fr.values.items())
        echo(f"  {fr.name:<16} {cells}")
    odd: dict[str, int] = {}
    for fr in frows:
        for k in fr.odd:
            odd[k] = odd.get(k, 0) + 1
    echo(f"{len(frows)} parameter(s) differ across {len(sets)} vehicles/files"
               + ("; differing from the majority (<): "
                  + ", ".join(f"{k} {n}" for k, n in odd.items()) if odd else ""))
    return len(frows)


def _push(file: Path, connect: str, yes: bool, lockstep: bool,
          confirm: Callable[[str], bool]) -> ExitCode:
    """Read ``file``, show each change against the vehicle's parameters, ask ``confirm``
    (unless ``yes``), write and read back each; FAILED when one was refused or not written
    (or the operator said no)."""
    # lazy: gcs --help loads this module (for its Action enum); the command's library only when run
    from gcs.params import qgc
    from gcs.params.client import ParamClient, ParamProtocolError
    from gcs.params.push import apply_push, plan_push
    from gcs.params.vehicles import VehicleParamsError, open_link

    try:
        wanted = qgc.read(file)
    except qgc.ParamFileError as exc:
        raise BadInput(f"params: {exc}") from None
    try:
        with open_link(connect, lockstep) as link, ParamClient(link) as pc:
            try:
                have = pc.fetch_all()
            except ParamProtocolError as exc:
                raise BadInput(f"params: {connect}: {exc}; nothing written") from None
            plan = plan_push(wanted, have)
            for r in plan.refused:
                echo(f"  refused  {r.text()}")
            for ch in plan.changes:
                echo(f"  change   {ch.text()}")
            echo(f"{len(plan.changes)} change(s), {len(plan.refused)} refused, "
                       f"{plan.unchanged} already equal")
            if not plan.changes:
                return ExitCode.FAILED if plan.refused else ExitCode.OK
            if not yes and not confirm(f"write {len(plan.changes)} parameter(s) to {connect}?"):
                echo("nothing written")
                return ExitCode.FAILED
            outcomes = apply_push(pc, plan, lambda o: echo(f"  {o.text()}"))
    except VehicleParamsError as exc:
        raise BadInput(f"params: {exc}; nothing written") from None
    bad = [o.change.name for o in outcomes if not o.ok] + [r.name for r in plan.refused]
    echo(f"{sum(o.ok for o in outcomes)} written and verified"
               + (f"; not written: {', '.join(bad)}" if bad else ""))
    return ExitCode.FAILED if bad else ExitCode.OK
