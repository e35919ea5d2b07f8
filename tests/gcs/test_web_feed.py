"""The web view's data side without a browser: scenes (reference, obstacles with r_s, fences,
origin), the live feed's frames (bounded, drop-oldest, a new vehicle forcing a new init, a
failing source counted and survived), the events tail, the run folder's rules and the tlog
replay of a real lockstep flight."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gcs.engine import FlightSession
from gcs.mission import load_mission, parse_mission
from gcs.web import feed as feed_mod
from gcs.web.feed import EventTail, LiveFeed, Vehicle
from gcs.web.runs import PathRefused, ReplayCache, list_runs, resolve_under, run_files, tlog_replay
from gcs.web.scene import vehicle_scene

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "missions/paper_obstacle.toml"
GEO = """name = "geo"
[origin]
lat = 47.397742
lon = 8.545594
alt = 488.0
[trajectory]
type = "hover"
position = [0, 0, 1.5]
[plan]
duration = 2
[[fences]]
kind = "inclusion"
polygon = [[-10, -10], [10, -10], [10, 10], [-10, 10]]
[[fences]]
kind = "exclusion"
name = "tree"
center = [4, 4]
radius = 1.5
"""


def test_scene_of_the_paper_mission() -> None:
    m = load_mission(PAPER)
    sc = vehicle_scene("v", m)
    assert len(sc["reference"]) == 300
    ref = np.asarray(sc["reference"])
    expected = np.array(
        [m.reference.sample(0.0).eta[:3], m.reference.sample(m.plan.track_duration_s).eta[:3]]
    )
    assert np.allclose(ref[[0, -1]], expected, atol=1e-3)
    (ob,) = sc["obstacles"]
    assert ob["radius"] == pytest.approx(m.obstacles[0].radius)
    assert ob["r_s"] == pytest.approx(m.obstacles[0].safety_radius)
    box = sc["fences"][0]
    assert box["kind"] == "box" and box["polygon"][0] == list(m.safety.geofence_min[:2])
    assert sc["origin"] is None and sc["u_max"] == [1.0, 1.0, 1.0, 1.0]
    shifted = vehicle_scene("v", m, home=[3.0, -1.0, 0.0])
    assert np.allclose(np.asarray(shifted["reference"]) - ref, [3.0, -1.0, 0.0], atol=2e-3)


def test_scene_fences_and_origin() -> None:
    sc = vehicle_scene("g", parse_mission(GEO, "geo.toml"), home=[1.0, 2.0, 0.0])
    kinds = [f["kind"] for f in sc["fences"]]
    assert kinds == ["box", "inclusion", "exclusion"]
    assert sc["fences"][1]["polygon"][0] == [-9.0, -8.0]
    assert sc["fences"][2]["center"] == [5.0, 6.0] and sc["fences"][2]["radius"] == 1.5
    assert sc["origin"] == {"lat": 47.397742, "lon": 8.545594, "alt": 488.0}


def test_event_tail_waits_for_whole_lines(tmp_path: Path) -> None:
    p = tmp_path / "events.jsonl"
    tail = EventTail(p)
    assert tail.read() == []  # no file yet
    p.write_bytes(b'{"kind": "a", "message": "one", "t_vehicle_s": 1.0}\n{"kind": "b", "me')
    assert [e["kind"] for e in tail.read()] == ["a"]
    with open(p, "ab") as fh:
        fh.write(b'ssage": "two"}\nnot json\n')
    evs = tail.read()
    assert [e["message"] for e in evs] == ["two"]


@pytest.fixture
def session(tmp_path: Path):
    s = FlightSession(load_mission(PAPER), "udpin:127.0.0.1:9", tmp_path / "run")
    yield s
    s.close()


def test_frames_are_bounded_and_a_slow_reader_restarts(session, monkeypatch) -> None:
    monkeypatch.setattr(feed_mod, "KEEP_FRAMES", 5)
    f = LiveFeed(lambda: {"v": Vehicle(session, np.zeros(3))})
    f.poll()
    seq, text = f.initial()
    init = json.loads(text)
    assert init["type"] == "init" and list(init["vehicles"]) == ["v"] and seq == 1
    assert init["vehicles"]["v"]["state"]["phase"] == "idle"
    f.poll()
    f.poll()
    frames = f.frames_since(seq)
    assert [json.loads(t)["seq"] for t in frames] == [2, 3]
    assert f.frames_since(3) == []
    for _ in range(10):
        f.poll()
    assert f.frames_since(3) is None  # dropped: start again from initial()
    assert len(f.frames_since(f.seq - 4)) == 4


def test_a_new_vehicle_forces_a_new_init(session, tmp_path: Path) -> None:
    vehicles = {"a": Vehicle(session, np.zeros(3))}
    f = LiveFeed(lambda: dict(vehicles))
    f.poll()
    seq, _ = f.initial()
    f.poll()
    assert f.frames_since(seq) is not None
    other = FlightSession(load_mission(PAPER), "udpin:127.0.0.1:9", tmp_path / "run2")
    try:
        vehicles["b"] = Vehicle(other, np.array([1.0, 0.0, 0.0]))
        f.poll()
        assert f.frames_since(seq) is None
        assert list(json.loads(f.initial()[1])["vehicles"]) == ["a", "b"]
    finally:
        other.close()


def test_a_vehicle_that_leaves_is_dropped_and_pages_start_again(session) -> None:
    vehicles = {"a": Vehicle(session, np.zeros(3))}
    f = LiveFeed(lambda: dict(vehicles))
    f.poll()
    seq, _ = f.initial()
    vehicles.clear()  # the station loaded another mission: no vehicle until it connects
    f.poll()
    assert f.frames_since(seq) is None
    doc = json.loads(f.initial()[1])
    assert doc["vehicles"] == {}


def test_the_terminal_stations_vehicle_appears_with_its_first_pushed_snapshot(session) -> None:
    """``gcs fly --web``: the feed reads the snapshot the session process pushed to the
    adapter (``adapter.snapshot()``), never the session itself."""
    from gcs.web.live import adapter_sources

    class Adapter:  # what the feed uses of gcs.tui.session.SessionAdapter
        mission = session.mission
        run_dir = session.run_dir
        pushed = None

        def snapshot(self):
            return self.pushed

    a = Adapter()
    box: dict = {}
    sources = adapter_sources(lambda: box.get("adapter"))
    assert sources() == {}  # no session yet
    box["adapter"] = a
    assert sources() == {}  # nothing pushed yet
    a.pushed = session.snapshot()
    f = LiveFeed(sources)
    f.poll()
    state = json.loads(f.initial()[1])["vehicles"]["paper_obstacle"]["state"]
    assert state["phase"] == "idle" and state["steps"] == 0


def test_a_failing_source_is_counted_and_polling_goes_on(session) -> None:
    calls = []

    def sources():
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("boom")
        return {"v": Vehicle(session, np.zeros(3))}

    f = LiveFeed(sources, rate_hz=50)  # capped at 10 Hz
    assert f.period_s == pytest.approx(0.1)
    for _ in range(3):
        f.poll_safely()
    assert f.errors == 1 and "boom" in f.last_error and f.seq == 2


def test_run_folder_rules(tmp_path: Path) -> None:
    root = tmp_path / "runs"
    (root / "fleet" / "a").mkdir(parents=True)
    (root / "fleet" / "summary.json").write_text('{"fleet": "four", "result": "aborted"}')
    (root / "fleet" / "a" / "telemetry.tlog").write_bytes(b"")
    (root / "notarun").mkdir()
    (root / ".hidden").mkdir()
    (root / ".hidden" / "summary.json").write_text("{}")
    runs = {r["path"]: r for r in list_runs(root)}
    assert set(runs) == {"fleet", "fleet/a"}
    assert runs["fleet"]["mission"] == "four" and runs["fleet/a"]["has_tlog"]
    with pytest.raises(PathRefused):
        run_files(root, "notarun")
    for bad in ("..", "../x", "fleet/../..", "/etc", ".hidden", "a\x00b", "a\\b"):
        with pytest.raises(PathRefused):
            resolve_under(root, bad)
    assert resolve_under(root, "fleet/a") == (root / "fleet" / "a").resolve()


@pytest.mark.integration
def test_replay_of_a_lockstep_flight(lockstep_flight) -> None:
    flight = lockstep_flight(str(PAPER))
    rep = tlog_replay(flight.run_dir / "telemetry.tlog")
    t, p = np.asarray(rep["t"]), np.asarray(rep["p"])
    assert rep["samples"] > 500 and len(t) <= 3000 and np.all(np.diff(t) > 0)
    assert p[:, 2].max() == pytest.approx(1.5, abs=0.15)  # the take-off altitude
    rows = (flight.run_dir / "control.csv").read_text().splitlines()
    assert t[-1] > 0.05 * (len(rows) - 1)  # the whole flight: longer than its tracking
    cache = ReplayCache()  # the server's way: parsed in a worker process, then cached
    try:
        doc = cache.replay(flight.run_dir.parent, flight.run_dir.name)
        assert doc["t"] == rep["t"] and doc["p"] == rep["p"]
        assert doc["scene"]["obstacles"][0]["r_s"] == 0.8
        assert cache.replay(flight.run_dir.parent, flight.run_dir.name) is doc
    finally:
        cache.close()
