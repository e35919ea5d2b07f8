"""The mock's own reader of a mission file's ``[vehicle]`` table (``sitl-mock --mission``).

The mock never imports the ground station, so it reads the table itself (``tomllib``) with the
same schema and defaults as the mission loader (``missions/README.md``); a test checks that both
agree on every bundled mission. Other tables of the mission file are not looked at.

Keys (all optional): ``tau`` (4 time constants, s, > 0) and ``gain`` (4 gains, -) or ``S`` and
``F`` (4 diagonal values or a 4x4 matrix, 1/s; not together with tau/gain); ``u_max`` (one
value or 4, m/s, m/s, m/s, rad/s, > 0); ``takeoff_altitude`` (m above home, default 1.5),
``takeoff_speed`` (m/s, default 1.0), ``land_speed`` (m/s, default 0.7), all > 0;
``delay`` (s, 0..2: the station's model of the vehicle's transport delay, validated and not
flown: the mock's own delay comes from ``--plant``).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller.model import QuadModel

#: Model defaults of the mission schema (tau in s, gain -, u_max m/s / rad/s).
DEFAULT_TAU = (0.5, 0.5, 1.0 / 3.0, 0.2)
DEFAULT_GAIN = (1.0, 1.0, 1.0, 1.0)
DEFAULT_U_MAX = 1.0
#: Take-off / landing defaults of the mission schema (m, m/s, m/s).
DEFAULT_TAKEOFF_ALTITUDE = 1.5
DEFAULT_TAKEOFF_SPEED = 1.0
DEFAULT_LAND_SPEED = 0.7

KNOWN_KEYS = frozenset(
    {"tau", "gain", "S", "F", "u_max", "takeoff_altitude", "takeoff_speed", "land_speed",
     "delay"}
)


class VehicleFileError(ValueError):
    """The mission file is unreadable or its ``[vehicle]`` table is invalid.

    ``str()`` is one line: ``PATH: vehicle.KEY: reason`` (``PATH: reason`` when ``key`` is
    None: the file itself is unreadable).
    """

    def __init__(self, path: str | Path, key: str | None, message: str) -> None:
        self.path = str(path)
        self.key = key
        self.message = message
        if key is None:
            super().__init__(f"{self.path}: {message}")
        else:
            where = f"vehicle.{key}" if key else "vehicle"
            super().__init__(f"{self.path}: {where}: {message}")


@dataclass(frozen=True)
class MissionVehicle:
    """What the mock takes from ``[vehicle]``: the model and the take-off/land values."""

    model: QuadModel
    takeoff_altitude: float  # m above home
    takeoff_speed: float  # m/s
    land_speed: float  # m/s


def _number(path: Path, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise VehicleFileError(path, key, f"expected a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise VehicleFileError(path, key, f"must be finite, got {value!r}")
    return float(value)


def _positive(path: Path, key: str, value: Any) -> float:
    x = _number(path, key, value)
    if x <= 0:
        raise VehicleFileError(path, key, f"must be > 0, got {value!r}")
    return x


def _vec4(path: Path, key: str, value: Any) -> list[float]:
    if not isinstance(value, list) or len(value) != 4:
        raise VehicleFileError(path, key, f"expected a list of 4 numbers, got {value!r}")
    return [_number(path, f"{key}[{i}]", v) for i, v in enumerate(value)]


def _matrix(path: Path, key: str, value: Any) -> list[float] | list[list[float]]:
    if isinstance(value, list) and value and all(isinstance(r, list) for r in value):
        return [[_number(path, f"{key}[{i}][{j}]", v) for j, v in enumerate(row)]
                for i, row in enumerate(value)]
    if isinstance(value, list):
        return [_number(path, f"{key}[{i}]", v) for i, v in enumerate(value)]
    raise VehicleFileError(path, key, f"expected 4 numbers or a 4x4 matrix, got {value!r}")


def parse_vehicle_table(table: Any, path: str | Path = "<mission>") -> MissionVehicle:
    """Validate a ``[vehicle]`` table (dict from TOML); raises :class:`VehicleFileError`."""
    p = Path(path)
    if not isinstance(table, dict):
        raise VehicleFileError(p, "", "must be a table")
    for key in table:
        if key not in KNOWN_KEYS:
            raise VehicleFileError(p, str(key), "unknown key")
    has_s, has_f = "S" in table, "F" in table
    if has_s != has_f:
        raise VehicleFileError(p, "S" if has_s else "F",
                               "give both S and F, or neither (then tau/gain are used)")
    if has_s and ("tau" in table or "gain" in table):
        raise VehicleFileError(p, "S", "give either S and F, or tau (and gain), not both")
    if "delay" in table and not 0.0 <= _number(p, "delay", table["delay"]) <= 2.0:
        raise VehicleFileError(p, "delay", f"must be in [0, 2] s, got {table['delay']!r}")
    u_raw = table.get("u_max", DEFAULT_U_MAX)
    u_max: float | list[float]
    if isinstance(u_raw, list):
        u_max = [_positive(p, f"u_max[{i}]", v) for i, v in enumerate(_vec4(p, "u_max", u_raw))]
    else:
        u_max = _positive(p, "u_max", u_raw)
    try:
        if has_s:
            model = QuadModel(S=_matrix(p, "S", table["S"]), F=_matrix(p, "F", table["F"]),
                              u_max=u_max)
        else:
            tau = _vec4(p, "tau", table["tau"]) if "tau" in table else list(DEFAULT_TAU)
            for i, t in enumerate(tau):
                if t <= 0:
                    raise VehicleFileError(p, f"tau[{i}]", f"time constants must be > 0 s, got {t}")
            gain = _vec4(p, "gain", table["gain"]) if "gain" in table else list(DEFAULT_GAIN)
            model = QuadModel.from_time_constants(tau, gain, u_max)
    except (ValueError, TypeError) as exc:
        if isinstance(exc, VehicleFileError):
            raise
        raise VehicleFileError(p, "", str(exc)) from None
    return MissionVehicle(
        model=model,
        takeoff_altitude=_positive(p, "takeoff_altitude",
                                   table.get("takeoff_altitude", DEFAULT_TAKEOFF_ALTITUDE)),
        takeoff_speed=_positive(p, "takeoff_speed",
                                table.get("takeoff_speed", DEFAULT_TAKEOFF_SPEED)),
        land_speed=_positive(p, "land_speed", table.get("land_speed", DEFAULT_LAND_SPEED)),
    )


def read_mission_vehicle(path: str | Path) -> MissionVehicle:
    """Read ``path`` (TOML) and validate its ``[vehicle]`` table (absent: all defaults)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise VehicleFileError(p, None, f"cannot read file: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise VehicleFileError(p, None, f"invalid TOML: {exc}") from None
    return parse_vehicle_table(data.get("vehicle", {}), p)
