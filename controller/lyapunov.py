"""The paper's auxiliary law h(x) (Lyapunov backstepping, LBSC), V(x) and the reduced
stability constraint (1d).

    z1 = eta_r - eta                      (yaw component wrapped to (-pi, pi])
    z2 = eta_r_dot - R(psi) v_b + alpha1 z1
    V  = 1/2 z1'z1 + 1/2 z2'z2
    mu = eta_r_ddot - R_dot(psi) v_b + (alpha1 + alpha2) z2 + (1 - alpha1^2) z1
    h  = -F^-1 S v_b + F^-1 R(psi)' mu

Constraint (1d) at the measured state reduces to one linear inequality on u_0, because only
v_b_dot depends on u and dV/dv_b = -z2' R(psi):

    g' (u_0 - h(x)) >= 0,   g = F' R(psi)' z2        (margin = g'(u_0 - h) = z2' R F (u_0 - h))
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.frames import wrap_angle
from controller.model import QuadModel, rotation, rotation_dot
from controller.reference import RefSample


@dataclass(frozen=True)
class LbscGains:
    """Backstepping gains alpha1 > 0, alpha2 > 0 (1/s)."""

    alpha1: float = 1.0
    alpha2: float = 1.0

    def __post_init__(self) -> None:
        if not (self.alpha1 > 0 and self.alpha2 > 0):
            raise ValueError(f"alpha1 and alpha2 must be > 0, got {self.alpha1}, {self.alpha2}")


def tracking_errors(
    x: np.ndarray, ref: RefSample, gains: LbscGains
) -> tuple[np.ndarray, np.ndarray]:
    """(z1, z2), each (4,): position/yaw error and velocity error (world frame)."""
    x = np.asarray(x, dtype=float)
    z1 = ref.eta - x[0:4]
    z1[3] = wrap_angle(z1[3])
    z2 = ref.eta_dot - rotation(x[3]) @ x[4:8] + gains.alpha1 * z1
    return z1, z2


def lyapunov_value(x: np.ndarray, ref: RefSample, gains: LbscGains) -> float:
    """V(x, t) = 1/2 |z1|^2 + 1/2 |z2|^2."""
    z1, z2 = tracking_errors(x, ref, gains)
    return 0.5 * float(z1 @ z1 + z2 @ z2)


def auxiliary_law(x: np.ndarray, ref: RefSample, model: QuadModel, gains: LbscGains) -> np.ndarray:
    """h(x) (4,): the unsaturated LBSC input, paper order [u_x, u_y, u_z, u_psi]."""
    x = np.asarray(x, dtype=float)
    psi, v_b = x[3], x[4:8]
    z1, z2 = tracking_errors(x, ref, gains)
    a1, a2 = gains.alpha1, gains.alpha2
    mu = ref.eta_ddot - rotation_dot(psi, v_b[3]) @ v_b + (a1 + a2) * z2 + (1.0 - a1**2) * z1
    F_inv = model.F_inv
    return -F_inv @ model.S @ v_b + F_inv @ rotation(psi).T @ mu


def constraint_gradient(
    x: np.ndarray, ref: RefSample, model: QuadModel, gains: LbscGains
) -> np.ndarray:
    """g = F' R(psi)' z2 (4,), so that (1d) reads g'(u_0 - h(x)) >= 0."""
    _, z2 = tracking_errors(x, ref, gains)
    return model.F.T @ rotation(float(x[3])).T @ z2


def constraint_margin(
    u0: np.ndarray, x: np.ndarray, ref: RefSample, model: QuadModel, gains: LbscGains
) -> float:
    """z2' R F (u_0 - h(x)); >= 0 means (1d) holds (V decreases at least as fast as under h)."""
    g = constraint_gradient(x, ref, model, gains)
    return float(g @ (np.asarray(u0, dtype=float) - auxiliary_law(x, ref, model, gains)))


def saturate(u: np.ndarray, u_max: np.ndarray) -> np.ndarray:
    """Clip each axis to [-u_max_i, u_max_i]."""
    return np.clip(np.asarray(u, dtype=float), -u_max, u_max)
