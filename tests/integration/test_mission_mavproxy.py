"""Issue 23's test: a mission uploaded to the mock with MAVProxy's ``wp load`` (and its fence
and rally points with ``fence load`` / ``rally load``) is read back by the station
(``gcs mission pull``) and flown on that vehicle (``gcs run --connect``). Also the command's
exit codes against a live vehicle: a refused push sends nothing (the vehicle's lists stay as
they were), a pull of an item the station cannot fly exits 2 naming it.

Wall clock (MAVProxy runs in real time); the mock runs at SPEED.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import MAVProxy  # noqa: F401  (dev extra; a missing install fails loudly)
import numpy as np
import pytest
from test_gcs_flight import ROOT, _env, run_gcs
from test_mock_mavproxy import MavProxy
from test_vehicle_mission import assert_same_mission
from tlog_flight import armed_flight, fence_margin

from gcs.mission import load_mission
from gcs.mission_import.cmd import import_file
from sitl_mock.testing import running_mock

pytestmark = [pytest.mark.integration, pytest.mark.slow]
SPEED = 4.0
DATA = ROOT / "tests" / "gcs" / "data"


def gcs_mission(*args: str) -> subprocess.CompletedProcess:
    """``gcs mission ARGS`` as a subprocess."""
    return subprocess.run([sys.executable, "-m", "gcs.cli", "mission", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120, env=_env())


def gcs_mission_here(*args: str) -> subprocess.CompletedProcess:
    """``gcs mission ARGS`` in this process (typer's runner: no interpreter start-up)."""
    from typer.testing import CliRunner

    from gcs.cli import app

    r = CliRunner().invoke(app, ["mission", *args])
    return subprocess.CompletedProcess(args, r.exit_code, r.stdout, r.stderr)


def test_mavproxy_wp_load_is_pulled_and_flown(tmp_path: Path) -> None:
    files = {}
    for name in ("vehicle_mission", "vehicle_fence", "vehicle_rally"):
        files[name] = tmp_path / f"{name}.waypoints"
        shutil.copy(DATA / f"{name}.waypoints", files[name])
    with running_mock(speed=SPEED, autopilot="ardupilot", prearm_s=2,
                      log=str(tmp_path / "mock")) as mock:
        with MavProxy(mock.gcs_url, tmp_path / "mavproxy") as mp:
            mp.expect(r"Detected vehicle 1:1", timeout=20)
            mp.send(f"wp load {files['vehicle_mission']}")
            mp.expect(r"Sent all 6 waypoints")
            mp.expect(r"Flight plan received")  # the vehicle's STATUSTEXT: the upload ended
            for module in ("fence", "rally"):  # not among the suite's default modules
                mp.send(f"module load {module}")
                mp.expect(rf"Loaded module {module}")
            mp.send(f"fence load {files['vehicle_fence']}")
            mp.expect(r"Sent all 5 fence")
            mp.send(f"rally load {files['vehicle_rally']}")
            mp.expect(r"Sent all 1 rally")
        pulled = tmp_path / "pulled.toml"
        res = gcs_mission("pull", mock.api_url, "-o", str(pulled))
        assert res.returncode == 0, res.stdout + res.stderr
        assert "pulled 6 mission, 5 fence, 1 rally item(s)" in res.stdout
        # the same mission as gcs import makes of the file MAVProxy loaded
        imported = tmp_path / "imported.toml"
        imported.write_text(import_file(files["vehicle_mission"])[0])
        assert_same_mission(pulled, imported, route_only=True)
        m = load_mission(pulled)
        assert [f.kind.value for f in m.safety.fences] == ["inclusion", "exclusion"]
        assert len(m.rally) == 1
        out = tmp_path / "run"
        fly = run_gcs(str(pulled), "--headless", "--connect", mock.api_url, "--speed",
                      str(SPEED), "--out", str(out), "--quiet")
        assert fly.returncode == 0, fly.stdout[-2000:] + fly.stderr[-2000:]
    track = armed_flight(out / "telemetry.tlog")
    for f in m.safety.fences:
        assert float(fence_margin(track.p, f).min()) > m.safety.fence_margin_m, f.name
    for i, wp in enumerate(m.reference.path.points):
        assert float(np.min(np.linalg.norm(track.p - wp, axis=1))) < 0.3, i


def test_bad_input_exits_2_and_leaves_the_vehicle_alone(tmp_path: Path) -> None:
    good = tmp_path / "good.toml"
    good.write_text(import_file(DATA / "vehicle_mission.waypoints")[0])
    circle = ROOT / "missions" / "circle.toml"  # a circle has no waypoint form
    broken = tmp_path / "broken.toml"
    broken.write_text(good.read_text().replace("max_speed = 0.5", "max_speed = -1"))
    with running_mock(speed=SPEED) as mock:
        assert gcs_mission_here("push", mock.api_url, str(good)).returncode == 0
        before = tmp_path / "before.toml"
        assert gcs_mission_here("pull", mock.api_url, "-o", str(before)).returncode == 0
        for bad, words in ((circle, "has no waypoint form"), (broken, "max_speed"),
                           (tmp_path / "missing.toml", "cannot read")):
            res = gcs_mission_here("push", mock.api_url, str(bad))
            assert res.returncode == 2, res.stdout + res.stderr
            lines = res.stderr.strip().splitlines()
            assert len(lines) == 1 and words in lines[0] and "nothing sent" in lines[0], lines
            assert "Traceback" not in res.stderr
        res = gcs_mission_here("push", mock.api_url, str(good), "--origin", "nonsense")
        assert res.returncode == 2 and "--origin" in res.stderr
        after = tmp_path / "after.toml"
        assert gcs_mission_here("pull", mock.api_url, "-o", str(after)).returncode == 0
        assert_same_mission(after, before)
        res = gcs_mission_here("pull", mock.api_url, "--max-speed", "0")
        assert res.returncode == 2 and "--max-speed" in res.stderr


def test_mavproxy_loads_into_the_px4_dialect_in_either_form(tmp_path: Path) -> None:
    """PX4 asks with MISSION_REQUEST until the GCS uses an _INT message: MAVProxy's upload is
    taken in MISSION_ITEM_INT and, with ``set wp_use_mission_int 0``, in the legacy float
    MISSION_ITEM; the station reads back the six items (MAVProxy sends the file's home line
    as item 0, PX4 keeps it as a waypoint)."""
    wpl = tmp_path / "vehicle_mission.waypoints"
    shutil.copy(DATA / "vehicle_mission.waypoints", wpl)
    from gcs.link.mission_protocol import MissionClient, MissionType
    from gcs.params.vehicles import open_link

    with running_mock(speed=SPEED, log=str(tmp_path / "mock")) as mock:
        with MavProxy(mock.gcs_url, tmp_path / "mavproxy") as mp:
            mp.expect(r"Detected vehicle 1:1", timeout=20)
            for use_int in ("1", "0"):
                mp.send(f"set wp_use_mission_int {use_int}")
                mp.send(f"wp load {wpl}")
                mp.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED")
        with open_link(mock.api_url) as link, MissionClient(link) as mc:
            items = mc.download(MissionType.MISSION)
    assert [i.command for i in items] == [16, 22, 178, 16, 16, 20]
    # the last upload was in float32 degrees: within ~0.4 m (1e-7 degrees in the _INT form)
    assert (items[0].lat, items[0].lon) == pytest.approx((47.397742, 8.545594), abs=4e-6)
    assert items[3].lat == pytest.approx(47.39776, abs=4e-6)
    events = json.loads((tmp_path / "mock" / "summary.json").read_text())["missions"]["events"]
    assert events["uploads_completed"] == 2 and events["float_items"] == 6
