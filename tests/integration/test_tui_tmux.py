"""`gcs fly` in a real terminal (tmux): keys in with send-keys, the screen out with capture-pane.

Starts the console script against the bundled mock (--speed 2), connects, takes off, checks
that the telemetry on screen (vehicle time, altitude, mode) is shown and changes, then quits
mid-flight through the quit dialog choosing Hold, and checks the process exited, the vehicle
was left in Hold (from the flight record) and the bundled mock is gone.

Needs tmux (Debian package ``tmux``, installed by ``make venv``); it is not skipped without
tmux: a missing tmux fails the test loudly.
Uses a private tmux server (-L) so it never touches another tmux session.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
TMUX = shutil.which("tmux") or "tmux"  # the Makefile installs it; a missing tmux fails loudly
SPEED = os.environ.get("GCS_TUI_TEST_SPEED", "2")
COLS, ROWS = 140, 42

pytestmark = [
    pytest.mark.integration,
    pytest.mark.slow,
]


class Terminal:
    """One tmux session on a private server socket."""

    def __init__(self, socket: str, cwd: Path) -> None:
        self.socket = socket
        self.cwd = cwd

    def tmux(self, *args: str, check: bool = True) -> str:
        out = subprocess.run(
            [TMUX, "-L", self.socket, *args], capture_output=True, text=True, timeout=10
        )
        if check and out.returncode != 0:
            raise AssertionError(f"tmux {' '.join(args)}: exit {out.returncode}: {out.stderr}")
        return out.stdout

    def start(self, command: str) -> None:
        self.tmux(
            "-f",
            "/dev/null",
            "new-session",
            "-d",
            "-s",
            "gcs",
            "-x",
            str(COLS),
            "-y",
            str(ROWS),
            "-c",
            str(self.cwd),
            command,
        )
        self.tmux("resize-window", "-t", "gcs", "-x", str(COLS), "-y", str(ROWS), check=False)

    def keys(self, *keys: str) -> None:
        for k in keys:
            self.tmux("send-keys", "-t", "gcs", k)
            time.sleep(0.15)

    def screen(self) -> str:
        return self.tmux("capture-pane", "-t", "gcs", "-p")

    def wait_for(self, pred: Callable[[str], bool], timeout_s: float, what: str) -> str:
        deadline = time.monotonic() + timeout_s
        text = ""
        while time.monotonic() < deadline:
            text = self.screen()
            if pred(text):
                return text
            time.sleep(0.2)
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; screen:\n{text}")

    def kill(self) -> None:
        self.tmux("kill-server", check=False)


def field(screen: str, label: str) -> str:
    """The value after ``label`` in the vehicle panel (first match)."""
    m = re.search(rf"│ {re.escape(label)}\s+(.+?)\s+│", screen)
    return m.group(1) if m else ""


def vehicle_time(screen: str) -> float | None:
    m = re.match(r"([0-9.]+) s", field(screen, "time"))
    return float(m.group(1)) if m else None


def altitude(screen: str) -> float | None:
    m = re.match(r"([-+0-9.]+) ([-+0-9.]+) ([-+0-9.]+) m", field(screen, "pos ENU"))
    return float(m.group(3)) if m else None


@pytest.fixture
def terminal(tmp_path: Path):
    term = Terminal(f"gcs-test-{os.getpid()}-{uuid.uuid4().hex[:8]}", tmp_path)  # own server
    yield term
    term.kill()  # SIGHUP to gcs fly, whose exit stops the bundled mock


@pytest.mark.timeout(240)
def test_gcs_fly_in_tmux(terminal: Terminal, tmp_path: Path) -> None:
    gcs = Path(sys.executable).parent / "gcs"
    mission = REPO / "missions" / "paper_obstacle.toml"
    terminal.start(
        f"{gcs} fly {mission} --speed {SPEED} --missions-dir {REPO / 'missions'}; "
        "echo GCS-EXIT=$?; sleep 120"
    )
    screen = terminal.wait_for(lambda s: "DISCONNECTED" in s, 30, "the flight screen")
    assert "paper_obstacle" in screen and "Connect" in screen

    terminal.keys("c")
    screen = terminal.wait_for(lambda s: "Preflight: PASSED" in s, 90, "preflight result")
    assert "Theorem 1" in screen
    terminal.keys("Enter")
    # the dialog closes when the app gets to the key: on a loaded machine that is not at once,
    # and the panels behind the dialog already show telemetry, so wait for the dialog to go
    first = terminal.wait_for(
        lambda s: "Preflight: PASSED" not in s
        and "mock pid" in s
        and vehicle_time(s) is not None
        and "CONNECTED" in s,
        20,
        "the preflight dialog to close and telemetry",
    )
    pid = re.search(r"mock pid (\d+)", first)
    assert pid, first
    mock_pid = int(pid.group(1))
    later = terminal.wait_for(
        lambda s: (vehicle_time(s) or 0) > (vehicle_time(first) or 0) + 0.5,
        10,
        "vehicle time to advance on screen",
    )
    assert field(later, "landed") == "ON_GROUND"

    terminal.keys("t")
    terminal.wait_for(lambda s: "Arm and take off?" in s, 20, "the take-off confirmation")
    terminal.keys("y")
    screen = terminal.wait_for(
        lambda s: field(s, "landed") == "IN_AIR" and "ARMED" in s, 60, "airborne"
    )
    screen = terminal.wait_for(lambda s: (altitude(s) or 0) > 1.2, 60, "climb on screen")
    assert field(screen, "mode").startswith(("OFFBOARD", "AUTO.LOITER"))

    terminal.keys("q")
    terminal.wait_for(lambda s: "Quit while flying?" in s, 20, "the quit dialog")
    terminal.keys("h")
    terminal.wait_for(lambda s: "GCS-EXIT=0" in s, 60, "gcs fly to exit")

    # the record says the vehicle was put in Hold before the ground station went
    runs = list((tmp_path / "runs").glob("*_paper_obstacle"))
    assert len(runs) == 1, runs
    events = [json.loads(line) for line in (runs[0] / "events.jsonl").read_text().splitlines()]
    modes = [e["message"] for e in events if e["kind"] == "mode"]
    assert modes and modes[-1].endswith("AUTO.LOITER"), modes
    # and the bundled mock is gone
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and Path(f"/proc/{mock_pid}").exists():
        time.sleep(0.1)
    assert not Path(f"/proc/{mock_pid}").exists(), f"mock pid {mock_pid} still running"


def gcs_fly_pid(pane_pid: int) -> int:
    """The ``gcs fly`` process: the pane's process itself or its child (sh -c)."""

    def cmdline(pid: int) -> str:
        try:
            return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            return ""

    if " fly " in cmdline(pane_pid):
        return pane_pid
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        pid = int(stat.parent.name)
        if int(fields[1]) == pane_pid and " fly " in cmdline(pid):
            return pid
    raise AssertionError(f"no gcs fly process under pane pid {pane_pid}")


@pytest.mark.timeout(120)
@pytest.mark.parametrize("how", ["SIGTERM", "SIGHUP"])
def test_killing_gcs_fly_stops_the_mock(terminal: Terminal, how: str) -> None:
    """SIGTERM to gcs fly, or the terminal going away (SIGHUP), must not leave the bundled
    mock running (it would keep flying, unattended, on loopback)."""
    gcs = Path(sys.executable).parent / "gcs"
    mission = REPO / "missions" / "hover.toml"
    terminal.start(f"{gcs} fly {mission} --speed {SPEED}")
    terminal.wait_for(lambda s: "DISCONNECTED" in s, 30, "the flight screen")
    terminal.keys("c")
    terminal.wait_for(lambda s: "Preflight:" in s, 90, "preflight result")
    terminal.keys("Enter")
    screen = terminal.wait_for(lambda s: "mock pid" in s, 10, "the mock's pid")
    pid = re.search(r"mock pid (\d+)", screen)
    assert pid, screen
    mock_pid = int(pid.group(1))
    assert _alive(mock_pid)
    pane_pid = int(terminal.tmux("display-message", "-p", "-t", "gcs", "#{pane_pid}"))
    fly_pid = gcs_fly_pid(pane_pid)
    if how == "SIGTERM":
        os.kill(fly_pid, signal.SIGTERM)
    else:
        terminal.kill()  # the tmux server goes: SIGHUP to gcs fly
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and (Path(f"/proc/{mock_pid}").exists() or _alive(fly_pid)):
        time.sleep(0.1)
    still = [
        f"{name} pid {pid}"
        for name, pid in (("mock", mock_pid), ("gcs fly", fly_pid))
        if _alive(pid)
    ]
    for _name, pid in (("gcs fly", fly_pid),):  # never leave our own process behind
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)
    assert not still, f"still running: {still}"


def _alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie counts as gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"
