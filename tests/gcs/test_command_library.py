"""What the commands call, called without a command line (issue 22, item 4): `gcs run`,
`gcs check`, `gcs identify`, `gcs fly` and the fleet commands are library functions
(gcs.run, gcs.check, gcs.identify.run, gcs.station, gcs.fleet.console) that return an
ExitCode or raise BadInput with the line the command prints; nothing is started for bad
input."""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs.fleet.console import FleetRequest, fleet_command
from gcs.identify.run import IdentifyRequest, check_request, identify
from gcs.run import RunRequest, run
from gcs.station import StationRequest, open_station
from gcs.terminal import BadInput, ExitCode
from gcs.web.live import WebError, WebFlags, web_from_flags

REPO = Path(__file__).resolve().parents[2]
HOVER = REPO / "missions" / "hover.toml"
SWAP = REPO / "fleets" / "swap.toml"


@pytest.fixture
def nothing_starts(monkeypatch: pytest.MonkeyPatch) -> None:
    """Starting a vehicle, a flight or a station fails the test: bad input stops before."""
    import gcs.fleet.run
    import gcs.fleet.tui
    import gcs.run_console
    import gcs.tui.app

    def started(*_a: object, **_k: object) -> None:
        raise AssertionError("started despite bad input")

    monkeypatch.setattr(gcs.run_console, "fly_on_console", started)
    monkeypatch.setattr(gcs.fleet.run, "run_fleet", started)
    monkeypatch.setattr(gcs.fleet.tui, "run_fleet_app", started)
    monkeypatch.setattr(gcs.tui.app, "run_app", started)


@pytest.mark.parametrize(
    ("request_", "line"),
    [
        (RunRequest(HOVER, WebFlags(), out=Path("x")),
         "error: --out applies to --headless only (the TUI opens without it)"),
        (RunRequest(HOVER, WebFlags(), headless=True, lockstep=True, speed=2.0),
         "error: --lockstep and --speed exclude each other (lockstep runs as fast as the CPU "
         "allows)"),
        (RunRequest(HOVER, WebFlags(), headless=True, connect="udpin:127.0.0.1:1",
                    mock_option=["loss=0.1"]),
         "error: --mock-option applies to the bundled mock only"),
        (RunRequest(HOVER, WebFlags(public=True), headless=True),
         "error: --web-public needs --web [HOST:]PORT"),
        (RunRequest(SWAP, WebFlags(), headless=True, mock_option=["sysid=3"]),
         "error: --mock-option sysid: set per vehicle by the fleet (instance = index, sysid, "
         "home_offset = home, autopilot)"),
    ],
)
def test_run_refuses_bad_input_with_the_commands_line(
    request_: RunRequest, line: str, nothing_starts: None
) -> None:
    with pytest.raises(BadInput) as exc:
        run(request_)
    assert str(exc.value) == line


def test_a_refused_plan_is_bad_input_before_the_flight(tmp_path: Path,
                                                       nothing_starts: None) -> None:
    """The plan is made before anything starts; a refused one names its phase."""
    mission = REPO / "tests" / "gcs" / "data" / "takeoff_under_low_obstacle.toml"
    with pytest.raises(BadInput) as exc:
        run(RunRequest(mission, WebFlags(), headless=True, out=tmp_path / "run"))
    assert str(exc.value).startswith("mission refused: ")
    assert not (tmp_path / "run").exists()


def test_the_fleet_options_are_checked_against_the_fleet(nothing_starts: None) -> None:
    base = dict(headless=True, connect=None, out=None, speed=1.0, signing_key=None,
                quiet=False, mock_options={})
    with pytest.raises(BadInput, match="--signing-key: not available for a fleet"):
        fleet_command(SWAP, FleetRequest(**{**base, "signing_key": Path("k")}))
    with pytest.raises(BadInput, match="--lockstep applies to --headless, without --speed"):
        fleet_command(SWAP, FleetRequest(**{**base, "headless": False}, lockstep=True))
    with pytest.raises(BadInput, match="--quiet applies to --headless only"):
        fleet_command(SWAP, FleetRequest(**{**base, "headless": False, "quiet": True}))


def test_the_station_checks_before_it_opens(tmp_path: Path, nothing_starts: None) -> None:
    with pytest.raises(BadInput, match="MISSION: .*: no such file"):
        open_station(StationRequest(tmp_path / "none.toml", None, None, 1.0))
    with pytest.raises(BadInput, match="--speed: 2000 outside 0.01..1000"):
        open_station(StationRequest(HOVER, None, None, 2000.0))
    with pytest.raises(BadInput, match="--mock-option: applies to the bundled mock only"):
        open_station(StationRequest(HOVER, "udpin:127.0.0.1:1", None, 1.0, mock_option=["a=b"]))


def test_identify_checks_its_request_before_reading_or_flying(tmp_path: Path) -> None:
    assert check_request(IdentifyRequest(sources=[tmp_path], axes="yaw, x,yaw")) == ["yaw", "x"]
    for req, match in (
        (IdentifyRequest(), "give RUN_DIR_OR_TLOG... or --fly MISSION"),
        (IdentifyRequest(sources=[tmp_path], axes="x,q"), "--axes: unknown axis 'q'"),
        (IdentifyRequest(sources=[tmp_path], max_delay=3.0), r"--max-delay: must be in \(0, 2\]"),
        (IdentifyRequest(sources=[tmp_path], out=tmp_path), "apply to --fly only"),
        (IdentifyRequest(fly=HOVER, lockstep=True, speed=2.0), "exclude each other"),
    ):
        with pytest.raises(BadInput, match=match):
            identify(req)


def test_identify_names_an_unreadable_source(tmp_path: Path) -> None:
    with pytest.raises(BadInput, match=r"error: .*no telemetry\.tlog in this directory"):
        identify(IdentifyRequest(sources=[tmp_path]))


def test_check_returns_an_exit_code(capsys: pytest.CaptureFixture) -> None:
    """A valid fleet is OK, the same fleet under ``strict`` (its references collide: a
    warning) refused with the reason on stderr; a bad --origin is BadInput."""
    from gcs.check import check

    assert check(SWAP) is ExitCode.OK
    assert capsys.readouterr().out.rstrip().endswith("fleet valid (1 warning(s))")
    assert check(SWAP, strict=True) is ExitCode.BAD_INPUT
    assert capsys.readouterr().err.startswith("fleet refused (--strict: warnings are errors): ")
    with pytest.raises(BadInput, match="^invalid mission: "):
        check(HOVER, origin="north")


def test_web_flags_without_web_are_refused_only_when_given(tmp_path: Path) -> None:
    assert web_from_flags(WebFlags(), tmp_path) is None
    assert web_from_flags(WebFlags(token="t"), tmp_path) is None  # GCS_WEB_TOKEN may be set
    with pytest.raises(WebError, match="--web-public, --web-tiles needs --web"):
        web_from_flags(WebFlags(public=True, tiles="http://x/{z}/{x}/{y}.png"), tmp_path)
    opts = web_from_flags(WebFlags("127.0.0.1:0"), tmp_path)
    assert opts is not None and opts.runs_root == tmp_path
