"""The flight record under disk faults (issue 26, item 4), without a flight: a guarded file
ends at its last whole write and never raises; the record on a full disk says where it
stopped; an unwritable summary.json leaves no summary and a line on stderr; a run directory
that cannot be written is refused by every command that makes one, before anything starts
(exit 2, one line). The flights themselves: tests/integration/test_full_disk.py."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from gcs.fleet.console import FleetRequest, fleet_command
from gcs.identify.flight import fly_identification
from gcs.mission import load_mission
from gcs.record import FlightRecord, StepRow, read_control_csv, read_events, run_dir_problem
from gcs.run import RunRequest, run
from gcs.station import StationRequest, open_station
from gcs.terminal import BadInput
from gcs.web.live import WebFlags
from mavcommon.guarded_file import GuardedFile, WriteWatch, simulated_full_disk, write_atomic
from mavcommon.tlog import TlogWriter

REPO = Path(__file__).resolve().parents[2]
HOVER = REPO / "missions" / "hover.toml"
SWAP = REPO / "fleets" / "swap.toml"


def _mount(args: list[str]) -> str | None:
    """Run mount(8); None when it worked, else why not."""
    try:
        r = subprocess.run(["mount", *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return str(exc)
    return None if r.returncode == 0 else (r.stderr.strip() or f"exit {r.returncode}")


@contextlib.contextmanager
def read_only_dir(parent: Path) -> Iterator[Path]:
    """A directory nobody can write in: chmod 555 for a user, a read-only tmpfs for root
    (whom permission bits do not stop); skips the test when root cannot mount one."""
    d = parent / "ro"
    d.mkdir()
    if os.geteuid() != 0:
        d.chmod(0o555)
        try:
            yield d
        finally:
            d.chmod(0o755)
        return
    why = _mount(["-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(d)])
    if why is not None:
        pytest.skip(f"running as root, and a read-only tmpfs cannot be mounted: {why}")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True, timeout=10)


def _row(mission, k: int) -> StepRow:  # noqa: ANN001 - a Mission
    d = mission.controller.delta
    r = mission.reference.sample(k * d)
    x = np.concatenate([r.eta, np.zeros(4)])
    u = np.array([0.1, 0.0, 0.0, 0.0])
    return StepRow(step=k + 1, t_vehicle_s=50.0 + k * d, t_ref_s=k * d, phase="track", x=x,
                   ref_eta=r.eta, ref_eta_dot=r.eta_dot, u_sent=u, u_nmpc=u, h=u, V=0.0,
                   margin=0.0, solve_ms=1.0, iterations=2, status="ok", fallback=False,
                   fallback_reason="", deadline_missed=False, safety_action="continue",
                   age_vehicle_s=0.01, age_wall_s=0.001)


# ---------------------------------------------------------------- the guarded file


def test_a_guarded_file_ends_at_its_last_whole_write_and_never_raises(tmp_path: Path) -> None:
    watch = WriteWatch(clock=lambda: 12.5)
    path = tmp_path / "d" / "log.csv"
    path.parent.mkdir()
    with simulated_full_disk(tmp_path / "d", 25):
        f = GuardedFile(path, watch=watch)
        assert f.write(b"line one\n") and f.write(b"line two\n")
        assert not f.write(b"line three\n")  # 7 of its 11 bytes fit: cut back
        assert not f.write(b"4\n")  # after a failure nothing more, even what would fit
        f.close()
    assert path.read_bytes() == b"line one\nline two\n"
    assert watch.as_dict() == {
        "complete": False,
        "first_failure": {"file": "log.csv", "error": f"[Errno {errno.ENOSPC}] "
                          f"{os.strerror(errno.ENOSPC)}", "t_vehicle_s": 12.5},
        "failed_files": ["log.csv"],
        "dropped_writes": 1,
    }
    # outside the simulated disk the same writes all land
    g = GuardedFile(tmp_path / "free.csv", watch=WriteWatch())
    assert g.write(b"line one\n") and g.write(b"line three\n")
    g.close()
    assert not g.write(b"after close\n")  # closed: dropped, not a failure
    assert (tmp_path / "free.csv").read_bytes() == b"line one\nline three\n"


def test_a_file_that_cannot_be_opened_is_a_failed_one(tmp_path: Path) -> None:
    watch = WriteWatch()
    f = GuardedFile(tmp_path / "missing" / "x.tlog")
    assert f.failed and not f.write(b"x")
    f.watch(watch)  # attached later: the failure is reported then
    assert watch.first is not None and watch.first.file == "x.tlog"
    assert "No such file" in watch.first.error


def test_an_atomic_write_that_fails_keeps_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "summary.json"
    assert write_atomic(target, b'{"old": 1}\n')
    watch = WriteWatch()
    with simulated_full_disk(tmp_path, 4):
        assert not write_atomic(target, b'{"new": 2}\n', watch)
    assert target.read_bytes() == b'{"old": 1}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]
    assert watch.first is not None and watch.first.file == "summary.json"


def test_a_tlog_on_a_full_disk_keeps_whole_records(tmp_path: Path) -> None:
    from pymavlink import mavutil

    mav = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav)
    record = 8 + len(frame)
    with simulated_full_disk(tmp_path, 3 * record + 5):
        t = TlogWriter(tmp_path / "t.tlog")
        for k in range(6):
            t.write_frame(frame, 1000.0 + k)
        assert t.failed
        t.close()
    assert (tmp_path / "t.tlog").stat().st_size == 3 * record
    log = mavutil.mavlink_connection(str(tmp_path / "t.tlog"))
    kinds = []
    while (m := log.recv_match()) is not None:
        kinds.append(m.get_type())
    assert kinds == ["HEARTBEAT"] * 3


# ---------------------------------------------------------------- the record


def test_the_record_on_a_full_disk_says_where_it_stopped(tmp_path: Path) -> None:
    mission = load_mission(HOVER)
    run_dir = tmp_path / "run"
    with simulated_full_disk(tmp_path, 12_000):
        rec = FlightRecord(run_dir, mission)
        for k in range(200):  # ~400 bytes a row: the disk fills near row 25
            rec.log_step(_row(mission, k))
            if k % 20 == 0:
                rec.log_event("progress", f"step {k}", 50.0 + k * mission.controller.delta)
        assert not rec.complete
        summary = rec.write_summary("completed", "mission flown")  # the summary cannot fit
        rec.close()
    assert not rec.summary_written and not (run_dir / "summary.json").exists()
    assert not any(p.name.endswith(".tmp") for p in run_dir.iterdir())
    first = summary["record"]["first_failure"]
    assert summary["record"]["complete"] is False
    assert first["file"] in ("control.csv", "events.jsonl")
    assert 50.0 < first["t_vehicle_s"] < 50.0 + 200 * mission.controller.delta
    # what was written is whole: every row parses, steps consecutive from 1, no torn line
    cols = read_control_csv(run_dir / "control.csv")
    raw = (run_dir / "control.csv").read_bytes()
    assert raw.endswith(b"\r\n")
    assert raw.count(b"\r\n") == len(cols["step"]) + 1
    n = len(cols["step"])
    assert 5 < n < 200
    assert cols["step"].tolist() == list(range(1, n + 1))
    assert cols["t_vehicle_s"][-1] <= first["t_vehicle_s"] + 1e-9
    assert all(e["kind"] == "progress" for e in read_events(run_dir / "events.jsonl"))
    assert (run_dir / "events.jsonl").read_text().endswith("\n")


def test_an_unwritable_summary_is_said_on_stderr(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    mission = load_mission(HOVER)
    rec = FlightRecord(tmp_path / "run", mission)
    rec.log_step(_row(mission, 0))
    assert rec.complete
    with simulated_full_disk(tmp_path, 100):  # only the summary opened under it fails
        summary = rec.write_summary("completed", "mission flown")
    rec.close()
    assert summary["record"]["complete"] is True  # the record itself was whole
    assert not rec.summary_written and not (tmp_path / "run" / "summary.json").exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "summary.json not written ([Errno 28]" in err[0]
    assert "record is incomplete" in err[0]


def test_a_complete_record_says_so(tmp_path: Path) -> None:
    mission = load_mission(HOVER)
    rec = FlightRecord(tmp_path / "run", mission)
    rec.log_step(_row(mission, 0))
    rec.write_summary("completed", "mission flown")
    rec.close()
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["record"] == {"complete": True, "first_failure": None, "failed_files": [],
                                 "dropped_writes": 0}


# ---------------------------------------------------------------- unwritable run directories


def test_run_dir_problems_in_words(tmp_path: Path) -> None:
    assert run_dir_problem(tmp_path / "new" / "run") is None
    assert not (tmp_path / "new").exists()  # probed, not created
    (tmp_path / "file").write_text("x")
    assert run_dir_problem(tmp_path / "file") == "exists and is not a directory"
    assert run_dir_problem(tmp_path / "file" / "run") == (
        f"cannot be created: {tmp_path / 'file'} is not a directory")
    with read_only_dir(tmp_path) as ro:
        why = run_dir_problem(ro)
        assert why is not None and why.startswith("not writable (")
        why = run_dir_problem(ro / "a" / "b")
        assert why is not None and why.startswith(f"cannot be created in {ro} (")


@pytest.fixture
def nothing_starts(monkeypatch: pytest.MonkeyPatch) -> None:
    """Starting a vehicle, a flight or a station fails the test: the refusal comes first."""
    import gcs.bundled_mock
    import gcs.fleet.run
    import gcs.run_console
    import gcs.tui.app

    def started(*_a: object, **_k: object) -> None:
        raise AssertionError("started despite an unwritable run directory")

    monkeypatch.setattr(gcs.run_console, "fly_on_console", started)
    monkeypatch.setattr(gcs.fleet.run, "run_fleet", started)
    monkeypatch.setattr(gcs.tui.app, "run_app", started)
    monkeypatch.setattr(gcs.bundled_mock, "bundled_mock", started)


def test_every_command_refuses_an_unwritable_run_directory(
    tmp_path: Path, nothing_starts: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    with read_only_dir(tmp_path) as ro:
        out = ro / "run"
        why = run_dir_problem(out)
        assert why is not None
        line = f"error: --out {out}: {why}"
        with pytest.raises(BadInput) as exc:
            run(RunRequest(HOVER, WebFlags(), headless=True, out=out))
        assert str(exc.value) == line
        with pytest.raises(BadInput) as exc:
            run(RunRequest(SWAP, WebFlags(), headless=True, out=out, lockstep=True))
        assert str(exc.value) == line
        with pytest.raises(BadInput) as exc:
            fleet_command(SWAP, FleetRequest(headless=True, connect=None, out=out, speed=1.0,
                                             signing_key=None, quiet=True, mock_options={}))
        assert str(exc.value) == line
        with pytest.raises(BadInput) as exc:
            fly_identification(HOVER, None, 1.0, [], out)
        assert str(exc.value) == line
        with monkeypatch.context() as mp, pytest.raises(BadInput) as exc:
            mp.chdir(ro)  # the station's records go to ./runs
            open_station(StationRequest(HOVER, None, None, 1.0))
        assert str(exc.value).startswith("error: runs directory runs: cannot be created in ")
    assert not out.exists()


def test_gcs_run_into_a_read_only_directory_exits_2_with_one_line(tmp_path: Path) -> None:
    with read_only_dir(tmp_path) as ro:
        env = dict(os.environ, PYTHONPATH=str(REPO))
        proc = subprocess.run(
            [sys.executable, "-m", "gcs.cli", "run", str(HOVER), "--headless", "--lockstep",
             "--out", str(ro)], capture_output=True, text=True, timeout=120, env=env,
            cwd=tmp_path)
        assert proc.returncode == 2, proc.stderr
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert lines == [f"error: --out {ro}: {run_dir_problem(ro)}"], proc.stderr
        assert "Traceback" not in proc.stderr and proc.stdout == ""
        assert list(ro.iterdir()) == []
