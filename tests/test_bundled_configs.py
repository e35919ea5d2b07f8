"""Every bundled mission, fleet and campaign file (and the inline missions of
``tests/config_snapshot.py``) loads into the same configuration values as recorded in
``tests/data/bundled_configs.json`` before the schema was retyped (enums, discriminated
trajectory kinds, one TOML loader): a loader refactoring cannot change what a file means."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs.mission import parse_mission
from tests.config_snapshot import (
    EXTRA_MISSIONS,
    FIXTURE,
    ROOT,
    bundled_files,
    mission_values,
    values_of,
)

RECORDED = json.loads(FIXTURE.read_text(encoding="utf-8"))
BUNDLED = {str(p.relative_to(ROOT)): p for p in bundled_files()}


def test_the_fixture_covers_every_kind_of_bundled_file():
    kinds = {k.split("/", 1)[0] for k in RECORDED}
    assert kinds == {"missions", "fleets", "campaigns", "inline"}
    assert len([k for k in RECORDED if k.startswith("missions/")]) >= 7


@pytest.mark.parametrize("key", sorted(RECORDED))
def test_file_loads_into_the_recorded_values(key: str):
    if key.startswith("inline/"):
        name = key.removeprefix("inline/")
        got = mission_values(parse_mission(EXTRA_MISSIONS[name], Path(name)))
    else:
        if key not in BUNDLED:
            pytest.skip(f"{key} is no longer bundled")
        got = values_of(BUNDLED[key])
    assert json.loads(json.dumps(got)) == RECORDED[key]


@pytest.mark.parametrize("key", sorted(set(BUNDLED) - set(RECORDED)))
def test_a_bundled_file_added_later_still_loads(key: str):
    values_of(BUNDLED[key])
