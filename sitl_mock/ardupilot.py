"""The ArduCopter dialect of the mock (``sitl-mock --autopilot ardupilot``): identity, modes,
arming, GUIDED rules, failsafes, parameters and stream groups of an ArduCopter on the wire.

What it reproduces (behaviour observed on ArduCopter SITL and read in ArduCopter's source:
mode.h, mode_guided.cpp, GCS_MAVLink_Copter.cpp, motors.cpp, Parameters.cpp):

- HEARTBEAT type 2, autopilot 3; ``custom_mode`` = the Copter mode number
  (:mod:`mavcommon.ardupilot`); ``base_mode`` 0x51, +0x08 in GUIDED, +0x80 armed. Boots in
  STABILIZE. DO_SET_MODE param1 = 1, param2 = mode number (or SET_MODE); a refused change
  is ACKed FAILED with "Mode change to X failed: ..." (GUIDED, LOITER, BRAKE, POSHOLD and RTL
  need a position estimate). Modes flown: STABILIZE, ALT_HOLD, GUIDED, LOITER, RTL, LAND,
  POSHOLD, BRAKE (STABILIZE/ALT_HOLD with centred sticks: hold height, zero horizontal
  velocity); the others are refused ("not supported by the mock").
- The EKF "has GPS" ``prearm_s`` simulated seconds after start: before that no
  LOCAL_POSITION_NED / HOME_POSITION is sent and arming is refused (result 4 FAILED,
  "PreArm: ..." STATUSTEXTs). Arming needs an armable mode (not LAND, RTL, BRAKE).
  ARM_DISARM param2 = 2989 forces arming, 21196 forces disarming.
- MAV_CMD_NAV_TAKEOFF (param7 = m above home) when armed, landed and in GUIDED climbs there
  at WPNAV_SPEED_UP; on the ground GUIDED velocity setpoints do nothing.
- SET_POSITION_TARGET_LOCAL_NED only in GUIDED (ignored otherwise, counted); frames 1, 7, 8,
  9 (body frames rotated by heading only, at arrival); a bad frame, a non-finite value, a
  velocity above 100 m/s, a force setpoint with accelerations or a mask without position or
  velocity: GUIDED stops and holds its position. Velocity setpoints are kept GUID_TIMEOUT s,
  then the velocity target becomes zero (no mode change, no STATUSTEXT). Acceleration fields
  are not modelled (velocity/position are tracked without the feed-forward).
- Land detector: landed 1 s after touchdown; LAND (descent LAND_SPEED below LAND_ALT_LOW)
  disarms MOT_SPOOL_TIME after that; in any other mode DISARM_DELAY s landed (also after
  arming without take-off) disarms. GCS failsafe per FS_GCS_ENABLE / FS_GCS_TIMEOUT.
- Parameters with ArduPilot names and units (cm, cm/s), sent C-cast (not bytewise); the
  SRn_* stream groups of link n, REQUEST_DATA_STREAM sets them, SET_MESSAGE_INTERVAL
  overrides single messages.

Frames as in :mod:`sitl_mock.vehicle` (plant ENU/FLU, wire NED/FRD via ``controller.frames``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from controller import frames
from controller.model import NU, QuadModel
from mavcommon import ardupilot as ap

from . import vehicle as V
from .mission_rules import ARDUPILOT_RULES
from .params import PARAM_DEFS, ParamDef, ParamStore
from .telemetry import (
    ATTITUDE,
    BATTERY_STATUS,
    GLOBAL_POSITION_INT,
    GPS_GLOBAL_ORIGIN,
    GPS_RAW_INT,
    HEARTBEAT,
    HOME_POSITION,
    LOCAL_POSITION_NED,
    SYS_STATUS,
    SYSTEM_TIME,
    VFR_HUD,
)

if TYPE_CHECKING:
    from .links import Link

#: ArduCopter 4.6.0 official, packed as ArduPilot does (major<<24 | minor<<16 | patch<<8 | type).
FLIGHT_SW_VERSION = (4 << 24) | (6 << 16) | (0 << 8) | 255
#: AUTOPILOT_VERSION.capabilities: as ArduCopter (parameters C-cast, not bytewise).
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMPASS_CALIBRATION
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
#: ARM_DISARM param2 that forces arming (ArduPilot's magic_force_arm_value).
FORCE_ARM_MAGIC = 2989
#: MAV_PARAM_TYPE ArduPilot reports for the mock's integer parameters.
PARAM_TYPE_INT16 = 4
PARAM_TYPE_INT8, PARAM_TYPE_INT32 = 2, 6
#: the MAV_PARAM_TYPE ArduCopter sends each integer parameter with (AP_Int8/16/32; as
#: ArduCopter SITL 90700977 sent them, tests/fixtures/sitl/arducopter_sitl.params); others INT16
AP_INT_TYPES = {"FRAME_CLASS": PARAM_TYPE_INT8, "DISARM_DELAY": PARAM_TYPE_INT8,
                "FS_GCS_ENABLE": PARAM_TYPE_INT8, "FENCE_ENABLE": PARAM_TYPE_INT8,
                "FENCE_TYPE": PARAM_TYPE_INT8, "FENCE_ACTION": PARAM_TYPE_INT8,
                "RTL_ALT": PARAM_TYPE_INT32}
PARAM_TYPE_REAL32 = 9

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

#: ArduCopter's land detector: landed conditions must hold this long (s).
LAND_DETECTOR_TRIGGER_S = 1.0
#: GCS velocity/acceleration sanity bound (m/s), as GCS_MAVLINK::sane_vel_or_acc_vector.
SANE_VELOCITY = 100.0
#: BRAKE's position gain relative to PSC_POSXY_P (BRAKE stops harder than LOITER).
BRAKE_GAIN = 2.0

#: Stream groups (SRn_<group>) -> message ids the mock has in them.
STREAM_GROUPS: dict[str, tuple[int, ...]] = {
    "EXT_STAT": (SYS_STATUS, GPS_RAW_INT),
    "POSITION": (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),
    "EXTRA1": (ATTITUDE,),
    "EXTRA2": (VFR_HUD,),
    "EXTRA3": (SYSTEM_TIME, BATTERY_STATUS),
}
#: MAV_DATA_STREAM id (REQUEST_DATA_STREAM) -> group.
DATA_STREAMS: dict[int, str] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: "EXT_STAT",
    mavlink.MAV_DATA_STREAM_POSITION: "POSITION",
    mavlink.MAV_DATA_STREAM_EXTRA1: "EXTRA1",
    mavlink.MAV_DATA_STREAM_EXTRA2: "EXTRA2",
    mavlink.MAV_DATA_STREAM_EXTRA3: "EXTRA3",
}
#: Default SRn_* rates (Hz): slow, as on a fresh ArduCopter; a GCS asks for what it needs.
SR_DEFAULTS = {"EXT_STAT": 2, "POSITION": 2, "EXTRA1": 4, "EXTRA2": 4, "EXTRA3": 2}
#: Links with their own SRn_* set (link i uses SR<min(i, N-1)>).
SR_LINKS = 3


def _sr_defs() -> tuple[ParamDef, ...]:
    return tuple(
        ParamDef(f"SR{n}_{group}", float(SR_DEFAULTS[group]), "i", 0, 50,
                 f"link {n}: {group} stream group rate (Hz)")
        for n in range(SR_LINKS) for group in STREAM_GROUPS
    )


#: The ArduCopter parameter table: the mock's plant params, then ArduPilot names and units.
PARAM_DEFS_ARDUPILOT: tuple[ParamDef, ...] = tuple(
    d for d in PARAM_DEFS if d.name.startswith("MOCK_") and d.name != "MOCK_ACK_QUIRK"
) + (
    ParamDef("SYSID_THISMAV", 1, "i", 1, 255, "MAVLink system id (read at start-up)"),
    ParamDef("SYSID_MYGCS", 255, "i", 1, 255, "ground station system id (informational)"),
    ParamDef("FRAME_CLASS", 1, "i", 0, 20, "frame class (1 = quad; informational)"),
    ParamDef("GUID_TIMEOUT", ap.GUID_TIMEOUT_DEFAULT, "f", ap.GUID_TIMEOUT_RANGE[0],
             ap.GUID_TIMEOUT_RANGE[1],
             "GUIDED: keep the last velocity this long without setpoints, then zero (s)"),
    ParamDef("DISARM_DELAY", 10, "i", 0, 127,
             "auto-disarm after this long landed, also after arming without take-off (s); 0 off"),
    ParamDef("MOT_SPOOL_TIME", 0.5, "f", 0.05, 2.0, "motor spool up/down time (s)"),
    ParamDef("WPNAV_SPEED", 1000.0, "f", 10.0, 2000.0, "horizontal speed in RTL/auto (cm/s)"),
    ParamDef("WPNAV_SPEED_UP", 250.0, "f", 10.0, 1000.0,
             "climb speed in take-off/RTL/auto (cm/s)"),
    ParamDef("WPNAV_SPEED_DN", 150.0, "f", 10.0, 500.0, "descent speed in RTL/auto (cm/s)"),
    ParamDef("LAND_SPEED", 50.0, "i", 30.0, 200.0, "final landing descent speed (cm/s)"),
    ParamDef("LAND_SPEED_HIGH", 0.0, "i", 0.0, 500.0,
             "landing descent above LAND_ALT_LOW (cm/s); 0: WPNAV_SPEED_DN"),
    ParamDef("LAND_ALT_LOW", 1000.0, "i", 100.0, 10000.0,
             "below this height landing slows to LAND_SPEED (cm)"),
    ParamDef("RTL_ALT", 1500.0, "i", 200.0, 300000.0, "RTL climbs at least to this (cm)"),
    ParamDef("RTL_SPEED", 0.0, "i", 0.0, 2000.0, "RTL horizontal speed (cm/s); 0: WPNAV_SPEED"),
    ParamDef("PSC_POSXY_P", 1.0, "f", 0.0, 5.0, "horizontal position gain (1/s)"),
    ParamDef("PSC_POSZ_P", 1.0, "f", 0.0, 5.0, "vertical position gain (1/s)"),
    ParamDef("ANGLE_MAX", 3000, "i", 1000, 8000, "lean angle limit (cdeg)"),
    ParamDef("ATC_SLEW_YAW", 6000.0, "f", 500.0, 18000.0,
             "yaw rate limit in auto modes (cdeg/s)"),
    ParamDef("FS_GCS_ENABLE", 0, "i", 0, 7,
             "GCS heartbeat loss: 0 off, 1/2/3/4/6 RTL, 5 Land, 7 Brake"),
    ParamDef("FS_GCS_TIMEOUT", 5.0, "f", 2.0, 120.0, "GCS heartbeat loss timeout (s)"),
    # served with AC_Fence's defaults for the preflight's checks; the mock enforces no fence
    ParamDef("FENCE_ENABLE", 0, "i", 0, 1, "fence on (1) or off (0)"),
    ParamDef("FENCE_TYPE", 7, "i", 0, 15, "fences (bits): 0 max altitude, 1 circle, 2 polygon, "
             "3 min altitude"),
    ParamDef("FENCE_ACTION", 1, "i", 0, 5, "on a breach: 0 report, 1 RTL or Land, 2 Land, ..."),
    ParamDef("FENCE_ALT_MAX", 100.0, "f", 10.0, 1000.0, "max altitude fence (m)"),
    ParamDef("FENCE_RADIUS", 300.0, "f", 30.0, 10000.0, "circle fence radius around home (m)"),
    ParamDef("FENCE_MARGIN", 2.0, "f", 1.0, 10.0, "distance kept from the fence (m)"),
) + _sr_defs()


class CopterVehicle(V.Vehicle):
    """The plant of :class:`sitl_mock.vehicle.Vehicle` with ArduCopter's modes and rules.

    ``mode`` is the Copter mode number (int). ``prearm_s``: simulated s after start at which
    the EKF has GPS (position estimate, arming possible).
    """

    def __init__(self, nominal: QuadModel, params: ParamStore, plant: V.PlantOptions | None,
                 physics_hz: float = 250.0, prearm_s: float = 3.0) -> None:
        super().__init__(nominal, params, plant, physics_hz)
        self.prearm_s = float(prearm_s)
        self.mode: int = ap.STABILIZE  # type: ignore[assignment]
        self.ekf_ready = False
        self.land_complete = True
        self.land_complete_since: float | None = 0.0
        self._landed_candidate: float | None = None
        self._disarm_timer: float | None = None
        self.taking_off = False
        self.guided_sub = "hold"  # 'takeoff' | 'vel' | 'pos' | 'hold'
        self._timed_out = False
        self.guided_timeouts: list[float] = []
        self.guided_stops: dict[str, int] = {}
        self.ignored_not_guided = 0
        self.takeoffs = 0
        self.ekf_ready_t: float | None = None
        self._next_prearm_report = 30.0
        self.disarm_reasons: list[dict[str, Any]] = []  # {"t": s, "why": ...} per disarm

    # ------------------------------------------------------------------ helpers
    def _default_takeoff_alt(self) -> float:
        return 0.0  # ArduCopter's NAV_TAKEOFF always carries the altitude

    def _cms(self, name: str) -> float:
        """A cm or cm/s parameter in m or m/s."""
        return float(self.params[name]) / 100.0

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

    # ------------------------------------------------------------------ commands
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

    def land(self) -> tuple[int, str]:
        """NAV_LAND: LAND mode here."""
        result, _, _ = self.set_copter_mode(ap.LAND)
        return result, ""

    def rtl(self) -> tuple[int, str]:
        """NAV_RETURN_TO_LAUNCH: RTL mode."""
        result, _, _ = self.set_copter_mode(ap.RTL)
        return result, ""

    def gcs_heartbeat(self) -> None:
        self.last_gcs_heartbeat = self.t
        self.gcs_lost = False

    # ------------------------------------------------------------------ setpoints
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

    # ------------------------------------------------------------------ control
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

    # ------------------------------------------------------------------ timers
    def _mode_transitions(self) -> None:
        if self.guided_sub == "takeoff" and self.mode == ap.GUIDED and self.armed \
                and self.x[2] >= self.takeoff_alt - 0.1:
            self.guided_sub = "hold"
            self.taking_off = False
            self.hold_target = np.array([self.x[0], self.x[1], self.takeoff_alt])

    def _check_failsafes(self) -> None:
        p = self.params
        if not self.ekf_ready and self.t >= self.prearm_s:
            self.ekf_ready = True
            self.ekf_ready_t = round(self.t, 3)
            self.say(V.SEV_INFO, "EKF3 IMU0 origin set")
            self.say(V.SEV_INFO, "EKF3 IMU0 is using GPS")
        if not self.ekf_ready and not self.armed and self.t >= self._next_prearm_report:
            self._next_prearm_report += 30.0  # ArduPilot repeats prearm failures every 30 s
            for text in self._prearm_failures():
                self.say(V.SEV_CRITICAL, text)
        if not self.armed:
            self.land_complete = self.on_ground  # disarmed: landed exactly when on the ground
            return
        # land detector
        if not self.land_complete and not self.taking_off:
            if self.on_ground and not self._climbing_commanded():
                if self._landed_candidate is None:
                    self._landed_candidate = self.t
                elif self.t - self._landed_candidate >= LAND_DETECTOR_TRIGGER_S:
                    self.land_complete = True
                    self.land_complete_since = self.t
            else:
                self._landed_candidate = None
        elif self.land_complete and self.height > V.AIRBORNE_HEIGHT:
            self.land_complete = False
            self.land_complete_since = None
        if self.land_complete:
            self._landed_candidate = None
        # LAND (and RTL's landing) disarm once landed and spooled down
        landing = self.mode == ap.LAND or (self.mode == ap.RTL and self.rtl_phase == "land")
        since = self.land_complete_since
        if landing and self.land_complete and since is not None \
                and self.t - since >= float(p["MOT_SPOOL_TIME"]):
            self.disarm(force=True, reason="landed")
            return
        # DISARM_DELAY: landed (or never taken off) with the throttle at idle
        delay = int(p["DISARM_DELAY"])
        if self.land_complete and not self.taking_off and delay > 0:
            if self._disarm_timer is None:
                self._disarm_timer = self.t
            elif self.t - self._disarm_timer >= delay:
                self.disarm(force=True, reason="DISARM_DELAY")
                return
        else:
            self._disarm_timer = None
        # GCS failsafe
        act = int(p["FS_GCS_ENABLE"])
        if (act != 0 and self.last_gcs_heartbeat is not None and not self.gcs_lost
                and self.t - self.last_gcs_heartbeat > float(p["FS_GCS_TIMEOUT"])):
            self.gcs_lost = True
            self.say(V.SEV_CRITICAL, "GCS Failsafe")
            if self.land_complete:
                self.disarm(force=True, reason="GCS failsafe")
                return
            target = {5: ap.LAND, 7: ap.BRAKE}.get(act, ap.RTL)
            self.counters.failsafes.append({"t": round(self.t, 3), "why": "GCS link lost",
                                            "action": ap.copter_mode_name(target)})
            self._set_mode(target)


class ArduPilotDialect:
    """ArduCopter on the wire (see the module docstring); ``prearm_s``: simulated s after
    start until the EKF has GPS (default 3; a real SITL needs about 30)."""

    name = "ardupilot"
    autopilot = ap.AUTOPILOT_ARDUPILOTMEGA
    flight_sw_version = FLIGHT_SW_VERSION
    capabilities = CAPABILITIES
    force_magic = FORCE_ARM_MAGIC
    param_defs = PARAM_DEFS_ARDUPILOT
    data_streams = True
    sysid_param = "SYSID_THISMAV"
    mission_rules = ARDUPILOT_RULES

    def __init__(self, prearm_s: float = 3.0) -> None:
        if not (math.isfinite(prearm_s) and prearm_s >= 0):
            raise ValueError(f"prearm_s must be >= 0 s, got {prearm_s}")
        self.prearm_s = float(prearm_s)
        self.vehicle: CopterVehicle | None = None
        self.links: list[Link] = []
        self.params: ParamStore | None = None
        #: per link index: message ids with an explicit SET_MESSAGE_INTERVAL
        self.explicit: dict[int, set[int]] = {}

    # ------------------------------------------------------------------ vehicle
    def make_vehicle(self, nominal: QuadModel, params: ParamStore, plant: V.PlantOptions,
                     physics_hz: float) -> V.Vehicle:
        self.vehicle = CopterVehicle(nominal, params, plant, physics_hz, self.prearm_s)
        return self.vehicle

    def startup_params(self, takeoff_alt: float | None, takeoff_speed: float | None,
                       land_speed: float | None) -> dict[str, float]:
        """The mission's climb and landing speeds as WPNAV_SPEED_UP / LAND_SPEED (cm/s,
        clipped to their ranges); the take-off height travels in NAV_TAKEOFF itself."""
        out: dict[str, float] = {}
        if takeoff_speed is not None:
            out["WPNAV_SPEED_UP"] = float(np.clip(takeoff_speed * 100.0, 10.0, 1000.0))
        if land_speed is not None:
            out["LAND_SPEED"] = float(np.clip(land_speed * 100.0, 30.0, 200.0))
        return out

    def heartbeat(self, v: V.Vehicle) -> tuple[int, int, int]:
        mode = int(v.mode)  # type: ignore[arg-type]
        status = mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY
        return ap.copter_base_mode(mode, v.armed), mode, status

    def mode_name(self, v: V.Vehicle) -> str:
        return ap.copter_mode_name(int(v.mode))  # type: ignore[arg-type]

    def do_set_mode(self, v: V.Vehicle, p1: float, p2: float, p3: float) -> tuple[int, str]:
        if not (math.isfinite(p1) and int(p1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return V.UNSUPPORTED, "DO_SET_MODE: only custom (Copter) modes supported"
        if not math.isfinite(p2):
            return V.FAILED, "DO_SET_MODE: mode number not finite"
        assert isinstance(v, CopterVehicle)
        result, reason, _ = v.set_copter_mode(int(p2))
        return result, reason

    def set_mode_message(self, v: V.Vehicle, base_mode: int, custom_mode: int) -> None:
        if base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            assert isinstance(v, CopterVehicle)
            v.set_copter_mode(int(custom_mode))

    def handle_takeoff(self, v: V.Vehicle, command_int_frame: int | None, p7: float,
                       home_amsl: float) -> tuple[int, str]:
        """NAV_TAKEOFF: COMMAND_LONG param7 / COMMAND_INT z in a relative-altitude frame
        (3, 6) = m above home; COMMAND_INT in another frame: DENIED."""
        if command_int_frame is not None and command_int_frame not in (3, 6):
            return V.DENIED, ""
        return v.takeoff(p7 if math.isfinite(p7) else None)

    # ------------------------------------------------------------------ parameters
    def encode_param(self, d: ParamDef, value: float) -> tuple[float, int]:
        """ArduPilot sends every value as a float (C cast), with its native type."""
        if d.kind != "i":
            return float(value), PARAM_TYPE_REAL32
        return float(value), AP_INT_TYPES.get(d.name, PARAM_TYPE_INT16)

    def decode_param(self, d: ParamDef, wire_value: float, wire_type: int) -> float:
        return float(round(wire_value)) if d.kind == "i" else float(wire_value)

    # ------------------------------------------------------------------ streams
    def default_rates(self, kind: str) -> dict[int, float]:
        return {HEARTBEAT: 1.0}

    def setup_links(self, links: list[Link], params: ParamStore) -> None:
        self.links = links
        self.params = params
        for link in links:
            self.explicit[link.index] = set()
            self._apply_groups(link)
        params.listeners.append(self._on_param)

    def _sr(self, link: Link) -> int:
        return min(link.index, SR_LINKS - 1)

    def _apply_groups(self, link: Link) -> None:
        """Stream table of ``link`` from its SRn_* rates (explicit intervals kept)."""
        assert self.params is not None
        t = self.vehicle.t if self.vehicle is not None else 0.0
        n = self._sr(link)
        for group, ids in STREAM_GROUPS.items():
            rate = float(self.params[f"SR{n}_{group}"])
            interval = 1.0 / rate if rate > 0 else 0.0
            for msg_id in ids:
                link.default_intervals[msg_id] = interval
                if msg_id in self.explicit.get(link.index, set()):
                    continue
                if link.intervals.get(msg_id, 0.0) != interval:
                    link.intervals[msg_id] = interval
                    link.next_due[msg_id] = t

    def _on_param(self, name: str, value: float) -> None:
        if name.startswith("SR") and "_" in name:
            for link in self.links:
                if name.startswith(f"SR{self._sr(link)}_"):
                    self._apply_groups(link)

    def interval_set(self, link: Link, msg_id: int, interval_us: float) -> None:
        """0 gives the message back to its stream group; anything else overrides it."""
        explicit = self.explicit.setdefault(link.index, set())
        if interval_us == 0:
            explicit.discard(msg_id)
        else:
            explicit.add(msg_id)

    def request_data_stream(self, link: Link, stream_id: int, rate_hz: float,
                            start: bool) -> None:
        """Sets SRn_<group> of ``link`` (all groups for MAV_DATA_STREAM_ALL) to the rate
        (0 when stopping), as ArduPilot does; unknown stream ids are ignored."""
        assert self.params is not None
        rate = int(np.clip(rate_hz if start and math.isfinite(rate_hz) else 0, 0, 50))
        if stream_id == mavlink.MAV_DATA_STREAM_ALL:
            groups = list(STREAM_GROUPS)
        elif stream_id in DATA_STREAMS:
            groups = [DATA_STREAMS[stream_id]]
        else:
            return
        n = self._sr(link)
        for group in groups:
            self.params.set(f"SR{n}_{group}", rate)
        return True

    def message_available(self, v: V.Vehicle, msg_id: int) -> bool:
        """No position (LOCAL_POSITION_NED, HOME_POSITION, GPS_GLOBAL_ORIGIN) before the EKF
        has GPS."""
        if msg_id in (LOCAL_POSITION_NED, HOME_POSITION, GPS_GLOBAL_ORIGIN):
            return bool(getattr(v, "ekf_ready", True))
        return True

    def gps_ok(self, v: V.Vehicle) -> bool:
        """No fix (and pre-arm checks failing) until the EKF has GPS."""
        return bool(getattr(v, "ekf_ready", True))

    def summary_extra(self, v: V.Vehicle) -> dict[str, Any]:
        assert isinstance(v, CopterVehicle)
        return {
            "autopilot": self.name,
            "ardupilot": {
                "prearm_s": v.prearm_s,
                "ekf_ready_t": v.ekf_ready_t,
                "takeoffs": v.takeoffs,
                "guided_timeouts": list(v.guided_timeouts),
                "guided_stops": dict(v.guided_stops),
                "setpoints_ignored_not_guided": v.ignored_not_guided,
                "land_complete": v.land_complete,
                "disarms": list(v.disarm_reasons),
                "guid_timeout_s": v._guid_timeout(),
            },
        }
