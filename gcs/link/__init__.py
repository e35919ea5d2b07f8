"""MAVLink link to one vehicle (pymavlink), by concern:

- :mod:`gcs.link.transport`: connection, receive and heartbeat threads, send lock, .tlog tee;
- :mod:`gcs.link.telemetry`: :class:`TelemetryState` and the decoding table (pure);
- :mod:`gcs.link.commands`: COMMAND_LONG results and COMMAND_ACK matching;
- :mod:`gcs.link.vehicle`: :class:`VehicleLink`, tying them together;
- :mod:`gcs.link.errors`: :class:`LinkError`, signing-key loading.

Autopilot specifics (mode tables, setpoint frame) live in :mod:`gcs.autopilot`. Frames are as
on the wire (NED/FRD); conversion to ENU/FLU only in ``controller.frames``. Every module that
needs pymavlink takes it from :mod:`gcs.link.wire` (MAVLink 2 is selected there, before
``mavutil`` is first imported).
"""

from gcs.autopilot.px4 import MAV_FRAME_BODY_NED, VELOCITY_YAWRATE_TYPE_MASK
from gcs.link.commands import ACK_RESULT_NAMES, AckBook, CommandResult
from gcs.link.errors import (
    SIGNING_ERROR_BAD_KEY,
    SIGNING_ERROR_NO_KEY,
    LinkError,
    LockstepMismatch,
    load_signing_key,
)
from gcs.link.telemetry import LANDED_STATE_NAMES, TelemetryState
from gcs.link.vehicle import EventCallback, VehicleLink
from gcs.link.wire import DEFAULT_URL, GCS_COMPONENT_ID, GCS_SYSTEM_ID, mavlink
from mavcommon.px4 import MODE_HOLD, MODE_LAND, MODE_OFFBOARD, px4_custom_mode, px4_mode_name
from mavcommon.tlog import TlogWriter

__all__ = [
    "ACK_RESULT_NAMES",
    "DEFAULT_URL",
    "GCS_COMPONENT_ID",
    "GCS_SYSTEM_ID",
    "LANDED_STATE_NAMES",
    "MAV_FRAME_BODY_NED",
    "MODE_HOLD",
    "MODE_LAND",
    "MODE_OFFBOARD",
    "SIGNING_ERROR_BAD_KEY",
    "SIGNING_ERROR_NO_KEY",
    "VELOCITY_YAWRATE_TYPE_MASK",
    "AckBook",
    "CommandResult",
    "EventCallback",
    "LinkError",
    "LockstepMismatch",
    "TelemetryState",
    "TlogWriter",
    "VehicleLink",
    "load_signing_key",
    "mavlink",
    "px4_custom_mode",
    "px4_mode_name",
]
