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
    S = model.S.tolist()
    b = (model.F @ np.asarray(u, dtype=float)).tolist()  # F u, held over the step
    if accel_disturbance is not None:
        b = [bi + float(di) for bi, di in zip(b, accel_disturbance, strict=True)]
    (s0, s1, s2, s3) = S
    b0, b1, b2, b3 = b

    def f(p: list[float]) -> list[float]:
        c, s = math.cos(p[3]), math.sin(p[3])
        v0, v1, v2, v3 = p[4], p[5], p[6], p[7]
        return [
            c * v0 - s * v1,
            s * v0 + c * v1,
            v2,
            v3,
            s0[0] * v0 + s0[1] * v1 + s0[2] * v2 + s0[3] * v3 + b0,
            s1[0] * v0 + s1[1] * v1 + s1[2] * v2 + s1[3] * v3 + b1,
            s2[0] * v0 + s2[1] * v1 + s2[2] * v2 + s2[3] * v3 + b2,
            s3[0] * v0 + s3[1] * v1 + s3[2] * v2 + s3[3] * v3 + b3,
        ]

    y = [float(v) for v in np.asarray(x, dtype=float).reshape(NX)]
    for _ in range(substeps):
        k1 = f(y)
        k2 = f([yi + 0.5 * h * ki for yi, ki in zip(y, k1, strict=True)])
        k3 = f([yi + 0.5 * h * ki for yi, ki in zip(y, k2, strict=True)])
        k4 = f([yi + h * ki for yi, ki in zip(y, k3, strict=True)])
        y = [
            yi + (h / 6.0) * (a + 2.0 * b_ + 2.0 * c_ + d_)
            for yi, a, b_, c_, d_ in zip(y, k1, k2, k3, k4, strict=True)
        ]
    return np.array(y)
