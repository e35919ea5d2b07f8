"""Argument checks shared by the paths and yaw modes: each returns the value converted (float or
float array) or raises ValueError naming the context (the path or yaw kind), the argument and
its unit."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def finite(ctx: str, name: str, value: object, unit: str = "") -> float:
    try:
        val = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{ctx}: {name} must be a number{_u(unit)}, got {value!r}") from None
    if not math.isfinite(val):
        raise ValueError(f"{ctx}: {name} must be finite, got {value!r}")
    return val


def _u(unit: str) -> str:
    return f" ({unit})" if unit else ""


def positive(ctx: str, name: str, value: object, unit: str) -> float:
    val = finite(ctx, name, value, unit)
    if val <= 0.0:
        raise ValueError(f"{ctx}: {name} must be > 0 {unit}, got {value!r}")
    return val


def vector(ctx: str, name: str, value: object, sizes: tuple[int, ...] = (3,)) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"{ctx}: {name} must be a {_sizes(sizes)} of numbers, got {value!r}"
        ) from None
    if arr.ndim != 1 or arr.shape[0] not in sizes:
        raise ValueError(f"{ctx}: {name} must be a {_sizes(sizes)} (m), got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{ctx}: {name} must have finite entries, got {value!r}")
    return arr.copy()


def _sizes(sizes: tuple[int, ...]) -> str:
    return " or ".join(f"{s}-vector" for s in sizes)


def as_times(ts: np.ndarray | Sequence[float] | float) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(ts, dtype=float))
    if arr.ndim != 1:
        raise ValueError(f"ts must be a 1-D array of times (s), got shape {arr.shape}")
    return arr
