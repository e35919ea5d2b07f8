"""The take-off climb's end (gcs.engine.procedures.ClimbSettled): window means, not one sample."""

from __future__ import annotations

import numpy as np

from gcs.engine.procedures import ClimbSettled

DT = 0.05  # s, the loop's state period


def state(z: float, vz: float, psi: float) -> np.ndarray:
    x = np.zeros(8)
    x[2], x[3], x[6] = z, psi, vz
    return x


def first_settled(zs: np.ndarray, vzs: np.ndarray, psi: float = 0.0) -> float | None:
    s = ClimbSettled(1.5, 0.0)
    for k, (z, vz) in enumerate(zip(zs, vzs, strict=True)):
        if s.update(k * DT, state(z, vz, psi)):
            return k * DT
    return None


def test_gusty_hover_at_height_settles_though_no_single_sample_would():
    rng = np.random.default_rng(3)
    n = 200
    t = np.arange(n) * DT
    # altitude wandering +-0.15 m at 1.5 Hz, climb rate +-1.4 m/s: the one-sample rule
    # (|dz| < 0.1 and |vz| < 0.2) holds on few samples, and never on consecutive ones for long
    zs = 1.5 + 0.15 * np.sin(2 * np.pi * 1.5 * t) + 0.02 * rng.standard_normal(n)
    vzs = 0.15 * 2 * np.pi * 1.5 * np.cos(2 * np.pi * 1.5 * t)
    t_done = first_settled(zs, vzs)
    assert t_done is not None and t_done <= 1.0 + 2 * DT


def test_a_vehicle_holding_off_its_height_or_still_climbing_is_not_settled():
    n = 200
    assert first_settled(np.full(n, 1.35), np.zeros(n)) is None  # 0.15 m low, on average
    t = np.arange(n) * DT
    assert first_settled(0.2 + 0.3 * t, np.full(n, 0.3)) is None  # climbing through 1.5 m
    s = ClimbSettled(1.5, 0.0)
    assert not any(s.update(k * DT, state(1.5, 0.0, 0.1)) for k in range(n))  # heading off


def test_calm_arrival_settles_half_a_window_after_the_first_sample():
    n = 40
    t_done = first_settled(np.full(n, 1.5), np.zeros(n))
    assert t_done is not None and abs(t_done - 0.5 * ClimbSettled.WINDOW_S) <= DT + 1e-9
