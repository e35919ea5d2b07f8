"""The paper's scenario, defined once for the whole study (``gcs reproduce`` and ``gcs bench``).

Model: S = diag(-2, -2, -3, -5), F = diag(2, 2, 3, 5) (1/s), |u_i| <= 1 (m/s, m/s, m/s, rad/s);
LBSC gains alpha1 = alpha2 = 1; sampling period delta = 0.05 s; paper weights
Q = diag(10, 10, 10, 1, 1, 1, 1, 1), R = 0.1 I; sigmoid obstacle cost lambda = 50, k = 5.

Reference: a 2 m circle about (0, 0, 1.5) m (ENU world frame), period 20 s, counter-clockwise,
phase 0 (it starts at (2, 0, 1.5) m), tangent yaw. Obstacle: a sphere at (2, 0, 1.5) m
(radius 0.3 m, safety radius 0.8 m) on the path, so the reference starts and ends each lap
inside it. Start: at rest, reference heading, offset (0.5, -0.5, 0.5) m from the reference's
start, i.e. 0.87 m off it and just outside the safety radius.

This is the problem statement of the solver anchors the project measures itself against
(the same phase, offset and closed-loop cost); see docs/design.md for the history.
"""

from __future__ import annotations

import numpy as np

from controller.lyapunov import LbscGains
from controller.model import QuadModel
from controller.obstacles import Obstacle
from controller.trajectories import Circle, Trajectory, YawTangent

#: Paper model (1/s), input bound, loop period (s), LBSC gains and NMPC weights.
PAPER_S: tuple[float, float, float, float] = (-2.0, -2.0, -3.0, -5.0)
PAPER_F: tuple[float, float, float, float] = (2.0, 2.0, 3.0, 5.0)
PAPER_U_MAX: float = 1.0
PAPER_DELTA_S: float = 0.05
PAPER_GAINS: tuple[float, float] = (1.0, 1.0)
PAPER_Q: tuple[float, ...] = (10.0, 10.0, 10.0, 1.0, 1.0, 1.0, 1.0, 1.0)
PAPER_R: tuple[float, ...] = (0.1, 0.1, 0.1, 0.1)
OBSTACLE_LAMBDA: float = 50.0
OBSTACLE_K: float = 5.0

#: Reference circle: centre (m, ENU), radius (m), period (s), phase (rad).
CIRCLE_CENTER: tuple[float, float, float] = (0.0, 0.0, 1.5)
CIRCLE_RADIUS_M: float = 2.0
CIRCLE_PERIOD_S: float = 20.0
CIRCLE_PHASE_RAD: float = 0.0
#: Sphere obstacle on the path: centre (m, ENU), physical and safety radius (m).
OBSTACLE_CENTER: tuple[float, float, float] = (2.0, 0.0, 1.5)
OBSTACLE_RADIUS_M: float = 0.3
OBSTACLE_SAFETY_RADIUS_M: float = 0.8
#: One line describing the reference and the obstacle (results.md, bench JSON).
REFERENCE_TEXT = (
    f"a {CIRCLE_RADIUS_M:g} m circle about {CIRCLE_CENTER} m, period {CIRCLE_PERIOD_S:g} s, CCW, "
    f"phase {CIRCLE_PHASE_RAD:g}, tangent yaw"
)
#: Start offset from the reference's start position (m, ENU); |offset| = 0.87 m.
START_OFFSET_M: tuple[float, float, float] = (0.5, -0.5, 0.5)


def paper_model() -> QuadModel:
    """The paper's velocity-loop model (S, F, u_max above)."""
    return QuadModel(S=np.diag(PAPER_S), F=np.diag(PAPER_F), u_max=PAPER_U_MAX)


def paper_gains() -> LbscGains:
    """LBSC gains alpha1 = alpha2 = 1."""
    return LbscGains(*PAPER_GAINS)


def paper_reference() -> Trajectory:
    """The 2 m circle at 1.5 m altitude, period 20 s, phase 0, tangent yaw."""
    circle = Circle(CIRCLE_CENTER, CIRCLE_RADIUS_M, CIRCLE_PERIOD_S, phase=CIRCLE_PHASE_RAD)
    return Trajectory(circle, YawTangent())


def paper_obstacle() -> Obstacle:
    """The sphere on the path at (2, 0, 1.5) m."""
    return Obstacle(OBSTACLE_CENTER, radius=OBSTACLE_RADIUS_M,
                    safety_radius=OBSTACLE_SAFETY_RADIUS_M, name="sphere")


def start_state(reference: Trajectory, offset_m: tuple[float, ...] = START_OFFSET_M,
                yaw_offset_rad: float = 0.0) -> np.ndarray:
    """State x0 (8,) at rest: the reference's pose at t = 0 plus a position offset (m, ENU)
    and a yaw offset (rad)."""
    r0 = reference.sample(0.0)
    return np.concatenate([r0.eta + np.r_[np.asarray(offset_m, dtype=float), yaw_offset_rad],
                           np.zeros(4)])
