"""Wind (velocity-disturbance) observer on the residual of the paper's model. Pure numpy (no
SciPy: the station imports this at start-up, and ``scipy.linalg`` alone costs 0.3 s there).

Model with a wind w (ENU m/s, world frame), as ``controller.simulate.wind_acceleration``: the
velocity loop regulates the air-relative velocity,

    v_b' = S (v_b - R(psi)' w4) + F u,      w4 = [w_x, w_y, w_z, 0].

Over one telemetry interval of length dt with u and w held, the exact solution is

    v_b(t + dt) = Phi v_b(t) + (Phi - I) S^-1 F u + (I - Phi) R' w4,   Phi = expm(S dt),

so the one-step residual of the model run with the current estimate w_hat,
r = v_meas(t + dt) - v_pred(t + dt | w_hat), equals (I - Phi) R'(w4 - w_hat4): the residual
says how wrong the estimate is. Each update moves the estimate towards the wind the residual
implies by the fraction 1 - exp(-dt / T):

    w_inst = w_hat + [R (I - Phi)^-1 r]_xyz,    w_hat <- w_hat + (1 - exp(-dt/T)) (w_inst - w_hat)

i.e. for a constant wind and an exact model the estimation error decays as exp(-t / T) — T is
the observer's **time constant** (``time_constant_s``, default 1.5 s: slow enough to average
out telemetry noise, fast against the drift of a wind) whatever the telemetry rate, and
dropped samples (a longer dt) are handled exactly. It absorbs anything the model does not
explain and that varies slowly against T: wind, and a steady model error (gain, bias).

Robustness: a sample with non-finite values, dt <= 0, dt < ``min_dt`` or dt > ``max_dt`` (a
telemetry gap) updates nothing (the next sample restarts the prediction); each innovation
w_inst - w_hat is clipped to ``innovation_max`` (an outlier moves the estimate by at most
that times the update fraction) and the estimate to |w_hat| <= ``w_max`` (m/s): the output is
always finite and bounded. Frames: ENU world, FLU body (yaw rotation only), as the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controller.model import NU, NX, QuadModel, rotation


def expm(a: np.ndarray) -> np.ndarray:
    """The matrix exponential of a small square matrix ``a`` by scaling and squaring: a
    Taylor series of ``a / 2**s`` (norm <= 0.5, terms to 1e-17 of the sum) squared ``s``
    times. Agrees with ``scipy.linalg.expm`` to ~1e-14 relative for the observer's 4x4
    ``S dt`` (tests/controller/test_disturbance.py)."""
    a = np.asarray(a, dtype=float)
    norm = float(np.max(np.sum(np.abs(a), axis=1))) if a.size else 0.0
    s = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    x = a / (2.0**s)
    term = np.eye(a.shape[0])
    out = term.copy()
    for k in range(1, 30):
        term = term @ x / k
        out = out + term
        if float(np.max(np.abs(term))) <= 1e-17 * float(np.max(np.abs(out))):
            break
    for _ in range(s):
        out = out @ out
    return out


@dataclass
class DisturbanceObserver:
    """Estimate of a slowly varying wind (ENU m/s) from the states and the inputs applied.

    Call :meth:`update` with every new measured state ``x`` (8,) at time ``t`` (s) and the
    input ``u`` (4,) that was applied since the previous call; it returns the estimate (3,).
    """

    model: QuadModel
    time_constant_s: float = 1.5
    w_max: float = 5.0
    innovation_max: float = 3.0
    min_dt: float = 1e-3
    max_dt: float = 0.5
    w_hat: np.ndarray = field(default_factory=lambda: np.zeros(3))
    _last: tuple[float, np.ndarray] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        for name in ("time_constant_s", "w_max", "innovation_max", "min_dt", "max_dt"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if self.min_dt >= self.max_dt:
            raise ValueError("min_dt must be < max_dt")
        self._S = np.asarray(self.model.S, float)
        self._SinvF = np.linalg.solve(self._S, np.asarray(self.model.F, float))
        self._phi_cache: tuple[float, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
        self.w_hat = np.asarray(self.w_hat, float).reshape(3).copy()

    @property
    def estimate(self) -> np.ndarray:
        """The current wind estimate (3,), ENU m/s."""
        return self.w_hat.copy()

    def reset(self, w0: np.ndarray | None = None) -> None:
        """Forget the history; start from ``w0`` (default 0)."""
        self.w_hat = np.zeros(3) if w0 is None else self._bounded(np.asarray(w0, float))
        self._last = None

    def _bounded(self, w: np.ndarray) -> np.ndarray:
        n = float(np.linalg.norm(w))
        return w * (self.w_max / n) if n > self.w_max else w

    def predict(self, v_b: np.ndarray, psi: float, u: np.ndarray, dt: float,
                w_enu: np.ndarray | None = None) -> np.ndarray:
        """Body velocities (4,) dt s after ``v_b`` (4,) at heading ``psi`` (rad, held) under
        input ``u`` and wind ``w_enu`` (default: the estimate): the exact solution above."""
        w = self.w_hat if w_enu is None else np.asarray(w_enu, float)
        Phi, phi_sinvf, eye_phi = self._transition(dt)
        w4_b = rotation(float(psi)).T @ np.array([w[0], w[1], w[2], 0.0])
        return Phi @ v_b + phi_sinvf @ u + eye_phi @ w4_b

    def _transition(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``Phi = expm(S dt)``, ``(Phi - I) S^-1 F`` and ``I - Phi`` for an interval of
        ``dt`` s, kept for the last ``dt`` seen: an update's prediction and correction share
        them, and at a steady telemetry rate about every other update finds its ``dt`` (the
        same float) kept (the same arrays, so the same floats, as computing them anew)."""
        cached = self._phi_cache
        if cached is not None and cached[0] == dt:
            return cached[1]
        Phi = expm(self._S * dt)
        eye = np.eye(NU)
        out = (Phi, (Phi - eye) @ self._SinvF, eye - Phi)
        self._phi_cache = (dt, out)
        return out

    def update(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """New measurement ``x`` (8,) at ``t`` (s); ``u`` (4,) applied since the last one."""
        x = np.asarray(x, float).reshape(-1)
        u = np.asarray(u, float).reshape(-1)
        if x.shape != (NX,) or u.shape != (NU,) or not (
                math.isfinite(t) and np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
            return self.estimate
        last, self._last = self._last, (float(t), x.copy())
        if last is None:
            return self.estimate
        t0, x0 = last
        dt = float(t) - t0
        if not (self.min_dt <= dt <= self.max_dt):
            return self.estimate
        # the wind is rotated into the body frame at the interval's mid heading
        psi_mid = float(x0[3]) + 0.5 * math.remainder(float(x[3] - x0[3]), 2 * math.pi)
        r = x[4:8] - self.predict(x0[4:8], psi_mid, u, dt)
        corr_b = np.linalg.solve(self._transition(dt)[2], r)
        corr = (rotation(psi_mid) @ corr_b)[0:3]
        n = float(np.linalg.norm(corr))
        if n > self.innovation_max:
            corr = corr * (self.innovation_max / n)
        alpha = 1.0 - math.exp(-dt / self.time_constant_s)
        self.w_hat = self._bounded(self.w_hat + alpha * corr)
        return self.estimate
