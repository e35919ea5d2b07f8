"""Excitation inputs for an identification flight around a hover point. Pure.

:func:`build_excitation` returns an :class:`Excitation`: a function of time t (s since the
start) giving the body command u (4,) = [forward, left, up m/s, yaw rate CCW rad/s] (FLU, the
paper's input), and a schedule of what happens when: first the orbits (x, then y), then one
axis at a time the other pieces, each after a hold (u = 0, where a flight engine holds
position with its own loop):

- ``doublet``: +A for T, then -A for T;
- ``steps``: +A (T), 0 (T), -A (2T), 0 (T), +A (T) — steps of both signs and a longer one;
- ``chirp``: A sin(2 pi (f0 t + (f1 - f0) t^2 / (2 T))), a linear sweep f0 -> f1 over T;
- ``orbit`` (x and y only; the low-frequency piece): a constant command A_o on the axis
  together with a constant yaw rate r = 2 pi / T_o for one lap of T_o: the vehicle flies a
  circle of radius A_o / r through the hover point and is back there, at its heading (+2 pi),
  after the lap. In the body frame the command is constant for T_o (20 s by default, four
  times PX4's 5 s creep), so the fit sees the loop's steady-state gain, which 1-s steps and
  sweeps do not; in the world frame it is a sinusoid at r (0.31 rad/s by default, the
  bundled circle's own turn rate). A slow sine cannot do this in the room: a loop with a 5 s
  creep has |G| = 0.62 at 0.1 Hz (docs/identify.md, phase 4), and lower frequencies need
  metres of excursion.

Guarantees (tested): |u_i| <= amplitude * u_max_i <= u_max_i at every t (the orbit: A_o =
orbit_amplitude * u_max_i, and r <= u_max_yaw); u = 0 outside [0, duration] and during holds;
one axis at a time except the orbit (its axis and yaw); the duration is at most
``max_duration_s`` (ValueError otherwise); and every piece other than the orbit has zero
integral of u (the chirp is followed by a short constant "return" segment cancelling its
integral), so the commanded displacement ∫u dt is 0 after each piece. For any stable linear
velocity loop with DC gain g, the vehicle's net displacement is g ∫u dt, so it comes back to
the hover point after each piece whatever its dynamics; while a piece runs, a loop whose step
response does not overshoot stays within g · :meth:`Excitation.peak_displacement` of it (for
heading: radians). The orbit's commanded path (gain 1, heading from the commanded yaw rate)
closes after its lap and never leaves :meth:`Excitation.peak_distance` = 2 A_o / r of the
hover point; a real loop's lags leave it about A_o (tau_axis + tau_yaw) off at the end, which
the hold after it takes back.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

AXES = ("x", "y", "z", "yaw")


class PieceKind(StrEnum):
    """What a scheduled piece flies on its axis."""

    #: station keeping between pieces (no excitation)
    HOLD = "hold"
    DOUBLET = "doublet"
    STEPS = "steps"
    CHIRP = "chirp"
    #: a circle flown open loop with yaw (x and y only)
    ORBIT = "orbit"


#: the pieces a flight may ask for (``--pieces``), in flying order
PIECES = tuple(k.value for k in PieceKind if k != PieceKind.HOLD)
#: Axes that get the ``orbit`` piece (a yaw or z orbit is not a thing).
ORBIT_AXES = ("x", "y")


@dataclass(frozen=True)
class Piece:
    """One scheduled piece: axis index, kind (given as a member or its string), [t0, t1) in
    s."""

    axis: int
    kind: PieceKind
    t0: float
    t1: float
    amplitude: float  # |u| bound of this piece (m/s or rad/s); 0 for holds
    period: float = 0.0  # doublet/steps T (s); chirp sweep length (s)
    f0: float = 0.0
    f1: float = 0.0
    ret_value: float = 0.0  # chirp: value of the closing return segment (after the sweep)
    yaw_rate: float = 0.0  # orbit: the constant yaw rate (rad/s, CCW) flown with the axis

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", PieceKind(self.kind))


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
                if p.kind == PieceKind.ORBIT:
                    u[3] = p.yaw_rate
                break
        return u

    def sample(self, t: np.ndarray) -> np.ndarray:
        """u at every time of ``t`` (n, 4)."""
        return np.array([self(float(ti)) for ti in np.asarray(t, float)])

    @staticmethod
    def _value(p: Piece, tau: float) -> float:
        a, T = p.amplitude, p.period
        if p.kind == PieceKind.HOLD:
            return 0.0
        if p.kind == PieceKind.DOUBLET:
            return a if tau < T else -a
        if p.kind == PieceKind.STEPS:
            k = tau / T
            return a if k < 1 else 0.0 if k < 2 else -a if k < 4 else 0.0 if k < 5 else a
        if p.kind == PieceKind.ORBIT:
            return a
        if p.kind == PieceKind.CHIRP:
            if tau < T:
                return float(_chirp(np.array([tau]), a, p.f0, p.f1, T)[0])
            return p.ret_value if tau < p.t1 - p.t0 else 0.0
        raise ValueError(f"unknown piece kind {p.kind!r}")

    def holds(self) -> list[tuple[float, float]]:
        """[t0, t1) of the holds (u = 0): where a flight engine holds position."""
        return [(p.t0, p.t1) for p in self.pieces if p.kind == PieceKind.HOLD]

    def _commanded_path(self, dt: float) -> np.ndarray:
        """World displacement (n, 4) of the commanded motion (gain 1): heading = ∫u_yaw from 0,
        horizontal velocity = the body command rotated by it (ENU, FLU, x along the start
        heading)."""
        t = np.arange(0.0, self.duration + dt, dt)
        u = self.sample(t)
        psi = np.concatenate([[0.0], np.cumsum(u[:-1, 3]) * dt])
        c, s = np.cos(psi), np.sin(psi)
        vw = np.column_stack([c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1],
                              u[:, 2], u[:, 3]])
        return np.cumsum(vw, axis=0) * dt

    def peak_displacement(self, dt: float = 0.005) -> np.ndarray:
        """max over t of the commanded displacement per axis (m, m, m, rad): world x, y (x
        along the heading at the start), z and heading; without orbits that is max |∫u_i|."""
        return np.max(np.abs(self._commanded_path(dt)), axis=0)

    def peak_distance(self, dt: float = 0.005) -> float:
        """max over t of the commanded horizontal distance from the start (m), any heading."""
        p = self._commanded_path(dt)
        return float(np.max(np.hypot(p[:, 0], p[:, 1])))

    def orbits(self) -> list[Piece]:
        """The low-frequency ``orbit`` pieces."""
        return [p for p in self.pieces if p.kind == PieceKind.ORBIT]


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
    orbit_s: float = 20.0,
    orbit_amplitude: float | None = None,
) -> Excitation:
    """The excitation for ``axes`` (x, y, z, yaw) at ``amplitude`` x u_max (0 < amplitude <= 1).

    ``step_s``: T of doublets and steps (s); ``chirp_s``/``chirp_hz``: sweep length and
    frequencies; ``hold_s``: hold before each piece and at the end; ``orbit_s``: the orbit's
    lap time T_o (s; yaw rate 2 pi / T_o, at most u_max_yaw); ``orbit_amplitude``: its speed
    as a fraction of u_max (default ``amplitude``; the orbit is flown on x and y only). Raises
    ValueError on bad arguments or when the schedule would last longer than
    ``max_duration_s``.
    """
    um = np.broadcast_to(np.asarray(u_max, float), (4,)).copy()
    orbit_amp = amplitude if orbit_amplitude is None else orbit_amplitude
    _check_arguments(um, axes, amplitude, orbit_amp, pieces, step_s, chirp_s, chirp_hz,
                     hold_s, orbit_s)
    rate = 2 * math.pi / orbit_s
    out: list[Piece] = []
    t = 0.0
    # the orbits first (x, then y), then axis after axis the other pieces: a fit splits each
    # axis's data by its input variation (gcs.identify.fit), and a 20-s orbit of another axis
    # (this axis at 0) after this axis's pieces would dilute its held-out part
    order = [(ax, PieceKind.ORBIT) for ax in axes if ax in ORBIT_AXES and PieceKind.ORBIT in pieces]
    order += [(ax, k) for ax in axes for k in pieces if k != PieceKind.ORBIT]
    for ax, kind in order:
        i = AXES.index(ax)
        t_end = t + hold_s
        out.append(Piece(i, PieceKind.HOLD, t, t_end, 0.0))
        t = t_end
        if kind == PieceKind.ORBIT:
            piece = Piece(i, kind, t, t + orbit_s, orbit_amp * float(um[i]), orbit_s,
                          yaw_rate=rate)
        else:
            piece = _piece(i, kind, t, amplitude * float(um[i]), step_s, chirp_s, chirp_hz)
        out.append(piece)
        t = piece.t1
    if not out:
        raise ValueError(f"nothing to fly: the orbit is for {', '.join(ORBIT_AXES)} only, "
                         f"axes {list(axes)}")
    t_end = t + hold_s
    out.append(Piece(out[-1].axis, PieceKind.HOLD, t, t_end, 0.0))
    t = t_end
    if t > max_duration_s:
        raise ValueError(f"the excitation would last {t:.1f} s > max_duration_s "
                         f"{max_duration_s:.1f} s: fewer axes/pieces or shorter pieces")
    return Excitation(out, um)


def _check_arguments(um: np.ndarray, axes: Sequence[str], amplitude: float, orbit_amp: float,
                     pieces: Sequence[str], step_s: float, chirp_s: float,
                     chirp_hz: tuple[float, float], hold_s: float, orbit_s: float) -> None:
    """:func:`build_excitation`'s arguments checked; ValueError naming the first bad one."""
    if not np.all(np.isfinite(um)) or np.any(um <= 0):
        raise ValueError(f"u_max must be > 0 on every axis, got {um.tolist()}")
    if not (0.0 < amplitude <= 1.0):
        raise ValueError(f"amplitude must be in (0, 1] of u_max, got {amplitude}")
    if not (0.0 < orbit_amp <= 1.0):
        raise ValueError(f"orbit_amplitude must be in (0, 1] of u_max, got {orbit_amp}")
    for name, v in (("step_s", step_s), ("chirp_s", chirp_s), ("hold_s", hold_s),
                    ("orbit_s", orbit_s)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be > 0 s, got {v}")
    f0, f1 = chirp_hz
    if not (0 < f0 < f1 <= 10):
        raise ValueError(f"chirp_hz must be 0 < f0 < f1 <= 10 Hz, got {chirp_hz}")
    bad = [a for a in axes if a not in AXES] + [p for p in pieces if p not in PIECES]
    if bad or not axes or not pieces:
        raise ValueError(f"unknown or empty axes/pieces: {bad or (list(axes), list(pieces))}")
    rate = 2 * math.pi / orbit_s
    if PieceKind.ORBIT in pieces and rate > um[3]:
        raise ValueError(f"orbit_s {orbit_s:g} s needs a yaw rate of {rate:.3g} rad/s > "
                         f"u_max_yaw {um[3]:.3g} rad/s: a longer lap")


def _piece(i: int, kind: str, t: float, a: float, step_s: float, chirp_s: float,
           chirp_hz: tuple[float, float]) -> Piece:
    """The doublet, steps or chirp of axis ``i`` at amplitude ``a`` starting at ``t`` (s);
    a chirp ends with a return at half amplitude that cancels the sweep's integral."""
    if kind == PieceKind.DOUBLET:
        return Piece(i, kind, t, t + 2 * step_s, a, step_s)
    if kind == PieceKind.STEPS:
        return Piece(i, kind, t, t + 6 * step_s, a, step_s)
    f0, f1 = chirp_hz
    # integral of the sweep (fine quadrature), cancelled at half amplitude
    tau = np.linspace(0.0, chirp_s, 20001)
    integral = float(np.trapezoid(_chirp(tau, a, f0, f1, chirp_s), tau))
    ret_val = -math.copysign(0.5 * a, integral) if integral else 0.0
    ret_len = abs(integral) / (0.5 * a) if integral else 0.0
    return Piece(i, kind, t, t + chirp_s + ret_len, a, chirp_s, f0, f1, ret_val)
