"""Reference timing: the mission's reference is flown at a governed clock s, not at t.

The tracking loop (:mod:`gcs.engine.tracking`) samples the mission's reference eta_r at the
reference time s, which advances at a rate sdot per second of (nominal) vehicle time t (t = 0 at
the OFFBOARD start, a pause excluded):

    sdot(t) = ramp(t - t_ramp) * g(t),      s(0) = 0.

* **Start ramp** ``ramp(tau)`` = 3 x^2 - 2 x^3 with x = tau / T (``[plan] start_ramp_s`` = T;
  1 for tau >= T; T = 0: no ramp): sdot rises from 0 to 1 with zero slope at both ends (C1), so
  the reference velocity eta_r_dot(s) sdot starts at 0 and the reference acceleration
  eta_r_ddot sdot^2 + eta_r_dot sddot has no step: no velocity step at the start, which no
  vehicle can follow. Over the ramp s gains T/2 less than t (T x^3 - T x^4 / 2 at x <= 1).
  After a pause the ramp starts again from 0 (the vehicle resumes from a hover).
* **Progress governor** g in [r_min, 1] (``[plan] governor``): when the vehicle falls behind the
  reference waits for it. Its target is

      g* = min(g_err(e), g_fly),
      g_err(e) = 1 - (1 - r_min) clip((e - e0) / (e1 - e0), 0, 1),

  e = |p_r(s) - p| the current tracking error (m; the error the abort limit is checked on), e0,
  e1 the ``governor_error_start``/``governor_error_full`` fractions of
  ``safety.max_tracking_error``; g_fly the largest rate in [0, 1] at which the model can fly the
  reference in steady state against the estimated wind w (none known: calm): per axis
  ``|(-F^-1 S (g R(psi_r)' eta_r_dot - R(psi_r)' [w, 0]))_i| <= AIRSPEED_MARGIN u_max_i``
  (r_min if no rate in [0, 1] satisfies every axis). g moves toward max(g*, r_min) by at most
  ``governor_slew`` per second (no chattering), and never below r_min > 0: the reference always
  progresses, so a vehicle that does not follow still reaches the tracking-error abort (which
  stays on the distance to the governed reference point) in bounded time. While the reference runs
  into an obstacle (within its safety radius r_s + e1 of its centre, approaching it) g_err is 1:
  the potential field holds the vehicle off that reference on purpose, and waiting would keep
  the reference inside the obstacle longer (measured: the calm paper mission's RMSE rose
  0.43 -> 0.54 m and 6 s were lost when it waited there); g_fly still acts, and once the
  reference leaves the obstacle the governor waits for the vehicle coming round (measured
  under wind, gusts, loss and latency: not waiting inside r_s either, 1 of 6 runs aborted at
  1.51 m; waiting there, 7 of 7 completed).

Deterministic and causal: :meth:`ProgressGovernor.advance` integrates s exactly over the
interval since the previous state with the rate decided at that state (g held, ramp exact), then
decides the next g from the error at the new s. :class:`GovernedReference` is the reference as
a function of nominal time over the NMPC's horizon: from (t, s, g) it samples eta_r at
s(t + tau) with g held and the ramp exact, and scales the derivatives (eta_r_dot sdot,
eta_r_ddot sdot^2 + eta_r_dot sddot), so the predicted reference is what will be asked, and
the delay compensation's t + d maps to s advanced over d at the current rate.

Frames/units: ENU m, rad; s, t in seconds; rates dimensionless (s per s).
"""

from __future__ import annotations

import math

import numpy as np

from controller.model import QuadModel, rotation
from controller.obstacles import Obstacle
from controller.reference import RefBatch, Reference, RefSample
from gcs.mission import GovernorMeasure, TimingSpec

#: g_fly keeps the steady-state command within this fraction of u_max (the rest is the
#: feedback's room to correct errors).
AIRSPEED_MARGIN = 0.9


def ramp(tau: np.ndarray | float, T: float) -> np.ndarray:
    """The start ramp's rate factor at ``tau`` s after its start: smoothstep 3x^2 - 2x^3,
    x = tau / T clipped to [0, 1] (``T`` <= 0: 1 everywhere)."""
    tau = np.asarray(tau, dtype=float)
    if T <= 0.0:
        return np.ones_like(tau)
    x = np.clip(tau / T, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def ramp_rate(tau: np.ndarray | float, T: float) -> np.ndarray:
    """d ramp / d tau (1/s): 6 x (1 - x) / T inside the ramp, 0 outside."""
    tau = np.asarray(tau, dtype=float)
    if T <= 0.0:
        return np.zeros_like(tau)
    x = np.clip(tau / T, 0.0, 1.0)
    return 6.0 * x * (1.0 - x) / T


def ramp_integral(tau: np.ndarray | float, T: float) -> np.ndarray:
    """Integral of the ramp over [0, tau] (s): T (x^3 - x^4 / 2) for x = tau / T <= 1,
    tau - T / 2 beyond (0 for tau <= 0)."""
    tau = np.asarray(tau, dtype=float)
    if T <= 0.0:
        return np.maximum(tau, 0.0)
    x = np.clip(tau / T, 0.0, 1.0)
    inside = T * (x**3 - 0.5 * x**4)
    return np.where(tau > T, tau - 0.5 * T, inside)


def behind_m(sample: RefSample, p: np.ndarray, measure: GovernorMeasure | str) -> float:
    """How far the vehicle at ``p`` (3,) ENU m is behind the reference point ``sample`` (m):
    ``"error"``: the tracking error |p_r - p|; ``"lag"``: the along-path lag
    max(0, (p_r - p) . t_r), t_r the unit reference velocity (0 when the reference is still,
    |eta_r_dot| < 1e-3 m/s: no progress to wait for)."""
    d = np.asarray(sample.eta[0:3], dtype=float) - np.asarray(p, dtype=float)[0:3]
    if measure == GovernorMeasure.ERROR:
        return float(np.linalg.norm(d))
    v = np.asarray(sample.eta_dot[0:3], dtype=float)
    speed = float(np.linalg.norm(v))
    if speed < 1e-3:
        return 0.0
    return max(0.0, float(d @ v) / speed)


def error_rate(e: float, timing: TimingSpec) -> float:
    """g_err(e): 1 up to ``error_start_m``, linear down to ``min_rate`` at ``error_full_m``,
    ``min_rate`` beyond (monotone non-increasing in the error ``e``, m)."""
    e0, e1, r_min = timing.error_start_m, timing.error_full_m, timing.min_rate
    frac = min(1.0, max(0.0, (float(e) - e0) / (e1 - e0)))
    return 1.0 - (1.0 - r_min) * frac


def flyable_rate(
    model: QuadModel, sample: RefSample, wind_enu: np.ndarray | None,
    margin: float = AIRSPEED_MARGIN,
) -> float:
    """g_fly: the largest g in [0, 1] with the steady-state input of the reference at rate g,
    u = -F^-1 S (g v_r - w_b) (v_r = R(psi_r)' eta_r_dot, w_b = R(psi_r)' [w, 0]), within
    ``margin`` u_max on every axis; 0 if no g in [0, 1] does it (the wind alone is too much)."""
    R = rotation(float(sample.eta[3]))
    K = -np.linalg.solve(model.F, model.S)
    a = K @ (R.T @ np.asarray(sample.eta_dot, dtype=float))
    w4 = np.zeros(4)
    if wind_enu is not None:
        w4[0:3] = np.asarray(wind_enu, dtype=float).reshape(3)
    b = K @ (R.T @ w4)
    lim = margin * np.asarray(model.u_max, dtype=float)
    lo, hi = 0.0, 1.0
    for ai, bi, li in zip(a, b, lim, strict=True):
        # |g ai - bi| <= li  <=>  bi - li <= g ai <= bi + li
        if abs(ai) < 1e-12:
            if abs(bi) > li:
                return 0.0
            continue
        g1, g2 = (bi - li) / ai, (bi + li) / ai
        lo, hi = max(lo, min(g1, g2)), min(hi, max(g1, g2))
    return hi if hi >= lo else 0.0


class ProgressGovernor:
    """The reference clock s of one tracking run (see the module docstring).

    Call :meth:`advance` once per measured state (nominal vehicle time t, s), then
    :meth:`update` with the tracking error at the new s; :meth:`reference` gives the governed
    reference over the horizon. :meth:`restart_ramp` after a pause."""

    def __init__(
        self, timing: TimingSpec, model: QuadModel | None = None, t0: float = 0.0,
        obstacles: list[Obstacle] | None = None,
    ) -> None:
        """``model``: for g_fly (None: the error governor only). ``t0``: nominal time of s = 0.
        ``obstacles``: where g_err does not act (:meth:`near_obstacle`)."""
        self.timing = timing
        self.model = model
        self.obstacles = list(obstacles or [])
        self.s = 0.0
        self.g = 1.0
        self.t = float(t0)
        self.t_ramp = float(t0)
        self.g_target = 1.0
        self._t_decided: float | None = None

    @property
    def rate(self) -> float:
        """sdot now: ramp x g (s of reference per s of vehicle time)."""
        return float(ramp(self.t - self.t_ramp, self.timing.start_ramp_s)) * self.g

    @property
    def time_lost_s(self) -> float:
        """Nominal time elapsed minus reference time reached (s): the ramp's T/2 and the
        governor's waits."""
        return self.t - self.s

    def advance(self, t: float) -> float:
        """Move s to nominal time ``t`` (s; not before the previous): exact with g held and the
        ramp's integral. Returns s."""
        t = max(float(t), self.t)
        T = self.timing.start_ramp_s
        ds = float(ramp_integral(t - self.t_ramp, T) - ramp_integral(self.t - self.t_ramp, T))
        self.s += self.g * ds
        self.t = t
        return self.s

    def update(
        self, error_m: float, sample: RefSample | None = None, wind_enu: np.ndarray | None = None,
    ) -> float:
        """Decide g at the state :meth:`advance` moved to: target min(g_err(error_m),
        g_fly(sample, wind_enu)) (governor on; else 1; ``sample``: the base reference at s,
        None: no g_fly), floored at r_min, approached by at most ``slew_per_s`` dt (dt: nominal
        time since the previous decision; 0 at the first). Returns g."""
        tm = self.timing
        dt = 0.0 if self._t_decided is None else self.t - self._t_decided
        self._t_decided = self.t
        if not tm.governor:
            self.g = self.g_target = 1.0
            return self.g
        target = error_rate(error_m, tm) if math.isfinite(error_m) else tm.min_rate
        if sample is not None and self.entering_obstacle(sample):
            target = 1.0
        if self.model is not None and sample is not None:
            target = min(target, flyable_rate(self.model, sample, wind_enu))
        target = max(tm.min_rate, min(1.0, target))
        self.g_target = target
        step = tm.slew_per_s * max(0.0, dt)
        self.g = max(tm.min_rate, min(1.0, self.g + max(-step, min(step, target - self.g))))
        return self.g

    def entering_obstacle(self, sample: RefSample) -> bool:
        """The reference point within an obstacle's safety radius plus ``error_full_m`` of its
        centre c and approaching it ((p_r - c) . eta_r_dot < 0): there the potential field
        holds the vehicle off a reference that runs into the obstacle, on purpose, and waiting
        would only keep the reference inside longer, so g_err does not slow it (g_fly still
        does). Once the reference leaves (moves away from c) the governor waits again for the
        vehicle coming round."""
        p = np.asarray(sample.eta[0:3], dtype=float)
        v = np.asarray(sample.eta_dot[0:3], dtype=float)
        for o in self.obstacles:
            d = p - np.asarray(o.center, dtype=float)
            if float(np.linalg.norm(d)) < o.safety_radius + self.timing.error_full_m and float(
                d @ v
            ) < 0.0:
                return True
        return False

    def restart_ramp(self) -> None:
        """The rate rises from 0 again from now (after a pause)."""
        self.t_ramp = self.t

    def reference(self, base: Reference) -> GovernedReference:
        """``base`` as a function of nominal time from now on (g held, the ramp exact)."""
        return GovernedReference(base, self.t, self.s, self.g, self.t_ramp,
                                 self.timing.start_ramp_s)


class GovernedReference(Reference):
    """eta_r(s(t)) for nominal times t: s(t) = s0 + g (I(t - t_ramp) - I(t0 - t_ramp)), I the
    ramp's integral; derivatives by the chain rule (see the module docstring)."""

    def __init__(
        self, base: Reference, t0: float, s0: float, g: float, t_ramp: float, ramp_s: float
    ) -> None:
        self.base = base
        self.t0, self.s0, self.g = float(t0), float(s0), float(g)
        self.t_ramp, self.ramp_s = float(t_ramp), float(ramp_s)
        self.duration = base.duration
        self._i0 = float(ramp_integral(self.t0 - self.t_ramp, self.ramp_s))

    def s_at(self, ts: np.ndarray) -> np.ndarray:
        """Reference time s at nominal times ``ts`` (s)."""
        ts = np.asarray(ts, dtype=float)
        return self.s0 + self.g * (ramp_integral(ts - self.t_ramp, self.ramp_s) - self._i0)

    def sample_many(self, ts: np.ndarray) -> RefBatch:
        """The governed reference at nominal times ``ts`` (s, (n,))."""
        ts = np.asarray(ts, dtype=float).reshape(-1)
        tau = ts - self.t_ramp
        sdot = self.g * ramp(tau, self.ramp_s)
        sddot = self.g * ramp_rate(tau, self.ramp_s)
        b = self.base.sample_many(self.s_at(ts))
        eta_dot = b.eta_dot * sdot[:, None]
        eta_ddot = b.eta_ddot * (sdot * sdot)[:, None] + b.eta_dot * sddot[:, None]
        return RefBatch(ts, b.eta, eta_dot, eta_ddot)
