"""Per-axis fit of the paper's first-order model to flight data. Pure (numpy + scipy).

Model, per body axis i (forward, left, up, yaw rate), with an optional transport delay d:

    tau v'(t) = -v(t) + gain u(t - d)        i.e. S_ii = -1/tau, F_ii = gain/tau

Discretised exactly for an input held over each grid interval [t_n, t_n+1] (the mean of the
piecewise-constant command over the delayed interval is the regressor):

    v[n+1] = a v[n] + (1 - a) gain ubar_d[n],   a = exp(-dt/tau)

Method: for each delay of a grid (0 .. ``max_delay`` in dt/2 steps; only 0 without ``delay``),
linear least squares of (a, b) on the training part; the best start is then refined by
nonlinear least squares (scipy.optimize.least_squares) on the *simulation* error (output error:
the model run from each piece's first measured velocity, driven by the input alone), which is
unbiased under measurement noise, where the one-step fit is not.

The gain the closed loop needs. A vehicle's velocity loop is rarely first order: PX4's has a
fast mode (57 % of the command within ~1 s) and a 5 s creep to the full gain. A first-order
fit to steps of ~1 s gets the fast mode's gain (0.62), while a mission flown at constant
speed (a circle: constant body-forward command) lives on the steady-state gain. So the fit
has two parts (criterion tested against a two-time-constant plant in tests/gcs):

- **Dynamic part** (tau, delay, and a gain reported as ``gain_dynamic``): the output-error
  fit above, on every sample outside the steady stretches.
- **Steady stretches** (the excitation's ``orbit`` pieces, or any flight holding one
  command): the command on the axis constant (within :data:`STEADY_TOL` of its size, i.e.
  an open-loop command, never a controller's output) at |u| >= :data:`STEADY_MIN_U` for at
  least :data:`STEADY_MIN_S`. If there are any, the reported ``gain`` is the least-squares
  ratio sum(u v) / sum(u^2) of measured to commanded velocity over the second half of each
  (the first half lets the slow modes settle: after >= 10 s a 5 s creep is >= 86 % done, the
  window's mean 94 %); tau and the delay stay the dynamic part's. ``steady_s`` says how many
  seconds of window it used (0: no steady stretch, ``gain`` = ``gain_dynamic``). A steady
  gain under :data:`MIN_STEADY_RATIO` of ``gain_dynamic`` refuses the axis (a wind or a
  drifting estimate moved the vehicle, not the command).

On a first-order plant both give the true gain. Quality is measured on the held-out part of
the dynamic samples (after ``train_fraction`` of the axis's input total variation, in time
order), by simulation of the reported model (tau, ``gain``, delay), never by one-step
prediction:
``nrmse`` = RMSE / (max - min) of the measured held-out velocity, ``r2`` = 1 - SSE / SST.

The model's error over the controller's horizon (``horizon_error``, m on x/y/z, rad on yaw):
what the NMPC's prediction can be off by when it plans a manoeuvre. Over every window of
``horizon_s`` (the mission's N * delta; 1 s by default) that starts every
:data:`HORIZON_STRIDE_S` in any usable piece of the flight, steady stretches included, the
reported model is run from the window's first measured velocity with the commands sent, and
the largest |integral of (model - measured velocity)| within the window is that window's
position error (along the body axis); windows where neither the command nor the velocity reaches
:data:`MOVING_MIN` are hover and left out. ``horizon_error`` is the
:data:`HORIZON_QUANTILE` quantile of those windows' errors (``horizon_windows`` of them).
``gcs identify --write`` puts the largest of x, y and z into ``[controller]
obstacle_margin``: the NMPC widens every obstacle's r_s by it, so a model that tracks more
tightly does not pass closer to an obstacle than its own prediction error allows.

An axis is refused (with the reason) when the data cannot determine it: fewer than
:data:`MIN_SAMPLES` usable samples, or a command standard deviation below
:data:`MIN_INPUT_STD` on the training or the held-out part, or a fit that is not a stable
positive-gain first-order lag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from .data import FlightData

AXES = ("x", "y", "z", "yaw")
AXIS_UNITS = ("m/s", "m/s", "m/s", "rad/s")
#: At least this many usable samples (grid steps) per axis (5 s at 50 Hz).
MIN_SAMPLES = 250
#: Command standard deviation below this (m/s or rad/s) does not excite an axis.
MIN_INPUT_STD = 0.05
#: A piece shorter than this many samples is not simulated (too short to say anything).
MIN_PIECE = 25
#: A steady stretch: an open-loop command held at least this long (s) ...
STEADY_MIN_S = 10.0
#: ... constant within this fraction of its magnitude (float32 on the wire: ~1e-7) ...
STEADY_TOL = 1e-3
#: ... and at least this large (m/s or rad/s).
STEADY_MIN_U = 2 * MIN_INPUT_STD
#: A steady gain below this fraction of the dynamic fit's is refused, not reported.
MIN_STEADY_RATIO = 0.25
#: Physical range of a fitted time constant (s).
TAU_RANGE = (0.005, 30.0)
#: Horizon windows start this often (s) ...
HORIZON_STRIDE_S = 0.1
#: ... and count when the command or the velocity reaches this (m/s or rad/s) in them ...
MOVING_MIN = 0.05
#: ... and this quantile of their position errors is the axis's ``horizon_error``.
HORIZON_QUANTILE = 0.95


@dataclass(frozen=True)
class AxisFit:
    """A fitted axis: time constant (s), gain (-), delay (s), held-out quality."""

    axis: str
    tau_s: float
    gain: float
    delay_s: float
    nrmse: float
    r2: float
    n_train: int
    n_test: int
    gain_dynamic: float = math.nan  # the dynamic part's gain (module docstring)
    steady_s: float = 0.0  # seconds of steady-stretch window behind ``gain`` (0: none)
    horizon_error: float = math.nan  # m (rad on yaw) over horizon_s (module docstring)
    horizon_s: float = 1.0
    horizon_windows: int = 0

    def as_json(self) -> dict[str, float]:
        return {"tau_s": self.tau_s, "gain": self.gain, "delay_s": self.delay_s,
                "nrmse": self.nrmse, "r2": self.r2, "gain_dynamic": self.gain_dynamic,
                "steady_s": self.steady_s, "horizon_error": self.horizon_error,
                "horizon_s": self.horizon_s, "horizon_windows": float(self.horizon_windows)}


@dataclass(frozen=True)
class AxisRefused:
    """An axis the data does not determine, and why."""

    axis: str
    reason: str


@dataclass
class _Piece:
    t: np.ndarray  # grid times (n,)
    v: np.ndarray  # measured velocity on this axis (n,)
    inp: object  # InputSignal


def _pieces(flights: list[FlightData], axis: int, max_delay: float) -> list[_Piece]:
    """Contiguous pieces whose input is known over [t - max_delay, t] for every interval."""
    out: list[_Piece] = []
    for fd in flights:
        for seg in fd.segments:
            if len(seg.t) < 2:
                continue
            ok = seg.inp.known(seg.t[:-1] - max_delay, seg.t[1:])
            ok = np.r_[ok, ok[-1]]  # last sample: closes the previous interval
            n = 0
            while n < len(ok):
                if not ok[n]:
                    n += 1
                    continue
                m = n
                while m < len(ok) and ok[m]:
                    m += 1
                if m - n >= 2:
                    out.append(_Piece(seg.t[n:m], seg.v[n:m, axis], seg.inp))
                n = m
    return out


def _steady_split(pieces: list[_Piece], axis: int) -> tuple[list[_Piece], list[_Piece]]:
    """(pieces with the steady stretches cut out, the steady stretches); see the module
    docstring. A stretch is a run of grid intervals whose mean command stays within
    :data:`STEADY_TOL` of its first; it keeps its boundary samples, so do its neighbours."""
    dyn: list[_Piece] = []
    steady: list[_Piece] = []
    for p in pieces:
        ub = _ubar(p, axis, 0.0)
        n_min = int(math.ceil(STEADY_MIN_S / float(np.median(np.diff(p.t))))) if len(ub) else 0
        start, k = 0, 0
        while k < len(ub):
            m = k + 1
            tol = STEADY_TOL * max(abs(float(ub[k])), 1e-9)
            while m < len(ub) and abs(float(ub[m]) - float(ub[k])) <= tol:
                m += 1
            if m - k >= n_min and abs(float(ub[k])) >= STEADY_MIN_U:
                if k > start:
                    dyn.append(_Piece(p.t[start:k + 1], p.v[start:k + 1], p.inp))
                steady.append(_Piece(p.t[k:m + 1], p.v[k:m + 1], p.inp))
                start = m
            k = m
        if start < len(p.t) - 1:
            dyn.append(_Piece(p.t[start:], p.v[start:], p.inp))
    return dyn, steady


def steady_gain(steady: list[_Piece], axis: int) -> tuple[float, float]:
    """(sum(u v) / sum(u^2) over the second half of every steady stretch, window seconds);
    (nan, 0) without stretches."""
    num = den = secs = 0.0
    for p in steady:
        ub = _ubar(p, axis, 0.0)
        half = p.t >= p.t[0] + 0.5 * (p.t[-1] - p.t[0])
        half[0] = False  # sample n closes interval n-1: the window's inputs are ub[n-1]
        v = p.v[half]
        u = ub[np.nonzero(half)[0] - 1]
        num += float(np.sum(u * v))
        den += float(np.sum(u * u))
        secs += float(p.t[-1] - p.t[half][0]) if np.any(half) else 0.0
    return (num / den, secs) if den > 0 else (math.nan, 0.0)


def _split(pieces: list[_Piece], axis: int,
           train_fraction: float) -> tuple[list[_Piece], list[_Piece]]:
    """Training part: the samples (in time order) until ``train_fraction`` of the axis's input
    total variation sum |u[n+1] - u[n]| has been seen; the rest is held out. Cutting by the
    input's variation, not by sample count, keeps part of every axis's excitation in both
    parts when a flight excites the axes one after the other, and a long steady stretch
    (constant command) does not count as data (no variation at all: by sample count)."""
    w = [np.r_[0.0, np.abs(np.diff(np.nan_to_num(_ubar(p, axis, 0.0)))), 0.0] for p in pieces]
    total = float(sum(x.sum() for x in w))
    if total <= 0.0:
        w = [np.ones(len(p.t)) for p in pieces]
        total = float(sum(len(p.t) for p in pieces))
    cut = train_fraction * total
    train: list[_Piece] = []
    test: list[_Piece] = []
    seen = 0.0
    for p, wp in zip(pieces, w, strict=True):
        c = seen + np.cumsum(wp)
        if c[-1] <= cut:
            train.append(p)
        elif seen >= cut:
            test.append(p)
        else:
            k = int(np.searchsorted(c, cut, side="right")) + 1
            train.append(_Piece(p.t[:k], p.v[:k], p.inp))
            test.append(_Piece(p.t[k:], p.v[k:], p.inp))
        seen = float(c[-1])
    keep = lambda ps: [p for p in ps if len(p.t) >= MIN_PIECE]  # noqa: E731
    return keep(train), keep(test)


def _ubar(p: _Piece, axis: int, delay: float) -> np.ndarray:
    """Mean command over each delayed interval [t_n - d, t_n+1 - d] (n-1,)."""
    return p.inp.mean(p.t[:-1] - delay, p.t[1:] - delay)[:, axis]  # type: ignore[attr-defined]


def simulate(v0: float, ubar: np.ndarray, a: float, b: float) -> np.ndarray:
    """v[0] = v0, v[n+1] = a v[n] + b ubar[n]; returns (len(ubar) + 1,)."""
    if len(ubar) == 0:
        return np.array([v0])
    rest = lfilter([b], [1.0, -a], ubar, zi=np.array([a * v0]))[0]
    return np.r_[v0, rest]


def _params_ab(tau: float, gain: float, dt: float) -> tuple[float, float]:
    a = math.exp(-dt / tau)
    return a, (1.0 - a) * gain


def _sim_residuals(pieces: list[_Piece], axis: int, tau: float, gain: float, delay: float,
                   dt: float) -> np.ndarray:
    a, b = _params_ab(tau, gain, dt)
    res = [simulate(float(p.v[0]), _ubar(p, axis, delay), a, b)[1:] - p.v[1:] for p in pieces]
    return np.concatenate(res) if res else np.zeros(0)


def _arx(pieces: list[_Piece], axis: int, delay: float) -> tuple[float, float, float]:
    """One-step least squares of v[n+1] = a v[n] + b ubar[n]: (a, b, SSE)."""
    X, y = [], []
    for p in pieces:
        X.append(np.column_stack([p.v[:-1], _ubar(p, axis, delay)]))
        y.append(p.v[1:])
    Xa, ya = np.vstack(X), np.concatenate(y)
    coef, *_ = np.linalg.lstsq(Xa, ya, rcond=None)
    sse = float(np.sum((Xa @ coef - ya) ** 2))
    return float(coef[0]), float(coef[1]), sse


def horizon_error(pieces: list[_Piece], axis: int, tau: float, gain: float, delay: float,
                  dt: float, horizon_s: float) -> tuple[float, int]:
    """(quantile of the windows' position errors, number of windows): module docstring."""
    a, b = _params_ab(tau, gain, dt)
    n = max(1, int(round(horizon_s / dt)))
    stride = max(1, int(round(HORIZON_STRIDE_S / dt)))
    errors: list[float] = []
    for p in pieces:
        ubar = _ubar(p, axis, delay)
        for s in range(0, max(1, len(p.t) - n), stride):
            m = min(n, len(p.t) - 1 - s)
            if m < 1:
                continue
            u, v = ubar[s:s + m], p.v[s:s + m + 1]
            if max(float(np.abs(u).max()), float(np.abs(v).max())) < MOVING_MIN:
                continue
            dv = simulate(float(v[0]), u, a, b) - v
            drift = np.cumsum(0.5 * (dv[1:] + dv[:-1]) * dt)  # trapezoid: position error
            errors.append(float(np.abs(drift).max()))
    if not errors:
        return math.nan, 0
    return float(np.quantile(errors, HORIZON_QUANTILE)), len(errors)


def _input_std(pieces: list[_Piece], axis: int) -> float:
    u = np.concatenate([_ubar(p, axis, 0.0) for p in pieces]) if pieces else np.zeros(0)
    return float(np.std(u)) if len(u) else 0.0


def fit_axis(flights: list[FlightData], axis: str, fit_delay: bool = False,
             max_delay: float = 0.5, train_fraction: float = 0.7,
             horizon_s: float = 1.0) -> AxisFit | AxisRefused:
    """Fit one axis (``x``, ``y``, ``z`` or ``yaw``) over all flights' usable data;
    ``horizon_s`` (s) is the window of its ``horizon_error``."""
    if not (math.isfinite(horizon_s) and horizon_s > 0):
        raise ValueError(f"horizon_s must be > 0 s, got {horizon_s!r}")
    i = AXES.index(axis)
    dt = flights[0].dt if flights else 0.02
    md = max_delay if fit_delay else 0.0
    pieces = _pieces(flights, i, md)
    n_all = sum(len(p.t) for p in pieces)
    if n_all < MIN_SAMPLES:
        return AxisRefused(axis, f"too few usable samples: {n_all} < {MIN_SAMPLES} "
                           f"({MIN_SAMPLES * dt:.0f} s of offboard flight with known setpoints)")
    whole = pieces  # the horizon windows run across the steady stretches' edges
    pieces, steady = _steady_split(pieces, i)
    train, test = _split(pieces, i, train_fraction)
    unit = AXIS_UNITS[i]
    for name, part in (("training", train), ("held-out", test)):
        if not part:
            return AxisRefused(axis, f"no {name} data: every piece is shorter than "
                               f"{MIN_PIECE} samples or the input varies in one place only")
        s = _input_std(part, i)
        if s < MIN_INPUT_STD:
            return AxisRefused(axis, f"the data does not excite {axis}: command std on the "
                               f"{name} part {s:.3g} {unit} < {MIN_INPUT_STD} {unit}")
    # delay grid + linear least squares, then output-error refinement
    delays = np.arange(0.0, md + 1e-9, dt / 2) if fit_delay else np.array([0.0])
    best: tuple[float, float, float] | None = None
    best_cost = math.inf
    for d in delays:
        a, b, _ = _arx(train, i, float(d))
        if not (0.0 < a < 1.0) or b <= 0:
            continue
        tau0, gain0 = -dt / math.log(a), b / (1.0 - a)
        tau0 = float(np.clip(tau0, *TAU_RANGE))
        cost = float(np.sum(_sim_residuals(train, i, tau0, gain0, float(d), dt) ** 2))
        if cost < best_cost:
            best, best_cost = (tau0, gain0, float(d)), cost
    if best is None:
        return AxisRefused(axis, "no stable positive-gain first-order lag fits the data "
                           "(the velocity does not follow the command)")
    tau0, gain0, d0 = best
    if fit_delay:
        x0 = np.array([math.log(tau0), gain0, min(max(d0, 1e-4), md - 1e-4)])
        lb, ub = [math.log(TAU_RANGE[0]), 1e-3, 0.0], [math.log(TAU_RANGE[1]), 100.0, md]
        fun = lambda p: _sim_residuals(train, i, math.exp(p[0]), p[1], p[2], dt)  # noqa: E731
    else:
        x0 = np.array([math.log(tau0), gain0])
        lb, ub = [math.log(TAU_RANGE[0]), 1e-3], [math.log(TAU_RANGE[1]), 100.0]
        fun = lambda p: _sim_residuals(train, i, math.exp(p[0]), p[1], 0.0, dt)  # noqa: E731
    sol = least_squares(fun, x0, bounds=(lb, ub), x_scale="jac", xtol=1e-10, ftol=1e-12)
    tau, gain = math.exp(sol.x[0]), float(sol.x[1])
    delay = float(sol.x[2]) if fit_delay else 0.0
    if not (TAU_RANGE[0] * 1.01 < tau < TAU_RANGE[1] * 0.99):
        return AxisRefused(axis, f"fitted time constant {tau:.3g} s is at the edge of "
                           f"{TAU_RANGE}: not a first-order lag")
    gain_dyn = gain
    g_ss, steady_s = steady_gain(steady, i)
    if steady_s > 0:
        if not (g_ss > 0 and math.isfinite(g_ss)):
            return AxisRefused(axis, f"the steady stretches ({steady_s:.1f} s) show no positive "
                               f"gain ({g_ss:.3g}): the velocity does not follow the command")
        if g_ss < MIN_STEADY_RATIO * gain_dyn:
            return AxisRefused(axis, f"the steady stretches ({steady_s:.1f} s) show a gain of "
                               f"{g_ss:.3g}, under {MIN_STEADY_RATIO:g} x the dynamic fit's "
                               f"{gain_dyn:.3g}: the velocity does not hold the command (wind, "
                               "or a drifting estimate)")
        gain = g_ss
    # held-out quality by simulation
    res = _sim_residuals(test, i, tau, gain, delay, dt)
    meas = np.concatenate([p.v[1:] for p in test])
    sse = float(np.sum(res ** 2))
    sst = float(np.sum((meas - meas.mean()) ** 2))
    span = float(meas.max() - meas.min())
    nrmse = math.sqrt(sse / len(res)) / span if span > 0 else math.inf
    r2 = 1.0 - sse / sst if sst > 0 else -math.inf
    h_err, h_n = horizon_error(whole, i, tau, gain, delay, dt, horizon_s)
    return AxisFit(axis, tau, gain, delay, nrmse, r2,
                   sum(len(p.t) for p in train), sum(len(p.t) for p in test), gain_dyn,
                   steady_s, h_err, horizon_s, h_n)


def fit_flights(flights: list[FlightData], axes: list[str], fit_delay: bool = False,
                max_delay: float = 0.5,
                horizon_s: float = 1.0) -> dict[str, AxisFit | AxisRefused]:
    """:func:`fit_axis` for each of ``axes``."""
    return {ax: fit_axis(flights, ax, fit_delay, max_delay, horizon_s=horizon_s)
            for ax in axes}
