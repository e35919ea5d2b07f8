"""The simulated vehicle: its state, its parameters and true plant, and its physics step.

:class:`Vehicle` holds the state (plant ``x``, mode, arming, targets, timers, counters) and
advances it in :meth:`Vehicle.step`: the mode's command (with the take-off ramp), the vehicle's
own mode transitions, the disturbance, the integration (``controller.model``, or the
vehicle-like loop of :mod:`sitl_mock.plant`), ground contact, then the failsafes. PX4's rules
come from the mixins it is made of (modes, mode_control, offboard, failsafes).

Frames: the plant state ``x = [x, y, z, psi, u, v, w, r]`` is world ENU / body FLU (paper frame,
see ``controller.model``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from controller import frames
from controller.model import NU, NX, QuadModel, rk4_step

from ..estimator import HeightEstimateError
from ..params import ParamStore
from ..plant import PlantParams, VelocityLoopPlant
from .failsafes import Failsafes
from .mode_control import ModeControl
from .modes import MODE_HOLD, ModeRules
from .offboard import OffboardSetpoints, Setpoint

#: Ground-contact tolerance (m) and "airborne" height used for the landed state.
GROUND_EPS = 0.02
AIRBORNE_HEIGHT = 0.15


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


class Vehicle(ModeRules, ModeControl, OffboardSetpoints, Failsafes):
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
        #: a steady wind is set (PlantOptions are fixed for the vehicle's life)
        self._wind_set = bool(np.any(self.plant_opts.wind_enu))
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
        #: a full battery at every disarm (``--battery-swap``: the operator swaps it)
        self.battery_swap = False
        #: back on home at every disarm on the ground (``--carry-home``: the operator carries it)
        self.carry_home = False
        self.home_enu = np.zeros(3)

    def service_after_disarm(self) -> None:
        """What an operator does between two flights, as asked: ``battery_swap`` fills the
        battery; ``carry_home`` puts a vehicle disarmed on the ground back on home, at rest,
        its heading kept (so that a flight that landed elsewhere does not move the next
        one's start)."""
        if self.battery_swap:
            self.battery_remaining = 1.0
        if self.carry_home and self.on_ground:
            x = self.x.copy()
            x[0:3] = self.home_enu
            x[4:8] = 0.0
            self.x = x
            self.hold_target = x[0:3].copy()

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

    def _disturbance(self, dt: float) -> np.ndarray:
        """Body-frame acceleration (4,) making the steady velocity offset = wind + gust."""
        o = self.plant_opts
        if o.gust_sigma <= 0 and not self._wind_set:  # calm air (the gust stays 0 then)
            return np.zeros(NU)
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
