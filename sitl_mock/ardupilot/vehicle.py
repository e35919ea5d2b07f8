"""The ArduCopter vehicle: the mock's plant (:class:`sitl_mock.vehicle.Vehicle`) with
ArduCopter's modes, GUIDED, controller, timers and failsafes, one mixin per role."""

from __future__ import annotations

from typing import Any

from controller.model import QuadModel
from mavcommon import ardupilot as ap

from .. import vehicle as V
from ..params import ParamStore
from .failsafes import CopterFailsafes
from .guided import CopterGuided
from .mode_control import CopterModeControl
from .modes import CopterModes


class CopterVehicle(CopterModes, CopterGuided, CopterModeControl, CopterFailsafes, V.Vehicle):
    """The plant of :class:`sitl_mock.vehicle.Vehicle` with ArduCopter's modes and rules.

    ``mode`` is the Copter mode number (int). ``prearm_s``: simulated s after start at which
    the EKF has GPS (position estimate, arming possible).
    """

    def __init__(self, nominal: QuadModel, params: ParamStore, plant: V.PlantOptions | None,
                 physics_hz: float = 250.0, prearm_s: float = 3.0) -> None:
        super().__init__(nominal, params, plant, physics_hz)
        self.prearm_s = float(prearm_s)
        self.mode: int = ap.STABILIZE  # type: ignore[assignment]
        self.ekf_ready = False
        self.land_complete = True
        self.land_complete_since: float | None = 0.0
        self._landed_candidate: float | None = None
        self._disarm_timer: float | None = None
        self.taking_off = False
        self.guided_sub = "hold"  # 'takeoff' | 'vel' | 'pos' | 'hold'
        self._timed_out = False
        self.guided_timeouts: list[float] = []
        self.guided_stops: dict[str, int] = {}
        self.ignored_not_guided = 0
        self.takeoffs = 0
        self.ekf_ready_t: float | None = None
        self._next_prearm_report = 30.0
        self.disarm_reasons: list[dict[str, Any]] = []  # {"t": s, "why": ...} per disarm

    def _default_takeoff_alt(self) -> float:
        return 0.0  # ArduCopter's NAV_TAKEOFF always carries the altitude

    def _cms(self, name: str) -> float:
        """A cm or cm/s parameter in m or m/s."""
        return float(self.params[name]) / 100.0
