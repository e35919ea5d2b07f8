"""The LBSC-only controller: u = saturate(h(x), u_max), the paper's auxiliary law on its own.

Same ``step(x, t, reference) -> StepRecord`` interface as ``NmpcController`` so studies and the
runner can swap the two. Frames and units as in ``controller.lyapunov`` (paper frame ENU/FLU).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np

from controller.lyapunov import (
    LbscGains,
    auxiliary_law,
    constraint_gradient,
    lyapunov_value,
    saturate,
)
from controller.model import NU, NX, QuadModel
from controller.reference import RefBatch, Reference
from controller.step import LawConstants, StepRecord, auxiliary_terms, lbsc_rollout


class LbscController:
    """Saturated Lyapunov backstepping law. ``predicted_states`` is the closed-loop rollout of
    the same law over ``horizon_steps`` steps of ``delta`` s (for display only)."""

    def __init__(
        self, model: QuadModel, gains: LbscGains | None = None, horizon_steps: int = 20,
        delta: float = 0.05,
    ) -> None:
        if horizon_steps < 1:
            raise ValueError(f"horizon_steps must be >= 1, got {horizon_steps}")
        if not (math.isfinite(delta) and delta > 0):
            raise ValueError(f"delta must be > 0 s, got {delta!r}")
        self.model = model
        self.gains = gains or LbscGains()
        self.horizon_steps = int(horizon_steps)
        self.delta = float(delta)

    def reset(self) -> None:
        """Stateless: nothing to forget."""

    def step(
        self, x: np.ndarray, t: float, reference: Reference, ref_batch: RefBatch | None = None,
        wind_enu: np.ndarray | Sequence[float] | None = None,
    ) -> StepRecord:
        """u = saturate(h(x)) at the measured state x (8,) and time t (s). Same optional
        parameters as ``NmpcController.step``: ``ref_batch`` (the reference sampled by the
        caller at t, t + delta, ...; only its first row is used) and ``wind_enu`` ((3,) ENU
        m/s, a known wind: h compensates it, ``controller.step.auxiliary_terms``)."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (NX,):
            raise ValueError(f"state must have 8 entries [x, y, z, psi, u, v, w, r], got {x.shape}")
        n = self.horizon_steps
        if not (np.all(np.isfinite(x)) and math.isfinite(t)):
            nan = float("nan")
            return StepRecord(
                t=float(t), u=np.zeros(NU), h=np.full(NU, nan), h_saturated=False,
                status="rejected", iterations=0, solve_ms=0.0, cost=nan, V=nan, margin=nan,
                fallback=True, fallback_reason="non-finite state",
                predicted_states=np.full((n + 1, NX), nan), predicted_inputs=np.zeros((n, NU)),
            )
        wind = None if wind_enu is None else np.asarray(wind_enu, dtype=float).reshape(-1)
        if wind is not None and (wind.shape != (3,) or not np.all(np.isfinite(wind))):
            raise ValueError(f"wind_enu must be 3 finite numbers (ENU m/s), got {wind_enu!r}")
        if wind is not None and not np.any(wind):
            wind = None
        t0 = time.perf_counter()
        if ref_batch is not None:
            if abs(float(ref_batch.t[0]) - t) > 1e-9 * max(1.0, abs(t)):
                raise ValueError(f"ref_batch starts at {float(ref_batch.t[0]):.6f} s, not t = {t}")
            ref = ref_batch[0]
        else:
            ref = reference.sample(t)
        if wind is None:
            h = auxiliary_law(x, ref, self.model, self.gains)
        else:
            h, _, _ = auxiliary_terms(x, ref.eta, ref.eta_dot, ref.eta_ddot,
                                      LawConstants.of(self.model, self.gains), wind)
        u = saturate(h, self.model.u_max)
        solve_ms = (time.perf_counter() - t0) * 1e3
        g = constraint_gradient(x, ref, self.model, self.gains)
        states, inputs = lbsc_rollout(x, t, reference, self.model, self.gains, n, self.delta,
                                      wind_enu=wind)
        return StepRecord(
            t=float(t), u=u, h=h, h_saturated=bool(np.any(np.abs(h) > self.model.u_max)),
            status="lbsc", iterations=0, solve_ms=solve_ms, cost=float("nan"),
            V=lyapunov_value(x, ref, self.gains), margin=float(g @ (u - h)), fallback=False,
            fallback_reason="", predicted_states=states, predicted_inputs=inputs,
        )
