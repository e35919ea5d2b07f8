"""Shared pytest fixtures and settings (keep it small).

Hypothesis: on CI (``CI`` set, as ``.ci/run`` does) the property tests draw the same examples on
every run (``derandomize``), so a red CI names a real regression, never a new random draw; a
developer's local runs stay random and keep searching (a found case goes into the test as an
``@example``).
"""

import os

import pytest
from hypothesis import settings

from sitl_mock.testing import sitl_mock  # noqa: F401  (fixture: a running sitl-mock process)

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

#: Test files that run on the wall clock (marked ``wallclock``): their subject is time, or
#: they fly or talk to a process whose clock is real (a mock at ``--speed``, MAVProxy, MAVSDK,
#: the TUI at 20 Hz, a hostile vehicle, a browser). ``make test`` runs them apart from the
#: CPU-bound rest, two at a time, so that no flight's deadline meets a saturated machine
#: (docs/testing.md). A test in one of these files that runs nothing on the wall clock all the
#: same (a lockstep flight, an offline campaign) carries ``@pytest.mark.cpu_paced`` and runs
#: with the rest. Every other flight in the suite is in lockstep.
WALLCLOCK_FILES = {
    "tests/integration/test_ardupilot_flight.py",
    "tests/integration/test_ardupilot_guid_timeout.py",
    "tests/integration/test_ardupilot_mavproxy.py",
    "tests/integration/test_ardupilot_mavsdk.py",
    "tests/integration/test_clock_stall.py",
    "tests/integration/test_fleet_overload.py",  # one vehicle's steps made late on purpose
    "tests/integration/test_gcs_flight.py",
    "tests/integration/test_geo_flight.py",
    "tests/integration/test_lockstep.py",  # stalls and halts measured in wall seconds
    "tests/integration/test_mission_mavproxy.py",
    "tests/integration/test_mock_mavproxy.py",
    "tests/integration/test_mock_mavsdk.py",
    "tests/integration/test_station_stall.py",
    "tests/integration/test_tui_tmux.py",
    "tests/integration/test_whole_flight.py",
    "tests/gcs/test_autopilot_ardupilot.py",
    "tests/gcs/test_engine_run_cmd.py",
    "tests/gcs/test_engine_session.py",
    "tests/gcs/test_fleet_tui.py",
    "tests/gcs/test_identify_mavsdk.py",
    "tests/gcs/test_logs.py",
    "tests/gcs/test_params.py",
    "tests/gcs/test_params_offboard.py",
    "tests/gcs/test_tui.py",
    "tests/gcs/test_web_browser.py",
    "tests/gcs/test_web_security.py",
    "tests/gcs/test_web_station.py",
    "tests/sitl_mock/test_ardupilot_protocol.py",
    "tests/sitl_mock/test_mock_clock.py",
    "tests/sitl_mock/test_mock_faults.py",
    "tests/sitl_mock/test_mock_fuzz.py",
    "tests/sitl_mock/test_mock_protocol.py",
    "tests/sitl_mock/test_onboard_log.py",
    "tests/sitl_mock/test_plant.py",
    "tests/campaign/test_runner.py",
}
#: Of those, the ones that take most of a core for their whole length (a Textual app drawing
#: at 20 Hz, a browser): one xdist group, so no two of them run at once.
HEAVY_FILES = {
    "tests/gcs/test_engine_run_cmd.py",
    "tests/gcs/test_fleet_tui.py",
    "tests/gcs/test_tui.py",
    "tests/gcs/test_web_browser.py",
    "tests/gcs/test_web_station.py",
    "tests/integration/test_tui_tmux.py",
}
#: The tests that start a Ray instance: one xdist group of their own (in either part), so one
#: Ray starts at a time. Each ends only its own Ray (``ray.shutdown()``, or by pid under its
#: own RAY_TMPDIR: tests/campaign/conftest.py), so they may run beside the heavy group.
RAY_FILES = {
    "tests/campaign/test_runner.py",
    "tests/campaign/test_resume_cluster.py",
}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark the wall-clock files' tests ``wallclock`` (but those marked ``cpu_paced``); put the
    heavy ones in one xdist group and the Ray ones in another."""
    for item in items:
        path = item.nodeid.split("::", 1)[0]
        if path in WALLCLOCK_FILES and item.get_closest_marker("cpu_paced") is None:
            item.add_marker(pytest.mark.wallclock)
        if path in HEAVY_FILES:
            item.add_marker(pytest.mark.xdist_group("heavy"))
        elif path in RAY_FILES:
            item.add_marker(pytest.mark.xdist_group("ray"))


if os.environ.get("GCS_TEST_CPU_LOG"):  # per-test CPU (this process + reaped children), s

    import json
    import resource
    import time

    def _cpu() -> float:
        s = resource.getrusage(resource.RUSAGE_SELF)
        c = resource.getrusage(resource.RUSAGE_CHILDREN)
        return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):  # noqa: ANN001, ANN201
        c0, w0 = _cpu(), time.monotonic()
        yield
        rec = {"id": item.nodeid, "cpu_s": round(_cpu() - c0, 3),
               "wall_s": round(time.monotonic() - w0, 3)}
        with open(os.environ["GCS_TEST_CPU_LOG"], "a", encoding="utf-8") as fh:
            fh.write(json.dumps(rec) + "\n")
