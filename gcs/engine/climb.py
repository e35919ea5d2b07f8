"""The end of the take-off climb (:class:`ClimbSettled`), judged on the vehicle's reported
state over a window of vehicle time (:meth:`gcs.engine.procedures.Procedures.takeoff` uses
it). Paper state: ENU z up (m), yaw (rad), FLU v_z (m/s)."""

from __future__ import annotations

import collections

import numpy as np

from controller import frames


class ClimbSettled:
    """The take-off climb's end, on criteria a real estimator meets.

    *On target*: over the last :attr:`WINDOW_S` s of vehicle time (at least half of it seen)
    the mean altitude error within 0.1 m, the mean climb rate within 0.1 m/s. Means over a
    window, not one sample: in gusts a station-keeping vehicle's altitude and climb rate
    wander by more than these bounds sample to sample while it holds its height on average.

    *Settled short*: the height itself has stopped (over the last :attr:`STILL_WINDOW_S` s its
    range within :attr:`STILL_RANGE_M` and its fitted slope within :attr:`STILL_RATE_MPS`),
    within :attr:`SHORT_TOL_M` of the target, at least :attr:`STILL_WINDOW_S` after the
    climb's start. PX4 SIH's climb does this: its height settles 0.1-0.3 m short while its
    reported climb rate stays biased at 0.1-0.3 m/s, so the mean climb rate never reaches 0;
    a steady downdraft does the same to the station-keeping law, which has no vertical
    integral. :attr:`short_m` then says by how much (the caller warns).

    Both need the mean heading error within 0.05 rad. ``alt``: ENU z target (m), ``psi``:
    heading target (rad, ENU, unwrapped near the start heading)."""

    WINDOW_S = 1.0
    STILL_WINDOW_S = 2.0
    STILL_RANGE_M = 0.1
    STILL_RATE_MPS = 0.03
    SHORT_TOL_M = 0.5

    def __init__(self, alt: float, psi: float) -> None:
        self.alt = float(alt)
        self.psi = float(psi)
        self._samples: collections.deque[tuple[float, float, float, float]] = collections.deque()
        #: altitude error (m, measured - target) when it ended settled short, else None
        self.short_m: float | None = None

    def update(self, elapsed_s: float, x: np.ndarray) -> bool:
        """Add the state ``x`` (paper state: x[2] z up m, x[3] yaw rad, x[6] v_z m/s) seen at
        ``elapsed_s`` s of vehicle time since the climb's start; True once settled."""
        yaw_err = float(frames.wrap_angle(self.psi - float(x[3])))
        self._samples.append((float(elapsed_s), float(x[2]) - self.alt, float(x[6]), yaw_err))
        while self._samples and self._samples[0][0] < elapsed_s - self.STILL_WINDOW_S:
            self._samples.popleft()
        arr = np.array(self._samples)
        recent = arr[arr[:, 0] >= elapsed_s - self.WINDOW_S]
        if recent[-1, 0] - recent[0, 0] < 0.5 * self.WINDOW_S:
            return False
        dz, vz, dpsi = (float(np.mean(recent[:, k])) for k in (1, 2, 3))
        if abs(dpsi) >= 0.05:
            return False
        if abs(dz) < 0.1 and abs(vz) < 0.1:
            return True
        span = arr[-1, 0] - arr[0, 0]
        if elapsed_s < self.STILL_WINDOW_S or span < 0.9 * self.STILL_WINDOW_S:
            return False
        z = arr[:, 1]
        slope = float(np.polyfit(arr[:, 0], z, 1)[0])
        still = float(np.ptp(z)) < self.STILL_RANGE_M and abs(slope) < self.STILL_RATE_MPS
        if still and abs(float(np.mean(z))) < self.SHORT_TOL_M:
            self.short_m = float(np.mean(z))
            return True
        return False
