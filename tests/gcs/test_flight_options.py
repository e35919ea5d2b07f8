"""`gcs fly` and `gcs run` declare their common options once (gcs.flight_options), with one
set of limits: --speed is the bundled mock's own range (issue 22, item 4)."""

from __future__ import annotations

from typing import Any

import pytest
import typer.main

from gcs.cli import app
from gcs.flight_options import SPEED_MAX, SPEED_MIN
from sitl_mock.cli import CliError, build_parser, config_from_args

COMMON = ("connect", "speed", "signing_key", "mock_option")


def _params(command: str) -> dict[str, Any]:
    cmd = typer.main.get_command(app).commands[command]  # type: ignore[attr-defined]
    return {p.name: p for p in cmd.params if p.name}


def _describe(p: Any) -> tuple:
    return (tuple(p.opts), p.default, p.help, p.multiple, p.metavar, p.min, p.max)


@pytest.mark.parametrize("name", COMMON)
def test_fly_and_run_declare_the_common_options_alike(name: str) -> None:
    assert _describe(_params("fly")[name]) == _describe(_params("run")[name])


def test_the_speed_range_is_the_mocks() -> None:
    speed = _params("run")["speed"]
    assert (speed.min, speed.max) == (SPEED_MIN, SPEED_MAX) == (0.01, 1000.0)
    parser = build_parser()
    for ok in (SPEED_MIN, SPEED_MAX):
        config_from_args(parser.parse_args(["--speed", str(ok)]))
    for bad in (SPEED_MIN / 2, SPEED_MAX * 2):
        with pytest.raises(CliError, match="--speed"):
            config_from_args(parser.parse_args(["--speed", str(bad)]))
