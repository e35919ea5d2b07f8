"""The ArduPilot (ArduCopter) autopilot module: link-level facts checked against pymavlink's
ardupilotmega dialect and MAVProxy's mode map (independent of mavcommon), and the flight
sequences run through the engine over the fake link's ArduCopter dialect
(tests/gcs/fake_link.py: PreArm window, no position before the EKF, NAV_TAKEOFF, GUID_TIMEOUT,
BRAKE, LAND + DISARM_DELAY)."""

from __future__ import annotations

import functools
import json
import os
import threading
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from fake_link import AP_BRAKE, AP_GUIDED, AP_LAND, MODE_HOLD, FakeLink  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as apm  # noqa: E402
from test_engine_session import LawController  # noqa: E402

from gcs.autopilot import ARDUPILOT, PX4, autopilot_for  # noqa: E402
from gcs.autopilot import ardupilot as ap_module  # noqa: E402
from gcs.engine import FlightSession, Outcome, Result, run_mission  # noqa: E402
from gcs.engine.state import FlightState  # noqa: E402
from gcs.engine.watchdog import StreamWatchdog  # noqa: E402
from gcs.mission import Mission, load_mission  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SPEED = 5.0


@pytest.fixture()
def hover() -> Mission:
    return load_mission(ROOT / "missions" / "hover.toml")


def ardu(**kw: Any) -> Any:
    return functools.partial(FakeLink, autopilot="ardupilot", **kw)


def fly(mission: Mission, tmp_path: Path, factory: Any, **kw: Any):
    kw.setdefault("controller_factory", LawController)
    return run_mission(
        mission, "fake:", tmp_path / "run", time_scale=SPEED, link_factory=factory, **kw
    )


def events(tmp_path: Path) -> str:
    return (tmp_path / "run" / "events.jsonl").read_text()


# ------------------------------------------------------------------ link-level facts
def test_copter_modes_match_ardupilot_numbers():
    assert autopilot_for(apm.MAV_AUTOPILOT_ARDUPILOTMEGA) is ARDUPILOT
    assert ARDUPILOT.custom_mode(ARDUPILOT.external_mode) == apm.COPTER_MODE_GUIDED == 4
    assert ARDUPILOT.custom_mode(ARDUPILOT.hold_mode) == apm.COPTER_MODE_BRAKE == 17
    assert ARDUPILOT.custom_mode(ARDUPILOT.land_mode) == apm.COPTER_MODE_LAND == 9
    for number in (0, 2, 3, 4, 5, 6, 9, 16, 17, 21):  # MAVProxy's names for the same numbers
        assert ARDUPILOT.mode_name(number) == mavutil.mode_mapping_acm[number]
    assert (ARDUPILOT.external_name, ARDUPILOT.hold_name, ARDUPILOT.land_name) == (
        "GUIDED",
        "BRAKE",
        "LAND",
    )
    # custom_mode is the number itself: nothing is masked
    assert ARDUPILOT.in_mode(4, ARDUPILOT.external_mode)
    assert not ARDUPILOT.in_mode(4 | (1 << 16), ARDUPILOT.external_mode)
    with pytest.raises(ValueError):
        ARDUPILOT.custom_mode((4, 0))


def test_do_set_mode_params_and_setpoint():
    # MAV_CMD_DO_SET_MODE: param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = mode number
    assert ARDUPILOT.set_mode_params(ARDUPILOT.hold_mode) == (
        float(apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
        17.0,
        0.0,
    )
    assert ARDUPILOT.setpoint_frame == apm.MAV_FRAME_BODY_NED
    ignored = (
        apm.POSITION_TARGET_TYPEMASK_X_IGNORE
        | apm.POSITION_TARGET_TYPEMASK_Y_IGNORE
        | apm.POSITION_TARGET_TYPEMASK_Z_IGNORE
        | apm.POSITION_TARGET_TYPEMASK_AX_IGNORE
        | apm.POSITION_TARGET_TYPEMASK_AY_IGNORE
        | apm.POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | apm.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    )
    assert ARDUPILOT.setpoint_type_mask == ignored == 1479
    # failsafe semantics: GUIDED has no stream-loss failsafe that leaves the mode; PX4 does
    assert not ARDUPILOT.vehicle_stream_failsafe and PX4.vehicle_stream_failsafe
    assert ARDUPILOT.stream_timeout_param == "GUID_TIMEOUT"


def test_streams_requested_with_set_message_interval():
    rates = ARDUPILOT.telemetry_rates(50.0)
    assert rates[apm.MAVLINK_MSG_ID_ATTITUDE] == rates[apm.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == 50
    keys = list(rates)
    assert keys.index(apm.MAVLINK_MSG_ID_ATTITUDE) < keys.index(
        apm.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    )
    for mid in (apm.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, apm.MAVLINK_MSG_ID_SYS_STATUS,
                apm.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
        assert 0 < rates[mid] < 50


# ------------------------------------------------------------------ flights on the fake
def test_headless_flight_on_ardupilot(hover, tmp_path):
    """The whole ArduCopter sequence: position after the EKF, GUID_TIMEOUT 1 s at preflight,
    GUIDED, arming retried through the PreArm window, NAV_TAKEOFF (no setpoint before it),
    tracking in GUIDED, BRAKE, LAND, disarmed, GUID_TIMEOUT restored."""
    links: list[FakeLink] = []

    def factory(*a: Any, **kw: Any) -> FakeLink:
        link = FakeLink(*a, autopilot="ardupilot", prearm_s=6.0, ekf_s=1.5, **kw)
        links.append(link)
        return link

    res = fly(hover, tmp_path, factory)
    assert res.result == Result.COMPLETED and res.within_limits, res.reason
    link = links[0]
    s = res.summary
    assert s["ended_landed_disarmed"] is True and not link.telemetry().armed
    assert s["autopilot"] == "ArduPilot"
    assert s["autopilot_modes"] == {"external": "GUIDED", "hold": "BRAKE", "land": "LAND"}
    assert s["autopilot_params"] == {"GUID_TIMEOUT": {"before": 3.0, "restored": True}}
    assert s["duration_s"] == pytest.approx(hover.plan.track_duration_s, abs=0.1)
    # GUID_TIMEOUT: 1 s before arming, 3 s again after landing
    assert [(n, v) for _t, n, v in link.param_log] == [("GUID_TIMEOUT", 1.0), ("GUID_TIMEOUT", 3.0)]
    # modes: GUIDED to arm and take off, BRAKE after the climb, GUIDED to track, BRAKE, LAND
    seq = [m for i, m in enumerate(link.mode_requests) if i == 0 or m != link.mode_requests[i - 1]]
    assert seq == [AP_GUIDED, AP_BRAKE, AP_GUIDED, AP_BRAKE, AP_LAND]
    takeoffs = [t for t, c in link.commands if c == apm.MAV_CMD_NAV_TAKEOFF]
    assert len(takeoffs) == 1
    # arming was refused by PreArm at first, retried, then accepted
    log = events(tmp_path)
    assert "PreArm: EKF3 waiting for GPS config data" in log and "retrying" in log
    assert '"kind": "command_failed"' not in log
    assert "GUID_TIMEOUT 3 -> 1 s (confirmed)" in log
    # no setpoint went out before the take-off command (GUIDED ignores them on the ground)
    assert link.first_setpoint_ms is not None and link.first_setpoint_ms > takeoffs[0]


def test_position_estimate_wait_shows_progress(hover, tmp_path):
    res = fly(hover, tmp_path, ardu(prearm_s=0.0, ekf_s=12.0))
    assert res.result == Result.COMPLETED, res.reason
    log = events(tmp_path)
    assert "waiting for LOCAL_POSITION_NED" in log and "position estimate after" in log


def test_prearm_never_clears_fails_with_the_vehicles_reason(hover, tmp_path, monkeypatch):
    monkeypatch.setattr(ap_module, "ARM_RETRY_S", 10.0)
    t0 = time.monotonic()
    res = fly(hover, tmp_path, ardu(prearm_s=1e9))
    assert res.result == Result.FAILED
    assert "PreArm: EKF3 waiting for GPS config data" in res.reason
    assert "still refused after" in res.reason
    assert time.monotonic() - t0 < 30.0


def test_guid_timeout_not_settable_blocks_preflight(hover, tmp_path):
    links: list[FakeLink] = []

    def factory(*a: Any, **kw: Any) -> FakeLink:
        link = FakeLink(*a, autopilot="ardupilot", prearm_s=0.0, **kw)
        link.set_param = lambda *_a, **_k: 3.0  # type: ignore[method-assign]  # refuses
        links.append(link)
        return link

    res = fly(hover, tmp_path, factory)
    assert res.result == Result.FAILED and "failsafe" in res.reason, res.reason
    assert "GUID_TIMEOUT 3 s could not be set to 1 s" in res.reason
    assert not any(c == apm.MAV_CMD_NAV_TAKEOFF for _t, c in links[0].commands)
    assert not links[0].telemetry().armed


def test_keep_guid_timeout_leaves_it_set(hover, tmp_path):
    links: list[FakeLink] = []

    def factory(*a: Any, **kw: Any) -> FakeLink:
        links.append(FakeLink(*a, autopilot="ardupilot", prearm_s=0.0, **kw))
        return links[-1]

    res = fly(hover, tmp_path, factory, restore_params=False)
    assert res.result == Result.COMPLETED, res.reason
    assert links[0].params["GUID_TIMEOUT"] == 1.0
    assert res.summary["autopilot_params"] == {
        "GUID_TIMEOUT": {"before": 3.0, "restored": False}
    }


def _stalled_flight(mission: Mission, tmp_path: Path, factory: Any) -> tuple[Any, FakeLink]:
    """Fly until tracking, then block the controller for 0.5 s wall (5 s of vehicle time)."""
    block = threading.Event()
    stalled = threading.Event()

    class Stalling(LawController):
        def step(self, x: np.ndarray, t: float, reference: Any) -> Any:
            if t > 2.0 and not stalled.is_set():
                stalled.set()
                block.wait(0.5)
            return super().step(x, t, reference)

    s = FlightSession(
        mission,
        "fake:",
        tmp_path / "run",
        time_scale=SPEED,
        link_factory=factory,
        controller_factory=Stalling,
    )
    try:
        s.connect()
        assert s.preflight().ok
        s.arm()
        s.takeoff()
        link = FakeLink.last
        assert link is not None
        outcome = s.start_mission()
        return outcome, link
    finally:
        s.close()


def test_a_stalled_loop_makes_the_station_brake_on_ardupilot(hover, tmp_path):
    outcome, link = _stalled_flight(hover, tmp_path, ardu(prearm_s=0.0))
    # the watchdog commanded BRAKE while the loop was stuck; the loop then found the
    # vehicle out of GUIDED and stopped the mission
    assert outcome == Outcome.ABORTED
    log = events(tmp_path)
    assert "station stalled" in log and "the station commanded BRAKE" in log
    assert "vehicle left GUIDED (now BRAKE)" in log
    i = link.mode_requests.index(AP_GUIDED, 2)  # the tracking GUIDED
    assert link.mode_requests[i + 1] == AP_BRAKE


def test_a_stalled_loop_on_px4_is_left_to_the_vehicles_failsafe(hover, tmp_path):
    outcome, link = _stalled_flight(hover, tmp_path, FakeLink)
    assert outcome == Outcome.ABORTED
    log = events(tmp_path)
    assert "station stalled" not in log and "left OFFBOARD" in log
    # the only Hold requests are the station's own (take-off end, abort), not a watchdog's
    assert "the station commanded" not in log
    assert MODE_HOLD in link.mode_requests


def test_watchdog_fires_once_per_stall_and_only_while_streaming():
    """A stall is 1 s of vehicle time without a setpoint on the vehicle's clock (ms), or the
    watchdog itself not running for 1 s of vehicle time (wall x speed, >= 0.3 s wall)."""
    state = FlightState()
    calls: list[str] = []

    class Proc:
        def stream_stopped(self, why: str) -> bool:
            calls.append(why)
            return True

    wd = StreamWatchdog(state, Proc(), time_scale=2.0)  # type: ignore[arg-type]
    assert wd.limit_gap_wall_s == pytest.approx(0.5)
    assert not wd.check(100_000.0, own_gap_wall_s=5.0)  # no stream running
    state.stream_send_vehicle_ms = 100_000.0
    assert not wd.check(None) and not wd.check(100_900.0, own_gap_wall_s=0.4)
    assert wd.check(101_200.0) and len(calls) == 1 and "1.20 s" in calls[0]
    assert not wd.check(102_000.0)  # once per stall
    # the station stopped as a whole: its telemetry backlog hides the gap, its own does not
    state.stream_send_vehicle_ms = 102_000.0
    assert wd.check(102_020.0, own_gap_wall_s=1.5) and "3.00 s" in calls[-1]
    assert wd.fired == 2
    # fast vehicles: the own-gap rule never goes below 0.3 s wall (scheduling jitter)
    assert StreamWatchdog(state, Proc(), time_scale=10.0).limit_gap_wall_s == 0.3  # type: ignore[arg-type]


def test_gcs_check_lists_what_differs_per_autopilot():
    from typer.testing import CliRunner

    from gcs.cli import app

    res = CliRunner().invoke(app, ["check", str(ROOT / "missions" / "hover.toml")])
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    ardu = [ln for ln in lines if ln.strip().startswith("ArduPilot:")]
    px4 = [ln for ln in lines if ln.strip().startswith("PX4:")]
    assert ardu and px4
    text = "\n".join(ardu)
    for fact in ("tcp:127.0.0.1:5760", "udpin:0.0.0.0:14550", "GUIDED", "BRAKE", "GUID_TIMEOUT"):
        assert fact in text, fact
    assert "14540" in "\n".join(px4) and "COM_OF_LOSS_T" in "\n".join(px4)


@pytest.mark.integration
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_tui_flies_an_ardupilot_mock(tmp_path):
    """`gcs fly --connect` on the ArduPilot mock: the Vehicle panel names the autopilot and
    its modes; take-off, start (GUIDED), pause (BRAKE), resume, land (LAND) from the keys."""
    import asyncio

    from test_tui import SIZE, text_of
    from test_tui import wait_until as tui_wait

    from gcs.tui.app import FlightScreen, GroundStationApp
    from gcs.tui.screens import ConfirmScreen, PreflightScreen
    from gcs.tui.session import SessionAdapter
    from gcs.tui.widgets import StatusPanel
    from sitl_mock.testing import running_mock

    speed = 2.0
    mission = ROOT / "missions" / "hover.toml"

    async def fly_it(app: GroundStationApp) -> None:
        async with app.run_test(size=SIZE) as pilot:
            await tui_wait(pilot, lambda: isinstance(app.screen, FlightScreen), 10, "screen")
            await pilot.press("c")
            await tui_wait(pilot, lambda: isinstance(app.screen, PreflightScreen), 90, "preflight")
            assert app.preflight.ok, app.preflight
            await pilot.press("enter")
            status = app.screen.query_one(StatusPanel)
            await tui_wait(
                pilot, lambda: "GUIDED, hold BRAKE, land LAND" in text_of(status), 10, "modes"
            )
            assert "ArduPilot" in text_of(status)
            for key, until, what in (
                ("t", lambda: app.view.phase == "ready" and app.view.mode == "BRAKE", "take-off"),
                ("s", lambda: app.view.mode == "GUIDED" and app.view.elapsed_s > 1.0, "tracking"),
            ):
                await pilot.press(key)
                await tui_wait(pilot, lambda: isinstance(app.screen, ConfirmScreen), 5, "confirm")
                await pilot.press("y")
                await tui_wait(pilot, until, 90, what)
            await pilot.press("p")
            await tui_wait(pilot, lambda: app.view.mode == "BRAKE", 20, "Hold (BRAKE)")
            await pilot.press("p")
            await tui_wait(pilot, lambda: app.view.mode == "GUIDED", 20, "resumed in GUIDED")
            await pilot.press("l")
            await tui_wait(
                pilot,
                lambda: app.view.landed == "ON_GROUND" and not app.view.armed,
                90,
                "landed and disarmed",
            )
            assert app.view.mode == "LAND"
            await pilot.press("q")
            await tui_wait(pilot, lambda: not app.is_running, 20, "app to exit")

    with running_mock(
        speed=speed, mission=str(mission), autopilot="ardupilot", prearm_s=2
    ) as vehicle:
        url = vehicle.api_url
        app = GroundStationApp(
            mission_path=mission,
            connect_url=url,
            speed=speed,
            session_factory=lambda m: SessionAdapter(
                m, url=url, speed=speed, run_dir=tmp_path / "run"
            ),
        )
        asyncio.run(fly_it(app))
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["autopilot"] == "ArduPilot"


@pytest.mark.integration
def test_link_reads_and_sets_parameters_on_the_ardupilot_mock(tmp_path):
    """VehicleLink.get_param / set_param over UDP against the mock's PARAM protocol:
    PARAM_REQUEST_READ and PARAM_SET each answered by a PARAM_VALUE."""
    from gcs.link import VehicleLink
    from sitl_mock.testing import running_mock

    with running_mock(speed=1, autopilot="ardupilot", prearm_s=0,
                      log=str(tmp_path / "mock")) as mock:
        link = VehicleLink(mock.api_url)
        link.start()
        try:
            link.wait_heartbeat(10.0)
            assert link.autopilot is ARDUPILOT
            assert link.get_param("GUID_TIMEOUT") == pytest.approx(3.0)
            assert link.set_param("GUID_TIMEOUT", 1.0) == pytest.approx(1.0)
            assert link.get_param("GUID_TIMEOUT") == pytest.approx(1.0)
            assert link.get_param("NO_SUCH_PARAM", timeout_wall_s=0.3, retries=0) is None
            # several at once, a batch of 2 in flight: the known answered, the unknown None
            got = link.get_params(["GUID_TIMEOUT", "NO_SUCH_PARAM", "WPNAV_SPEED", "NOPE_2"],
                                  timeout_wall_s=0.5, retries=1, batch=2)
            assert got["GUID_TIMEOUT"] == pytest.approx(1.0) and got["WPNAV_SPEED"] > 0
            assert got["NO_SUCH_PARAM"] is None and got["NOPE_2"] is None
        finally:
            link.close()
        # from the mock's tlog: every request on the wire, the unknown ones sent once per try
        from pymavlink import mavutil

        reads: list[str] = []
        log = mavutil.mavlink_connection(str(tmp_path / "mock" / "traffic.tlog"))
        while (m := log.recv_match(type="PARAM_REQUEST_READ")) is not None:
            reads.append(m.param_id)
        assert reads.count("NOPE_2") == 2 and reads.count("NO_SUCH_PARAM") == 3


# ------------------------------------------------------------------ a lost land confirmation
def _ack_lost_on_land(autopilot: str, takes_it: bool) -> Any:
    """A FakeLink whose land-mode request loses its ACK and the HEARTBEATs that would confirm
    it: the vehicle takes the mode (``takes_it``) or never hears it."""
    from gcs.link.commands import CommandResult

    def factory(*a: Any, **kw: Any) -> FakeLink:
        link = FakeLink(*a, autopilot=autopilot, prearm_s=0.0, **kw)
        real = link.set_mode

        def set_mode(mode: tuple[int, ...], **k: Any) -> tuple[bool, CommandResult]:
            if mode != link.autopilot.land_mode:
                return real(mode, **k)
            if takes_it:
                link._request_mode(mode)  # the vehicle lands; its answer is lost
            link.wait_for(lambda _s: False, k.get("timeout_wall_s", 3.0))  # waited in vain
            return False, CommandResult(apm.MAV_CMD_DO_SET_MODE, None, (), 3)

        link.set_mode = set_mode  # type: ignore[method-assign]
        return link

    return factory


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_landing_whose_confirmation_is_lost_goes_on(hover, tmp_path, autopilot):
    """The land mode's ACK and HEARTBEATs lost, the vehicle landing all the same: the station
    sees it landing or down, says so, and completes (it does not call the flight failed)."""
    res = fly(hover, tmp_path, _ack_lost_on_land(autopilot, takes_it=True))
    assert res.result == Result.COMPLETED, res.reason
    assert '"land_unconfirmed"' in events(tmp_path)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_land_mode_never_taken_is_still_a_failure(hover, tmp_path, autopilot):
    res = fly(hover, tmp_path, _ack_lost_on_land(autopilot, takes_it=False))
    assert res.result != Result.COMPLETED or not res.within_limits, res.reason
    assert "not confirmed" in res.reason
    assert '"land_unconfirmed"' not in events(tmp_path)
