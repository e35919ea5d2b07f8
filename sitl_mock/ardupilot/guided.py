"""GUIDED as ArduCopter runs it: NAV_TAKEOFF (armed, landed, in GUIDED), the
SET_POSITION_TARGET_LOCAL_NED setpoints it takes (frames 1, 7, 8, 9; invalid input stops and
holds), GUID_TIMEOUT (an old velocity setpoint becomes zero velocity) and GUIDED's command.

Setpoints are stored in LOCAL_NED: body frames rotated by the heading at arrival (via
``controller.frames``), offset frames with the current position added.
"""

from __future__ import annotations

import math

import numpy as np

from controller import frames
from mavcommon import ardupilot as ap

from .. import vehicle as V

#: GCS velocity/acceleration sanity bound (m/s), as GCS_MAVLINK::sane_vel_or_acc_vector.
SANE_VELOCITY = 100.0


class CopterGuided:
    """GUIDED of :class:`sitl_mock.ardupilot.CopterVehicle` (a mixin overriding PX4's
    offboard handling of :mod:`sitl_mock.vehicle.offboard`; the u_max monitor is kept)."""

    def takeoff(self, rel_alt: float | None) -> tuple[int, str]:
        """NAV_TAKEOFF to ``rel_alt`` m above home: only armed, landed and in GUIDED, to a
        height above the current one; else FAILED (ArduCopter's do_user_takeoff)."""
        if not self.armed or self.mode != ap.GUIDED or not self.land_complete:
            return V.FAILED, ""
        if rel_alt is None or not math.isfinite(rel_alt) or rel_alt <= self.height:
            return V.FAILED, ""
        self.takeoff_alt = float(rel_alt)
        self.taking_off = True
        self.land_complete = False
        self.land_complete_since = None
        self.guided_sub = "takeoff"
        self.setpoint = None
        self.hold_target = self.x[0:3].copy()
        self.hold_yaw = float(self.x[3])
        self.takeoffs += 1
        return V.ACCEPTED, ""

    def setpoint_fresh(self) -> bool:
        """A velocity setpoint younger than GUID_TIMEOUT (s)."""
        if self.last_setpoint_t is None:
            return False
        return self.t - self.last_setpoint_t <= self._guid_timeout()

    def _guid_timeout(self) -> float:
        lo, hi = ap.GUID_TIMEOUT_RANGE
        return float(np.clip(float(self.params["GUID_TIMEOUT"]), lo, hi))

    def _guided_stop(self, key: str) -> tuple[None, str]:
        """Invalid input in GUIDED: stop and hold the current position (mode_guided.init)."""
        self.guided_stops[key] = self.guided_stops.get(key, 0) + 1
        rej = self.counters.setpoints_rejected
        rej[key] = rej.get(key, 0) + 1
        self.guided_sub = "hold"
        self.setpoint = None
        self.hold_target = self.x[0:3].copy()
        self.hold_yaw = float(self.x[3])
        return None, f"GUIDED: invalid setpoint ({key}): stop and hold"

    def offer_setpoint(
        self,
        frame: int,
        type_mask: int,
        pos: tuple[float, float, float],
        vel: tuple[float, float, float],
        yaw: float,
        yaw_rate: float,
    ) -> tuple[V.Setpoint | None, str]:
        """SET_POSITION_TARGET_LOCAL_NED as ArduCopter's GUIDED takes it (module docstring).

        Accepted setpoints are stored in LOCAL_NED (frame 1): body frames are rotated by the
        heading at arrival, offset frames get the current position added.
        """
        if self.mode != ap.GUIDED:
            self.ignored_not_guided += 1
            return None, "not in GUIDED: ignored"
        if frame not in ap.GUIDED_FRAMES:
            return self._guided_stop("frame")
        mask = int(type_mask)
        pos_ignore = bool(mask & 0x007)
        vel_ignore = bool(mask & 0x038)
        acc_ignore = bool(mask & 0x1C0)
        yaw_ignore = bool(mask & 0x400)
        rate_ignore = bool(mask & 0x800)
        if mask & 0x200 and not acc_ignore:
            return self._guided_stop("type_mask")
        if pos_ignore and vel_ignore:  # acceleration-only or nothing: not served
            return self._guided_stop("type_mask")
        body = frame in (ap.FRAME_BODY_NED, ap.FRAME_BODY_OFFSET_NED)
        yaw_enu = float(self.x[3])
        pos_ned = None
        vel_ned = None
        if not pos_ignore:
            p = np.array(pos, float)
            if not np.all(np.isfinite(p)):
                return self._guided_stop("non_finite")
            if body:
                p = self._body_to_ned(p)
            if frame != ap.FRAME_LOCAL_NED:
                p = p + frames.enu_to_ned(self.x[0:3])
            pos_ned = p
        if not vel_ignore:
            v = np.array(vel, float)
            if not np.all(np.isfinite(v)) or np.any(np.abs(v) > SANE_VELOCITY):
                return self._guided_stop("non_finite")
            vel_ned = self._body_to_ned(v) if body else v
        yaw_ned = None
        if not yaw_ignore:
            if not math.isfinite(yaw):
                return self._guided_stop("non_finite")
            yaw_ned = float(yaw) + (frames.yaw_enu_to_ned(yaw_enu) if body else 0.0)
        rate = None
        if not rate_ignore and yaw_ignore:
            if not math.isfinite(yaw_rate):
                return self._guided_stop("non_finite")
            rate = float(yaw_rate)
        sp = V.Setpoint(
            t=self.t, frame=ap.FRAME_LOCAL_NED, kind="pos" if pos_ned is not None else "vel",
            pos_ned=pos_ned, vel=vel_ned, yaw=yaw_ned, yaw_rate=rate,
        )
        accepted, _ = self._accept_setpoint(sp)
        self.last_setpoint_t = self.t
        self.guided_sub = "pos" if sp.kind == "pos" else "vel"
        self._timed_out = False
        if self.taking_off:
            self.taking_off = False  # a setpoint during take-off takes over (as ArduCopter)
        return accepted, ""

    def _body_to_ned(self, v_frd: np.ndarray) -> np.ndarray:
        """Body FRD vector (3,) -> world NED, rotated by the current heading only."""
        u = frames.body_ned_setpoint_to_command(float(v_frd[0]), float(v_frd[1]),
                                                float(v_frd[2]), 0.0)
        return frames.enu_to_ned(frames.body_to_world_enu(u[0:3], float(self.x[3])))

    def _guided_command(self) -> np.ndarray:
        if self.guided_sub == "takeoff":
            tgt = np.array([self.hold_target[0], self.hold_target[1], self.takeoff_alt])
            return self._world_cmd(self._position_p(tgt), self._yaw_p(self.hold_yaw))
        sp = self.setpoint
        if self.guided_sub in ("vel", "pos") and sp is not None:
            if sp.kind == "vel" and self.t - sp.t > self._guid_timeout():
                if not self._timed_out:  # GUID_TIMEOUT: zero velocity, keep the heading
                    self._timed_out = True
                    self.guided_timeouts.append(round(self.t, 3))
                    self.hold_yaw = float(self.x[3])
                return self._world_cmd(np.zeros(3), self._yaw_p(self.hold_yaw))
            u = self._setpoint_command(sp)
            if sp.kind == "vel":
                u = np.clip(u, -self.u_max, self.u_max)
            return u
        return self._hold()

    def _mode_transitions(self) -> None:
        if self.guided_sub == "takeoff" and self.mode == ap.GUIDED and self.armed \
                and self.x[2] >= self.takeoff_alt - 0.1:
            self.guided_sub = "hold"
            self.taking_off = False
            self.hold_target = np.array([self.x[0], self.x[1], self.takeoff_alt])
