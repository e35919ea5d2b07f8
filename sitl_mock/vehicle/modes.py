"""PX4's flight modes and their rules: which modes exist, arming and disarming, the mode
commands (DO_SET_MODE, NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH), what a mode change resets,
the landed state and the vehicle's own transitions (take-off done -> Hold).

Modes are PX4 ``(main, sub)`` pairs; the ones the ground station uses come from
:mod:`mavcommon.px4`. What each mode flies is :mod:`sitl_mock.vehicle.mode_control`.
"""

from __future__ import annotations

import math

import numpy as np

from mavcommon.px4 import MODE_HOLD as PX4_MODE_HOLD
from mavcommon.px4 import MODE_LAND as PX4_MODE_LAND
from mavcommon.px4 import MODE_OFFBOARD as PX4_MODE_OFFBOARD
from mavcommon.px4 import px4_custom_mode, px4_mode_name

from .codes import (
    ACCEPTED,
    DENIED,
    IN_AIR,
    LANDING,
    ON_GROUND,
    SEV_INFO,
    SEV_WARNING,
    TAKEOFF,
    UNSUPPORTED,
)

# PX4 main modes and AUTO sub modes
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = (
    1, 2, 3, 4, 5, 6, 7,
)
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6

MODE_POSCTL = (MAIN_POSCTL, 0)
MODE_OFFBOARD = PX4_MODE_OFFBOARD  # the modes the ground station uses: mavcommon's definition
MODE_HOLD = PX4_MODE_HOLD
MODE_TAKEOFF = (MAIN_AUTO, SUB_TAKEOFF)
MODE_LAND = PX4_MODE_LAND
MODE_RTL = (MAIN_AUTO, SUB_RTL)

MODE_NAMES: dict[tuple[int, int], str] = {
    m: px4_mode_name(px4_custom_mode(*m))
    for m in (MODE_POSCTL, MODE_OFFBOARD, MODE_HOLD, MODE_TAKEOFF, MODE_LAND, MODE_RTL)
}
SUPPORTED_MODES = frozenset(MODE_NAMES)


def mode_name(mode: tuple[int, int]) -> str:
    """Human name of a (main, sub) PX4 mode."""
    return MODE_NAMES.get(mode, f"mode({mode[0]},{mode[1]})")


class ModeRules:
    """PX4's mode and arming rules, mixed into :class:`sitl_mock.vehicle.Vehicle` (its state:
    ``mode``, ``armed``, ``x``, ``params``, the hold/take-off/RTL targets; ``say`` queues the
    STATUSTEXTs). Commands return ``(MAV_RESULT, reason)``; a refusal changes nothing."""

    def _default_takeoff_alt(self) -> float:
        """Take-off height (m above home) when a command gives none: PX4's MIS_TAKEOFF_ALT."""
        return float(self.params["MIS_TAKEOFF_ALT"])

    def landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if not self.armed:
            return ON_GROUND if self.on_ground else IN_AIR
        if self.mode == MODE_TAKEOFF and self.x[2] < self.takeoff_alt - 0.1:
            return TAKEOFF
        if self.on_ground and not self._climbing_commanded():
            return ON_GROUND
        if self.mode == MODE_LAND or (self.mode == MODE_RTL and self.rtl_phase == "land"):
            return LANDING
        return IN_AIR

    def _climbing_commanded(self) -> bool:
        return bool(self.u_cmd[2] > 0.05)

    def _set_mode(self, mode: tuple[int, int], reason: str = "") -> None:
        if mode == self.mode:
            return
        old = self.mode
        self.mode = mode
        self.counters.mode_changes += 1
        if mode != MODE_HOLD or reason != "failsafe":
            self.failsafe_hold_since = None
        p = self.x[0:3].copy()
        if mode in (MODE_HOLD, MODE_TAKEOFF, MODE_LAND, MODE_POSCTL):
            self.hold_target = p
            self.hold_yaw = float(self.x[3])
        elif mode == MODE_RTL:
            self.rtl_phase = "climb"
            self.hold_yaw = float(self.x[3])
        if old == MODE_OFFBOARD:
            self.offboard_lost = False
        self.say(SEV_INFO, f"Mode {mode_name(mode)}" + (f" ({reason})" if reason else ""))

    def arm(self, force: bool = False) -> tuple[int, str]:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 1."""
        if self.armed:
            return ACCEPTED, ""
        if self.mode == MODE_LAND and not force:
            return DENIED, "Arming denied: not in a mode that allows it (Land)"
        if self.mode == MODE_RTL and not force:
            return DENIED, "Arming denied: not in a mode that allows it (RTL)"
        if self.mode == MODE_OFFBOARD and not self.setpoint_fresh() and not force:
            return DENIED, "Arming denied: no offboard setpoints"
        self.armed = True
        self.arm_time = self.t
        self.has_flown = not self.on_ground
        self.touchdown_time = None
        self.counters.arms += 1
        self.say(SEV_INFO, "Armed")
        return ACCEPTED, ""

    def disarm(self, force: bool = False, reason: str = "") -> tuple[int, str]:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 0 (refused in the air unless forced)."""
        if not self.armed:
            return ACCEPTED, ""
        if not self.on_ground and not force:
            return DENIED, "Disarming denied: not landed"
        self.armed = False
        self.arm_time = None
        self.counters.disarms += 1
        self.say(SEV_INFO, "Disarmed" + (f" ({reason})" if reason else ""))
        self.service_after_disarm()
        if self.mode == MODE_LAND:  # PX4: back to Hold once landed and disarmed (as recorded)
            self._set_mode(MODE_HOLD, "disarmed")
        return ACCEPTED, ""

    def set_mode(self, main: int, sub: int) -> tuple[int, str, bool]:
        """DO_SET_MODE custom (main, sub). Returns (MAV_RESULT, reason, mode actually changed)."""
        mode = (int(main), int(sub) if int(main) == MAIN_AUTO else 0)
        if mode not in SUPPORTED_MODES:
            return UNSUPPORTED, f"Mode {mode_name(mode)} not supported by the mock", False
        if mode == MODE_OFFBOARD and not self.setpoint_fresh():
            return DENIED, "Switching to Offboard is currently not available", False
        if mode == MODE_TAKEOFF:
            self.takeoff_alt = float(self.params["MIS_TAKEOFF_ALT"])
        if mode == MODE_TAKEOFF and self.mode == MODE_TAKEOFF:
            return ACCEPTED, "", False
        changed = mode != self.mode
        self._set_mode(mode)
        if mode == MODE_OFFBOARD:
            self.offboard_lost = False
        return ACCEPTED, "", changed

    def takeoff(self, rel_alt: float | None) -> tuple[int, str]:
        """NAV_TAKEOFF: AUTO.TAKEOFF to ``rel_alt`` m above home (None: MIS_TAKEOFF_ALT)."""
        alt = float(self.params["MIS_TAKEOFF_ALT"]) if rel_alt is None else float(rel_alt)
        if not math.isfinite(alt) or alt <= 0.1:
            alt = float(self.params["MIS_TAKEOFF_ALT"])
            self.say(SEV_WARNING, f"Using minimum takeoff altitude: {alt:.2f} m")
        if not self.on_ground and self.x[2] >= alt:
            return DENIED, "Takeoff denied: already above takeoff altitude"
        self._set_mode(MODE_TAKEOFF)
        self.hold_target = self.x[0:3].copy()
        self.takeoff_alt = alt
        return ACCEPTED, ""

    def land(self) -> tuple[int, str]:
        """NAV_LAND: AUTO.LAND here."""
        self._set_mode(MODE_LAND)
        return ACCEPTED, ""

    def rtl(self) -> tuple[int, str]:
        """NAV_RETURN_TO_LAUNCH: AUTO.RTL (climb, fly home, land)."""
        if not self.armed:
            return DENIED, "RTL denied: disarmed"
        self._set_mode(MODE_RTL)
        return ACCEPTED, ""

    def _mode_transitions(self) -> None:
        """Mode changes the vehicle makes by itself each step (PX4: take-off done -> Hold)."""
        if self.mode == MODE_TAKEOFF and self.armed and self.x[2] >= self.takeoff_alt - 0.1:
            self._set_mode(MODE_HOLD)
            self.hold_target = np.array([self.x[0], self.x[1], self.takeoff_alt])
            self.say(SEV_INFO, "Takeoff complete")
