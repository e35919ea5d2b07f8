"""gcs logs: the log protocol client against the mock (wall clock, no flight: the mock is
armed and disarmed on the ground, which writes one log), through loss and a dead link."""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from gcs.cli import app
from gcs.link import VehicleLink
from gcs.logs.client import LogClient, LogDownloadError
from gcs.logs.pull import pull_log
from sitl_mock.launcher import MockHandle, running_mock
from sitl_mock.testing import MavClient


def _command(c: MavClient, *args: float) -> int:
    for _ in range(20):  # a lossy mock drops some commands or their ACKs
        with contextlib.suppress(AssertionError):
            return int(c.command(*args, timeout=0.4).result)
    raise AssertionError(f"command {args} never ACKed")


@contextlib.contextmanager
def mock_with_log(tmp_path: Path, seconds: float = 2.0, **options: object) -> Iterator[
        MockHandle]:
    """A running mock that armed for ``seconds`` (wall, at speed 5) and disarmed."""
    with running_mock(speed=5, log=str(tmp_path / "mock"), **options) as mock:
        with MavClient(mock.api_url) as c:
            c.wait_heartbeat(autopilot=3 if options.get("autopilot") == "ardupilot" else 12)
            assert _command(c, 400, 1) == 0
            c.drain(seconds)
            assert _command(c, 400, 0, 21196) == 0
            c.drain(0.3)
        yield mock


def _onboard_file(tmp_path: Path) -> bytes:
    (f,) = (tmp_path / "mock" / "onboard").glob("log_*")
    return f.read_bytes()


@contextlib.contextmanager
def link_to(url: str) -> Iterator[VehicleLink]:
    link = VehicleLink(url)
    link.start()
    try:
        link.wait_heartbeat(10)
        yield link
    finally:
        link.close()


def test_download_through_20_percent_loss_is_complete(tmp_path: Path) -> None:
    with mock_with_log(tmp_path, loss=0.2, seed=4) as mock, link_to(mock.gcs_url) as link:
        d = pull_log(link, tmp_path / "out", timeout_s=0.3)
    assert d.path.suffix == ".ulg" and d.rerequests > 0
    assert d.path.read_bytes() == _onboard_file(tmp_path)
    assert not list((tmp_path / "out").glob("*.partial*"))


def test_a_dead_link_leaves_a_partial_file_that_resumes(tmp_path: Path) -> None:
    with mock_with_log(tmp_path, seconds=4.0) as mock:
        with link_to(mock.gcs_url) as link, LogClient(link, timeout_s=0.2) as lc:
            (info,) = lc.list_logs()
            target = tmp_path / "out" / "log.ulg"
            stopped = threading.Event()

            def progress(n: int, total: int) -> None:
                if n >= total // 3 and not stopped.is_set():
                    os.kill(mock.pid, signal.SIGSTOP)  # the vehicle goes silent mid-log
                    stopped.set()

            try:
                with pytest.raises(LogDownloadError, match="run again to resume") as err:
                    lc.download(info, target, progress)
            finally:
                os.kill(mock.pid, signal.SIGCONT)
        partial = err.value.partial
        assert partial.name == "log.ulg.partial" and not target.exists()
        assert 0 < partial.stat().st_size < info.size
        with link_to(mock.gcs_url) as link, LogClient(link, timeout_s=0.3) as lc:
            d = lc.download(info, target)
    assert 0 < d.fetched < d.size  # resumed after the kept part
    assert target.read_bytes() == _onboard_file(tmp_path) and not partial.exists()


def test_cli_list_and_pull_an_ardupilot_log(tmp_path: Path) -> None:
    from pymavlink import DFReader

    with mock_with_log(tmp_path, autopilot="ardupilot", prearm_s=0) as mock:
        runner = CliRunner()
        res = runner.invoke(app, ["logs", "list", "--connect", mock.gcs_url])
        assert res.exit_code == 0 and "1 log(s)" in res.output, res.output
        res = runner.invoke(app, ["logs", "pull", "--connect", mock.gcs_url,
                                  "--out", str(tmp_path / "out")])
        assert res.exit_code == 0, res.output
        res2 = runner.invoke(app, ["logs", "pull", "7", "--connect", mock.gcs_url])
        assert res2.exit_code == 2 and "no log 7" in res2.output
    (f,) = (tmp_path / "out").glob("log_1_*.bin")
    assert str(f) in res.output
    r = DFReader.DFReader_binary(str(f))
    kinds = set()
    while (m := r.recv_match(type=["XKF1", "MSG", "PARM", "ARM"])) is not None:
        kinds.add(m.get_type())
    assert kinds == {"XKF1", "MSG", "PARM", "ARM"}
    res = CliRunner().invoke(app, ["logs", "list"])
    assert res.exit_code == 2 and "--connect" in res.output


@pytest.mark.cpu_paced
def test_run_pull_log_stores_the_flights_log(tmp_path: Path) -> None:
    """gcs run --headless --lockstep --pull-log: the flight's own ULog in RUN_DIR/onboard/,
    equal to the mock's copy, with the flight's setpoints in it."""
    import subprocess
    import sys

    from pyulog import ULog

    run = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "gcs.cli", "run", "missions/hover.toml",
                           "--headless", "--lockstep", "--pull-log", "--out", str(run)],
                          capture_output=True, text=True, timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-2000:]
    (pulled,) = (run / "onboard").glob("log_0_*.ulg")
    assert f"onboard log: {pulled}" in out
    (own,) = (run / "mock" / "onboard").glob("*.ulg")
    assert pulled.read_bytes() == own.read_bytes()
    sp = ULog(str(pulled)).get_dataset("trajectory_setpoint").data["timestamp"]
    assert len(sp) > 100


def test_the_default_log_is_the_last_not_empty_and_an_empty_one_is_refused() -> None:
    """ArduCopter SITL, after a download while it still logs after disarming, lists the log
    it has just opened with 0 bytes (docs/sitl.md)."""
    from gcs.logs.client import LogInfo
    from gcs.logs.pull import NoSuchLog, choose_log

    logs = [LogInfo(1, 100, 2_043_904), LogInfo(2, 101, 24_576), LogInfo(3, 102, 0)]
    assert choose_log(logs).log_id == 2
    assert choose_log(logs, 1).log_id == 1
    with pytest.raises(NoSuchLog, match="log 3 is empty"):
        choose_log(logs, 3)
    with pytest.raises(NoSuchLog, match="no log 7"):
        choose_log(logs, 7)
    with pytest.raises(NoSuchLog, match="every log of the vehicle is empty"):
        choose_log([LogInfo(1, 0, 0)])
    with pytest.raises(NoSuchLog, match="no onboard log"):
        choose_log([])
