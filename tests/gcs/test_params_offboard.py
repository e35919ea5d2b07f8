"""The offboard-parameter checks against a mission: each rule's pass / warn / refuse, the
mock's defaults (the real autopilots'), `gcs check --connect` and the engine preflight."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from gcs.cli import app
from gcs.params.offboard import Dialect, Verdict, offboard_checks

PX4_DEFAULTS = {"MPC_XY_VEL_MAX": 12.0, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5,
                "MPC_YAWRAUTO_MAX": 60.0, "COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0,
                "COM_RCL_EXCEPT": 0, "COM_RC_LOSS_T": 0.5, "NAV_RCL_ACT": 2, "NAV_DLL_ACT": 0,
                "COM_DL_LOSS_T": 10}
AP_DEFAULTS = {"WPNAV_SPEED": 1000.0, "WPNAV_SPEED_UP": 250.0, "WPNAV_SPEED_DN": 150.0,
               "ANGLE_MAX": 3000, "ATC_SLEW_YAW": 6000.0, "GUID_TIMEOUT": 3.0,
               "FS_GCS_ENABLE": 0, "FS_GCS_TIMEOUT": 5.0}
U = np.array([1.0, 1.0, 1.0, 0.5])


def verdicts(dialect: Dialect, values: dict, u: np.ndarray = U, accel: float = 2.0,
             timeout: float = 0.5) -> dict[str, tuple[Verdict, str]]:
    return {c.name: (c.verdict, c.detail)
            for c in offboard_checks(dialect, values, u, accel, timeout)}


def test_px4_defaults_pass_but_rc_loss_warns() -> None:
    v = verdicts(Dialect.PX4, PX4_DEFAULTS)
    assert v["horizontal speed"][0] is Verdict.PASS
    assert v["station loss"][0] is Verdict.PASS
    assert "last setpoint for 1 s" in v["station loss"][1] and "Hold" in v["station loss"][1]
    assert v["RC loss in offboard"][0] is Verdict.WARN
    assert "COM_RCL_EXCEPT |= 4" in v["RC loss in offboard"][1]
    assert verdicts(Dialect.PX4, PX4_DEFAULTS | {"COM_RCL_EXCEPT": 4})[
        "RC loss in offboard"][0] is Verdict.PASS


@pytest.mark.parametrize(("change", "name", "verdict", "says"), [
    ({"MPC_XY_VEL_MAX": 0.8}, "horizontal speed", Verdict.REFUSE, "MPC_XY_VEL_MAX 0.8"),
    ({"MPC_XY_VEL_MAX": 1.2}, "horizontal speed", Verdict.WARN, "combined 1.41"),
    ({"MPC_Z_VEL_MAX_DN": 0.5}, "descent speed", Verdict.REFUSE, "set MPC_Z_VEL_MAX_DN >= 1"),
    ({"MPC_YAWRAUTO_MAX": 20.0}, "yaw rate", Verdict.WARN, "MPC_YAWRAUTO_MAX 20"),
    ({"COM_OF_LOSS_T": 10.0}, "station loss", Verdict.REFUSE, "set COM_OF_LOSS_T <= 3"),
    ({"COM_OF_LOSS_T": 0.2}, "station loss", Verdict.WARN, "telemetry timeout 0.5"),
    ({"COM_OBL_RC_ACT": 6}, "station loss", Verdict.REFUSE, "Terminate"),
    ({"COM_OBL_RC_ACT": 2}, "station loss", Verdict.WARN, "pilot on the sticks"),
    ({"COM_OBL_RC_ACT": None}, "station loss", Verdict.WARN, "not read"),
])
def test_px4_rules(change: dict, name: str, verdict: Verdict, says: str) -> None:
    got, detail = verdicts(Dialect.PX4, PX4_DEFAULTS | change)[name]
    assert got is verdict and says in detail, detail


@pytest.mark.parametrize(("change", "name", "verdict", "says"), [
    ({}, "station loss", Verdict.WARN, "FS_GCS_ENABLE 0"),
    ({"FS_GCS_ENABLE": 5, "GUID_TIMEOUT": 1.0}, "station loss", Verdict.PASS, "does Land"),
    ({"WPNAV_SPEED": 50.0}, "horizontal speed", Verdict.REFUSE, "WPNAV_SPEED >= 100"),
    ({"WPNAV_SPEED_UP": 80.0}, "climb speed", Verdict.REFUSE, "WPNAV_SPEED_UP 80 cm/s"),
    ({"ANGLE_MAX": 1000}, "lean angle", Verdict.WARN, "ANGLE_MAX >= 1200"),
    ({"GUID_TIMEOUT": 5.0}, "station loss", Verdict.REFUSE, "GUID_TIMEOUT 5 s"),
])
def test_ardupilot_rules(change: dict, name: str, verdict: Verdict, says: str) -> None:
    got, detail = verdicts(Dialect.ARDUPILOT, AP_DEFAULTS | change)[name]
    assert got is verdict and says in detail, detail


def test_the_mock_serves_the_real_defaults() -> None:
    from sitl_mock.ardupilot import PARAM_DEFS_ARDUPILOT
    from sitl_mock.params import PARAM_DEFS

    px4 = {d.name: d.default for d in PARAM_DEFS}
    ap = {d.name: d.default for d in PARAM_DEFS_ARDUPILOT}
    assert {k: px4[k] for k in PX4_DEFAULTS} == PX4_DEFAULTS
    assert {k: ap[k] for k in AP_DEFAULTS} == AP_DEFAULTS
    fence = {"FENCE_ENABLE": 0, "FENCE_TYPE": 7, "FENCE_ACTION": 1, "FENCE_ALT_MAX": 100.0,
             "FENCE_RADIUS": 300.0, "FENCE_MARGIN": 2.0}  # AC_Fence.cpp's defaults
    assert {k: ap[k] for k in fence} == fence
    assert {k: px4[k] for k in PX4_FENCE} == PX4_FENCE


def _check(args: list[str]) -> tuple[int, str]:
    res = CliRunner().invoke(app, ["check", "missions/hover.toml", *args])
    return res.exit_code, res.output


def test_gcs_check_connect_reads_the_vehicle() -> None:
    from sitl_mock.launcher import running_mock

    with running_mock(speed=1) as mock:
        code, out = _check(["--connect", mock.gcs_url])
    assert code == 0, out
    assert "offboard parameters of the PX4 vehicle" in out
    assert "PASS   station loss: if the station dies the vehicle flies its last setpoint " \
           "for 1 s" in out
    assert "WARN   RC loss in offboard" in out
    assert "PASS   autopilot fence: GF_MAX_HOR_DIST 0, GF_MAX_VER_DIST 0" in out
    with running_mock(speed=1, param=["GF_MAX_VER_DIST=1"]) as mock:
        code, out = _check(["--connect", mock.gcs_url])
    assert code == 2, out
    assert "REFUSE autopilot fence: the mission climbs to 1.5 m > GF_MAX_VER_DIST 1 m: " \
           "GF_ACTION 2 (Hold) would take over mid-mission; set GF_MAX_VER_DIST >= 2" in out
    with running_mock(speed=1, autopilot="ardupilot", prearm_s=0,
                      param=["WPNAV_SPEED=50"]) as mock:
        code, out = _check(["--connect", mock.gcs_url])
    assert code == 2, out
    assert "REFUSE horizontal speed: u_max forward/left 1 m/s > WPNAV_SPEED 50 cm/s" in out
    assert "mission refused: horizontal speed" in out
    assert "PASS   autopilot fence: FENCE_ENABLE 0" in out
    code, out = _check(["--connect", "udpin:127.0.0.1:9"])
    assert code == 2 and "no vehicle HEARTBEAT" in out


@pytest.mark.cpu_paced
def test_engine_preflight_refuses_a_terminating_loss_action(tmp_path: Path) -> None:
    """A lockstep flight against a mock whose COM_OBL_RC_ACT is Terminate: refused before
    arming, the line names the parameter and the fix."""
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "run", "missions/hover.toml", "--headless",
         "--lockstep", "--out", str(tmp_path), "--mock-option", "param=COM_OBL_RC_ACT=6"],
        capture_output=True, text=True, timeout=120)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0, out
    assert "COM_OBL_RC_ACT 6 (Terminate)" in out and "armed" not in out.split("preflight")[-1]


@pytest.mark.parametrize(("change", "reach", "top", "verdict", "says"), [
    ({}, 400.0, 5.0, Verdict.PASS, "FENCE_ENABLE 0"),
    ({"FENCE_ENABLE": 1}, 20.0, 5.0, Verdict.PASS, "inside the vehicle's fence"),
    ({"FENCE_ENABLE": 1}, 299.0, 5.0, Verdict.REFUSE, "set FENCE_RADIUS >= 301"),
    ({"FENCE_ENABLE": 1}, 20.0, 99.0, Verdict.REFUSE, "FENCE_ALT_MAX 100 m"),
    ({"FENCE_ENABLE": 1, "FENCE_TYPE": 4}, 400.0, 200.0, Verdict.PASS, "FENCE_TYPE 4"),
])
def test_ardupilot_fence(change: dict, reach: float, top: float, verdict: Verdict,
                         says: str) -> None:
    fence = {"FENCE_ENABLE": 0, "FENCE_TYPE": 7, "FENCE_ACTION": 1, "FENCE_ALT_MAX": 100.0,
             "FENCE_RADIUS": 300.0, "FENCE_MARGIN": 2.0}
    checks = offboard_checks(Dialect.ARDUPILOT, AP_DEFAULTS | fence | change, U, 2.0, 0.5,
                             reach, top)
    (c,) = [c for c in checks if c.name == "autopilot fence"]
    assert c.verdict is verdict and says in c.detail, c.detail


#: PX4's geofence_params.c defaults
PX4_FENCE = {"GF_ACTION": 2, "GF_MAX_HOR_DIST": 0.0, "GF_MAX_VER_DIST": 0.0}


@pytest.mark.parametrize(("change", "reach", "top", "verdict", "says"), [
    ({}, 400.0, 50.0, Verdict.PASS, "GF_MAX_HOR_DIST 0, GF_MAX_VER_DIST 0"),
    ({"GF_MAX_HOR_DIST": 50.0}, 20.0, 5.0, Verdict.PASS, "inside the vehicle's fence"),
    ({"GF_MAX_HOR_DIST": 50.0}, 50.5, 5.0, Verdict.REFUSE, "set GF_MAX_HOR_DIST >= 51"),
    ({"GF_MAX_VER_DIST": 10.0}, 20.0, 12.0, Verdict.REFUSE, "GF_ACTION 2 (Hold)"),
    ({"GF_MAX_VER_DIST": 10.0, "GF_ACTION": 1}, 20.0, 12.0, Verdict.WARN, "would report it"),
])
def test_px4_fence(change: dict, reach: float, top: float, verdict: Verdict,
                   says: str) -> None:
    checks = offboard_checks(Dialect.PX4, PX4_DEFAULTS | PX4_FENCE | change, U, 2.0, 0.5,
                             reach, top)
    (c,) = [c for c in checks if c.name == "autopilot fence"]
    assert c.verdict is verdict and says in c.detail, c.detail


#: the mock's parameters that are not the real SITL's default, and why (docs/sitl.md)
NOT_AS_SITL = {
    "px4": {"SYS_AUTOSTART": "the mock says 10016 (a quad SITL airframe), SIH is 10040",
            "FS_HOLD_LAND_T": "gone from PX4 main; the mock keeps its Hold-then-land timer"},
    "ardupilot": {
        "FENCE_RADIUS": "SITL's copter.parm sets 150; the mock has AC_Fence.cpp's 300",
        "SYSID_THISMAV": "MAV_SYSID in ArduPilot master (4.7-dev); the mock speaks 4.6",
        "SYSID_MYGCS": "MAV_GCS_SYSID in ArduPilot master (4.7-dev)",
        **{f"SR{n}_{s}": "MAV{n+1}_{s} in ArduPilot master (4.7-dev)"
           for n in range(3) for s in ("EXT_STAT", "POSITION", "EXTRA1", "EXTRA2", "EXTRA3")},
    },
}


@pytest.mark.parametrize(("autopilot", "fixture"), [("px4", "px4_sih.params"),
                                                      ("ardupilot", "arducopter_sitl.params")])
def test_the_mock_serves_what_the_real_sitl_served(autopilot: str, fixture: str) -> None:
    """Every parameter the mock serves under a real name has the value and the
    MAV_PARAM_TYPE the real SITL served (tests/fixtures/sitl, pulled with gcs params),
    except :data:`NOT_AS_SITL`."""
    from gcs.params import qgc
    from sitl_mock.ardupilot import PARAM_DEFS_ARDUPILOT, ArduPilotDialect
    from sitl_mock.params import PARAM_DEFS
    from sitl_mock.px4 import Px4Dialect

    real = qgc.read(Path(__file__).resolve().parents[1] / "fixtures" / "sitl" / fixture).params
    defs, dialect = ((PARAM_DEFS, Px4Dialect()) if autopilot == "px4"
                     else (PARAM_DEFS_ARDUPILOT, ArduPilotDialect()))
    served = [d for d in defs if not d.name.startswith("MOCK_")]
    odd = {d.name for d in served
           if d.name not in real or float(real[d.name].value) != pytest.approx(float(d.default))
           or dialect.encode_param(d, d.default)[1] != int(real[d.name].ptype)}
    assert odd == set(NOT_AS_SITL[autopilot]), odd ^ set(NOT_AS_SITL[autopilot])
    assert len(served) - len(odd) >= 20  # PX4 27, ArduCopter 23 held to the real SITL
