"""The shared-horizon board, the fleet controller wrapper and the separation monitor, against
hand-computed geometry and a fake clock."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from gcs.engine.tracking import constraint_column
from gcs.fleet import parse_fleet
from gcs.fleet.board import FleetController, Horizon, HorizonBoard
from gcs.fleet.run import SeparationMonitor


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_horizon_interpolates_and_holds_its_ends() -> None:
    hz = Horizon(10.0, 0.5, np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 2.0, 0]]))
    got = hz.at(np.array([9.0, 10.25, 10.75, 12.0]))
    np.testing.assert_allclose(got, [[0, 0, 0], [0.5, 0, 0], [1.0, 1.0, 0], [1.0, 2.0, 0]])


def test_board_gives_fresh_predictions_else_telemetry_else_unknown() -> None:
    clock = Clock()
    positions = {"b": np.array([5.0, 5.0, 1.0]), "c": None}
    board = HorizonBoard(["a", "b", "c"], 2.0, positions.get, ttl_s=0.3, clock=clock)
    clock.t += 1.0  # fleet time 2.0 s (time_scale 2)
    assert board.now() == pytest.approx(2.0)
    line = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])  # b moves 1 m east in 1 s
    board.publish("b", 2.0, np.vstack([line[0], line[0] + [0.05, 0, 0]]), 0.05)
    board.publish("b", 2.0, np.linspace(line[0], line[1], 21), 0.05)
    nb = board.neighbours("a", np.array([2.0, 2.5, 3.5]))
    assert nb.shape == (2, 3, 3)
    np.testing.assert_allclose(nb[0], [[0, 0, 1], [0.5, 0, 1], [1.0, 0, 1]])
    assert np.all(np.isnan(nb[1]))  # c: no prediction, no telemetry
    clock.t += 0.2  # 0.4 vehicle s later: b's prediction is stale, its telemetry is used
    nb = board.neighbours("a", np.array([2.4, 2.5]))
    np.testing.assert_allclose(nb[0], [[5, 5, 1], [5, 5, 1]])
    prio = HorizonBoard(["a", "b", "c"], 1.0, positions.get, priority=True, clock=clock)
    assert np.all(np.isnan(prio.neighbours("a", np.array([0.0]))))  # a yields to nobody
    np.testing.assert_allclose(prio.neighbours("c", np.array([0.0]))[1], [[5, 5, 1]])


def test_fleet_controller_shifts_times_and_frames() -> None:
    clock = Clock()
    board = HorizonBoard(["a", "b"], 1.0, lambda _n: None, clock=clock)
    home_a = np.array([-3.0, 1.0, 0.0])
    calls: dict[str, object] = {}

    class Inner:
        model = "model"
        config = SimpleNamespace(delta=0.1)

        def set_neighbours(self, source, radius, shape, lam) -> None:
            calls["source"], calls["radius"] = source, radius

        def step(self, x, t, reference, ref_batch=None, wind_enu=None):
            calls["wind"] = wind_enu
            src = calls["source"]
            calls["nbr"] = src(t + 0.1 * np.arange(3))  # the NMPC asks at its stage times
            pred = np.zeros((4, 8))
            pred[:, 0] = np.arange(4) * 0.1  # local x
            return SimpleNamespace(predicted_states=pred)

    # b's prediction: standing at shared (2, 1, 1.5)
    clock.t += 0.5  # fleet time 0.5 s
    board.publish("b", 0.4, np.tile([2.0, 1.0, 1.5], (30, 1)), 0.1)
    fc = FleetController(Inner(), board, "a", home_a, 1.5, True)
    assert calls["radius"] == 1.5 and fc.model == "model"
    fc.step(np.zeros(8), 7.0, None, wind_enu=[1.0, 0.0, 0.0])  # ref time 7 s <-> fleet 0.5 s
    assert calls["wind"] == [1.0, 0.0, 0.0]  # a known wind reaches the NMPC
    np.testing.assert_allclose(calls["nbr"], np.tile([5.0, 0.0, 1.5], (1, 3, 1)))  # local
    hz = board.horizon("a")
    assert hz is not None and hz.tau0 == pytest.approx(0.5) and hz.dt == 0.1
    np.testing.assert_allclose(hz.positions[:, 0], -3.0 + np.arange(4) * 0.1)  # shared


def test_fleet_controller_guards_commands_and_withdraws_a_plan_it_does_not_fly() -> None:
    """b stands 1.2 m north of a (shared frame); a faces north (yaw 90 deg), so its body x is
    north, and flies at it at 0.5 m/s: inside the stopping envelope 1 + 0.05 + (0.5 + 0.1) 0.5
    = 1.35 m, a command straight at b loses its closing part, one away from b is kept. A
    fallback flown instead of the NMPC's solution withdraws a's published plan."""
    from controller.model import QuadModel

    clock = Clock()
    b_at = np.array([1.0, 2.2, 1.5])
    board = HorizonBoard(["a", "b"], 1.0, {"b": b_at, "a": None}.get, clock=clock)
    home_a = np.array([1.0, 0.0, 0.0])
    out: dict[str, np.ndarray] = {}

    class Inner:
        model = QuadModel()
        config = SimpleNamespace(delta=0.05)

        def set_neighbours(self, source, radius, shape, lam) -> None:
            pass

        def step(self, x, t, reference, ref_batch=None, wind_enu=None):
            pred = np.tile(x, (4, 1))
            return SimpleNamespace(u=out["u"].copy(), fallback=False, predicted_states=pred,
                                   constraint="released")

    x = np.zeros(8)
    x[1:5] = 1.0, 1.5, np.pi / 2, 0.5  # at shared (1, 1, 1.5), facing north, 0.5 m/s north
    fc = FleetController(Inner(), board, "a", home_a, 1.5, True, min_separation=1.0)
    out["u"] = np.array([1.0, 0.3, 0.0, 0.2])  # body: north 1 m/s (at b), west 0.3
    rec = fc.step(x, 0.0, None)
    np.testing.assert_allclose(rec.u, [0.0, 0.3, 0.0, 0.2], atol=1e-12)
    assert fc.guarded_steps == 1 and board.horizon("a") is not None
    assert rec.guarded and constraint_column(rec) == "released+guarded"  # control.csv says so
    out["u"] = np.array([-0.5, 0.3, 0.0, 0.0])  # away from b: as the NMPC said
    rec = fc.step(x, 0.05, None)
    np.testing.assert_allclose(rec.u, out["u"])
    assert fc.guarded_steps == 1 and constraint_column(rec) == "released"
    # the loop flies a fallback instead (a missed deadline): guarded, a's plan withdrawn
    u = fc.guard_fallback(x, np.array([0.8, 0.0, 0.1, 0.0]))
    np.testing.assert_allclose(u, [0.0, 0.0, 0.1, 0.0], atol=1e-12)
    assert board.horizon("a") is None
    # beyond the envelope and r_s (b 3.2 m away) nothing is touched; nor without avoidance
    far = FleetController(Inner(), board, "a", home_a - [0, 2, 0], 1.5, True, min_separation=1.0)
    np.testing.assert_allclose(far.guard_fallback(x, np.array([0.8, 0, 0, 0])), [0.8, 0, 0, 0])
    off = FleetController(Inner(), board, "a", home_a, 1.5, False, min_separation=1.0)
    np.testing.assert_allclose(off.guard_fallback(x, np.array([0.8, 0, 0, 0])), [0.8, 0, 0, 0])


FLEET = """
name = "m"
[fleet]
min_separation = 1.0
safety_radius = 1.5
on_separation_loss = "land_all"
[[vehicles]]
name = "a"
home = [0.0, 0.0, 0.0]
trajectory = { type = "hover", position = [0.0, 0.0, 1.5] }
plan = { duration = 5.0 }
[[vehicles]]
name = "b"
home = [3.0, 0.0, 0.0]
trajectory = { type = "hover", position = [3.0, 0.0, 1.5] }
plan = { duration = 5.0 }
"""


def test_monitor_acts_once_per_loss_and_keeps_the_minimum() -> None:
    fleet = parse_fleet(FLEET, "m.toml")
    pos = {"a": np.array([0.0, 0.0, 1.5]), "b": np.array([3.0, 0.0, 1.5])}
    acted = []
    mon = SeparationMonitor(fleet, lambda n: pos[n], lambda: 1.0, acted.append)
    mon.check()
    assert mon.min_m["a-b"] == pytest.approx(3.0) and not acted
    pos["b"] = np.array([0.6, 0.0, 1.5])
    mon.check()
    mon.check()  # still inside: no second action
    assert len(acted) == 1 and acted[0].pair == "a-b" and acted[0].action == "land_all"
    assert acted[0].distance_m == pytest.approx(0.6)
    pos["b"] = np.array([1.02, 0.0, 1.5])  # out, but within the 5 % hysteresis
    mon.check()
    pos["b"] = np.array([0.5, 0.0, 1.5])
    mon.check()
    assert len(acted) == 1 and mon.min_m["a-b"] == pytest.approx(0.5)
    pos["b"] = np.array([2.0, 0.0, 1.5])
    mon.check()
    pos["b"] = np.array([0.9, 0.0, 1.5])
    mon.check()  # a new loss
    assert len(acted) == 2 and len(mon.breaches) == 2
    pos["b"] = None  # unknown: skipped
    mon.check()
