"""The operations the link needs from an autopilot, and the registry that picks one from a
HEARTBEAT's ``autopilot`` field (MAV_AUTOPILOT enum: 12 PX4, 3 ArduPilot).

A mode is identified by a :data:`ModeId`, a tuple of small ints whose meaning belongs to the
autopilot (PX4: ``(main, sub)``; an ArduPilot module would use ``(mode_number,)``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

ModeId = tuple[int, ...]

_REGISTRY: dict[int, Autopilot] = {}


class Autopilot(ABC):
    """Link-level facts of one autopilot family. Instances are stateless singletons."""

    #: display name ("PX4")
    name: str
    #: HEARTBEAT.autopilot value (MAV_AUTOPILOT)
    mav_autopilot: int
    #: the mode the station flies its velocity setpoints in (PX4 OFFBOARD)
    external_mode: ModeId
    #: the hover-in-place mode (PX4 AUTO.LOITER)
    hold_mode: ModeId
    #: land where it stands (PX4 AUTO.LAND)
    land_mode: ModeId
    #: MAV_FRAME of the SET_POSITION_TARGET_LOCAL_NED velocity setpoint
    setpoint_frame: int
    #: type_mask of that setpoint (velocity + yaw rate; position, acceleration, yaw ignored)
    setpoint_type_mask: int

    @abstractmethod
    def mode_name(self, custom_mode: int) -> str:
        """Operator-readable name of ``HEARTBEAT.custom_mode`` (e.g. 'AUTO.LOITER')."""

    @abstractmethod
    def custom_mode(self, mode: ModeId) -> int:
        """``HEARTBEAT.custom_mode`` value the vehicle reports while in ``mode``."""

    @abstractmethod
    def in_mode(self, custom_mode: int, mode: ModeId) -> bool:
        """Whether a HEARTBEAT with ``custom_mode`` shows the vehicle in ``mode``."""

    @abstractmethod
    def set_mode_params(self, mode: ModeId) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE param1..param3 requesting ``mode``."""

    @abstractmethod
    def telemetry_rates(self, state_rate_hz: float) -> dict[int, float]:
        """Message id -> rate (Hz, vehicle time) to request with SET_MESSAGE_INTERVAL; the
        state (position and attitude) at ``state_rate_hz``, the rest slower. Ordered: the
        attitude is requested before the position (see the engine's connect)."""


def register(autopilot: Autopilot) -> Autopilot:
    """Make ``autopilot`` the one :func:`autopilot_for` returns for its MAV_AUTOPILOT id."""
    _REGISTRY[autopilot.mav_autopilot] = autopilot
    return autopilot


def autopilot_for(heartbeat_autopilot_id: int | None) -> Autopilot | None:
    """The registered autopilot for ``HEARTBEAT.autopilot`` (None: unknown or not heard)."""
    if heartbeat_autopilot_id is None:
        return None
    return _REGISTRY.get(int(heartbeat_autopilot_id))
