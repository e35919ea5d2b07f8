"""MAV_RESULT (MAVLink common.xml): what a COMMAND_ACK says of a command, as an IntEnum so a
result is named where it is compared and logged, and equal to the wire's integer."""

from __future__ import annotations

from enum import IntEnum


class MavResult(IntEnum):
    """COMMAND_ACK.result."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6
    COMMAND_LONG_ONLY = 7
    COMMAND_INT_ONLY = 8
    COMMAND_UNSUPPORTED_MAV_FRAME = 9

