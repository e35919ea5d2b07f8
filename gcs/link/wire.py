"""pymavlink, set up once for the whole link package: MAVLink 2 framing (needed for signing;
set before ``mavutil`` is imported), the common dialect, and the ground station's identity."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
# mavutil loads the dialect MAVLINK_DIALECT names when it is imported, "all" when unset (every
# dialect at once, ~0.1 s of the station's start-up); the station speaks common (each of its
# connections asks for it), so that one is loaded, and the variable is put back as it was for
# the processes this one starts
_DIALECT_GIVEN = "MAVLINK_DIALECT" in os.environ
if not _DIALECT_GIVEN:
    os.environ["MAVLINK_DIALECT"] = "common"
try:
    from pymavlink import mavutil  # noqa: E402
finally:
    if not _DIALECT_GIVEN:
        os.environ.pop("MAVLINK_DIALECT", None)

mavlink = mavutil.mavlink

#: Default connection: where PX4 SITL (and the bundled mock) send their onboard/API link.
DEFAULT_URL = "udpin:127.0.0.1:14540"
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER

__all__ = ["DEFAULT_URL", "GCS_COMPONENT_ID", "GCS_SYSTEM_ID", "mavlink", "mavutil"]
