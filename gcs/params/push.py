"""``gcs params push``: a file's parameters onto a vehicle, each change shown, written and
read back. The plan is made against the vehicle's own list first, so a name it does not have,
or a value of the wrong type, is refused by name before anything is written; a value the
vehicle then rejects (it answers with another value, or not at all) is reported by name and
the rest is still written."""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass

from gcs.params.client import ParamClient, WriteResult, WriteStatus
from gcs.params.qgc import Param, ParamSet
from gcs.params.wire import ParamType, format_value, same_value


class Problem(enum.Enum):
    """Why a file's parameter is not written."""

    UNKNOWN = "unknown name"  # the vehicle has no such parameter
    WRONG_TYPE = "wrong type"  # the file's type is not the vehicle's (int vs real)
    NOT_INTEGER = "not an integer"  # an integer parameter given a fractional value
    OUT_OF_TYPE = "out of the type's range"


@dataclass(frozen=True)
class PlannedChange:
    """One parameter to write: ``old`` on the vehicle, ``new`` from the file (vehicle type)."""

    name: str
    old: Param
    new: Param

    def text(self) -> str:
        return (f"{self.name:<16} {format_value(self.old.value, self.old.ptype)} -> "
                f"{format_value(self.new.value, self.new.ptype)} ({self.new.ptype.name})")


@dataclass(frozen=True)
class Refusal:
    """A file parameter not written, and why (one line)."""

    name: str
    problem: Problem
    detail: str

    def text(self) -> str:
        return f"{self.name}: {self.problem.value}: {self.detail}"


@dataclass(frozen=True)
class PushPlan:
    """What a push would do: the changes, the refusals, the count already equal."""

    changes: list[PlannedChange]
    refused: list[Refusal]
    unchanged: int


def plan_push(wanted: ParamSet, vehicle: ParamSet) -> PushPlan:
    """Compare ``wanted`` (a file) with the ``vehicle``'s parameters: each differing
    parameter a change in the vehicle's type, each it cannot take a refusal."""
    changes: list[PlannedChange] = []
    refused: list[Refusal] = []
    unchanged = 0
    for name in sorted(wanted.params):
        w = wanted.params[name]
        have = vehicle.params.get(name)
        if have is None:
            refused.append(Refusal(name, Problem.UNKNOWN, "the vehicle has no such parameter"))
            continue
        if w.ptype.is_int != have.ptype.is_int:
            refused.append(Refusal(name, Problem.WRONG_TYPE,
                                   f"file says {w.ptype.name}, the vehicle's is "
                                   f"{have.ptype.name}"))
            continue
        value = w.value
        if have.ptype.is_int:
            if float(value) != int(value):
                refused.append(Refusal(name, Problem.NOT_INTEGER, f"{value!r}"))
                continue
            lo, hi = have.ptype.int_range
            if not lo <= int(value) <= hi:
                refused.append(Refusal(name, Problem.OUT_OF_TYPE,
                                       f"{int(value)} outside {have.ptype.name} [{lo}, {hi}]"))
                continue
            value = int(value)
        if same_value(value, have.value, have.ptype):
            unchanged += 1
            continue
        changes.append(PlannedChange(name, have, Param(name, value, have.ptype)))
    return PushPlan(changes, refused, unchanged)


@dataclass(frozen=True)
class PushOutcome:
    """One written change and what reading it back found."""

    change: PlannedChange
    result: WriteResult

    @property
    def ok(self) -> bool:
        return self.result.status is WriteStatus.VERIFIED

    def text(self) -> str:
        r = self.result
        if r.status is WriteStatus.VERIFIED:
            return f"{self.change.text()}  verified"
        if r.status is WriteStatus.REJECTED:
            back = "-" if r.read_back is None else format_value(r.read_back,
                                                                self.change.new.ptype)
            return f"{self.change.text()}  REJECTED: the vehicle reads back {back}"
        return f"{self.change.text()}  NO ANSWER: the vehicle did not confirm it"


def apply_push(client: ParamClient, plan: PushPlan,
               on_result: Callable[[PushOutcome], None] | None = None) -> list[PushOutcome]:
    """Write every planned change (one by one, each read back); ``on_result`` after each."""
    out: list[PushOutcome] = []
    for ch in plan.changes:
        res = client.write(ch.name, ch.new.value, ParamType(ch.new.ptype))
        o = PushOutcome(ch, res)
        out.append(o)
        if on_result is not None:
            on_result(o)
    return out
