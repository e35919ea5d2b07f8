"""The one TOML loader of every file the station reads (missions, fleets, campaign specs): read
the text, parse it, validate it against a pydantic schema, and turn any failure into one line
``FILE: key.path: what is wrong`` (:class:`ConfigError` and its per-file subclasses).

The key path is the file's own (``obstacles[0].radius``, ``vehicles[1].trajectory.period``):
pydantic's union-branch tags (``list[float]``, a discriminated union's ``circle``) are left
out by walking the location through the validated document, and the message is in words with
the offending value appended.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError

M = TypeVar("M", bound=BaseModel)


class StrictModel(BaseModel):
    """A section of a file: unknown keys refused, values frozen once validated."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class ConfigError(ValueError):
    """A configuration file is unreadable or invalid; ``str()`` is one line naming the file,
    the key path (``key``, "" for the whole file) and what is wrong (``message``)."""

    def __init__(self, path: str | Path, key: str, message: str) -> None:
        self.path = str(path)
        self.key = key
        self.message = message
        super().__init__(f"{self.path}: {key}: {message}" if key else f"{self.path}: {message}")


E = TypeVar("E", bound=ConfigError)


def read_error(exc: OSError | UnicodeDecodeError) -> str:
    """Why a file could not be read, in words (no errno, no repeated path)."""
    if isinstance(exc, UnicodeDecodeError):
        return f"not a UTF-8 text file (byte 0x{exc.object[exc.start]:02x} at offset {exc.start})"
    if isinstance(exc, FileNotFoundError):
        return "no such file"
    if isinstance(exc, IsADirectoryError):
        return "is a directory, not a file"
    if isinstance(exc, PermissionError):
        return "permission denied"
    return exc.strerror or str(exc)


def read_text(path: Path, error: type[E], what: str = "") -> str:
    """The file's UTF-8 text; raises ``error`` "cannot read[ what]: reason"."""
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise error(path, "", f"cannot read{what}: {read_error(exc)}") from None


def parse_toml(text: str, path: Path, error: type[E], what: str = "") -> dict[str, Any]:
    """The TOML document; raises ``error`` "[cannot read what: ]invalid TOML: reason"."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        lead = f"cannot read{what}: " if what else ""
        raise error(path, "", f"{lead}invalid TOML: {exc}") from None


def validate(
    model: type[M], data: Any, path: Path, error: type[E], schema: str, prefix: str = ""
) -> M:
    """``data`` validated as ``model``; raises ``error`` naming the first, most specific
    problem (:func:`error_from`)."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise error_from(exc, data, path, error, schema, prefix) from None


def error_from(
    exc: ValidationError, data: Any, path: Path, error: type[E], schema: str, prefix: str = ""
) -> E:
    """The one-line ``error`` for pydantic's ``exc`` on ``data``: the most specific problem's
    key path and words, "(+N more)" when there are others. ``schema`` ends an unknown key's
    message ("the mission schema; see missions/README.md"); ``prefix`` is the key path of
    ``data`` inside its file."""
    key, msg, more = first_error(exc, schema, data)
    if prefix:
        key = f"{prefix}.{key}" if key else prefix
    return error(path, key, msg + (f" (+{more} more)" if more else ""))


def _branch(p: Any) -> bool:
    """A location part that names a union branch, not a key (``list[float]``, ``float``)."""
    return isinstance(p, str) and ("[" in p or "function" in p or p in ("float", "int", "bool"))


def key_path(loc: tuple[Any, ...], data: Any = None, missing: bool = False) -> tuple[str, str]:
    """(pydantic error location -> "section.key[i]", the discriminated branch it went through,
    e.g. "type 'hover'", or ""). Walking ``data`` (the validated document) tells keys from a
    discriminated union's tags; ``missing``: the last part is a key absent from ``data``."""
    parts: list[str] = []
    branch = ""
    node = data
    for i, p in enumerate(loc):
        last = i == len(loc) - 1
        if isinstance(p, int):
            if parts:
                parts[-1] = f"{parts[-1]}[{p}]"
            node = node[p] if isinstance(node, list) and -len(node) <= p < len(node) else None
            continue
        if _branch(p):
            continue
        if isinstance(node, dict) and p not in node and not (last and missing):
            tags = [k for k, v in node.items() if isinstance(v, str) and v == p]
            if tags:  # a discriminated union's tag: the value of its discriminator key
                branch = f"{tags[0]} '{p}'"
                continue
        parts.append(str(p))
        node = node.get(p) if isinstance(node, dict) else None
    return ".".join(parts), branch


def _words(err: dict[str, Any], key: str, branch: str, schema: str) -> tuple[str, str]:
    """(key, message) of one pydantic error, in the station's words."""
    kind, msg = err["type"], err["msg"]
    ctx = err.get("ctx") or {}
    if kind == "extra_forbidden":
        where = f"for {branch} " if branch else ""
        return key, f"unknown key {where}(not in {schema})"
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        tag_key = f"{key}.{str(ctx.get('discriminator', '')).strip(chr(39))}"
        if kind == "union_tag_not_found":
            return tag_key, "Field required"
        tags = [f"'{t}'" for t in re.findall(r"'([^']*)'", str(ctx.get("expected_tags", "")))]
        listed = ", ".join(tags[:-1]) + f" or {tags[-1]}" if len(tags) > 1 else "".join(tags)
        return tag_key, f"Input should be {listed} (got {ctx.get('tag')!r})"
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    inp = err.get("input")
    if kind not in ("missing", "value_error") and not isinstance(inp, dict):
        msg = f"{msg} (got {inp!r})"
    return key, msg


def first_error(exc: ValidationError, schema: str, data: Any = None) -> tuple[str, str, int]:
    """(key path, message, how many more errors) of the most specific error in ``exc``.
    ``schema`` ends the message of an unknown key, e.g. "the mission schema; see
    missions/README.md"; ``data``: the document validated (for the key path)."""
    errs = exc.errors(include_url=False)
    # the most specific non-union branch: fewest union-branch tags in the location
    err = min(errs, key=lambda e: len([p for p in e["loc"] if isinstance(p, str) and "[" in p]))
    key, branch = key_path(tuple(err["loc"]), data, missing=err["type"] == "missing")
    key, msg = _words(err, key, branch, schema)
    return key, msg, len(errs) - 1
