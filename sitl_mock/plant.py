"""Vehicle-like plants for the mock: a velocity loop that is *not* the controller's model. Pure.

The paper's model (``controller.model``) is a first-order lag per axis, v_b' = S v_b + F u.
Real autopilots' velocity loops are not: PX4's has a fast second-order response, a slow creep
(integrator / estimator), acceleration and yaw-rate limits and a transport delay through the
estimator and the link. :class:`VelocityLoopPlant` is that, per body axis (FLU x, y, z and yaw
rate), stepping in simulated time only (no clock, no I/O):

    u_d(t)  = u(t - delay)                                   command seen by the loop
    s'      = ((1 - fast) * gain * u_d - s) / slow_tau       slow mode (creep)
    r       = fast * gain * u_d + s + w_b                    velocity target (m/s or rad/s)
    a'      = wn^2 (r - v) - 2 zeta wn a                     second-order fast mode
    v'      = clip(a, -acc_max, acc_max)                     acceleration limit
    |v_yaw| <= yaw_rate_max                                  yaw-rate limit
    eta'    = R(psi) v_b                                     kinematics, as controller.model

w_b is the wind (ENU m/s, rotated into the body by yaw; none on yaw), so a steady wind is a
steady velocity offset, as on the ``model`` plant. Steady-state gain from u to v is ``gain``;
with ``fast = 1`` there is no slow mode. Units: s, rad/s, m/s, m/s^2 (yaw: rad/s^2).

Presets (:data:`PRESETS`): ``px4`` reproduces the PX4 SITL (SIH) figures of a 1 m/s body-forward
step (about 0.63 m/s after 1 s, 0.84 m/s after 5 s: a fast mode reaching 0.57 and a 5 s creep;
delay 0.1 s, within the 0.05-0.2 s fitted on PX4 SITL flights; 30 deg/s of yaw-rate command
for 3 s turns about 85 deg); ``arducopter`` is fitted to ArduCopter SITL's excitation flight
(docs/sitl.md); ``racer`` is a fast,
well-damped quad with a small delay. The up axis and the limits of ``px4`` are not measured
figures: they are PX4's default limits (MPC_ACC_HOR 3 m/s^2, MPC_ACC_UP/DOWN 3-4 m/s^2) and a
vertical loop assumed similar to the horizontal one. ``px4`` also carries PX4 SIH's height-
estimate error (``ground_drift_m``, ``touchdown_sink_m``: :mod:`sitl_mock.estimator`).
"""

from __future__ import annotations

import math
import tomllib
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from controller import frames

AXES = ("x", "y", "z", "yaw")
#: Per-axis parameters (one value for all axes, or KEY_x/KEY_y/KEY_z/KEY_yaw).
AXIS_KEYS = ("gain", "fast", "wn", "zeta", "slow_tau", "acc_max")
#: Scalar parameters.
SCALAR_KEYS = ("delay", "yaw_rate_max", "ground_drift_m", "ground_drift_tau", "touchdown_sink_m")


class PlantError(ValueError):
    """A plant name, file or parameter is invalid (the message names it)."""


@dataclass(frozen=True)
class PlantParams:
    """Parameters of :class:`VelocityLoopPlant`; tuples are per axis (x, y, z, yaw), FLU.

    gain: steady-state gain u -> v (-); fast: fraction of it in the fast mode (0..1];
    wn: natural frequency of the fast mode (rad/s); zeta: its damping (-);
    slow_tau: time constant of the slow mode (s); acc_max: acceleration limit (m/s^2, yaw
    rad/s^2); delay: transport delay on the command (s); yaw_rate_max: yaw-rate limit (rad/s).
    ground_drift_m, ground_drift_tau, touchdown_sink_m: the height estimate's error (m, s, m;
    :mod:`sitl_mock.estimator`: drift below the origin before arming, sink after touchdown).
    """

    gain: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    fast: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    wn: tuple[float, float, float, float] = (6.0, 6.0, 6.0, 10.0)
    zeta: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 0.8)
    slow_tau: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    acc_max: tuple[float, float, float, float] = (10.0, 10.0, 10.0, 20.0)
    delay: float = 0.0
    yaw_rate_max: float = math.radians(200.0)
    ground_drift_m: float = 0.0
    ground_drift_tau: float = 3.0
    touchdown_sink_m: float = 0.0

    def validate(self) -> PlantParams:
        """Raise :class:`PlantError` naming the first out-of-range parameter; returns self."""
        for name in AXIS_KEYS:
            vals = getattr(self, name)
            if len(vals) != 4:
                raise PlantError(f"plant.{name}: expected 4 values (x, y, z, yaw)")
            for ax, v in zip(AXES, vals, strict=True):
                if not math.isfinite(v):
                    raise PlantError(f"plant.{name}_{ax}: must be finite, got {v}")
                lo_ok = {
                    "gain": v > 0, "fast": 0 < v <= 1, "wn": 0.1 <= v <= 200,
                    "zeta": 0.05 <= v <= 10, "slow_tau": 0.01 <= v <= 1000, "acc_max": v > 0,
                }[name]
                if not lo_ok:
                    raise PlantError(f"plant.{name}_{ax}: out of range: {v}")
        if not (math.isfinite(self.delay) and 0.0 <= self.delay <= 2.0):
            raise PlantError(f"plant.delay: must be 0..2 s, got {self.delay}")
        if not (math.isfinite(self.yaw_rate_max) and self.yaw_rate_max > 0):
            raise PlantError(f"plant.yaw_rate_max: must be > 0 rad/s, got {self.yaw_rate_max}")
        for name, hi in (("ground_drift_m", 2.0), ("touchdown_sink_m", 2.0)):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= hi):
                raise PlantError(f"plant.{name}: must be 0..{hi:g} m, got {v}")
        if not (math.isfinite(self.ground_drift_tau) and 0.01 <= self.ground_drift_tau <= 1000):
            raise PlantError(f"plant.ground_drift_tau: must be 0.01..1000 s, "
                             f"got {self.ground_drift_tau}")
        return self


PRESETS: dict[str, PlantParams] = {
    # PX4 SITL (SIH) figures: 1 m/s forward -> 0.63 m/s at 1 s, 0.84 m/s at 5 s.
    "px4": PlantParams(
        gain=(1.0, 1.0, 1.0, 1.0),
        fast=(0.57, 0.57, 0.7, 1.0),
        wn=(6.0, 6.0, 6.0, 20.0),
        zeta=(0.8, 0.8, 0.8, 0.7),
        slow_tau=(5.0, 5.0, 3.0, 1.0),
        acc_max=(3.0, 3.0, 3.0, 6.0),
        delay=0.1,
        yaw_rate_max=math.radians(60.0),
        # PX4 SIH's height estimate (docs/sitl.md): 0.5 m below its origin on the ground,
        # a further 0.3 m at touchdown (sitl_mock.estimator)
        ground_drift_m=0.5,
        ground_drift_tau=3.0,
        touchdown_sink_m=0.3,
    ),
    # ArduCopter SITL (master 90700977c553, --model quad): fitted to its excitation flight
    # (tests/fixtures/sitl/arducopter_excitation.tlog; docs/sitl.md), the vertical acceleration
    # limit to its circle
    "arducopter": PlantParams(
        gain=(0.973, 1.059, 1.043, 1.017),
        fast=(0.767, 0.771, 0.913, 1.0),
        wn=(4.25, 4.19, 3.51, 7.39),
        zeta=(0.80, 0.83, 0.58, 0.53),
        slow_tau=(0.75, 1.31, 50.0, 1.0),
        acc_max=(5.0, 5.0, 1.2, 10.0),  # up: the circle's +-1 m/s reversals reach +-0.4 m/s
        delay=0.08,
        yaw_rate_max=math.radians(200.0),
    ),
    # a fast racing quad: well damped, quick, nearly no delay, generous limits
    "racer": PlantParams(
        gain=(1.0, 1.0, 1.0, 1.0),
        fast=(1.0, 1.0, 1.0, 1.0),
        wn=(12.0, 12.0, 14.0, 20.0),
        zeta=(0.9, 0.9, 0.9, 0.9),
        slow_tau=(1.0, 1.0, 1.0, 1.0),
        acc_max=(15.0, 15.0, 15.0, 30.0),
        delay=0.02,
        yaw_rate_max=math.radians(400.0),
    ),
}
#: ``--plant`` names: "model" (the paper's model, handled by the vehicle) and the presets.
PLANT_NAMES = ("model", *PRESETS)


def _set_key(p: PlantParams, key: str, value: float, where: str) -> PlantParams:
    """``p`` with one ``KEY`` (all axes) or ``KEY_AXIS`` set."""
    key = key.strip()
    if key in SCALAR_KEYS:
        return replace(p, **{key: value})
    if key in AXIS_KEYS:
        return replace(p, **{key: (value,) * 4})
    base, _, ax = key.rpartition("_")
    if base in AXIS_KEYS and ax in AXES:
        vals = list(getattr(p, base))
        vals[AXES.index(ax)] = value
        return replace(p, **{base: tuple(vals)})
    known = ", ".join([*SCALAR_KEYS, *AXIS_KEYS])
    raise PlantError(f"{where}: unknown plant parameter {key!r} (known: {known}; "
                     "per axis: KEY_x, KEY_y, KEY_z, KEY_yaw)")


def _number(text: object, where: str) -> float:
    try:
        v = float(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise PlantError(f"{where}: not a number: {text!r}") from None
    if isinstance(text, bool) or not math.isfinite(v):
        raise PlantError(f"{where}: not a finite number: {text!r}")
    return v


def resolve_plant(name: str, overrides: list[str] | None = None) -> PlantParams | None:
    """``--plant NAME`` (+ ``--plant-param KEY=VALUE[,KEY=VALUE]``) -> params, None for "model".

    NAME is a preset (``px4``, ``arducopter``, ``racer``), ``model``, or a TOML file whose
    top-level keys are plant parameters, optionally ``base = "px4"`` to start from a preset
    (default: the :class:`PlantParams` defaults). Raises :class:`PlantError` with the
    option/key named.
    """
    overrides = overrides or []
    if name == "model":
        if overrides:
            raise PlantError("--plant-param: applies to a velocity-loop plant, not --plant model")
        return None
    if name in PRESETS:
        p = PRESETS[name]
    elif name.endswith(".toml"):
        path = Path(name)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise PlantError(f"--plant: {path}: cannot read TOML: {exc}") from None
        base = data.pop("base", None)
        if base is not None and base not in PRESETS:
            raise PlantError(f"--plant: {path}: base: unknown preset {base!r} "
                             f"(known: {', '.join(PRESETS)})")
        p = PRESETS[base] if base is not None else PlantParams()
        for key, val in data.items():
            p = _set_key(p, key, _number(val, f"{path}: {key}"), f"{path}")
    else:
        raise PlantError(f"--plant: unknown plant {name!r} (known: {', '.join(PLANT_NAMES)}, "
                         "or a .toml file)")
    for item in overrides:
        for part in item.split(","):
            key, sep, val = part.partition("=")
            if not sep:
                raise PlantError(f"--plant-param: expected KEY=VALUE, got {part!r}")
            p = _set_key(p, key, _number(val, f"--plant-param {key}"), "--plant-param")
    return p.validate()


@dataclass
class _LoopState:
    a: np.ndarray = field(default_factory=lambda: np.zeros(4))  # fast-mode acceleration
    s: np.ndarray = field(default_factory=lambda: np.zeros(4))  # slow-mode state


class VelocityLoopPlant:
    """The vehicle-like velocity loop above; call :meth:`step` with simulated time steps.

    The plant state ``x = [x, y, z, psi, u, v, w, r]`` (world ENU / body FLU, as
    ``controller.model``) is passed in and returned; the loop's own states (fast-mode
    accelerations, slow modes, the command delay line) live in the object.
    """

    def __init__(self, params: PlantParams) -> None:
        self.p = params.validate()
        self.t = 0.0
        self._st = _LoopState()
        self._queue: deque[tuple[float, np.ndarray]] = deque()
        self._u_delayed = np.zeros(4)
        self._gain = np.asarray(self.p.gain, float)
        self._fast = np.asarray(self.p.fast, float)
        self._wn = np.asarray(self.p.wn, float)
        self._zeta = np.asarray(self.p.zeta, float)
        self._slow_tau = np.asarray(self.p.slow_tau, float)
        self._acc_max = np.asarray(self.p.acc_max, float)

    def reset(self) -> None:
        """At rest (parked on the ground): forget the loop's motion and queued commands."""
        self._st = _LoopState()
        self._queue.clear()
        self._u_delayed = np.zeros(4)

    @property
    def acceleration(self) -> np.ndarray:
        """Body acceleration (4,) of the last step (m/s^2, yaw rad/s^2), after the limit."""
        return np.clip(self._st.a, -self._acc_max, self._acc_max)

    def _delayed(self, u: np.ndarray) -> np.ndarray:
        """Queue ``u`` at the current time; return the command issued ``delay`` s ago."""
        self._queue.append((self.t, np.array(u, float)))
        while self._queue and self._queue[0][0] <= self.t - self.p.delay + 1e-12:
            self._u_delayed = self._queue.popleft()[1]
        return self._u_delayed

    def _deriv(self, x: np.ndarray, a: np.ndarray, s: np.ndarray, u_d: np.ndarray,
               w_b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        v = x[4:8]
        s_dot = ((1.0 - self._fast) * self._gain * u_d - s) / self._slow_tau
        r = self._fast * self._gain * u_d + s + w_b
        a_dot = self._wn ** 2 * (r - v) - 2.0 * self._zeta * self._wn * a
        v_dot = np.clip(a, -self._acc_max, self._acc_max)
        psi = x[3]
        c, sn = math.cos(psi), math.sin(psi)
        x_dot = np.empty(8)
        x_dot[0] = c * v[0] - sn * v[1]
        x_dot[1] = sn * v[0] + c * v[1]
        x_dot[2] = v[2]
        x_dot[3] = v[3]
        x_dot[4:8] = v_dot
        return x_dot, a_dot, s_dot

    def step(self, x: np.ndarray, u: np.ndarray, dt: float,
             wind_enu: np.ndarray | None = None) -> np.ndarray:
        """Advance ``dt`` s (RK4) under command ``u`` (4,) FLU m/s + rad/s; returns new x.

        ``wind_enu`` (3,) m/s: velocity disturbance (the steady velocity offset it causes).
        """
        u_d = self._delayed(np.asarray(u, float))
        w = np.zeros(3) if wind_enu is None else np.asarray(wind_enu, float)
        x = np.asarray(x, float)
        wb3 = frames.world_to_body_enu(w, float(x[3])) if np.any(w) else np.zeros(3)
        w_b = np.array([wb3[0], wb3[1], wb3[2], 0.0])
        a, s = self._st.a, self._st.s
        k1 = self._deriv(x, a, s, u_d, w_b)
        k2 = self._deriv(x + 0.5 * dt * k1[0], a + 0.5 * dt * k1[1], s + 0.5 * dt * k1[2],
                         u_d, w_b)
        k3 = self._deriv(x + 0.5 * dt * k2[0], a + 0.5 * dt * k2[1], s + 0.5 * dt * k2[2],
                         u_d, w_b)
        k4 = self._deriv(x + dt * k3[0], a + dt * k3[1], s + dt * k3[2], u_d, w_b)
        x_new = x + dt / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        a_new = a + dt / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        s_new = s + dt / 6.0 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        # limits as state bounds (no wind-up beyond them)
        a_new = np.clip(a_new, -self._acc_max, self._acc_max)
        r_max = self.p.yaw_rate_max
        if abs(x_new[7]) > r_max:
            x_new[7] = math.copysign(r_max, x_new[7])
            if a_new[3] * x_new[7] > 0:
                a_new[3] = 0.0
        self._st.a, self._st.s = a_new, s_new
        self.t += dt
        return x_new

    def sync(self, x: np.ndarray, x_stepped: np.ndarray) -> None:
        """The vehicle overrode the stepped state (ground contact): stop the loop's motion on
        every axis whose velocity it changed, so no acceleration builds up against the ground."""
        changed = np.asarray(x[4:8]) != np.asarray(x_stepped[4:8])
        self._st.a = np.where(changed, 0.0, self._st.a)

