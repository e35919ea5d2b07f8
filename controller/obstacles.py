"""The paper's sigmoid potential-field obstacle cost and clearance geometry.

    J_oa = lambda / (1 + exp(-k d)),  d = r_s^2 - |p - p_o|^2

For a vertical cylinder the distance is horizontal only (an infinitely tall pole).
The cost is soft: clearance to the *physical* radius is measured separately.
The CasADi form used by the NMPC is ``controller.ocp.sigmoid_potential``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np


class ObstacleShape(StrEnum):
    """An obstacle's geometry: distances in 3-D, or horizontal only (a vertical pole)."""

    SPHERE = "sphere"
    CYLINDER = "cylinder"


@dataclass(frozen=True)
class Obstacle:
    """An obstacle, paper frame: centre (ENU m), physical radius (m), safety radius r_s (m)."""

    center: tuple[float, float, float]
    radius: float
    safety_radius: float
    shape: ObstacleShape = ObstacleShape.SPHERE
    name: str = ""

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "shape", ObstacleShape(self.shape))
        except ValueError:
            raise ValueError(
                f"obstacle shape must be 'sphere' or 'cylinder', got {self.shape!r}"
            ) from None
        if not self.radius > 0:
            raise ValueError(f"obstacle radius must be > 0 m, got {self.radius}")
        if not self.safety_radius >= self.radius:
            raise ValueError(
                f"safety_radius ({self.safety_radius} m) must be >= radius ({self.radius} m)"
            )

    def _offset(self, p: np.ndarray) -> np.ndarray:
        off = np.asarray(p, dtype=float)[..., 0:3] - np.asarray(self.center)
        if self.shape == ObstacleShape.CYLINDER:
            off = off.copy()
            off[..., 2] = 0.0
        return off

    def distance_to_center(self, p: np.ndarray) -> np.ndarray | float:
        """Distance (m) from p to the centre (axis for a cylinder)."""
        return np.linalg.norm(self._offset(p), axis=-1)

    def clearance(self, p: np.ndarray) -> np.ndarray | float:
        """Distance (m) from p to the physical surface; negative inside."""
        return self.distance_to_center(p) - self.radius


def obstacle_cost(p: np.ndarray, obstacles: list[Obstacle], lam: float, k: float) -> float:
    """Sum of sigmoid potentials at position p (3,) (numpy)."""
    total = 0.0
    for ob in obstacles:
        d = ob.safety_radius**2 - float(ob.distance_to_center(p)) ** 2
        total += lam / (1.0 + np.exp(min(-k * d, 60.0)))  # clamp: no overflow far away
    return total
