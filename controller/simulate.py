"""Offline closed loop: the plant model integrated in numpy under any controller, no MAVLink.

Time grid: control instants t_k = k * delta (s), k = 0..n-1 with n = round(duration_s / delta).
At each t_k the controller sees the exact plant state x_k and returns u_k, which is held over
[t_k, t_k + delta) (zero-order hold). The plant is integrated by ``controller.model.rk4_step``
over ``substeps`` fine steps of delta / substeps per control period; the fine trajectory is kept
(``t_fine``, ``x_fine``) and obstacle clearances are evaluated on it, not only at t_k.

Plant: ``plant_model`` (default: the controller's own ``model``), optionally with S and F scaled
by ``mismatch`` (``QuadModel.scaled``: > 1 a faster velocity loop, < 1 a slower one). The
commanded input reaches the plant unclipped (violations of u_max are counted, not hidden).

Wind (ENU m/s, world frame) — the vehicle's velocity loop regulates the *air-relative*
velocity, so the first-order loop acts on v_b - R(psi)' w:

    v_b_dot = S (v_b - R(psi)' w4) + F u,      w4 = [w_x, w_y, w_z, 0]

i.e. a body-frame acceleration disturbance ``d = -S R(psi)' w4`` (m/s^2) added to v_b_dot.
Under zero input the vehicle therefore ends up drifting with the air: R v_b -> w (the ground
velocity equals the wind). The term R_dot' w that a rotating body frame would add is left
out, as the paper's model leaves out every rotation coupling of the velocity loop. The
disturbance depends on psi, so it is re-evaluated at the start of every fine step (held over
that step, delta / substeps s).

Gusts: a seeded Ornstein-Uhlenbeck (first-order, Dryden-like band-limited) process per world
axis, added to the constant wind, sampled exactly on the fine grid:

    g_{j+1} = a g_j + sigma sqrt(1 - a^2) n_j,   a = exp(-dt / tau),  n_j ~ N(0, 1)

starting from g_0 = 0; ``sigma`` (m/s, per axis) is the stationary standard deviation and
``tau_s`` (s) the correlation time (bandwidth 1 / (2 pi tau) Hz).

Disturbance estimate (``disturbance_estimate=True``): a
``controller.disturbance.DisturbanceObserver`` on the controller's model (time constant
``observer_time_constant_s``) is fed the state at every control instant and the input held
since the previous one; its wind estimate (ENU m/s) goes to ``controller.step(x, t, reference,
wind_enu=w_hat)`` and is kept in ``extra["wind_estimate"]`` (n, 3). The controller must accept
``wind_enu`` (ValueError otherwise).

Errors: position error |p_r - p| (m, 3-D) and yaw error wrap(psi_r - psi) (rad) at the control
instants. ``diverged`` is True when the state becomes non-finite or the position error exceeds
``diverge_m``; the run stops there and the arrays hold the steps done.
"""

from __future__ import annotations

import inspect
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from controller.disturbance import DisturbanceObserver
from controller.frames import wrap_angle
from controller.model import NU, NX, QuadModel, rk4_step, rotation
from controller.obstacles import Obstacle
from controller.reference import Reference

#: Default number of fine plant steps per control period.
DEFAULT_SUBSTEPS = 8
#: Default divergence threshold on the position error (m).
DEFAULT_DIVERGE_M = 10.0
#: Tolerance on |u_i| <= u_max_i when counting violations.
U_MAX_TOL = 1e-9


class Controller(Protocol):
    """What the loop needs from a controller (LbscController, NmpcController)."""

    model: QuadModel

    def step(self, x: np.ndarray, t: float, reference: Reference) -> Any:
        """A record with at least ``u`` (4,); optionally V, margin, solve_ms, fallback, status."""


@dataclass(frozen=True)
class GustModel:
    """Band-limited random gusts: stationary std ``sigma`` (m/s, ENU per axis, 3-vector or
    scalar) and correlation time ``tau_s`` (s)."""

    sigma: float | Sequence[float] = (0.3, 0.3, 0.1)
    tau_s: float = 1.0

    def __post_init__(self) -> None:
        sig = np.broadcast_to(np.asarray(self.sigma, dtype=float), (3,))
        if not np.all(np.isfinite(sig)) or np.any(sig < 0):
            raise ValueError(f"gust sigma must be >= 0 m/s per axis, got {self.sigma!r}")
        if not (math.isfinite(self.tau_s) and self.tau_s > 0):
            raise ValueError(f"gust tau_s must be > 0 s, got {self.tau_s!r}")

    @property
    def sigma_vec(self) -> np.ndarray:
        return np.broadcast_to(np.asarray(self.sigma, dtype=float), (3,)).copy()

    def sample(self, n: int, dt: float, seed: int) -> np.ndarray:
        """Gust velocities (n, 3) (m/s, ENU) at n instants dt (s) apart, g_0 = 0."""
        rng = np.random.default_rng(seed)
        a = math.exp(-dt / self.tau_s)
        scale = self.sigma_vec * math.sqrt(1.0 - a * a)
        noise = rng.standard_normal((max(n - 1, 0), 3))
        out = np.zeros((n, 3))
        for j in range(1, n):
            out[j] = a * out[j - 1] + scale * noise[j - 1]
        return out


def wind_acceleration(x: np.ndarray, wind_enu: np.ndarray, plant: QuadModel) -> np.ndarray:
    """Body-frame acceleration disturbance (4,) (m/s^2, rad/s^2) of a wind ``wind_enu`` (3,)
    (m/s, ENU) on the plant at state ``x``: ``-S R(psi)' [w, 0]``."""
    w4 = np.array([wind_enu[0], wind_enu[1], wind_enu[2], 0.0])
    return -plant.S @ (rotation(float(x[3])).T @ w4)


@dataclass
class SimResult:
    """One closed-loop run. Arrays at the control instants (n rows); ``*_fine`` on the plant
    grid (n * substeps + 1 rows, last row = state at t_n). Metrics: see ``metrics()``."""

    t: np.ndarray  # (n,) s
    x: np.ndarray  # (n, 8) plant state at t_k (before u_k is applied)
    x_ref: np.ndarray  # (n, 8) reference state [eta_r, R(psi_r)' eta_r_dot]
    u: np.ndarray  # (n, 4) commanded input held over [t_k, t_k + delta)
    h: np.ndarray  # (n, 4) auxiliary law h(x_k) (unsaturated), nan if not reported
    V: np.ndarray  # (n,) Lyapunov value at t_k, nan if not reported
    margin: np.ndarray  # (n,) stability-constraint margin g'(u_0 - h), nan if not reported
    solve_ms: np.ndarray  # (n,) the record's solve_ms, else the measured step() wall time (ms)
    fallback: np.ndarray  # (n,) bool
    status: list[str]
    fallback_reason: list[str]
    t_fine: np.ndarray  # (m,) s
    x_fine: np.ndarray  # (m, 8)
    wind_fine: np.ndarray  # (m, 3) total wind (constant + gust) ENU m/s
    u_max: np.ndarray  # (4,) the controller model's bound
    obstacles: tuple[Obstacle, ...] = ()
    delta: float = 0.05
    diverged: bool = False
    diverge_reason: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    # ------------------------------------------------------------------ errors
    @property
    def pos_err(self) -> np.ndarray:
        """(n,) position error |p_r - p| (m)."""
        return np.linalg.norm(self.x_ref[:, 0:3] - self.x[:, 0:3], axis=1)

    @property
    def yaw_err(self) -> np.ndarray:
        """(n,) wrapped yaw error psi_r - psi (rad)."""
        return np.atleast_1d(wrap_angle(self.x_ref[:, 3] - self.x[:, 3]))

    # ------------------------------------------------------------------ metrics
    @property
    def rmse_m(self) -> float:
        e = self.pos_err
        return float(np.sqrt(np.mean(e**2))) if e.size else float("nan")

    @property
    def max_err_m(self) -> float:
        e = self.pos_err
        return float(np.max(e)) if e.size else float("nan")

    @property
    def final_err_m(self) -> float:
        e = self.pos_err
        return float(e[-1]) if e.size else float("nan")

    @property
    def yaw_rmse_rad(self) -> float:
        e = self.yaw_err
        return float(np.sqrt(np.mean(e**2))) if e.size else float("nan")

    @property
    def min_clearance_m(self) -> list[float]:
        """Per obstacle: least distance (m) to its physical surface over the fine trajectory
        (negative = the vehicle's centre was inside)."""
        ok = np.all(np.isfinite(self.x_fine[:, 0:3]), axis=1)
        pts = self.x_fine[ok, 0:3]
        return [float(np.min(ob.clearance(pts))) if len(pts) else float("nan")
                for ob in self.obstacles]

    @property
    def max_abs_u(self) -> np.ndarray:
        return np.max(np.abs(self.u), axis=0) if len(self.u) else np.zeros(NU)

    @property
    def u_max_violations(self) -> int:
        """Steps with any |u_i| > u_max_i + 1e-9."""
        over = np.abs(self.u) > self.u_max[None, :] + U_MAX_TOL
        return int(np.count_nonzero(np.any(over, axis=1)))

    @property
    def fallbacks(self) -> int:
        return int(np.count_nonzero(self.fallback))

    @property
    def solve_ms_median(self) -> float:
        s = self.solve_ms[np.isfinite(self.solve_ms)]
        return float(np.median(s)) if s.size else float("nan")

    @property
    def solve_ms_p99(self) -> float:
        s = self.solve_ms[np.isfinite(self.solve_ms)]
        return float(np.percentile(s, 99)) if s.size else float("nan")

    def metrics(self) -> dict[str, Any]:
        """The metrics as plain JSON-able Python values."""
        return {
            "rmse_m": self.rmse_m,
            "max_err_m": self.max_err_m,
            "final_err_m": self.final_err_m,
            "yaw_rmse_rad": self.yaw_rmse_rad,
            "min_clearance_m": self.min_clearance_m,
            "max_abs_u": [float(v) for v in self.max_abs_u],
            "u_max": [float(v) for v in self.u_max],
            "u_max_violations": self.u_max_violations,
            "fallbacks": self.fallbacks,
            "solve_ms_median": self.solve_ms_median,
            "solve_ms_p99": self.solve_ms_p99,
            "diverged": bool(self.diverged),
        }


def _field(rec: Any, name: str, default: Any) -> Any:
    val = getattr(rec, name, default)
    return default if val is None else val


# ----------------------------------------------------------------------------- set-up


def _initial_state(x0: Sequence[float] | np.ndarray) -> np.ndarray:
    x = np.asarray(x0, dtype=float).copy()
    if x.shape != (NX,) or not np.all(np.isfinite(x)):
        raise ValueError(f"x0 must be a finite 8-vector [x,y,z,psi,u,v,w,r], got {x0!r}")
    return x


def _check_grid(delta: float, duration_s: float, substeps: int) -> int:
    """The substep count as an int, after checking the time grid's arguments."""
    if not (math.isfinite(delta) and delta > 0):
        raise ValueError(f"delta must be a positive sampling period (s), got {delta!r}")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be > 0 s, got {duration_s!r}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    return int(substeps)


def _plant(ctrl_model: QuadModel, plant_model: QuadModel | None,
           mismatch: float | None) -> QuadModel:
    """The plant flown: ``plant_model`` (the controller's model if None), scaled by
    ``mismatch``."""
    plant = ctrl_model if plant_model is None else plant_model
    if mismatch is not None:
        if not (math.isfinite(mismatch) and mismatch > 0):
            raise ValueError(f"mismatch must be a positive scale factor, got {mismatch!r}")
        plant = plant.scaled(float(mismatch))
    return plant


def _wind_grid(wind: Sequence[float] | np.ndarray | None, gust: GustModel | None, m: int,
               dt_fine: float, seed: int) -> tuple[np.ndarray, np.ndarray | None]:
    """The total wind (m, 3) (ENU m/s) on the m fine instants ``dt_fine`` s apart, the
    constant ``wind`` (None: calm) plus the seeded gusts; twice, the second None if it is
    zero throughout (the plant then integrates without a disturbance term)."""
    wind_const = np.zeros(3) if wind is None else np.asarray(wind, dtype=float)
    if wind_const.shape != (3,) or not np.all(np.isfinite(wind_const)):
        raise ValueError(f"wind must be a finite ENU 3-vector (m/s), got {wind!r}")
    wind_fine = np.tile(wind_const, (m, 1))
    if gust is not None:
        wind_fine = wind_fine + gust.sample(m, dt_fine, seed)
    return wind_fine, (wind_fine if bool(np.any(wind_fine != 0.0)) else None)


def _observer(controller: Controller, enabled: bool,
              time_constant_s: float) -> DisturbanceObserver | None:
    """The wind observer on the controller's model if ``enabled`` (the controller's step()
    must take ``wind_enu``), else None."""
    if not enabled:
        return None
    if "wind_enu" not in inspect.signature(controller.step).parameters:
        raise ValueError("disturbance_estimate needs a controller whose step() takes "
                         "wind_enu (ENU m/s)")
    return DisturbanceObserver(controller.model, time_constant_s=time_constant_s)


# ----------------------------------------------------------------------------- the loop


class _Log:
    """What the loop records: per control step (n rows, nan until written) and on the fine
    plant grid (m rows, the first the initial state)."""

    def __init__(self, n: int, m: int, x0: np.ndarray) -> None:
        self.xs = np.full((n, NX), np.nan)
        self.us = np.full((n, NU), np.nan)
        self.hs = np.full((n, NU), np.nan)
        self.Vs = np.full(n, np.nan)
        self.margins = np.full(n, np.nan)
        self.solve = np.full(n, np.nan)
        self.fb = np.zeros(n, dtype=bool)
        self.w_est = np.full((n, 3), np.nan)
        self.status: list[str] = []
        self.reasons: list[str] = []
        self.x_fine = np.full((m, NX), np.nan)
        self.x_fine[0] = x0

    def record(self, k: int, x: np.ndarray, u: np.ndarray, rec: Any, step_ms: float) -> None:
        """Step k's state, input and the controller record's fields (``step_ms``, the measured
        wall time, where the record has no solve_ms)."""
        self.xs[k], self.us[k] = x, u
        self.hs[k] = np.asarray(_field(rec, "h", np.full(NU, np.nan)), dtype=float)
        self.Vs[k] = float(_field(rec, "V", np.nan))
        self.margins[k] = float(_field(rec, "margin", np.nan))
        self.solve[k] = float(_field(rec, "solve_ms", np.nan))
        if not math.isfinite(self.solve[k]):
            self.solve[k] = step_ms
        self.fb[k] = bool(_field(rec, "fallback", False))
        self.status.append(str(_field(rec, "status", "")))
        self.reasons.append(str(_field(rec, "fallback_reason", "")))


def _divergence(x: np.ndarray, p_ref: np.ndarray, t: float, diverge_m: float) -> str:
    """Why the run stops at time t (s) with state x and reference position ``p_ref`` (ENU m),
    or "" if it goes on."""
    err = float(np.linalg.norm(p_ref - x[0:3]))
    if not np.all(np.isfinite(x)):
        return f"non-finite state at t={t:.2f} s"
    if err > diverge_m:
        return f"position error {err:.1f} m > {diverge_m} m at t={t:.2f} s"
    return ""


def _control(controller: Controller, observer: DisturbanceObserver | None, log: _Log, k: int,
             t: float, x: np.ndarray, reference: Reference) -> tuple[np.ndarray, Any, float]:
    """The input (4,), the controller's record at step k and the wall time (ms) the step took
    (the observer's update included; its wind estimate is logged and passed as
    ``wind_enu``)."""
    t_start = time.perf_counter()
    if observer is not None:
        w_hat = observer.update(t, x, log.us[k - 1] if k > 0 else np.zeros(NU))
        log.w_est[k] = w_hat
        rec = controller.step(x.copy(), t, reference, wind_enu=w_hat)
    else:
        rec = controller.step(x.copy(), t, reference)
    step_ms = (time.perf_counter() - t_start) * 1e3
    return np.asarray(rec.u, dtype=float).reshape(NU), rec, step_ms


def _hold(x: np.ndarray, u: np.ndarray, k: int, plant: QuadModel, wind_fine: np.ndarray | None,
          substeps: int, dt_fine: float, x_fine: np.ndarray) -> np.ndarray:
    """The plant integrated over control period k with u held (RK4, ``substeps`` fine steps of
    ``dt_fine`` s; the disturbance of the wind ``wind_fine``, None for none, re-evaluated per
    fine step); each fine state is written to ``x_fine``. Returns the state at the period's
    end."""
    for j in range(substeps):
        i = k * substeps + j
        d = wind_acceleration(x, wind_fine[i], plant) if wind_fine is not None else None
        x = rk4_step(x, u, dt_fine, plant, substeps=1, accel_disturbance=d)
        x_fine[i + 1] = x
    return x


def simulate(
    controller: Controller,
    reference: Reference,
    plant_model: QuadModel | None,
    x0: Sequence[float] | np.ndarray,
    duration_s: float,
    delta: float,
    obstacles: Sequence[Obstacle] = (),
    wind: Sequence[float] | np.ndarray | None = None,
    gust: GustModel | None = None,
    mismatch: float | None = None,
    seed: int = 0,
    substeps: int = DEFAULT_SUBSTEPS,
    diverge_m: float = DEFAULT_DIVERGE_M,
    progress: Callable[[int, int], None] | None = None,
    disturbance_estimate: bool = False,
    observer_time_constant_s: float = 1.5,
) -> SimResult:
    """Fly ``controller`` on the plant for ``duration_s`` seconds (see the module docstring).

    ``plant_model`` None means the controller's ``model``; ``mismatch`` scales the plant's S and
    F; ``wind`` is a constant ENU wind (m/s, 3-vector); ``gust`` adds a seeded OU process
    (``seed``); ``progress(k, n)`` is called after each of the n control steps. ``obstacles``
    are only used for the clearance metrics (give the same ones to the controller yourself).
    """
    substeps = _check_grid(delta, duration_s, substeps)
    x = _initial_state(x0)
    plant = _plant(controller.model, plant_model, mismatch)
    n = max(1, int(round(duration_s / delta)))
    dt_fine = delta / substeps
    m = n * substeps + 1
    wind_fine, moved_by_wind = _wind_grid(wind, gust, m, dt_fine, seed)
    observer = _observer(controller, disturbance_estimate, observer_time_constant_s)

    if hasattr(controller, "reset"):
        controller.reset()
    ts = np.arange(n) * delta
    x_ref_all = reference.sample_many(ts).states()

    log = _Log(n, m, x)
    reason = ""
    done = 0
    for k in range(n):
        t = float(ts[k])
        reason = _divergence(x, x_ref_all[k, 0:3], t, diverge_m)
        if reason:
            break
        u, rec, step_ms = _control(controller, observer, log, k, t, x, reference)
        log.record(k, x, u, rec, step_ms)
        x = _hold(x, u, k, plant, moved_by_wind, substeps, dt_fine, log.x_fine)
        done = k + 1
        if progress is not None:
            progress(done, n)
    if not reason and not np.all(np.isfinite(x)):  # the loop ran to its end
        reason = f"non-finite state at t={n * delta:.2f} s"

    m_done = done * substeps + 1
    return SimResult(
        t=ts[:done],
        x=log.xs[:done],
        x_ref=x_ref_all[:done],
        u=log.us[:done],
        h=log.hs[:done],
        V=log.Vs[:done],
        margin=log.margins[:done],
        solve_ms=log.solve[:done],
        fallback=log.fb[:done],
        status=log.status,
        fallback_reason=log.reasons,
        t_fine=np.arange(m_done) * dt_fine,
        x_fine=log.x_fine[:m_done],
        wind_fine=wind_fine[:m_done],
        u_max=np.asarray(controller.model.u_max, dtype=float).copy(),
        obstacles=tuple(obstacles),
        delta=float(delta),
        diverged=bool(reason),
        diverge_reason=reason,
        extra={"plant": plant, "substeps": substeps, "seed": seed,
               **({"wind_estimate": log.w_est[:done]} if observer is not None else {})},
    )
