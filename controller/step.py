"""What every controller step returns, and the auxiliary-law rollout shared by the controllers.

``StepRecord`` is the record of ``NmpcController.step`` and ``LbscController.step``;
``lbsc_rollout`` is the closed-loop prediction under saturate(h(x)) (the NMPC's cold warm start
and fallback prediction, the LBSC controller's display horizon). Paper frame (ENU world, FLU
body), SI units. Lives below ``controller.nmpc`` and ``controller.lbsc`` so neither imports
the other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from controller.frames import wrap_angle
from controller.lyapunov import LbscGains, auxiliary_law, saturate
from controller.model import QuadModel, dynamics, rk4_step, rotation
from controller.reference import Reference


class ConstraintMode(StrEnum):
    """What a step imposed of the stability constraint (1d) (``controller.nmpc_config``)."""

    #: (1d) as in the paper
    ENFORCED = "enforced"
    #: dropped for this step: obstacle avoidance is active
    RELEASED = "released"
    #: right-hand side lowered to ``relax_fraction`` of the box's best decrease
    RELAXED = "relaxed"
    #: ``stability_constraint=False``, or no problem solved
    OFF = "off"


@dataclass
class StepRecord:
    """One controller step. ``u`` (4,) is what to send (|u_i| <= u_max_i always); ``h`` the
    unsaturated auxiliary law; ``margin`` = z2' R F (u - h) (>= 0: constraint (1d) holds);
    ``V`` the Lyapunov value at the measured state; ``solve_ms`` the solver's wall time;
    ``iterations`` IPOPT iterations or, for the fast path, HPIPM interior-point iterations;
    ``predicted_states`` (N+1, 8) starting at the measured state and ``predicted_inputs`` (N, 4);
    ``constraint`` what the step imposed of (1d) (:class:`ConstraintMode`; ``margin`` is
    negative on a relaxed step); ``guarded``: a fleet's separation guard changed ``u`` after
    the step (``gcs.fleet.board``)."""

    t: float
    u: np.ndarray
    h: np.ndarray
    h_saturated: bool
    status: str
    iterations: int
    solve_ms: float
    cost: float
    V: float
    margin: float
    fallback: bool
    fallback_reason: str
    predicted_states: np.ndarray
    predicted_inputs: np.ndarray
    constraint: ConstraintMode = ConstraintMode.OFF
    guarded: bool = False


@dataclass(frozen=True)
class LawConstants:
    """Matrices of the auxiliary law computed once per controller, as nested tuples of floats
    (row-major) for scalar arithmetic: -F^-1 S, F^-1, F^-1 S, F', and the gains."""

    neg_finv_s: tuple[tuple[float, ...], ...]
    finv: tuple[tuple[float, ...], ...]
    finv_s: tuple[tuple[float, ...], ...]
    f_t: tuple[tuple[float, ...], ...]
    alpha1: float
    alpha2: float

    @classmethod
    def of(cls, model: QuadModel, gains: LbscGains) -> LawConstants:
        finv = model.F_inv

        def rows(m: np.ndarray) -> tuple[tuple[float, ...], ...]:
            return tuple(tuple(float(v) for v in row) for row in np.asarray(m, dtype=float))

        return cls(rows(-finv @ model.S), rows(finv), rows(finv @ model.S), rows(model.F.T),
                   float(gains.alpha1), float(gains.alpha2))

    def flat(self) -> np.ndarray:
        """(66,): -F^-1 S, F^-1, F^-1 S, F' (row-major, 16 each), alpha1, alpha2 (the layout
        of ``controller.rti_riccati.NativeRiccati.set_aux``)."""
        mats = (self.neg_finv_s, self.finv, self.finv_s, self.f_t)
        return np.array([v for m in mats for row in m for v in row] + [self.alpha1, self.alpha2])


def _matvec(m: tuple[tuple[float, ...], ...], v: list[float]) -> list[float]:
    return [r[0] * v[0] + r[1] * v[1] + r[2] * v[2] + r[3] * v[3] for r in m]


def auxiliary_terms(
    x: np.ndarray, eta_r: np.ndarray, eta_r_dot: np.ndarray, eta_r_ddot: np.ndarray,
    law: LawConstants, wind_enu: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """(h(x) (4,), g (4,), V) at the measured state x (8,) against the reference sample
    (eta_r, its first and second derivatives, (4,) each), in one pass of scalar arithmetic.

    Without wind these are ``controller.lyapunov``'s ``auxiliary_law``, ``constraint_gradient``
    and ``lyapunov_value`` (same formulas; z1, z2 and R(psi) computed once instead of three
    times; equal to rounding, ~1e-15 relative). With a known wind ``wind_enu`` (3,) ENU m/s the
    model is v_b_dot = S (v_b - R' w4) + F u, w4 = [w, 0], and h compensates the disturbance:

        h_w = h + F^-1 S R(psi)' w4,

    so that F h_w + S v_b - S R' w4 = R' mu exactly as F h + S v_b = R' mu without wind: V_dot
    along the disturbed model under h_w equals V_dot of the undisturbed one under h (the
    designed decrease). g does not depend on the wind (the disturbance does not multiply u),
    so (1d), g'(u_0 - h_w) >= 0, keeps its meaning: V decreases at least as fast as under
    h_w."""
    px, py, pz, psi, v0, v1, v2, v3 = x.tolist()
    e0, e1, e2, e3 = eta_r.tolist()
    d0, d1, d2, d3 = eta_r_dot.tolist()
    a0, a1_, a2_, a3 = eta_r_ddot.tolist()
    c, s = math.cos(psi), math.sin(psi)
    al1, al2 = law.alpha1, law.alpha2
    z1 = [e0 - px, e1 - py, e2 - pz, float(wrap_angle(e3 - psi))]
    z2 = [d0 - (c * v0 - s * v1) + al1 * z1[0], d1 - (s * v0 + c * v1) + al1 * z1[1],
          d2 - v2 + al1 * z1[2], d3 - v3 + al1 * z1[3]]
    k2, k1 = al1 + al2, 1.0 - al1 * al1
    mu = [a0 - v3 * (-s * v0 - c * v1) + k2 * z2[0] + k1 * z1[0],
          a1_ - v3 * (c * v0 - s * v1) + k2 * z2[1] + k1 * z1[1],
          a2_ + k2 * z2[2] + k1 * z1[2],
          a3 + k2 * z2[3] + k1 * z1[3]]
    rt_mu = [c * mu[0] + s * mu[1], -s * mu[0] + c * mu[1], mu[2], mu[3]]
    v = [v0, v1, v2, v3]
    h = [p + q for p, q in zip(_matvec(law.neg_finv_s, v), _matvec(law.finv, rt_mu),
                               strict=True)]
    if wind_enu is not None:
        w0, w1, w2 = (float(wind_enu[0]), float(wind_enu[1]), float(wind_enu[2]))
        comp = _matvec(law.finv_s, [c * w0 + s * w1, -s * w0 + c * w1, w2, 0.0])
        h = [p + q for p, q in zip(h, comp, strict=True)]
    rt_z2 = [c * z2[0] + s * z2[1], -s * z2[0] + c * z2[1], z2[2], z2[3]]
    g = _matvec(law.f_t, rt_z2)
    V = 0.5 * (sum(z * z for z in z1) + sum(z * z for z in z2))
    return np.array(h), np.array(g), V


def _rk4_wind(x: np.ndarray, u: np.ndarray, dt: float, model: QuadModel, substeps: int,
              w4: np.ndarray) -> np.ndarray:
    """RK4 of x_dot = f(x, u) + [0; -S R(psi)' w4] with the wind term re-evaluated at every
    RK4 stage (as the OCP's prediction model, ``controller.ocp.rk4_wind_casadi``)."""

    def f(z: np.ndarray) -> np.ndarray:
        out = dynamics(z, u, model)
        out[4:8] -= model.S @ (rotation(float(z[3])).T @ w4)
        return out

    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def lbsc_rollout(
    x: np.ndarray, t: float, reference: Reference, model: QuadModel, gains: LbscGains,
    n_steps: int, delta: float, substeps: int = 1, wind_enu: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Closed-loop prediction under saturate(h): (states (n+1, 8), inputs (n, 4)). With a
    known wind (3,) ENU m/s: under saturate(h_w) through the disturbed model (see
    ``auxiliary_terms``)."""
    batch = reference.sample_many(t + delta * np.arange(n_steps))
    states = [np.asarray(x, dtype=float)]
    inputs = []
    if wind_enu is not None:
        law = LawConstants.of(model, gains)
        w4 = np.array([wind_enu[0], wind_enu[1], wind_enu[2], 0.0])
        for k in range(n_steps):
            h, _, _ = auxiliary_terms(states[-1], batch.eta[k], batch.eta_dot[k],
                                      batch.eta_ddot[k], law, wind_enu)
            u = saturate(h, model.u_max)
            inputs.append(u)
            states.append(_rk4_wind(states[-1], u, delta, model, substeps, w4))
        return np.array(states), np.array(inputs)
    for k in range(n_steps):
        u = saturate(auxiliary_law(states[-1], batch[k], model, gains), model.u_max)
        inputs.append(u)
        states.append(rk4_step(states[-1], u, delta, model, substeps))
    return np.array(states), np.array(inputs)
