"""Whole-flight measurement (gcs.engine.measure) on tlogs written here frame by frame, the
phase timeline's rules, and the route reference the engine flies planned routes with
(gcs.engine.paths.RouteReference), checked against geometry computed in the test."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from gcs.engine.measure import PhaseTimeline, measure_flight  # noqa: E402
from gcs.engine.paths import RouteReference  # noqa: E402
from gcs.mission import load_mission  # noqa: E402
from mavcommon.tlog import TlogWriter  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
HELIX = ROOT / "tests" / "gcs" / "data" / "helix_over_sphere.toml"  # ball (-3, 0, 0.6) r 0.5


class Wire:
    """Writes a tlog the way the link does: vehicle frames (sysid 1) and station setpoints
    (sysid 255), each stamped with a wall time."""

    def __init__(self, path: Path) -> None:
        self.tlog = TlogWriter(path)
        self.veh = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)

    def lpn(self, wall: float, t_ms: int, enu: tuple[float, float, float]) -> None:
        e, n, u = enu
        msg = mavlink.MAVLink_local_position_ned_message(t_ms, n, e, -u, 0.0, 0.0, 0.0)
        self.tlog.write_frame(msg.pack(self.veh), wall)

    def raw_lpn(self, wall: float, t_ms: int, x: float) -> None:
        msg = mavlink.MAVLink_local_position_ned_message(t_ms, x, 0.0, -1.0, 0.0, 0.0, 0.0)
        self.tlog.write_frame(msg.pack(self.veh), wall)

    def setpoint(self, wall: float, vx: float, yaw_rate: float = 0.0) -> None:
        msg = mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mavlink.MAV_FRAME_BODY_NED, 1479, 0, 0, 0, vx, 0, 0, 0, 0, 0, 0, yaw_rate
        )
        self.tlog.write_frame(msg.pack(self.gcs), wall)


def _timeline_with_walls(phases: list[str]) -> tuple[PhaseTimeline, list[float]]:
    tl = PhaseTimeline()
    walls = []
    for ph in phases:
        time.sleep(0.01)
        walls.append(time.time())
        if ph == "end":
            tl.end()
        else:
            tl.enter(ph)
        time.sleep(0.01)
    return tl, walls


def test_timeline_rules():
    tl = PhaseTimeline()
    tl.engine_phase("connected")
    tl.enter("hold")
    assert not tl.started  # nothing before arming
    tl.engine_phase("armed")
    tl.engine_phase("ready")
    assert tl.current == "hold"
    tl.pin("transit")
    tl.engine_phase("tracking")  # a route flown through the tracking loop stays "transit"
    assert tl.current == "transit"
    tl.pin(None)
    tl.engine_phase("tracking")
    tl.enter("abort")
    tl.engine_phase("landing")  # abort is sticky
    assert tl.current == "abort"
    tl.engine_phase("landed")
    assert [e["phase"] for e in tl.as_list()] == [
        "takeoff", "hold", "transit", "tracking", "abort", "end"
    ]
    with pytest.raises(ValueError):
        tl.enter("cruise")


def test_measure_flight_per_phase(tmp_path):
    mission = load_mission(HELIX)
    ball = mission.obstacles[0]
    u_max = float(mission.vehicle.model.u_max[0])
    tl, w = _timeline_with_walls(["takeoff", "tracking", "landing", "end"])
    wire = Wire(tmp_path / "telemetry.tlog")
    # before arming: inside the ball, but not part of the flight
    wire.lpn(w[0] - 0.005, 100, (-3.0, 0.0, 0.6))
    wire.lpn(w[0] + 0.002, 200, (0.0, 0.0, 0.5))
    wire.setpoint(w[0] + 0.003, 0.5)
    wire.lpn(w[1] + 0.002, 300, (-3.0, 0.0, 1.5))  # 0.4 m above the ball's surface
    wire.raw_lpn(w[1] + 0.003, 310, math.nan)  # refused: not measured
    wire.raw_lpn(w[1] + 0.004, 250, 0.0)  # time going backwards: refused
    wire.setpoint(w[1] + 0.005, u_max * 1.5)  # above u_max on the wire
    wire.lpn(w[2] + 0.002, 400, (-3.0, 0.3, 0.6))  # inside: 0.2 m from the centre
    wire.lpn(w[2] + 0.003, 500, (-3.0, 0.0, 30.0))  # above max_altitude and the geofence
    wire.lpn(w[3] + 0.005, 600, (-3.0, 0.0, 0.6))  # after disarm: not part of the flight
    wire.tlog.close()
    fig = measure_flight(tmp_path / "telemetry.tlog", mission, tl)
    assert fig.measured
    assert list(fig.phases) == ["takeoff", "tracking", "landing"]
    assert fig.phases["takeoff"].samples == 1 and fig.phases["takeoff"].setpoints == 1
    c = np.asarray(ball.center)
    exp_tracking = float(np.linalg.norm(np.array([-3.0, 0.0, 1.5]) - c) - ball.radius)
    assert fig.phases["tracking"].min_clearance_m == pytest.approx(exp_tracking, abs=1e-6)
    assert fig.phases["tracking"].u_max_violations == 1
    assert fig.phases["landing"].min_clearance_m == pytest.approx(0.3 - 0.5, abs=1e-6)
    assert fig.phases["landing"].altitude_breaches == 1
    assert fig.phases["landing"].geofence_breaches == 1
    assert fig.invalid_state_frames == 2
    assert fig.overall.samples == 4
    text = "; ".join(fig.breaches())
    assert "obstacle ball penetrated (-0.20 m, during landing)" in text
    assert "setpoints above u_max: 1 during tracking" in text
    fields = fig.summary_fields()
    assert fields["min_clearance_by_phase_m"]["landing"] == pytest.approx(-0.2, abs=1e-6)
    assert fields["min_clearance_overall_m"] == pytest.approx(-0.2, abs=1e-6)


def test_measure_flight_without_arming_or_tlog(tmp_path):
    mission = load_mission(HELIX)
    fig = measure_flight(tmp_path / "none.tlog", mission, PhaseTimeline())
    assert not fig.measured and "not armed" in fig.note
    tl = PhaseTimeline()
    tl.enter("takeoff")
    fig = measure_flight(tmp_path / "none.tlog", mission, tl)
    assert not fig.measured and "no telemetry.tlog" in fig.note
    assert fig.breaches() == []


def _polyline_distance(p: np.ndarray, wp: np.ndarray) -> np.ndarray:
    best = np.full(p.shape[0], np.inf)
    for a, b in zip(wp[:-1], wp[1:], strict=True):
        d = b - a
        s = np.clip(((p - a) @ d) / (d @ d), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - (a + s[:, None] * d), axis=1))
    return best


def test_route_reference_follows_the_legs_within_the_speeds():
    wp = np.array([[0.0, 0.0, 1.0], [0.8, 0.0, 1.2], [2.0, 1.0, 3.0], [2.0, 1.0, 2.0]])
    ref = RouteReference(wp, yaw=0.7, speed_h=0.5, speed_v=0.4)
    ts = np.linspace(-1.0, ref.duration + 1.0, 20001)
    b = ref.sample_many(ts)
    assert np.max(_polyline_distance(b.eta[:, 0:3], wp)) < 1e-9  # on the straight legs
    for k, t0 in enumerate(ref.starts):
        assert np.allclose(ref.sample(float(t0)).eta[0:3], wp[k], atol=1e-9)
        assert np.allclose(ref.sample(float(t0)).eta_dot[0:3], 0.0, atol=1e-9)  # at rest
    assert np.max(np.hypot(b.eta_dot[:, 0], b.eta_dot[:, 1])) <= 0.5 * (1 + 1e-6)
    assert np.max(np.abs(b.eta_dot[:, 2])) <= 0.4 * (1 + 1e-6)
    assert np.allclose(b.eta[:, 3], 0.7) and np.allclose(b.eta_dot[:, 3], 0.0)
    # velocity is the derivative of position (finite differences)
    dt = ts[1] - ts[0]
    fd = np.gradient(b.eta[:, 0:3], dt, axis=0)
    assert np.max(np.abs(fd - b.eta_dot[:, 0:3])) < 1e-3
    with pytest.raises(ValueError):
        RouteReference(wp[:1], 0.0, 0.5, 0.5)
