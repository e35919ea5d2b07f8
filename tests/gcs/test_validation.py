"""The one TOML loader (gcs.validation): read, parse, validate, and one line naming the file,
the key path inside it and what is wrong, for every kind of file."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import pytest
from pydantic import Field

from campaign.spec import SpecError
from gcs.mission import MissionError
from gcs.validation import (
    ConfigError,
    StrictModel,
    parse_toml,
    read_text,
    validate,
)

SCHEMA = "the test schema"


class _A(StrictModel):
    kind: Literal["a"]
    size: Annotated[float, Field(gt=0)]


class _B(StrictModel):
    kind: Literal["b"]
    points: list[Annotated[list[float], Field(min_length=2, max_length=2)]]


class _Doc(StrictModel):
    name: str
    shape: Annotated[_A | _B, Field(discriminator="kind")]
    items: list[_A] = []


def _error(data: dict, prefix: str = "") -> ConfigError:
    with pytest.raises(ConfigError) as info:
        validate(_Doc, data, Path("x.toml"), ConfigError, SCHEMA, prefix)
    assert "\n" not in str(info.value)
    return info.value


@pytest.mark.parametrize(
    ("data", "key", "message"),
    [
        ({"shape": {"kind": "a", "size": 1}}, "name", "Field required"),
        ({"name": "n", "shape": {"kind": "a", "size": -1}}, "shape.size",
         "Input should be greater than 0 (got -1)"),
        ({"name": "n", "shape": {"kind": "a", "size": 1, "points": []}}, "shape.points",
         "unknown key for kind 'a' (not in the test schema)"),
        ({"name": "n", "shape": {"kind": "b", "points": [[1, 2], [3]]}}, "shape.points[1]",
         "List should have at least 2 items"),
        ({"name": "n", "shape": {"kind": "c"}}, "shape.kind",
         "Input should be 'a' or 'b' (got 'c')"),
        ({"name": "n", "shape": {}}, "shape.kind", "Field required"),
        ({"name": "n", "shape": {"kind": "a", "size": 1}, "items": [{"kind": "a", "size": 0}]},
         "items[0].size", "Input should be greater than 0 (got 0)"),
        ({"name": "n", "shape": {"kind": "a", "size": 1}, "extra": 1}, "extra",
         "unknown key (not in the test schema)"),
    ],
)
def test_the_key_path_is_the_files_own(data: dict, key: str, message: str) -> None:
    err = _error(data)
    assert err.key == key, str(err)
    assert err.message.startswith(message), str(err)
    assert str(err) == f"x.toml: {key}: {err.message}"


def test_a_prefix_places_a_section_in_its_file_and_more_errors_are_counted() -> None:
    err = _error({"shape": {"kind": "a", "size": -1}}, prefix="vehicles[2]")
    assert err.key.startswith("vehicles[2].") and err.message.endswith("(+1 more)")


def test_unreadable_and_invalid_files_in_words(tmp_path: Path) -> None:
    with pytest.raises(SpecError, match=r"^.*nope\.toml: cannot read: no such file$"):
        read_text(tmp_path / "nope.toml", SpecError)
    with pytest.raises(MissionError, match="is a directory"):
        read_text(tmp_path, MissionError)
    with pytest.raises(MissionError, match=r"^x\.toml: cannot read mission: invalid TOML: "):
        parse_toml("a = [", Path("x.toml"), MissionError, " mission")
    assert parse_toml("a = 1", Path("x.toml"), MissionError) == {"a": 1}
    assert issubclass(MissionError, ConfigError) and issubclass(SpecError, ConfigError)
