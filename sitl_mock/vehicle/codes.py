"""The MAVLink codes the simulated vehicle answers with (MAV_RESULT, MAV_LANDED_STATE,
MAV_SEVERITY, the SET_POSITION_TARGET frames it takes, the forced-disarm magic number), as plain
ints, the way they go on the wire."""

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_LANDED_STATE
LANDED_UNDEFINED, ON_GROUND, IN_AIR, TAKEOFF, LANDING = 0, 1, 2, 3, 4
# MAV_SEVERITY
SEV_CRITICAL, SEV_ERROR, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 3, 4, 5, 6

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8
#: ARM_DISARM param2 that forces disarming (PX4 and ArduPilot).
FORCE_MAGIC = 21196
