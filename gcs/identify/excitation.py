"""Excitation inputs for an identification flight around a hover point. Pure.

:func:`build_excitation` returns an :class:`Excitation`: a function of time t (s since the
start) giving the body command u (4,) = [forward, left, up m/s, yaw rate CCW rad/s] (FLU, the
paper's input), and a schedule of what happens when. One axis at a time, each gets a sequence
of pieces separated by holds (u = 0, where a flight engine holds position with its own loop):

- ``doublet``: +A for T, then -A for T;
- ``steps``: +A (T), 0 (T), -A (2T), 0 (T), +A (T) — steps of both signs and a longer one;
- ``chirp``: A sin(2 pi (f0 t + (f1 - f0) t^2 / (2 T))), a linear sweep f0 -> f1 over T.

Guarantees (tested): |u_i| <= amplitude * u_max_i <= u_max_i at every t; u = 0 outside
[0, duration] and during holds; the duration is at most ``max_duration_s`` (ValueError
otherwise); and every piece has zero integral of u (the chirp is followed by a short
constant "return" segment cancelling its integral), so the commanded displacement ∫u dt is 0
after each piece. For any stable linear velocity loop with DC gain g, the vehicle's net
displacement is g ∫u dt, so it comes back to the hover point after each piece whatever its
dynamics; while a piece runs, a loop whose step response does not overshoot stays within
g · :meth:`Excitation.peak_displacement` of it (for heading: radians).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

AXES = ("x", "y", "z", "yaw")
PIECES = ("doublet", "steps", "chirp")


@dataclass(frozen=True)
class Piece:
    """One scheduled piece: axis index, kind (``hold`` or a PIECES name), [t0, t1) in s."""

    axis: int
    kind: str
    t0: float
    t1: float
    amplitude: float  # |u| bound of this piece (m/s or rad/s); 0 for holds
    period: float = 0.0  # doublet/steps T (s); chirp sweep length (s)
    f0: float = 0.0
    f1: float = 0.0
    ret_value: float = 0.0  # chirp: value of the closing return segment (after the sweep)


def _chirp(tau: np.ndarray, a: float, f0: float, f1: float, period: float) -> np.ndarray:
    return a * np.sin(2 * math.pi * (f0 * tau + 0.5 * (f1 - f0) * tau ** 2 / period))


class Excitation:
    """u(t) for the identification flight; see the module docstring for the guarantees."""

    def __init__(self, pieces: list[Piece], u_max: np.ndarray) -> None:
        self.pieces = pieces
        self.u_max = np.asarray(u_max, float)
        self.duration = pieces[-1].t1 if pieces else 0.0

    def __call__(self, t: float) -> np.ndarray:
        """The body command (4,) at time ``t`` (s since the start of the excitation)."""
        u = np.zeros(4)
        if not 0.0 <= t < self.duration:
            return u
        for p in self.pieces:
            if p.t0 <= t < p.t1:
                u[p.axis] = self._value(p, t - p.t0)
                break
        return u

    def sample(self, t: np.ndarray) -> np.ndarray:
        """u at every time of ``t`` (n, 4)."""
        return np.array([self(float(ti)) for ti in np.asarray(t, float)])

    @staticmethod
    def _value(p: Piece, tau: float) -> float:
        a, T = p.amplitude, p.period
        if p.kind == "hold":
            return 0.0
        if p.kind == "doublet":
            return a if tau < T else -a
        if p.kind == "steps":
            k = tau / T
            return a if k < 1 else 0.0 if k < 2 else -a if k < 4 else 0.0 if k < 5 else a
        if p.kind == "chirp":
            if tau < T:
                return float(_chirp(np.array([tau]), a, p.f0, p.f1, T)[0])
            return p.ret_value if tau < p.t1 - p.t0 else 0.0
        raise ValueError(f"unknown piece kind {p.kind!r}")

    def holds(self) -> list[tuple[float, float]]:
        """[t0, t1) of the holds (u = 0): where a flight engine holds position."""
        return [(p.t0, p.t1) for p in self.pieces if p.kind == "hold"]

    def peak_displacement(self, dt: float = 0.005) -> np.ndarray:
        """max over t of |∫_0^t u_i| per axis (m, m, m, rad): the commanded excursion."""
        t = np.arange(0.0, self.duration + dt, dt)
        disp = np.cumsum(self.sample(t), axis=0) * dt
        return np.max(np.abs(disp), axis=0)


def build_excitation(
    u_max: float | Sequence[float],
    axes: Sequence[str] = AXES,
    amplitude: float = 0.5,
    pieces: Sequence[str] = PIECES,
    step_s: float = 1.0,
    chirp_s: float = 8.0,
    chirp_hz: tuple[float, float] = (0.2, 1.5),
    hold_s: float = 2.0,
    max_duration_s: float = 180.0,
) -> Excitation:
    """The excitation for ``axes`` (x, y, z, yaw) at ``amplitude`` x u_max (0 < amplitude <= 1).

    ``step_s``: T of doublets and steps (s); ``chirp_s``/``chirp_hz``: sweep length and
    frequencies; ``hold_s``: hold before each piece and at the end. Raises ValueError on bad
    arguments or when the schedule would last longer than ``max_duration_s``.
    """
    um = np.broadcast_to(np.asarray(u_max, float), (4,)).copy()
    if not np.all(np.isfinite(um)) or np.any(um <= 0):
        raise ValueError(f"u_max must be > 0 on every axis, got {um.tolist()}")
    if not (0.0 < amplitude <= 1.0):
        raise ValueError(f"amplitude must be in (0, 1] of u_max, got {amplitude}")
    for name, v in (("step_s", step_s), ("chirp_s", chirp_s), ("hold_s", hold_s)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be > 0 s, got {v}")
    f0, f1 = chirp_hz
    if not (0 < f0 < f1 <= 10):
        raise ValueError(f"chirp_hz must be 0 < f0 < f1 <= 10 Hz, got {chirp_hz}")
    bad = [a for a in axes if a not in AXES] + [p for p in pieces if p not in PIECES]
    if bad or not axes or not pieces:
        raise ValueError(f"unknown or empty axes/pieces: {bad or (list(axes), list(pieces))}")
    out: list[Piece] = []
    t = 0.0
    for ax in axes:
        i = AXES.index(ax)
        a = amplitude * float(um[i])
        for kind in pieces:
            t_end = t + hold_s
            out.append(Piece(i, "hold", t, t_end, 0.0))
            t = t_end
            if kind == "doublet":
                t_end = t + 2 * step_s
                out.append(Piece(i, kind, t, t_end, a, step_s))
                t = t_end
            elif kind == "steps":
                t_end = t + 6 * step_s
                out.append(Piece(i, kind, t, t_end, a, step_s))
                t = t_end
            else:
                # integral of the sweep (fine quadrature), cancelled at half amplitude
                tau = np.linspace(0.0, chirp_s, 20001)
                integral = float(np.trapezoid(_chirp(tau, a, f0, f1, chirp_s), tau))
                ret_val = -math.copysign(0.5 * a, integral) if integral else 0.0
                ret_len = abs(integral) / (0.5 * a) if integral else 0.0
                t_end = t + chirp_s + ret_len
                out.append(Piece(i, kind, t, t_end, a, chirp_s, f0, f1, ret_val))
                t = t_end
    t_end = t + hold_s
    out.append(Piece(out[-1].axis, "hold", t, t_end, 0.0))
    t = t_end
    if t > max_duration_s:
        raise ValueError(f"the excitation would last {t:.1f} s > max_duration_s "
                         f"{max_duration_s:.1f} s: fewer axes/pieces or shorter pieces")
    return Excitation(out, um)
