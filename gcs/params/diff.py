"""Comparing parameter sets: two (``gcs params diff A B``) or many (a fleet, where a vehicle
whose value differs from the others' should stand out)."""

from __future__ import annotations

import enum
from collections import Counter
from dataclasses import dataclass

from gcs.params.qgc import Param, ParamSet
from gcs.params.wire import format_value, same_value


class Change(enum.Enum):
    """How a parameter differs between two sets."""

    VALUE = "value"
    TYPE = "type"
    ONLY_A = "only in A"
    ONLY_B = "only in B"


@dataclass(frozen=True)
class DiffRow:
    """One differing parameter: ``a``/``b`` None where it is missing."""

    name: str
    change: Change
    a: Param | None
    b: Param | None

    def text(self, label_a: str = "A", label_b: str = "B") -> str:
        """One line: ``NAME  A value (type) -> B value (type)``."""
        def show(p: Param | None) -> str:
            return "-" if p is None else f"{format_value(p.value, p.ptype)} ({p.ptype.name})"

        return f"{self.name:<16} {label_a}: {show(self.a):<22} {label_b}: {show(self.b)}"


def diff(a: ParamSet, b: ParamSet) -> list[DiffRow]:
    """The parameters that differ between ``a`` and ``b``, by name: a value (compared as the
    vehicle stores it), a type, or present in one only."""
    rows: list[DiffRow] = []
    for name in sorted(set(a.params) | set(b.params)):
        pa, pb = a.params.get(name), b.params.get(name)
        if pa is None:
            rows.append(DiffRow(name, Change.ONLY_B, None, pb))
        elif pb is None:
            rows.append(DiffRow(name, Change.ONLY_A, pa, None))
        elif pa.ptype != pb.ptype and pa.ptype.is_int != pb.ptype.is_int:
            rows.append(DiffRow(name, Change.TYPE, pa, pb))
        elif not same_value(pa.value, pb.value, pa.ptype):
            rows.append(DiffRow(name, Change.VALUE, pa, pb))
    return rows


@dataclass(frozen=True)
class FleetRow:
    """One parameter not the same on every vehicle: ``values`` per vehicle label (None:
    missing), ``majority`` the most common text (None: a tie, or most vehicles lack it),
    ``odd`` the vehicles that differ from the majority (all of them on a tie)."""

    name: str
    values: dict[str, str | None]
    majority: str | None
    odd: tuple[str, ...]


def fleet_diff(sets: dict[str, ParamSet]) -> list[FleetRow]:
    """The parameters whose value differs across ``sets`` (label -> set), by name."""
    rows: list[FleetRow] = []
    names = sorted(set().union(*(s.params for s in sets.values())))
    for name in names:
        values: dict[str, str | None] = {}
        for label, s in sets.items():
            p = s.params.get(name)
            values[label] = None if p is None else format_value(p.value, p.ptype)
        if len(set(values.values())) <= 1:
            continue
        counts = Counter(values.values())
        majority, top = counts.most_common(1)[0]
        tie = list(counts.values()).count(top) > 1  # no majority: every vehicle listed
        odd = tuple(k for k, v in values.items() if tie or v != majority)
        rows.append(FleetRow(name, values, None if tie else majority, odd))
    return rows
