"""The opt-in suite against real SITL builds (``make test-sitl``; docs/sitl.md).

Not collected unless the run selects the ``sitl`` marker (``pytest -m sitl tests/sitl``), so
the default ``make test`` never sees it. With neither ``PX4_SITL_DIR`` nor ``ARDUPILOT_SITL``
set, the run stops at once with one line saying what to set; with one of them set, the other
autopilot's tests are skipped with that line.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sitl_launch import Sitl, start_arducopter, start_px4, wait_log  # noqa: E402

WHAT_TO_SET = ("set PX4_SITL_DIR=<PX4-Autopilot>/build/px4_sitl_default (PX4 SIH) and/or "
               "ARDUPILOT_SITL=<ardupilot>/build/sitl/bin/arducopter with "
               "ARDUPILOT_DEFAULTS=<ardupilot>/Tools/autotest/default_params/copter.parm")
#: PX4: seconds from start until its commander says it is ready (heavily loaded: ~15 s).
PX4_READY_TIMEOUT_S = 90.0


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    """Ignore this directory's tests unless the marker expression names ``sitl``."""
    if collection_path.name.startswith("test_") and "sitl" not in (config.option.markexpr or ""):
        return True
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    mine = [i for i in items if "sitl" in i.keywords]
    if mine and not (os.environ.get("PX4_SITL_DIR") or os.environ.get("ARDUPILOT_SITL")):
        pytest.exit(f"SITL suite skipped: {WHAT_TO_SET}", returncode=0)


@pytest.fixture(scope="session")
def px4_build() -> Path:
    """``PX4_SITL_DIR`` (bin/px4 and etc/ in it), else the tests skip."""
    d = os.environ.get("PX4_SITL_DIR")
    if not d:
        pytest.skip(f"PX4 SITL not set: {WHAT_TO_SET}")
    p = Path(d)
    if not (p / "bin" / "px4").is_file() or not (p / "etc").is_dir():
        pytest.fail(f"PX4_SITL_DIR={d}: no bin/px4 and etc/ there")
    return p


@pytest.fixture(scope="session")
def ardupilot_build() -> tuple[Path, Path]:
    """(``ARDUPILOT_SITL``, ``ARDUPILOT_DEFAULTS``), else the tests skip."""
    b, d = os.environ.get("ARDUPILOT_SITL"), os.environ.get("ARDUPILOT_DEFAULTS")
    if not b or not d:
        pytest.skip(f"ArduCopter SITL not set: {WHAT_TO_SET}")
    for v, name in ((b, "ARDUPILOT_SITL"), (d, "ARDUPILOT_DEFAULTS")):
        if not Path(v).is_file():
            pytest.fail(f"{name}={v}: no such file")
    return Path(b), Path(d)


@pytest.fixture
def px4(px4_build: Path, tmp_path: Path) -> Iterator[Sitl]:
    """A fresh PX4 SIH instance 0 at PX4's default home, ready for take-off; stopped after."""
    s = start_px4(px4_build, 0, tmp_path)
    try:
        wait_log(s, "Ready for takeoff", PX4_READY_TIMEOUT_S)
        yield s
    finally:
        s.stop()


@pytest.fixture
def px4_pair(px4_build: Path, tmp_path: Path) -> Iterator[list[Sitl]]:
    """Instances 0 and 1 with homes 6 m apart east-west (fleets/swap.toml: a at x = -3 m,
    b at x = +3 m): longitudes 8.545594 deg -/+ 3 m."""
    import math

    lat, lon, alt = 47.397742, 8.545594, 488.0
    dlon = math.degrees(3.0 / (6378137.0 * math.cos(math.radians(lat))))
    out: list[Sitl] = []
    try:
        for i, sign in ((0, -1.0), (1, 1.0)):
            out.append(start_px4(px4_build, i, tmp_path, (lat, lon + sign * dlon, alt)))
        for s in out:
            wait_log(s, "Ready for takeoff", PX4_READY_TIMEOUT_S)
        yield out
    finally:
        for s in out:
            s.stop()


@pytest.fixture
def arducopter(ardupilot_build: tuple[Path, Path], tmp_path: Path) -> Iterator[Sitl]:
    """A fresh ArduCopter SITL (EEPROM wiped) with SERIAL0 to a free loopback port; the
    station itself waits for its EKF and pre-arm checks; stopped after."""
    s = start_arducopter(*ardupilot_build, tmp_path)
    try:
        wait_log(s, "Loaded defaults", 30.0)
        yield s
    finally:
        s.stop()
