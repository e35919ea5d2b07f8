"""Flight-engine vocabulary: phases, outcomes, interrupts, events, snapshots, reports.

Enums are :class:`enum.StrEnum`: a member *is* its ``.value`` string, so summary.json,
events.jsonl and the TUI keep the exact strings they always had, and a UI may compare a
phase with a plain string. Times are vehicle time (s) unless named ``wall``.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

from gcs.events import EventKind, Severity
from gcs.terminal import ExitCode


class Phase(StrEnum):
    """Mission phase as a UI shows it."""

    IDLE = "idle"
    CONNECTED = "connected"
    PREFLIGHT_OK = "preflight ok"
    ARMED = "armed"
    TAKEOFF = "takeoff"
    READY = "ready"  # airborne, holding, waiting for start_mission
    PRESTREAM = "prestream"
    TRACKING = "tracking"
    PAUSED = "paused"
    HOLD = "hold"
    LANDING = "landing"
    LANDED = "landed"
    ABORTED = "aborted"
    FAILED = "failed"
    CLOSED = "closed"


class LinkStatus(StrEnum):
    """The link to the vehicle as a UI shows it."""

    DISCONNECTED = "disconnected"
    CONNECTED = "connected"
    #: connected once, no HEARTBEAT for the link's timeout
    LOST = "lost"


class Result(StrEnum):
    """A run's result, as written to summary.json."""

    COMPLETED = "completed"
    ABORTED = "aborted"
    FAILED = "failed"


class Outcome(StrEnum):
    """What a command that can be interrupted (``start_mission``) ended with."""

    COMPLETED = "completed"  # tracked to the end, held for plan.hold_s
    ABORTED = "aborted"  # stopped: operator abort/land, a limit, a failsafe
    PAUSED = "paused"  # operator pause outside a mission: the vehicle holds
    CLOSED = "closed"  # the session was closed under it


class Interrupt(StrEnum):
    """What stops the control thread's current job within one control period.

    The first five are posted by operator commands; the rest are raised by the engine."""

    ABORT = "abort"
    LAND = "land"
    PAUSE = "pause"
    RESUME = "resume"
    CLOSE = "close"
    LIMIT_HOLD = "limit_hold"  # a safety limit asked for Hold
    LIMIT_LAND = "limit_land"  # a safety limit asked for Land
    LEFT_OFFBOARD = "left_offboard"  # the vehicle's failsafe or a pilot took over
    TELEMETRY_LOST = "telemetry_lost"  # no state for too long: the vehicle's failsafe rules

    @classmethod
    def for_limit(cls, action: str) -> Interrupt:
        """The interrupt for a safety gate action ('hold' | 'land')."""
        return cls.LIMIT_HOLD if action == "hold" else cls.LIMIT_LAND


class Interrupted(Exception):  # noqa: N818 - control flow, not an error
    """Raised inside a job when an :class:`Interrupt` is taken."""

    def __init__(self, kind: Interrupt) -> None:
        super().__init__(kind.value)
        self.kind = kind


class SessionError(RuntimeError):
    """An operator command could not be carried out; the message says why (one line)."""


#: Interrupts an operator command posts (the rest are raised by the engine's safety paths).
OPERATOR_INTERRUPTS = frozenset(
    {Interrupt.ABORT, Interrupt.LAND, Interrupt.PAUSE, Interrupt.RESUME, Interrupt.CLOSE}
)


class JobInterrupted(SessionError):
    """A command was cut short by an interrupt (a later operator command, or a safety action)
    that has been carried out; ``kind`` is that interrupt, ``by_operator`` whether an operator
    command posted it. ``str()`` is one line for the operator."""

    def __init__(self, text: str, kind: Interrupt) -> None:
        super().__init__(text)
        self.kind = kind

    @property
    def by_operator(self) -> bool:
        return self.kind in OPERATOR_INTERRUPTS

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (str(self), self.kind))


class InterruptBox:
    """Thread-safe mailbox of pending interrupts (each kind at most once)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pending: list[Interrupt] = []

    def post(self, kind: Interrupt) -> None:
        with self._lock:
            if kind not in self._pending:
                self._pending.append(kind)

    def take(self, kind: Interrupt) -> bool:
        """Remove ``kind`` if pending; True if it was."""
        with self._lock:
            if kind in self._pending:
                self._pending.remove(kind)
                return True
            return False

    def discard(self, *kinds: Interrupt) -> None:
        with self._lock:
            self._pending = [k for k in self._pending if k not in kinds]

    def raise_pending(self, allowed: tuple[Interrupt, ...]) -> None:
        """Raise :class:`Interrupted` for CLOSE or the first pending kind in ``allowed``."""
        for kind in (Interrupt.CLOSE, *allowed):
            if self.take(kind):
                raise Interrupted(kind)


@dataclass(frozen=True)
class SessionEvent:
    """One event for the UI: kind, message, severity, vehicle time (s), wall time (UTC ISO)
    and the kind's data. A kind or severity given as its string is turned into the member;
    an unknown one is a ValueError."""

    kind: EventKind
    message: str
    severity: Severity = Severity.INFO
    t_vehicle_s: float | None = None
    wall_utc: str = ""
    data: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", EventKind(self.kind))
        object.__setattr__(self, "severity", Severity(self.severity))


@dataclass(frozen=True)
class PreflightCheck:
    """One preflight check; a failed ``blocking`` check stops arming."""

    name: str
    ok: bool
    detail: str
    blocking: bool = True


@dataclass(frozen=True)
class PreflightReport:
    """Preflight result: ``ok`` when every blocking check passed. The Theorem 1 figures are
    reported, never blocking (when unmet the paper's guarantee does not hold)."""

    ok: bool
    checks: tuple[PreflightCheck, ...]
    theorem_margin: float | None
    theorem_satisfied: bool | None
    theorem_terms: dict[str, float]
    theorem_note: str
    x0: list[float]

    def lines(self) -> list[str]:
        out = [
            f"[{'ok' if c.ok else ('FAIL' if c.blocking else 'warn')}] {c.name}: {c.detail}"
            for c in self.checks
        ]
        out.append(self.theorem_note)
        return out

    def failures(self) -> str:
        """'name: detail; ...' of the failed blocking checks ('' when ok)."""
        return "; ".join(f"{c.name}: {c.detail}" for c in self.checks if c.blocking and not c.ok)


@dataclass(frozen=True)
class SessionSnapshot:
    """Everything a UI shows, consistent at one instant (paper frame, vehicle time s)."""

    phase: Phase
    link_status: LinkStatus
    heartbeat_age_s: float | None  # wall s
    autopilot: str
    mode: str
    armed: bool
    landed_state: str
    battery_voltage_v: float | None
    battery_remaining_pct: int | None
    position_enu: list[float] | None
    velocity_body: list[float] | None  # u, v, w (FLU m/s)
    yaw_rad: float | None
    yaw_rate_rad_s: float | None
    vehicle_time_s: float | None
    progress: float  # 0..1 of the tracking time
    elapsed_s: float  # reference time so far
    remaining_s: float
    last_step: Any | None  # controller.nmpc.StepRecord (predicted_states etc.)
    last_u_sent: list[float] | None
    solve_ms_median: float | None
    solve_ms_p99: float | None
    fallbacks: int
    V: float | None
    margin: float | None
    safety_counts: dict[str, int]
    missed_periods: int
    steps: int
    setpoints_sent: int
    run_dir: str | None
    result: Result | None
    reason: str
    tripped: str = ""  # message of the first safety limit that asked for hold/land
    #: the vehicle's autopilot's mode names: Hold, land, external control (setpoints)
    hold_mode: str = ""
    land_mode: str = ""
    external_mode: str = ""
    wind_estimate: list[float] | None = None  # disturbance observer, ENU m/s (None: off)


@dataclass(frozen=True)
class RunResult:
    """Outcome of :func:`gcs.engine.run_mission`."""

    result: Result
    reason: str
    run_dir: Path
    summary: dict[str, Any]
    preflight: PreflightReport | None
    within_limits: bool
    #: summary.json was written and every file of the run directory holds all that was
    #: written to it (summary.json's ``record.complete``)
    record_complete: bool = True

    @property
    def exit_code(self) -> ExitCode:
        """OK for a flight completed within its limits with a complete record, else FAILED."""
        ok = self.result == Result.COMPLETED and self.within_limits and self.record_complete
        return ExitCode.OK if ok else ExitCode.FAILED
