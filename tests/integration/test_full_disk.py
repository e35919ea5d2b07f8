"""A disk that fills mid-flight (issue 26, item 4), in lockstep flights: the flight and its
safety go on (the vehicle lands and disarms as planned, no failsafe), the record says it is
incomplete and where it stopped, what was written before is whole (every tlog record, every
control.csv row), and a run directory is never left looking complete when it is not (no
summary.json when it could not be written, no temporary file, exit 1).

Two ways to fill the disk: :func:`gcs.testing.simulated_full_disk` (in-process, any user:
only the tlog fills, so summary.json still fits and says where the record stopped), and a real
400 KiB tmpfs under `gcs run` (root only; skipped with the reason when it cannot be mounted),
where the station, the bundled mock and the summary all meet ENOSPC."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs.record import read_control_csv
from gcs.testing import fly_lockstep, simulated_full_disk

ROOT = Path(__file__).resolve().parents[2]
HOVER = ROOT / "missions" / "hover.toml"

pytestmark = [pytest.mark.integration]


def _tlog_frames(path: Path) -> tuple[int, int]:
    """(records, bytes they span), each record an 8-byte timestamp and one MAVLink frame
    that decodes: a whole tlog spans its last byte."""
    data = path.read_bytes()
    mav = mavutil.mavlink.MAVLink(None)
    pos = n = 0
    while pos + 8 < len(data):
        magic, length = data[pos + 8], data[pos + 9]
        if magic == 0xFD:
            size = 12 + length + (13 if data[pos + 10] & 1 else 0)
        elif magic == 0xFE:
            size = 8 + length
        else:
            break
        if pos + 8 + size > len(data):
            break
        mav.decode(bytearray(data[pos + 8:pos + 8 + size]))
        pos += 8 + size
        n += 1
    return n, pos


def _whole_csv(path: Path) -> int:
    """The number of data rows of a CSV whose every line is whole (CRLF-ended, the header's
    field count)."""
    raw = path.read_bytes()
    assert raw.endswith(b"\r\n"), f"{path.name} ends in a torn line"
    lines = raw.split(b"\r\n")[:-1]
    width = lines[0].count(b",")
    assert all(ln.count(b",") == width for ln in lines), f"{path.name}: a row of another width"
    return len(lines) - 1


def test_a_filling_disk_costs_the_record_not_the_flight(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with simulated_full_disk(out, 100_000, names=["telemetry.tlog"]):
        f = fly_lockstep(HOVER, out)
    s = f.summary
    # the flight went on: flown to the end, landed, disarmed, no failsafe on the vehicle
    assert (f.result, f.reason) == ("completed", "mission flown")
    assert s["ended_landed_disarmed"] is True and s["within_limits"] is True
    assert f.mock_summary["arms"] == 1 and f.mock_summary["disarms"] == 1
    assert f.mock_summary["failsafes"] == []
    # ... but the record is incomplete, and says where it stopped
    assert f.exit_code == 1
    rec = s["record"]
    assert rec["complete"] is False and rec["failed_files"] == ["telemetry.tlog"]
    first = rec["first_failure"]
    assert first["file"] == "telemetry.tlog" and first["error"].startswith("[Errno 28]")
    timeline = {p["phase"]: p["t_vehicle_s"] for p in s["phase_timeline"]}
    assert timeline["takeoff"] < first["t_vehicle_s"] < timeline["end"]
    assert rec["dropped_writes"] > 100
    # what was written is whole: the tlog to its last byte, every control.csv row
    assert (out / "telemetry.tlog").stat().st_size <= 100_000
    n, end = _tlog_frames(out / "telemetry.tlog")
    assert n > 500 and end == (out / "telemetry.tlog").stat().st_size
    rows = _whole_csv(out / "control.csv")
    assert rows == len(read_control_csv(out / "control.csv")["step"]) > 100
    # the whole-flight series stops where the tlog did
    flight = read_control_csv(out / "flight.csv")
    assert flight["t_vehicle_s"][-1] <= first["t_vehicle_s"] + 0.1
    assert not list(out.rglob("*.tmp"))


@pytest.fixture
def small_tmpfs(tmp_path: Path):  # noqa: ANN201 - yields a Path
    """A 400 KiB tmpfs (a hover flight's record and the mock's log need about 900 KiB);
    skipped with the reason when it cannot be mounted; unmounted afterwards."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    try:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=400k", "tmpfs", str(mnt)],
                           capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"cannot mount a tmpfs: {exc}")
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs (needs root): {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True, timeout=10)


def test_a_real_full_disk_under_gcs_run(small_tmpfs: Path) -> None:
    out = small_tmpfs / "run"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "run", str(HOVER), "--headless", "--lockstep",
         "--out", str(out)], capture_output=True, text=True, timeout=180, env=env, cwd=ROOT)
    err = proc.stderr
    assert proc.returncode == 1, err
    assert "Traceback" not in err and "internal error" not in err
    # the flight went on to its end, on the ground and disarmed
    assert "landed: landed and disarmed" in err and "completed: mission flown" in err
    # the record is incomplete and said so; no summary.json, so it does not look complete
    assert f"gcs: {out / 'summary.json'} not written ([Errno 28]" in err
    assert "record incomplete: " in err
    assert not (out / "summary.json").exists() and not list(out.rglob("*.tmp"))
    # what was written is whole
    n, end = _tlog_frames(out / "telemetry.tlog")
    assert n > 100 and end == (out / "telemetry.tlog").stat().st_size
    assert _whole_csv(out / "control.csv") > 0
    # the mock met the full disk too and flew on: its log whole, no error in its stderr
    mock_err = (out / "mock" / "stderr.txt").read_text()
    assert "internal error" not in mock_err and "Traceback" not in mock_err
    assert _whole_csv(out / "mock" / "state.csv") > 0
