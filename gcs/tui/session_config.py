"""What a TUI flight session is, shared by both sides of the child-process protocol: the
operator command table :data:`COMMANDS` (what the child's :class:`gcs.tui.local.LocalSession`
implements and the UI's :class:`gcs.tui.session.SessionAdapter` forwards), the constructor
arguments :class:`SessionConfig` (sent to the child as JSON), the preflight verdict the UI shows
(:class:`PreflightInfo`) and :class:`SessionBase`, the constructor both sides share.

No Textual import: the flight-session child process imports this module.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.record import default_run_dir
from gcs.tui.protocol import Command

__all__ = ["COMMANDS", "PreflightInfo", "SessionBase", "SessionConfig"]


@dataclass(frozen=True)
class PreflightInfo:
    """Preflight verdict: ``ok`` (arming allowed), one headline, detail lines, Theorem 1 margin."""

    ok: bool
    headline: str
    lines: list[str] = field(default_factory=list)
    theorem_margin: float | None = None


#: The operator commands of a session: what the child runs (on :class:`LocalSession`) and
#: what :class:`SessionAdapter` forwards. ``close`` is the adapter's own life cycle (it also
#: stops the child) and is served by the child's shutdown.
COMMANDS: tuple[Command, ...] = (
    Command("start", "Start the mock if needed, create the FlightSession and connect "
            "(blocking)."),
    Command("preflight", "Preflight checks of the connected vehicle against the mission.",
            returns=True),
    Command("arm", "Arm (confirmed from the vehicle's HEARTBEAT)."),
    Command("takeoff", "Arm if needed and climb to the mission's take-off altitude."),
    Command("start_mission", "Blocks for the whole mission; returns the runner's outcome "
            "('completed', ...).", returns=True),
    Command("pause", "Hold (PX4 AUTO.LOITER, ArduPilot BRAKE) in place; the mission clock stops."),
    Command("resume", "Resume the paused mission from where it stopped."),
    Command("land", "Land (PX4 AUTO.LAND, ArduPilot LAND) now, interrupting a running job."),
    Command("abort", "Abort: Hold, then land."),
    Command("hold_and_release", "Hold (AUTO.LOITER / BRAKE) confirmed, so the ground station "
            "can go (CommandRefused if not)."),
    Command("land_and_release", "Land (AUTO.LAND / LAND) confirmed; with the bundled mock "
            "also landed and disarmed within wait_landed_s wall seconds.",
            params=("wait_landed_s",)),
    Command("close", "Stop the session (a streaming vehicle is put in Hold first, the "
            "summary written), then the mock."),
)


@dataclass(frozen=True)
class SessionConfig:
    """What one session flies and how: the mission file, ``url`` (None: the bundled sitl-mock
    started with the mission's vehicle at ``speed`` times real time; else PX4 SITL or a real
    vehicle), the MAVLink 2 signing key file, the flight-record directory ``run_dir``
    (default ``runs/<UTC>_<mission>``, the mock's log in ``run_dir/mock``) and
    ``mock_options``: extra sitl-mock options for the bundled mock as ``(key, value)`` pairs
    (``gcs fly --mock-option KEY=VALUE``, e.g. ``("autopilot", "ardupilot")``; bundled mock
    only, so empty when ``url`` is given)."""

    mission_path: Path
    url: str | None = None
    signing_key: Path | None = None
    speed: float = 1.0
    run_dir: Path = Path("runs")
    mock_options: tuple[tuple[str, str], ...] = ()

    @classmethod
    def create(
        cls,
        mission: Any,
        url: str | None = None,
        signing_key: Path | None = None,
        speed: float = 1.0,
        run_dir: Path | None = None,
        mock_options: dict[str, Any] | None = None,
    ) -> SessionConfig:
        """The config of ``mission`` (a loaded :class:`gcs.mission.Mission`); paths absolute.
        ``mock_options`` with a ``url``: ValueError (they configure the bundled mock only)."""
        if url is not None and mock_options:
            raise ValueError("mock options apply to the bundled mock only (not with a URL)")
        rd = Path(run_dir) if run_dir is not None else default_run_dir(mission.name)
        return cls(
            Path(mission.path).resolve(),
            url,
            None if signing_key is None else Path(signing_key),
            float(speed),
            rd.resolve(),
            tuple((str(k), str(v)) for k, v in (mock_options or {}).items()),
        )

    @property
    def owns_vehicle(self) -> bool:
        """True when the session starts (and stops) the bundled mock itself."""
        return self.url is None

    def to_json(self) -> dict[str, Any]:
        return {
            "mission_path": str(self.mission_path),
            "url": self.url,
            "signing_key": None if self.signing_key is None else str(self.signing_key),
            "speed": self.speed,
            "run_dir": str(self.run_dir),
            "mock_options": [list(kv) for kv in self.mock_options],
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SessionConfig:
        key = data["signing_key"]
        opts = tuple((str(k), str(v)) for k, v in data.get("mock_options", []))
        return cls(Path(data["mission_path"]), data["url"], None if key is None else Path(key),
                   float(data["speed"]), Path(data["run_dir"]), opts)


class SessionBase:
    """The constructor both sides share: ``mission`` (loaded) and a :class:`SessionConfig`
    built from the keyword arguments, exposed as ``url`` (for display), ``owns_vehicle``,
    ``signing_key``, ``speed`` and ``run_dir``."""

    def __init__(
        self,
        mission: Any,
        url: str | None = None,
        signing_key: Path | None = None,
        speed: float = 1.0,
        run_dir: Path | None = None,
        mock_options: dict[str, Any] | None = None,
    ) -> None:
        self.mission = mission
        self.config = SessionConfig.create(
            mission, url, signing_key, speed, run_dir, mock_options
        )
        self.owns_vehicle = self.config.owns_vehicle
        self.url = url or "bundled sitl-mock"
        self.signing_key = self.config.signing_key
        self.speed = self.config.speed
        self.run_dir = self.config.run_dir
        self._init_state()

    def _init_state(self) -> None:
        """Each side's own state (called at the end of the shared constructor)."""

