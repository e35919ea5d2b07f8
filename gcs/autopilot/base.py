"""The operations the link and the flight engine need from an autopilot, and the registry that
picks one from a HEARTBEAT's ``autopilot`` field (MAV_AUTOPILOT enum: 12 PX4, 3 ArduPilot).

A mode is identified by a :data:`ModeId`, a tuple of small ints whose meaning belongs to the
autopilot (PX4: ``(main, sub)``; ArduPilot: ``(mode_number,)``).

Two levels:

- link-level facts (mode encoding, DO_SET_MODE parameters, telemetry rates, the velocity
  setpoint's frame and mask), used by :class:`gcs.link.VehicleLink`;
- flight sequences (:meth:`Autopilot.prepare`, :meth:`~Autopilot.await_state`,
  :meth:`~Autopilot.arm`, :meth:`~Autopilot.lift_off`, :meth:`~Autopilot.enter_external`),
  which the engine calls on every autopilot alike. They act only through :class:`FlightOps`,
  the small set of services the engine offers them (mode change confirmed, a station-keeping
  setpoint stream, vehicle-time waits, events), so this package imports nothing of the engine.

Times are vehicle time (s) unless named ``wall``; targets are paper frame (ENU m, rad).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NoReturn, Protocol

import numpy as np

from gcs.params.offboard import Dialect, ParamCheck, Verdict
from gcs.params.preflight import vehicle_checks

if TYPE_CHECKING:
    from gcs.link.telemetry import TelemetryState
    from gcs.link.vehicle import VehicleLink

ModeId = tuple[int, ...]

_REGISTRY: dict[int, Autopilot] = {}
#: MAV_AUTOPILOT id of the default autopilot (PX4)
_DEFAULT = 12

#: ``target_fn(x) -> [x, y, z, psi]``: where a station-keeping stream holds the vehicle
TargetFn = Callable[[np.ndarray], np.ndarray]
#: ``until(telemetry, x, elapsed_vehicle_s) -> done``: when a stream may stop
UntilFn = Callable[["TelemetryState", np.ndarray, float], bool]


class FlightOps(Protocol):
    """What the engine offers an autopilot's sequences (implemented by
    :class:`gcs.engine.procedures.Procedures`). Every call may raise the engine's interrupt or
    error exceptions (an operator abort, telemetry lost); sequences let them through."""

    time_scale: float

    def link(self) -> VehicleLink:
        """The connected link (raises if none)."""
        ...

    def set_mode(self, mode: ModeId, name: str, timeout_vehicle_s: float = 3.0) -> None:
        """Request ``mode`` and confirm it from HEARTBEAT; raises if not confirmed."""
        ...

    def stream(
        self,
        target_fn: TargetFn,
        until: UntilFn,
        max_vehicle_s: float,
        what: str,
        max_speed_z: float | None = None,
        require_external: bool = False,
    ) -> None:
        """Station-keeping setpoints (one per control period, each from that period's fresh
        telemetry, through the safety gate) until ``until`` holds; raises after
        ``max_vehicle_s`` or when telemetry is lost (or, with ``require_external``, when the
        vehicle leaves the external-control mode)."""
        ...

    def wait_for_state(
        self, pred: Callable[[TelemetryState], bool], budget_s: float, interruptible: bool = True
    ) -> TelemetryState | None:
        """Wait until ``pred(telemetry)`` (returns it) or ``budget_s`` of vehicle time passes
        (None); ``interruptible``: operator abort/land/pause are taken while waiting."""
        ...

    def wall(self, vehicle_s: float, slack_s: float = 2.0) -> float:
        """Wall timeout for a link call expected to take ``vehicle_s`` of vehicle time."""
        ...

    def emit(self, kind: str, message: str, severity: str = "info", **data: object) -> None:
        """An event (events.jsonl, the UI, the headless console)."""
        ...

    def fail(self, message: str) -> NoReturn:
        """Raise the engine's error: the operation could not be carried out (one line)."""
        ...


@dataclass(frozen=True)
class Check:
    """One autopilot-specific preflight check (a failed ``blocking`` one stops arming)."""

    name: str
    ok: bool
    detail: str
    blocking: bool = True


@dataclass(frozen=True)
class Prepared:
    """What :meth:`Autopilot.prepare` did: its checks, and the parameters it changed with
    their previous values (name -> value) for the engine to restore at the end."""

    checks: tuple[Check, ...] = ()
    changed_params: dict[str, float] = field(default_factory=dict)


def ops_checks(ops: FlightOps, dialect: Dialect) -> list[Check]:
    """For an autopilot's ``prepare(ops)``: the offboard parameters read from the vehicle and
    checked for the mission (:mod:`gcs.params.preflight`) as Checks; none when the engine
    offers no mission (``ops.mission``)."""
    mission = getattr(ops, "mission", None)
    if mission is None:
        return []
    return as_autopilot_checks(vehicle_checks(ops.link(), dialect, mission,
                                              ops.wall(0.5, 0.5)))


def as_autopilot_checks(checks: list[ParamCheck]) -> list[Check]:
    """Parameter checks as :class:`Check` (REFUSE blocking, WARN not)."""
    return [Check(f"param {c.name}", c.verdict is Verdict.PASS,
                  ("" if c.verdict is Verdict.PASS else f"{c.verdict.value.upper()}: ")
                  + c.detail, blocking=c.verdict is Verdict.REFUSE) for c in checks]


@dataclass(frozen=True)
class TakeoffPlan:
    """The take-off the engine asks for: climb above ``ground`` = [x, y, z, psi] (where the
    vehicle stands) to ``altitude`` (m, ENU z) at ``speed`` (m/s); the engine then finishes the
    climb and the turn to the reference's heading with its own station-keeping stream."""

    ground: np.ndarray
    altitude: float
    speed: float


class Autopilot(ABC):
    """One autopilot family. Instances are stateless singletons (per-flight state, such as
    parameters to restore, is returned to the engine, which keeps it)."""

    #: display name ("PX4", "ArduPilot")
    name: str
    #: HEARTBEAT.autopilot value (MAV_AUTOPILOT)
    mav_autopilot: int
    #: the mode the station flies its velocity setpoints in (PX4 OFFBOARD, ArduPilot GUIDED)
    external_mode: ModeId
    #: the hover-in-place mode (PX4 AUTO.LOITER, ArduPilot BRAKE)
    hold_mode: ModeId
    #: land where it stands (PX4 AUTO.LAND, ArduPilot LAND)
    land_mode: ModeId
    #: MAV_FRAME of the SET_POSITION_TARGET_LOCAL_NED velocity setpoint
    setpoint_frame: int
    #: type_mask of that setpoint (velocity + yaw rate; position, acceleration, yaw ignored)
    setpoint_type_mask: int
    #: True when the vehicle itself leaves the external mode once setpoints stop (PX4's
    #: offboard-loss failsafe); False when it keeps flying the last one for a while and the
    #: station must command the hold itself on a stall (ArduPilot GUIDED)
    vehicle_stream_failsafe: bool
    #: the vehicle parameter bounding how long a stale setpoint is flown (s)
    stream_timeout_param: str
    #: one line each: what a user must know about flying this autopilot (``gcs check``)
    notes: tuple[str, ...] = ()

    # ------------------------------------------------------------------ link level
    @abstractmethod
    def mode_name(self, custom_mode: int) -> str:
        """Operator-readable name of ``HEARTBEAT.custom_mode`` (e.g. 'AUTO.LOITER')."""

    @abstractmethod
    def custom_mode(self, mode: ModeId) -> int:
        """``HEARTBEAT.custom_mode`` value the vehicle reports while in ``mode``."""

    @abstractmethod
    def in_mode(self, custom_mode: int, mode: ModeId) -> bool:
        """Whether a HEARTBEAT with ``custom_mode`` shows the vehicle in ``mode``."""

    @abstractmethod
    def set_mode_params(self, mode: ModeId) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE param1..param3 requesting ``mode``."""

    @abstractmethod
    def telemetry_rates(self, state_rate_hz: float) -> dict[int, float]:
        """Message id -> rate (Hz, vehicle time) to request with SET_MESSAGE_INTERVAL; the
        state (position and attitude) at ``state_rate_hz``, the rest slower. Ordered: the
        attitude is requested before the position (see the engine's connect)."""

    def name_of(self, mode: ModeId) -> str:
        """Name of ``mode`` as :meth:`mode_name` shows it."""
        return self.mode_name(self.custom_mode(mode))

    @property
    def external_name(self) -> str:
        return self.name_of(self.external_mode)

    @property
    def hold_name(self) -> str:
        return self.name_of(self.hold_mode)

    @property
    def land_name(self) -> str:
        return self.name_of(self.land_mode)

    def in_external(self, custom_mode: int) -> bool:
        """The HEARTBEAT's ``custom_mode`` is the external-control mode."""
        return self.in_mode(custom_mode, self.external_mode)

    def vehicle_checks(self, st: TelemetryState) -> list[Check]:
        """Checks on the telemetry alone (no I/O): none by default."""
        return []

    # ------------------------------------------------------------------ sequences
    def state_wait_s(self) -> float:
        """How long (vehicle s) :meth:`await_state` waits for a first full state."""
        return 3.0

    def await_state(
        self, ops: FlightOps, ready: Callable[[TelemetryState], bool]
    ) -> TelemetryState | None:
        """After the streams are requested: wait (bounded by :meth:`state_wait_s`) until
        ``ready(telemetry)``; None if it did not happen (preflight then says what is missing)."""
        link = ops.link()
        return link.wait_for(ready, ops.wall(self.state_wait_s(), 5.0))

    def prepare(self, ops: FlightOps) -> Prepared:
        """Preflight I/O (parameters the station relies on): nothing by default."""
        return Prepared()

    @abstractmethod
    def arm(self, ops: FlightOps) -> None:
        """Arm from the ground, confirmed from HEARTBEAT (``ops.fail`` with the vehicle's
        reason if refused)."""

    @abstractmethod
    def lift_off(self, ops: FlightOps, plan: TakeoffPlan) -> None:
        """From armed on the ground to airborne in the external-control mode, streaming or
        ready to stream (the engine's climb stream follows at once)."""

    @abstractmethod
    def enter_external(self, ops: FlightOps, target_fn: TargetFn) -> None:
        """Switch to the external-control mode (confirmed from HEARTBEAT), holding
        ``target_fn`` with station-keeping setpoints where the autopilot needs a stream first."""


def register(autopilot: Autopilot) -> Autopilot:
    """Make ``autopilot`` the one :func:`autopilot_for` returns for its MAV_AUTOPILOT id."""
    _REGISTRY[autopilot.mav_autopilot] = autopilot
    return autopilot


def registered() -> list[Autopilot]:
    """Every registered autopilot, by MAV_AUTOPILOT id."""
    return [_REGISTRY[k] for k in sorted(_REGISTRY)]


def autopilot_or_default(heartbeat_autopilot_id: int | None) -> Autopilot:
    """:func:`autopilot_for`, or PX4 for an autopilot without a module (or none heard yet):
    the station flies an unknown autopilot with PX4's modes, and preflight warns of it."""
    ap = autopilot_for(heartbeat_autopilot_id)
    if ap is not None:
        return ap
    return _REGISTRY[_DEFAULT]


def autopilot_for(heartbeat_autopilot_id: int | None) -> Autopilot | None:
    """The registered autopilot for ``HEARTBEAT.autopilot`` (None: unknown or not heard)."""
    if heartbeat_autopilot_id is None:
        return None
    return _REGISTRY.get(int(heartbeat_autopilot_id))
