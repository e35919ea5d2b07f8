"""What every controller step returns, and the auxiliary-law rollout shared by the controllers.

``StepRecord`` is the record of ``NmpcController.step`` and ``LbscController.step``;
``lbsc_rollout`` is the closed-loop prediction under saturate(h(x)) (the NMPC's cold warm start
and fallback prediction, the LBSC controller's display horizon). Paper frame (ENU world, FLU
body), SI units. Lives below ``controller.nmpc`` and ``controller.lbsc`` so neither imports
the other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.frames import wrap_angle
from controller.lyapunov import LbscGains, auxiliary_law, saturate
from controller.model import QuadModel, dynamics, rk4_step, rotation
from controller.reference import Reference


@dataclass
class StepRecord:
    """One controller step. ``u`` (4,) is what to send (|u_i| <= u_max_i always); ``h`` the
    unsaturated auxiliary law; ``margin`` = z2' R F (u - h) (>= 0: constraint (1d) holds);
    ``V`` the Lyapunov value at the measured state; ``solve_ms`` the solver's wall time;
    ``iterations`` IPOPT iterations or, for the fast path, HPIPM interior-point iterations;
    ``predicted_states`` (N+1, 8) starting at the measured state and ``predicted_inputs`` (N, 4);
    ``constraint`` what the step imposed of (1d): ``"enforced"``, ``"released"`` (obstacle
    avoidance active), ``"relaxed"`` (right-hand side lowered to ``relax_fraction`` of the
    box's best decrease; ``margin`` is then negative), ``"off"``."""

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
    constraint: str = "off"


@dataclass(frozen=True)
class LawConstants:
    """Matrices of the auxiliary law computed once per controller (same operations, so the
    same numbers, as ``controller.lyapunov``): -F^-1 S, F^-1, F^-1 S, F', gains."""

    neg_finv_s: np.ndarray
    finv: np.ndarray
    finv_s: np.ndarray
    f_t: np.ndarray
    alpha1: float
    alpha2: float

    @classmethod
    def of(cls, model: QuadModel, gains: LbscGains) -> LawConstants:
        finv = model.F_inv
        return cls(-finv @ model.S, finv, finv @ model.S, model.F.T, gains.alpha1, gains.alpha2)


def auxiliary_terms(
    x: np.ndarray, eta_r: np.ndarray, eta_r_dot: np.ndarray, eta_r_ddot: np.ndarray,
    law: LawConstants, wind_enu: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """(h(x) (4,), g (4,), V) at the measured state x (8,) against the reference sample
    (eta_r, its first and second derivatives, (4,) each), in one pass.

    Without wind these are ``controller.lyapunov``'s ``auxiliary_law``, ``constraint_gradient``
    and ``lyapunov_value`` (the same floating-point operations: z1, z2 and R(psi) are computed
    once instead of three times). With a known wind ``wind_enu`` (3,) ENU m/s the model is
    v_b_dot = S (v_b - R' w4) + F u, w4 = [w, 0], and h compensates the disturbance:

        h_w = h + F^-1 S R(psi)' w4,

    so that F h_w + S v_b - S R' w4 = R' mu exactly as F h + S v_b = R' mu without wind: V_dot
    along the disturbed model under h_w equals V_dot of the undisturbed one under h (the
    designed decrease). g does not depend on the wind (the disturbance does not multiply u),
    so (1d), g'(u_0 - h_w) >= 0, keeps its meaning: V decreases at least as fast as under
    h_w."""
    psi = x[3]
    v_b = x[4:8]
    c, s = np.cos(psi), np.sin(psi)
    R = np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    z1 = eta_r - x[0:4]
    z1[3] = wrap_angle(z1[3])
    a1, a2 = law.alpha1, law.alpha2
    z2 = eta_r_dot - R @ v_b + a1 * z1
    Rd = v_b[3] * np.array(
        [[-s, -c, 0.0, 0.0], [c, -s, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
    )
    mu = eta_r_ddot - Rd @ v_b + (a1 + a2) * z2 + (1.0 - a1**2) * z1
    h = law.neg_finv_s @ v_b + law.finv @ R.T @ mu
    if wind_enu is not None:
        w4 = np.array([wind_enu[0], wind_enu[1], wind_enu[2], 0.0])
        h = h + law.finv_s @ (R.T @ w4)
    g = law.f_t @ R.T @ z2
    V = 0.5 * float(z1 @ z1 + z2 @ z2)
    return h, g, V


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
