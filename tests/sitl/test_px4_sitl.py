"""PX4 SITL (SIH quadx) in the loop: missions, ``gcs run --pull-log``, identify --fly (its
onboard log pulled and fitted against its tlog), the kill failsafe, a fleet of two instances
(docs/sitl.md). Needs PX4_SITL_DIR; ``make test-sitl``."""

from __future__ import annotations

import pytest
from flights import fleet_flight, geo_flight, identify_flight, kill_flight, mission_flight

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(900)]


@pytest.mark.parametrize("name", ["hover", "circle", "figure_eight", "paper_obstacle"])
def test_px4_mission(px4, name: str) -> None:
    mission_flight("px4", px4.connect, name)


def test_px4_run_pull_log(px4) -> None:
    """``gcs run --pull-log``: the vehicle's own log of the hover lands in RUN_DIR/onboard."""
    mission_flight("px4", px4.connect, "hover", pull_log=True)


def test_px4_identify_fly(px4) -> None:
    identify_flight("px4", px4.connect)


def test_px4_kill_failsafe(px4) -> None:
    fig = kill_flight("px4", px4.connect)
    # PX4's offboard loss (COM_OF_LOSS_T, COM_OBL_RC_ACT): it leaves OFFBOARD by itself (to
    # POSCTL without RC, then lands); once disarmed it reports the user's OFFBOARD intent again
    offboard = 6 << 16
    assert len(fig["modes"]) >= 2 and fig["modes"][0] & 0xFF0000 == offboard, fig
    assert fig["modes"][1] & 0xFF0000 != offboard and fig["mode_change_after_s"] < 5.0, fig


def test_px4_fleet_of_two(px4_pair) -> None:
    fleet_flight([s.connect for s in px4_pair])


def test_px4_imported_plan_in_its_local_frame(px4) -> None:
    """A QGroundControl plan imported and placed at PX4's EKF origin flies on SIH; the
    station's projection agrees with PX4's LOCAL_POSITION_NED (issue #23)."""
    geo_flight("px4", px4.connect)
