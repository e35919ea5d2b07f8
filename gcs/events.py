"""The station's event vocabulary: severities, the safety monitor's event kinds and every kind
of :class:`gcs.engine.types.SessionEvent` (what events.jsonl, the consoles and the TUIs show).

Enums are :class:`enum.StrEnum`: a member *is* its ``.value`` string, so events.jsonl,
summary.json's ``safety_counts`` and every UI keep the exact strings they always had. The
kinds come from three places: the link's telemetry decoding (``gcs.link.telemetry``, strings
there: :data:`LINK_KINDS` are the ones it emits), the safety monitor (``gcs.safety``, forwarded
as ``safety.<kind>``) and the flight engine.
"""

from __future__ import annotations

from enum import StrEnum


class Severity(StrEnum):
    """How much an event matters to the operator."""

    INFO = "info"
    WARNING = "warning"
    CRITICAL = "critical"


class SafetyKind(StrEnum):
    """What the safety monitor (``gcs.safety``) logged and counted."""

    ALTITUDE = "altitude"
    BAD_STATE = "bad_state"
    FALLBACK = "fallback"
    FENCE = "fence"
    GEOFENCE = "geofence"
    NONFINITE_U = "nonfinite_u"
    STALE_TELEMETRY = "stale_telemetry"
    TRACKING_ERROR = "tracking_error"
    U_MAX_VIOLATION = "u_max_violation"
    # found outside the gate (``SafetyMonitor.record_external``)
    LINK_LOST = "link_lost"
    OPERATOR_ABORT = "operator_abort"
    LEFT_OFFBOARD = "left_offboard"


class EventKind(StrEnum):
    """Every kind of session event."""

    # the link (gcs.link.telemetry / gcs.link.vehicle)
    CONNECTED = "connected"
    LINK_LOST = "link_lost"
    LINK_REGAINED = "link_regained"
    MODE = "mode"
    ARMED = "armed"
    DISARMED = "disarmed"
    LANDED_STATE = "landed_state"
    VEHICLE_REBOOT = "vehicle_reboot"
    STATUSTEXT = "statustext"
    TELEMETRY_INVALID = "telemetry_invalid"
    #: a link event of a kind this table does not know (its kind in ``data["link_kind"]``)
    LINK_OTHER = "link_other"
    # the safety monitor's events, forwarded by the engine
    SAFETY_ALTITUDE = "safety.altitude"
    SAFETY_BAD_STATE = "safety.bad_state"
    SAFETY_FALLBACK = "safety.fallback"
    SAFETY_FENCE = "safety.fence"
    SAFETY_GEOFENCE = "safety.geofence"
    SAFETY_NONFINITE_U = "safety.nonfinite_u"
    SAFETY_STALE_TELEMETRY = "safety.stale_telemetry"
    SAFETY_TRACKING_ERROR = "safety.tracking_error"
    SAFETY_U_MAX_VIOLATION = "safety.u_max_violation"
    # the engine: commands
    COMMAND_CANCELLED = "command_cancelled"
    COMMAND_FAILED = "command_failed"
    COMMAND_INTERRUPTED = "command_interrupted"
    # the engine: phases and procedures
    PHASE = "phase"
    FLIGHT_PHASE = "flight_phase"
    PREFLIGHT = "preflight"
    CONTROLLER = "controller"
    PARAM = "param"
    STREAMS = "streams"
    GROUND = "ground"
    ARMING = "arming"
    WAITING = "waiting"
    POSITION = "position"
    TAKEOFF = "takeoff"
    TAKEOFF_SHORT = "takeoff_short"
    OFFBOARD = "offboard"
    HOLD = "hold"
    ROUTE = "route"
    ROUTE_DONE = "route_done"
    SETTLE = "settle"
    THEOREM1 = "theorem1"
    TRACKING = "tracking"
    TRACKING_DONE = "tracking_done"
    PAUSED = "paused"
    RESUME = "resume"
    RESUMED = "resumed"
    EXCITATION = "excitation"
    EXCITATION_DONE = "excitation_done"
    EXCITATION_CUT = "excitation_cut"
    LANDING = "landing"
    LANDING_ROUTE = "landing_route"
    NO_CLEAR_LANDING = "no_clear_landing"
    LANDED = "landed"
    #: the land mode's confirmation was lost, but the vehicle reports itself landing or down
    LAND_UNCONFIRMED = "land_unconfirmed"
    # the engine: interrupts and failsafes
    ABORT = "abort"
    OPERATOR_ABORT = "operator_abort"
    LEFT_OFFBOARD = "left_offboard"
    TELEMETRY_LOST = "telemetry_lost"
    STATION_STALL = "station_stall"
    FAILSAFE = "failsafe"
    CLOSED = "closed"
    # the headless driver, the fleet
    RESULT = "result"
    FAILED = "failed"
    HEADLESS_LAND = "headless_land"
    SEPARATION_BREACH = "separation_breach"
    #: a fleet vehicle's steps ran late: the station could not keep up (gcs.fleet.flight)
    STATION_OVERLOADED = "station_overloaded"

    @classmethod
    def of_safety(cls, kind: SafetyKind | str) -> EventKind:
        """The session event that forwards a safety monitor event."""
        return cls(f"safety.{SafetyKind(kind)}")


#: the kinds the link's telemetry decoding emits
LINK_KINDS = frozenset({
    EventKind.CONNECTED, EventKind.LINK_LOST, EventKind.LINK_REGAINED, EventKind.MODE,
    EventKind.ARMED, EventKind.DISARMED, EventKind.LANDED_STATE, EventKind.VEHICLE_REBOOT,
    EventKind.STATUSTEXT, EventKind.TELEMETRY_INVALID,
})
