"""The path protocol: a :class:`Path` gives p(t) (ENU m) and its first three time derivatives
as a :class:`PathSample`, vectorised over times (s). ``poly_derivs`` is the polynomial helper
the polynomial paths (line, waypoints) share."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class PathSample:
    """Position path at times ``t`` (n,): p (m), v = p' (m/s), a = p'' (m/s^2), j = p''' (m/s^3),
    each (n, 3), ENU."""

    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray


class Path(ABC):
    """A smooth position path p(t) (ENU m) with analytic derivatives up to the third."""

    #: Natural length (s): the flight time of a finite path, one lap of a periodic one, or None.
    duration: float | None = None
    #: Period (s) of the horizontal (x, y) motion for periodic paths, else None.
    period: float | None = None

    @abstractmethod
    def evaluate(self, ts: np.ndarray) -> PathSample:
        """p, p', p'', p''' at times ``ts`` (s, (n,))."""

    def tangent_heading(self, ts: np.ndarray) -> tuple[np.ndarray, ...] | None:
        """Exact unwrapped tangent heading (psi, psi', psi'') if known analytically, else None."""
        return None



def poly_derivs(coeffs: np.ndarray, orders: int) -> list[np.ndarray]:
    """Coefficient arrays of the first ``orders`` derivatives (axis 0 = ascending power)."""
    out = [coeffs]
    c = coeffs
    for _ in range(orders):
        k = np.arange(1, c.shape[0]).reshape((-1,) + (1,) * (c.ndim - 1))
        c = c[1:] * k
        out.append(c)
    return out
