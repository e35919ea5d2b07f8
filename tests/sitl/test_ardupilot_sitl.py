"""ArduCopter SITL in the loop: missions, ``gcs run --pull-log``, identify --fly (its onboard
log pulled and fitted against its tlog), the kill failsafe (docs/sitl.md). Needs
ARDUPILOT_SITL and ARDUPILOT_DEFAULTS; ``make test-sitl``."""

from __future__ import annotations

import pytest
from flights import geo_flight, identify_flight, kill_flight, mission_flight

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(900)]


@pytest.mark.parametrize("name", ["hover", "circle", "paper_obstacle"])
def test_arducopter_mission(arducopter, name: str) -> None:
    mission_flight("arducopter", arducopter.connect, name)


def test_arducopter_run_pull_log(arducopter) -> None:
    """``gcs run --pull-log``: the vehicle's own log of the hover lands in RUN_DIR/onboard."""
    mission_flight("arducopter", arducopter.connect, "hover", pull_log=True)


def test_arducopter_identify_fly(arducopter) -> None:
    identify_flight("arducopter", arducopter.connect)


def test_arducopter_kill_failsafe(arducopter) -> None:
    fig = kill_flight("arducopter", arducopter.connect)
    # GUIDED without setpoints (GUID_TIMEOUT) stops and holds; LAND/RTL/BRAKE/LOITER also hold
    guided, loiter, rtl, land, brake = 4, 5, 6, 9, 17
    assert fig["modes"] and fig["modes"][-1] in (guided, loiter, rtl, land, brake), fig


def test_arducopter_imported_plan_in_its_local_frame(arducopter) -> None:
    """A QGroundControl plan imported and placed at ArduCopter's EKF origin flies; the
    station's projection agrees with its LOCAL_POSITION_NED (issue #23)."""
    geo_flight("arducopter", arducopter.connect)
