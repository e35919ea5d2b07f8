"""Commercial-quadrotor kinematics with first-order velocity dynamics (the paper's model).

State ``x = [x, y, z, psi, u, v, w, r]``: ENU position (m), yaw (rad, CCW from +x), body FLU
velocities (m/s) and yaw rate (rad/s). Input ``u = [u_x, u_y, u_z, u_psi]``: forward, left, up
velocity commands (m/s) and yaw-rate command (rad/s).

    eta_dot = R(psi) v_b
    v_b_dot = S v_b + F u

This module is the single source of truth for the model, in numpy: the SITL mock integrates
it; ``controller.model_casadi`` writes the same equations as CasADi expressions for the NMPC
(kept apart so numpy-only users never import CasADi).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

NX = 8
NU = 4

#: Default velocity-loop time constants (s) for forward, left, up, yaw rate: a typical
#: velocity-controlled commercial quadrotor (PX4/DJI class) tracks a body-velocity setpoint
#: with tau ~ 0.5 s horizontally, ~0.33 s vertically and ~0.2 s in yaw rate.
DEFAULT_TAU = (0.5, 0.5, 1.0 / 3.0, 0.2)
#: Default steady-state gains (1 = the setpoint is the steady-state velocity).
DEFAULT_GAIN = (1.0, 1.0, 1.0, 1.0)
#: Default input bound per axis: 1 m/s forward/left/up, 1 rad/s yaw rate.
DEFAULT_U_MAX = (1.0, 1.0, 1.0, 1.0)


def _as_matrix(value: float | Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    """A 4x4 matrix from a 4x4 array or a 4-vector diagonal."""
    arr = np.asarray(value, dtype=float)
    if arr.shape == (NU,):
        arr = np.diag(arr)
    if arr.shape != (NU, NU):
        raise ValueError(
            f"{name} must be a 4-vector (diagonal) or a 4x4 matrix, got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite entries")
    return arr


def _as_u_max(value: float | Sequence[float] | np.ndarray) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(NU, float(arr))
    if arr.shape != (NU,):
        raise ValueError(f"u_max must be a scalar or a 4-vector, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"u_max must be finite and > 0 on every axis, got {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class QuadModel:
    """Model parameters: ``S`` (1/s) and ``F`` (1/s) 4x4, and ``u_max`` per axis
    (m/s, m/s, m/s, rad/s)."""

    S: np.ndarray = field(default_factory=lambda: -np.diag(1.0 / np.array(DEFAULT_TAU)))
    F: np.ndarray = field(
        default_factory=lambda: np.diag(np.array(DEFAULT_GAIN) / np.array(DEFAULT_TAU))
    )
    u_max: np.ndarray = field(default_factory=lambda: np.array(DEFAULT_U_MAX))

    def __post_init__(self) -> None:
        S = _as_matrix(self.S, "S")
        F = _as_matrix(self.F, "F")
        if abs(np.linalg.det(F)) < 1e-9:
            raise ValueError("F must be invertible (the auxiliary law uses F^-1)")
        object.__setattr__(self, "S", S)
        object.__setattr__(self, "F", F)
        object.__setattr__(self, "u_max", _as_u_max(self.u_max))

    @classmethod
    def from_time_constants(
        cls,
        tau: Sequence[float] = DEFAULT_TAU,
        gain: Sequence[float] = DEFAULT_GAIN,
        u_max: float | Sequence[float] = DEFAULT_U_MAX,
    ) -> QuadModel:
        """Diagonal first-order velocity loops: ``S = -diag(1/tau)``, ``F = diag(gain/tau)``."""
        tau_arr = np.asarray(tau, dtype=float)
        if tau_arr.shape != (NU,) or np.any(tau_arr <= 0):
            raise ValueError(f"tau must be four positive time constants (s), got {tau}")
        gain_arr = np.asarray(gain, dtype=float)
        return cls(S=-np.diag(1.0 / tau_arr), F=np.diag(gain_arr / tau_arr), u_max=u_max)

    @cached_property
    def F_inv(self) -> np.ndarray:
        """F^-1 (s), computed once (the auxiliary law needs it every step)."""
        return np.linalg.inv(self.F)

    def scaled(self, factor: float) -> QuadModel:
        """The vehicle with S and F scaled by ``factor`` (model mismatch: faster/slower loops)."""
        return QuadModel(S=self.S * factor, F=self.F * factor, u_max=self.u_max)


def rotation(psi: float) -> np.ndarray:
    """R(psi): body FLU (yaw-only) to world ENU, acting on [u, v, w, r]."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array(
        [[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    )


def rotation_dot(psi: float, r: float) -> np.ndarray:
    """d/dt R(psi) = r * dR/dpsi."""
    c, s = np.cos(psi), np.sin(psi)
    return r * np.array(
        [[-s, -c, 0.0, 0.0], [c, -s, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]
    )


def dynamics(x: np.ndarray, u: np.ndarray, model: QuadModel) -> np.ndarray:
    """x_dot = f(x, u) (numpy). Written out for speed: the mock calls it 1000 times per
    simulated second."""
    x = np.asarray(x, dtype=float)
    c, s = math.cos(x[3]), math.sin(x[3])
    v_b = x[4:8]
    out = np.empty(NX)
    out[0] = c * v_b[0] - s * v_b[1]
    out[1] = s * v_b[0] + c * v_b[1]
    out[2] = v_b[2]
    out[3] = v_b[3]
    out[4:8] = model.S @ v_b + model.F @ np.asarray(u, dtype=float)
    return out


def rk4_step(
    x: np.ndarray,
    u: np.ndarray,
    dt: float,
    model: QuadModel,
    substeps: int = 1,
    accel_disturbance: np.ndarray | None = None,
) -> np.ndarray:
    """Integrate f over ``dt`` seconds with a held input, RK4 with ``substeps`` sub-steps.

    ``accel_disturbance`` (4,) is added to v_b_dot, in the body frame (m/s^2, rad/s^2).
    Returns a new (8,) array. Computed in Python floats, not small numpy arrays: the mock
    steps its plant 250 times per simulated second and numpy's per-call overhead was most of
    its CPU; tests/controller/test_model_frames.py holds it to the matrix form of ``dynamics``.
    """
    h = dt / substeps
    hh = 0.5 * h
    h6 = h / 6.0
    (s00, s01, s02, s03), (s10, s11, s12, s13), (s20, s21, s22, s23), (s30, s31, s32, s33) = (
        model.S.tolist()
    )
    b = (model.F @ np.asarray(u, dtype=float)).tolist()  # F u, held over the step
    if accel_disturbance is not None:
        b = [bi + float(di) for bi, di in zip(b, accel_disturbance, strict=True)]
    b0, b1, b2, b3 = b
    cos, sin = math.cos, math.sin

    def f(psi: float, v0: float, v1: float, v2: float, v3: float) -> tuple[float, ...]:
        # x_dot but for its position rows 2, 3 (= v2, v3): f reads no position
        c, s = cos(psi), sin(psi)
        return (
            c * v0 - s * v1,
            s * v0 + c * v1,
            s00 * v0 + s01 * v1 + s02 * v2 + s03 * v3 + b0,
            s10 * v0 + s11 * v1 + s12 * v2 + s13 * v3 + b1,
            s20 * v0 + s21 * v1 + s22 * v2 + s23 * v3 + b2,
            s30 * v0 + s31 * v1 + s32 * v2 + s33 * v3 + b3,
        )

    # unrolled over the 8 states, the same operations in the same order as the textbook
    # y + h/6 (k1 + 2 k2 + 2 k3 + k4): the same floats as the list form, in a third of the time
    y0, y1, y2, y3, y4, y5, y6, y7 = np.asarray(x, dtype=float).reshape(NX).tolist()
    for _ in range(substeps):
        p0, p1, a4, a5, a6, a7 = f(y3, y4, y5, y6, y7)
        a2, a3 = y6, y7
        q0, q1, c4, c5, c6, c7 = f(y3 + hh * a3, y4 + hh * a4, y5 + hh * a5, y6 + hh * a6,
                                   y7 + hh * a7)
        c2, c3 = y6 + hh * a6, y7 + hh * a7
        r0, r1, d4, d5, d6, d7 = f(y3 + hh * c3, y4 + hh * c4, y5 + hh * c5, y6 + hh * c6,
                                   y7 + hh * c7)
        d2, d3 = y6 + hh * c6, y7 + hh * c7
        w0, w1, e4, e5, e6, e7 = f(y3 + h * d3, y4 + h * d4, y5 + h * d5, y6 + h * d6,
                                   y7 + h * d7)
        e2, e3 = y6 + h * d6, y7 + h * d7
        y0, y1, y2, y3, y4, y5, y6, y7 = (
            y0 + h6 * (p0 + 2.0 * q0 + 2.0 * r0 + w0),
            y1 + h6 * (p1 + 2.0 * q1 + 2.0 * r1 + w1),
            y2 + h6 * (a2 + 2.0 * c2 + 2.0 * d2 + e2),
            y3 + h6 * (a3 + 2.0 * c3 + 2.0 * d3 + e3),
            y4 + h6 * (a4 + 2.0 * c4 + 2.0 * d4 + e4),
            y5 + h6 * (a5 + 2.0 * c5 + 2.0 * d5 + e5),
            y6 + h6 * (a6 + 2.0 * c6 + 2.0 * d6 + e6),
            y7 + h6 * (a7 + 2.0 * c7 + 2.0 * d7 + e7),
        )
    return np.array([y0, y1, y2, y3, y4, y5, y6, y7])
