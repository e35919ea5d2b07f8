"""The simulated vehicle: plant (``controller.model``), PX4-like flight modes and rules. Pure.

:class:`Vehicle` is the plant (integration, ground contact, disturbances, the u_max monitor of
accepted setpoints) with PX4's mode, arming and failsafe rules; another autopilot's rules
override the rule methods in a subclass (:class:`sitl_mock.ardupilot.CopterVehicle`):
``arm``/``disarm``/``set_mode``/``takeoff``/``land``/``rtl``, ``offer_setpoint``,
``_mode_command``, ``_mode_transitions``, ``_check_failsafes``, ``landed_state``.

No sockets, no files, no wall clock: the server calls :meth:`Vehicle.step` with simulated time
steps and calls the command/setpoint methods; the vehicle answers with result codes and queues
STATUSTEXT-style events in :attr:`Vehicle.events`.

Frames: the plant state ``x = [x, y, z, psi, u, v, w, r]`` is world ENU / body FLU (paper frame,
see ``controller.model``). MAVLink NED/FRD values are converted only via ``controller.frames``.

Modules (this package re-exports their public names: ``from sitl_mock import vehicle as V``,
``V.Vehicle``, ``V.ACCEPTED``):

* ``core``: :class:`Vehicle` (state, parameters and true plant, the physics step),
  :class:`PlantOptions`, :class:`Counters`;
* ``modes``: PX4's modes and their rules (arming, mode commands, landed state, transitions);
* ``mode_control``: what each mode flies (PX4's position controller and its limits);
* ``offboard``: offboard setpoints (:class:`Setpoint`, the u_max monitor, freshness);
* ``failsafes``: failsafes and timers (offboard and link loss, auto-disarm);
* ``codes``: the MAVLink codes it answers with (MAV_RESULT, landed state, severities).

:class:`Vehicle` is made of one mixin per role (``modes.ModeRules``,
``mode_control.ModeControl``, ``offboard.OffboardSetpoints``, ``failsafes.Failsafes``): each
module reads on its own, and a dialect's subclass overrides any of their methods.
"""

from __future__ import annotations

from .codes import (
    ACCEPTED,
    DENIED,
    FAILED,
    FORCE_MAGIC,
    IN_AIR,
    LANDED_UNDEFINED,
    LANDING,
    MAV_FRAME_BODY_NED,
    MAV_FRAME_LOCAL_NED,
    ON_GROUND,
    SEV_CRITICAL,
    SEV_ERROR,
    SEV_INFO,
    SEV_NOTICE,
    SEV_WARNING,
    TAKEOFF,
    TEMPORARILY_REJECTED,
    UNSUPPORTED,
)
from .core import AIRBORNE_HEIGHT, GROUND_EPS, Counters, PlantOptions, Vehicle
from .mode_control import FALL_SPEED, YAW_P
from .modes import (
    MAIN_ACRO,
    MAIN_ALTCTL,
    MAIN_AUTO,
    MAIN_MANUAL,
    MAIN_OFFBOARD,
    MAIN_POSCTL,
    MAIN_STABILIZED,
    MODE_HOLD,
    MODE_LAND,
    MODE_NAMES,
    MODE_OFFBOARD,
    MODE_POSCTL,
    MODE_RTL,
    MODE_TAKEOFF,
    SUB_LAND,
    SUB_LOITER,
    SUB_MISSION,
    SUB_READY,
    SUB_RTL,
    SUB_TAKEOFF,
    SUPPORTED_MODES,
    mode_name,
)
from .offboard import Setpoint

__all__ = [
    "ACCEPTED", "AIRBORNE_HEIGHT", "Counters", "DENIED", "FAILED", "FALL_SPEED", "FORCE_MAGIC",
    "GROUND_EPS", "IN_AIR", "LANDED_UNDEFINED", "LANDING", "MAIN_ACRO", "MAIN_ALTCTL",
    "MAIN_AUTO", "MAIN_MANUAL", "MAIN_OFFBOARD", "MAIN_POSCTL", "MAIN_STABILIZED",
    "MAV_FRAME_BODY_NED", "MAV_FRAME_LOCAL_NED", "MODE_HOLD", "MODE_LAND", "MODE_NAMES",
    "MODE_OFFBOARD", "MODE_POSCTL", "MODE_RTL", "MODE_TAKEOFF", "ON_GROUND", "PlantOptions",
    "SEV_CRITICAL", "SEV_ERROR", "SEV_INFO", "SEV_NOTICE", "SEV_WARNING", "SUB_LAND",
    "SUB_LOITER", "SUB_MISSION", "SUB_READY", "SUB_RTL", "SUB_TAKEOFF", "SUPPORTED_MODES",
    "Setpoint", "TAKEOFF", "TEMPORARILY_REJECTED", "UNSUPPORTED", "Vehicle", "YAW_P",
    "mode_name",
]
