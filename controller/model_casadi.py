"""The paper's model (``controller.model``) as CasADi expressions, for the NMPC's
transcription and the benchmarks. Apart from ``controller.model`` so that the mock and every
numpy-only user of the model never import CasADi (0.14 s at start-up)."""

from __future__ import annotations

import casadi as ca
import numpy as np


def rotation_casadi(psi: ca.SX | ca.MX) -> ca.SX | ca.MX:
    """R(psi) as a CasADi expression."""
    c, s = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(
        ca.horzcat(c, -s, 0, 0),
        ca.horzcat(s, c, 0, 0),
        ca.horzcat(0, 0, 1, 0),
        ca.horzcat(0, 0, 0, 1),
    )


def dynamics_casadi(x: ca.SX | ca.MX, u: ca.SX | ca.MX, S: np.ndarray, F: np.ndarray):
    """x_dot = f(x, u) as a CasADi expression (S, F numeric 4x4)."""
    v_b = x[4:8]
    eta_dot = rotation_casadi(x[3]) @ v_b
    v_dot = ca.DM(S) @ v_b + ca.DM(F) @ u
    return ca.vertcat(eta_dot, v_dot)


def rk4_casadi(x, u, dt: float, S: np.ndarray, F: np.ndarray, substeps: int = 1):
    """RK4 discretisation of ``dynamics_casadi`` over ``dt`` with a held input."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = dynamics_casadi(x, u, S, F)
        k2 = dynamics_casadi(x + 0.5 * h * k1, u, S, F)
        k3 = dynamics_casadi(x + 0.5 * h * k2, u, S, F)
        k4 = dynamics_casadi(x + h * k3, u, S, F)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return x
