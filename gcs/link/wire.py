"""pymavlink, set up once for the whole link package: MAVLink 2 framing (needed for signing;
set before ``mavutil`` is imported), the common dialect, and the ground station's identity."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink

#: Default connection: where PX4 SITL (and the bundled mock) send their onboard/API link.
DEFAULT_URL = "udpin:127.0.0.1:14540"
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER

__all__ = ["DEFAULT_URL", "GCS_COMPONENT_ID", "GCS_SYSTEM_ID", "mavlink", "mavutil"]
