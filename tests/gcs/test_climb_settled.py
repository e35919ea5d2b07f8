"""The take-off climb's end (gcs.engine.climb.ClimbSettled): window means, not one sample."""

from __future__ import annotations

import numpy as np

from gcs.engine.climb import ClimbSettled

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


def test_a_vehicle_still_climbing_or_off_heading_or_far_off_is_not_settled():
    n = 200
    t = np.arange(n) * DT
    assert first_settled(0.2 + 0.3 * t, np.full(n, 0.3)) is None  # climbing through 1.5 m
    s = ClimbSettled(1.5, 0.0)
    assert not any(s.update(k * DT, state(1.5, 0.0, 0.1)) for k in range(n))  # heading off
    assert first_settled(np.full(n, 0.9), np.zeros(n)) is None  # 0.6 m low: not a take-off


def test_a_height_settled_short_with_a_biased_climb_rate_ends_the_climb():
    """PX4 SIH (issue 20): the height stops 0.15-0.3 m short while the reported climb rate
    stays at 0.13-0.32 m/s; the mean-rate rule alone never ended such a take-off."""
    n = 200
    rng = np.random.default_rng(5)
    zs = np.full(n, 1.27) + 0.01 * rng.standard_normal(n)
    vzs = np.full(n, 0.2) + 0.05 * rng.standard_normal(n)
    s = ClimbSettled(1.5, 0.0)
    t_done = next((k * DT for k in range(n) if s.update(k * DT, state(zs[k], vzs[k], 0.0))),
                  None)
    assert t_done is not None and t_done <= ClimbSettled.STILL_WINDOW_S + 2 * DT
    assert s.short_m is not None and abs(s.short_m + 0.23) < 0.02


def test_the_turn_of_a_slow_oscillation_is_not_a_settled_height():
    n = 200
    t = np.arange(n) * DT
    zs = 1.5 + 0.4 * np.sin(2 * np.pi * t / 8.0)  # 8 s period, +-0.4 m
    vzs = 0.4 * 2 * np.pi / 8.0 * np.cos(2 * np.pi * t / 8.0)
    s = ClimbSettled(1.5, 0.0)
    for k in range(n):
        if s.update(k * DT, state(zs[k], vzs[k], 0.0)):
            # only ever settled on target, never "short" at a turning point
            assert s.short_m is None
            break


def test_calm_arrival_settles_half_a_window_after_the_first_sample():
    n = 40
    t_done = first_settled(np.full(n, 1.5), np.zeros(n))
    assert t_done is not None and abs(t_done - 0.5 * ClimbSettled.WINDOW_S) <= DT + 1e-9
