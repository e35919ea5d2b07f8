"""Reference types: what every trajectory in ``controller.trajectories`` produces.

All quantities in the paper frame (ENU m, yaw rad CCW from +x, unwrapped/continuous).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from controller.model import rotation


@dataclass(frozen=True)
class RefSample:
    """Reference at one time: eta_r = [x, y, z, psi] and its first two time derivatives."""

    t: float
    eta: np.ndarray  # (4,) m, m, m, rad (unwrapped)
    eta_dot: np.ndarray  # (4,) m/s, rad/s
    eta_ddot: np.ndarray  # (4,) m/s^2, rad/s^2

    @property
    def v_b(self) -> np.ndarray:
        """v_br = R(psi_r)' eta_r_dot: the body-frame reference velocity (4,)."""
        return rotation(self.eta[3]).T @ self.eta_dot

    @property
    def state(self) -> np.ndarray:
        """x_r = [eta_r; v_br] (8,)."""
        return np.concatenate([self.eta, self.v_b])


@dataclass(frozen=True)
class RefBatch:
    """Reference at several times (rows): shapes (n,), (n,4), (n,4), (n,4)."""

    t: np.ndarray
    eta: np.ndarray
    eta_dot: np.ndarray
    eta_ddot: np.ndarray

    def states(self) -> np.ndarray:
        """x_r rows (n, 8): [eta_r, R(psi_r)' eta_r_dot]."""
        c, s = np.cos(self.eta[:, 3]), np.sin(self.eta[:, 3])
        ed = self.eta_dot
        vb = np.stack(
            [c * ed[:, 0] + s * ed[:, 1], -s * ed[:, 0] + c * ed[:, 1], ed[:, 2], ed[:, 3]], axis=1
        )
        return np.concatenate([self.eta, vb], axis=1)

    def __getitem__(self, i: int) -> RefSample:
        return RefSample(float(self.t[i]), self.eta[i], self.eta_dot[i], self.eta_ddot[i])


@dataclass(frozen=True)
class LemmaBounds:
    """Lemma 1 bounds of a reference over a time window, infinity norms over the 4 components.

    ``eta_sup`` = sup ||eta_r||_inf (m or rad), ``eta_dot_sup`` = sup ||eta_r_dot||_inf,
    ``eta_ddot_sup`` = sup ||eta_r_ddot||_inf. Theorem 1 uses etabar1 = eta_dot_sup and
    etabar2 = eta_ddot_sup (see ``controller.theorem``).
    """

    eta_sup: float
    eta_dot_sup: float
    eta_ddot_sup: float


class Reference(ABC):
    """A smooth reference eta_r(t) with exact first and second derivatives."""

    #: Natural length of the reference in seconds (one lap for periodic ones), or None.
    duration: float | None = None

    @abstractmethod
    def sample_many(self, ts: np.ndarray) -> RefBatch:
        """Reference at times ``ts`` (s, (n,))."""

    def sample(self, t: float) -> RefSample:
        """Reference at time ``t`` (s)."""
        return self.sample_many(np.array([float(t)]))[0]

    def bounds(self, t0: float = 0.0, t1: float | None = None, n: int = 2001) -> LemmaBounds:
        """Lemma 1 bounds, sampled densely over [t0, t1] (default: one ``duration``)."""
        if t1 is None:
            t1 = t0 + (self.duration if self.duration else 10.0)
        b = self.sample_many(np.linspace(t0, t1, n))
        return LemmaBounds(
            eta_sup=float(np.max(np.abs(b.eta))),
            eta_dot_sup=float(np.max(np.abs(b.eta_dot))),
            eta_ddot_sup=float(np.max(np.abs(b.eta_ddot))),
        )
