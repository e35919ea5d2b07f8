"""`gcs run` without --headless opens the terminal station (the `gcs fly` machinery) on the
mission, with the same --connect/--speed/--signing-key/--mock-option; headless-only options
are refused."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

import gcs.tui.app
from gcs.cli import app

ROOT = Path(__file__).resolve().parents[2]
HOVER = ROOT / "missions" / "hover.toml"


@pytest.fixture()
def station(monkeypatch: pytest.MonkeyPatch) -> list[tuple[Any, ...]]:
    """Replace the Textual app by a recorder of its arguments (no terminal needed)."""
    calls: list[tuple[Any, ...]] = []

    def fake_run_app(*args: Any, web: Any = None) -> int:
        calls.append((*args, web))
        return 0

    monkeypatch.setattr(gcs.tui.app, "run_app", fake_run_app)
    return calls


def test_run_without_headless_opens_the_station_on_the_mission(station, tmp_path):
    key = tmp_path / "key.txt"
    key.write_text("a passphrase\n")
    url = "udpin:127.0.0.1:14999"
    res = CliRunner().invoke(
        app, ["run", str(HOVER), "--connect", url, "--speed", "4", "--signing-key", str(key)]
    )
    assert res.exit_code == 0, res.output
    assert station == [(HOVER, url, key, 4.0, Path("missions"), {}, None)]  # None: no --web
    assert "running headless" not in res.output


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--out", "somewhere"], "--out"),
        (["--quiet"], "--quiet"),
        (["--speed", "5000"], "--speed"),  # outside the one range (0.01..1000)
    ],
)
def test_run_without_headless_refuses_headless_only_options(station, args, named):
    res = CliRunner().invoke(app, ["run", str(HOVER), *args])
    assert res.exit_code == 2
    assert named in res.output and station == []


def test_run_with_an_invalid_mission_opens_nothing(station, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 3\n")
    res = CliRunner().invoke(app, ["run", str(bad)])
    assert res.exit_code == 2 and station == []


DATA = ROOT / "tests" / "gcs" / "data"


@pytest.mark.parametrize("headless", [True, False], ids=["headless", "station"])
def test_run_strict_refuses_a_plan_with_warnings_before_starting_anything(
    station, tmp_path, headless
):
    """helix_over_sphere plans a rerouted landing (a WARNING): flown normally, refused with
    --strict like `gcs check --strict`, with nothing started (no run directory, no TUI)."""
    out = tmp_path / "run"
    args = ["run", str(DATA / "helix_over_sphere.toml"), "--strict"]
    if headless:
        args += ["--headless", "--out", str(out), "--connect", "udpin:127.0.0.1:14999"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2, res.output
    assert "mission refused (--strict: warnings are errors): landing:" in res.output
    assert not out.exists() and station == []


def test_run_refuses_an_unfollowable_reference_before_starting_anything(tmp_path):
    out = tmp_path / "run"
    res = CliRunner().invoke(
        app,
        ["run", str(DATA / "look_at_on_path.toml"), "--headless", "--out", str(out),
         "--connect", "udpin:127.0.0.1:14999"],
    )
    assert res.exit_code == 2, res.output
    assert "mission refused: feasibility:" in res.output and "cannot be followed" in res.output
    assert not out.exists()
