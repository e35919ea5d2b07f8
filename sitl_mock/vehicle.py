"""The simulated vehicle: plant (``controller.model``), PX4-like flight modes and rules. Pure.

:class:`Vehicle` is the plant (integration, ground contact, disturbances, the u_max monitor of
accepted setpoints) with PX4's mode, arming and failsafe rules; another autopilot's rules
override the rule methods in a subclass (:class:`sitl_mock.ardupilot.CopterVehicle`):
``arm``/``disarm``/``set_mode``/``takeoff``/``land``/``rtl``, ``offer_setpoint``,
``_mode_command``, ``_mode_transitions``, ``_check_failsafes``, ``landed_state``.

No sockets, no files, no wall clock: the server calls :meth:`Vehicle.step` with simulated time
steps and calls the command/setpoint methods; the vehicle answers with result codes and queues
STATUSTEXT-style events in :attr:`Vehicle.events`.

Frames: the plant state ``x = [x, y, z, psi, u, v, w, r]`` is world ENU / body FLU (paper frame,
see ``controller.model``). MAVLink NED/FRD values are converted only via ``controller.frames``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from controller import frames
from controller.model import NU, NX, QuadModel, rk4_step
from mavcommon.px4 import MODE_HOLD as PX4_MODE_HOLD
from mavcommon.px4 import MODE_LAND as PX4_MODE_LAND
from mavcommon.px4 import MODE_OFFBOARD as PX4_MODE_OFFBOARD
from mavcommon.px4 import px4_custom_mode, px4_mode_name

from .estimator import HeightEstimateError
from .params import ParamStore
from .plant import PlantParams, VelocityLoopPlant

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

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_LANDED_STATE
LANDED_UNDEFINED, ON_GROUND, IN_AIR, TAKEOFF, LANDING = 0, 1, 2, 3, 4
# MAV_SEVERITY
SEV_CRITICAL, SEV_ERROR, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 3, 4, 5, 6

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8
FORCE_MAGIC = 21196

#: Ground-contact tolerance (m) and "airborne" height used for the landed state.
GROUND_EPS = 0.02
AIRBORNE_HEIGHT = 0.15
#: Yaw-hold gain (1/s) in auto modes and for absolute-yaw offboard setpoints.
YAW_P = 2.0
#: A disarmed vehicle in the air (forced disarm) is driven down at this speed (m/s).
FALL_SPEED = 5.0


def mode_name(mode: tuple[int, int]) -> str:
    """Human name of a (main, sub) PX4 mode."""
    return MODE_NAMES.get(mode, f"mode({mode[0]},{mode[1]})")


@dataclass
class Setpoint:
    """An accepted SET_POSITION_TARGET_LOCAL_NED, reduced to what the vehicle tracks.

    ``kind`` 'vel' or 'pos'; frame 1 (LOCAL_NED) or 8 (BODY_NED); NED/FRD values as sent
    (m, m/s, rad, rad/s); yaw/yaw_rate None when ignored by the type_mask.
    """

    t: float
    frame: int
    kind: str
    pos_ned: np.ndarray | None
    vel: np.ndarray | None  # NED (frame 1) or body FRD (frame 8), m/s
    yaw: float | None
    yaw_rate: float | None
    u_flu: np.ndarray = field(default_factory=lambda: np.zeros(NU))  # command at arrival, FLU
    clamped: bool = False


@dataclass
class PlantOptions:
    """Disturbances of the true plant: wind (ENU m/s), gust sigma (m/s), mismatch fraction."""

    wind_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gust_sigma: float = 0.0
    gust_tau: float = 2.0
    mismatch: float = 0.0
    seed: int | None = None
    #: ``--plant``: a vehicle-like velocity loop (sitl_mock.plant) instead of the model
    loop: PlantParams | None = None


@dataclass
class Counters:
    """Things the summary reports."""

    setpoints_accepted: int = 0
    setpoints_rejected: dict[str, int] = field(default_factory=dict)
    umax_violations: int = 0
    umax_violations_axis: list[int] = field(default_factory=lambda: [0, 0, 0, 0])
    umax_worst_excess: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    failsafes: list[dict] = field(default_factory=list)
    mode_changes: int = 0
    arms: int = 0
    disarms: int = 0


def _type_mask_kind(mask: int) -> str | None:
    """'vel', 'pos' or None (unsupported) from a SET_POSITION_TARGET type_mask."""
    pos_bits = mask & 0x7
    vel_bits = (mask >> 3) & 0x7
    acc_bits = (mask >> 6) & 0x7
    if mask & 0x200:  # force setpoint
        return None
    if acc_bits != 0x7:  # accelerations used: not supported
        return None
    if pos_bits == 0x7 and vel_bits == 0:
        return "vel"
    if pos_bits == 0 and vel_bits in (0, 0x7):
        return "pos"
    return None


class Vehicle:
    """PX4-like quadrotor around the paper's model.

    ``nominal`` is the model the operator believes (mission/CLI); the true plant is
    ``nominal.scaled(1 + mismatch)`` (S and F both scaled). ``u_max`` of the monitor comes from
    the MOCK_UMAX_* params (initialised from ``nominal.u_max``).
    """

    def __init__(
        self,
        nominal: QuadModel,
        params: ParamStore,
        plant: PlantOptions | None = None,
        physics_hz: float = 250.0,
    ) -> None:
        self.params = params
        self.plant_opts = plant or PlantOptions()
        self.rng = np.random.default_rng(self.plant_opts.seed)
        lp = self.plant_opts.loop
        self.loop_plant = VelocityLoopPlant(lp) if lp is not None else None
        #: the height estimate's error (sitl_mock.estimator); None: the estimate is the truth
        self.height_error = (
            HeightEstimateError(lp.ground_drift_m, lp.ground_drift_tau, lp.touchdown_sink_m)
            if lp is not None else None
        )
        self.physics_dt = 1.0 / physics_hz
        self.nominal = nominal
        self.true_model = nominal
        self._params_from_model(nominal)
        params.set("MOCK_MISMATCH", float(self.plant_opts.mismatch))
        self._rebuild_true_model()
        params.listeners.append(self._on_param)

        self.t = 0.0
        self.x = np.zeros(NX)
        self.u_cmd = np.zeros(NU)  # plant input actually applied (FLU), last step
        self.v_dot = np.zeros(NU)  # body acceleration, last step (for attitude tilt)
        self.gust = np.zeros(3)
        self.armed = False
        self.mode: tuple[int, int] = MODE_HOLD  # a dialect's subclass may use its own type
        self.events: deque[tuple[int, str]] = deque(maxlen=200)
        self.counters = Counters()

        self.arm_time: float | None = None
        self.has_flown = False  # airborne since arming
        #: called with the vehicle after every :meth:`step` (the onboard log's recorder)
        self.step_hooks: list[Callable[[Vehicle], None]] = []
        self.touchdown_time: float | None = None
        self.ground_time_in_air_mode: float | None = None
        self.hold_target: np.ndarray = np.zeros(3)  # ENU m
        self.hold_yaw = 0.0  # ENU rad
        self.takeoff_alt = self._default_takeoff_alt()
        self.rtl_phase = "climb"
        self.failsafe_hold_since: float | None = None

        self.ramp_start: float | None = None  # take-off ramp start (s), None: not ramping
        self.setpoint: Setpoint | None = None
        self._reject_texts: dict[str, int] = {}
        self.last_setpoint_t: float | None = None  # simulated s of the last accepted setpoint
        self.last_gcs_heartbeat: float | None = None
        self.gcs_lost = False
        self.offboard_lost = False
        self._last_umax_report = -1e9
        self._umax_unreported = 0
        self.battery_remaining = 1.0  # fraction
        self.home_enu = np.zeros(3)

    # ------------------------------------------------------------------ params / model
    def _params_from_model(self, m: QuadModel) -> None:
        diag_s = np.diag(m.S)
        diag_f = np.diag(m.F)
        for i, ax in enumerate(("X", "Y", "Z", "YAW")):
            tau = -1.0 / diag_s[i] if diag_s[i] < 0 else 1.0
            gain = diag_f[i] * tau
            d_tau = self.params.definition(f"MOCK_TAU_{ax}")
            d_gain = self.params.definition(f"MOCK_GAIN_{ax}")
            self.params.set(f"MOCK_TAU_{ax}", float(np.clip(tau, d_tau.minimum, d_tau.maximum)))
            self.params.set(
                f"MOCK_GAIN_{ax}", float(np.clip(gain, d_gain.minimum, d_gain.maximum))
            )
            self.params.set(f"MOCK_UMAX_{ax}", float(m.u_max[i]))

    def _rebuild_true_model(self) -> None:
        factor = 1.0 + float(self.params["MOCK_MISMATCH"])
        self.true_model = self.nominal.scaled(factor)

    def _on_param(self, name: str, value: float) -> None:
        if name.startswith(("MOCK_TAU_", "MOCK_GAIN_")):
            axes = ("X", "Y", "Z", "YAW")
            tau = [float(self.params[f"MOCK_TAU_{a}"]) for a in axes]
            gain = [float(self.params[f"MOCK_GAIN_{a}"]) for a in axes]
            self.nominal = QuadModel.from_time_constants(tau, gain, self.nominal.u_max)
            self._rebuild_true_model()
        elif name == "MOCK_MISMATCH":
            self._rebuild_true_model()

    @property
    def u_max(self) -> np.ndarray:
        """The monitor's per-axis bound (m/s, m/s, m/s, rad/s), FLU + yaw rate."""
        p = self.params
        return np.array(
            [p["MOCK_UMAX_X"], p["MOCK_UMAX_Y"], p["MOCK_UMAX_Z"], p["MOCK_UMAX_YAW"]], float
        )

    def _default_takeoff_alt(self) -> float:
        """Take-off height (m above home) when a command gives none: PX4's MIS_TAKEOFF_ALT."""
        return float(self.params["MIS_TAKEOFF_ALT"])

    # ------------------------------------------------------------------ helpers
    def say(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (severity MAV_SEVERITY, text <= 50 chars)."""
        self.events.append((severity, text[:50]))

    @property
    def height(self) -> float:
        """Height above home / ground (m, up)."""
        return float(self.x[2])

    @property
    def on_ground(self) -> bool:
        return self.x[2] <= GROUND_EPS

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

    # ------------------------------------------------------------------ commands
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

    def gcs_heartbeat(self) -> None:
        """A HEARTBEAT from a ground station arrived (simulated time :attr:`t`)."""
        self.last_gcs_heartbeat = self.t
        if self.gcs_lost:
            self.gcs_lost = False
            self.say(SEV_INFO, "Data link regained")

    # ------------------------------------------------------------------ setpoints
    def setpoint_fresh(self) -> bool:
        """PX4's offboard availability: the last accepted setpoint is at most COM_OF_LOSS_T
        (simulated s) old. PX4's commander checks only this age (offboardCheck.cpp,
        ``data_is_recent``), so one fresh setpoint is enough to enter OFFBOARD (or arm in it);
        the same test, failing, is the offboard-loss failsafe."""
        if self.last_setpoint_t is None:
            return False
        return self.t - self.last_setpoint_t <= max(float(self.params["COM_OF_LOSS_T"]), 0.0)

    def offer_setpoint(
        self,
        frame: int,
        type_mask: int,
        pos: tuple[float, float, float],
        vel: tuple[float, float, float],
        yaw: float,
        yaw_rate: float,
    ) -> tuple[Setpoint | None, str]:
        """SET_POSITION_TARGET_LOCAL_NED. Returns (accepted setpoint, '') or (None, reason).

        Rejected setpoints change nothing (never half-applied). The accepted one is checked
        against the vehicle's u_max (FLU axes): over-limit axes are clamped and counted.
        """
        if frame not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED):
            return self._reject("frame", f"Offboard: coordinate frame {frame} unsupported")
        kind = _type_mask_kind(int(type_mask))
        if kind is None:
            return self._reject("type_mask", f"Offboard: type_mask 0x{type_mask:04x} unsupported")
        if kind == "pos" and frame != MAV_FRAME_LOCAL_NED:
            return self._reject("frame", f"Offboard: position in frame {frame} unsupported")
        yaw_used = not (type_mask & 0x400)
        rate_used = not (type_mask & 0x800)
        vel_used = kind == "vel" or ((type_mask >> 3) & 0x7) == 0
        vals: list[float] = []
        if kind == "pos":
            vals += list(pos)
        if vel_used:
            vals += list(vel)
        if yaw_used:
            vals.append(yaw)
        if rate_used:
            vals.append(yaw_rate)
        if not all(math.isfinite(v) for v in vals):
            return self._reject("non_finite", "Offboard: setpoint has NaN/inf fields")
        sp = Setpoint(
            t=self.t,
            frame=frame,
            kind=kind,
            pos_ned=np.array(pos, float) if kind == "pos" else None,
            vel=np.array(vel, float) if vel_used else None,
            yaw=float(yaw) if yaw_used else None,
            yaw_rate=float(yaw_rate) if rate_used and not yaw_used else None,
        )
        return self._accept_setpoint(sp)

    def _accept_setpoint(self, sp: Setpoint) -> tuple[Setpoint, str]:
        """Store a valid setpoint as the current one, after the u_max monitor: the FLU command
        it gives at the current state is checked against :attr:`u_max`; over-limit axes of a
        velocity setpoint are clamped, counted and reported (STATUSTEXT at most once a s)."""
        kind = sp.kind
        u = self._setpoint_command(sp)
        umax = self.u_max
        over = np.abs(u) > umax * (1.0 + 1e-6) + 1e-9
        if kind == "vel" and np.any(over):
            excess = np.abs(u) - umax
            self.counters.umax_violations += 1
            for i in np.flatnonzero(over):
                self.counters.umax_violations_axis[i] += 1
                self.counters.umax_worst_excess[i] = max(
                    self.counters.umax_worst_excess[i], float(excess[i])
                )
            sp.clamped = True
            self._umax_unreported += 1
            if self.t - self._last_umax_report >= 1.0:
                axes = ",".join(("fwd", "left", "up", "yaw")[i] for i in np.flatnonzero(over))
                self.say(
                    SEV_WARNING,
                    f"u_max exceeded ({axes}) x{self._umax_unreported}: clamped",
                )
                self._last_umax_report = self.t
                self._umax_unreported = 0
        sp.u_flu = np.clip(u, -umax, umax) if kind == "vel" else u
        self.setpoint = sp
        self.last_setpoint_t = self.t
        self.counters.setpoints_accepted += 1
        return sp, ""

    def _reject(self, key: str, text: str) -> tuple[None, str]:
        rej = self.counters.setpoints_rejected
        rej[key] = rej.get(key, 0) + 1
        n = self._reject_texts.get(text, 0)  # each distinct reason: said once, then every 100th
        self._reject_texts[text] = n + 1
        if n == 0 or (n + 1) % 100 == 0:
            self.say(SEV_WARNING, text if n == 0 else f"{text} (x{n + 1})")
        return None, text

    def _setpoint_command(self, sp: Setpoint) -> np.ndarray:
        """Body FLU command (4,) for the setpoint at the current state (not clamped)."""
        psi = float(self.x[3])
        if sp.kind == "vel":
            assert sp.vel is not None
            if sp.frame == MAV_FRAME_BODY_NED:
                u = frames.body_ned_setpoint_to_command(
                    sp.vel[0], sp.vel[1], sp.vel[2], sp.yaw_rate or 0.0
                )
            else:
                u = frames.local_ned_velocity_to_command(sp.vel, sp.yaw_rate or 0.0, psi)
        else:
            assert sp.pos_ned is not None
            pos_enu = frames.ned_to_enu(sp.pos_ned)
            v_enu = self._position_p(pos_enu)
            if sp.vel is not None:
                v_enu = v_enu + frames.ned_to_enu(sp.vel)
            u = frames.local_ned_velocity_to_command(
                frames.enu_to_ned(v_enu), sp.yaw_rate or 0.0, psi
            )
        if sp.yaw is not None:
            u = np.array(u, float)
            u[3] = self._yaw_p(frames.yaw_ned_to_enu(sp.yaw))
        return np.asarray(u, float)

    # ------------------------------------------------------------------ auto-mode helpers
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
        lim = min(math.radians(float(self.params["MPC_YAWRAUTO_MAX"])), float(self.u_max[3]))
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
                u = np.clip(u, -self.u_max, self.u_max)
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

    # ------------------------------------------------------------------ failsafes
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

    def _mode_transitions(self) -> None:
        """Mode changes the vehicle makes by itself each step (PX4: take-off done -> Hold)."""
        if self.mode == MODE_TAKEOFF and self.armed and self.x[2] >= self.takeoff_alt - 0.1:
            self._set_mode(MODE_HOLD)
            self.hold_target = np.array([self.x[0], self.x[1], self.takeoff_alt])
            self.say(SEV_INFO, "Takeoff complete")

    # ------------------------------------------------------------------ integration
    def _disturbance(self, dt: float) -> np.ndarray:
        """Body-frame acceleration (4,) making the steady velocity offset = wind + gust."""
        o = self.plant_opts
        if o.gust_sigma > 0:
            a = math.exp(-dt / o.gust_tau)
            kick = o.gust_sigma * math.sqrt(1 - a * a) * self.rng.standard_normal(3)
            self.gust = a * self.gust + kick
        w_enu = o.wind_enu + self.gust
        if not np.any(w_enu):
            return np.zeros(NU)
        w_body = frames.world_to_body_enu(w_enu, float(self.x[3]))
        return -self.true_model.S @ np.array([w_body[0], w_body[1], w_body[2], 0.0])

    def step(self, dt: float | None = None) -> None:
        """Advance the simulation by ``dt`` s (default: one physics step)."""
        dt = self.physics_dt if dt is None else dt
        if not self.armed and self.x[2] <= 0.0 and not np.any(self.x[4:8]):
            # parked: disarmed on the ground at rest, nothing to integrate
            if self.loop_plant is not None:
                self.loop_plant.reset()
            self.u_cmd = np.zeros(NU)
            self.v_dot = np.zeros(NU)
            self.t += dt
            self.battery_remaining = max(0.0, self.battery_remaining - 0.00002 * dt)
            self._check_failsafes()
            for hook in self.step_hooks:
                hook(self)
            return
        u = self._takeoff_ramp(self._mode_command())
        self._mode_transitions()
        grounded = self.on_ground and u[2] <= 0.0
        d = None if grounded else self._disturbance(dt)
        x_prev = self.x
        if self.loop_plant is None:
            x_new = rk4_step(self.x, u, dt, self.true_model, 1, d)
        else:  # --plant: vehicle-like velocity loop; wind + gust = velocity offset
            w = None if grounded else self.plant_opts.wind_enu + self.gust
            x_new = self.loop_plant.step(self.x, u, dt, w)
        x_stepped = x_new.copy()
        if x_new[2] <= 0.0:  # ground contact: no sinking
            x_new[2] = 0.0
            x_new[6] = max(x_new[6], 0.0)
        if grounded or (x_new[2] <= 0.0 and x_new[6] <= 0.0):
            x_new[0:2] = x_prev[0:2]  # friction: a grounded vehicle does not slide or yaw
            x_new[3] = x_prev[3]
            x_new[4] = x_new[5] = x_new[7] = 0.0
        if self.loop_plant is not None:
            self.loop_plant.sync(x_new, x_stepped)
        x_new[3] = frames.wrap_angle(x_new[3])
        self.v_dot = (x_new[4:8] - x_prev[4:8]) / dt
        self.x = x_new
        self.u_cmd = u
        self.t += dt
        if self.armed and self.x[2] > AIRBORNE_HEIGHT:
            self.has_flown = True
        drain = (0.0008 if self.armed else 0.00002) * dt  # fraction per s
        self.battery_remaining = max(0.0, self.battery_remaining - drain)
        self._check_failsafes()
        for hook in self.step_hooks:
            hook(self)
