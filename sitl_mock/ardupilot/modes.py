"""ArduCopter's modes and arming: which modes the mock flies and which need a position
estimate or allow arming, mode changes (refusals said as ArduCopter says them), arming
(pre-arm checks until the EKF has GPS, the force magic), disarming, NAV_LAND and
NAV_RETURN_TO_LAUNCH, and the landed state.

Modes are Copter mode numbers (:mod:`mavcommon.ardupilot`). NAV_TAKEOFF is GUIDED's
(:mod:`sitl_mock.ardupilot.guided`); what each mode flies is
:mod:`sitl_mock.ardupilot.mode_control`.
"""

from __future__ import annotations

from mavcommon import ardupilot as ap

from .. import vehicle as V

#: Modes the mock flies; the ones needing a position estimate; the ones arming is allowed in.
SUPPORTED_MODES = frozenset(
    {ap.STABILIZE, ap.ALT_HOLD, ap.GUIDED, ap.LOITER, ap.RTL, ap.LAND, ap.POSHOLD, ap.BRAKE}
)
REQUIRES_POSITION = frozenset(
    {ap.AUTO, ap.GUIDED, ap.LOITER, ap.RTL, ap.CIRCLE, ap.POSHOLD, ap.BRAKE, ap.SMART_RTL,
     ap.FOLLOW, ap.ZIGZAG, ap.AUTO_RTL}
)
ARMABLE_MODES = frozenset({ap.STABILIZE, ap.ALT_HOLD, ap.GUIDED, ap.LOITER, ap.POSHOLD})
HOLD_MODES = frozenset({ap.LOITER, ap.POSHOLD, ap.BRAKE})


class CopterModes:
    """Mode and arming rules of :class:`sitl_mock.ardupilot.CopterVehicle` (a mixin, ahead
    of the PX4 rules of :class:`sitl_mock.vehicle.Vehicle` it overrides)."""

    def landed_state(self) -> int:
        """MAV_LANDED_STATE as ArduCopter reports it (land detector, then mode)."""
        if self.land_complete:
            return V.ON_GROUND
        if self.mode == ap.LAND or (self.mode == ap.RTL and self.rtl_phase == "land"):
            return V.LANDING
        if self.taking_off:
            return V.TAKEOFF
        return V.IN_AIR

    def _set_mode(self, mode: int, reason: str = "") -> None:  # type: ignore[override]
        if mode == self.mode:
            return
        self.mode = mode
        self.counters.mode_changes += 1
        self.hold_target = self.x[0:3].copy()
        self.hold_yaw = float(self.x[3])
        self.taking_off = False
        if mode == ap.GUIDED:
            self.guided_sub = "hold"
            self.setpoint = None
        elif mode == ap.RTL:
            self.rtl_phase = "climb"

    def _prearm_failures(self) -> list[str]:
        return ["PreArm: GPS 1: Bad fix", "PreArm: AHRS: waiting for home"]

    def arm(self, force: bool = False) -> tuple[int, str]:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 1 (``force``: param2 = 2989)."""
        if self.armed:
            return V.ACCEPTED, ""
        if not force:
            if not self.ekf_ready:
                for text in self._prearm_failures():
                    self.say(V.SEV_CRITICAL, text)
                return V.FAILED, ""
            if self.mode not in ARMABLE_MODES:
                self.say(V.SEV_CRITICAL, "Arm: Mode not armable")
                return V.FAILED, ""
        self.armed = True
        self.arm_time = self.t
        self.has_flown = not self.on_ground
        self.land_complete = self.on_ground
        self.land_complete_since = self.t if self.land_complete else None
        self._disarm_timer = None
        self.touchdown_time = None
        self.counters.arms += 1
        return V.ACCEPTED, ""

    def disarm(self, force: bool = False, reason: str = "") -> tuple[int, str]:
        """param1 = 0: refused (FAILED) unless landed or forced (param2 = 21196)."""
        if not self.armed:
            return V.ACCEPTED, ""
        if not self.land_complete and not self.on_ground and not force:
            self.say(V.SEV_CRITICAL, "Disarm: not landed")
            return V.FAILED, ""
        self.armed = False
        self.arm_time = None
        self.taking_off = False
        self.counters.disarms += 1
        self.disarm_reasons.append({"t": round(self.t, 3), "why": reason or "command"})
        self.service_after_disarm()
        if self.on_ground:
            self.land_complete = True
            self.land_complete_since = self.t
        return V.ACCEPTED, ""

    def set_copter_mode(self, number: int) -> tuple[int, str, bool]:
        """Change to Copter mode ``number``: (MAV_RESULT, '', changed); refusals are ACKed
        FAILED and said as ArduCopter says them ("Mode change to X failed: ...")."""
        name = ap.copter_mode_name(number)
        if number not in ap.COPTER_MODES:
            self.say(V.SEV_WARNING, f"Mode change to {name} failed: no such mode")
            return V.FAILED, "", False
        if number == self.mode:
            return V.ACCEPTED, "", False
        if number not in SUPPORTED_MODES:
            self.say(V.SEV_WARNING, f"Mode change to {name} failed: not supported by the mock")
            return V.FAILED, "", False
        if number in REQUIRES_POSITION and not self.ekf_ready:
            self.say(V.SEV_WARNING, f"Mode change to {name} failed: requires position")
            return V.FAILED, "", False
        self._set_mode(number)
        return V.ACCEPTED, "", True

    def set_mode(self, main: int, sub: int = 0) -> tuple[int, str, bool]:
        """PX4-shaped entry point (main = Copter mode number, sub unused)."""
        return self.set_copter_mode(int(main))

    def land(self) -> tuple[int, str]:
        """NAV_LAND: LAND mode here."""
        result, _, _ = self.set_copter_mode(ap.LAND)
        return result, ""

    def rtl(self) -> tuple[int, str]:
        """NAV_RETURN_TO_LAUNCH: RTL mode."""
        result, _, _ = self.set_copter_mode(ap.RTL)
        return result, ""
