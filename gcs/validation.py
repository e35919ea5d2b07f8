"""One place that turns a pydantic ``ValidationError`` into the one-line reason every file the
station reads reports (missions, fleets, campaign specs): the dotted key path of the first, most
specific error (``obstacles[0].radius``) and a message in words, the offending value appended.
"""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError


def key_path(loc: tuple[Any, ...]) -> str:
    """pydantic error location -> "section.key[i]" (drops union-branch tags)."""
    parts: list[str] = []
    for p in loc:
        if isinstance(p, int):
            if parts:
                parts[-1] = f"{parts[-1]}[{p}]"
        elif isinstance(p, str) and ("[" in p or "function" in p or p in ("float", "int", "bool")):
            continue
        else:
            parts.append(str(p))
    return ".".join(parts)


def first_error(exc: ValidationError, unknown_key_hint: str) -> tuple[str, str, int]:
    """(key path, message, how many more errors) of the most specific error in ``exc``.
    ``unknown_key_hint`` ends the message of an unknown key, e.g. "the mission schema; see
    missions/README.md"."""
    errs = exc.errors(include_url=False)
    # the most specific non-union branch: fewest union-branch tags in the location
    err = min(errs, key=lambda e: len([p for p in e["loc"] if isinstance(p, str) and "[" in p]))
    msg = err["msg"]
    if err["type"] == "extra_forbidden":
        msg = f"unknown key (not in {unknown_key_hint})"
    elif msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    inp = err.get("input")
    if err["type"] not in ("extra_forbidden", "missing", "value_error") and not isinstance(
        inp, dict
    ):
        msg = f"{msg} (got {inp!r})"
    return key_path(tuple(err["loc"])), msg, len(errs) - 1
