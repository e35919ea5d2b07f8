"""gcs.record_audit on hand-written vehicle logs and damaged run directories: what the
records say, not what the station claimed."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from controller.obstacles import Obstacle
from gcs.record_audit import audit_vehicle_log, check_record

SP_HEADER = ("t,link,frame,type_mask,x,y,z,vx,vy,vz,yaw,yaw_rate,u_fwd,u_left,u_up,u_yawrate,"
             "clamped,mode\n")
ST_HEADER = "t,x,y,z,psi,u,v,w,r,ux,uy,uz,upsi,mode,armed,landed_state\n"


def _mock_dir(tmp_path: Path, setpoints: list[tuple[float, float, float, float]],
              states: list[tuple[float, float, float, float, int]]) -> Path:
    d = tmp_path / "mock"
    d.mkdir()
    with open(d / "setpoints.csv", "w") as fh:
        fh.write(SP_HEADER)
        for i, (vx, vy, vz, r) in enumerate(setpoints):
            fh.write(f"{i * 0.05:.4f},0,8,1479,0,0,0,{vx},{vy},{vz},0,{r},0,0,0,0,0,OFFBOARD\n")
    with open(d / "state.csv", "w") as fh:
        fh.write(ST_HEADER)
        for t, x, y, z, armed in states:
            fh.write(f"{t},{x},{y},{z},0,0,0,0,0,0,0,0,0,OFFBOARD,{armed},2\n")
    return d


def test_setpoints_above_u_max_are_counted_per_axis(tmp_path: Path) -> None:
    d = _mock_dir(tmp_path, [(1.0, -1.0, 0.5, 1.0), (0.2, 1.3, 0.0, 0.0), (0, 0, 0, -1.5)],
                  [(0.0, 0, 0, 0, 1), (0.02, 0, 0, 0, 0)])
    a = audit_vehicle_log(d, [1.0, 1.0, 1.0, 1.0], [[]])
    assert (a.setpoints, a.u_max_excess) == (3, 2)  # exactly u_max is not above it
    assert a.worst_excess == pytest.approx((0.0, 0.3, 0.0, 0.5))


def test_obstacle_entries_count_armed_samples_only_per_flight(tmp_path: Path) -> None:
    ob = Obstacle(center=(2.0, 0.0, 1.0), radius=0.5, safety_radius=1.0)
    states = [(0.0, 2.0, 0.0, 1.0, 0),  # inside, but disarmed: not counted
              (0.1, 0.0, 0.0, 1.0, 1), (0.2, 1.8, 0.0, 1.0, 1), (0.3, 0.0, 0.0, 0.0, 0),
              (0.4, 0.0, 0.0, 1.0, 1), (0.5, 1.4, 0.0, 1.0, 1)]
    d = _mock_dir(tmp_path, [], states)
    a = audit_vehicle_log(d, [1.0] * 4, [[ob], [ob]])
    assert [f.samples_inside for f in a.flights] == [1, 0]
    assert a.obstacle_entries == 1 and a.problems == ()
    assert a.flights[0].min_clearance_m == pytest.approx((-0.3,))
    assert a.flights[1].min_clearance_m == pytest.approx((0.1,))
    assert (a.flights[1].t_arm_s, a.flights[1].t_disarm_s) == (0.4, 0.5)
    wrong = audit_vehicle_log(d, [1.0] * 4, [[ob]])
    assert wrong.problems == ("state.csv: 2 armed intervals for 1 flights",)


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from gcs.testing import fly_lockstep

    root = Path(__file__).resolve().parents[2]
    out = tmp_path_factory.mktemp("flown") / "run"
    fly_lockstep(root / "missions" / "hover.toml", out)
    return out


def test_a_flown_record_is_complete(flown: Path) -> None:
    c = check_record(flown)
    assert c.complete and c.steps > 100 and c.tlog_frames > 1000


@pytest.mark.parametrize("damage", ["truncate_control", "drop_result", "no_summary",
                                    "cut_tlog", "record_claim"])
def test_a_damaged_record_is_named(flown: Path, tmp_path: Path, damage: str) -> None:
    d = tmp_path / "run"
    shutil.copytree(flown, d)
    if damage == "truncate_control":
        lines = (d / "control.csv").read_text().splitlines()
        (d / "control.csv").write_text("\n".join(lines[:-5]) + "\n")
        want = "control.csv:"
    elif damage == "drop_result":
        lines = (d / "events.jsonl").read_text().splitlines()
        (d / "events.jsonl").write_text("\n".join(lines[:-1]) + "\n")
        want = "events.jsonl: the last event is not the result"
    elif damage == "no_summary":
        (d / "summary.json").unlink()
        want = "summary.json:"
    elif damage == "cut_tlog":
        data = (d / "telemetry.tlog").read_bytes()
        (d / "telemetry.tlog").write_bytes(data[: len(data) // 2] + b"\xfd\x09garbage")
        want = "telemetry.tlog:"
    else:
        s = json.loads((d / "summary.json").read_text())
        s["record"]["complete"] = False
        (d / "summary.json").write_text(json.dumps(s))
        want = "record not complete"
    c = check_record(d)
    assert not c.complete and any(p.startswith(want) or want in p for p in c.problems), \
        c.problems
