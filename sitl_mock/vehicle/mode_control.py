"""What each flight mode flies: the plant input (body FLU velocity + yaw rate) PX4's position
controller would give in Hold, Position, Take-off, Land, RTL and Offboard, with PX4's
parameter limits (MPC_*, RTL_RETURN_ALT) and the take-off ramp (MPC_TKO_RAMP_T).

Frames: targets are world ENU (m), yaw ENU (rad, CCW); the command is body FLU, rotated only
via ``controller.frames``.
"""

from __future__ import annotations

import math

import numpy as np

from controller import frames
from controller.model import NU

from .codes import SEV_INFO
from .modes import MODE_HOLD, MODE_LAND, MODE_OFFBOARD, MODE_POSCTL, MODE_RTL, MODE_TAKEOFF

#: Yaw-hold gain (1/s) in auto modes and for absolute-yaw offboard setpoints.
YAW_P = 2.0
#: A disarmed vehicle in the air (forced disarm) is driven down at this speed (m/s).
FALL_SPEED = 5.0


class ModeControl:
    """The mode's command, mixed into :class:`sitl_mock.vehicle.Vehicle` (reads ``x``,
    ``params``, ``mode``, ``armed``, the hold/take-off/RTL targets and ``home_enu``; the RTL
    phases advance here). A dialect overrides ``_position_p``, ``_yaw_p``, ``_mode_command``
    and ``_takeoff_ramp`` with its own controller."""

    def _position_p(self, target_enu: np.ndarray) -> np.ndarray:
        """World ENU velocity (m/s) from a P-controller to ``target_enu`` with PX4-ish limits."""
        p = self.params
        err = np.asarray(target_enu, float) - self.x[0:3]
        v = np.array([p["MPC_XY_P"] * err[0], p["MPC_XY_P"] * err[1], p["MPC_Z_P"] * err[2]])
        vxy_max = float(p["MPC_XY_VEL_MAX"])
        n = math.hypot(v[0], v[1])
        if n > vxy_max:
            v[0:2] *= vxy_max / n
        v[2] = float(np.clip(v[2], -p["MPC_Z_VEL_MAX_DN"], p["MPC_Z_VEL_MAX_UP"]))
        return v

    def _yaw_p(self, target_psi_enu: float) -> float:
        """Yaw-rate command (rad/s, CCW) towards ``target_psi_enu``, at most
        MPC_YAWRAUTO_MAX and the plant's own yaw-rate limit (u_max)."""
        p = self.params  # u_max[3] is MOCK_UMAX_YAW: read alone, not the whole (4,) array
        lim = min(math.radians(float(p["MPC_YAWRAUTO_MAX"])), float(p["MOCK_UMAX_YAW"]))
        err = frames.wrap_angle(target_psi_enu - float(self.x[3]))
        return float(np.clip(YAW_P * err, -lim, lim))

    def _world_cmd(self, v_enu: np.ndarray, yaw_rate_enu: float) -> np.ndarray:
        """World ENU velocity + CCW yaw rate -> body FLU command (rotation: controller.frames)."""
        v_b = frames.world_to_body_enu(v_enu, float(self.x[3]))
        return np.array([v_b[0], v_b[1], v_b[2], yaw_rate_enu])

    def _mode_command(self) -> np.ndarray:
        """The plant input (FLU) the current mode produces."""
        p = self.params
        if not self.armed:
            if self.on_ground:
                return np.zeros(NU)
            return np.array([0.0, 0.0, -FALL_SPEED, 0.0])
        mode = self.mode
        if mode == MODE_OFFBOARD:
            if self.setpoint is None:
                return np.zeros(NU)
            u = self._setpoint_command(self.setpoint)
            if self.setpoint.kind == "vel":
                um = self.u_max
                u = np.clip(u, -um, um)
            return u
        if mode == MODE_TAKEOFF:
            tgt = np.array([self.hold_target[0], self.hold_target[1], self.takeoff_alt])
            v = self._position_p(tgt)
            v[2] = float(np.clip(p["MPC_Z_P"] * (self.takeoff_alt - self.x[2]),
                                 -p["MPC_TKO_SPEED"], p["MPC_TKO_SPEED"]))
            return self._world_cmd(v, self._yaw_p(self.hold_yaw))
        if mode in (MODE_HOLD, MODE_POSCTL):
            v = self._position_p(self.hold_target)
            return self._world_cmd(v, self._yaw_p(self.hold_yaw))
        if mode == MODE_LAND:
            tgt = np.array([self.hold_target[0], self.hold_target[1], self.x[2]])
            v = self._position_p(tgt)
            v[2] = -float(p["MPC_LAND_SPEED"])
            return self._world_cmd(v, self._yaw_p(self.hold_yaw))
        if mode == MODE_RTL:
            return self._rtl_command()
        return np.zeros(NU)

    def _rtl_command(self) -> np.ndarray:
        p = self.params
        ret_alt = max(float(p["RTL_RETURN_ALT"]), 0.0)
        home = self.home_enu
        dxy = math.hypot(home[0] - self.x[0], home[1] - self.x[1])
        if self.rtl_phase == "climb":
            self.rtl_alt = max(ret_alt, float(self.x[2]))
            self.rtl_phase = "return"
            self.hold_target = np.array([self.x[0], self.x[1], self.rtl_alt])
            self.say(SEV_INFO, f"RTL: climbing to {self.rtl_alt:.1f} m, then home")
        if self.rtl_phase == "return":
            if self.x[2] < self.rtl_alt - 0.5:
                v = self._position_p(self.hold_target)  # climb over the current position
            else:
                v = self._position_p(np.array([home[0], home[1], self.rtl_alt]))
                cruise = float(p["MPC_XY_CRUISE"])
                n = math.hypot(v[0], v[1])
                if n > cruise:
                    v[0:2] *= cruise / n
                if dxy < 0.5:
                    self.rtl_phase = "land"
                    self.say(SEV_INFO, "RTL: landing")
            return self._world_cmd(v, self._yaw_p(self.hold_yaw))
        v = self._position_p(np.array([home[0], home[1], self.x[2]]))
        v[2] = -float(p["MPC_LAND_SPEED"])
        return self._world_cmd(v, self._yaw_p(self.hold_yaw))

    def _takeoff_ramp(self, u: np.ndarray) -> np.ndarray:
        """PX4's MPC_TKO_RAMP_T: lifting off, the climb command ramps up over that time (s)."""
        ramp_t = float(self.params["MPC_TKO_RAMP_T"])
        if not self.armed or u[2] <= 0.0 or ramp_t <= 0.0:
            if self.on_ground:
                self.ramp_start = None
            return u
        if self.ramp_start is None:
            if not self.on_ground:
                return u
            self.ramp_start = self.t
        frac = (self.t - self.ramp_start) / ramp_t
        if frac >= 1.0:
            return u
        u = np.array(u, float)
        u[2] *= max(frac, 0.0)
        return u
