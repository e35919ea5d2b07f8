"""`gcs soak` in lockstep, the short form of the soak (docs/soak.md): missions back to back in
one station process against one bundled mock over one kept link, every record checked from its
files, the vehicle's own log audited, the memory of both processes sampled. The long form (30
min at --speed 10) is the documented command whose last result is in docs/soak.md.

Refusals (exit 2, one line, nothing started) are checked without flying."""

from __future__ import annotations

import gc
import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

import gcs.soak as gcs_soak
from gcs.engine.session import FlightSession
from gcs.record_audit import check_record
from gcs.soak import FlightRow, SoakConfig, rss_kb, run_soak, settle_memory

ROOT = Path(__file__).resolve().parents[2]
#: flights of the short soak: hover and the paper mission in turn (about 2 min of CPU)
FLIGHTS = 10
#: this module's tests share one soak, flown by the first (wall bound on a loaded machine)
pytestmark = pytest.mark.timeout(1200)


def _gcs(*args: str, timeout: float = 900.0) -> subprocess.CompletedProcess[str]:
    """``gcs ARGS`` in a process group of its own; on a timeout the whole group (the soak and
    the bundled mock it started) is ended, and the test fails."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH")
                                     else "")
    proc = subprocess.Popen([sys.executable, "-m", "gcs.cli", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail(f"gcs {' '.join(args)} did not finish within {timeout:.0f} s")
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


@pytest.fixture(scope="module")
def soak(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess[str],
                                                            Path]:
    out = tmp_path_factory.mktemp("soak") / "s"
    proc = _gcs("soak", "missions/hover.toml", "missions/paper_obstacle.toml", "--lockstep",
                "--flights", str(FLIGHTS), "--out", str(out))
    return proc, out


def test_the_short_soak_passes(soak: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    proc, out = soak
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == str(out)
    s = json.loads((out / "soak.json").read_text())
    assert s["passed"] and s["finished"] and s["failures"] == [] and s["stopped"] == ""
    assert [f["mission"] for f in s["flights"]] == ["hover", "paper_obstacle"] * (FLIGHTS // 2)
    assert all(f["result"] == "completed" and f["within_limits"] for f in s["flights"])
    assert sum(f["missed_periods"] for f in s["flights"]) == 0
    va = s["vehicle_audit"]
    assert (va["armed_intervals"], va["u_max_excess"], va["obstacle_entries"]) == (FLIGHTS, 0, 0)
    assert va["problems"] == [] and va["min_clearance_m"] > 0.0
    for proc_name in ("station", "mock"):
        fig = s["rss"][proc_name]
        assert fig["warm_kb"] > 0 and fig["growth"] is not None and fig["growth"] <= 0.10


def test_every_record_is_complete_and_its_own(
        soak: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    """Each flight's directory is complete (checked again here from the files), and the kept
    link's counters and tlog are per flight: the hover flights sent as many setpoints and
    grants and logged as many frames, to 10 %, where counts from the link's start would double
    by the second hover flight. Not closer: each flight starts at another vehicle time, so the
    OFFBOARD switch before tracking, which waits for the vehicle's 1 Hz HEARTBEAT to confirm it,
    may stream one second longer (measured: setpoints 398 and 378, 5 %; grants 870 and 848;
    frames 5,088 and 4,902)."""
    _, out = soak
    s = json.loads((out / "soak.json").read_text())
    checks = [check_record(out / f["run_dir"]) for f in s["flights"]]
    assert [c.problems for c in checks] == [() for _ in checks]
    sums = [json.loads((out / f["run_dir"] / "summary.json").read_text()) for f in s["flights"]]
    hover = [x for x in sums if x["mission"] == "hover"]
    frames = [c.tlog_frames for c, f in zip(checks, s["flights"], strict=True)
              if f["mission"] == "hover"]
    for counts in ([x["setpoints_sent"] for x in hover], [x["lockstep_grants"] for x in hover],
                   frames):
        assert max(counts) <= 1.1 * min(counts), counts
    mock = json.loads((out / "mock" / "summary.json").read_text())
    assert (mock["arms"], mock["disarms"], mock["failsafes"]) == (FLIGHTS, FLIGHTS, [])


@pytest.mark.parametrize(("args", "says"), [
    (["missions/hover.toml", "--lockstep"], "give --duration or --flights"),
    (["missions/hover.toml", "missions/helix.toml", "--flights", "2"], "[vehicle] differs"),
    (["missions/hover.toml", "--flights", "1", "--duration", "3x"], "--duration '3x'"),
    (["missions/hover.toml", "--flights", "1", "--lockstep", "--speed", "2"], "exclude"),
    (["missions/hover.toml", "--flights", "1", "--mock-option", "bogus=1"], "--mock-option"),
])
def test_refusals_are_one_line_and_exit_2(tmp_path: Path, args: list[str], says: str) -> None:
    out = tmp_path / "s"
    proc = _gcs("soak", *args, "--out", str(out), timeout=120.0)
    assert proc.returncode == 2, proc.stderr
    assert says in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_missions_of_another_vehicle_are_refused(tmp_path: Path) -> None:
    other = tmp_path / "fast.toml"
    other.write_text((ROOT / "missions" / "hover.toml").read_text().replace(
        "u_max = 1.0", "u_max = 2.0"))
    proc = _gcs("soak", "missions/hover.toml", str(other), "--flights", "2", "--out",
                str(tmp_path / "s"), timeout=120.0)
    assert proc.returncode == 2 and "[vehicle] differs" in proc.stderr


def _sessions() -> int:
    """FlightSession objects this process holds, uncollected garbage included (gc.get_objects
    lists every tracked object that has not been freed, reachable or not)."""
    return sum(isinstance(o, FlightSession) for o in gc.get_objects())


def test_each_flight_is_freed_before_the_next_one(tmp_path: Path) -> None:
    """A flight's objects (its session, its solver and the C workspace behind it, its record's
    buffers) hold one another in reference cycles. Left to the interpreter's thresholds, which
    count objects and not the megabytes behind them, they stayed as garbage for tens of flights
    (the station's RSS rose by a fifth in the 30-minute soak) and were freed in the middle of a
    later flight, in one pause. The soak settles the memory between flights
    (gcs.soak.settle_memory): when a flight's row is handed over, its session is gone, and after
    the soak nothing is left frozen."""
    gc.collect()
    before = _sessions()
    seen: list[int] = []

    def after(_row: FlightRow) -> None:
        seen.append(_sessions())

    res = run_soak(SoakConfig(missions=(ROOT / "missions" / "hover.toml",), out=tmp_path / "s",
                              flights=2, lockstep=True), on_flight=after)
    assert [(f.result, f.within_limits) for f in res.flights] == [("completed", True)] * 2
    # none of the soak's sessions is left; an earlier test's, still held, may have been frozen
    # by the settling (gc.get_objects does not list frozen objects): at most ``before``
    assert all(n <= before for n in seen), (seen, before)
    assert all(f.settle_ms > 0.0 for f in res.flights)
    assert gc.get_freeze_count() == 0


@pytest.mark.skipif(gcs_soak._MALLOC_TRIM is None, reason="no malloc_trim in this C library")
def test_settling_returns_a_finished_threads_free_memory() -> None:
    """A thread that allocated and freed (a flight's control thread) leaves its malloc arena
    as large as it grew, free but resident, behind a block still in use at its end; settling
    hands those pages back: here 32 MB of 1 kB blocks, of which one is kept."""
    kept: list[bytes] = []

    def flight() -> None:
        blocks = [bytes(1000) + bytes([i % 256]) for i in range(32_000)]
        kept.append(blocks[-1])

    settle_memory()
    before = rss_kb(os.getpid())
    th = threading.Thread(target=flight)
    th.start()
    th.join()
    grown = rss_kb(os.getpid())
    settle_memory()
    settled = rss_kb(os.getpid())
    gc.unfreeze()
    assert before is not None and grown is not None and settled is not None
    assert grown - before > 24_000, (before, grown)
    assert settled - before < 8_000, (before, grown, settled)
