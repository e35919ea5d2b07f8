"""Fixtures for the campaign tests: short missions, spec writers, one local Ray per module, and a
private Ray directory for the tests that start Ray outside their own process."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

#: The paper mission's circle and obstacle, 2 s of tracking, no solve deadline (so a trial's
#: result cannot depend on how loaded the machine is).
SHORT_MISSION = """
name = "short_circle"
[vehicle]
tau = [0.5, 0.5, 0.333, 0.2]
u_max = 1.0
takeoff_altitude = 1.5
[trajectory]
type = "circle"
center = [-2.0, 0.0, 1.5]
radius = 2.0
period = 20.0
[[obstacles]]
name = "pole-top"
center = [-2.0, 2.0, 1.5]
radius = 0.3
safety_radius = 0.8
[controller]
horizon = 10
solver = "fast"
[plan]
duration = 2.0
hold_s = 0.5
"""

HOVER_MISSION = """
name = "short_hover"
[vehicle]
tau = [0.5, 0.5, 0.333, 0.2]
u_max = 1.0
takeoff_altitude = 1.5
[trajectory]
type = "hover"
position = [0.0, 0.0, 1.5]
yaw = { mode = "fixed", yaw_deg = 0.0 }
[controller]
horizon = 10
[plan]
duration = 3.0
hold_s = 0.5
land = true
"""


def write_spec(tmp: Path, body: str, mission: str = SHORT_MISSION, name: str = "spec") -> Path:
    """A mission file ``mission.toml`` and a spec ``<name>.toml`` naming it, in ``tmp``."""
    (tmp / "mission.toml").write_text(mission, encoding="utf-8")
    p = tmp / f"{name}.toml"
    p.write_text(body, encoding="utf-8")
    return p


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    """One local Ray (2 CPUs) shared by a module's tests; stopped afterwards by
    ``ray.shutdown()``, which ends the processes this ``ray.init`` started and no others
    (``ray stop --force`` would kill every Ray on the machine: another session's campaign)."""
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()


RAY_BIN = str(Path(sys.executable).parent / "ray")


def _live_processes() -> dict[int, tuple[int, str]]:
    """Every live (not zombie) process: pid -> (parent pid, command line), from /proc."""
    out: dict[int, tuple[int, str]] = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            stat = (Path("/proc") / name / "stat").read_text()
            cmd = (Path("/proc") / name / "cmdline").read_bytes()
        except OSError:
            continue
        state, ppid = stat.rsplit(")", 1)[1].split()[:2]
        if state != "Z":
            out[int(name)] = (int(ppid), cmd.replace(b"\0", b" ").decode(errors="replace"))
    return out


def ray_pids_under(tmp: Path) -> set[int]:
    """The processes of the Ray instances whose temporary directory is ``tmp``: those whose
    command line names it (GCS server, raylet, monitors) and their descendants (workers and
    agents, which rename themselves ``ray::...``). Never this process."""
    procs = _live_processes()
    mine = {pid for pid, (_, cmd) in procs.items() if str(tmp) in cmd}
    while kids := {pid for pid, (ppid, _) in procs.items() if ppid in mine} - mine:
        mine |= kids
    mine.discard(os.getpid())
    return mine


def kill_ray_under(tmp: Path, timeout_s: float = 30.0) -> None:
    """SIGKILL, by pid, every process of the Ray instances under ``tmp``
    (:func:`ray_pids_under`) and wait until none is left; AssertionError naming the survivors
    after ``timeout_s``. Other Ray instances on the machine (another test's, another
    session's campaign) are left alone, unlike ``ray stop --force``."""
    deadline = time.monotonic() + timeout_s
    while pids := ray_pids_under(tmp):
        if time.monotonic() > deadline:
            raise AssertionError(f"Ray processes under {tmp} outlived SIGKILL: {sorted(pids)}")
        for pid in pids:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGKILL)
        time.sleep(0.1)


@pytest.fixture
def private_ray_tmp(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A temporary directory of the test's own for Ray (``RAY_TMPDIR``, set for this process
    and the processes it starts): the sessions, sockets and the ``ray start`` address file of
    every Ray the test starts live there, so no other process's ``ray.init()`` finds its
    cluster, and at the end :func:`kill_ray_under` ends exactly those processes. Short and
    under /tmp: Ray's Unix socket paths must stay under 108 bytes."""
    tmp = Path(tempfile.mkdtemp(prefix="gcsray-", dir="/tmp"))
    monkeypatch.setenv("RAY_TMPDIR", str(tmp))
    try:
        yield tmp
    finally:
        kill_ray_under(tmp)
        shutil.rmtree(tmp, ignore_errors=True)
