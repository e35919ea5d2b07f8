"""The vehicle-like plants (sitl_mock.plant): step responses against the PX4 SITL (SIH) figures
of shared notes "Flying qualities in SITL" (1 m/s body-forward: ~0.63 m/s after 1 s, ~0.84 m/s
after 5 s, 2.5-4 m covered in 4-5 s; 30 deg/s yaw rate for 3 s turns 84-90 deg), the limits,
the delay and the wind; once through the real mock process with pymavlink."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from sitl_mock.cli import CliError, build_parser, config_from_args
from sitl_mock.plant import PRESETS, PlantError, PlantParams, VelocityLoopPlant, resolve_plant
from sitl_mock.testing import MavClient, running_mock

DT = 0.004  # the mock's physics step (250 Hz)


def step_response(params: PlantParams, u: np.ndarray, t_end: float,
                  wind: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(t, x) of a step command ``u`` from rest at t = 0 (x sampled every DT)."""
    plant = VelocityLoopPlant(params)
    x = np.zeros(8)
    ts, xs = [0.0], [x]
    for k in range(round(t_end / DT)):
        x = plant.step(x, u, DT, wind)
        ts.append((k + 1) * DT)
        xs.append(x)
    return np.array(ts), np.array(xs)


def at(ts: np.ndarray, xs: np.ndarray, t: float) -> np.ndarray:
    return xs[int(np.argmin(np.abs(ts - t)))]


def test_px4_preset_matches_the_sitl_step_figures():
    ts, xs = step_response(PRESETS["px4"], np.array([1.0, 0, 0, 0]), 6.0)
    assert at(ts, xs, 1.0)[4] == pytest.approx(0.63, abs=0.02)
    assert at(ts, xs, 5.0)[4] == pytest.approx(0.84, abs=0.02)
    assert 2.5 <= at(ts, xs, 4.0)[0] <= 4.0 and 2.5 <= at(ts, xs, 5.0)[0] <= 4.0
    # a fast part and a slow creep: no single first-order lag v = g (1 - exp(-t/tau)) fits both
    # points with the creep still rising (g = 1 through 0.63 at 1 s gives tau = 1 s -> 0.99 at 5 s)
    tau_from_1s = -1.0 / math.log(1 - at(ts, xs, 1.0)[4])
    assert 1 - math.exp(-5.0 / tau_from_1s) > at(ts, xs, 5.0)[4] + 0.1
    # no motion before the transport delay, none on the other axes
    assert np.all(xs[ts < PRESETS["px4"].delay - 1e-9, 4] == 0.0)
    assert np.all(xs[:, [5, 6, 7]] == 0.0)
    # acceleration limit holds
    acc = np.diff(xs[:, 4]) / DT
    assert acc.max() <= PRESETS["px4"].acc_max[0] + 1e-6


def test_px4_yaw_rate_step_turns_84_to_90_deg_in_3_s():
    ts, xs = step_response(PRESETS["px4"], np.array([0, 0, 0, math.radians(30)]), 3.0)
    assert 84.0 <= math.degrees(xs[-1, 3]) <= 90.0


def test_racer_is_fast_and_well_damped():
    p = PRESETS["racer"]
    ts, xs = step_response(p, np.array([1.0, 0, 0, 0]), 2.0)
    v = xs[:, 4]
    assert at(ts, xs, 0.5)[4] == pytest.approx(1.0, abs=0.02)
    assert v.max() < 1.02  # zeta 0.9: overshoot ~0.15 %
    assert p.delay <= 0.03


def test_yaw_rate_limit_and_wind_offset():
    p = PRESETS["px4"]
    ts, xs = step_response(p, np.array([0, 0, 0, 3.0]), 3.0)
    assert np.max(np.abs(xs[:, 7])) == pytest.approx(p.yaw_rate_max, abs=1e-9)
    # steady wind (ENU) with zero command: the vehicle drifts with it (velocity offset), here
    # facing east (psi = 0) so body x = east, body y = north
    ts, xs = step_response(p, np.zeros(4), 40.0, wind=np.array([0.5, 0.3, 0.0]))
    assert xs[-1, 4] == pytest.approx(0.5, abs=0.01)
    assert xs[-1, 5] == pytest.approx(0.3, abs=0.01)


def test_second_order_matches_closed_form_without_limits():
    """fast = 1, no delay, limits far away: v(t) is the textbook underdamped step response."""
    wn, z = 4.0, 0.5
    p = PlantParams(wn=(wn,) * 4, zeta=(z,) * 4, acc_max=(1e3,) * 4)
    ts, xs = step_response(p, np.array([1.0, 0, 0, 0]), 3.0)
    wd = wn * math.sqrt(1 - z * z)
    phi = math.acos(z)
    expect = 1 - np.exp(-z * wn * ts) / math.sqrt(1 - z * z) * np.sin(wd * ts + phi)
    assert np.max(np.abs(xs[:, 4] - expect)) < 1e-6


def test_plant_options_parse_and_reject():
    p = resolve_plant("px4", ["delay=0.15", "wn_x=3,zeta_yaw=0.5"])
    assert p is not None and p.delay == 0.15 and p.wn[0] == 3.0 and p.zeta[3] == 0.5
    assert resolve_plant("model") is None
    with pytest.raises(PlantError, match="unknown plant parameter 'wnx'"):
        resolve_plant("px4", ["wnx=3"])
    with pytest.raises(PlantError, match="plant.delay"):
        resolve_plant("px4", ["delay=-1"])
    with pytest.raises(PlantError, match="unknown plant 'px5'"):
        resolve_plant("px5")
    parser = build_parser()
    with pytest.raises(CliError, match="--mismatch"):
        config_from_args(parser.parse_args(["--plant", "px4", "--mismatch", "0.2"]))
    cfg = config_from_args(parser.parse_args(["--plant", "racer"]))
    assert cfg.plant == PRESETS["racer"]


def test_plant_toml_file(tmp_path):
    f = tmp_path / "slow.toml"
    f.write_text('base = "px4"\ndelay = 0.2\nacc_max_z = 2.0\n')
    p = resolve_plant(str(f))
    assert p is not None and p.delay == 0.2 and p.acc_max[2] == 2.0 and p.wn == PRESETS["px4"].wn
    f.write_text('delay = "soon"\n')
    with pytest.raises(PlantError, match="slow.toml: delay: not a number"):
        resolve_plant(str(f))


@pytest.mark.integration
def test_px4_plant_through_the_mock_process():
    """Real mock, --plant px4: take off, OFFBOARD, stream a 1 m/s BODY_NED forward setpoint
    (mask 1479) and read LOCAL_POSITION_NED: facing east, forward is NED +y."""
    with running_mock(speed=4, plant="px4", param=["COM_OF_LOSS_T=3"]) as mock, \
            MavClient(mock.gcs_url) as c:
        c.wait_heartbeat(10)
        c.send_heartbeat()
        assert c.set_interval(32, 50.0).result == 0
        assert c.command(400, 1).result == 0
        assert c.command(22, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 2.0).result == 0
        c.wait_mode(4, 3, timeout=15)
        hover = lambda: c.send_velocity(8, 0.0, 0.0, 0.0)  # noqa: E731
        c.stream(0.3, 50, hover)
        assert c.set_mode(6, 0).result == 0
        deadline = time.monotonic() + 5
        while c.mode() != (6, 0):
            assert time.monotonic() < deadline, "OFFBOARD not confirmed"
            c.stream(0.05, 50, hover)
        c.stream(1.5, 50, hover)  # 6 s simulated: settle the hold
        before = c.wait("LOCAL_POSITION_NED", timeout=2)
        assert abs(before.vy) < 0.05
        fwd = lambda: c.send_velocity(8, 1.0, 0.0, 0.0)  # noqa: E731
        c.keep = {"LOCAL_POSITION_NED"}
        c.received = []
        t0 = c.latest["LOCAL_POSITION_NED"].time_boot_ms / 1000.0
        c.stream(1.8, 50, fwd)  # 7.2 s simulated
        msgs = [m for m in c.received if m.get_type() == "LOCAL_POSITION_NED"]

        def vy_at(t: float) -> float:
            m = min(msgs, key=lambda m: abs(m.time_boot_ms / 1000.0 - t0 - t))
            assert abs(m.time_boot_ms / 1000.0 - t0 - t) < 0.1
            return float(m.vy)

        # t0 is the last sample seen before the first setpoint left: the step reached the
        # vehicle at most a few tens of simulated ms later (slope ~0.15 m/s/s at 1 s)
        assert vy_at(1.0) == pytest.approx(0.63, abs=0.05)
        assert vy_at(5.0) == pytest.approx(0.84, abs=0.03)


def test_vehicle_hook_parks_and_resets_the_loop():
    """Through sitl_mock.vehicle: a loop that has seen commands is cleared while the vehicle is
    parked (disarmed at rest), so a new flight starts from rest with an empty delay line."""
    from controller.model import QuadModel
    from sitl_mock.params import ParamStore
    from sitl_mock.vehicle import PlantOptions, Vehicle

    veh = Vehicle(QuadModel(), ParamStore(), PlantOptions(loop=PRESETS["px4"]))
    assert veh.loop_plant is not None
    veh.loop_plant.step(np.zeros(8), np.ones(4), DT)
    assert len(veh.loop_plant._queue) > 0
    veh.step()  # disarmed, on the ground, at rest: parked
    assert len(veh.loop_plant._queue) == 0 and not np.any(veh.loop_plant.acceleration)
