"""What each Copter mode flies: ArduCopter's position controller (PSC_POS*_P, WPNAV_* limits,
ATC_SLEW_YAW) in LOITER, POSHOLD and BRAKE (hold), STABILIZE and ALT_HOLD with centred sticks
(hold height, no horizontal velocity), LAND (LAND_SPEED below LAND_ALT_LOW) and RTL (climb to
RTL_ALT, return, land). GUIDED's command is in :mod:`sitl_mock.ardupilot.guided`.

Frames: targets world ENU (m), yaw ENU (rad); the command is body FLU via ``controller.frames``.
"""

from __future__ import annotations

import math

import numpy as np

from controller import frames
from controller.model import NU
from mavcommon import ardupilot as ap

from .. import vehicle as V
from .modes import HOLD_MODES

#: BRAKE's position gain relative to PSC_POSXY_P (BRAKE stops harder than LOITER).
BRAKE_GAIN = 2.0


class CopterModeControl:
    """The mode's command of :class:`sitl_mock.ardupilot.CopterVehicle` (a mixin overriding
    the PX4 controller of :mod:`sitl_mock.vehicle.mode_control`)."""

    def _position_p(self, target_enu: np.ndarray, gain: float = 1.0) -> np.ndarray:
        """World ENU velocity (m/s) towards ``target_enu`` (PSC_POS*_P, WPNAV_* limits)."""
        p = self.params
        err = np.asarray(target_enu, float) - self.x[0:3]
        kxy = float(p["PSC_POSXY_P"]) * gain
        v = np.array([kxy * err[0], kxy * err[1], float(p["PSC_POSZ_P"]) * err[2]])
        vxy_max = self._cms("WPNAV_SPEED")
        n = math.hypot(v[0], v[1])
        if n > vxy_max:
            v[0:2] *= vxy_max / n
        v[2] = float(np.clip(v[2], -self._cms("WPNAV_SPEED_DN"), self._cms("WPNAV_SPEED_UP")))
        return v

    def _yaw_p(self, target_psi_enu: float) -> float:
        lim = math.radians(float(self.params["ATC_SLEW_YAW"]) / 100.0)
        err = frames.wrap_angle(target_psi_enu - float(self.x[3]))
        return float(np.clip(V.YAW_P * err, -lim, lim))

    def _takeoff_ramp(self, u: np.ndarray) -> np.ndarray:
        return u  # the climb is shaped by WPNAV_SPEED_UP and the position gain

    def _hold(self, gain: float = 1.0) -> np.ndarray:
        return self._world_cmd(self._position_p(self.hold_target, gain),
                               self._yaw_p(self.hold_yaw))

    def _land_speed(self) -> float:
        if self.height * 100.0 > float(self.params["LAND_ALT_LOW"]):
            high = float(self.params["LAND_SPEED_HIGH"])
            return high / 100.0 if high > 0 else self._cms("WPNAV_SPEED_DN")
        return self._cms("LAND_SPEED")

    def _descend(self, xy_enu: np.ndarray) -> np.ndarray:
        tgt = np.array([xy_enu[0], xy_enu[1], self.x[2]])
        v = self._position_p(tgt)
        v[2] = -self._land_speed()
        return self._world_cmd(v, self._yaw_p(self.hold_yaw))

    def _mode_command(self) -> np.ndarray:
        if not self.armed:
            if self.on_ground:
                return np.zeros(NU)
            return np.array([0.0, 0.0, -V.FALL_SPEED, 0.0])
        if self.land_complete and not self.taking_off:
            return np.zeros(NU)  # motors at ground idle: nothing moves on the ground
        mode = self.mode
        if mode == ap.GUIDED:
            return self._guided_command()
        if mode in HOLD_MODES:
            return self._hold(BRAKE_GAIN if mode == ap.BRAKE else 1.0)
        if mode in (ap.STABILIZE, ap.ALT_HOLD):  # centred sticks: hold height, no velocity
            v = np.array([0.0, 0.0, float(self.params["PSC_POSZ_P"])
                          * (self.hold_target[2] - self.x[2])])
            return self._world_cmd(v, 0.0)
        if mode == ap.LAND:
            return self._descend(self.hold_target)
        if mode == ap.RTL:
            return self._rtl()
        return np.zeros(NU)

    def _rtl(self) -> np.ndarray:
        home = self.home_enu
        if self.rtl_phase == "climb":
            self.rtl_alt = max(self._cms("RTL_ALT"), float(self.x[2]))
            self.rtl_phase = "return"
        if self.rtl_phase == "return":
            if self.x[2] < self.rtl_alt - 0.5:
                v = self._position_p(np.array([self.hold_target[0], self.hold_target[1],
                                               self.rtl_alt]))
            else:
                v = self._position_p(np.array([home[0], home[1], self.rtl_alt]))
                speed = self._cms("RTL_SPEED") or self._cms("WPNAV_SPEED")
                n = math.hypot(v[0], v[1])
                if n > speed:
                    v[0:2] *= speed / n
                if math.hypot(home[0] - self.x[0], home[1] - self.x[1]) < 0.5:
                    self.rtl_phase = "land"
            return self._world_cmd(v, self._yaw_p(self.hold_yaw))
        return self._descend(home)
