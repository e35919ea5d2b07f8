"""QGroundControl ``.params`` files: ``#`` comment lines, then one tab-separated row per
parameter, ``vehicle_id component_id name value type`` (type = MAV_PARAM_TYPE number), as
QGC's ParameterManager writes and reads them (``# Vehicle-Id Component-Id Name Value Type``).
QGC writes REAL32 values at full float precision; this module writes the shortest decimal that
reads back to the same float32, which QGC reads alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from gcs.params.wire import ParamType, format_value


class ParamFileError(ValueError):
    """A .params file cannot be read (message: ``FILE:LINE: reason``)."""


@dataclass(frozen=True)
class Param:
    """One parameter: its name (<= 16 chars), value (int for integer types) and type."""

    name: str
    value: float | int
    ptype: ParamType
    component: int = 1


@dataclass
class ParamSet:
    """A vehicle's parameters, by name; ``sysid`` the vehicle's MAVLink system id; ``header``
    the comment lines (without ``#``) that describe where they came from."""

    params: dict[str, Param] = field(default_factory=dict)
    sysid: int = 1
    header: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.params)

    def __contains__(self, name: object) -> bool:
        return name in self.params

    def __getitem__(self, name: str) -> Param:
        return self.params[name]

    def values(self) -> dict[str, float | int]:
        """name -> value."""
        return {n: p.value for n, p in self.params.items()}


def render(ps: ParamSet) -> str:
    """The file text: header comments, the column line, rows sorted by name."""
    lines = [f"# Onboard parameters for Vehicle {ps.sysid}", "#"]
    lines += [f"# {h}" if h else "#" for h in ps.header]
    if ps.header:
        lines.append("#")
    lines.append("# Vehicle-Id Component-Id Name Value Type")
    for name in sorted(ps.params):
        p = ps.params[name]
        lines.append(
            f"{ps.sysid}\t{p.component}\t{name}\t{format_value(p.value, p.ptype)}\t{int(p.ptype)}"
        )
    return "\n".join(lines) + "\n"


def write(ps: ParamSet, path: str | Path) -> Path:
    """Write ``ps`` to ``path`` (atomically: a temporary file renamed); returns the path."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(render(ps), encoding="utf-8")
    tmp.replace(path)
    return path


def _row(fields: list[str], where: str) -> tuple[int, Param]:
    if len(fields) != 5:
        raise ParamFileError(f"{where}: {len(fields)} tab-separated fields, want 5 "
                             "(vehicle_id component_id name value type)")
    sysid_s, comp_s, name, value_s, type_s = (f.strip() for f in fields)
    try:
        sysid, comp, type_n = int(sysid_s), int(comp_s), int(type_s)
    except ValueError:
        raise ParamFileError(f"{where}: vehicle id, component id and type must be integers, "
                             f"got {sysid_s!r} {comp_s!r} {type_s!r}") from None
    if not name or len(name) > 16:
        raise ParamFileError(f"{where}: parameter name must be 1..16 characters, got {name!r}")
    try:
        ptype = ParamType(type_n)
    except ValueError:
        raise ParamFileError(f"{where}: {name}: type {type_n} is no MAV_PARAM_TYPE (1..10)") \
            from None
    try:
        value: float | int = float(value_s)
    except ValueError:
        raise ParamFileError(f"{where}: {name}: value {value_s!r} is not a number") from None
    if not math.isfinite(value):
        raise ParamFileError(f"{where}: {name}: value {value_s} is not finite")
    if ptype.is_int:
        if value != int(value):
            raise ParamFileError(f"{where}: {name}: {value_s} is not an integer ({ptype.name})")
        value = int(value)
    return sysid, Param(name, value, ptype, comp)


def parse(text: str, source: str = "<text>") -> ParamSet:
    """A ParamSet from file text; ParamFileError naming the line (a malformed row, a name
    given twice, no rows at all)."""
    ps = ParamSet(header=[])
    sysids: set[int] = set()
    for i, raw in enumerate(text.splitlines(), start=1):
        line = raw.rstrip("\r\n")
        if not line.strip():
            continue
        if line.lstrip().startswith("#"):
            body = line.lstrip()[1:].strip()
            if body and not body.startswith("Onboard parameters") and \
                    not body.startswith("Vehicle-Id"):
                ps.header.append(body)
            continue
        sysid, p = _row(line.split("\t"), f"{source}:{i}")
        if p.name in ps.params:
            raise ParamFileError(f"{source}:{i}: {p.name} given twice")
        ps.params[p.name] = p
        sysids.add(sysid)
    if not ps.params:
        raise ParamFileError(f"{source}: no parameter rows (a QGC .params file has "
                             "'vehicle_id<TAB>component_id<TAB>name<TAB>value<TAB>type' rows)")
    ps.sysid = min(sysids)
    return ps


def read(path: str | Path) -> ParamSet:
    """Read a .params file; ParamFileError (missing, unreadable, malformed)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ParamFileError(f"{path}: cannot read: {exc}") from None
    return parse(text, str(path))
