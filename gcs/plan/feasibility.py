"""Can the vehicle follow the reference? Demands of the reference against the vehicle's limits.

Sampled densely over the tracking time (paper frame: ENU world, FLU body, yaw-only rotation):

* body velocity per axis for the yaw mode, v_r = R(psi_r)' eta_r_dot (forward, left, up m/s;
  yaw rate rad/s), against the steady-state reach of the velocity loops under the input box:
  with v_dot = S v + F u = 0 a constant input gives v = G u, G = -S^-1 F, so the largest
  |v_i| over |u_j| <= u_max_j is sum_j |G_ij| u_max_j (u_max_i itself for the default
  unit-gain loops; unbounded if S is singular, i.e. an integrating loop);
* the input that keeps the vehicle on the reference at zero error: the auxiliary law h(x) at
  x = x_r (``controller.lyapunov.auxiliary_law``), which reduces to the feed-forward
  u_ff = F^-1 (v_r_dot - S v_r) with v_r_dot = R' eta_r_ddot + (d/dt R') eta_r_dot,
  against u_max per axis.

Verdict per quantity (ratio = worst |value| / limit): ``ok`` (<= 1), ``warning`` (> 1: the
vehicle saturates and lags the reference there), ``refused`` (not finite, or more than
:data:`REFUSE_FACTOR` times the limit: the reference cannot be flown at all, e.g. a look-at
point on the path itself whose heading turns at tens of rad/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.model import QuadModel
from controller.reference import Reference

#: A demand more than this many times the vehicle's limit is refused outright.
REFUSE_FACTOR = 3.0
#: Sampling step (s) of the reference; at most :data:`MAX_SAMPLES` samples.
SAMPLE_DT_S = 0.005
MAX_SAMPLES = 200_001

AXES = ("forward", "left", "up", "yaw")


@dataclass(frozen=True)
class Demand:
    """The worst demand of one ``quantity`` (e.g. "forward speed", "input u_psi"): ``peak``
    |value| (``unit``; nan/inf if not finite) at reference time ``t`` (s), against ``limit``."""

    quantity: str
    unit: str
    peak: float
    t: float
    limit: float

    @property
    def ratio(self) -> float:
        """peak / limit (inf if not finite; 0 for an unbounded limit)."""
        if not math.isfinite(self.peak):
            return math.inf
        return 0.0 if math.isinf(self.limit) else self.peak / self.limit

    @property
    def verdict(self) -> str:
        """``ok`` | ``warning`` | ``refused`` (module docstring)."""
        r = self.ratio
        if not math.isfinite(r) or r > REFUSE_FACTOR:
            return "refused"
        return "warning" if r > 1.0 + 1e-9 else "ok"

    def describe(self) -> str:
        """One line: the worst value, when, the limit and the ratio."""
        lim = "unbounded" if math.isinf(self.limit) else f"{self.limit:.3g} {self.unit}"
        val = f"{self.peak:.3g} {self.unit}" if math.isfinite(self.peak) else "not finite"
        ratio = "" if math.isinf(self.limit) else f", {self.ratio:.2f}x"
        return f"{self.quantity} peak {val} at t = {self.t:.2f} s (limit {lim}{ratio})"


@dataclass(frozen=True)
class Feasibility:
    """All demands over reference times [``t0``, ``t1``] (s), sampled every ``dt`` s."""

    demands: tuple[Demand, ...]
    t0: float
    t1: float
    dt: float

    @property
    def refused(self) -> list[Demand]:
        return [d for d in self.demands if d.verdict == "refused"]

    @property
    def warnings(self) -> list[Demand]:
        return [d for d in self.demands if d.verdict == "warning"]


def speed_limits(model: QuadModel) -> np.ndarray:
    """Largest steady-state |v_i| (m/s, m/s, m/s, rad/s) reachable under |u| <= u_max: row sums
    of |-S^-1 F| weighted by u_max; inf on every axis if S is singular."""
    S = np.asarray(model.S, dtype=float)
    if abs(np.linalg.det(S)) < 1e-12:
        return np.full(4, np.inf)
    G = -np.linalg.solve(S, model.F)
    return np.abs(G) @ np.asarray(model.u_max, dtype=float)


def body_velocity_and_input(
    eta: np.ndarray, eta_dot: np.ndarray, eta_ddot: np.ndarray, model: QuadModel
) -> tuple[np.ndarray, np.ndarray]:
    """(v_r, u_ff), each (n, 4): the reference's body velocity R(psi_r)' eta_r_dot and the
    zero-error input F^-1 (v_r_dot - S v_r), from reference rows eta, eta_dot, eta_ddot."""
    c, s = np.cos(eta[:, 3]), np.sin(eta[:, 3])
    ed, edd = eta_dot, eta_ddot
    r = ed[:, 3]
    v = np.column_stack(
        [c * ed[:, 0] + s * ed[:, 1], -s * ed[:, 0] + c * ed[:, 1], ed[:, 2], r]
    )
    v_dot = np.column_stack(
        [
            c * edd[:, 0] + s * edd[:, 1] + r * v[:, 1],
            -s * edd[:, 0] + c * edd[:, 1] - r * v[:, 0],
            edd[:, 2],
            edd[:, 3],
        ]
    )
    S = np.asarray(model.S, dtype=float)
    u = (v_dot - v @ S.T) @ np.asarray(model.F_inv, dtype=float).T
    return v, u


def _peak(values: np.ndarray, ts: np.ndarray) -> tuple[float, float]:
    bad = ~np.isfinite(values)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        return math.inf, float(ts[i])
    i = int(np.argmax(np.abs(values)))
    peak = float(abs(values[i]))
    return (peak if peak > 1e-12 else 0.0), float(ts[i])


def reference_feasibility(
    reference: Reference, model: QuadModel, t0: float, t1: float
) -> Feasibility:
    """Demands of ``reference`` over [t0, t1] (s) against ``model`` (module docstring)."""
    n = int(min(MAX_SAMPLES, max(2, math.ceil((t1 - t0) / SAMPLE_DT_S) + 1)))
    ts = np.linspace(t0, t1, n)
    with np.errstate(all="ignore"):
        b = reference.sample_many(ts)
        v, u = body_velocity_and_input(b.eta, b.eta_dot, b.eta_ddot, model)
    vlim = speed_limits(model)
    u_max = np.asarray(model.u_max, dtype=float)
    names_v = ("forward speed", "left speed", "up speed", "yaw rate")
    names_u = ("input u_x (forward)", "input u_y (left)", "input u_z (up)", "input u_psi (yaw)")
    units = ("m/s", "m/s", "m/s", "rad/s")
    demands: list[Demand] = []
    for i in range(4):
        pk, t = _peak(v[:, i], ts)
        demands.append(Demand(names_v[i], units[i], pk, t, float(vlim[i])))
    for i in range(4):
        pk, t = _peak(u[:, i], ts)
        demands.append(Demand(names_u[i], units[i], pk, t, float(u_max[i])))
    return Feasibility(tuple(demands), float(t0), float(t1), float(ts[1] - ts[0]))
