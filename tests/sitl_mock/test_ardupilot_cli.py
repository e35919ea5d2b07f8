"""``sitl-mock --autopilot`` / ``--prearm-s`` on the command line: bad values exit 2 with a
one-line error naming the option; ``gcs run --mock-option autopilot=ardupilot`` maps to them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from mavcommon.held_ports import hold_udp_ports
from sitl_mock.launcher import _option_args

ROOT = Path(__file__).resolve().parents[2]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    """The mock on free ports (sending to held ports nobody reads), for 0.1 s of wall time."""
    held = hold_udp_ports(2)
    try:
        for h in held:
            h.park()
        a, b = (h.port for h in held)
        return subprocess.run([sys.executable, "-m", "sitl_mock", "--listen", "0", "--listen",
                               "0", "--out", f"udp:127.0.0.1:{a}", "--out", f"udp:127.0.0.1:{b}",
                               *args, "--duration", "0.1"], cwd=ROOT, capture_output=True,
                              text=True, timeout=60)
    finally:
        for h in held:
            h.close()


@pytest.mark.parametrize(("args", "needle"), [
    (["--autopilot", "apm"], "--autopilot"),
    (["--autopilot", "ardupilot", "--prearm-s", "-1"], "--prearm-s"),
    (["--autopilot", "ardupilot", "--prearm-s", "nan"], "--prearm-s"),
    (["--prearm-s", "5"], "--prearm-s: only with --autopilot ardupilot"),
])
def test_bad_autopilot_options_exit_2(args: list[str], needle: str) -> None:
    res = _run(*args)
    assert res.returncode == 2
    assert needle in res.stderr


def test_ardupilot_starts_and_says_so() -> None:
    res = _run("--autopilot", "ardupilot", "--prearm-s", "30")
    assert res.returncode == 0, res.stderr
    assert res.stderr.startswith("sitl-mock: sysid 1") and "autopilot ardupilot" in res.stderr


def test_mock_option_names_map_to_the_flags() -> None:
    # what `gcs run --mock-option autopilot=ardupilot --mock-option prearm-s=30` passes on
    assert _option_args({"autopilot": "ardupilot", "prearm_s": "30"}) == [
        "--autopilot", "ardupilot", "--prearm-s", "30"]
