"""gcs identify on the autopilot's own logs: ULog and DataFlash read by content; a known
first-order plant written as each recovered; bad logs refused with exit 2 and the reason;
and a tlog and the mock's onboard log of the same lockstep flight fitting alike."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from gcs.cli import app
from gcs.identify.onboard import LogKind, sniff
from sitl_mock.log_formats import DataFlashWriter, ULogWriter
from sitl_mock.onboard_log import DF_MESSAGES, ULOG_TOPICS

TAU, GAIN, DT = 0.4, 0.9, 0.02


def _plant(seconds: float = 60.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times, forward command (steps every 2 s) and the response of tau v' = -v + gain u,
    flown at 2 m height (z NED -2 after 1 s) heading north."""
    t = np.arange(0.0, seconds, DT)
    rng = np.random.default_rng(1)
    levels = rng.uniform(-1, 1, int(seconds / 2) + 1)
    u = levels[(t // 2).astype(int)]
    v = np.zeros_like(t)
    a = math.exp(-DT / TAU)
    for k in range(1, len(t)):
        v[k] = a * v[k - 1] + (1 - a) * GAIN * u[k - 1]
    return t, u, v


def synth_ulog(path: Path, *, fixed_wing: bool = False, setpoints: bool = True,
               fly: bool = True) -> Path:
    t, u, v = _plant()
    w = ULogWriter(0)
    for name, fields in ULOG_TOPICS.items():
        w.topic(name, fields)
    nan3 = [math.nan] * 3
    w.data("vehicle_status", [0, 14, 2, 2 if fixed_wing else 1, False])
    for k, tk in enumerate(t):
        us = int(tk * 1e6) + 1
        z = -2.0 if (fly and tk > 1.0) else 0.0
        w.data("vehicle_local_position", [us, 0.0, 0.0, z, v[k], 0.0, 0.0, 0.0,
                                          True, True, True, True])
        w.data("vehicle_attitude", [us, 1.0, 0.0, 0.0, 0.0])
        w.data("vehicle_angular_velocity", [us, us, 0.0, 0.0, 0.0])
        if setpoints:
            w.data("trajectory_setpoint", [us, *nan3, u[k], 0.0, 0.0, *nan3, *nan3,
                                           math.nan, 0.0])
    path.write_bytes(w.buf)
    return path


def synth_bin(path: Path, *, vehicle: str = "ArduCopter", guided: bool = True) -> Path:
    t, u, v = _plant()
    w = DataFlashWriter()
    for name, fmt, cols in DF_MESSAGES:
        w.define(name, fmt, cols)
    w.write("MSG", 0, f"{vehicle} V4.6.0")
    w.write("MODE", 1, 4 if guided else 5, 4 if guided else 5, 2)
    for k, tk in enumerate(t):
        us = int(tk * 1e6) + 2
        pd = -2.0 if tk > 1.0 else 0.0
        w.write("XKF1", us, 0, 0, 0, 0, v[k], 0, 0, 0, 0, 0, pd, 0, 0, 0, 0)
        w.write("RATE", us, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        w.write("GUIP", us, 4, 0, 0, 0, 0, u[k], 0, 0, 0, 0, 0)
    path.write_bytes(w.buf)
    return path


def _identify(*args: str) -> tuple[int, str]:
    res = CliRunner().invoke(app, ["identify", *args, "--axes", "x"])
    assert "Traceback" not in res.output, res.output
    return res.exit_code, res.output


@pytest.mark.parametrize("make", [synth_ulog, synth_bin], ids=["ulog", "dataflash"])
def test_a_known_plant_is_recovered_from_either_format(make, tmp_path: Path) -> None:
    f = make(tmp_path / "flight.log")  # the name says nothing: read by content
    assert sniff(f) is (LogKind.ULOG if make is synth_ulog else LogKind.DATAFLASH)
    code, out = _identify(str(f), "--json", str(tmp_path / "fit.json"))
    assert code == 0, out
    x = json.loads((tmp_path / "fit.json").read_text())["axes"]["x"]
    assert x["tau_s"] == pytest.approx(TAU, rel=0.01)
    assert x["gain"] == pytest.approx(GAIN, rel=0.01)


def _corrupt(p: Path) -> Path:
    p.write_bytes(b"ULog\x01\x12\x35\x01" + bytes(range(256)) * 20)
    return p


def _truncated(p: Path) -> Path:
    full = synth_ulog(p).read_bytes()
    p.write_bytes(full[:600])
    return p


BAD = {
    "empty": (lambda p: (p.write_bytes(b""), p)[1], "empty file"),
    "corrupted": (_corrupt, "ULog"),
    "truncated": (_truncated, "no vehicle_local_position"),
    "fixed wing": (lambda p: synth_ulog(p, fixed_wing=True), "fixed-wing"),
    "never flew": (lambda p: synth_ulog(p, fly=False), "never flew"),
    "no setpoints": (lambda p: synth_ulog(p, setpoints=False),
                     "no trajectory_setpoint data"),
    "a plane": (lambda p: synth_bin(p, vehicle="ArduPlane"), "ArduPlane"),
    "never guided": (lambda p: synth_bin(p, guided=False), "no usable samples"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_logs_exit_2_with_the_reason(case: str, tmp_path: Path) -> None:
    make, says = BAD[case]
    f = make(tmp_path / "bad.ulg")
    code, out = _identify(str(f))
    assert code == 2 and says in out, out


def test_a_missing_topic_names_what_was_found(tmp_path: Path) -> None:
    code, out = _identify(str(synth_ulog(tmp_path / "a.ulg", setpoints=False)))
    assert code == 2
    assert "trajectory_setpoint not found" in out and "vehicle_local_position 60.0 s" in out


def _fit(path: Path, json_out: Path) -> dict:
    proc = subprocess.run([sys.executable, "-m", "gcs.cli", "identify", str(path), "--json",
                           str(json_out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads(json_out.read_text())["axes"]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_tlog_and_onboard_log_of_one_flight_fit_alike(autopilot: str, tmp_path: Path) -> None:
    """The identification excitation flown in lockstep against the mock: its tlog and its
    own ULog or DataFlash log agree by :data:`MOCK_AGREE` (on ArduPilot the yaw input is the
    logged heading target's rate)."""
    run = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "gcs.cli", "identify", "--fly",
                           "missions/circle.toml", "--lockstep", "--mock-option",
                           f"autopilot={autopilot}", "--out", str(run)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    (log,) = (run / "mock" / "onboard").glob("*.ulg" if autopilot == "px4" else "*.bin")
    a = _fit(run, tmp_path / "tlog.json")
    b = _fit(log, tmp_path / "onboard.json")
    for ax, (d_tau, d_gain) in MOCK_AGREE[autopilot].items():
        assert abs(b[ax]["tau_s"] / a[ax]["tau_s"] - 1) <= d_tau, (ax, b[ax], a[ax])
        assert abs(b[ax]["gain"] / a[ax]["gain"] - 1) <= d_gain, (ax, b[ax], a[ax])


#: dialect -> axis -> the largest relative (tau, gain) difference of the onboard log's fit to
#: the tlog's (docs/vehicle-files.md: the measured one rounded up). The mock logs as the real
#: autopilots do: PX4 its setpoint at 5 and 10 Hz (the onboard tau comes out shorter, as on
#: PX4 SIH), ArduPilot every setpoint and its state at 10 Hz.
MOCK_AGREE = {
    "px4": {"x": (0.05, 0.01), "y": (0.15, 0.01), "z": (0.19, 0.05), "yaw": (0.12, 0.01)},
    "ardupilot": {"x": (0.02, 0.01), "y": (0.02, 0.01), "z": (0.02, 0.01), "yaw": (0.02, 0.01)},
}
