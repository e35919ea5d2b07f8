"""`gcs fly` / `gcs run` (no --headless) options: --mock-option reaches the TUI's session
config (and from there the bundled mock); bad ones are one clear line, exit 2, before any
screen opens or process starts."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from gcs.bundled_mock import mock_options, parse_mock_options
from gcs.cli import app
from gcs.mission import load_mission
from gcs.tui.session import SessionConfig

REPO = Path(__file__).resolve().parents[2]
HOVER = str(REPO / "missions" / "hover.toml")


@pytest.fixture
def station(monkeypatch: pytest.MonkeyPatch) -> list[tuple[Any, ...]]:
    """Replace the Textual app runner: record what it would have been started with."""
    import gcs.tui.app

    calls: list[tuple[Any, ...]] = []

    def fake_run_app(*args: Any, web: Any = None) -> int:
        calls.append(args)
        return 0

    monkeypatch.setattr(gcs.tui.app, "run_app", fake_run_app)
    return calls


def one_error_line(res: Any) -> str:
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, res.stderr
    return lines[0]


@pytest.mark.parametrize("command", [["fly"], ["run"]])
def test_mock_options_reach_the_station(command: list[str], station: list) -> None:
    res = CliRunner().invoke(
        app,
        [*command, HOVER, "--speed", "4", "--mock-option", "autopilot=ardupilot",
         "--mock-option", "prearm-s=2"],
    )
    assert res.exit_code == 0, res.output
    assert len(station) == 1
    mission, connect, _key, speed, _dir, opts = station[0]
    assert Path(mission) == Path(HOVER) and connect is None and speed == 4.0
    assert opts == {"autopilot": "ardupilot", "prearm_s": "2"}


@pytest.mark.parametrize(
    ("option", "named"),
    [
        ("autopilt=ardupilot", "--autopilt"),  # typo in the key
        ("autopilot=apm", "--autopilot"),  # not a choice
        ("prearm_s=2", "--prearm-s"),  # PX4 has no PreArm window
        ("loss=1.5", "--loss"),  # out of range
        ("wind=1,0", "--wind"),  # wrong count
        ("plant=nope", "--plant"),  # unknown plant
        ("speed=3", "--speed"),  # the station's own
        ("mission=x.toml", "MISSION"),
        ("autopilot", "KEY=VALUE"),  # no '='
    ],
)
@pytest.mark.parametrize("command", [["fly"], ["run"], ["run", "--headless"]])
def test_bad_mock_option_is_one_line_exit_2(
    command: list[str], option: str, named: str, station: list, tmp_path: Path
) -> None:
    out = ["--out", str(tmp_path / "run")] if "--headless" in command else []
    res = CliRunner().invoke(app, [*command, HOVER, *out, "--mock-option", option])
    assert res.exit_code == 2, res.output
    line = one_error_line(res)
    assert named in line and "mock-option" in line, line
    assert station == []  # no screen opened
    assert not (tmp_path / "run").exists()  # nothing flown, no record


def test_mock_option_with_connect_is_refused(station: list) -> None:
    res = CliRunner().invoke(
        app, ["fly", HOVER, "--connect", "udpin:127.0.0.1:14540", "--mock-option", "loss=0.1"]
    )
    assert res.exit_code == 2
    assert "bundled mock only" in one_error_line(res)
    assert station == []


def test_repeated_key_is_passed_repeatedly() -> None:
    opts = parse_mock_options(["param=COM_OF_LOSS_T=2", "param=MPC_XY_VEL_MAX=5", "loss=0.1"])
    assert opts == {"param": ["COM_OF_LOSS_T=2", "MPC_XY_VEL_MAX=5"], "loss": "0.1"}
    assert mock_options(["plant=px4", "plant_param=delay=0.1", "plant_param=wn_x=4"]) == {
        "plant": "px4",
        "plant_param": ["delay=0.1", "wn_x=4"],
    }


def test_session_config_carries_mock_options_to_the_child(tmp_path: Path) -> None:
    m = load_mission(HOVER)
    cfg = SessionConfig.create(
        m, speed=4, run_dir=tmp_path, mock_options={"autopilot": "ardupilot"}
    )
    back = SessionConfig.from_json(cfg.to_json())
    assert back == cfg and dict(back.mock_options) == {"autopilot": "ardupilot"}
    with pytest.raises(ValueError, match="bundled mock only"):
        SessionConfig.create(m, url="udpin:127.0.0.1:14540", mock_options={"loss": "0.1"})
