"""PX4's failsafes and timers: offboard loss (COM_OF_LOSS_T, COM_OBL_RC_ACT), GCS heartbeat
loss (COM_DL_LOSS_T, NAV_DLL_ACT), the failsafe Hold's timeout to Land (FS_HOLD_LAND_T), the
pre-flight auto-disarm (COM_DISARM_PRFLT) and the auto-disarm after landing (COM_DISARM_LAND).
All times are simulated seconds; the vehicle checks them once per physics step.
"""

from __future__ import annotations

from .codes import SEV_CRITICAL, SEV_INFO, SEV_WARNING
from .modes import MODE_HOLD, MODE_LAND, MODE_OFFBOARD, MODE_RTL


class Failsafes:
    """Failsafe checks, mixed into :class:`sitl_mock.vehicle.Vehicle` (reads ``t``,
    ``params``, ``mode``, ``armed``, the heartbeat and setpoint times; acts through
    ``_set_mode`` and ``disarm``; each failsafe is recorded in ``counters.failsafes``)."""

    def gcs_heartbeat(self) -> None:
        """A HEARTBEAT from a ground station arrived (simulated time :attr:`t`)."""
        self.last_gcs_heartbeat = self.t
        if self.gcs_lost:
            self.gcs_lost = False
            self.say(SEV_INFO, "Data link regained")

    def _failsafe(self, action: str, why: str) -> None:
        """Apply a failsafe action: 'hold', 'land', 'rtl', 'disarm'."""
        self.counters.failsafes.append({"t": round(self.t, 3), "why": why, "action": action})
        self.say(SEV_CRITICAL, f"Failsafe: {why}, {action}")
        if action == "disarm":
            self.disarm(force=True, reason=why)
        elif action == "rtl":
            self._set_mode(MODE_RTL, "failsafe")
        elif action == "land":
            self._set_mode(MODE_LAND, "failsafe")
        else:
            self._set_mode(MODE_HOLD, "failsafe")
            self.failsafe_hold_since = self.t

    def _check_failsafes(self) -> None:
        p = self.params
        # offboard setpoint loss
        if self.mode == MODE_OFFBOARD and not self.offboard_lost and not self.setpoint_fresh():
            self.offboard_lost = True
            act = int(p["COM_OBL_RC_ACT"])
            action = {3: "rtl", 4: "land", 6: "disarm", 7: "disarm"}.get(act, "hold")
            if not self.armed:
                self.counters.failsafes.append(
                    {"t": round(self.t, 3), "why": "offboard lost", "action": "hold"}
                )
                self._set_mode(MODE_HOLD, "offboard lost")
            else:
                self._failsafe(action, "offboard lost")
        # GCS heartbeat loss (only once a GCS was seen; only acted on with NAV_DLL_ACT != 0)
        if (
            self.last_gcs_heartbeat is not None
            and not self.gcs_lost
            and self.t - self.last_gcs_heartbeat > float(p["COM_DL_LOSS_T"])
        ):
            self.gcs_lost = True
            act = int(p["NAV_DLL_ACT"])
            if act == 0 or not self.armed:
                why = "NAV_DLL_ACT=0" if act == 0 else "disarmed"
                self.say(SEV_WARNING, f"Data link lost ({why}: no action)")
            else:
                action = {1: "hold", 2: "rtl", 3: "land", 5: "disarm", 6: "disarm"}.get(
                    act, "hold"
                )
                self._failsafe(action, "GCS link lost")
        # failsafe Hold -> Land after FS_HOLD_LAND_T
        if self.failsafe_hold_since is not None and self.mode == MODE_HOLD:
            t_land = float(p["FS_HOLD_LAND_T"])
            if t_land >= 0 and self.t - self.failsafe_hold_since >= t_land and self.armed:
                self.failsafe_hold_since = None
                if not self.on_ground:
                    self._failsafe("land", "hold timeout")
        # pre-flight auto-disarm
        if self.armed and not self.has_flown and self.arm_time is not None:
            t_pre = float(p["COM_DISARM_PRFLT"])
            if t_pre > 0 and self.t - self.arm_time > t_pre and self.on_ground:
                self.disarm(force=True, reason="no takeoff")
        # auto-disarm after landing
        if self.armed and self.has_flown:
            if self.on_ground and not self._climbing_commanded():
                if self.touchdown_time is None:
                    self.touchdown_time = self.t
                    self.say(SEV_INFO, "Landing detected")
                t_land = float(p["COM_DISARM_LAND"])
                if t_land > 0 and self.t - self.touchdown_time >= t_land:
                    self.disarm(force=True, reason="landed")
            else:
                self.touchdown_time = None
