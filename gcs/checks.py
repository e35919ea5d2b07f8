"""Preflight figures of a mission that need no vehicle (shared by `gcs check`, the TUI's mission
picker and the runner's preflight): Lemma 1 bounds of the reference over the planned tracking
time and Theorem 1 (condition (2)) at the assumed OFFBOARD start state. Positions ENU (m)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.mission import Mission


@dataclass(frozen=True)
class MissionNumbers:
    """Preflight figures that need no vehicle: Lemma 1 bounds and Theorem 1 at the start state."""

    bounds: object  # controller.reference.LemmaBounds
    theorem: object  # controller.theorem.Theorem1Result
    start_state: np.ndarray  # (8,) assumed state at OFFBOARD start (hover at take-off point)
    start_error_m: float
    h0: np.ndarray  # h(x0) (4,), unsaturated


def mission_numbers(mission: Mission, x0: np.ndarray | None = None) -> MissionNumbers:
    """Theorem 1 at ``x0`` (default: hovering above home at the take-off altitude, facing the
    reference's initial heading) against the reference over the planned tracking time."""
    from controller.lyapunov import auxiliary_law
    from controller.theorem import theorem1_check

    ref0 = mission.reference.sample(0.0)
    if x0 is None:
        x0 = np.array([0.0, 0.0, mission.vehicle.takeoff_altitude, ref0.eta[3], 0, 0, 0, 0])
    bounds = mission.reference.bounds(0.0, mission.plan.track_duration_s)
    gains = mission.controller.gains
    res = theorem1_check(mission.vehicle.model, gains, bounds, x0, ref0)
    h0 = auxiliary_law(x0, ref0, mission.vehicle.model, gains)
    err = float(np.linalg.norm(ref0.eta[:3] - x0[:3]))
    return MissionNumbers(bounds, res, x0, err, h0)
