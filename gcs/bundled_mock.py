"""The bundled sitl-mock as the ground station starts it: a real mock process on free loopback
ports flying the mission's ``[vehicle]``, stopped on exit. Used by ``gcs run``, ``gcs fly`` and
the TUI's flight session (product code: no CLI module and no test helper is imported here).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass
class BundledMock:
    """A running bundled mock: ``gcs_url`` is where this GCS listens (the mock's API/offboard
    link, like PX4's 14540), ``monitor_url`` its second (GCS) link, free for observers."""

    gcs_url: str
    monitor_url: str
    pid: int
    log_dir: Path | None


def parse_mock_options(items: list[str]) -> dict[str, Any]:
    """``["loss=0.2", "wind=1,0,0"]`` -> ``{"loss": "0.2", "wind": "1,0,0"}`` (mock options;
    ``prearm-s`` and ``prearm_s`` are the same key). A key given twice collects its values in
    a list (for the mock's repeatable options: ``param=A=1``, ``plant_param=wn_x=4``)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--mock-option wants KEY=VALUE, got {item!r}")
        name = key.strip().lstrip("-").replace("-", "_")
        if name in out:
            prev = out[name]
            out[name] = [*prev, value.strip()] if isinstance(prev, list) else [prev, value.strip()]
        else:
            out[name] = value.strip()
    return out


#: sitl-mock options the ground station sets itself (``--mock-option`` may not override them).
STATION_OPTIONS: dict[str, str] = {
    "speed": "--speed",
    "mission": "the MISSION argument",
    "signing_key": "--signing-key",
    "log": "the run directory",
    "duration": "the station",
    "out": "the station (free loopback ports)",
    "listen": "the station (free loopback ports)",
    "ready_file": "the station (free loopback ports)",
}


def mock_options(items: list[str]) -> dict[str, Any]:
    """``--mock-option`` values -> checked sitl-mock options (:func:`parse_mock_options`, then
    validated as the mock process will, without starting it). ValueError with one line
    naming the option and the reason (bad syntax, an unknown option, a bad value, an option
    the station sets itself)."""
    opts = parse_mock_options(items)
    if not opts:  # nothing to check: no need to load the mock's own parser (its whole vehicle)
        return opts
    for key in opts:
        if key in STATION_OPTIONS:
            raise ValueError(f"--mock-option {key}: set by {STATION_OPTIONS[key]}, not here")
    # lazy: the mock's launcher (pymavlink's common dialect, ~0.1 s) only to check or start a
    # mock: fleet files (gcs.fleet.schema) import this module for parse_mock_options
    from sitl_mock.launcher import check_options

    try:
        check_options(**opts)
    except ValueError as exc:
        raise ValueError(f"--mock-option: {exc}") from None
    return opts


@contextlib.contextmanager
def bundled_mock(
    mission: Path,
    speed: float,
    signing_key: Path | None = None,
    log_dir: Path | None = None,
    options: dict[str, Any] | None = None,
    max_wall_s: float | None = None,
) -> Iterator[BundledMock]:
    """Start the bundled sitl-mock on free loopback ports (``sitl_mock.launcher.running_mock``)
    flying the mission's vehicle; stop it on exit. ``max_wall_s``: the mock exits by itself
    after that long (a safety net should this process be killed before it can stop it)."""
    with started_bundled(
        spawn_bundled(mission, speed, signing_key, log_dir, options, max_wall_s)
    ) as mock:
        yield mock


def spawn_bundled(
    mission: Path,
    speed: float,
    signing_key: Path | None = None,
    log_dir: Path | None = None,
    options: dict[str, Any] | None = None,
    max_wall_s: float | None = None,
) -> SpawnedMock:
    """Start the bundled mock's process (arguments as :func:`bundled_mock`) and return at
    once, while it starts: the caller goes on with its own start-up and then enters
    :func:`started_bundled`, which waits for it and stops it on exit (the caller stops it
    with :meth:`SpawnedMock.stop` should it never get there)."""
    from sitl_mock.launcher import spawn_mock  # lazy: as in mock_options

    opts: dict[str, Any] = {"speed": f"{speed:g}", "mission": str(mission)}
    if max_wall_s is not None:
        opts["duration"] = f"{max_wall_s:.0f}"
    if signing_key is not None:
        opts["signing_key"] = str(signing_key)
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
        opts["log"] = str(log_dir)
    opts.update(options or {})
    return SpawnedMock(spawn_mock(**opts), log_dir)


@dataclass
class SpawnedMock:
    """A bundled mock whose process is starting (:func:`spawn_bundled`); ``handle`` is the
    launcher's ``MockHandle``."""

    handle: Any
    log_dir: Path | None

    def stop(self) -> None:
        """Stop the process (SIGTERM, then SIGKILL) and release the handle."""
        from sitl_mock.launcher import stop_mock  # lazy: as in mock_options

        stop_mock(self.handle)


@contextlib.contextmanager
def started_bundled(spawned: SpawnedMock) -> Iterator[BundledMock]:
    """Wait for a :func:`spawn_bundled` mock's links and first HEARTBEAT (RuntimeError, one
    line ending with its stderr's last, if it exits, binds nothing or stays silent), yield it,
    stop it on exit (also when the wait failed)."""
    try:
        h = spawned.handle
        h.wait_started()
        yield BundledMock(h.api_url, h.gcs_url, h.pid, spawned.log_dir)
    finally:
        spawned.stop()
